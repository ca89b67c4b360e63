"""The per-telegram fast paths give what the general paths give.

The codec's one-whole-frame-per-chunk path against the general path (a memoryview chunk always
takes it), the compiled CRC against the listing's loop and the table version, and
decode_range_words' compiled pass against the plain numpy form of the same maths (mask, code
LUT, value * scale, NaN at special values).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from companion.errors import LocalUsageError
from drivers.lms2xx.codec import Lms2xxCodec, Telegram, encode_frame
from drivers.lms2xx.constants import MEASURING_MODES, special_values, value_mask
from drivers.lms2xx.crc import crc16_lms_array, crc16_lms_reference
from drivers.lms2xx.measured import decode_range_words

_reply = st.builds(
    lambda cmd, data, status: encode_frame(cmd, data, address=0x80, status=status),
    st.sampled_from([0xB0, 0xA0, 0xB1, 0x90]),
    st.binary(max_size=40),
    st.integers(0, 255),
)


def _damage(frame: bytes, how: int, at: int) -> bytes:
    if how == 0:
        return frame
    if how == 1:  # one bit flipped somewhere
        b = bytearray(frame)
        b[at % len(b)] ^= 1 << (at % 8)
        return bytes(b)
    if how == 2:  # cut short
        return frame[: max(1, at % len(frame))]
    return bytes([0x06, 0x15, 0x41])[: 1 + at % 3] + frame  # ACK/NAK/garbage in front


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(_reply, st.integers(0, 3), st.integers(0, 10_000)), max_size=12))
def test_whole_frame_chunks_equal_the_general_path(
    items: list[tuple[bytes, int, int]],
) -> None:
    chunks = [_damage(f, how, at) for f, how, at in items]
    fast, general = Lms2xxCodec("host"), Lms2xxCodec("host")
    for chunk in chunks:
        assert fast.feed(chunk) == general.feed(memoryview(chunk))
        assert (fast.buffered, fast.awaiting) == (general.buffered, general.awaiting)
    assert fast.stats == general.stats


def test_fast_path_handles_a_whole_good_frame_and_leaves_nothing() -> None:
    frame = encode_frame(0xB0, bytes(range(40)), address=0x80, status=0x10)
    codec = Lms2xxCodec("host")
    (event,) = codec.feed(frame)
    assert isinstance(event, Telegram)
    assert (event.command, event.data, event.status) == (0xB0, bytes(range(40)), 0x10)
    assert codec.buffered == 0 and codec.awaiting == 1 and codec.stats.telegrams == 1
    bad = bytearray(frame)
    bad[-1] ^= 0xFF  # wrong CRC: counted, never raised
    events = codec.feed(bytes(bad))
    assert codec.stats.crc_failures == 1 and codec.stats.telegrams == 1
    assert sum(getattr(e, "count", 0) for e in events) == len(frame)


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=900))
def test_compiled_crc_equals_the_listing(data: bytes) -> None:
    expected = crc16_lms_reference(data)
    readonly = np.frombuffer(data, dtype=np.uint8)
    assert crc16_lms_array(readonly) == expected
    assert crc16_lms_array(readonly.copy()) == expected  # writable
    assert crc16_lms_array(readonly.astype(np.int64)) == expected  # converted to bytes
    if len(data) > 2:  # a strided view: made contiguous first
        assert crc16_lms_array(readonly[::2]) == crc16_lms_reference(data[::2])


def _plain_decode(words: np.ndarray, unit: str, mode: int) -> tuple[np.ndarray, np.ndarray]:
    """The maths written out in numpy: the range bits, their special code, metres or NaN."""
    masked = np.asarray(words).astype(np.int64) & value_mask(mode)
    codes = np.zeros(masked.shape, dtype=np.uint8)
    for raw, code in special_values(mode).items():
        codes[masked == raw] = code
    scale = {"cm": 0.01, "mm": 0.001}[unit]
    range_m = np.where(codes == 0, masked.astype(np.float64) * scale, np.nan)
    return range_m, codes


@pytest.mark.parametrize("mode", MEASURING_MODES)
@pytest.mark.parametrize("unit", ["cm", "mm"])
def test_compiled_decode_equals_the_plain_maths(mode: int, unit: str) -> None:
    rng = np.random.default_rng(mode)
    words = np.concatenate(
        [np.arange(0x10000, dtype=np.uint16), rng.integers(0, 0x10000, 500).astype(np.uint16)]
    )
    want_r, want_c = _plain_decode(words, unit, mode)
    r, c = decode_range_words(words, unit=unit, measuring_mode=mode)
    assert r.dtype == np.float64 and c.dtype == np.uint8
    assert np.array_equal(r, want_r, equal_nan=True)  # bit for bit: the same product
    assert np.array_equal(c, want_c)
    assert r.flags.writeable and c.flags.writeable  # fresh arrays
    # a read-only buffer view (what decode_measured makes), another dtype, a big-endian view,
    # a 2-D array: the same values
    ro = np.frombuffer(words.tobytes(), np.uint16)
    variants: list[NDArray[Any]] = [ro, words.astype(np.int64), words.astype(">u2")]
    for variant in variants:
        rv, cv = decode_range_words(variant, unit=unit, measuring_mode=mode)
        assert np.array_equal(rv, want_r, equal_nan=True) and np.array_equal(cv, want_c)
    r2, c2 = decode_range_words(words[:400].reshape(20, 20), unit=unit, measuring_mode=mode)
    assert r2.shape == (20, 20) and np.array_equal(r2.ravel(), want_r[:400], equal_nan=True)
    assert np.array_equal(c2.ravel(), want_c[:400])


@pytest.mark.parametrize("n", [0, 1])
def test_compiled_decode_of_empty_and_one_word(n: int) -> None:
    words = np.full(n, 0x1FFF, dtype=np.uint16)  # 8191: no echo in the default mode
    r, c = decode_range_words(words, unit="cm", measuring_mode=0)
    assert r.shape == (n,) and c.shape == (n,)
    want_r, want_c = _plain_decode(words, "cm", 0)
    assert np.array_equal(r, want_r, equal_nan=True) and np.array_equal(c, want_c)
    if n:
        assert np.isnan(r[0]) and c[0] != 0


def test_whole_word_luts_refuse_what_the_masked_path_refuses() -> None:
    words = np.zeros(3, dtype=np.uint16)
    with pytest.raises(LocalUsageError, match="measuring mode"):
        decode_range_words(words, unit="cm", measuring_mode=0x42)
    with pytest.raises(LocalUsageError, match="unit"):
        decode_range_words(words, unit="inch", measuring_mode=0x00)


@pytest.mark.parametrize("dtype", [np.int8, np.uint8, np.int16])
def test_small_integer_words_decode_as_their_values(dtype: Any) -> None:
    """A tool's small-integer array is masked as uint16 (numpy 2 would refuse a Python-int
    mask that does not fit the array's dtype)."""
    words = np.array([5, 100, 127], dtype=dtype)
    r, c = decode_range_words(words, unit="cm", measuring_mode=0)
    assert r.tolist() == [0.05, 1.0, 1.27] and c.tolist() == [0, 0, 0]
