"""The receive path's shortcuts: the CRC over the bit-reversed datagram equals the plain one,
and ``discard_partial`` with nothing held changes nothing."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.autopilot.codec import (
    _CRC_EXTRA_BYTE,
    _REV8,
    MavlinkCodec,
    _crc_ok,
    _crc_ok_rev,
    mcrf4xx_crc,
)

_IDS = sorted(mavlink.mavlink_map)


@given(
    st.sampled_from([*_IDS, 0xFFFFFF]),
    st.binary(max_size=60),
    st.binary(max_size=5),
    st.binary(max_size=5),
    st.integers(-1, 10_000),
)
def test_reversed_crc_equals_the_plain_one(
    msg_id: int, payload: bytes, before: bytes, after: bytes, flip: int
) -> None:
    head = bytes([0xFD, len(payload), 0, 0, 7, 1, 1, msg_id & 0xFF, (msg_id >> 8) & 0xFF])
    body = head + bytes([msg_id >> 16]) + payload
    crc = mcrf4xx_crc(body[1:] + _CRC_EXTRA_BYTE.get(msg_id, b"\x00"))
    data = bytearray(before + body + crc.to_bytes(2, "little") + after)
    if flip >= 0:  # a bit hit by noise somewhere
        data[flip % len(data)] ^= 1 << (flip % 8)
    frame = bytes(data)
    i, end = len(before), len(before) + len(body) + 2
    rev = memoryview(frame.translate(_REV8))
    plain = _crc_ok(frame, i, end, msg_id, signed=False)
    assert _crc_ok_rev(rev, i, end, msg_id, signed=False) == plain
    if flip < 0 and msg_id in _CRC_EXTRA_BYTE:
        assert plain  # the test builds good frames: the comparison is not all False
    assert not _crc_ok_rev(rev, i, end, msg_id, signed=True)  # pymavlink judges signed ones


def test_discard_partial_counts_a_cut_frame_and_nothing_else() -> None:
    sender = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    frame = sender.heartbeat_encode(2, 12, 0, 0, 4).pack(sender)
    codec = MavlinkCodec(255, 190)
    assert codec.discard_partial() == 0 and codec.bad_count == 0  # nothing held
    assert codec.feed(frame[:9]) == []
    assert codec.discard_partial() == 9 and codec.bad_count == 1
    assert codec.discard_partial() == 0 and codec.bad_count == 1
    (msg,) = codec.feed(frame)  # the state is clean again
    assert msg.get_type() == "HEARTBEAT"
