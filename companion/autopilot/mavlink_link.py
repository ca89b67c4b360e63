"""The pymavlink backend: MavlinkSession driven by an asyncio transport and a timer task."""

from __future__ import annotations

import asyncio
import contextlib
import functools
import logging
import time

from numpy.typing import ArrayLike

from companion.autopilot.codec import SigningSetup
from companion.autopilot.link import (
    AutopilotLink,
    Clock,
    guard_timer_step,
    watch_timer_task,
    write_to,
)
from companion.autopilot.obstacles import ObstacleDistance
from companion.autopilot.parameters import ParameterStore
from companion.autopilot.session import MavlinkSession, TapCallback
from companion.autopilot.settings import LinkSettings, load_signing_key
from companion.autopilot.state import PoseHistory, VehicleState
from companion.autopilot.statustext import Severity
from companion.autopilot.takeover import TakeoverPhase
from companion.autopilot.transports import ByteTransport, transport_for_urls
from companion.errors import TransportError

log = logging.getLogger(__name__)

REOPEN_INTERVAL_S = 1.0


class PymavlinkLink(AutopilotLink):
    """The link over any ByteTransport (from ``settings.url`` unless one is given).

    ``tick_s`` is the timer period (setpoint stream, heartbeat, retries). With
    ``run_timer=False`` nothing runs by itself: the caller drives ``step(now_s)`` (simulation on
    a simulated clock; ``clock`` should then return that clock).
    """

    def __init__(
        self,
        settings: LinkSettings,
        *,
        transport: ByteTransport | None = None,
        parameters: ParameterStore | None = None,
        clock: Clock = time.monotonic,
        wall_clock: Clock = time.time,
        signing_key: bytes | None = None,
        tick_s: float = 0.01,
        run_timer: bool = True,
    ) -> None:
        self.settings = settings
        self.clock = clock
        key = signing_key
        if key is None and settings.signing_key_file is not None:
            key = load_signing_key(settings.signing_key_file)
        signing = (
            None
            if key is None
            else SigningSetup(key, wall_clock(), settings.signing_link_id, settings.require_signed)
        )
        self.transport = (
            transport
            if transport is not None
            else transport_for_urls(settings.url, settings.extra_urls)
        )
        self.session = MavlinkSession(
            settings,
            now_s=clock(),
            parameters=parameters,
            signing=signing,
            datagrams=self.transport.datagrams,
        )
        self.tick_s = tick_s
        self.run_timer = run_timer
        self._task: asyncio.Task[None] | None = None
        self.write_errors = 0
        self.timer_errors = 0
        self.timer_failed = False

    # -- lifecycle -----------------------------------------------------------------------------
    async def connect(self) -> None:
        await self.transport.open(self._on_bytes)
        if self.run_timer:
            self._task = asyncio.create_task(self._timer(), name="mavlink-link-timer")
            watch_timer_task(self, self._task)
        guard_timer_step(self, functools.partial(self.step, self.clock()))

    async def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None
        await self.transport.close()

    async def _timer(self) -> None:
        next_reopen_s = -float("inf")
        while True:
            now_s = self.clock()
            if self.transport.lost and now_s >= next_reopen_s:
                # A TCP peer or a USB serial adapter went away: try again once a second.
                next_reopen_s = now_s + REOPEN_INTERVAL_S
                try:
                    await self.transport.open(self._on_bytes)
                    log.warning("MAVLink link %s re-opened", self.settings.url)
                except TransportError as exc:
                    log.warning("MAVLink link still down: %s", exc)
            guard_timer_step(self, functools.partial(self.step, now_s))
            await asyncio.sleep(self.tick_s)

    def step(self, now_s: float) -> None:
        """Run the session's timers at ``now_s`` and send what is due."""
        session = self.session
        session.poll(now_s)
        if session._out or session._tapped_out:  # (has_output, without two calls: most steps
            self._flush()  # send nothing)

    def _on_bytes(self, data: bytes) -> None:
        heard = self.session.autopilot_heartbeats
        self.session.receive_data(data, self.clock())
        if self.session.autopilot_heartbeats != heard:
            # This datagram came from the autopilot we follow: answer to it, not to whoever
            # sent last (a second ground station or stray traffic on a udpin port).
            self.transport.follow_current_sender()
        self._flush()

    def _flush(self) -> None:
        session = self.session
        if not session.has_output:
            return  # (most timer steps and scans send nothing)
        # Write first, record after: the recorder's tap is not on the scan -> setpoint path.
        for packet in session.data_to_send(defer_taps=True):
            write_to(self, packet)
        session.release_taps()

    # -- AutopilotLink -------------------------------------------------------------------------
    @property
    def state(self) -> VehicleState | None:
        return self.session.state

    def scan_inputs(self) -> tuple[VehicleState | None, PoseHistory, TakeoverPhase]:
        session = self.session  # (the three properties' reads, without their calls)
        return session.state, session.poses, session.machine.phase

    @property
    def poses(self) -> PoseHistory:
        return self.session.poses

    @property
    def parameters(self) -> ParameterStore:
        return self.session.parameters

    @property
    def takeover_phase(self) -> TakeoverPhase:
        return self.session.takeover_phase

    def send_acceleration(self, accel_ned_m_s2: ArrayLike) -> bool:
        session = self.session
        sent = session.send_acceleration(accel_ned_m_s2, self.clock())
        if session._out or session._tapped_out:  # (has_output, as in step: every scan's
            self._flush()  # command; replay's build nothing)
        return sent

    def cancel_command(self) -> None:
        self.session.cancel_command()

    def request_takeover(self) -> None:
        self.session.request_takeover(self.clock())
        self._flush()

    def request_hand_back(self) -> None:
        self.session.request_hand_back(self.clock())
        self._flush()

    def publish_obstacles(self, obstacles: ObstacleDistance) -> None:
        self.session.publish_obstacles(obstacles, self.clock())
        self._flush()

    def status_text(self, text: str, severity: Severity = Severity.INFO) -> None:
        self.session.status_text(text, severity, self.clock())
        self._flush()

    def add_tap(self, tap: TapCallback) -> None:
        self.session.add_tap(tap)
