"""The prebuilt SET_POSITION_TARGET_LOCAL_NED encoder makes pymavlink's bytes exactly."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from pymavlink.generator.mavcrc import x25crc_slow

from companion.autopilot.codec import MavlinkCodec, SigningSetup
from companion.autopilot.obstacles import ObstacleDistance
from companion.autopilot.session import (
    MSG_ID_SET_POSITION_TARGET_LOCAL_NED,
    MavlinkSession,
    encode_accel_setpoint_v2,
    encode_obstacle_distance_v2,
    frame_v2,
    mcrf4xx_crc,
)
from companion.autopilot.setpoints import setpoint_fields
from companion.autopilot.settings import LinkSettings

finite = st.floats(-1e6, 1e6)  # doubles: both round them to float32 alike


@given(st.binary(max_size=300), st.integers(0, 0xFFFF))
def test_crc_is_mavlinks_x25(data: bytes, start: int) -> None:
    slow = x25crc_slow()
    slow.crc = start
    slow.accumulate(data)
    assert mcrf4xx_crc(data, start) == slow.crc


@settings(max_examples=300)
@given(
    st.tuples(finite, finite, finite),
    st.integers(0, 0xFFFFFFFF),
    st.integers(0, 255),
    st.integers(0, 255),
    st.integers(0, 255),
    st.integers(1, 255),
    st.integers(0, 255),
)
def test_same_bytes_as_pymavlink(
    accel: tuple[float, float, float],
    boot_ms: int,
    seq: int,
    target_sys: int,
    target_comp: int,
    src_sys: int,
    src_comp: int,
) -> None:
    fields = setpoint_fields(
        np.array(accel), time_boot_ms=boot_ms, target_system=target_sys,
        target_component=target_comp,
    )  # fmt: skip
    mav = mavlink.MAVLink(None, srcSystem=src_sys, srcComponent=src_comp)
    mav.seq = seq
    expected = mavlink.MAVLink_set_position_target_local_ned_message(**fields).pack(mav)
    got = encode_accel_setpoint_v2(
        accel, time_boot_ms=boot_ms, target_system=target_sys, target_component=target_comp,
        seq=seq, system_id=src_sys, component_id=src_comp,
    )  # fmt: skip
    assert got == expected


def test_all_zero_payload_is_truncated_like_pymavlink() -> None:
    # All-zero tail bytes are dropped in MAVLink 2; an all-zero payload keeps one byte.
    fields = setpoint_fields(np.zeros(3), time_boot_ms=0, target_system=0, target_component=0)
    fields["coordinate_frame"] = 0
    fields["type_mask"] = 0
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=196)
    expected = mavlink.MAVLink_set_position_target_local_ned_message(**fields).pack(mav)
    crc_extra = mavlink.MAVLink_set_position_target_local_ned_message.crc_extra
    got = frame_v2(
        MSG_ID_SET_POSITION_TARGET_LOCAL_NED, crc_extra, bytes(53), seq=0, system_id=1,
        component_id=196,
    )  # fmt: skip
    assert got == expected
    assert got[1] == 1  # payload length


def _active_session(signing: SigningSetup | None = None) -> MavlinkSession:
    sess = MavlinkSession(LinkSettings(url="memory:x:0"), now_s=0.0, signing=signing)
    ap = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    px4_offboard = (6 << 16) | (0 << 24)  # PX4 custom mode: main mode 6 = OFFBOARD
    hb = mavlink.MAVLink_heartbeat_message(2, 12, 128 | 1, px4_offboard, 4, 3).pack(ap)
    sess.receive_data(hb, 0.0)
    sess.data_to_send()
    return sess


def test_session_setpoint_parses_and_sequence_numbers_advance() -> None:
    sess = _active_session()
    codec = MavlinkCodec(1, 1)
    seqs = []
    for i in range(3):
        sess._send_setpoint(np.array([0.5 * i, -1.0, 0.25]), 1.0 + i)
        (pkt,) = sess.data_to_send()
        (msg,) = codec.feed(pkt)
        assert msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
        assert math.isclose(msg.afx, 0.5 * i) and msg.afy == -1.0 and msg.afz == 0.25
        assert msg.type_mask == 3135 and msg.coordinate_frame == 1
        seqs.append(msg.get_seq())
    assert seqs[1] == (seqs[0] + 1) % 256 and seqs[2] == (seqs[1] + 1) % 256
    # other messages share the same sequence counter
    sess.status_text("x", 6, 5.0)  # type: ignore[arg-type]
    (pkt,) = sess.data_to_send()
    (msg,) = codec.feed(pkt)
    assert msg.get_seq() == (seqs[2] + 1) % 256


def test_signed_setpoints_still_signed() -> None:
    key = bytes(range(32))
    sess = _active_session(SigningSetup(key, 1.7e9))
    sess._send_setpoint(np.array([1.0, 0.0, 0.0]), 1.0)
    (pkt,) = sess.data_to_send()
    assert pkt[2] & 0x01  # incompat flag: signed
    assert len(pkt) == 10 + pkt[1] + 2 + 13


def test_out_taps_deferred_until_released() -> None:
    sess = _active_session()
    seen: list[tuple[str, float, bytes]] = []
    sess.add_tap(lambda d, t, data: seen.append((d, t, data)))
    sess._send_setpoint(np.array([1.0, 0.0, 0.0]), 2.0)
    packets = sess.data_to_send(defer_taps=True)
    assert len(packets) == 1 and seen == []
    sess.release_taps()
    assert seen == [("out", 2.0, packets[0])]
    sess._send_setpoint(np.array([1.0, 0.0, 0.0]), 3.0)
    packets = sess.data_to_send()  # default: taps first, as before
    assert seen[-1] == ("out", 3.0, packets[0]) and len(seen) == 2


@settings(max_examples=100)
@given(
    st.lists(st.integers(0, 0xFFFF), min_size=72, max_size=72),
    st.sampled_from([5.0, 2.5, 1.0, 0.5, 4.75]),
    st.floats(-180.0, 180.0),
    st.integers(0, 2**63),
    st.integers(0, 255),
)
def test_obstacle_distance_same_bytes_as_pymavlink(
    distances: list[int], inc: float, offset: float, time_usec: int, seq: int
) -> None:
    od = ObstacleDistance(
        distances_cm=np.array(distances, dtype=np.uint16), increment_deg=inc,
        angle_offset_deg=offset, min_distance_cm=10, max_distance_cm=8000,
    )  # fmt: skip
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=196)
    mav.seq = seq
    expected = mavlink.MAVLink_obstacle_distance_message(
        time_usec=time_usec, sensor_type=od.sensor_type, distances=distances,
        increment=int(inc) if float(inc).is_integer() and inc >= 1 else 0,
        min_distance=od.min_distance_cm, max_distance=od.max_distance_cm, increment_f=inc,
        angle_offset=offset, frame=od.frame,
    ).pack(mav)  # fmt: skip
    got = encode_obstacle_distance_v2(od, time_usec, seq=seq, system_id=1, component_id=196)
    assert got == expected


def test_session_obstacle_distance_parses() -> None:
    sess = _active_session()
    od = ObstacleDistance(
        distances_cm=np.arange(72, dtype=np.uint16) * 10, increment_deg=2.5,
        angle_offset_deg=-90.0, min_distance_cm=10, max_distance_cm=8000,
    )  # fmt: skip
    sess.publish_obstacles(od, 3.0)
    (pkt,) = sess.data_to_send()
    (msg,) = MavlinkCodec(1, 1).feed(pkt)
    assert msg.get_type() == "OBSTACLE_DISTANCE"
    assert list(msg.distances) == [10 * i for i in range(72)]
    assert msg.increment == 0 and msg.increment_f == 2.5 and msg.angle_offset == -90.0
    assert msg.time_usec == 3_000_000 and msg.frame == 12
