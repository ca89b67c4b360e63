"""The MAVLink session: everything the link does, sans-I/O, on an explicit clock.

``receive_data(bytes, now_s)`` in, ``poll(now_s)`` for timers, ``data_to_send()`` out (one packet
per MAVLink message, so each can be a UDP datagram). The asyncio link (mavlink_link.py) drives it
from sockets and a timer; the simulator's --fast mode can drive it from a simulated clock.

What it does: HEARTBEAT at 1 Hz as an onboard controller; follows the autopilot (component 1) by
its heartbeat; asks for LOCAL_POSITION_NED and ATTITUDE with SET_MESSAGE_INTERVAL (checked by
COMMAND_ACK, retried); keeps the latest VehicleState and a PoseHistory; sends bounded acceleration
setpoints only while a takeover allows it and only fresh ones; runs the takeover state machine;
answers the parameter protocol; publishes OBSTACLE_DISTANCE and STATUSTEXT.
"""

from __future__ import annotations

import binascii
import functools
import logging
import math
import struct
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.autopilot.codec import _REV8, MavlinkCodec, SigningSetup, mcrf4xx_crc
from companion.autopilot.commands import CommandLong, CommandSender
from companion.autopilot.modes import AutopilotKind, FlightMode, decode_mode
from companion.autopilot.obstacles import ObstacleDistance
from companion.autopilot.parameters import ParameterStore, ParamValue, decode_param_id
from companion.autopilot.setpoints import (
    MAV_FRAME_LOCAL_NED,
    TYPE_MASK_ACCELERATION_ONLY,
    AccelLimits,
    accel_xyz,
    bound_acceleration_xyz,
    setpoint_fields,
)
from companion.autopilot.settings import LinkSettings
from companion.autopilot.state import PoseHistory, VehicleState, pose_from_telemetry
from companion.autopilot.statustext import Severity, status_chunks
from companion.autopilot.takeover import (
    TICK_QUIET,
    WANTS_CONTROL,
    Action,
    Notify,
    SetMode,
    TakeoverMachine,
    TakeoverPhase,
)
from companion.autopilot.telemetry_time import TelemetryTimes
from companion.errors import LocalUsageError

log = logging.getLogger(__name__)

HANDLED_MESSAGE_IDS = frozenset(
    (
        mavlink.MAVLINK_MSG_ID_HEARTBEAT,
        mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
        mavlink.MAVLINK_MSG_ID_ATTITUDE,
        mavlink.MAVLINK_MSG_ID_COMMAND_ACK,
        mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST,
        mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ,
        mavlink.MAVLINK_MSG_ID_PARAM_SET,
    )
)
"""The messages :meth:`MavlinkSession._dispatch` acts on; other frames in a datagram are dropped
before they are parsed (counted in ``codec.skipped_count``)."""

TapCallback = Callable[[str, float, bytes], None]
"""Raw-bytes tap: (direction "in" or "out", companion time in s, the bytes)."""

MAV_TYPE_GCS = 6
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_INVALID = 8
MAV_STATE_ACTIVE = 4
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_COMP_ID_AUTOPILOT1 = 1
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MSG_ID_ATTITUDE = 30
MSG_ID_LOCAL_POSITION_NED = 32
POSE_SKEW_FLOOR_S = 0.1  # position and attitude this far apart still make one pose
REFUSAL_LOG_INTERVAL_S = 10.0  # at most one warning this often about badly signed frames
MSG_ID_SET_POSITION_TARGET_LOCAL_NED = 84
CRC_EXTRA_SET_POSITION_TARGET_LOCAL_NED = 143  # from the message definition (pymavlink's too)

# SET_POSITION_TARGET_LOCAL_NED's payload in wire order (fields sorted by size): time_boot_ms,
# x y z vx vy vz afx afy afz yaw yaw_rate, type_mask, target_system, target_component, frame.
_SETPOINT_PAYLOAD = struct.Struct("<I11fHBBB")
MSG_ID_OBSTACLE_DISTANCE = 330
CRC_EXTRA_OBSTACLE_DISTANCE = 23
# time_usec, distances[72], min_distance, max_distance, sensor_type, increment, then the
# extensions (in definition order): increment_f, angle_offset, frame
_OBSTACLE_PAYLOAD = struct.Struct("<Q72HHHBBffB")
_V2_HEADER = struct.Struct("<BBBBBBBHB")
_CRC_EXTRA_BYTES = tuple(bytes((i,)) for i in range(256))
_NO_TAKEOVER = (TakeoverPhase.IDLE, TakeoverPhase.HOLDOFF)  # a tuple: Enum's hash is Python code
_ZERO_ACCEL = (0.0, 0.0, 0.0)  # the PX4 keep-alive setpoint

Accel = tuple[float, float, float]
"""A bounded, finite command (m/s^2, local NED), as the setpoint encoder packs it."""


