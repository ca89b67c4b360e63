"""Telemetry the mock streams: one encoder per message id, from a snapshot of the vehicle.

Encoders return pymavlink message objects; the vehicle packs them on the link they go out on (each
link has its own sequence numbers). Default intervals follow what PX4 streams on an onboard link.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_mock.autopilot.dynamics import GRAVITY_M_S2, Vec3, ned_from_body

EARTH_RADIUS_M = 6_378_137.0

MSG_HEARTBEAT = 0
MSG_SYS_STATUS = 1
MSG_ATTITUDE = 30
MSG_LOCAL_POSITION_NED = 32
MSG_GLOBAL_POSITION_INT = 33
MSG_HIGHRES_IMU = 105
MSG_AUTOPILOT_VERSION = 148
MSG_HOME_POSITION = 242
MSG_EXTENDED_SYS_STATE = 245
MSG_ODOMETRY = 331


@dataclass(frozen=True, slots=True)
class Snapshot:
    """Everything a telemetry message may report, at one instant."""

    time_s: float  # since boot
    position_ned_m: Vec3
    velocity_ned_m_s: Vec3
    accel_ned_m_s2: Vec3
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    rates_rad_s: tuple[float, float, float]
    autopilot: int
    base_mode: int
    custom_mode: int
    system_status: int
    landed_state: int
    home_lat_deg: float
    home_lon_deg: float
    home_alt_m: float

    @property
    def time_boot_ms(self) -> int:
        return int(self.time_s * 1000.0) & 0xFFFFFFFF

    @property
    def time_usec(self) -> int:
        return int(self.time_s * 1e6)


def quaternion_wxyz(roll_rad: float, pitch_rad: float, yaw_rad: float) -> list[float]:
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]


def lat_lon_from_ned(
    north_m: float, east_m: float, home_lat_deg: float, home_lon_deg: float
) -> tuple[float, float]:
    """Flat-earth offset from home: good to centimetres over the few hundred metres flown."""
    lat = home_lat_deg + math.degrees(north_m / EARTH_RADIUS_M)
    lon = home_lon_deg + math.degrees(
        east_m / (EARTH_RADIUS_M * math.cos(math.radians(home_lat_deg)))
    )
    return lat, lon


def heartbeat(mav: mavlink.MAVLink, s: Snapshot) -> Any:
    return mav.heartbeat_encode(
        mavlink.MAV_TYPE_QUADROTOR, s.autopilot, s.base_mode, s.custom_mode, s.system_status, 3
    )


def sys_status(mav: mavlink.MAVLink, s: Snapshot) -> Any:
    sensors = 0x1 | 0x2 | 0x4 | 0x8 | 0x20 | 0x8000  # gyro, accel, mag, baro, gps, motors
    return mav.sys_status_encode(
        sensors, sensors, sensors, 200, 16_000, 1_000, 90, 0, 0, 0, 0, 0, 0
    )


def attitude(mav: mavlink.MAVLink, s: Snapshot) -> Any:
    p, q, r = s.rates_rad_s
    return mav.attitude_encode(s.time_boot_ms, s.roll_rad, s.pitch_rad, s.yaw_rad, p, q, r)


def local_position_ned(mav: mavlink.MAVLink, s: Snapshot) -> Any:
    x, y, z = (float(v) for v in s.position_ned_m)
    vx, vy, vz = (float(v) for v in s.velocity_ned_m_s)
    return mav.local_position_ned_encode(s.time_boot_ms, x, y, z, vx, vy, vz)


# The two streams at tens of Hz, packed straight from the snapshot: the payload the message's
# own struct makes of the fields attitude() / local_position_ned() give it (all 4-byte fields,
# so wire order is definition order), without a pymavlink message object per message.
_ATTITUDE_STRUCT: struct.Struct = mavlink.MAVLink_attitude_message.unpacker
_LOCAL_POSITION_STRUCT: struct.Struct = mavlink.MAVLink_local_position_ned_message.unpacker


def attitude_payload(s: Snapshot) -> bytes:
    p, q, r = s.rates_rad_s
    return _ATTITUDE_STRUCT.pack(s.time_boot_ms, s.roll_rad, s.pitch_rad, s.yaw_rad, p, q, r)


def local_position_ned_payload(s: Snapshot) -> bytes:
    return _LOCAL_POSITION_STRUCT.pack(
        s.time_boot_ms, *s.position_ned_m.tolist(), *s.velocity_ned_m_s.tolist()
    )


def _global_position_int_fields(s: Snapshot) -> tuple[int, ...]:
    lat, lon = lat_lon_from_ned(
        float(s.position_ned_m[0]), float(s.position_ned_m[1]), s.home_lat_deg, s.home_lon_deg
    )
    rel_alt_m = -float(s.position_ned_m[2])
    heading_cdeg = round(math.degrees(s.yaw_rad) * 100.0) % 36000
    vx, vy, vz = (round(float(v) * 100.0) for v in s.velocity_ned_m_s)
    return (
        s.time_boot_ms,
        round(lat * 1e7),
        round(lon * 1e7),
        round((s.home_alt_m + rel_alt_m) * 1000.0),
        round(rel_alt_m * 1000.0),
        vx,
        vy,
        vz,
        heading_cdeg,
    )


def global_position_int(mav: mavlink.MAVLink, s: Snapshot) -> Any:
    return mav.global_position_int_encode(*_global_position_int_fields(s))


def extended_sys_state(mav: mavlink.MAVLink, s: Snapshot) -> Any:
    return mav.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED, s.landed_state)


# GLOBAL_POSITION_INT (10 Hz) and EXTENDED_SYS_STATE (5 Hz) packed the same way: their fields'
# definition order is their wire order too (sizes already descending)
_GLOBAL_POSITION_STRUCT: struct.Struct = mavlink.MAVLink_global_position_int_message.unpacker
_EXTENDED_SYS_STATE_STRUCT: struct.Struct = mavlink.MAVLink_extended_sys_state_message.unpacker


def global_position_int_payload(s: Snapshot) -> bytes:
    return _GLOBAL_POSITION_STRUCT.pack(*_global_position_int_fields(s))


def extended_sys_state_payload(s: Snapshot) -> bytes:
    return _EXTENDED_SYS_STATE_STRUCT.pack(mavlink.MAV_VTOL_STATE_UNDEFINED, s.landed_state)


def home_position(mav: mavlink.MAVLink, s: Snapshot) -> Any:
    return mav.home_position_encode(
        round(s.home_lat_deg * 1e7),
        round(s.home_lon_deg * 1e7),
        round(s.home_alt_m * 1000.0),
        0.0,
        0.0,
        0.0,
        [1.0, 0.0, 0.0, 0.0],
        0.0,
        0.0,
        0.0,
        s.time_usec,
    )


def _body_from_ned(s: Snapshot) -> Any:
    return ned_from_body(s.roll_rad, s.pitch_rad, s.yaw_rad).T


def odometry(mav: mavlink.MAVLink, s: Snapshot) -> Any:
    x, y, z = (float(v) for v in s.position_ned_m)
    # velocity in the child frame (body FRD), as the message definition asks
    v_body = _body_from_ned(s) @ s.velocity_ned_m_s
    p, q, r = s.rates_rad_s
    pose_cov = [math.nan] * 21
    pose_cov[0] = 0.0001  # first element finite: the upper-right triangle follows (mm-level truth)
    vel_cov = [math.nan] * 21
    vel_cov[0] = 0.0001
    return mav.odometry_encode(
        s.time_usec,
        mavlink.MAV_FRAME_LOCAL_NED,
        mavlink.MAV_FRAME_BODY_FRD,
        x,
        y,
        z,
        quaternion_wxyz(s.roll_rad, s.pitch_rad, s.yaw_rad),
        float(v_body[0]),
        float(v_body[1]),
        float(v_body[2]),
        p,
        q,
        r,
        pose_cov,
        vel_cov,
        0,
        mavlink.MAV_ESTIMATOR_TYPE_NAIVE,
        100,
    )


def highres_imu(mav: mavlink.MAVLink, s: Snapshot) -> Any:
    # an accelerometer measures specific force: acceleration minus gravity, in body axes
    specific_force_body = _body_from_ned(s) @ (
        s.accel_ned_m_s2 - np.array([0.0, 0.0, GRAVITY_M_S2])
    )
    p, q, r = s.rates_rad_s
    return mav.highres_imu_encode(
        s.time_usec,
        float(specific_force_body[0]),
        float(specific_force_body[1]),
        float(specific_force_body[2]),
        p,
        q,
        r,
        0.2,
        0.0,
        0.4,
        1013.25,
        0.0,
        s.home_alt_m - float(s.position_ned_m[2]),
        20.0,
        0x1FFF,
        0,
    )


Encoder = Callable[[mavlink.MAVLink, Snapshot], Any]

# msgid -> (encoder, default interval in seconds, streamed from boot)
FAST_PAYLOADS: dict[int, tuple[Callable[[Snapshot], bytes], int]] = {
    MSG_ATTITUDE: (attitude_payload, mavlink.MAVLink_attitude_message.crc_extra),
    MSG_LOCAL_POSITION_NED: (
        local_position_ned_payload,
        mavlink.MAVLink_local_position_ned_message.crc_extra,
    ),
    MSG_GLOBAL_POSITION_INT: (
        global_position_int_payload,
        mavlink.MAVLink_global_position_int_message.crc_extra,
    ),
    MSG_EXTENDED_SYS_STATE: (
        extended_sys_state_payload,
        mavlink.MAVLink_extended_sys_state_message.crc_extra,
    ),
}
"""Message id -> (payload from a snapshot, crc_extra): what the vehicle frames itself on an
unsigned link (:func:`sitl_mock.autopilot.fast_pack.pack_message` of the encoder's message gives
the same bytes)."""

STREAMS: dict[int, tuple[Encoder, float, bool]] = {
    MSG_HEARTBEAT: (heartbeat, 1.0, True),
    MSG_SYS_STATUS: (sys_status, 1.0, True),
    MSG_ATTITUDE: (attitude, 1.0 / 50.0, True),
    MSG_LOCAL_POSITION_NED: (local_position_ned, 1.0 / 30.0, True),
    MSG_GLOBAL_POSITION_INT: (global_position_int, 1.0 / 10.0, True),
    MSG_EXTENDED_SYS_STATE: (extended_sys_state, 1.0 / 5.0, True),
    MSG_HOME_POSITION: (home_position, 1.0 / 0.5, False),
    MSG_ODOMETRY: (odometry, 1.0 / 30.0, False),
    MSG_HIGHRES_IMU: (highres_imu, 1.0 / 50.0, False),
}
