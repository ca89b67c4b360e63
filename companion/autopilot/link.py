"""The interface the daemon holds: ``AutopilotLink``, implemented by the pymavlink and MAVSDK
backends (chosen by ``LinkSettings.backend``; see :func:`companion.autopilot.open_link`)."""

from __future__ import annotations

import asyncio
import logging
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from types import TracebackType

from numpy.typing import ArrayLike

from companion.autopilot.obstacles import ObstacleDistance
from companion.autopilot.parameters import ParameterStore
from companion.autopilot.session import MavlinkSession, TapCallback
from companion.autopilot.settings import LinkSettings
from companion.autopilot.state import PoseHistory, VehicleState
from companion.autopilot.statustext import Severity
from companion.autopilot.takeover import Notify, TakeoverPhase
from companion.autopilot.transports import ByteTransport
from companion.errors import AutopilotTimeoutError, TransportError

log = logging.getLogger(__name__)

Clock = Callable[[], float]


@dataclass(frozen=True, slots=True)
class LinkHealth:
    """A snapshot for the supervisor, the status line and the recording."""

    heartbeat_age_s: float | None  # None: never heard
    healthy: bool  # heartbeat fresh: setpoints may flow
    mode: str | None
    armed: bool
    takeover: TakeoverPhase
    packets_in: int
    packets_out: int
    bad_packets: int  # CRC/length/garbage (skipped)
    rejected_unsigned: int  # dropped for a missing or bad signature
    setpoints_sent: int
    setpoints_refused: int  # NaN/inf offered by the caller
    write_errors: int
    stream_status: dict[int, str]  # message id -> "accepted" / why not