def frame_v2(
    msg_id: int, crc_extra: int, payload: bytes, *, seq: int, system_id: int, component_id: int
) -> bytes:
    """One unsigned MAVLink 2 frame, byte for byte what pymavlink's ``msg.pack`` makes from the
    same packed payload (trailing zero bytes dropped, CRC over header and payload plus the
    message's crc_extra), without its per-message objects: setpoints and OBSTACLE_DISTANCE go
    out on every scan's path."""
    payload = payload.rstrip(b"\x00") or payload[:1]  # MAVLink 2 payload truncation
    header = _V2_HEADER.pack(
        0xFD, len(payload), 0, 0, seq & 0xFF, system_id, component_id, msg_id & 0xFFFF,
        msg_id >> 16,
    )  # fmt: skip
    body = header + payload
    # header (after the magic), payload and crc_extra in one CRC run: the CRC accumulates byte
    # by byte, so this is the value of running it over the parts in turn
    crc = mcrf4xx_crc(body[1:] + _CRC_EXTRA_BYTES[crc_extra])
    return body + crc.to_bytes(2, "little")


# The setpoint payload's parts that change (time_boot_ms, afx afy afz): the position and
# velocity before them and the yaw after them are zeros, the rest constant per vehicle.
_SETPOINT_VARYING = struct.Struct("<I24x3f8x")
_SETPOINT_BYTES = _SETPOINT_PAYLOAD.size  # never truncated: it ends with the frame (1, not 0)


class _SetpointFrames:
    """SET_POSITION_TARGET_LOCAL_NED frames between one sender and one target, their
    constant parts packed once: the header for each sequence number, the payload's tail
    (type mask, target, frame), and the CRC's state over each header (the CRC runs byte by
    byte, so the state after the header is where the payload's bytes continue it)."""

    __slots__ = ("after_header", "headers", "tail", "tail_rev")

    def __init__(
        self, system_id: int, component_id: int, target_system: int, target_component: int
    ) -> None:
        msg_id = MSG_ID_SET_POSITION_TARGET_LOCAL_NED
        # magic, length, flags, seq, sender, message id: what frame_v2 packs
        self.headers = tuple(
            bytes((0xFD, _SETPOINT_BYTES, 0, 0, seq, system_id, component_id))
            + msg_id.to_bytes(3, "little")
            for seq in range(256)
        )
        # mcrf4xx_crc's own reflected form: crc_hqx over bit-reversed bytes from 0xFFFF
        # reversed (the same start value both ways), reversed back at the end
        self.after_header = tuple(
            binascii.crc_hqx(h[1:].translate(_REV8), 0xFFFF) for h in self.headers
        )
        self.tail = struct.pack(
            "<HBBB", TYPE_MASK_ACCELERATION_ONLY, target_system, target_component,
            MAV_FRAME_LOCAL_NED,
        )  # fmt: skip
        self.tail_rev = (
            self.tail + _CRC_EXTRA_BYTES[CRC_EXTRA_SET_POSITION_TARGET_LOCAL_NED]
        ).translate(_REV8)

    def encode(self, afx: float, afy: float, afz: float, time_boot_ms: int, seq: int) -> bytes:
        varying = _SETPOINT_VARYING.pack(time_boot_ms & 0xFFFFFFFF, afx, afy, afz)
        seq &= 0xFF
        c = binascii.crc_hqx(varying.translate(_REV8), self.after_header[seq])
        c = binascii.crc_hqx(self.tail_rev, c)
        crc = (_REV8[c & 0xFF] << 8) | _REV8[c >> 8]
        return self.headers[seq] + varying + self.tail + crc.to_bytes(2, "little")


@functools.lru_cache(maxsize=8)
def _setpoint_frames(
    system_id: int, component_id: int, target_system: int, target_component: int
) -> _SetpointFrames:
    """One sender's frames to one target (a link has one of each: built once)."""
    return _SetpointFrames(system_id, component_id, target_system, target_component)


def encode_accel_setpoint_v2(
    accel_ned_m_s2: tuple[float, float, float],
    *,
    time_boot_ms: int,
    target_system: int,
    target_component: int,
    seq: int,
    system_id: int,
    component_id: int,
) -> bytes:
    """SET_POSITION_TARGET_LOCAL_NED (byte for byte :func:`frame_v2` of its packed payload)
    with the fields :func:`~companion.autopilot.setpoints.setpoint_fields` gives for this
    acceleration: only the time and the three floats are packed per setpoint, the rest once
    (:class:`_SetpointFrames`: this is every setpoint's path)."""
    afx, afy, afz = accel_ned_m_s2
    frames = _setpoint_frames(system_id, component_id, target_system, target_component)
    return frames.encode(afx, afy, afz, time_boot_ms, seq)


def encode_obstacle_distance_v2(
    obstacles: ObstacleDistance, time_usec: int, *, seq: int, system_id: int, component_id: int
) -> bytes:
    """OBSTACLE_DISTANCE (see :func:`frame_v2`), the fields as :meth:`MavlinkSession.
    publish_obstacles` gives them to pymavlink."""
    inc = obstacles.increment_deg
    payload = _OBSTACLE_PAYLOAD.pack(
        time_usec,
        *obstacles.distances_cm.tolist(),
        obstacles.min_distance_cm,
        obstacles.max_distance_cm,
        obstacles.sensor_type,
        int(inc) if float(inc).is_integer() and inc >= 1 else 0,
        float(inc),
        float(obstacles.angle_offset_deg),
        obstacles.frame,
    )
    return frame_v2(
        MSG_ID_OBSTACLE_DISTANCE,
        CRC_EXTRA_OBSTACLE_DISTANCE,
        payload,
        seq=seq,
        system_id=system_id,
        component_id=component_id,
    )


