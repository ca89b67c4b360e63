"""When to command: the step from "the solver says" to "the link does", as pure logic.

Inputs each scan: the solver's verdict, whether every input is fresh (the health supervisor),
the service mode and whether the link is in control (its takeover machine). Outputs: actions for
the link. The rules:

- ``monitor``: never take over, never command; announce a threat's start and end (STATUSTEXT).
- ``protect``: a threat with fresh inputs -> take over (once) and command the bounded
  acceleration, valid for ``command_hold_s`` only (the setpoint streamer never repeats it longer).
  While in control and the threat is gone, hold the escape course (the verdict's acceleration:
  zero, or what keeps the speed flown before the takeover against drag, see
  ``stages.speed_kept``) until it has stayed gone for ``clear_hold_s`` *and* the course flown
  before the takeover (the mission's velocity) would be clear too, then hand back: handing
  back while the mission would steer straight back at the obstacle only starts the encounter
  again.
- Inputs not fresh: command nothing at all. The autopilot's own offboard-loss failsafe
  (COM_OF_LOSS_T on PX4, GUID_TIMEOUT on ArduPilot) then owns the vehicle; the policy does not
  switch modes on data it cannot trust.
- A pilot's mode change is handled by the link's takeover machine (it stops commanding and holds
  off); the policy sees ``link_commanding`` turn False while engaged, drops the engagement (the
  pilot wins, even while the threat lasts) and does not ask again until that threat has cleared.
- Switched to ``monitor`` (SP_ENABLE = 0) while engaged: hand back at once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from companion.perception.slots import slot_setters
from companion.types import Vec3

MAV_SEVERITY_CRITICAL = 2
MAV_SEVERITY_WARNING = 4
MAV_SEVERITY_NOTICE = 5
MAV_SEVERITY_INFO = 6


@dataclass(frozen=True, slots=True)
class Verdict:
    """The solver's answer for one scan, reduced to what the policy and the record need."""

    threat: bool
    feasible: bool
    accel_ned_m_s2: tuple[float, float, float]
    reason: str = ""
    t_cpa_s: float | None = None
    d_cpa_m: float | None = None
    d_cpa_new_m: float | None = None
    rotation_deg: float = 0.0
    obstacle: int | None = None  # index of the obstacle that drove the answer


NO_THREAT = Verdict(threat=False, feasible=True, accel_ned_m_s2=(0.0, 0.0, 0.0), reason="clear")


@dataclass(frozen=True, slots=True)
class Accelerate:
    """Stream this acceleration setpoint (local NED) until ``valid_until_s``, no longer."""

    accel_ned_m_s2: tuple[float, float, float]
    valid_until_s: float


@dataclass(frozen=True, slots=True)
class RequestTakeover:
    reason: str


@dataclass(frozen=True, slots=True)
class RequestHandBack:
    reason: str


@dataclass(frozen=True, slots=True)
class StopCommanding:
    """Stop streaming at once (inputs not fresh): no mode switch, the autopilot's failsafe acts."""

    reason: str


@dataclass(frozen=True, slots=True)
class Announce:
    text: str  # the STATUSTEXT: at most 50 characters, so one message carries it
    severity: int
    detail: str = ""  # the whole text when ``text`` had to be cut (the log line says it all)


PolicyAction = Accelerate | RequestTakeover | RequestHandBack | StopCommanding | Announce

# Accelerate(a, t) through its slots' setters: every commanded scan makes one, and a frozen
# dataclass's __init__ costs three times as much (ImportError if its fields are not these)
_SET_ACCEL, _SET_VALID_UNTIL = slot_setters(Accelerate, ("accel_ned_m_s2", "valid_until_s"))


def _accelerate(accel_ned_m_s2: tuple[float, float, float], valid_until_s: float) -> Accelerate:
    """``Accelerate(accel_ned_m_s2, valid_until_s)``, the same instance."""
    a: Accelerate = object.__new__(Accelerate)
    _SET_ACCEL(a, accel_ned_m_s2)
    _SET_VALID_UNTIL(a, valid_until_s)
    return a


def bound_accel(accel_ned_m_s2: Vec3 | tuple[float, float, float], limit_m_s2: float) -> Vec3:
    """Clamp the norm to ``limit_m_s2``; NaN or inf become zero (never sent)."""
    x, y, z = np.asarray(accel_ned_m_s2, dtype=np.float64).reshape(3).tolist()
    return np.array(bound_norm(x, y, z, limit_m_s2))


def bound_norm(x: float, y: float, z: float, limit_m_s2: float) -> tuple[float, float, float]:
    """:func:`bound_accel` on three floats (every commanded scan runs it: numpy's per-call
    cost on a 3-vector is most of the time there)."""
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        return (0.0, 0.0, 0.0)
    big = max(abs(x), abs(y), abs(z))
    if big == 0.0:
        return (x, y, z)
    # scaled first, so that the norm of huge values cannot overflow
    ux, uy, uz = x / big, y / big, z / big
    n_unit = math.sqrt(ux * ux + uy * uy + uz * uz)
    if big * n_unit > limit_m_s2 > 0:
        scale = limit_m_s2 / n_unit
        return (ux * scale, uy * scale, uz * scale)
    return (x, y, z)