class AutopilotLink(ABC):
    """One MAVLink connection to one autopilot, owned by the daemon.

    Use as ``async with link:`` (or ``await link.connect()`` / ``await link.close()``). Times are
    on the injected ``clock`` (the companion's monotonic clock or a simulated one).
    """

    settings: LinkSettings
    clock: Clock
    session: MavlinkSession  # the protocol state (both backends keep one)
    transport: ByteTransport
    write_errors: int
    timer_errors: int = 0  # exceptions caught in the timer task (logged, then carried on)
    timer_failed: bool = False  # the timer task died: heartbeat, loss detection, retries stopped

    # -- lifecycle -----------------------------------------------------------------------------
    @abstractmethod
    async def connect(self) -> None: ...

    @abstractmethod
    async def close(self) -> None: ...

    async def __aenter__(self) -> AutopilotLink:
        await self.connect()
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.close()

    # -- what is known -------------------------------------------------------------------------
    @property
    @abstractmethod
    def state(self) -> VehicleState | None:
        """The latest VehicleState (None before the first autopilot heartbeat)."""

    @property
    @abstractmethod
    def poses(self) -> PoseHistory: ...

    @property
    @abstractmethod
    def parameters(self) -> ParameterStore: ...

    @property
    @abstractmethod
    def takeover_phase(self) -> TakeoverPhase: ...

    def scan_inputs(self) -> tuple[VehicleState | None, PoseHistory, TakeoverPhase]:
        """``(state, poses, takeover_phase)`` in one call: what the daemon reads of the link for
        every scan (a backend may read them more cheaply than one property at a time; a
        subclass that overrides one of those properties overrides this too)."""
        return self.state, self.poses, self.takeover_phase

    def heartbeat_age_s(self) -> float | None:
        st = self.state
        return None if st is None else st.age_s(self.clock())

    def healthy(self) -> bool:
        """The autopilot's heartbeat is fresh and our timer runs: setpoints can flow."""
        if self.timer_failed:
            return False
        age = self.heartbeat_age_s()
        return age is not None and age <= self.settings.heartbeat_timeout_s

    def health(self) -> LinkHealth:
        session, st = self.session, self.state
        stats = session.stats
        return LinkHealth(
            heartbeat_age_s=self.heartbeat_age_s(),
            healthy=self.healthy(),
            mode=None if st is None else st.mode_name,
            armed=False if st is None else st.armed,
            takeover=self.takeover_phase,
            packets_in=stats.packets_in,
            packets_out=stats.packets_out,
            bad_packets=session.codec.bad_count,
            rejected_unsigned=session.codec.rejected_count,
            setpoints_sent=stats.setpoints_sent,
            setpoints_refused=stats.setpoints_refused,
            write_errors=self.write_errors,
            stream_status=dict(session.stream_status),
        )

    async def wait_for_autopilot(self, timeout_s: float = 10.0) -> VehicleState:
        """Wait (real time) until the autopilot has been heard; AutopilotTimeoutError if not."""
        return await self._wait(lambda: self.state, timeout_s, "no autopilot heartbeat")

    async def wait_for_pose(self, timeout_s: float = 10.0) -> VehicleState:
        def ready() -> VehicleState | None:
            st = self.state
            return st if st is not None and st.pose is not None else None

        return await self._wait(ready, timeout_s, "no LOCAL_POSITION_NED + ATTITUDE")

    async def _wait(
        self, ready: Callable[[], VehicleState | None], timeout_s: float, what: str
    ) -> VehicleState:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while True:
            st = ready()
            if st is not None:
                return st
            if loop.time() >= deadline:
                raise AutopilotTimeoutError(
                    f"{what} within {timeout_s:.1f} s on {self.settings.url}: is the autopilot "
                    "(or mavlink-router) sending to this address, and the url right?"
                )
            await asyncio.sleep(0.02)

    async def wait_for_phase(
        self, phases: tuple[TakeoverPhase, ...], timeout_s: float
    ) -> TakeoverPhase:
        """Wait (real time) until the takeover reaches one of ``phases``; returns the phase."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while self.takeover_phase not in phases and loop.time() < deadline:
            await asyncio.sleep(0.01)
        return self.takeover_phase

    # -- commanding ----------------------------------------------------------------------------
    @abstractmethod
    def send_acceleration(self, accel_ned_m_s2: ArrayLike) -> bool:
        """A fresh protection command (m/s^2, local NED). Bounded; NaN/inf refused (False).
        Sent only while a takeover allows it; True if it went out."""

    @abstractmethod
    def cancel_command(self) -> None:
        """Drop the current command at once (the protection's data went stale, its pipeline
        failed, or it stopped commanding): the repeats of the last command for
        ``command_hold_s`` stop now, and no command setpoint leaves until the next
        :meth:`send_acceleration`. The takeover itself goes on (hand back with
        :meth:`request_hand_back`); the PX4 zero keep-alive is governed by :meth:`set_keepalive`.
        """

    @property
    def keepalive_enabled(self) -> bool:
        """What :meth:`set_keepalive` last asked for (at first ``settings.px4_keepalive``)."""
        return self.session.keepalive_enabled

    def set_keepalive(self, enabled: bool) -> None:
        """Turn the PX4 zero-acceleration keep-alive on or off.

        The keep-alive (zero setpoints at ``setpoint_rate_hz`` while a PX4 vehicle is outside
        OFFBOARD) lets OFFBOARD be entered at once. It starts as ``settings.px4_keepalive``; this
        replaces that. It is suspended while the SP_ENABLE parameter is 0, and never goes to
        ArduPilot, nor while the autopilot's heartbeat is stale.
        """
        self.session.set_keepalive(enabled)

    @abstractmethod
    def request_takeover(self) -> None:
        """Start taking control (non-blocking); see takeover_phase."""

    @abstractmethod
    def request_hand_back(self) -> None:
        """Stop commanding and restore the vehicle's previous mode (non-blocking)."""

    async def takeover(self, timeout_s: float = 3.0) -> bool:
        """Take control; True once the autopilot shows OFFBOARD/GUIDED on our request."""
        self.request_takeover()
        phase = await self.wait_for_phase(
            (TakeoverPhase.ACTIVE, TakeoverPhase.IDLE, TakeoverPhase.HOLDOFF), timeout_s
        )
        return phase is TakeoverPhase.ACTIVE

    async def hand_back(self, timeout_s: float = 3.0) -> bool:
        """Hand back; True once the previous mode shows again (or no switch was needed)."""
        self.request_hand_back()
        phase = await self.wait_for_phase((TakeoverPhase.IDLE, TakeoverPhase.HOLDOFF), timeout_s)
        return phase is TakeoverPhase.IDLE

    # -- publishing ----------------------------------------------------------------------------
    @abstractmethod
    def publish_obstacles(self, obstacles: ObstacleDistance) -> None: ...

    @abstractmethod
    def status_text(self, text: str, severity: Severity = Severity.INFO) -> None: ...

    def on_notify(self, hook: Callable[[Notify], None]) -> None:
        """``hook(event)`` for every takeover event (active, ended, yielded, refused, failed)."""
        self.session.on_notify(hook)

    @abstractmethod
    def add_tap(self, tap: TapCallback) -> None:
        """Call ``tap(direction, time_s, data)`` for every MAVLink byte in and out."""


def guard_timer_step(link: AutopilotLink, step: Callable[[], None]) -> None:
    """One iteration of a link's timer task: an exception is logged and counted, never allowed
    to end the task (heartbeat, loss detection and retries must keep running)."""
    try:
        step()
    except Exception:
        link.timer_errors += 1
        if link.timer_errors in (1, 10, 100) or link.timer_errors % 1000 == 0:
            log.exception("MAVLink link timer step failed (%d so far)", link.timer_errors)


def watch_timer_task(link: AutopilotLink, task: asyncio.Task[None]) -> None:
    """Mark ``link`` unhealthy if its timer task ends other than by cancellation."""

    def done(t: asyncio.Task[None]) -> None:
        if t.cancelled():
            return
        link.timer_failed = True
        log.error("MAVLink link timer stopped (%r): the link is unhealthy", t.exception())

    task.add_done_callback(done)


def write_to(link: AutopilotLink, data: bytes) -> None:
    """Write to ``link.transport``; a failure is counted and logged now and then."""
    try:
        link.transport.write(data)
    except TransportError as exc:
        link.write_errors += 1
        if link.write_errors in (1, 10, 100) or link.write_errors % 1000 == 0:
            log.warning("MAVLink write failed (%d so far): %s", link.write_errors, exc)
