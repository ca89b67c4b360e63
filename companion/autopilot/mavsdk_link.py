"""The MAVSDK backend: offboard control through MAVSDK 4 (``mavsdk`` wheel, C library inside).

For users who already run MAVSDK. MAVSDK sends our HEARTBEAT, owns the offboard setpoint stream
(``offboard.set_acceleration_ned`` before ``offboard.start()``; it re-sends the setpoint at
20 Hz) and its telemetry iterators feed the pose history. The connection is MAVSDK's ``raw://``
one: the bytes travel over our own ByteTransport, so the same URLs work, every byte passes the
raw-bytes tap, and a passive MavlinkSession on the same bytes decodes the heartbeat's exact mode
words and serves the parameter protocol, OBSTACLE_DISTANCE and STATUSTEXT.

Differences from the pymavlink backend, all forced by MAVSDK:

- no MAVLink 2 signing (MAVSDK 4 has none): a signing key in the settings is a ConfigError;
- ``offboard.stop()`` sets Hold, so hand-back stops and then asks for the previous mode with a
  DO_SET_MODE of its own (re-sent by the takeover machine until the heartbeat shows it); both
  are skipped when a pilot has chosen a mode meanwhile, and a Hold heartbeat counts as ours only
  after our own stop();
- MAVSDK keeps repeating the last setpoint, so a command older than ``command_hold_s`` ends the
  takeover with ``offboard.stop()`` (Hold: what PX4's own offboard-loss failsafe would do);
- MAVSDK's repeats also go on after a heartbeat loss, a pilot's mode change, an abort or
  ``cancel_command()``, so every outgoing SET_POSITION_TARGET_LOCAL_NED is checked on its way to
  the wire: it passes only while the heartbeat is fresh and a takeover is entering/active with a
  current command (not cancelled, within ``command_hold_s``), or, for PX4 outside OFFBOARD while
  the keep-alive is enabled and SP_ENABLE = 1, when it is the zero keep-alive (after a cancel and
  a new command, one MAVSDK repeat of the old value may still pass before MAVSDK has the new one);
- the PX4 pre-stream before OFFBOARD is MAVSDK's zero setpoint, set again five times a second:
  MAVSDK's offboard plugin drops its own 20 Hz repeats at the first autopilot heartbeat that
  does not show OFFBOARD more than 3 s after the stream (or ``offboard.start()``) began, and
  PX4 takes a gap over 0.5 s as a new stream that must be a second old before OFFBOARD.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import logging
import math
import time
from collections.abc import Awaitable, Callable
from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.autopilot.link import (
    AutopilotLink,
    Clock,
    guard_timer_step,
    watch_timer_task,
    write_to,
)
from companion.autopilot.modes import AutopilotKind, FlightMode
from companion.autopilot.obstacles import ObstacleDistance
from companion.autopilot.parameters import ParameterStore
from companion.autopilot.session import MavlinkSession, TapCallback
from companion.autopilot.settings import LinkSettings
from companion.autopilot.state import PoseHistory, VehicleState, pose_from_telemetry
from companion.autopilot.statustext import Severity
from companion.autopilot.takeover import (
    Action,
    Notify,
    SetMode,
    TakeoverMachine,
    TakeoverPhase,
)
from companion.autopilot.transports import ByteTransport, transport_for_urls
from companion.errors import AutopilotError, ConfigError

log = logging.getLogger(__name__)

# MAVSDK's zero pre-stream is set again this often: MAVSDK stops its own repeats at a heartbeat
# outside OFFBOARD every ~3-4 s (see above), which then costs at most this much of the stream
# (PX4 restarts its one-second count after a 0.5 s gap)
PRESTREAM_REFRESH_S = 0.2
# Where MAVSDK's offboard.stop() may leave the vehicle ("Hold"): PX4 AUTO.LOITER (4/3 packed);
# ArduCopter LOITER (5) or BRAKE (17).
MAVSDK_STOP_MODES = {AutopilotKind.PX4: {(4 << 16) | (3 << 24)}, AutopilotKind.ARDUPILOT: {5, 17}}
MSG_ID_SET_POSITION_TARGET_LOCAL_NED = 84


class MavsdkLink(AutopilotLink):
    def __init__(
        self,
        settings: LinkSettings,
        *,
        transport: ByteTransport | None = None,
        parameters: ParameterStore | None = None,
        clock: Clock = time.monotonic,
        tick_s: float = 0.02,
    ) -> None:
        if settings.signing_key_file is not None or settings.require_signed:
            raise ConfigError(
                "autopilot.backend = 'mavsdk' cannot sign MAVLink (MAVSDK 4 has no signing): "
                "use backend = 'pymavlink' where signing is required"
            )
        self.settings = settings
        self.clock = clock
        self.tick_s = tick_s
        self.transport = (
            transport
            if transport is not None
            else transport_for_urls(settings.url, settings.extra_urls)
        )
        self.session = MavlinkSession(
            settings,
            now_s=clock(),
            parameters=parameters,
            datagrams=self.transport.datagrams,
            passive=True,
        )
        self.machine = TakeoverMachine(settings.takeover)
        self.session.heartbeat_hooks.append(self._on_heartbeat)
        self.session.lost_hooks.append(self._on_lost)
        self._poses = PoseHistory(settings.pose_history)
        self._taps: list[TapCallback] = []
        self._mavsdk: Any = None
        self._system: Any = None
        self._offboard: Any = None
        self._telemetry: Any = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._calls: asyncio.Queue[Callable[[], Awaitable[None]]] = asyncio.Queue()
        self._tasks: list[asyncio.Task[None]] = []
        self._cmd: NDArray[np.float64] | None = None
        self._cmd_s = -math.inf
        self._offboard_started = False
        self._last_prestream_s = -math.inf
        self._attitude: tuple[float, float, float] | None = None
        self._attitude_s = -math.inf
        # The latest command for MAVSDK: one slot, not a queue (a late call never sends an old
        # command after a newer one, and never more than one is waiting).
        self._accel_latest: NDArray[np.float64] | None = None
        self._accel_queued = False
        # Between our offboard.stop() (which sets Hold) and the heartbeat showing another mode, a
        # Hold heartbeat during hand-back is our own doing, not a pilot's.
        self._own_hold = False
        self._out_parser: Any = None
        self.setpoints_dropped = 0  # MAVSDK setpoints kept off the wire (see _allow_setpoint)
        self.write_errors = 0
        self.mavsdk_errors = 0
        self.timer_errors = 0
        self.timer_failed = False

    # -- lifecycle -----------------------------------------------------------------------------
    async def connect(self) -> None:
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk

        self._loop = asyncio.get_running_loop()
        # A companion computer's identity (HEARTBEAT type 18), with our ids.
        config = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        config.system_id = self.settings.system_id
        config.component_id = self.settings.component_id
        self._mavsdk = Mavsdk(config)
        await self.transport.open(self._on_bytes_in)
        await self._mavsdk.add_any_connection("raw://")
        loop = self._loop
        self._mavsdk._mavsdk.subscribe_raw_bytes_to_be_sent(
            lambda data: loop.call_soon_threadsafe(self._write, bytes(data))
        )
        timer = asyncio.create_task(self._timer(), name="mavsdk-link-timer")
        watch_timer_task(self, timer)
        self._tasks = [
            timer,
            asyncio.create_task(self._worker(), name="mavsdk-link-calls"),
            asyncio.create_task(self._discover(), name="mavsdk-link-discover"),
        ]

    async def close(self) -> None:
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        self._tasks = []
        if self._mavsdk is not None:
            with contextlib.suppress(Exception):
                self._mavsdk.destroy()
            self._mavsdk = None
        await self.transport.close()

    async def _discover(self) -> None:
        from mavsdk.asyncio.plugins.offboard import OffboardAsync
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

        while self._system is None:
            system = await self._mavsdk.first_autopilot(1.0)
            if system is None:
                continue
            self._system = system
        self._offboard = OffboardAsync(self._system)
        self._telemetry = TelemetryAsync(self._system)
        for setter, rate in (
            (self._telemetry.set_rate_position_velocity_ned, self.settings.position_rate_hz),
            (self._telemetry.set_rate_attitude_euler, self.settings.attitude_rate_hz),
        ):
            try:
                await setter(rate)
            except Exception as exc:  # MAVSDK raises its own error types per plugin
                log.warning("MAVSDK could not set a telemetry rate: %s", exc)
        self._tasks.append(asyncio.create_task(self._attitude_feed(), name="mavsdk-attitude"))
        self._tasks.append(asyncio.create_task(self._position_feed(), name="mavsdk-position"))

    async def _attitude_feed(self) -> None:
        async for e in self._telemetry.subscribe_attitude_euler():
            self._attitude_s = self.clock()
            self._attitude = (
                math.radians(e.roll_deg),
                math.radians(e.pitch_deg),
                math.radians(e.yaw_deg),
            )

    async def _position_feed(self) -> None:
        async for pv in self._telemetry.subscribe_position_velocity_ned():
            att = self._attitude
            p, v = pv.position, pv.velocity
            values = (p.north_m, p.east_m, p.down_m, v.north_m_s, v.east_m_s, v.down_m_s)
            if att is None or not all(math.isfinite(x) for x in (*values, *att)):
                continue  # MAVSDK reads NaN until LOCAL_POSITION_NED arrives
            now_s, att_s = self.clock(), self._attitude_s
            if now_s - att_s > self.session.pose_max_skew_s:
                continue  # attitude stalled: no pose rather than a current one with old angles
            stamp_s = min(now_s, att_s)  # no fresher than its older half
            self._poses.append(
                pose_from_telemetry(stamp_s, values[:3], values[3:], att[0], att[1], att[2])
            )

    async def _worker(self) -> None:
        """MAVSDK calls one at a time, in order (they run in MAVSDK's executor)."""
        while True:
            call = await self._calls.get()
            try:
                await call()
            except Exception as exc:
                self.mavsdk_errors += 1
                log.warning("MAVSDK call failed: %s", exc)

    async def _timer(self) -> None:
        while True:
            guard_timer_step(self, lambda: self._step(self.clock()))
            await asyncio.sleep(self.tick_s)

    def _step(self, now_s: float) -> None:
        self.session.poll(now_s)
        self._flush()
        self._do(self.machine.tick(now_s), now_s)
        if self.machine.phase is not TakeoverPhase.RESTORING:
            self._own_hold = False
        st = self.session.state
        if st is None or not self.healthy():
            return
        if self.machine.commanding and now_s - self._cmd_s > self.settings.command_hold_s:
            # MAVSDK would repeat the last setpoint forever: stop (Hold) instead.
            self._do(self.machine.abort("no fresh protection command", now_s), now_s)
            self._enqueue(self._stop_offboard)
        elif (
            self.session.keepalive_allowed(st)
            and self.machine.phase in (TakeoverPhase.IDLE, TakeoverPhase.HOLDOFF)
            and now_s - self._last_prestream_s >= PRESTREAM_REFRESH_S
            and self._offboard is not None
        ):
            self._last_prestream_s = now_s
            self._enqueue(lambda: self._set_accel(np.zeros(3)))

    # -- bytes ---------------------------------------------------------------------------------
    def _on_bytes_in(self, data: bytes) -> None:
        now_s = self.clock()
        for tap in self._taps:
            tap("in", now_s, data)
        if self._mavsdk is not None:
            self._mavsdk._mavsdk.pass_received_raw_bytes(data)
        heard = self.session.autopilot_heartbeats
        self.session.receive_data(data, now_s)
        if self.session.autopilot_heartbeats != heard:
            self.transport.follow_current_sender()
        self._flush()

    def _write(self, data: bytes) -> None:
        data = self._filter_setpoints(data)
        if not data:
            return
        now_s = self.clock()
        for tap in self._taps:
            tap("out", now_s, data)
        write_to(self, data)

    def _filter_setpoints(self, data: bytes) -> bytes:
        """Every byte MAVSDK sends passes here: drop its SET_POSITION_TARGET_LOCAL_NED unless
        we may command now. MAVSDK repeats the last setpoint at 20 Hz by itself (after a
        heartbeat loss, a pilot's mode change or an abort too), so this is the only place
        that can make sure no stale command reaches the autopilot."""
        kept: list[bytes] = []
        i = 0
        while i < len(data):
            size, msg_id = _frame_size_and_id(data, i)
            if size == 0:
                kept.append(data[i:])  # not a frame we can delimit: pass it on as it is
                break
            frame = data[i : i + size]
            i += size
            if msg_id == MSG_ID_SET_POSITION_TARGET_LOCAL_NED and not self._allow_setpoint(frame):
                self.setpoints_dropped += 1
                continue
            kept.append(frame)
        return b"".join(kept)

    def _allow_setpoint(self, frame: bytes) -> bool:
        st = self.session.state
        if st is None or not self.healthy():
            return False
        if self.machine.wants_control and self._command_fresh():
            return True
        if not self.session.keepalive_allowed(st):
            return False
        # The PX4 keep-alive outside OFFBOARD (or before a first command): zero acceleration only.
        if self._out_parser is None:
            from pymavlink.dialects.v20 import ardupilotmega as mavlink

            self._out_parser = mavlink.MAVLink(None)
            self._out_parser.robust_parsing = True
        try:
            msgs = self._out_parser.parse_buffer(frame) or []
        except Exception:  # pymavlink raises MAVError and struct errors on odd bytes
            return False
        return bool(msgs) and all(
            m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and m.afx == m.afy == m.afz == 0.0
            for m in msgs
        )

    def _command_fresh(self) -> bool:
        """A protection command is current: given, not cancelled, not older than the hold."""
        return self._cmd is not None and self.clock() - self._cmd_s <= self.settings.command_hold_s

    def _flush(self) -> None:
        for packet in self.session.data_to_send():
            self._write(packet)

    # -- takeover ------------------------------------------------------------------------------
    def _on_heartbeat(self, mode: FlightMode, armed: bool, now_s: float) -> None:
        target = self.machine.target
        is_hold = mode.custom_mode in MAVSDK_STOP_MODES.get(mode.kind, set())
        if (
            self._own_hold
            and self.machine.phase is TakeoverPhase.RESTORING
            and target is not None
            and is_hold
            and mode.custom_mode != target.custom_mode
        ):
            return  # our own offboard.stop() passes through Hold on the way back: not a pilot
        if not is_hold and not mode.is_offboard_control:
            self._own_hold = False
        self._do(self.machine.on_heartbeat(mode, armed, now_s), now_s)
        if self.machine.phase in (TakeoverPhase.IDLE, TakeoverPhase.HOLDOFF):
            self._cmd = None

    def _on_lost(self, now_s: float) -> None:
        self._cmd = None
        self._do(self.machine.on_heartbeat_lost(now_s), now_s)

    def _do(self, actions: list[Action], now_s: float) -> None:
        for action in actions:
            if isinstance(action, Notify):
                self.session.notify(action, now_s)
                self._flush()
            elif self.machine.phase is TakeoverPhase.ENTERING:
                self._enqueue(self._start_offboard)
            else:
                self._enqueue(functools.partial(self._restore, action))
        self.session.sync_set_mode(self.machine)

    def _enqueue(self, call: Callable[[], Awaitable[None]]) -> None:
        self._calls.put_nowait(call)

    async def _set_accel(self, a: NDArray[np.float64]) -> None:
        from mavsdk.asyncio.plugins.offboard import AccelerationNed

        if self._offboard is None:
            return
        await self._offboard.set_acceleration_ned(
            AccelerationNed(float(a[0]), float(a[1]), float(a[2]))
        )

    async def _start_offboard(self) -> None:
        if self._offboard is None or self.machine.phase is not TakeoverPhase.ENTERING:
            return
        cmd = self._cmd if self._command_fresh() else None
        await self._set_accel(cmd if cmd is not None else np.zeros(3))
        try:
            await self._offboard.start()
            self._offboard_started = True
        except Exception as exc:
            # e.g. PX4 "temporarily rejected" before a second of setpoints: tick() retries.
            log.info("MAVSDK offboard.start() failed: %s", exc)

    async def _stop_offboard(self) -> None:
        if self._offboard is None:
            return
        with contextlib.suppress(Exception):
            await self._offboard.stop()
        self._offboard_started = False

    def _still_restoring(self, action: SetMode) -> bool:
        """The hand-back ``action`` was made for is still under way (no pilot has taken over)."""
        target = self.machine.target
        return (
            self.machine.phase is TakeoverPhase.RESTORING
            and target is not None
            and target.set_mode_params() == action.params
        )

    async def _restore(self, action: SetMode | Notify) -> None:
        # This runs later, from the call queue: the pilot may have chosen a mode meanwhile, and
        # then neither Hold (stop) nor our previous mode may be asked for.
        if not isinstance(action, SetMode) or not self._still_restoring(action):
            return
        if self._offboard_started:
            self._own_hold = True
            await self._stop_offboard()
            if not self._still_restoring(action):
                return
        self.session.send_set_mode(action, self.machine, self.clock(), self._do)
        self._flush()

    # -- AutopilotLink -------------------------------------------------------------------------
    @property
    def state(self) -> VehicleState | None:
        st = self.session.state
        if st is None:
            return None
        pose = self._poses.latest()
        return st if pose is None else replace(st, pose=pose)

    @property
    def poses(self) -> PoseHistory:
        return self._poses

    @property
    def parameters(self) -> ParameterStore:
        return self.session.parameters

    @property
    def takeover_phase(self) -> TakeoverPhase:
        return self.machine.phase

    def send_acceleration(self, accel_ned_m_s2: ArrayLike) -> bool:
        a = self.session.bound_command(accel_ned_m_s2)
        if a is None:
            self._cmd = None
            return False
        self._cmd, self._cmd_s = a, self.clock()
        if not self.healthy() or self._offboard is None or not self.machine.wants_control:
            return False
        self._accel_latest = a
        if not self._accel_queued:
            self._accel_queued = True
            self._enqueue(self._send_latest_accel)
        self.session.stats.setpoints_sent += 1
        return True

    async def _send_latest_accel(self) -> None:
        self._accel_queued = False
        a, self._accel_latest = self._accel_latest, None
        if a is None or not self.healthy() or not self.machine.wants_control:
            return
        await self._set_accel(a)

    def cancel_command(self) -> None:
        # MAVSDK goes on repeating the last setpoint by itself: with no current command,
        # _allow_setpoint keeps those repeats off the wire. The hold still counts from the last
        # real command, so a takeover left without a new one ends (Hold) when it would have.
        if self._cmd is not None:
            log.info("protection command cancelled")
        self._cmd = None
        self._accel_latest = None

    def set_keepalive(self, enabled: bool) -> None:
        if enabled and not self.session.keepalive_enabled:
            self._last_prestream_s = -math.inf  # refresh MAVSDK's zero setpoint at the next tick
        self.session.set_keepalive(enabled)

    def request_takeover(self) -> None:
        if self._offboard is None:
            self.machine.last_refusal = "MAVSDK has not discovered the autopilot yet"
            return
        refusal = self.session.takeover_refusal()
        if refusal is not None and not self.machine.wants_control:
            self.machine.last_refusal = refusal
            log.info("takeover not started: %s", refusal)
            return
        self._do(self.machine.request_takeover(self.clock()), self.clock())

    def request_hand_back(self) -> None:
        self._cmd = None
        self._accel_latest = None
        now_s = self.clock()
        was_active = self.machine.phase in (TakeoverPhase.ACTIVE, TakeoverPhase.ENTERING)
        prev = self.machine.previous_mode
        self._do(self.machine.request_hand_back(now_s), now_s)
        if was_active and self.machine.phase is TakeoverPhase.IDLE and prev is not None:
            # Already in OFFBOARD/GUIDED before we came: stopping MAVSDK would set Hold, so
            # leave its stream to die out (it is the other client's mode).
            log.info("hand-back without a mode change (vehicle was already in %s)", prev.name)

    def publish_obstacles(self, obstacles: ObstacleDistance) -> None:
        self.session.publish_obstacles(obstacles, self.clock())
        self._flush()

    def status_text(self, text: str, severity: Severity = Severity.INFO) -> None:
        self.session.status_text(text, severity, self.clock())
        self._flush()

    def add_tap(self, tap: TapCallback) -> None:
        self._taps.append(tap)

    async def wait_for_offboard_ready(self, timeout_s: float = 10.0) -> None:
        """Wait until MAVSDK has discovered the autopilot (its plugins exist)."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while self._offboard is None:
            if loop.time() >= deadline:
                raise AutopilotError(
                    f"MAVSDK found no autopilot within {timeout_s:.1f} s on {self.settings.url}"
                )
            await asyncio.sleep(0.02)


def _frame_size_and_id(data: bytes, i: int) -> tuple[int, int]:
    """(length, message id) of the MAVLink frame at ``data[i]``; (0, -1) if there is none."""
    n = len(data) - i
    if n >= 12 and data[i] == 0xFD:
        size = 12 + data[i + 1] + (13 if data[i + 2] & 0x01 else 0)
        msg_id = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
    elif n >= 8 and data[i] == 0xFE:
        size, msg_id = 8 + data[i + 1], data[i + 5]
    else:
        return 0, -1
    return (size, msg_id) if size <= n else (0, -1)