@dataclass(slots=True)
class CommandPolicy:
    """See the module docstring. One instance per run; ``step`` once per processed scan."""

    mode: Literal["monitor", "protect"]
    accel_max_m_s2: float = 6.0
    command_hold_s: float = 0.3
    clear_hold_s: float = 1.0
    engaged: bool = False  # we asked for control and have not handed back
    yielded: bool = False  # the link let go mid-threat (a pilot): no takeover until it clears
    threat_active: bool = False
    last_threat_s: float | None = None
    resume_velocity_ned_m_s: tuple[float, float, float] | None = None  # set by the pipeline
    retry_takeover_s: float = 1.0  # after the link refused a takeover, ask again this much later
    _retry_after_s: float = -math.inf
    _was_healthy: bool = True

    def takeover_refused(self, now_s: float) -> None:
        """The link did not start the takeover (pilot hold-off, disarmed, no heartbeat...)."""
        self.engaged = False
        self._retry_after_s = now_s + self.retry_takeover_s

    def step(
        self,
        verdict: Verdict,
        *,
        now_s: float,
        healthy: bool,
        link_commanding: bool,
        problems: tuple[str, ...] = (),
        resume_clear: bool = True,
    ) -> tuple[list[PolicyAction], str]:
        """Actions for this scan and a one-word summary of the command (for the record).

        ``link_commanding``: the link is in control or switching to it (its takeover is entering
        or active); False while engaged means the link let go (a pilot, a failsafe, a refusal).
        ``resume_clear``: flying the pre-takeover velocity again would meet no threat.
        """
        actions: list[PolicyAction] = []
        threat = verdict.threat and healthy
        if threat and not self.threat_active:
            self.threat_active = True
            what = "avoiding" if self.mode == "protect" else "monitor: threat"
            full = f"SP {what} ({verdict.reason})"
            actions.append(
                Announce(full[:50], MAV_SEVERITY_WARNING, full if len(full) > 50 else "")
            )
        elif healthy and not verdict.threat and self.threat_active:
            self.threat_active = False
            actions.append(Announce("SP threat cleared", MAV_SEVERITY_NOTICE))
        if threat:
            self.last_threat_s = now_s

        if self.mode == "monitor":
            self._was_healthy = healthy
            if self.engaged:
                # SP_ENABLE went to 0 mid-avoidance: monitor never holds the vehicle. Hand back
                # now rather than leave it in OFFBOARD/GUIDED with no commands.
                self.engaged = False
                if link_commanding:
                    actions.append(RequestHandBack("SP disabled"))
                    return actions, "hand_back"
            return actions, "none"

        if not healthy:
            if self._was_healthy and self.engaged:
                actions.append(StopCommanding(", ".join(problems) or "inputs not fresh"))
            if not link_commanding:
                # The autopilot's failsafe or a pilot has the vehicle. Let go while engaged, it
                # is the pilot's as in the healthy case below: a pilot may well take over
                # *because* the service went blind, and must not have the vehicle taken back when
                # the data returns with the threat still there. Only a fresh scan that shows this
                # threat gone lets a new one ask again.
                if self.engaged:
                    self.yielded = True
                self.engaged = False
            self._was_healthy = False
            return actions, "none"
        self._was_healthy = True

        if self.engaged and not link_commanding:
            # The link let go (a pilot's mode change, a failsafe): the pilot wins. Nothing is
            # sent any more, so the record says "none", and this threat does not make us ask
            # again: only a new one (after this one has cleared) does.
            self.engaged = False
            self.yielded = threat
        if self.yielded and not threat:
            self.yielded = False
        if threat and self.yielded:
            return actions, "none"
        if threat:
            if not self.engaged:
                if now_s < self._retry_after_s:
                    return actions, "none"  # the link just refused: do not ask every scan
                actions.append(RequestTakeover(verdict.reason or "threat"))
                self.engaged = True
            ax, ay, az = verdict.accel_ned_m_s2
            a3 = bound_norm(float(ax), float(ay), float(az), self.accel_max_m_s2)
            actions.append(_accelerate(a3, now_s + self.command_hold_s))
            return actions, "accel"
        if self.engaged:
            since = now_s - (self.last_threat_s if self.last_threat_s is not None else now_s)
            if since >= self.clear_hold_s and resume_clear:
                self.engaged = False
                actions.append(RequestHandBack(f"clear for {since:.1f} s"))
                return actions, "hand_back"
            # the verdict's acceleration: zero, or (the solver stage keeping the speed flown
            # before the takeover) what brings the speed back to it against drag
            ax, ay, az = verdict.accel_ned_m_s2
            a3 = bound_norm(float(ax), float(ay), float(az), self.accel_max_m_s2)
            actions.append(_accelerate(a3, now_s + self.command_hold_s))
            return actions, "hold"
        return actions, "none"
