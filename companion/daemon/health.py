"""The health supervisor: is every input fresh enough to command the vehicle?

Pure logic on explicit times (``now_s`` and the companion-clock time each input was last seen),
so the daemon, the --fast simulator and replay share it. A stale input makes the service stop
commanding; each transition (lost / recovered) comes out once, as a :class:`HealthEvent` whose
text is short enough for a STATUSTEXT (50 characters). An input never seen at all is reported
once, ``never_seen_after_s`` after the first update (a wrong port, an unplugged cable).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class HealthLimits:
    """How old each input may be (seconds) before it counts as lost."""

    scan_s: float = 0.25
    attitude_s: float = 0.3
    heartbeat_s: float = 2.0
    encoder_s: float = 0.1


NEVER_SEEN_AFTER_S = 5.0
"""An input not seen this long after start is reported (once) as never seen."""


@dataclass(frozen=True, slots=True)
class HealthEvent:
    """One transition: ``lost`` or ``recovered`` for one input (``scan:front``, ``attitude``...)."""

    time_s: float
    input: str
    lost: bool
    text: str


_LABELS = {
    "attitude": "stale attitude",
    "heartbeat": "lost heartbeat",
    "encoder": "encoder silent",
}


def _label(name: str) -> str:
    if name.startswith("scan:"):
        return f"stale scans {name[5:]}"
    return _LABELS.get(name, name)


class HealthSupervisor:
    """Tracks each input's age; ``ok`` is True only when all are fresh."""

    def __init__(
        self,
        limits: HealthLimits,
        *,
        scanners: tuple[str, ...],
        encoder: bool,
        never_seen_after_s: float = NEVER_SEEN_AFTER_S,
    ) -> None:
        self.limits = limits
        self.never_seen_after_s = never_seen_after_s
        self._start_s: float | None = None  # the first update's time
        self._never_reported: set[str] = set()
        self._inputs: dict[str, float] = {f"scan:{n}": limits.scan_s for n in scanners}
        self._inputs["attitude"] = limits.attitude_s
        self._inputs["heartbeat"] = limits.heartbeat_s
        if encoder:
            self._inputs["encoder"] = limits.encoder_s
        # for the steady state's test (update): each limit as it is in ``_inputs``
        self._scan_limits = tuple((n, self._inputs[f"scan:{n}"]) for n in scanners)
        self._attitude_limit_s = self._inputs["attitude"]
        self._heartbeat_limit_s = self._inputs["heartbeat"]
        self._encoder_limit_s = self._inputs.get("encoder")
        # Nothing has been seen at start: every input is lost until it shows up, but the
        # start-up state is not reported as a transition (it would flood STATUSTEXT at boot);
        # an input still not seen ``never_seen_after_s`` after the first update is, once.
        self._lost: set[str] = set(self._inputs)
        self._ever_ok: set[str] = set()

    @property
    def ok(self) -> bool:
        return not self._lost

    @property
    def problems(self) -> tuple[str, ...]:
        """Readable names of what is missing now ("stale scans front", "lost heartbeat")."""
        if not self._lost:
            return ()  # healthy (every scan asks): nothing to sort and label
        return tuple(_label(n) for n in sorted(self._lost))

    def update(
        self,
        now_s: float,
        scans_s: Mapping[str, float | None],
        attitude_s: float | None,
        heartbeat_s: float | None,
        encoder_s: float | None = None,
    ) -> list[HealthEvent]:
        """Feed the last-seen times; returns the transitions since the previous call.

        (By name or, as the daemon does on every scan, by position: a call by position skips
        the matching of the names.)"""
        if self._start_s is None:
            self._start_s = now_s
        if (
            not self._lost
            # every watched input fresh, by the loop's test below (seen, and
            # ``now_s - seen <= limit``), without building its name -> time table
            and attitude_s is not None
            and now_s - attitude_s <= self._attitude_limit_s
            and heartbeat_s is not None
            and now_s - heartbeat_s <= self._heartbeat_limit_s
            and (
                self._encoder_limit_s is None
                or (encoder_s is not None and now_s - encoder_s <= self._encoder_limit_s)
            )
        ):
            for name, limit in self._scan_limits:
                t_s = scans_s.get(name)
                if t_s is None or not now_s - t_s <= limit:
                    break
            else:
                return []  # the steady state: nothing lost and nothing stale, so no transition
        seen: dict[str, float | None] = {f"scan:{k}": v for k, v in scans_s.items()}
        seen["attitude"] = attitude_s
        seen["heartbeat"] = heartbeat_s
        seen["encoder"] = encoder_s
        events: list[HealthEvent] = []
        grace_over = now_s - self._start_s >= self.never_seen_after_s
        for name, limit in self._inputs.items():
            t = seen.get(name)
            age = None if t is None else now_s - t
            fresh = age is not None and age <= limit
            if fresh and name in self._lost:
                self._lost.discard(name)
                if name in self._ever_ok or name in self._never_reported:
                    events.append(HealthEvent(now_s, name, False, f"SP: {_label(name)}: recovered"))
                self._ever_ok.add(name)
            elif (
                not fresh
                and grace_over
                and name not in self._ever_ok
                and name not in self._never_reported
            ):
                # never fresh since start (a wrong port, an unplugged cable): say so once
                self._never_reported.add(name)
                text = f"SP: {_label(name)} (none since start)"[:50]
                events.append(HealthEvent(now_s, name, True, text))
            elif not fresh and name not in self._lost:
                self._lost.add(name)
                since = "never" if age is None else f"{age:.1f}s"
                events.append(HealthEvent(now_s, name, True, f"SP: {_label(name)} ({since})"))
        return events
