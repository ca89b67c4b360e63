"""sitl_mock.autopilot.fast_pack: the same bytes as pymavlink's ``msg.pack`` for every message
the mock vehicle sends (telemetry streams, replies), whatever the field values."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_mock.autopilot import telemetry
from sitl_mock.autopilot.fast_pack import pack_message
from sitl_mock.autopilot.vehicle import MockVehicle, SigningConfig

floats = st.floats(min_value=-1e4, max_value=1e4, allow_nan=False, width=32)
speeds = st.floats(min_value=-300.0, max_value=300.0, allow_nan=False)  # cm/s in int16
angles = st.floats(min_value=-3.2, max_value=3.2, allow_nan=False)


def _mav(system_id: int = 1, component_id: int = 1, seq: int = 0) -> mavlink.MAVLink:
    mav = mavlink.MAVLink(None, system_id, component_id)
    mav.seq = seq
    return mav


def _snapshot(
    p: list[float], v: list[float], a: list[float], att: list[float]
) -> telemetry.Snapshot:
    return telemetry.Snapshot(
        time_s=abs(p[0]) + 0.123,
        position_ned_m=np.array(p),
        velocity_ned_m_s=np.array(v),
        accel_ned_m_s2=np.array(a),
        roll_rad=att[0],
        pitch_rad=att[1],
        yaw_rad=att[2],
        rates_rad_s=(att[0] * 2, -att[1], 0.0),
        autopilot=mavlink.MAV_AUTOPILOT_PX4,
        base_mode=mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        custom_mode=6 << 16,
        system_status=mavlink.MAV_STATE_ACTIVE,
        landed_state=mavlink.MAV_LANDED_STATE_IN_AIR,
        home_lat_deg=47.397742,
        home_lon_deg=8.545594,
        home_alt_m=488.0,
    )


@settings(max_examples=60, deadline=None)
@given(
    p=st.lists(floats, min_size=3, max_size=3),
    v=st.lists(speeds, min_size=3, max_size=3),
    a=st.lists(floats, min_size=3, max_size=3),
    att=st.lists(angles, min_size=3, max_size=3),
    seq=st.integers(0, 255),
    sysid=st.integers(1, 255),
)
def test_every_stream_packs_like_pymavlink(
    p: list[float], v: list[float], a: list[float], att: list[float], seq: int, sysid: int
) -> None:
    snap = _snapshot(p, v, a, att)
    for msgid, (encode, _, _) in telemetry.STREAMS.items():
        mav = _mav(sysid, 1, seq)
        msg = encode(mav, snap)
        assert pack_message(mav, msg) == msg.pack(mav), msgid


def test_replies_with_strings_arrays_and_zero_payloads_pack_like_pymavlink() -> None:
    mav = _mav(3, 7, 42)
    messages = [
        mav.statustext_encode(mavlink.MAV_SEVERITY_WARNING, b"Failsafe: offboard lost"),
        mav.statustext_encode(mavlink.MAV_SEVERITY_INFO, b""),
        mav.command_ack_encode(400, mavlink.MAV_RESULT_ACCEPTED, 0, 0, 255, 190),
        mav.param_value_encode(b"MAV_FWDEXTSP", 1.0, 6, 12, 3),
        mav.ping_encode(123456789, 5, 0, 0),
        mav.timesync_encode(0, 0),  # an all-zero payload keeps one byte
        mav.message_interval_encode(32, -1),
        mav.autopilot_version_encode(0x1234, 5, 0, 0, 0, [1] * 8, [0] * 8, [2] * 8, 0, 0, 9),
        mav.extended_sys_state_encode(0, 0),
    ]
    for msg in messages:
        assert pack_message(mav, msg) == msg.pack(mav), msg.get_type()


def test_nan_fields_pack_like_pymavlink() -> None:
    mav = _mav()
    msg = mav.attitude_encode(10, math.nan, math.inf, -math.inf, 0.0, -0.0, 1.5)
    assert pack_message(mav, msg) == msg.pack(mav)


def test_a_signed_link_still_signs() -> None:
    key = bytes(range(32))
    from sitl_mock.autopilot.from_scenario import vehicle_config_from_scenario
    from sitl_mock.scenario import load_scenario

    config = vehicle_config_from_scenario(load_scenario("head_on"), armed_in_mission=True)
    from dataclasses import replace

    config = replace(
        config,
        signing=SigningConfig(key=key, require_signed=True, unix_time_s=1.7e9, link_id=1),
    )
    vehicle = MockVehicle(config)
    vehicle.add_link("onboard")
    vehicle.step(0.01)
    frames = vehicle.messages_to_send("onboard")
    assert frames
    # MAVLink 2 signed: incompat flag 0x01 set and a 13-byte signature after the CRC
    assert all(f[0] == 0xFD and f[2] & 0x01 for f in frames)
    assert all(len(f) == 10 + f[1] + 2 + 13 for f in frames)


@settings(max_examples=60, deadline=None)
@given(
    p=st.lists(floats, min_size=3, max_size=3),
    v=st.lists(speeds, min_size=3, max_size=3),
    att=st.lists(angles, min_size=3, max_size=3),
    seq=st.integers(0, 255),
    sysid=st.integers(1, 255),
)
def test_fast_stream_payloads_frame_like_the_encoders(
    p: list[float], v: list[float], att: list[float], seq: int, sysid: int
) -> None:
    from companion.autopilot.session import frame_v2

    snap = _snapshot(p, v, [0.0, 0.0, 0.0], att)
    assert set(telemetry.FAST_PAYLOADS) <= set(telemetry.STREAMS)
    for msgid, (payload, crc_extra) in telemetry.FAST_PAYLOADS.items():
        mav = _mav(sysid, 1, seq)
        msg = telemetry.STREAMS[msgid][0](mav, snap)
        fast = frame_v2(msgid, crc_extra, payload(snap), seq=seq, system_id=sysid, component_id=1)
        assert fast == pack_message(mav, msg) == msg.pack(mav), msgid


def test_every_landed_state_and_a_standing_vehicle_frame_like_the_encoders() -> None:
    # zeros at the payload's end are trimmed in MAVLink 2 (landed state 0, a vehicle at rest
    # at home heading north): the fast payloads must frame as pymavlink does there too
    from dataclasses import replace

    from companion.autopilot.session import frame_v2

    assert {33, 245} <= set(telemetry.FAST_PAYLOADS)
    base = _snapshot([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    for landed in range(5):
        snap = replace(base, landed_state=landed)
        for msgid, (payload, crc_extra) in telemetry.FAST_PAYLOADS.items():
            mav = _mav(7, 1, landed)
            msg = telemetry.STREAMS[msgid][0](mav, snap)
            fast = frame_v2(
                msgid, crc_extra, payload(snap), seq=landed, system_id=7, component_id=1
            )
            assert fast == msg.pack(mav), (msgid, landed)
