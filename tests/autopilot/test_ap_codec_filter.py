"""``MavlinkCodec.feed_datagram``: frames we do not handle are dropped unparsed, the rest is
exactly what pymavlink would have given."""

from __future__ import annotations

from typing import Any

from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.autopilot.codec import MavlinkCodec
from companion.autopilot.session import HANDLED_MESSAGE_IDS

_SENDER: Any = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)


def _frames(mav: Any) -> list[bytes]:
    return [
        mav.heartbeat_encode(2, 12, 0, 0, 4).pack(mav),
        mav.attitude_encode(10, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0).pack(mav),
        mav.local_position_ned_encode(10, 1.0, 2.0, -3.0, 0.1, 0.0, 0.0).pack(mav),
        mav.sys_status_encode(0, 0, 0, 500, 12000, -1, 80, 0, 0, 0, 0, 0, 0).pack(mav),
        mav.highres_imu_encode(1, *([0.5] * 13), 0).pack(mav),
        mav.command_ack_encode(511, 0).pack(mav),
        mav.extended_sys_state_encode(0, 2).pack(mav),
    ]


_FRAMES = _frames(_SENDER)


def _summary(msgs: list[Any]) -> list[tuple[str, bytes]]:
    return [(m.get_type(), bytes(m.get_msgbuf())) for m in msgs]


def _kept(msgs: list[Any]) -> list[Any]:
    return [m for m in msgs if m.get_msgId() in HANDLED_MESSAGE_IDS]


@given(
    st.lists(st.sampled_from(range(len(_FRAMES))), max_size=10),
    st.binary(max_size=6),
    st.booleans(),
)
def test_filtered_datagram_gives_the_handled_messages(
    picks: list[int], noise: bytes, noise_first: bool
) -> None:
    body = b"".join(_FRAMES[i] for i in picks)
    data = noise + body if noise_first else body + noise
    plain = MavlinkCodec(1, 1)
    filtered = MavlinkCodec(1, 1, keep_ids=HANDLED_MESSAGE_IDS)
    want = _kept(plain.feed_whole(data))  # (a datagram: a frame never continues past it)
    got = filtered.feed_datagram(data)
    assert _summary(got) == _summary(want)
    assert all(m.get_msgId() in HANDLED_MESSAGE_IDS for m in got)
    if not noise:  # trailing noise leaves the last frame to pymavlink (no marker after it)
        expected_skips = sum(
            1 for i in picks if _FRAMES[i][7] | (_FRAMES[i][8] << 8) not in HANDLED_MESSAGE_IDS
        )
        assert filtered.skipped_count == expected_skips


def test_a_frame_with_a_wrong_length_is_not_skipped_blindly() -> None:
    imu, heartbeat = _FRAMES[4], _FRAMES[0]
    broken = imu[:1] + bytes([imu[1] - 3]) + imu[2:]  # claims 3 bytes less than it has
    codec = MavlinkCodec(1, 1, keep_ids=HANDLED_MESSAGE_IDS)
    got = codec.feed_datagram(broken + heartbeat)
    assert codec.skipped_count == 0  # no marker after the claimed end: left to pymavlink
    assert [m.get_type() for m in got] == ["HEARTBEAT"]


def test_a_corrupt_length_that_swallows_a_heartbeat_is_caught_by_the_crc() -> None:
    """SYS_STATUS's length byte hit so that its claimed end is the datagram's: skipping it on
    its length alone would drop the HEARTBEAT behind it (a pilot's mode change seen a second
    late). Its CRC fails, so pymavlink resyncs and the HEARTBEAT comes through."""
    sys_status, heartbeat = _FRAMES[3], _FRAMES[0]
    broken = bytearray(sys_status)
    broken[1] = len(sys_status) - 12 + len(heartbeat)  # 12: MAVLink 2 header + CRC
    codec = MavlinkCodec(1, 1, keep_ids=HANDLED_MESSAGE_IDS)
    got = codec.feed_datagram(bytes(broken) + heartbeat)
    assert [m.get_type() for m in got] == ["HEARTBEAT"]
    assert codec.skipped_count == 0


@given(
    st.lists(st.sampled_from(range(len(_FRAMES))), min_size=2, max_size=5),
    st.integers(0, 4),
    st.integers(1, 9),
    st.integers(0, 255),
)
def test_one_corrupt_header_byte_never_costs_a_message_pymavlink_keeps(
    picks: list[int], which: int, at: int, value: int
) -> None:
    frames = [bytearray(_FRAMES[i]) for i in picks]
    frames[which % len(frames)][at] = value
    data = b"".join(bytes(f) for f in frames)
    want = [m.get_type() for m in _kept(MavlinkCodec(1, 1).feed(data))]
    got = [
        m.get_type() for m in MavlinkCodec(1, 1, keep_ids=HANDLED_MESSAGE_IDS).feed_datagram(data)
    ]
    for kind in set(want):
        assert got.count(kind) >= want.count(kind), (want, got)


@given(st.binary(max_size=300))
def test_garbage_datagrams_never_raise(data: bytes) -> None:
    codec = MavlinkCodec(1, 1, keep_ids=HANDLED_MESSAGE_IDS)
    for m in codec.feed_datagram(data):
        assert m.get_msgId() in HANDLED_MESSAGE_IDS


def _same_message(a: Any, b: Any) -> None:
    assert type(a) is type(b)
    assert a.to_dict() == b.to_dict()
    assert (a.get_srcSystem(), a.get_srcComponent(), a.get_seq()) == (
        b.get_srcSystem(),
        b.get_srcComponent(),
        b.get_seq(),
    )
    assert bytes(a.get_msgbuf()) == bytes(b.get_msgbuf())
    assert a.get_crc() == b.get_crc()
    assert a.get_header().incompat_flags == b.get_header().incompat_flags


@given(
    st.lists(st.sampled_from(range(len(_FRAMES))), max_size=8),
    st.floats(-1e6, 1e6, width=32),
    st.integers(0, 255),
)
def test_fast_telemetry_decoding_matches_pymavlink(
    picks: list[int], value: float, seq: int
) -> None:
    sender: Any = mavlink.MAVLink(None, srcSystem=3, srcComponent=1)
    sender.seq = seq
    extra = [
        sender.attitude_encode(7, value, 0.0, -value, 0.0, 0.0, 0.0).pack(sender),
        sender.local_position_ned_encode(9, 0.0, 0.0, 0.0, value, 0.0, 0.0).pack(sender),  # zeros
    ]
    frames = [_FRAMES[i] for i in picks] + extra
    data = b"".join(frames)
    want = _kept(MavlinkCodec(1, 1).feed(data))
    got = MavlinkCodec(1, 1, keep_ids=HANDLED_MESSAGE_IDS).feed_datagram(data)
    assert len(got) == len(want)
    for a, b in zip(got, want, strict=True):
        _same_message(a, b)


def test_fast_decoding_leaves_a_bad_crc_to_pymavlink() -> None:
    frame = bytearray(_FRAMES[1])  # ATTITUDE
    frame[-1] ^= 0xFF
    codec = MavlinkCodec(1, 1, keep_ids=HANDLED_MESSAGE_IDS)
    plain = MavlinkCodec(1, 1)
    data = bytes(frame) + _FRAMES[0]
    assert [m.get_type() for m in codec.feed_datagram(data)] == ["HEARTBEAT"]
    assert [m.get_type() for m in plain.feed(data)] == ["HEARTBEAT"]
    assert codec.bad_count == plain.bad_count > 0  # counted as pymavlink counts it
