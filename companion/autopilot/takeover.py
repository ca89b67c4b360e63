"""Takeover and hand-back: a pure state machine (events in, actions out, explicit now_s).

PX4: the link keeps a harmless zero-acceleration stream going while the vehicle is not in OFFBOARD,
so OFFBOARD can be entered at once (PX4 wants >= 2 Hz before the switch); the machine asks for
OFFBOARD (DO_SET_MODE 1, 6), commands while the protection says so, then asks for the mode the
vehicle was in (e.g. AUTO.MISSION: 1, 4, 4). ArduCopter: GUIDED (1, 4), then back (e.g. AUTO: 1, 3).

A mode change the service did not make (a pilot's) ends the takeover at once: stop commanding, do
not switch modes back, and refuse new takeovers for ``holdoff_s``. A lost heartbeat or a disarm
ends it too, without any mode command (the autopilot's own failsafe owns the vehicle then).
If the vehicle is still in the mode we asked for when the link comes back (ArduCopter stays in
GUIDED), the mode to restore is kept: the next takeover reuses it, and a hand-back restores it.

The machine is the only one that re-sends DO_SET_MODE (``tick``); the link sends each SetMode
once and withdraws its pending acknowledgement when the phase leaves ENTERING/RESTORING.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

from companion.autopilot.modes import (
    AutopilotKind,
    FlightMode,
    decode_mode,
    offboard_mode,
    px4_custom_mode,
)

MAV_RESULT_ACCEPTED = 0
MAV_RESULT_TEMPORARILY_REJECTED = 1
MAV_RESULT_IN_PROGRESS = 5


class TakeoverPhase(Enum):
    IDLE = "idle"  # not commanding; takeover possible
    ENTERING = "entering"  # asked for OFFBOARD/GUIDED, waiting for the heartbeat to show it
    ACTIVE = "active"  # in OFFBOARD/GUIDED on our request: protection setpoints go out
    RESTORING = "restoring"  # asked for the previous mode, waiting for the heartbeat to show it
    HOLDOFF = "holdoff"  # a pilot changed mode: no takeover until the hold-off expires


WANTS_CONTROL = (TakeoverPhase.ENTERING, TakeoverPhase.ACTIVE)
"""The phases :attr:`TakeoverMachine.wants_control` is True in (a tuple: the session tests the
phase against it on every command, without the property's call)."""

TICK_QUIET = (TakeoverPhase.IDLE, TakeoverPhase.ACTIVE)
"""The phases :meth:`TakeoverMachine.tick` does nothing in (no switch to retry or time out, no
hold-off to expire): the link's timer skips the call in them (100 times a second)."""


@dataclass(frozen=True, slots=True)
class SetMode:
    """Send MAV_CMD_DO_SET_MODE with these params (to select ``mode``)."""

    params: tuple[float, float, float]
    mode_name: str


@dataclass(frozen=True, slots=True)
class Notify:
    """Tell the operator (STATUSTEXT) and the log. ``severity`` is MAV_SEVERITY."""

    text: str
    severity: int


Action = SetMode | Notify


@dataclass(frozen=True, slots=True)
class TakeoverTimings:
    holdoff_s: float = 5.0  # after a pilot's mode change
    retry_s: float = 0.5  # DO_SET_MODE re-sent at most this often, after a heartbeat not showing it
    switch_timeout_s: float = 2.5  # give up on a mode switch after this long
    # ... unless the autopilot accepted it: then wait this long after the acceptance for a
    # heartbeat to show it (they come at 1 Hz, and the accepted attempt may be a late retry)
    accepted_show_s: float = 1.5
    require_armed: bool = True


def hold_mode(kind: AutopilotKind) -> FlightMode:
    """Where to go when the previous mode cannot be restored: PX4 AUTO.LOITER, ArduCopter LOITER."""
    if kind is AutopilotKind.PX4:
        return decode_mode(kind, px4_custom_mode(4, 3))
    return decode_mode(kind, 5)


class TakeoverMachine:
    """See the module docstring. Feed it heartbeats and requests; carry out what it returns."""

    def __init__(self, timings: TakeoverTimings | None = None) -> None:
        self.timings = timings or TakeoverTimings()
        self.phase = TakeoverPhase.IDLE
        self.mode: FlightMode | None = None  # the vehicle's mode, from the last heartbeat
        self.armed = False
        self.previous_mode: FlightMode | None = None  # the mode to restore
        self.holdoff_until_s = 0.0
        self._target: FlightMode | None = None  # the mode asked for in ENTERING/RESTORING
        self._switch_started_s = 0.0
        self._last_sent_s = 0.0
        self._heartbeat_s = -1.0  # when the last heartbeat came in (-1: none yet)
        self._accepted_s: float | None = None  # when the switch under way was acknowledged
        self._fallback_tried = False
        self.last_refusal: str | None = None
        # The mode to restore after a takeover that ended without a hand-back (link loss, abort)
        # while the vehicle may still be in our OFFBOARD/GUIDED.
        self._orphaned_previous: FlightMode | None = None
        # Danger again while handing back: our restore DO_SET_MODE may still land after we went
        # back to ACTIVE. A heartbeat showing that mode soon after is ours, not a pilot's.
        self._restore_in_flight: FlightMode | None = None
        self._restore_in_flight_until_s = 0.0

    # -- queries -------------------------------------------------------------------------------
    @property
    def commanding(self) -> bool:
        """Protection setpoints may be sent (the autopilot is in OFFBOARD/GUIDED on our request)."""
        return self.phase is TakeoverPhase.ACTIVE

    @property
    def wants_control(self) -> bool:
        """A takeover is on its way in or active (setpoints are worth sending)."""
        return self.phase in WANTS_CONTROL

    @property
    def switching(self) -> bool:
        """A mode switch of ours is under way (a DO_SET_MODE may be waiting for its ack)."""
        return self.phase in (TakeoverPhase.ENTERING, TakeoverPhase.RESTORING)

    @property
    def target(self) -> FlightMode | None:
        """The mode asked for while ``switching`` (None otherwise)."""
        return self._target if self.switching else None

    # -- events --------------------------------------------------------------------------------
    def on_heartbeat(self, mode: FlightMode, armed: bool, now_s: float) -> list[Action]:
        self.mode, self.armed = mode, armed
        self._heartbeat_s = now_s
        actions: list[Action] = []
        if self.phase is TakeoverPhase.HOLDOFF and now_s >= self.holdoff_until_s:
            self.phase = TakeoverPhase.IDLE
        if self.phase in (TakeoverPhase.IDLE, TakeoverPhase.HOLDOFF):
            if not mode.is_offboard_control or not armed:
                self._orphaned_previous = None  # moved on (a failsafe, a pilot): theirs stands
            return actions
        if not armed:
            self._end(TakeoverPhase.IDLE)
            return [Notify("Self-protection ended: vehicle disarmed", 4)]
        target = self._target
        if self.phase is TakeoverPhase.ENTERING:
            if mode.is_offboard_control:
                self.phase = TakeoverPhase.ACTIVE
                actions.append(Notify(f"Self-protection ACTIVE ({mode.name})", 2))
            elif self.previous_mode is None or mode.custom_mode != self.previous_mode.custom_mode:
                actions += self._pilot_override(mode, now_s)
        elif self.phase is TakeoverPhase.ACTIVE:
            landed = self._restore_in_flight
            if mode.is_offboard_control:
                pass
            elif (
                landed is not None
                and mode.custom_mode == landed.custom_mode
                and now_s <= self._restore_in_flight_until_s
            ):
                # Our own hand-back took effect after the danger came back: take over again.
                self._restore_in_flight = None
                actions.append(
                    Notify(f"Self-protection: back in {mode.name}, taking over again", 4)
                )
                actions += self._start_switch(
                    TakeoverPhase.ENTERING, offboard_mode(mode.kind), now_s
                )
            else:
                actions += self._pilot_override(mode, now_s)
        elif self.phase is TakeoverPhase.RESTORING and target is not None:
            if mode.custom_mode == target.custom_mode:
                self._end(TakeoverPhase.IDLE)
                actions.append(Notify(f"Self-protection ended, back in {mode.name}", 5))
            elif not mode.is_offboard_control:
                # Someone chose a third mode while we were handing back: theirs stands.
                actions += self._pilot_override(mode, now_s)
        return actions

    def on_set_mode_ack(
        self, result: int | None, now_s: float, target: FlightMode | None = None
    ) -> list[Action]:
        """COMMAND_ACK for DO_SET_MODE (None: no answer after the retries).

        ``target``: the mode the acknowledged command asked for; an ack for a switch that is no
        longer the one under way (a late answer) is ignored.
        """
        if target is not None and (
            self.target is None or self.target.custom_mode != target.custom_mode
        ):
            return []
        if result in (MAV_RESULT_ACCEPTED, MAV_RESULT_IN_PROGRESS):
            if self.switching and self._accepted_s is None:
                self._accepted_s = now_s  # no more retries; the heartbeat will show it
            return []
        if result is None:
            return []  # the heartbeat decides; a missing ack is handled by the switch timeout
        reason = f"autopilot refused mode {self._target.name if self._target else '?'} ({result})"
        self.last_refusal = reason
        if result == MAV_RESULT_TEMPORARILY_REJECTED and self.phase is TakeoverPhase.ENTERING:
            return []  # e.g. PX4 before a second of setpoints: tick() retries until the timeout
        if self.phase is TakeoverPhase.ENTERING:
            self._end(TakeoverPhase.IDLE)
            return [Notify(f"Self-protection failed: {reason}", 2)]
        if self.phase is TakeoverPhase.RESTORING:
            return self._fallback(now_s, reason)
        return []

    def on_heartbeat_lost(self, now_s: float) -> list[Action]:
        if self.phase in (TakeoverPhase.ENTERING, TakeoverPhase.ACTIVE, TakeoverPhase.RESTORING):
            self._orphan()
            return [Notify("Self-protection stopped: autopilot heartbeat lost", 2)]
        return []

    def abort(self, reason: str, now_s: float) -> list[Action]:
        """End a takeover without any mode command (a fault on our side, e.g. stale commands)."""
        if self.phase in (TakeoverPhase.ENTERING, TakeoverPhase.ACTIVE, TakeoverPhase.RESTORING):
            self._orphan()
            return [Notify(f"Self-protection stopped: {reason}", 2)]
        return []

    def _orphan(self) -> None:
        prev = self.previous_mode
        self._end(TakeoverPhase.IDLE)
        if prev is not None and not prev.is_offboard_control:
            self._orphaned_previous = prev

    def request_takeover(self, now_s: float) -> list[Action]:
        if self.phase is TakeoverPhase.HOLDOFF and now_s >= self.holdoff_until_s:
            self.phase = TakeoverPhase.IDLE
        if self.phase in (TakeoverPhase.ENTERING, TakeoverPhase.ACTIVE):
            return []
        refusal = self._refusal(now_s)
        if refusal is not None:
            self.last_refusal = refusal
            return []
        mode = self.mode
        assert mode is not None  # _refusal checked it
        if self.phase is TakeoverPhase.RESTORING:
            # Danger again while handing back: keep the mode we were going to restore.
            if mode.is_offboard_control:
                self._restore_in_flight = self._target
                self._restore_in_flight_until_s = now_s + self.timings.switch_timeout_s
                self.phase = TakeoverPhase.ACTIVE
                self._target = None
                return [Notify("Self-protection ACTIVE again", 2)]
        else:
            orphan = self._orphaned_previous
            self._orphaned_previous = None
            if orphan is not None and mode.is_offboard_control:
                # Still in our OFFBOARD/GUIDED from a takeover the link lost: restore its mode.
                self.previous_mode = orphan
                self.phase = TakeoverPhase.ACTIVE
                return [Notify(f"Self-protection ACTIVE again (still {mode.name})", 2)]
            self.previous_mode = mode
            if mode.is_offboard_control:
                # Already in OFFBOARD/GUIDED (a ground station's guided flight): command without a
                # switch, and hand back by simply stopping.
                self.phase = TakeoverPhase.ACTIVE
                return [Notify(f"Self-protection ACTIVE (already {mode.name})", 2)]
        target = offboard_mode(mode.kind)
        return self._start_switch(TakeoverPhase.ENTERING, target, now_s)

    def request_hand_back(self, now_s: float) -> list[Action]:
        if self.phase is TakeoverPhase.ENTERING:
            # Not in control yet: abandon; if the switch still lands, the next heartbeat shows
            # OFFBOARD/GUIDED in IDLE, so restore explicitly.
            return self._restore_or_idle(now_s)
        if self.phase is TakeoverPhase.ACTIVE:
            return self._restore_or_idle(now_s)
        orphan, mode = self._orphaned_previous, self.mode
        if self.phase is TakeoverPhase.IDLE and orphan is not None and mode is not None:
            self._orphaned_previous = None
            if mode.is_offboard_control and self.armed:
                # The link was lost mid-takeover and the vehicle is still in our mode.
                self.previous_mode = orphan
                return self._start_switch(TakeoverPhase.RESTORING, orphan, now_s)
        return []

    def tick(self, now_s: float) -> list[Action]:
        """Retries and timeouts of mode switches; hold-off expiry."""
        if self.phase in TICK_QUIET:
            return []
        if self.phase is TakeoverPhase.HOLDOFF and now_s >= self.holdoff_until_s:
            self.phase = TakeoverPhase.IDLE
            return []
        if self.phase not in (TakeoverPhase.ENTERING, TakeoverPhase.RESTORING):
            return []
        target = self._target
        assert target is not None
        accepted = self._accepted_s
        if now_s - self._switch_started_s > self.timings.switch_timeout_s and (
            accepted is None or now_s - accepted > self.timings.accepted_show_s
        ):
            reason = f"mode {target.name} not shown after {self.timings.switch_timeout_s:.1f} s"
            self.last_refusal = reason
            if self.phase is TakeoverPhase.ENTERING:
                self._end(TakeoverPhase.IDLE)
                return [Notify(f"Self-protection failed: {reason}", 2)]
            return self._fallback(now_s, reason)
        if (
            accepted is None
            and now_s - self._last_sent_s >= self.timings.retry_s
            and self._heartbeat_s > self._last_sent_s
        ):
            # Re-sent only once a heartbeat newer than the last attempt still shows the mode it
            # is switching from (on_heartbeat ended the switch otherwise). Heartbeats come at
            # 1 Hz: a pilot's switch made between two blind retries would be overwritten by the
            # second before the machine could see it.
            self._last_sent_s = now_s
            return [SetMode(target.set_mode_params(), target.name)]
        return []

    # -- internals -----------------------------------------------------------------------------
    def _refusal(self, now_s: float) -> str | None:
        if self.mode is None:
            return "no autopilot heartbeat yet"
        if self.mode.kind is AutopilotKind.UNKNOWN:
            return "unknown autopilot (neither PX4 nor ArduPilot)"
        if self.timings.require_armed and not self.armed:
            return "vehicle not armed"
        if self.phase is TakeoverPhase.HOLDOFF:
            return f"pilot hold-off for {self.holdoff_until_s - now_s:.1f} s more"
        return None

    def _start_switch(self, phase: TakeoverPhase, target: FlightMode, now_s: float) -> list[Action]:
        self.phase = phase
        self._target = target
        self._switch_started_s = now_s
        self._last_sent_s = now_s
        self._accepted_s = None
        self._fallback_tried = False
        return [SetMode(target.set_mode_params(), target.name)]

    def _restore_or_idle(self, now_s: float) -> list[Action]:
        prev = self.previous_mode
        if prev is None or prev.is_offboard_control:
            self._end(TakeoverPhase.IDLE)
            return [Notify("Self-protection ended", 5)]
        return self._start_switch(TakeoverPhase.RESTORING, prev, now_s)

    def _fallback(self, now_s: float, reason: str) -> list[Action]:
        assert self.mode is not None
        hold = hold_mode(self.mode.kind)
        if self._fallback_tried or (self._target and self._target.custom_mode == hold.custom_mode):
            self._end(TakeoverPhase.IDLE)
            return [Notify(f"Hand-back failed: {reason}; autopilot failsafe applies", 2)]
        actions: list[Action] = [Notify(f"Hand-back: {reason}; trying {hold.name}", 3)]
        actions += self._start_switch(TakeoverPhase.RESTORING, hold, now_s)
        self._fallback_tried = True
        return actions

    def _pilot_override(self, mode: FlightMode, now_s: float) -> list[Action]:
        self._end(TakeoverPhase.HOLDOFF)
        self._orphaned_previous = None
        self.holdoff_until_s = now_s + self.timings.holdoff_s
        return [Notify(f"Self-protection yielded: mode changed to {mode.name}", 4)]

    def _end(self, phase: TakeoverPhase) -> None:
        self.phase = phase
        self._target = None
        self._restore_in_flight = None
