"""The daemon's synchronous core: what happens when a scan arrives and on every tick.

:class:`DaemonCore` owns the per-scan pipeline, the health supervisor, the recorder and the
systemd notifier, and talks to an :class:`~companion.autopilot.link.AutopilotLink`. It never
awaits: the asyncio service calls :meth:`on_scan` from the scanner tasks and :meth:`tick` from a
timer; the --fast simulator calls them from its loop on a simulated clock.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.autopilot.link import AutopilotLink
from companion.autopilot.obstacles import obstacle_bins_from_bearings
from companion.autopilot.statustext import TEXT_LEN, Severity
from companion.autopilot.takeover import TakeoverPhase
from companion.daemon.health import HealthEvent, HealthSupervisor
from companion.daemon.pipeline import BodyBearings, Decision, ScanPipeline, StepResult
from companion.daemon.policy import (
    Accelerate,
    Announce,
    RequestHandBack,
    RequestTakeover,
    StopCommanding,
)
from companion.daemon.sdnotify import Notifier
from companion.errors import RecordingError
from companion.recording import Recorder, topics
from companion.types import PoseSample
from drivers.lms2xx.scan import Scan

log = logging.getLogger(__name__)

F64 = NDArray[np.float64]

POSE_WINDOW_S = 0.5
"""Poses older than this before a scan's arrival are not handed to perception: a scan spans
at most ~60 ms (interlaced 0.25 degree, wire time at 38400 baud aside), and converting the whole
history for every scan costs more than the rest of perception."""


PROCESSING_ERROR = "processing error"
"""The health problem a scan the pipeline could not process raises (until the next good one)."""

RECORDING_STOPPED_TEXT = "SP: recording stopped"

# in control, or on the way there (the switch shows only with the next heartbeat); compared by
# identity (an Enum's ``.value`` is a descriptor call, on every scan)
_COMMANDING = (TakeoverPhase.ENTERING, TakeoverPhase.ACTIVE)


class SafeRecorder:
    """A :class:`Recorder` whose failure never stops protection.

    The first :class:`~companion.errors.RecordingError` (a full disk, a yanked card) or OSError
    is logged, the recorder is closed as far as it goes and disabled, and ``on_failure(reason)``
    is called (the core sends "SP: recording stopped"); every later call is a no-op. A message
    that cannot be encoded (a bug) is logged and skipped; the recording goes on.
    """

    def __init__(self, recorder: Recorder, on_failure: Callable[[str], None] | None = None) -> None:
        self.recorder = recorder
        self.on_failure = on_failure
        self.active = True
        self.failure: str | None = None
        self.skipped = 0

    @property
    def path(self) -> Path | None:
        return self.recorder.path

    def _fail(self, exc: BaseException) -> None:
        if not self.active:
            return
        self.active = False
        self.failure = str(exc) or type(exc).__name__
        log.error("recording stopped: %s (self-protection carries on without it)", self.failure)
        try:
            self.recorder.close()
        except Exception as close_exc:  # the file is lost anyway: say so, carry on
            log.warning("the failed recording did not close: %s", close_exc)
        if self.on_failure is not None:
            self.on_failure(self.failure)

    def _skip(self, what: str, exc: Exception) -> None:
        self.skipped += 1
        if self.skipped in (1, 10, 100) or self.skipped % 1000 == 0:
            log.error("%s not recorded (%d so far): %s: %s", what, self.skipped,
                      type(exc).__name__, exc)  # fmt: skip

    def raw(self, topic: str, data: bytes, time_s: float) -> None:
        if not self.active:
            return
        try:
            self.recorder.raw(topic, data, time_s)
        except (RecordingError, OSError) as exc:
            self._fail(exc)

    def can_frame(
        self, arbitration_id: int, data: bytes, time_s: float, *, is_extended_id: bool = False
    ) -> None:
        if not self.active:
            return
        try:
            self.recorder.can_frame(arbitration_id, data, time_s, is_extended_id=is_extended_id)
        except (RecordingError, OSError) as exc:
            self._fail(exc)

    def json(self, topic: str, obj: Mapping[str, Any], time_s: float) -> None:
        if not self.active:
            return
        try:
            self.recorder.json(topic, obj, time_s)
        except (RecordingError, OSError) as exc:
            self._fail(exc)
        except (ValueError, TypeError) as exc:  # not JSON-encodable: skip this one message
            self._skip(f"a {topic} message", exc)

    def poses(self, samples: Sequence[PoseSample], time_s: float) -> int:
        """The pose samples not yet recorded (see :meth:`Recorder.poses`); 0 once failed."""
        if not self.active:
            return 0
        try:
            return self.recorder.poses(samples, time_s)
        except (RecordingError, OSError) as exc:
            self._fail(exc)
        except (ValueError, TypeError) as exc:
            self._skip("a pose sample", exc)
        return 0

    def timers(self, poll_s: Sequence[float], tick_s: float | None, time_s: float) -> None:
        if not self.active:
            return
        try:
            self.recorder.timers(poll_s, tick_s, time_s)
        except (RecordingError, OSError) as exc:
            self._fail(exc)
        except (ValueError, TypeError) as exc:  # (a NaN time: JSON has none)
            self._skip("the timers' times", exc)

    def tick(self, now_s: float | None = None, *, idle: bool = False) -> None:
        if not self.active:
            return
        try:
            self.recorder.tick(now_s, idle=idle)
        except (RecordingError, OSError) as exc:
            self._fail(exc)

    def close(self) -> None:
        """Close the recording; a failure is logged, never raised (the service must exit 0)."""
        if not self.active:
            return
        self.active = False
        try:
            self.recorder.close()
        except (RecordingError, OSError) as exc:
            self.failure = str(exc) or type(exc).__name__
            log.error("closing the recording failed: %s", self.failure)


@dataclass(slots=True)
class CoreStats:
    """Run summary counters (printed at exit, used by `sim`)."""

    scans: int = 0
    decisions_threat: int = 0
    commands: int = 0
    takeovers: int = 0
    hand_backs: int = 0
    max_accel_m_s2: float = 0.0
    first_activation_s: float | None = None
    last_activation_end_s: float | None = None
    activations: int = 0
    errors: int = 0  # scans the pipeline could not process
    health_events: list[str] = field(default_factory=list)


@dataclass(slots=True)
class ScannerGeometry:
    """What OBSTACLE_DISTANCE needs of each scanner: its fixed orientation, its range limit."""

    rotation_body_from_scanner: F64
    max_range_m: float = 80.0


class DaemonCore:
    """See the module docstring."""

    def __init__(
        self,
        *,
        pipeline: ScanPipeline,
        health: HealthSupervisor,
        link: AutopilotLink,
        clock: Callable[[], float],
        geometry: dict[str, ScannerGeometry],
        recorder: Recorder | SafeRecorder | None = None,
        notifier: Notifier | None = None,
        encoder_last_s: Callable[[], float | None] | None = None,
        obstacle_distance_rate_hz: float = 10.0,
        status_rate_s: float = 1.0,
        scan_cause: Callable[[str], str | None] | None = None,
    ) -> None:
        self.pipeline = pipeline
        self.health = health
        self.link = link
        self.clock = clock
        self.geometry = geometry
        if isinstance(recorder, Recorder):
            recorder = SafeRecorder(recorder)
        self.recorder: SafeRecorder | None = recorder
        if recorder is not None:
            recorder.on_failure = self.recording_stopped
            # the link's timer runs, kept for the recording (record_timers, at each tick)
            link.session.poll_times = []
        self.notifier = notifier
        # why a scanner's scans are missing, when its client knows (the scanner flags them all):
        # said at the end of the "stale scans" STATUSTEXT, so the pilot sees why too
        self._scan_cause = scan_cause
        self._encoder_last_s = encoder_last_s
        self._od_interval_s = 1.0 / obstacle_distance_rate_hz
        self._bearings: dict[str, BodyBearings] = {}  # each scanner's beam geometry, kept
        # OBSTACLE_DISTANCE for the autopilot; replay turns it off: it sends nowhere, and no
        # decision depends on it
        self.publish_obstacle_distance = True
        self._next_od_s = -math.inf
        self._shut_down = False  # shutdown() ran (it runs once)
        self._status_interval_s = status_rate_s
        self._next_status_s = -math.inf
        self._next_watchdog_s = -math.inf
        self.last_scan_s: dict[str, float | None] = dict.fromkeys(geometry)
        self.stats = CoreStats()
        self.decisions: list[dict[str, Any]] = []  # kept only when keep_decisions is set
        self.keep_decisions = False
        self.on_step: Callable[[StepResult], None] | None = None
        # a clock to time each scan's stages with (the daemon bench); None: not timed
        self.stage_clock: Callable[[], float] | None = None
        self.last_stages: dict[str, float] = {}  # stage -> clock at its end, for the last scan
        self.processing_error: str | None = None  # the last scan failed: set until a good one
        self._keepalive: bool | None = None  # what set_keepalive was last told
        self._sync_keepalive()

    # -- health ----------------------------------------------------------------------------------
    @property
    def ok(self) -> bool:
        """Every input fresh and the last scan processed: commands may flow."""
        return self.health.ok and self.processing_error is None

    @property
    def problems(self) -> tuple[str, ...]:
        """What is wrong now: the supervisor's problems, and a processing error."""
        extra = () if self.processing_error is None else (PROCESSING_ERROR,)
        return (*self.health.problems, *extra)

    def _sync_keepalive(self) -> None:
        """The PX4 zero keep-alive only in protect mode (SP_ENABLE = 1) while healthy: a monitor
        or a blind companion has no business streaming setpoints at the autopilot."""
        want = (
            self.pipeline.policy.mode == "protect"
            and self.health.ok
            and self.processing_error is None
        )  # (self.ok, without its property call: twice a scan)
        if want != self._keepalive:
            self._keepalive = want
            self.link.set_keepalive(want)

    def _with_cause(self, ev: HealthEvent) -> str:
        """A lost scanner's STATUSTEXT with its client's reason at the end, when there is one
        ("SP: stale scans front (0.3s): LMS error 0x43"), within a STATUSTEXT's 50 characters."""
        if not ev.lost or self._scan_cause is None or not ev.input.startswith("scan:"):
            return ev.text
        cause = self._scan_cause(ev.input[5:])
        return ev.text if not cause else f"{ev.text}: {cause}"[:TEXT_LEN]

    def _health_note(self, now_s: float, text: str, *, lost: bool, source: str) -> None:
        """A health transition: log, STATUSTEXT, record; a loss cancels the command at once."""
        if lost:
            self.link.cancel_command()
        log.log(logging.WARNING if lost else logging.INFO, "%s", text)
        self.stats.health_events.append(f"{now_s:.2f} {text}")
        self.link.status_text(text, Severity.WARNING if lost else Severity.INFO)
        self._event(now_s, "health", text, input=source, lost=lost)

    def recording_stopped(self, reason: str) -> None:
        """The recording failed (or could not start): protection goes on without it."""
        now_s = self.clock()
        log.error("self-protection continues without a recording (%s)", reason)
        self.stats.health_events.append(f"{now_s:.2f} {RECORDING_STOPPED_TEXT}")
        self.link.status_text(RECORDING_STOPPED_TEXT, Severity.WARNING)

    # -- inputs ----------------------------------------------------------------------------------
    def _update_health(
        self, now_s: float, heartbeat_s: float | None, attitude_s: float | None
    ) -> list[HealthEvent]:
        """Feed the supervisor (the link's last heartbeat and pose times, as the caller read
        them), act on its transitions (returned: none in the steady state), then sync the
        keep-alive with the health."""
        enc = self._encoder_last_s
        health = self.health
        # (by position: scans, attitude, heartbeat, encoder)
        events = health.update(
            now_s, self.last_scan_s, attitude_s, heartbeat_s, None if enc is None else enc()
        )
        for ev in events:  # (none in the steady state)
            self._health_note(now_s, self._with_cause(ev), lost=ev.lost, source=ev.input)
        # _sync_keepalive(), inlined (every scan and tick): the same test
        want = (
            health.ok and self.processing_error is None and self.pipeline.policy.mode == "protect"
        )
        if want != self._keepalive:
            self._keepalive = want
            self.link.set_keepalive(want)
        return events

    def _event(self, now_s: float, kind: str, text: str, **extra: Any) -> None:
        if self.recorder is not None:
            self.recorder.json(
                topics.EVENTS, {"time_s": now_s, "kind": kind, "text": text, **extra}, now_s
            )

    def on_scan(self, scanner: str, scan: Scan) -> StepResult | None:
        """A complete scan arrived: decide and act at once.

        Send first: health, perception, solver, policy, then the link's actions (the setpoint
        leaves here); only then the bookkeeping that is not needed to act: the new pose
        samples and the decision record go to the recording (in that order, before anything
        of the next scan, which is all replay needs), OBSTACLE_DISTANCE, the recorder's flush.

        A scan the pipeline cannot process (a bug, or input no stage expected) is a health
        problem, "processing error": the command is cancelled at once, one STATUSTEXT says so,
        it is logged (throttled), counted and recorded as a ``pipeline_error`` event with the
        scan's ``scan_s`` and ``seq`` (so replay can process that scan too), and the service
        stays up: the next scan processed recovers.
        """
        if self._shut_down:
            # The stop has handed back: a scan still buffered when the tasks were cancelled must
            # not take over again (replay skips scans without a decision, as live did)
            return None
        clock = self.stage_clock
        stages = self.last_stages
        if clock is not None:
            stages["entry"] = clock()
        now_s = self.clock()
        link = self.link
        # What the scan reads of the link, in one call: none of it changes during the scan
        # (only the link's receive path and timer change it, never called from here) but the
        # takeover phase, and that only by what a health transition does (read again then).
        st, history, phase = link.scan_inputs()
        recorder = self.recorder
        # the whole history only for the recorder (which writes the samples it has not yet)
        samples = history.samples() if recorder is not None else []
        received_s = scan.received_s
        self.last_scan_s[scanner] = received_s
        latest = history.latest()
        if self._update_health(
            now_s,
            None if st is None else st.heartbeat_s,
            None if latest is None else latest.time_s,
        ):
            phase = link.takeover_phase
        health = self.health
        healthy = health.ok  # (read once: only _update_health changes it)
        pipeline = self.pipeline
        try:
            decision = pipeline.decide(
                scanner,
                scan,
                now_s=now_s,
                poses=history.recent(received_s - POSE_WINDOW_S),
                healthy=healthy,
                problems=() if healthy else health.problems,  # (none while healthy)
                link_commanding=phase in _COMMANDING,
            )
        except Exception as exc:  # one bad scan must not take the service down
            if recorder is not None:
                recorder.poses(samples, now_s)  # before the event replay re-runs it at
            self._pipeline_failed(scanner, scan, now_s, exc)
            return None
        recovered = self.processing_error is not None
        if recovered:
            self.processing_error = None
            self._health_note(now_s, f"SP: {PROCESSING_ERROR}: recovered", lost=False,
                              source="processing")  # fmt: skip
        self._act(decision, now_s)
        if recovered:
            # The keep-alive was synced with the health above; what it depends on (the
            # policy's mode, the supervisor's health, a processing error) changes in between
            # only here: the mode only by SP_ENABLE, from the link's receive path, and the
            # health only in _update_health.
            self._sync_keepalive()
        if clock is not None:
            stages["sent"] = clock()
        # -- after acting: nothing below is on the scan -> setpoint path --------------------
        stats = self.stats
        stats.scans += 1
        if decision.verdict.threat:
            stats.decisions_threat += 1
        result = pipeline.result(decision)
        if recorder is not None:
            # the poses this decision was made from, then the decision (replay feeds them back
            # in this order; only the samples not recorded yet are written)
            recorder.poses(samples, now_s)
            recorder.json(topics.DECISIONS, result.record, now_s)
        if self.keep_decisions:
            self.decisions.append(result.record)
        if clock is not None:
            stages["recorded"] = clock()
        idle = pipeline.idle
        if idle is not None:
            idle()
        if self.publish_obstacle_distance and now_s >= self._next_od_s:
            self._next_od_s = now_s + self._od_interval_s
            self._publish_obstacles(scanner, scan)
        if recorder is not None:
            # the idle moment right after a scan: close and write out the chunk here when due,
            # rather than in the middle of the next scan
            recorder.tick(now_s, idle=True)
        if clock is not None:
            stages["end"] = clock()
        if self.on_step is not None:
            self.on_step(result)
        return result

    def _pipeline_failed(self, scanner: str, scan: Scan, now_s: float, exc: Exception) -> None:
        self.link.cancel_command()  # never fly on a command the failed scan cannot confirm
        self.stats.errors += 1
        what = f"{type(exc).__name__}: {exc}"
        if self.stats.errors in (1, 10, 100) or self.stats.errors % 1000 == 0:
            log.error(
                "scan from %s not processed (%d so far): %s",
                scanner,
                self.stats.errors,
                what,
                exc_info=self.stats.errors == 1,
            )
        scan_s = scan.received_s if math.isfinite(scan.received_s) else None
        self._event(
            now_s,
            "pipeline_error",
            what,
            scanner=scanner,
            scan_s=None if scan_s is None else round(scan_s, 9),
            seq=self.pipeline.seq,
        )
        if self.processing_error is None:
            self.processing_error = what
            self._health_note(now_s, f"SP: {PROCESSING_ERROR}", lost=True, source="processing")
        self._sync_keepalive()

    def _act(self, decision: Decision, now_s: float) -> None:
        refused = False
        for action in decision.actions:
            if isinstance(action, Accelerate):
                if refused:
                    continue  # the link would not take control: there is nothing to command
                a = action.accel_ned_m_s2  # three floats: the link bounds them too
                if self.link.send_acceleration(a):
                    stats = self.stats
                    stats.commands += 1
                    norm = math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
                    if norm > stats.max_accel_m_s2:  # (max(), without its call: the same)
                        stats.max_accel_m_s2 = norm
            elif isinstance(action, RequestTakeover):
                self.link.request_takeover()
                if self.link.takeover_phase not in _COMMANDING:
                    log.warning("self-protection: takeover refused by the link (%s)", action.reason)
                    self.pipeline.policy.takeover_refused(now_s)
                    self._event(now_s, "takeover_refused", action.reason)
                    # the record says what happened: no command, not engaged
                    decision.command = "none"
                    decision.engaged = False
                    refused = True
                    continue
                log.warning("self-protection: taking over (%s)", action.reason)
                self.stats.takeovers += 1
                self.stats.activations += 1
                if self.stats.first_activation_s is None:
                    self.stats.first_activation_s = now_s
                self._event(now_s, "takeover", action.reason)
            elif isinstance(action, RequestHandBack):
                log.warning("self-protection: handing back (%s)", action.reason)
                self.stats.hand_backs += 1
                self.stats.last_activation_end_s = now_s
                self.link.request_hand_back()
                self._event(now_s, "hand_back", action.reason)
            elif isinstance(action, StopCommanding):
                self.link.cancel_command()
                log.warning("self-protection: no commands: %s", action.reason)
                self._event(now_s, "stop_commanding", action.reason)
            elif isinstance(action, Announce):
                log.info("%s", action.detail or action.text)  # the STATUSTEXT may be cut
                self.link.status_text(action.text, Severity(action.severity))
                self._event(now_s, "announce", action.text)

    def _publish_obstacles(self, scanner: str, scan: Scan) -> None:
        geo = self.geometry.get(scanner)
        if geo is None:
            return
        bearings = self._bearings.get(scanner)
        if bearings is None or bearings.rotation_body_from_scanner is not (
            geo.rotation_body_from_scanner
        ):
            bearings = self._bearings[scanner] = BodyBearings(geo.rotation_body_from_scanner)
        bearing, rng, fov_min, fov_max = bearings.of(scan)
        try:
            od = obstacle_bins_from_bearings(
                bearing,
                rng,
                fov_min_rad=fov_min,
                fov_max_rad=fov_max,
                min_range_m=0.1,
                max_range_m=geo.max_range_m,
            )
        except ValueError as exc:
            log.debug("no OBSTACLE_DISTANCE for this scan: %s", exc)
            return
        self.link.publish_obstacles(od)

    # -- timer -----------------------------------------------------------------------------------
    def tick(self) -> None:
        """Health (stale inputs show even when nothing arrives), recorder flush, systemd."""
        now_s = self.clock()
        st, history, _ = self.link.scan_inputs()
        if self.recorder is not None:
            self.recorder.poses(history.samples(), now_s)
            self.record_timers(now_s, now_s)
        latest = history.latest()
        if not self._shut_down:  # (health would turn the PX4 keep-alive on again)
            self._update_health(
                now_s,
                None if st is None else st.heartbeat_s,
                None if latest is None else latest.time_s,
            )
        if self.recorder is not None:
            self.recorder.tick(now_s)
        if self.notifier is not None:
            wd = self.notifier.watchdog_interval_s
            if wd is not None and now_s >= self._next_watchdog_s:
                self._next_watchdog_s = now_s + wd
                self.notifier.watchdog()
            if now_s >= self._next_status_s:
                self._next_status_s = now_s + self._status_interval_s
                line = self.status_line()
                self.notifier.status(line)
                # on a bench (no systemd, no `systemctl status`) the summary is in the log
                log.debug("status: %s", line)

    def status_line(self) -> str:
        """One line for systemd STATUS= and the periodic log."""
        st = self.link.state
        vehicle = "no autopilot" if st is None else f"{st.kind.value} {st.mode.name}"
        health = "healthy" if self.ok else "NOT HEALTHY: " + ", ".join(self.problems)
        line = (
            f"{self.pipeline.policy.mode}, {vehicle}, takeover {self.link.takeover_phase.value}, "
            f"{self.stats.scans} scans, {health}"
        )
        # telemetry the link could not take as it came (since start): shown once there is any,
        # so `systemctl status` shows a link that reorders or holds back the vehicle's messages
        ls = self.link.session.stats
        late, unordered = ls.telemetry_late, ls.telemetry_out_of_order
        if late or unordered:
            line += f"; telemetry {late} late, {unordered} out of order"
        return line

    def record_timers(self, now_s: float, tick_s: float | None) -> None:
        """Record when the link's timer ran since the last call, and the tick that ran at
        ``tick_s`` (None: the stop's, which the service calls before it closes the recorder,
        so that the hand-back's timer runs are recorded too); replay runs both at these times."""
        session = self.link.session
        times = session.poll_times
        if self.recorder is None or times is None:
            return
        session.poll_times = []
        self.recorder.timers(times, tick_s, now_s)

    def shutdown(self) -> None:
        """Stop commanding and hand back if in control; the caller then closes the recorder.
        Once only: the stop calls it as soon as it is requested, and the service's shut-down
        again in case the stop came another way (an error)."""
        if self._shut_down:
            return
        self._shut_down = True
        now_s = self.clock()
        self.pipeline.policy.engaged = False
        self.link.cancel_command()
        self._keepalive = False
        self.link.set_keepalive(False)
        if self.link.takeover_phase in _COMMANDING:
            log.warning("stopping: handing control back to the autopilot")
            self.stats.hand_backs += 1
            self.stats.last_activation_end_s = now_s
            self.link.request_hand_back()
            self._event(now_s, "hand_back", "service stopping")
        self._event(now_s, "stop", "service stopping")
