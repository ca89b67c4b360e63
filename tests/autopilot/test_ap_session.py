"""MavlinkSession in memory on a simulated clock, against a minimal scripted autopilot."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.autopilot.codec import MavlinkCodec, SigningSetup
from companion.autopilot.obstacles import obstacle_bins_from_bearings
from companion.autopilot.session import MavlinkSession
from companion.autopilot.setpoints import AccelLimits
from companion.autopilot.settings import LinkSettings
from companion.autopilot.state import PoseHistory, pose_from_telemetry
from companion.autopilot.takeover import TakeoverPhase, TakeoverTimings
from companion.types import PoseSample

PX4_MISSION = (4 << 16) | (4 << 24)
PX4_OFFBOARD = 6 << 16


class ScriptedAutopilot:
    """Just enough of an autopilot: heartbeats, telemetry, COMMAND_ACK, DO_SET_MODE."""

    def __init__(self, autopilot: int = 12, custom_mode: int = PX4_MISSION) -> None:
        self.mav: Any = mavlink.MAVLink(None, 1, 1)
        self.rx: Any = mavlink.MAVLink(None, 1, 1)
        self.autopilot = autopilot
        self.custom_mode = custom_mode
        self.armed = True
        self.received: list[Any] = []
        self.ack_result = 0

    def heartbeat(self) -> bytes:
        base = 1 | (128 if self.armed else 0)
        return bytes(
            mavlink.MAVLink_heartbeat_message(2, self.autopilot, base, self.custom_mode, 4, 3).pack(
                self.mav
            )
        )

    def telemetry(self, x: float, t_ms: int) -> bytes:
        a = mavlink.MAVLink_local_position_ned_message(t_ms, x, 0.0, -10.0, 1.0, 0.0, 0.0)
        b = mavlink.MAVLink_attitude_message(t_ms, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0)
        return bytes(a.pack(self.mav)) + bytes(b.pack(self.mav))

    def feed(self, packets: list[bytes]) -> bytes:
        out = b""
        for p in packets:
            for m in self.rx.parse_buffer(p) or []:
                self.received.append(m)
                if m.get_type() == "COMMAND_LONG":
                    if m.command == 176 and self.ack_result == 0:
                        if self.autopilot == 12:
                            self.custom_mode = (int(m.param2) << 16) | (int(m.param3) << 24)
                        else:
                            self.custom_mode = int(m.param2)
                    ack = mavlink.MAVLink_command_ack_message(
                        m.command, self.ack_result, 0, 0, m.get_srcSystem(), m.get_srcComponent()
                    )
                    out += bytes(ack.pack(self.mav))
        return out

    def of_type(self, name: str) -> list[Any]:
        return [m for m in self.received if m.get_type() == name]


def run(
    sess: MavlinkSession,
    ap: ScriptedAutopilot,
    t0: float,
    t1: float,
    dt: float = 0.01,
    heartbeat_every: float = 0.1,
) -> float:
    t = t0
    next_hb = t0
    while t < t1:
        if heartbeat_every > 0 and t >= next_hb:
            sess.receive_data(ap.heartbeat() + ap.telemetry(t, int(t * 1000)), t)
            next_hb = t + heartbeat_every
        sess.poll(t)
        reply = ap.feed(sess.data_to_send())
        if reply:
            sess.receive_data(reply, t)
        t += dt
    return t


def make(
    kind: int = 12, mode: int = PX4_MISSION, **kw: Any
) -> tuple[MavlinkSession, ScriptedAutopilot]:
    settings = LinkSettings(url="memory:x:0", takeover=TakeoverTimings(holdoff_s=2.0), **kw)
    return MavlinkSession(settings, now_s=0.0), ScriptedAutopilot(kind, mode)


def test_identity_streams_and_state() -> None:
    sess, ap = make()
    run(sess, ap, 0.0, 1.5)
    hbs = ap.of_type("HEARTBEAT")
    assert len(hbs) == 2 and hbs[0].type == 18 and hbs[0].autopilot == 8
    assert all(m.get_srcComponent() == 196 for m in ap.received)
    intervals = {int(m.param1): m.param2 for m in ap.of_type("COMMAND_LONG") if m.command == 511}
    assert intervals == {32: pytest.approx(20000.0), 30: pytest.approx(20000.0)}
    assert sess.stream_status == {32: "accepted", 30: "accepted"}
    st = sess.state
    assert st is not None and st.mode_name == "AUTO.MISSION" and st.armed
    assert st.pose is not None and st.pose.yaw_rad == pytest.approx(0.5)
    assert len(sess.poses) > 10 and sess.heartbeat_age_s(1.5) == pytest.approx(0.1, abs=0.02)


def test_px4_keepalive_takeover_fresh_commands_and_restore() -> None:
    sess, ap = make(command_hold_s=0.3)
    t = run(sess, ap, 0.0, 1.0)
    keepalive = ap.of_type("SET_POSITION_TARGET_LOCAL_NED")
    assert len(keepalive) >= 15  # ~20 Hz zero stream outside OFFBOARD
    assert all(m.type_mask == 3135 and m.coordinate_frame == 1 and m.afx == 0.0 for m in keepalive)
    sess.request_takeover(t)
    t = run(sess, ap, t, t + 0.3)
    assert sess.takeover_phase is TakeoverPhase.ACTIVE
    n0 = len(ap.of_type("SET_POSITION_TARGET_LOCAL_NED"))
    t = run(sess, ap, t, t + 0.5)
    # In OFFBOARD with no fresh command: nothing at all (no zero keep-alive either).
    assert len(ap.of_type("SET_POSITION_TARGET_LOCAL_NED")) == n0
    assert sess.send_acceleration([1.0, 0.0, 0.0], t)
    t = run(sess, ap, t, t + 0.6)
    sent = ap.of_type("SET_POSITION_TARGET_LOCAL_NED")[n0:]
    # One immediate send plus repeats at 20 Hz for command_hold_s only.
    assert 4 <= len(sent) <= 9 and all(m.afx == 1.0 for m in sent)
    sess.request_hand_back(t)
    run(sess, ap, t, t + 0.4)
    assert sess.takeover_phase is TakeoverPhase.IDLE
    modes = [(m.param1, m.param2, m.param3) for m in ap.of_type("COMMAND_LONG") if m.command == 176]
    assert modes[0] == (1.0, 6.0, 0.0) and modes[-1] == (1.0, 4.0, 4.0)
    assert ap.custom_mode == PX4_MISSION
    texts = [m.text for m in ap.of_type("STATUSTEXT")]
    assert any("ACTIVE" in s for s in texts) and any("ended" in s for s in texts)


def test_ardupilot_sends_nothing_outside_guided_and_nan_is_refused() -> None:
    sess, ap = make(kind=3, mode=3)
    t = run(sess, ap, 0.0, 1.0)
    assert not sess.send_acceleration([1.0, 0.0, 0.0], t)
    t = run(sess, ap, t, t + 0.5)
    assert ap.of_type("SET_POSITION_TARGET_LOCAL_NED") == []
    sess.request_takeover(t)
    t = run(sess, ap, t, t + 0.3)
    assert sess.takeover_phase is TakeoverPhase.ACTIVE
    assert sess.send_acceleration([0.0, 2.0, 0.0], t)
    assert not sess.send_acceleration([math.nan, 0.0, 0.0], t)
    t = run(sess, ap, t, t + 0.5)
    sent = ap.of_type("SET_POSITION_TARGET_LOCAL_NED")
    assert len(sent) == 1 and sent[0].afy == 2.0  # the NaN also cancelled the repeats
    assert sess.stats.setpoints_refused == 1


def test_lost_heartbeat_stops_setpoints() -> None:
    sess, ap = make(heartbeat_timeout_s=0.5)
    t = run(sess, ap, 0.0, 0.5)
    sess.request_takeover(t)
    t = run(sess, ap, t, t + 0.3)
    assert sess.takeover_phase is TakeoverPhase.ACTIVE
    n0 = len(ap.of_type("SET_POSITION_TARGET_LOCAL_NED"))
    t = run(sess, ap, t, t + 1.0, heartbeat_every=0)
    sess.send_acceleration([1.0, 0.0, 0.0], t)
    run(sess, ap, t, t + 0.5, heartbeat_every=0)
    assert len(ap.of_type("SET_POSITION_TARGET_LOCAL_NED")) == n0
    assert sess.takeover_phase is TakeoverPhase.IDLE and sess.stats.heartbeats_lost == 1


def test_parameters_over_mavlink() -> None:
    sess, _ap = make()
    changes: list[tuple[str, float]] = []
    sess.parameters.subscribe(lambda n, v: changes.append((n, v)))
    gcs: Any = mavlink.MAVLink(None, 255, 190)
    sess.receive_data(bytes(mavlink.MAVLink_param_request_list_message(1, 196).pack(gcs)), 0.0)
    sess.receive_data(
        bytes(mavlink.MAVLink_param_set_message(1, 196, b"SP_MARGIN_M", 2.5, 9).pack(gcs)), 0.0
    )
    sess.receive_data(
        bytes(mavlink.MAVLink_param_set_message(1, 196, b"SP_MARGIN_M", -7.0, 9).pack(gcs)), 0.0
    )
    sess.receive_data(
        bytes(mavlink.MAVLink_param_set_message(1, 1, b"SP_MARGIN_M", 9.0, 9).pack(gcs)), 0.0
    )  # for the autopilot, not us
    rx: Any = mavlink.MAVLink(None, 1, 1)
    got = [m for p in sess.data_to_send() for m in rx.parse_buffer(p) or []]
    values = [(m.param_id, m.param_value) for m in got if m.get_type() == "PARAM_VALUE"]
    assert len(values) == 5 + 2
    assert values[-2] == ("SP_MARGIN_M", 2.5) and values[-1] == ("SP_MARGIN_M", 2.5)
    assert changes == [("SP_MARGIN_M", 2.5)]


def test_obstacle_distance_and_long_statustext_encode() -> None:
    sess, _ = make()
    od = obstacle_bins_from_bearings(
        np.array([0.0]),
        np.array([5.0]),
        fov_min_rad=-1.0,
        fov_max_rad=1.0,
        min_range_m=0.2,
        max_range_m=30.0,
    )
    sess.publish_obstacles(od, 1.0)
    sess.status_text("A" * 120, 6, 1.0)  # type: ignore[arg-type]
    rx: Any = mavlink.MAVLink(None, 1, 1)
    got = [m for p in sess.data_to_send() for m in rx.parse_buffer(p) or []]
    obs = next(m for m in got if m.get_type() == "OBSTACLE_DISTANCE")
    assert obs.distances[0] == 500 and obs.frame == 12 and obs.increment_f == 5.0
    assert len(obs.distances) == 72 and obs.max_distance == 3000
    chunks = [m for m in got if m.get_type() == "STATUSTEXT"]
    assert len(chunks) == 3 and len({m.id for m in chunks}) == 1 and chunks[0].id != 0


def test_garbage_is_counted_not_raised_and_the_stream_resynchronises() -> None:
    sess, ap = make()
    good = ap.heartbeat()
    bad = bytearray(good)
    bad[-1] ^= 0xFF  # CRC broken
    # A broken frame immediately followed by a good one: the good one must survive.
    sess.receive_data(b"\x00\x01garbage" + bytes(bad) + good, 0.0)
    assert sess.codec.bad_count >= 1 and sess.state is not None
    # A false start marker claiming 254 bytes, then good frames: found once the claim is filled.
    sess2, _ = make()
    sess2.receive_data(bytes(range(200, 256)) + good * 14, 0.0)
    assert sess2.state is not None


def test_datagram_mode_drops_a_partial_frame_at_the_next_datagram() -> None:
    settings = LinkSettings(url="memory:x:0")
    sess = MavlinkSession(settings, now_s=0.0, datagrams=True)
    ap = ScriptedAutopilot()
    sess.receive_data(bytes([0xFD, 0xFE, 0, 0]), 0.0)  # a torn datagram
    sess.receive_data(ap.heartbeat(), 0.1)
    assert sess.state is not None


def test_signing_outgoing_and_rejecting_unsigned() -> None:
    key = bytes(range(32))
    signer = MavlinkCodec(1, 196, SigningSetup(key, 1.7e9))
    strict = MavlinkCodec(1, 1, SigningSetup(key, 1.7e9, require_signed=True))
    plain = MavlinkCodec(1, 1)
    hb = mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3)
    signed = signer.encode(hb)
    assert signed[2] & 0x01 and len(signed) == 21 + 13
    assert [m.get_type() for m in strict.feed(signed)] == ["HEARTBEAT"]
    assert strict.feed(plain.encode(hb)) == [] and strict.rejected_count == 1
    wrong = MavlinkCodec(1, 196, SigningSetup(bytes(32), 1.7e9))
    assert strict.feed(wrong.encode(hb)) == []


def test_pose_history_interpolates_and_refuses_stale() -> None:
    h = PoseHistory(capacity=4)
    for i in range(6):
        h.append(
            pose_from_telemetry(
                float(i), (float(i), 0.0, 0.0), (1.0, 0.0, 0.0), 0.0, 0.0, 3.1 if i % 2 else -3.1
            )
        )
    assert len(h) == 4
    p = h.at(3.5)
    assert isinstance(p, PoseSample)
    assert p.position_ned_m[0] == pytest.approx(3.5)
    assert abs(abs(p.yaw_rad) - math.pi) < 0.05  # across +-pi, not through 0
    assert h.at(0.0) is None  # older than the buffer by more than max_gap_s
    assert h.at(5.2) is not None and h.at(7.0) is None


@given(st.lists(st.binary(max_size=300), max_size=12))
def test_session_never_raises_on_random_bytes(chunks: list[bytes]) -> None:
    sess, ap = make()
    good = ap.heartbeat()
    for i, c in enumerate(chunks):
        sess.receive_data(c, 0.01 * i)
        sess.poll(0.01 * i)
    # And it still understands a clean stream afterwards (after at most one frame's length).
    sess.receive_data(good * 20, 1.0)
    assert sess.state is not None


def test_accel_limits_follow_sp_acc_max_and_the_settings() -> None:
    # the capped limits are kept between setpoints: a change of either input must show at once
    sess = MavlinkSession(LinkSettings(url="memory:x:0"), now_s=0.0)
    sess.parameters.set("SP_ACC_MAX", 0.5)
    first = sess.accel_limits()
    assert first.norm_max_m_s2 == 0.5 and sess.accel_limits() is first
    sess.parameters.set("SP_ACC_MAX", 1.5)
    assert sess.accel_limits().norm_max_m_s2 == 1.5
    b = sess.bound_command((3.0, 0.0, 0.0))
    assert b is not None and b.tolist() == [1.5, 0.0, 0.0]
    sess.settings = replace(sess.settings, accel_limits=AccelLimits(1.0, 1.0, 1.0, 1.0))
    assert sess.accel_limits().norm_max_m_s2 == 1.0
    assert sess.bound_command((math.nan, 0.0, 0.0)) is None
