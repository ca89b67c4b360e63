"""Replay's read-ahead of recorded scanner chunks gives what the codec and measured_scan give.

- ``Lms2xxCodec.whole_frames`` accepts exactly the chunks ``feed`` takes whole as one Telegram;
- ``take_whole_frame`` leaves the codec as ``feed`` of that chunk leaves it;
- ``crc16_lms_rows`` is the listing's CRC of each row;
- ``frames_measured_scans`` is ``measured_scan`` of each row's telegram, or None where that
  refuses (or the row is not a B0h reply, or its value count or unit is not the first's).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.errors import SelfProtectError
from drivers.lms2xx.codec import Lms2xxCodec, Telegram, encode_frame
from drivers.lms2xx.constants import COUNT_N_MASK, RPL_MEASURED
from drivers.lms2xx.crc import crc16_lms_reference, crc16_lms_rows
from drivers.lms2xx.replies import encode_measured_values, frames_measured_scans, measured_scan
from drivers.lms2xx.scan import Scan


def _same_scan(a: Scan, b: Scan) -> None:
    assert np.array_equal(a.ranges_m, b.ranges_m, equal_nan=True)
    assert a.ranges_m.dtype == b.ranges_m.dtype and a.ranges_m.shape == b.ranges_m.shape
    assert np.array_equal(a.codes, b.codes) and a.codes.dtype == b.codes.dtype
    assert a.angles_rad is b.angles_rad
    fields = ("unit", "status", "received_s", "partial_scan", "interlaced", "scan_index")
    for name in (*fields, "telegram_index"):
        va, vb = getattr(a, name), getattr(b, name)
        assert va == vb and type(va) is type(vb), name


def _codec_state(c: Lms2xxCodec) -> tuple[object, ...]:
    return (c.stats, c.buffered, c.awaiting, c._base, c._quiet, c._la_scan, c._la_heap)


def _fed_whole(chunk: bytes, role: str) -> bool:
    """What whole_frames must say: a fresh codec takes the chunk as exactly one Telegram."""
    codec = Lms2xxCodec(role)  # type: ignore[arg-type]
    events = codec.feed(chunk)
    return (
        len(events) == 1
        and isinstance(events[0], Telegram)
        and codec.buffered == 0
        and codec.stats.telegrams == 1
    )


def _mutations(frame: bytes, rng: np.random.Generator) -> list[bytes]:
    out = [frame]
    b = bytearray(frame)
    for pos in (0, 1, 2, 3, 4, len(b) - 1, len(b) - 2, int(rng.integers(0, len(b)))):
        m = bytearray(b)
        m[pos] ^= 1 << int(rng.integers(0, 8))
        out.append(bytes(m))
    m = bytearray(b)
    m[1] ^= 0x80  # the other direction's address
    out.append(bytes(m))
    return out


@settings(max_examples=60, deadline=None)
@given(
    data_len=st.integers(0, 40),
    command=st.sampled_from([RPL_MEASURED, 0xA0, 0x31, 0x20]),
    seed=st.integers(0, 2**32 - 1),
    role=st.sampled_from(["host", "sensor"]),
)
def test_whole_frames_is_what_feed_takes_whole(
    data_len: int, command: int, seed: int, role: str
) -> None:
    rng = np.random.default_rng(seed)
    data = rng.integers(0, 256, data_len).astype(np.uint8).tobytes()
    if role == "host":
        status = int(rng.integers(0, 256))
        frame = encode_frame(command | 0x80, data, address=0x80, status=status)
    else:
        frame = encode_frame(command & 0x7F, data, address=0x00)
    chunks = _mutations(frame, rng)
    rows = np.frombuffer(b"".join(chunks), np.uint8).reshape(len(chunks), len(frame))
    got = Lms2xxCodec(role).whole_frames(rows)  # type: ignore[arg-type]
    assert got.dtype == np.bool_ and got.shape == (len(chunks),)
    assert got.tolist() == [_fed_whole(c, role) for c in chunks]
    assert bool(got[0])  # the frame itself


@pytest.mark.parametrize("size", [0, 1, 4, 5, 6, 7])
def test_whole_frames_of_short_chunks(size: int) -> None:
    rng = np.random.default_rng(size)
    rows = rng.integers(0, 256, (6, size)).astype(np.uint8)
    rows[:, :1] = 0x02
    got = Lms2xxCodec("host").whole_frames(rows)
    assert got.tolist() == [_fed_whole(r.tobytes(), "host") for r in rows]
    assert Lms2xxCodec("host").whole_frames(np.zeros((0, 732), np.uint8)).shape == (0,)


def test_take_whole_frame_leaves_the_codec_as_feed_does() -> None:
    frames = [
        encode_frame(RPL_MEASURED, bytes(range(i, i + 20)), address=0x80, status=0x10)
        for i in range(4)
    ]
    # a stream with a garbage byte and a failed CRC first (the codec's counters move on)
    bad = bytearray(frames[1])
    bad[7] ^= 0xFF
    prefix = [b"\x55", bytes(bad)]
    fed, taken = Lms2xxCodec("host"), Lms2xxCodec("host")
    for chunk in prefix:
        assert fed.feed(chunk) == taken.feed(chunk)
    for frame in frames:
        events = fed.feed(frame)
        assert len(events) == 1 and isinstance(events[0], Telegram)
        assert taken.take_whole_frame(len(frame))
        assert _codec_state(fed) == _codec_state(taken)
    # bytes held: take_whole_frame declines and changes nothing; feed then judges the chunk
    half = frames[0][:9]
    assert fed.feed(half) == taken.feed(half) == []
    before = _codec_state(taken)
    assert not taken.take_whole_frame(len(frames[1]))
    assert _codec_state(taken) == before
    assert fed.feed(frames[1]) == taken.feed(frames[1])
    assert _codec_state(fed) == _codec_state(taken)


@settings(max_examples=40, deadline=None)
@given(k=st.integers(0, 12), n=st.integers(0, 50), seed=st.integers(0, 2**32 - 1))
def test_crc_rows_is_the_listing_per_row(k: int, n: int, seed: int) -> None:
    rows = np.random.default_rng(seed).integers(0, 256, (k, n)).astype(np.uint8)
    got = crc16_lms_rows(rows)
    assert got.dtype == np.int64 and got.shape == (k,)
    assert got.tolist() == [crc16_lms_reference(r.tobytes()) for r in rows]
    if n > 3:  # a view with strides (what slicing a recording's rows gives)
        sub = rows[:, 1:-1]
        assert crc16_lms_rows(sub).tolist() == [crc16_lms_reference(r.tobytes()) for r in sub]


def _measured_row(rng: np.random.Generator, n: int, unit: str) -> bytes:
    """A B0h frame of ``n`` random values (2 n + 10 bytes), random status and count bits."""
    words = rng.integers(0, 2**16, n).astype(np.uint16)
    return encode_measured_values(
        words,
        unit=unit,
        partial=int(rng.integers(0, 4)),
        interlaced=bool(rng.integers(0, 2)),
        status=int(rng.integers(0, 256)),
    )


@settings(max_examples=60, deadline=None)
@given(
    n=st.sampled_from([181, 361, 101, 401, 7]),
    mode=st.sampled_from([0x00, 0x01, 0x03, 0x06, 0x7F]),
    seed=st.integers(0, 2**32 - 1),
    k=st.integers(1, 12),
)
def test_frames_measured_scans_is_measured_scan_per_row(
    n: int, mode: int, seed: int, k: int
) -> None:
    rng = np.random.default_rng(seed)
    size = 2 * n + 10  # 8 bytes of frame, the count word, the values: no indices
    rows: list[bytes] = []
    for _ in range(k):
        kind = int(rng.integers(0, 6))
        unit = "mm" if kind == 1 else "cm"
        if kind == 2:  # one value fewer, with the two index bytes: the same length
            row = encode_measured_values(
                rng.integers(0, 2**16, n - 1).astype(np.uint16), unit="cm", indices=(3, 4)
            )
        elif kind == 3:  # another reply of the same length
            row = encode_frame(0xA0, bytes(size - 8), address=0x80, status=0)
        elif kind == 4:  # a count word that does not fit the length
            b = bytearray(_measured_row(rng, n, "cm"))
            b[5] ^= 0x04
            row = encode_frame(RPL_MEASURED, bytes(b[5:-3]), address=0x80, status=b[-3])
        else:
            row = _measured_row(rng, n, unit)
        assert len(row) == size
        rows.append(row)
    frames = np.frombuffer(b"".join(rows), np.uint8).reshape(k, size)
    assert Lms2xxCodec("host").whole_frames(frames).all()
    times = [float(t) for t in rng.uniform(0.0, 100.0, k)]
    got = frames_measured_scans(frames, times, mode)
    assert len(got) == k
    telegrams = []
    for row in rows:
        (event,) = Lms2xxCodec("host").feed(row)
        assert isinstance(event, Telegram)
        telegrams.append(event)

    def key(t: Telegram) -> tuple[int, int] | None:
        """(value count, unit bits) of a B0h reply whose count word fits its length."""
        count = t.data[0] | (t.data[1] << 8)
        n_values = count & COUNT_N_MASK
        fits = len(t.data) - 2 - 2 * n_values in (0, 2) and (count >> 14) in (0, 1)
        return (n_values, count >> 14) if t.command == RPL_MEASURED and fits else None

    first = next((key(t) for t in telegrams if key(t) is not None), None)
    for t, when, scan in zip(telegrams, times, got, strict=True):
        expected: Scan | None = None
        if t.command == RPL_MEASURED:
            try:
                expected = measured_scan(t, when, mode)
            except SelfProtectError:
                expected = None
        if expected is None:
            assert scan is None
        elif key(t) == first:
            assert scan is not None
            _same_scan(scan, expected)
        else:  # not like the first B0h row: left to measured_scan at its turn
            assert scan is None


def test_frames_measured_scans_of_nothing_and_of_tiny_rows() -> None:
    assert frames_measured_scans(np.zeros((0, 732), np.uint8), [], 0) == []
    tiny = np.frombuffer(encode_frame(RPL_MEASURED, b"\x00", address=0x80, status=0), np.uint8)
    assert frames_measured_scans(tiny.reshape(1, -1), [0.0], 0) == [None]
