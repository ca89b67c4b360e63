"""Autopilot link: parse and encode rates, OBSTACLE_DISTANCE binning, and the time from a
protection command to the bytes on the transport (in-memory, no sockets)."""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.autopilot import LinkSettings, MavlinkSession, obstacle_bins_from_bearings
from companion.autopilot.codec import MavlinkCodec, SigningSetup


def _rate(n: int, seconds: float) -> float:
    return n / seconds if seconds > 0 else math.inf


def main() -> None:
    ap: Any = mavlink.MAVLink(None, 1, 1)
    n = 5000
    # (each datagram's telemetry newer than the last, as a vehicle sends it: the session drops
    # a LOCAL_POSITION_NED or ATTITUDE whose time_boot_ms is not newer than its stream's last)
    datagrams = [
        b"".join(
            bytes(m.pack(ap))
            for m in (
                mavlink.MAVLink_heartbeat_message(2, 12, 129, 4 << 16 | 4 << 24, 4, 3),
                mavlink.MAVLink_local_position_ned_message(10 * i, 1.0, 2.0, -10.0, 1.0, 0.0, 0.0),
                mavlink.MAVLink_attitude_message(10 * i, 0.01, 0.02, 0.5, 0.0, 0.0, 0.0),
            )
        )
        for i in range(n)
    ]
    sess = MavlinkSession(LinkSettings(url="udpin:0.0.0.0:0"), now_s=0.0, datagrams=True)
    t0 = time.perf_counter()
    for i, telemetry in enumerate(datagrams):
        sess.receive_data(telemetry, i * 0.01)
    dt = time.perf_counter() - t0
    parse_rate = _rate(3 * n, dt)
    print(
        f"session receive (HEARTBEAT+LOCAL_POSITION_NED+ATTITUDE): {parse_rate:,.0f} msg/s "
        f"(target >= 20,000: the autopilot sends ~100/s)"
    )

    signer = MavlinkCodec(1, 196, SigningSetup(bytes(range(32)), time.time()))
    plain = MavlinkCodec(1, 196)
    sp = mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, 1, 3135, 0, 0, 0, 0, 0, 0, 1.0, 2.0, 0.0, 0, 0
    )
    for name, codec in (("unsigned", plain), ("signed", signer)):
        t0 = time.perf_counter()
        for _ in range(n):
            codec.encode(sp)
        us = (time.perf_counter() - t0) / n * 1e6
        print(f"encode SET_POSITION_TARGET_LOCAL_NED ({name}): {us:.1f} us (target <= 100 us)")

    angles = np.deg2rad(np.linspace(-90.0, 90.0, 361))
    ranges = 5.0 + 20.0 * np.random.default_rng(1).random(361)
    t0 = time.perf_counter()
    reps = 2000
    for _ in range(reps):
        obstacle_bins_from_bearings(
            angles,
            ranges,
            fov_min_rad=-math.pi / 2,
            fov_max_rad=math.pi / 2,
            min_range_m=0.2,
            max_range_m=80.0,
        )
    us = (time.perf_counter() - t0) / reps * 1e6
    print(f"OBSTACLE_DISTANCE bins from 361 beams: {us:.0f} us (target <= 1000 us at 75 Hz)")

    # Command to bytes: a takeover ACTIVE on ArduPilot, then send_acceleration -> data_to_send.
    s2 = MavlinkSession(LinkSettings(url="udpin:0.0.0.0:0"), now_s=0.0, datagrams=True)
    hb = bytes(mavlink.MAVLink_heartbeat_message(2, 3, 129, 4, 4, 3).pack(ap))
    s2.receive_data(hb, 0.0)
    s2.request_takeover(0.0)
    s2.data_to_send()
    lat = []
    for i in range(n):
        now = 0.001 * i
        if i % 100 == 0:
            s2.receive_data(hb, now)
        t0 = time.perf_counter()
        s2.send_acceleration((0.0, 1.0, 0.0), now)
        s2.data_to_send()
        lat.append(time.perf_counter() - t0)
    p50, p99 = np.percentile(np.array(lat) * 1e6, [50, 99])
    print(f"send_acceleration -> packet: p50 {p50:.0f} us, p99 {p99:.0f} us (target p99 <= 500 us)")
