"""``MavlinkCodec.dropped_frames`` (replay's read-ahead) against ``feed_datagram`` one by one:
a datagram it counts is one ``feed_datagram`` drops whole, and ``drop_datagram`` then leaves the
codec as ``feed_datagram`` would have."""

from __future__ import annotations

from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.autopilot.codec import MavlinkCodec
from companion.autopilot.session import HANDLED_MESSAGE_IDS, MavlinkSession
from companion.autopilot.settings import LinkSettings

_SENDER: Any = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
_V1: Any = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
_V1.WIRE_PROTOCOL_VERSION = "1.0"
_FRAMES = [
    _SENDER.heartbeat_encode(2, 12, 0, 0, 4).pack(_SENDER),
    _SENDER.attitude_encode(10, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0).pack(_SENDER),
    _SENDER.local_position_ned_encode(10, 1.0, 2.0, -3.0, 0.1, 0.0, 0.0).pack(_SENDER),
    _SENDER.sys_status_encode(0, 0, 0, 500, 12000, -1, 80, 0, 0, 0, 0, 0, 0).pack(_SENDER),
    _SENDER.highres_imu_encode(1, *([0.5] * 13), 0).pack(_SENDER),
    _SENDER.command_ack_encode(511, 0).pack(_SENDER),
    _SENDER.extended_sys_state_encode(0, 2).pack(_SENDER),
    _SENDER.global_position_int_encode(1, 2, 3, 4, 5, 6, 7, 8, 9).pack(_SENDER),
]
_KEEP = HANDLED_MESSAGE_IDS - {mavlink.MAVLINK_MSG_ID_ATTITUDE}  # replay's kind of set too


def _state(codec: MavlinkCodec) -> tuple[int, int, bytes, int, int]:
    mav = codec.mav
    return (
        codec.skipped_count,
        codec.bad_count,
        bytes(mav.buf[mav.buf_index :]),
        mav.expected_length,
        mav.total_receive_errors,
    )


def _datagram(picks: list[int], damage: list[tuple[int, int]], cut: int) -> bytes:
    data = bytearray(b"".join(_FRAMES[i] for i in picks))
    for where, value in damage:
        if data:
            data[where % len(data)] = value
    return bytes(data[: len(data) - cut] if cut < len(data) else data)


@settings(max_examples=300)
@given(
    st.lists(
        st.tuples(
            st.lists(st.sampled_from(range(len(_FRAMES))), max_size=4),
            st.lists(st.tuples(st.integers(0, 400), st.integers(0, 255)), max_size=2),
            st.integers(0, 3),
            st.booleans(),
        ),
        max_size=8,
    ),
    st.sampled_from([HANDLED_MESSAGE_IDS, _KEEP, None]),
)
def test_counted_datagrams_are_dropped_whole_and_leave_the_same_state(
    datagrams: list[tuple[list[int], list[tuple[int, int]], int, bool]],
    keep: frozenset[int] | None,
) -> None:
    data = [_datagram(p, d if dmg else [], c) for p, d, c, dmg in datagrams]
    ahead = MavlinkCodec(1, 1, keep_ids=keep)
    counts = ahead.dropped_frames(data)
    assert len(counts) == len(data)
    plain = MavlinkCodec(1, 1, keep_ids=keep)
    for datagram, frames in zip(data, counts, strict=True):
        plain.discard_partial()
        before = plain.skipped_count
        got = plain.feed_datagram(datagram)
        if frames:
            assert got == []
            assert plain.skipped_count - before == frames
            ahead.drop_datagram(frames)
        else:
            ahead.discard_partial()
            ahead.feed_datagram(datagram)
        assert _state(ahead) == _state(plain)
    if keep is None:
        assert not any(counts)


def test_telemetry_only_datagrams_are_counted_and_the_rest_are_not() -> None:
    att, lpn, heartbeat, imu = _FRAMES[1], _FRAMES[2], _FRAMES[0], _FRAMES[4]
    bad_crc = imu[:-1] + bytes([imu[-1] ^ 1])
    v1_imu = _V1.highres_imu_encode(1, *([0.5] * 13), 0).pack(_V1)
    codec = MavlinkCodec(1, 1, keep_ids=HANDLED_MESSAGE_IDS)
    counts = codec.dropped_frames(
        [imu, imu + _FRAMES[6], imu + heartbeat, bad_crc, imu + b"\x00", b"", v1_imu, att + lpn]
    )
    assert counts == [1, 2, 0, 0, 0, 0, 1, 0]
    assert codec.skipped_count == 0  # pure


def test_the_session_receives_a_dropped_datagram_as_it_would_receive_it() -> None:
    imu = _FRAMES[4]
    seen: list[tuple[str, float, bytes]] = []
    a = MavlinkSession(LinkSettings(), now_s=0.0, datagrams=True)
    b = MavlinkSession(LinkSettings(), now_s=0.0, datagrams=True)
    a.add_tap(lambda d, t, data: seen.append((d, t, data)))
    a.receive_dropped(imu, 1, 3.0)
    b.receive_data(imu, 3.0)
    assert seen == [("in", 3.0, imu)]
    assert a.codec.skipped_count == b.codec.skipped_count == 1
    assert a.stats == b.stats
    stream = MavlinkSession(LinkSettings(), now_s=0.0, datagrams=False)
    stream.receive_dropped(imu, 1, 3.0)  # a byte stream: parsed as receive_data parses it
    assert stream.codec.skipped_count == 0 and stream.stats.packets_in == 1
