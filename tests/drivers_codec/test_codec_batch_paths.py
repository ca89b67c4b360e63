"""The shortcuts replay and the client take give what the general paths give.

- ``measured_scan(t, ...)`` is ``decode_reply(t).to_scan(...)``, errors included;
- ``EncoderDecoder.decode_rows`` is ``decode_frame`` per row, counters included;
- ``TiltHistory.add_reading`` is ``add`` of the sample with those fields.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from companion.errors import LocalUsageError, RemoteProtocolError
from drivers.encoder.frame import EncoderDecoder, EncoderFrameFormat, TiltSample
from drivers.encoder.history import TiltHistory, TiltHistoryConfig
from drivers.lms2xx.codec import Lms2xxCodec, Telegram
from drivers.lms2xx.constants import RPL_MEASURED, STATUS_OK
from drivers.lms2xx.measured import decode_range_words, default_angles_rad
from drivers.lms2xx.replies import decode_reply, encode_measured_values, measured_scan
from drivers.lms2xx.scan import Scan


def _telegram(frame: bytes) -> Telegram:
    events = Lms2xxCodec("host").feed(frame)
    assert len(events) == 1 and isinstance(events[0], Telegram)
    return events[0]


def _same_scan(a: Scan, b: Scan) -> None:
    assert np.array_equal(a.ranges_m, b.ranges_m, equal_nan=True)
    assert np.array_equal(a.codes, b.codes) and a.codes.dtype == b.codes.dtype
    assert a.angles_rad is b.angles_rad
    assert (a.unit, a.status, a.received_s, a.partial_scan, a.interlaced) == (
        b.unit,
        b.status,
        b.received_s,
        b.partial_scan,
        b.interlaced,
    )
    assert (a.scan_index, a.telegram_index) == (b.scan_index, b.telegram_index)


@settings(max_examples=60, deadline=None)
@given(
    n=st.sampled_from([181, 361, 101, 201, 401]),
    unit=st.sampled_from(["cm", "mm"]),
    mode=st.sampled_from([0x00, 0x01, 0x02, 0x03, 0x04, 0x05, 0x06]),
    partial=st.integers(0, 3),
    interlaced=st.booleans(),
    indices=st.none() | st.tuples(st.integers(0, 255), st.integers(0, 255)),
    seed=st.integers(0, 2**32 - 1),
)
def test_measured_scan_is_decode_reply_to_scan(
    n: int,
    unit: str,
    mode: int,
    partial: int,
    interlaced: bool,
    indices: tuple[int, int] | None,
    seed: int,
) -> None:
    words = np.random.default_rng(seed).integers(0, 2**16, n).astype(np.uint16)
    frame = encode_measured_values(
        words, unit=unit, partial=partial, interlaced=interlaced, indices=indices, status=0x12
    )
    t = _telegram(frame)
    mv = decode_reply(t)
    scan = measured_scan(t, 4.25, mode)
    _same_scan(scan, mv.to_scan(4.25, measuring_mode=mode))  # type: ignore[union-attr]
    # and each field from its own source (the scan is built positionally)
    range_m, codes = decode_range_words(words, unit=unit, measuring_mode=mode)
    assert np.array_equal(scan.ranges_m, range_m, equal_nan=True)
    assert np.array_equal(scan.codes, codes)
    expected_angles = default_angles_rad(n, partial_scan=partial, interlaced=interlaced)
    assert scan.angles_rad is expected_angles
    assert (scan.unit, scan.status, scan.received_s) == (unit, 0x12, 4.25)
    assert (scan.partial_scan, scan.interlaced) == (partial, interlaced)
    assert (scan.scan_index, scan.telegram_index) == (indices or (None, None))


@pytest.mark.parametrize(
    "data",
    [
        b"",
        b"\x01",
        b"\x05\x00\x01\x00",  # says 5 values, holds 1
        b"\x01\xc0\x00\x00",  # unit bits 11
        b"\x07\x00" + bytes(14),  # 7 values: no variant sends that many
    ],
)
def test_measured_scan_raises_what_the_general_path_raises(data: bytes) -> None:
    t = Telegram(0x80, RPL_MEASURED, data, STATUS_OK)
    with pytest.raises(RemoteProtocolError) as general:
        decode_reply(t).to_scan(0.0)  # type: ignore[union-attr]
    with pytest.raises(RemoteProtocolError) as fast:
        measured_scan(t, 0.0)
    assert str(fast.value) == str(general.value)


def test_measured_scan_refuses_other_telegrams() -> None:
    with pytest.raises(LocalUsageError):
        measured_scan(Telegram(0x80, 0xA0, b"\x00", STATUS_OK), 0.0)
    with pytest.raises(LocalUsageError):
        measured_scan(Telegram(0x00, RPL_MEASURED, b"\x00\x00", None), 0.0)


_FORMATS = [
    EncoderFrameFormat(),
    EncoderFrameFormat(bits=32, byte_order="big", signed=False, offset_byte=2, counter_byte=7),
    EncoderFrameFormat(
        arbitration_id=0x1ABCDE,
        is_extended_id=True,
        bits=16,
        byte_order="big",
        counter_byte=0,
        offset_byte=3,
        zero_offset_counts=-1234,
        scale_deg_per_count=0.0137,
        dlc=6,
    ),
    EncoderFrameFormat(counter_byte=2, zero_offset_counts=2**40, scale_deg_per_count=1e-9),
]


@settings(max_examples=80, deadline=None)
@given(
    fmt_index=st.integers(0, len(_FORMATS) - 1),
    seed=st.integers(0, 2**32 - 1),
    k=st.integers(0, 40),
    extra=st.integers(0, 3),
    first_counter=st.none() | st.integers(0, 255),
)
def test_decode_rows_is_decode_frame_per_row(
    fmt_index: int, seed: int, k: int, extra: int, first_counter: int | None
) -> None:
    fmt = _FORMATS[fmt_index]
    rng = np.random.default_rng(seed)
    data = rng.integers(0, 256, (k, fmt.dlc + extra)).astype(np.uint8)
    one, many = EncoderDecoder(fmt), EncoderDecoder(fmt)
    if first_counter is not None and fmt.counter_byte is not None:
        frame = bytearray(fmt.dlc)
        frame[fmt.counter_byte] = first_counter
        for d in (one, many):
            d.decode_frame(fmt.arbitration_id, fmt.is_extended_id, bytes(frame), 0.0)
    expected = [
        one.decode_frame(fmt.arbitration_id, fmt.is_extended_id, bytes(r), 1.0) for r in data
    ]
    got = many.decode_rows(fmt.arbitration_id, fmt.is_extended_id, data)
    assert got is not None and got.dtype == np.float64 and got.shape == (k,)
    assert [s.tilt_rad for s in expected if s is not None] == got.tolist()
    assert many.counters == one.counters
    assert many._last_counter == one._last_counter


def test_decode_rows_leaves_other_frames_to_decode_frame() -> None:
    fmt = EncoderFrameFormat(counter_byte=4)
    dec = EncoderDecoder(fmt)
    rows = np.zeros((3, 8), np.uint8)
    assert dec.decode_rows(fmt.arbitration_id + 1, False, rows) is None
    assert dec.decode_rows(fmt.arbitration_id, True, rows) is None
    assert dec.decode_rows(fmt.arbitration_id, False, rows[:, :4]) is None  # too short
    assert dec.counters.decoded == 0 and dec.counters.other_ids == 0
    big = EncoderDecoder(EncoderFrameFormat(zero_offset_counts=2**60))
    assert big.decode_rows(0x181, False, rows) is None


@settings(max_examples=50, deadline=None)
@example(steps=[(0.0, 0.0), (1.1125369292536007e-308, 0.0)])  # a subnormal step (was NaN)
@given(
    st.lists(
        st.tuples(
            st.floats(-1.0, 1.0),  # time steps, some backwards (out of order)
            st.floats(-math.pi, math.pi),
        ),
        max_size=60,
    )
)
def test_add_reading_is_add(steps: list[tuple[float, float]]) -> None:
    cfg = TiltHistoryConfig(capacity=16)
    a, b = TiltHistory(cfg), TiltHistory(cfg)
    t = 0.0
    for dt, tilt in steps:
        t += dt
        assert a.add(TiltSample(t, tilt)) == b.add_reading(t, tilt)
    assert (a.last, a.jumps, a.out_of_order, len(a)) == (b.last, b.jumps, b.out_of_order, len(b))
    q = np.linspace(-2.0, t + 1.0, 25)
    ta, oka = a.tilt_rad_at(q)
    tb, okb = b.tilt_rad_at(q)
    assert np.array_equal(ta, tb) and np.array_equal(oka, okb)
