"""The per-telegram fast paths give what the general paths give.

The codec's one-whole-frame-per-chunk path against the general path (a memoryview chunk always
takes it), the compiled CRC against the listing's loop and the table version, and the
whole-word LUTs of decode_range_words against the masked LUT path (any non-uint16 array).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.errors import LocalUsageError
from drivers.lms2xx.codec import Lms2xxCodec, Telegram, encode_frame
from drivers.lms2xx.constants import MEASURING_MODES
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


@pytest.mark.parametrize("mode", MEASURING_MODES)
@pytest.mark.parametrize("unit", ["cm", "mm"])
def test_whole_word_luts_equal_the_masked_path(mode: int, unit: str) -> None:
    rng = np.random.default_rng(mode)
    words = np.concatenate(
        [np.arange(0x10000, dtype=np.uint16), rng.integers(0, 0x10000, 500).astype(np.uint16)]
    )
    r_fast, c_fast = decode_range_words(words, unit=unit, measuring_mode=mode)
    r_gen, c_gen = decode_range_words(words.astype(np.int64), unit=unit, measuring_mode=mode)
    assert r_fast.dtype == np.float64 and c_fast.dtype == np.uint8
    assert np.array_equal(r_fast, r_gen, equal_nan=True)
    assert np.array_equal(c_fast, c_gen)
    assert r_fast.flags.writeable and c_fast.flags.writeable  # fresh arrays, not the LUTs
    big_endian = words.astype(">u2")  # not the native uint16: the masked path, same values
    r_be, c_be = decode_range_words(big_endian, unit=unit, measuring_mode=mode)
    assert np.array_equal(r_be, r_gen, equal_nan=True) and np.array_equal(c_be, c_gen)


def test_whole_word_luts_refuse_what_the_masked_path_refuses() -> None:
    words = np.zeros(3, dtype=np.uint16)
    with pytest.raises(LocalUsageError, match="measuring mode"):
        decode_range_words(words, unit="cm", measuring_mode=0x42)
    with pytest.raises(LocalUsageError, match="unit"):
        decode_range_words(words, unit="inch", measuring_mode=0x00)