@dataclass(slots=True)
class LinkStats:
    packets_in: int = 0
    packets_out: int = 0
    setpoints_sent: int = 0
    setpoints_refused: int = 0  # NaN/inf or wrong shape offered by the caller
    heartbeats_lost: int = 0
    stream_requests_refused: int = 0
    # LOCAL_POSITION_NED/ATTITUDE not newer (by time_boot_ms) than their stream's last: dropped
    telemetry_out_of_order: int = 0
    telemetry_late: int = 0  # held back beyond the link's usual delay: stamped with their age


class MavlinkSession:
    def __init__(
        self,
        settings: LinkSettings,
        *,
        now_s: float,
        parameters: ParameterStore | None = None,
        signing: SigningSetup | None = None,
        datagrams: bool = False,
        passive: bool = False,
    ) -> None:
        self.settings = settings
        # With datagrams (UDP, memory) every receive_data call holds whole frames only.
        self.datagrams = datagrams
        # Passive (under the MAVSDK backend): no HEARTBEAT and no setpoints of our own; MAVSDK
        # sends those. State, streams, parameters, OBSTACLE_DISTANCE and STATUSTEXT still work.
        self.passive = passive
        # Set by replay, whose transport drops everything: a packet's bytes are not built
        # (on an unsigned link, while no tap would see them); its sequence number, counters and
        # times still advance as if it had gone out, so nothing else the session does changes.
        self.discard_output = False
        # The times of the timer's runs (poll), kept while a recording wants them (the daemon
        # core sets a list and takes it at each tick): replay runs the timer at these times,
        # not on a regular grid, so what only the timer decides (a switch timing out, a lost
        # heartbeat) falls between the same scans as it did live.
        self.poll_times: list[float] | None = None
        self.heartbeat_hooks: list[Callable[[FlightMode, bool, float], None]] = []
        self.lost_hooks: list[Callable[[float], None]] = []
        # Datagrams hold whole frames: the codec drops the telemetry we do not use unparsed.
        self.codec = MavlinkCodec(
            settings.system_id,
            settings.component_id,
            signing,
            keep_ids=HANDLED_MESSAGE_IDS if datagrams else None,
        )
        self.parameters = parameters if parameters is not None else ParameterStore()
        self.poses = PoseHistory(settings.pose_history)
        self.machine = TakeoverMachine(settings.takeover)
        self.commands = CommandSender(settings.command_retry_s, settings.command_attempts)
        self.stats = LinkStats()
        self.stream_status: dict[int, str] = {}  # message id -> "requested"/"accepted"/reason
        self._start_s = now_s
        self._out: list[bytes] = []
        self._taps: list[TapCallback] = []
        self._tapped_out: list[tuple[float, bytes]] = []  # sent, not yet shown to the taps
        # The latest VehicleState (None before the first autopilot heartbeat): read it, the
        # session alone sets it. A plain attribute, not a property: the daemon reads it on
        # every scan.
        self.state: VehicleState | None = None
        self._lost = True  # no heartbeat yet counts as lost
        self._next_heartbeat_s = now_s
        self._last_setpoint_s = -math.inf
        self._cmd: Accel | None = None
        self._cmd_s = -math.inf
        # accel_limits() as last built, and what from: the settings' limits (by identity:
        # settings are frozen, but the session's may be replaced), the parameter store (by
        # identity) and its version (SP_ACC_MAX changes only with it). None: not built yet.
        self._limits: AccelLimits = settings.accel_limits
        self._limits_from: tuple[AccelLimits, ParameterStore, int] | None = None
        self._keepalive = settings.px4_keepalive  # see set_keepalive
        self._position: tuple[float, tuple[float, float, float], tuple[float, float, float]] | None
        self._position = None
        self._attitude: tuple[float, float, float, float] | None = None
        # The followed autopilot's telemetry times: order and lateness (telemetry_time.py).
        self.telemetry_times = TelemetryTimes()
        self._status_id = 0
        # Frames refused for their signature up to the last warning, and when the next
        # warning may come (see _report_refusals).
        self._refusals_reported = 0
        self._next_refusal_log_s = -math.inf
        self._notify_hooks: list[Callable[[Notify], None]] = []
        # Counts the followed autopilot's heartbeats: a link sees which datagram carried one
        # and answers to that sender only (UDP listen mode).
        self.autopilot_heartbeats = 0
        # Position and attitude further apart than this make no pose (one stream has stalled).
        slower_interval_s = 1.0 / min(settings.position_rate_hz, settings.attitude_rate_hz)
        self.pose_max_skew_s = max(2.0 * slower_interval_s, POSE_SKEW_FLOOR_S)

    # -- plumbing ------------------------------------------------------------------------------
    def add_tap(self, tap: TapCallback) -> None:
        self._taps.append(tap)

    @property
    def taps(self) -> list[TapCallback]:
        """The taps added (the list itself: read it, add with :meth:`add_tap`)."""
        return self._taps

    def on_notify(self, hook: Callable[[Notify], None]) -> None:
        """Called for every takeover event (start, end, refusal), after its STATUSTEXT."""
        self._notify_hooks.append(hook)

    def data_to_send(self, *, defer_taps: bool = False) -> list[bytes]:
        """The packets to send, oldest first. The "out" taps see them here, before they are
        returned; with ``defer_taps`` only at :meth:`release_taps`, so a caller on the latency
        path (the asyncio link) writes first and records after."""
        if not defer_taps:
            self.release_taps()
        out, self._out = self._out, []
        return out

    @property
    def has_output(self) -> bool:
        """Packets wait for :meth:`data_to_send`, or the "out" taps for :meth:`release_taps`
        (most timer ticks send nothing: the link then has nothing to flush)."""
        return bool(self._out) or bool(self._tapped_out)

    def release_taps(self) -> None:
        """Show the "out" taps every packet handed out so far (with its send time)."""
        if not self._tapped_out:
            return  # (most timer ticks send nothing)
        pending, self._tapped_out = self._tapped_out, []
        for now_s, data in pending:
            for tap in self._taps:
                tap("out", now_s, data)

    def _send(self, msg: Any, now_s: float) -> None:
        if self._discarding():  # replay: what MavlinkCodec.encode would change, and _emit count
            mav = self.codec.mav
            mav.seq = (mav.seq + 1) % 256
            self.stats.packets_out += 1
            return
        self._emit(self.codec.encode(msg), now_s)

    def _discarding(self) -> bool:
        """Whether a packet's bytes are left unbuilt (``discard_output``; unsigned packing
        changes nothing but the sequence number, which is still advanced)."""
        return self.discard_output and not self._taps and not self.codec.mav.signing.sign_outgoing

    def _emit(self, data: bytes, now_s: float) -> None:
        self.stats.packets_out += 1
        if self._taps:
            self._tapped_out.append((now_s, data))
        self._out.append(data)

    def _boot_ms(self, now_s: float) -> int:
        return int((now_s - self._start_s) * 1000.0) & 0xFFFFFFFF

    # -- queries -------------------------------------------------------------------------------
    @property
    def takeover_phase(self) -> TakeoverPhase:
        return self.machine.phase

    def heartbeat_age_s(self, now_s: float) -> float | None:
        return None if self.state is None else self.state.age_s(now_s)

    def healthy(self, now_s: float) -> bool:
        """The autopilot's heartbeat is fresh (setpoints may flow)."""
        age = self.heartbeat_age_s(now_s)
        return age is not None and age <= self.settings.heartbeat_timeout_s

    # -- input ---------------------------------------------------------------------------------
    def receive_data(self, data: bytes, now_s: float) -> None:
        for tap in self._taps:
            tap("in", now_s, data)
        codec = self.codec
        # (a datagram is whole: feed_datagram leaves no partial frame for the next one)
        messages = codec.feed_datagram(data) if self.datagrams else codec.feed(data)
        # (codec.rejected_count, without its call: every datagram)
        if codec.mav.signing.reject_count != self._refusals_reported:
            self._report_refusals(now_s)
        for msg in messages:
            self.stats.packets_in += 1
            try:
                self._dispatch(msg, now_s)
            except (ValueError, TypeError, IndexError, KeyError) as exc:
                # A well-framed message with nonsense in it: count and move on.
                self.codec.bad_count += 1
                log.warning("MAVLink %s skipped: %s", msg.get_type(), exc)

    def _report_refusals(self, now_s: float) -> None:
        """Warn of frames refused for their signature: at once for the first, then at most
        once per REFUSAL_LOG_INTERVAL_S (a flood of bad frames must not flood the log)."""
        if now_s < self._next_refusal_log_s:
            return
        codec = self.codec
        total = codec.rejected_count
        log.warning(
            "%d MAVLink frame(s) refused for their signature (last: %s; %d in all)",
            total - self._refusals_reported,
            codec.last_refusal,
            total,
        )
        self._refusals_reported = total
        self._next_refusal_log_s = now_s + REFUSAL_LOG_INTERVAL_S

    def receive_dropped(self, data: bytes, frames: int, now_s: float) -> None:
        """:meth:`receive_data` of a datagram (``datagrams`` is set) in which
        :meth:`MavlinkCodec.dropped_frames` found ``frames`` frames, all dropped unparsed: the
        same effects (the taps, the codec's state and counts), without parsing it again."""
        if not self.datagrams:  # (a byte stream: the codec's walk over it is not the batch's)
            self.receive_data(data, now_s)
            return
        for tap in self._taps:
            tap("in", now_s, data)
        self.codec.drop_datagram(frames)

    def _is_autopilot(self, msg: Any) -> bool:
        st = self.state
        return (
            st is not None
            and msg.get_srcSystem() == st.system_id
            and msg.get_srcComponent() == st.component_id
        )

    def _for_us(self, target_system: int, target_component: int) -> bool:
        return target_system in (0, self.settings.system_id) and target_component in (
            0,
            self.settings.component_id,
        )

    def _dispatch(self, msg: Any, now_s: float) -> None:
        # Keep HANDLED_MESSAGE_IDS in step with the types handled here.
        t = msg.get_type()
        if t == "HEARTBEAT":
            self._on_heartbeat(msg, now_s)
        elif t == "LOCAL_POSITION_NED" and self._is_autopilot(msg):
            stamp_s = self._telemetry_stamp(MSG_ID_LOCAL_POSITION_NED, msg, now_s)
            if stamp_s is not None:
                self._position = (stamp_s, (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz))
                self._update_pose()
        elif t == "ATTITUDE" and self._is_autopilot(msg):
            stamp_s = self._telemetry_stamp(MSG_ID_ATTITUDE, msg, now_s)
            if stamp_s is not None:
                self._attitude = (stamp_s, msg.roll, msg.pitch, msg.yaw)
                self._update_pose()
        elif t == "COMMAND_ACK":
            if msg.target_system in (0, self.settings.system_id):
                self.commands.on_ack(
                    msg.get_srcSystem(), msg.get_srcComponent(), msg.command, msg.result, now_s
                )
        elif t == "PARAM_REQUEST_LIST":
            if self._for_us(msg.target_system, msg.target_component):
                self._send_params(self.parameters.handle_request_list(), now_s)
        elif t == "PARAM_REQUEST_READ":
            if self._for_us(msg.target_system, msg.target_component):
                name = decode_param_id(msg.param_id)
                self._send_params(self.parameters.handle_request_read(name, msg.param_index), now_s)
        elif (
            t == "PARAM_SET"
            and msg.target_component == self.settings.component_id
            and msg.target_system == self.settings.system_id
        ):
            name = decode_param_id(msg.param_id)
            self._send_params(self.parameters.handle_set(name, float(msg.param_value)), now_s)

    def _telemetry_stamp(self, msg_id: int, msg: Any, now_s: float) -> float | None:
        """The time to stamp a telemetry message with (see TelemetryTimes.stamp), counted;
        None: out of order, drop it."""
        stamp_s = self.telemetry_times.stamp(msg_id, msg.time_boot_ms, now_s)
        if stamp_s is None:
            self.stats.telemetry_out_of_order += 1
        elif stamp_s < now_s:
            self.stats.telemetry_late += 1
        return stamp_s

    def _on_heartbeat(self, msg: Any, now_s: float) -> None:
        src_sys, src_comp = msg.get_srcSystem(), msg.get_srcComponent()
        if src_comp != MAV_COMP_ID_AUTOPILOT1 or msg.autopilot == MAV_AUTOPILOT_INVALID:
            return
        if src_sys == 0:
            return  # 0 is the broadcast address, never a sender: no vehicle to follow
        if msg.type in (MAV_TYPE_GCS, MAV_TYPE_ONBOARD_CONTROLLER):
            return
        wanted = self.settings.target_system
        if wanted is not None and src_sys != wanted:
            return
        st = self.state
        if st is not None and st.system_id != src_sys and not self._lost:
            return  # another vehicle on the same link; we follow the first one heard
        kind = AutopilotKind.from_heartbeat(msg.autopilot)
        mode = decode_mode(kind, msg.custom_mode)
        armed = bool(msg.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
        if st is None or st.mode != mode or st.armed != armed:
            log.info("autopilot %d: %s %s", src_sys, mode.name, "armed" if armed else "disarmed")
        if st is not None and st.system_id != src_sys:
            # another vehicle: the last one's telemetry and clock say nothing about this one
            self.telemetry_times.reset()
            self._position = self._attitude = None
        self.state = VehicleState(
            system_id=src_sys,
            component_id=src_comp,
            kind=kind,
            mode=mode,
            armed=armed,
            system_status=msg.system_status,
            heartbeat_s=now_s,
            pose=st.pose if st is not None and st.system_id == src_sys else None,
        )
        if self._lost:
            self._lost = False
            log.info("autopilot %d (%s) heard", src_sys, kind.value)
            self._request_streams(now_s)
        self.autopilot_heartbeats += 1
        self._do(self.machine.on_heartbeat(mode, armed, now_s), now_s)
        for hook in self.heartbeat_hooks:
            hook(mode, armed, now_s)

    def _update_pose(self) -> None:
        if self._position is None or self._attitude is None or self.state is None:
            return
        pos_s, pos, vel = self._position
        att_s, roll, pitch, yaw = self._attitude
        if abs(pos_s - att_s) > self.pose_max_skew_s:
            return  # one stream stalled: a frozen position (or attitude) is not a current pose
        values = (*pos, *vel, roll, pitch, yaw)
        if not all(math.isfinite(v) for v in values):
            return  # e.g. PX4 before its estimator converges: no pose rather than a NaN pose
        # Stamped with the older half's time (its arrival, or earlier when it came late): the
        # pose is no fresher than its older half.
        pose = pose_from_telemetry(min(pos_s, att_s), pos, vel, roll, pitch, yaw)
        self.poses.append(pose)
        self.state = replace(self.state, pose=pose)

    # -- timers --------------------------------------------------------------------------------
    def poll(self, now_s: float) -> None:
        times = self.poll_times
        if times is not None:
            times.append(now_s)
        if now_s >= self._next_heartbeat_s and not self.passive:
            self._next_heartbeat_s = now_s + self.settings.heartbeat_interval_s
            self._send(
                mavlink.MAVLink_heartbeat_message(
                    MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE, 3
                ),
                now_s,
            )
        st = self.state  # healthy(), inlined: this runs every tick
        if (
            st is not None
            and not self._lost
            and not now_s - st.heartbeat_s <= self.settings.heartbeat_timeout_s
        ):
            self._lost = True
            self.stats.heartbeats_lost += 1
            log.warning(
                "autopilot heartbeat lost (%.1f s old): setpoints stopped",
                self.heartbeat_age_s(now_s),
            )
            self._cmd = None
            self._do(self.machine.on_heartbeat_lost(now_s), now_s)
            for lost in self.lost_hooks:
                lost(now_s)
        commands = self.commands
        # (commands.pending(), without its call: every poll; the sender is this session's)
        pending = len(commands._pending)
        if pending:  # (nothing to retry or time out otherwise)
            for cmd in commands.poll(now_s):
                self._send_command(cmd, now_s)
            pending = commands.pending()  # (the machine's tick below submits nothing)
        machine = self.machine
        # the machine's tick only outside the phases it has nothing to do in (no empty list
        # made for those: every poll)
        actions = None if machine.phase in TICK_QUIET else machine.tick(now_s)
        if actions:
            self._do(actions, now_s)
        elif pending:  # (sync_set_mode has nothing to withdraw otherwise)
            self.sync_set_mode(machine)  # all _do does with no actions
        if machine.phase in _NO_TAKEOVER:
            self._cmd = None  # a command never outlives the takeover it was given for
        if now_s - self._last_setpoint_s >= 1.0 / self.settings.setpoint_rate_hz:
            self._stream_setpoints(now_s)  # (due: checked here too, most polls stop here)

    def _stream_setpoints(self, now_s: float) -> None:
        if now_s - self._last_setpoint_s < 1.0 / self.settings.setpoint_rate_hz:
            return  # not due (most polls): checked first, the checks below have no effects
        st = self.state
        if (
            st is None
            or self._lost
            or self.passive
            or not now_s - st.heartbeat_s <= self.settings.heartbeat_timeout_s
        ):  # (healthy(), inlined: every due tick asks)
            return
        cmd_fresh = self._cmd is not None and now_s - self._cmd_s <= self.settings.command_hold_s
        px4 = st.kind is AutopilotKind.PX4
        # From the request on (ENTERING): PX4 needs the stream to switch, and ArduCopter (which
        # ignores setpoints outside GUIDED) gets the command as soon as GUIDED is in, not a
        # heartbeat later.
        if self.machine.wants_control and cmd_fresh and self._cmd is not None:
            self._send_setpoint(self._cmd, now_s)
            return
        if px4 and self.keepalive_allowed(st):
            # Outside OFFBOARD PX4 ignores setpoints; the stream lets OFFBOARD start at once.
            self._send_setpoint(_ZERO_ACCEL, now_s)

    # -- the PX4 keep-alive --------------------------------------------------------------------
    @property
    def keepalive_enabled(self) -> bool:
        """What :meth:`set_keepalive` last asked for (at first ``settings.px4_keepalive``)."""
        return self._keepalive

    def set_keepalive(self, enabled: bool) -> None:
        """Turn the PX4 zero-acceleration keep-alive (outside OFFBOARD) on or off."""
        if enabled != self._keepalive:
            st = self.state
            # (said only where it does something: PX4, or a vehicle not heard from yet)
            level = logging.INFO if st is None or st.kind is AutopilotKind.PX4 else logging.DEBUG
            log.log(level, "PX4 setpoint keep-alive %s", "enabled" if enabled else "disabled")
        self._keepalive = enabled

    def keepalive_allowed(self, st: VehicleState) -> bool:
        """Zero setpoints may go to this vehicle now as the keep-alive: PX4 outside OFFBOARD,
        enabled, and self-protection not switched off (SP_ENABLE = 0 suspends it)."""
        return (
            st.kind is AutopilotKind.PX4
            and self._keepalive
            and not self.sp_disabled()
            and not st.mode.is_offboard_control
        )

    def sp_disabled(self) -> bool:
        """The SP_ENABLE parameter is 0 (a ground station switched self-protection off)."""
        value = self.parameters.get("SP_ENABLE")
        return value is not None and value < 0.5

    # -- commands ------------------------------------------------------------------------------
    def _send_command(self, cmd: CommandLong, now_s: float) -> None:
        self._send(
            mavlink.MAVLink_command_long_message(
                cmd.target_system, cmd.target_component, cmd.command, cmd.confirmation, *cmd.params
            ),
            now_s,
        )

    def submit_command(self, cmd: CommandLong, now_s: float, on_result: Any = None) -> None:
        """Send a COMMAND_LONG with retries until COMMAND_ACK (see CommandSender)."""
        self._submit(cmd, now_s, on_result)

    def _submit(self, cmd: CommandLong, now_s: float, on_result: Any = None) -> None:
        for c in self.commands.submit(cmd, now_s, on_result):
            self._send_command(c, now_s)

    def _request_streams(self, now_s: float) -> None:
        st = self.state
        assert st is not None
        if self.passive:
            return  # MAVSDK sets its own telemetry rates
        for msg_id, rate in (
            (MSG_ID_LOCAL_POSITION_NED, self.settings.position_rate_hz),
            (MSG_ID_ATTITUDE, self.settings.attitude_rate_hz),
        ):
            interval_us = 1e6 / rate
            self.stream_status[msg_id] = "requested"

            def done(result: int | None, _now: float, msg_id: int = msg_id) -> None:
                if result == 0:
                    self.stream_status[msg_id] = "accepted"
                else:
                    self.stats.stream_requests_refused += 1
                    why = "no answer" if result is None else f"result {result}"
                    self.stream_status[msg_id] = why
                    log.warning("autopilot did not set the rate of message %d: %s", msg_id, why)

            cmd = CommandLong(
                st.system_id,
                st.component_id,
                MAV_CMD_SET_MESSAGE_INTERVAL,
                (float(msg_id), interval_us, 0.0, 0.0, 0.0, 0.0, 0.0),
                key=f"interval {msg_id}",
            )
            self._submit(cmd, now_s, done)

    def _do(self, actions: list[Action], now_s: float) -> None:
        for action in actions:
            if isinstance(action, SetMode):
                self.send_set_mode(action, self.machine, now_s, self._do)
            else:
                self.notify(action, now_s)
        self.sync_set_mode(self.machine)

    def send_set_mode(
        self,
        action: SetMode,
        machine: TakeoverMachine,
        now_s: float,
        do: Callable[[list[Action], float], None],
    ) -> None:
        """Send one DO_SET_MODE for ``machine`` (which alone re-sends it, from ``tick``).

        Its COMMAND_ACK goes to ``machine.on_set_mode_ack`` with the mode it asked for (so a
        late answer to an older switch is ignored); ``do`` carries out what that returns.
        """
        st = self.state
        if st is None:
            return
        log.info("asking the autopilot for %s", action.mode_name)
        cmd = CommandLong(
            st.system_id, st.component_id, MAV_CMD_DO_SET_MODE, (*action.params, 0.0, 0.0, 0.0, 0.0)
        )
        target = machine.target

        def acked(result: int | None, t: float) -> None:
            do(machine.on_set_mode_ack(result, t, target), t)

        wait_s = self.settings.takeover.switch_timeout_s
        for c in self.commands.submit(cmd, now_s, acked, attempts=1, wait_s=wait_s):
            self._send_command(c, now_s)

    def sync_set_mode(self, machine: TakeoverMachine) -> None:
        """Withdraw a DO_SET_MODE still waiting for its ack once ``machine`` is not switching:
        it must not be answered into a decision, nor outlive a pilot's mode change."""
        st = self.state
        if st is not None and not machine.switching and self.commands.pending():
            self.commands.cancel(st.system_id, MAV_CMD_DO_SET_MODE)

    def accel_limits(self) -> AccelLimits:
        """The configured limits, tightened to the SP_ACC_MAX parameter (a ground station's)."""
        lim = self.settings.accel_limits
        params = self.parameters
        # the same limits every setpoint until the parameters (or the settings) change: built
        # (and validated) once, not per setpoint
        built = self._limits_from
        if (
            built is not None
            and built[0] is lim
            and built[1] is params
            and built[2] == params.version
        ):
            return self._limits
        cap = params.get("SP_ACC_MAX")
        capped = lim
        if cap is not None:
            capped = AccelLimits(
                min(lim.north_max_m_s2, cap),
                min(lim.east_max_m_s2, cap),
                min(lim.down_max_m_s2, cap),
                min(lim.norm_max_m_s2, cap),
            )
        self._limits = capped
        self._limits_from = (lim, params, params.version)
        return capped

    def bound_command(self, accel_ned_m_s2: ArrayLike) -> NDArray[np.float64] | None:
        """The command bounded by :meth:`accel_limits`; None (logged, counted) if not finite."""
        a = self._bound(accel_ned_m_s2)
        return None if a is None else np.array(a)

    def _bound(self, accel_ned_m_s2: ArrayLike) -> Accel | None:
        """:meth:`bound_command` as three floats (what the setpoint encoder packs)."""
        a: object = accel_ned_m_s2  # (ArrayLike: mypy cannot narrow it to a tuple)
        try:
            # accel_xyz's own fast path (three Python floats, what the policy hands over:
            # taken as they are) without its call; anything else goes through it
            if type(a) is tuple and len(a) == 3:
                x, y, z = a
                if not (type(x) is float and type(y) is float and type(z) is float):
                    x, y, z = accel_xyz(accel_ned_m_s2)
            else:
                x, y, z = accel_xyz(accel_ned_m_s2)
            # accel_limits(), without its call while what it was built from is unchanged
            built = self._limits_from
            params = self.parameters
            if (
                built is not None
                and built[0] is self.settings.accel_limits
                and built[1] is params
                and built[2] == params.version
            ):
                limits = self._limits
            else:
                limits = self.accel_limits()
            return bound_acceleration_xyz(x, y, z, limits)
        except LocalUsageError as exc:
            self.stats.setpoints_refused += 1
            log.error("%s", exc)
            return None

    def takeover_refusal(self) -> str | None:
        """Why the link itself refuses a takeover now (SP_ENABLE = 0), or None."""
        if self.sp_disabled():
            return "self-protection disabled (SP_ENABLE = 0)"
        return None

    def notify(self, event: Notify, now_s: float) -> None:
        """A takeover event: to the log, to the operator (STATUSTEXT), to the hooks."""
        level = logging.WARNING if event.severity <= Severity.WARNING else logging.INFO
        log.log(level, "%s", event.text)
        self.status_text(event.text, Severity(event.severity), now_s)
        for hook in self._notify_hooks:
            hook(event)

    # -- the service's requests ----------------------------------------------------------------
    def send_acceleration(self, accel_ned_m_s2: ArrayLike, now_s: float) -> bool:
        """Offer a fresh protection command; True if it went out now.

        It is bounded by the configured limits. A non-finite command is refused (logged, counted,
        False) and also cancels the previous one, so it can never be repeated either.
        """
        a = self._bound(accel_ned_m_s2)
        if a is None:
            self._cmd = None
            return False
        self._cmd, self._cmd_s = a, now_s
        st = self.state
        if (
            st is None
            or self._lost
            or self.passive
            or not now_s - st.heartbeat_s <= self.settings.heartbeat_timeout_s
        ):  # (healthy(), inlined: every scan's command)
            return False
        if self.machine.phase in WANTS_CONTROL:  # (machine.wants_control)
            self._send_setpoint(a, now_s)
            return True
        return False

    def cancel_command(self) -> None:
        """Drop the current command at once: its repeats (for ``command_hold_s``) stop now and no
        command setpoint goes out until the next :meth:`send_acceleration`. The PX4 zero
        keep-alive outside OFFBOARD is not a command: :meth:`set_keepalive` governs it."""
        if self._cmd is not None:
            log.info("protection command cancelled")
        self._cmd = None
        self._cmd_s = -math.inf

    def _send_setpoint(self, accel_ned_m_s2: Accel, now_s: float) -> None:
        st = self.state
        assert st is not None
        mav = self.codec.mav
        if mav.signing.sign_outgoing:
            fields = setpoint_fields(
                np.array(accel_ned_m_s2),
                time_boot_ms=self._boot_ms(now_s),
                target_system=st.system_id,
                target_component=st.component_id,
            )
            self._send(mavlink.MAVLink_set_position_target_local_ned_message(**fields), now_s)
        elif self.discard_output and not self._taps:  # replay: nobody reads the bytes
            mav.seq = (mav.seq + 1) % 256
            self.stats.packets_out += 1  # (what _emit counts)
        else:  # the common case, on every scan's path: the prebuilt encoder (same bytes)
            frames = _setpoint_frames(mav.srcSystem, mav.srcComponent, st.system_id,
                                      st.component_id)  # fmt: skip
            afx, afy, afz = accel_ned_m_s2
            data = frames.encode(afx, afy, afz, self._boot_ms(now_s), mav.seq)
            mav.seq = (mav.seq + 1) % 256
            self._emit(data, now_s)
        self._last_setpoint_s = now_s
        self.stats.setpoints_sent += 1

    def request_takeover(self, now_s: float) -> None:
        refusal = self.takeover_refusal()
        if refusal is not None and not self.machine.wants_control:
            self.machine.last_refusal = refusal
            log.info("takeover not started: %s", refusal)
            return
        self._do(self.machine.request_takeover(now_s), now_s)
        if self.machine.phase is TakeoverPhase.IDLE and self.machine.last_refusal:
            log.info("takeover not started: %s", self.machine.last_refusal)

    def request_hand_back(self, now_s: float) -> None:
        self._cmd = None
        self._do(self.machine.request_hand_back(now_s), now_s)

    def publish_obstacles(self, obstacles: ObstacleDistance, now_s: float) -> None:
        inc = obstacles.increment_deg
        time_usec = int((now_s - self._start_s) * 1e6)
        mav = self.codec.mav
        if not mav.signing.sign_outgoing:  # the prebuilt encoder: same bytes, ~20x faster
            data = encode_obstacle_distance_v2(
                obstacles, time_usec, seq=mav.seq, system_id=mav.srcSystem,
                component_id=mav.srcComponent,
            )  # fmt: skip
            mav.seq = (mav.seq + 1) % 256
            self._emit(data, now_s)
            return
        self._send(
            mavlink.MAVLink_obstacle_distance_message(
                time_usec=time_usec,
                sensor_type=obstacles.sensor_type,
                distances=[int(d) for d in obstacles.distances_cm],
                increment=int(inc) if float(inc).is_integer() and inc >= 1 else 0,
                min_distance=obstacles.min_distance_cm,
                max_distance=obstacles.max_distance_cm,
                increment_f=float(inc),
                angle_offset=float(obstacles.angle_offset_deg),
                frame=obstacles.frame,
            ),
            now_s,
        )

    def status_text(self, text: str, severity: Severity, now_s: float) -> None:
        self._status_id = self._status_id % 0xFFFF + 1
        for chunk in status_chunks(text, severity, self._status_id):
            self._send(
                mavlink.MAVLink_statustext_message(
                    chunk.severity, chunk.text, chunk.id, chunk.chunk_seq
                ),
                now_s,
            )

    def _send_params(self, values: list[ParamValue], now_s: float) -> None:
        for v in values:
            self._send(
                mavlink.MAVLink_param_value_message(
                    v.name.encode("ascii"), v.value, v.param_type, v.count, v.index
                ),
                now_s,
            )
