"""The takeover state machine, pure: events in, actions out, explicit time."""

from __future__ import annotations

from companion.autopilot.modes import AutopilotKind, decode_mode, px4_custom_mode
from companion.autopilot.takeover import (
    Notify,
    SetMode,
    TakeoverMachine,
    TakeoverPhase,
    TakeoverTimings,
)

PX4 = AutopilotKind.PX4
APM = AutopilotKind.ARDUPILOT
MISSION = decode_mode(PX4, px4_custom_mode(4, 4))
OFFBOARD = decode_mode(PX4, px4_custom_mode(6))
POSCTL = decode_mode(PX4, px4_custom_mode(3))
AUTO = decode_mode(APM, 3)
GUIDED = decode_mode(APM, 4)
LOITER = decode_mode(APM, 5)


def set_modes(actions: list[SetMode | Notify]) -> list[tuple[float, float, float]]:
    return [a.params for a in actions if isinstance(a, SetMode)]


def test_px4_takeover_and_hand_back_restore_mission() -> None:
    m = TakeoverMachine(TakeoverTimings(holdoff_s=5.0))
    m.on_heartbeat(MISSION, True, 0.0)
    assert set_modes(m.request_takeover(1.0)) == [(1.0, 6.0, 0.0)]
    assert m.phase is TakeoverPhase.ENTERING and not m.commanding and m.wants_control
    m.on_heartbeat(MISSION, True, 1.2)  # the old mode still shows: keep waiting
    assert m.phase is TakeoverPhase.ENTERING
    acts = m.on_heartbeat(OFFBOARD, True, 1.5)
    assert m.commanding and any(isinstance(a, Notify) for a in acts)
    assert set_modes(m.request_hand_back(3.0)) == [(1.0, 4.0, 4.0)]
    assert m.phase is TakeoverPhase.RESTORING and not m.commanding
    m.on_heartbeat(OFFBOARD, True, 3.2)
    assert m.phase is TakeoverPhase.RESTORING
    m.on_heartbeat(MISSION, True, 3.5)
    assert m.phase is TakeoverPhase.IDLE


def test_ardupilot_takeover_uses_guided_and_restores_auto() -> None:
    m = TakeoverMachine()
    m.on_heartbeat(AUTO, True, 0.0)
    assert set_modes(m.request_takeover(0.0)) == [(1.0, 4.0, 0.0)]
    m.on_heartbeat(GUIDED, True, 0.5)
    assert m.commanding
    assert set_modes(m.request_hand_back(1.0)) == [(1.0, 3.0, 0.0)]
    m.on_heartbeat(AUTO, True, 1.5)
    assert m.phase is TakeoverPhase.IDLE


def test_pilot_mode_change_ends_takeover_without_switching_back_and_holds_off() -> None:
    m = TakeoverMachine(TakeoverTimings(holdoff_s=4.0))
    m.on_heartbeat(MISSION, True, 0.0)
    m.request_takeover(0.0)
    m.on_heartbeat(OFFBOARD, True, 0.5)
    acts = m.on_heartbeat(POSCTL, True, 1.0)
    assert m.phase is TakeoverPhase.HOLDOFF and not m.commanding
    assert set_modes(acts) == []  # no mode command: the pilot's choice stands
    assert set_modes(m.request_takeover(2.0)) == [] and m.phase is TakeoverPhase.HOLDOFF
    assert m.last_refusal is not None and "hold-off" in m.last_refusal
    assert set_modes(m.tick(4.9)) == []
    assert set_modes(m.request_takeover(5.1)) == [(1.0, 6.0, 0.0)]
    assert m.previous_mode == POSCTL  # restores what the pilot chose


def test_mode_change_while_entering_is_a_pilot_override() -> None:
    m = TakeoverMachine()
    m.on_heartbeat(AUTO, True, 0.0)
    m.request_takeover(0.0)
    m.on_heartbeat(LOITER, True, 0.3)
    assert m.phase is TakeoverPhase.HOLDOFF


def test_refused_switch_and_timeout() -> None:
    m = TakeoverMachine(TakeoverTimings(retry_s=0.5, switch_timeout_s=2.0))
    m.on_heartbeat(MISSION, True, 0.0)
    m.request_takeover(0.0)
    acts = m.on_set_mode_ack(4, 0.1)  # MAV_RESULT_FAILED
    assert m.phase is TakeoverPhase.IDLE and any(isinstance(a, Notify) for a in acts)
    m.request_takeover(1.0)
    assert set_modes(m.tick(1.2)) == []
    assert set_modes(m.tick(1.5)) == []  # no heartbeat since the attempt: nothing seen, no retry
    m.on_heartbeat(MISSION, True, 1.6)  # still the old mode
    assert set_modes(m.tick(1.6)) == [(1.0, 6.0, 0.0)]  # retry
    assert set_modes(m.tick(2.2)) == []  # again only after a newer heartbeat
    m.tick(3.1)
    assert m.phase is TakeoverPhase.IDLE and "not shown" in (m.last_refusal or "")


def test_a_retry_never_overwrites_a_pilots_switch_it_has_not_seen() -> None:
    # A review finding: PX4 and ArduPilot send HEARTBEAT at 1 Hz and DO_SET_MODE was re-sent every
    # 0.5 s, so a pilot's switch made between two attempts was overwritten by the next one.
    for entering in (True, False):
        m = TakeoverMachine(TakeoverTimings(retry_s=0.5, switch_timeout_s=2.5))
        m.on_heartbeat(MISSION, True, 0.0)
        m.request_takeover(0.2)
        if not entering:
            m.on_heartbeat(OFFBOARD, True, 1.0)
            assert set_modes(m.request_hand_back(1.2)) == [(1.0, 4.0, 4.0)]
        t0 = 0.2 if entering else 1.2
        m.on_set_mode_ack(1, t0 + 0.05)  # TEMPORARILY_REJECTED: the first attempt failed
        # the pilot switches to POSCTL at t0 + 0.25; the vehicle's heartbeat shows it at t0 + 0.8
        for dt in (0.3, 0.5, 0.6, 0.7):
            assert set_modes(m.tick(t0 + dt)) == [], (entering, dt)
        m.on_heartbeat(POSCTL, True, t0 + 0.8)
        assert m.phase is TakeoverPhase.HOLDOFF, entering
        assert set_modes(m.tick(t0 + 1.0)) == []


def test_restore_refused_falls_back_to_hold() -> None:
    m = TakeoverMachine()
    m.on_heartbeat(MISSION, True, 0.0)
    m.request_takeover(0.0)
    m.on_heartbeat(OFFBOARD, True, 0.2)
    m.request_hand_back(1.0)
    acts = m.on_set_mode_ack(2, 1.1)  # DENIED
    assert set_modes(acts) == [(1.0, 4.0, 3.0)]  # AUTO.LOITER
    assert m.phase is TakeoverPhase.RESTORING


def test_no_takeover_without_heartbeat_or_when_disarmed_and_loss_ends_it() -> None:
    m = TakeoverMachine()
    assert m.request_takeover(0.0) == [] and m.phase is TakeoverPhase.IDLE
    m.on_heartbeat(MISSION, False, 0.0)
    assert m.request_takeover(0.1) == [] and m.last_refusal == "vehicle not armed"
    m.on_heartbeat(MISSION, True, 1.0)
    m.request_takeover(1.0)
    m.on_heartbeat(OFFBOARD, True, 1.2)
    assert set_modes(m.on_heartbeat_lost(4.0)) == [] and m.phase is TakeoverPhase.IDLE


def test_already_in_offboard_needs_no_switch() -> None:
    m = TakeoverMachine()
    m.on_heartbeat(GUIDED, True, 0.0)
    assert set_modes(m.request_takeover(0.0)) == [] and m.commanding
    assert set_modes(m.request_hand_back(1.0)) == [] and m.phase is TakeoverPhase.IDLE


def test_an_ack_for_an_older_switch_is_ignored() -> None:
    m = TakeoverMachine()
    m.on_heartbeat(MISSION, True, 0.0)
    m.request_takeover(0.0)
    m.on_heartbeat(OFFBOARD, True, 0.2)
    m.request_hand_back(1.0)
    assert m.switching and m.target == MISSION
    assert m.on_set_mode_ack(2, 1.1, OFFBOARD) == []  # DENIED, but for the OFFBOARD request
    assert m.phase is TakeoverPhase.RESTORING and m.target == MISSION
    assert set_modes(m.on_set_mode_ack(2, 1.2, MISSION)) == [(1.0, 4.0, 3.0)]


def test_previous_mode_is_kept_across_a_loss_only_while_still_in_our_mode() -> None:
    m = TakeoverMachine()
    m.on_heartbeat(AUTO, True, 0.0)
    m.request_takeover(0.0)
    m.on_heartbeat(GUIDED, True, 0.5)
    m.on_heartbeat_lost(3.0)
    m.on_heartbeat(GUIDED, True, 4.0)  # back, still GUIDED
    assert set_modes(m.request_takeover(4.1)) == [] and m.commanding
    assert set_modes(m.request_hand_back(5.0)) == [(1.0, 3.0, 0.0)]  # AUTO, not GUIDED
    # A loss after which the vehicle has moved on (a failsafe, a pilot): that mode stands.
    m2 = TakeoverMachine()
    m2.on_heartbeat(AUTO, True, 0.0)
    m2.request_takeover(0.0)
    m2.on_heartbeat(GUIDED, True, 0.5)
    m2.on_heartbeat_lost(3.0)
    m2.on_heartbeat(LOITER, True, 4.0)
    assert m2.request_hand_back(4.1) == [] and m2.phase is TakeoverPhase.IDLE
    assert set_modes(m2.request_takeover(4.2)) == [(1.0, 4.0, 0.0)]
    assert m2.previous_mode == LOITER


def _danger_again_while_handing_back() -> TakeoverMachine:
    """In control, hand-back asked (restore to AUTO.MISSION sent), then the danger returns while
    the vehicle still shows OFFBOARD: the machine is ACTIVE again, our restore still in flight."""
    m = TakeoverMachine(TakeoverTimings(holdoff_s=5.0))
    m.on_heartbeat(MISSION, True, 0.0)
    m.request_takeover(0.0)
    m.on_heartbeat(OFFBOARD, True, 0.5)
    assert set_modes(m.request_hand_back(2.0)) == [(1.0, 4.0, 4.0)]
    m.request_takeover(2.1)
    assert m.phase is TakeoverPhase.ACTIVE
    return m


def test_our_own_restore_landing_after_danger_returned_is_not_a_pilot() -> None:
    # Seen in bench_daemon: the late AUTO.MISSION heartbeat (our restore) was taken for a pilot's
    # mode change, the service yielded and held off for 5 s while the threat was still there.
    m = _danger_again_while_handing_back()
    acts = m.on_heartbeat(MISSION, True, 2.6)
    assert m.phase is TakeoverPhase.ENTERING  # taking over again, no hold-off
    assert set_modes(acts) == [(1.0, 6.0, 0.0)]
    assert m.previous_mode == MISSION  # the hand-back still restores the mission
    m.on_heartbeat(OFFBOARD, True, 3.0)
    assert m.commanding


def test_a_third_mode_while_danger_returned_is_still_the_pilots() -> None:
    m = _danger_again_while_handing_back()
    m.on_heartbeat(POSCTL, True, 2.6)
    assert m.phase is TakeoverPhase.HOLDOFF and not m.wants_control


def test_the_restore_mode_long_after_reactivation_is_the_pilots() -> None:
    m = _danger_again_while_handing_back()
    m.on_heartbeat(OFFBOARD, True, 2.5)
    m.on_heartbeat(MISSION, True, 2.1 + m.timings.switch_timeout_s + 1.0)
    assert m.phase is TakeoverPhase.HOLDOFF


def test_a_late_accepted_retry_is_waited_for_not_timed_out() -> None:
    # With retries only after a heartbeat (1 Hz), PX4's "not yet" (TEMPORARILY_REJECTED: the
    # setpoint stream is under a second old) can leave the accepted attempt 2 s into the switch;
    # its heartbeat comes a second later, after the 2.5 s timeout (the latency bench hit this).
    m = TakeoverMachine(TakeoverTimings(retry_s=0.5, switch_timeout_s=2.5, accepted_show_s=1.5))
    m.on_heartbeat(MISSION, True, 0.0)
    assert set_modes(m.request_takeover(0.2)) == [(1.0, 6.0, 0.0)]
    m.on_set_mode_ack(1, 0.21)  # not yet
    m.on_heartbeat(MISSION, True, 1.0)
    assert set_modes(m.tick(1.0)) == [(1.0, 6.0, 0.0)]
    m.on_set_mode_ack(1, 1.01)  # not yet
    m.on_heartbeat(MISSION, True, 2.0)
    assert set_modes(m.tick(2.0)) == [(1.0, 6.0, 0.0)]
    m.on_set_mode_ack(0, 2.01)  # accepted: switched
    m.on_heartbeat(MISSION, True, 2.05)  # sent before the switch: keep waiting, no retry
    for t in (2.6, 2.8, 3.0):
        assert set_modes(m.tick(t)) == [] and m.phase is TakeoverPhase.ENTERING, t
    m.on_heartbeat(OFFBOARD, True, 3.0)
    assert m.commanding
    # an accepted switch that never shows still fails, after the acceptance's wait
    m2 = TakeoverMachine(TakeoverTimings(switch_timeout_s=2.5, accepted_show_s=1.5))
    m2.on_heartbeat(MISSION, True, 0.0)
    m2.request_takeover(0.0)
    m2.on_set_mode_ack(0, 2.0)
    m2.tick(3.4)
    assert m2.phase is TakeoverPhase.ENTERING
    acts = m2.tick(3.6)
    assert m2.phase is TakeoverPhase.IDLE and any(isinstance(a, Notify) for a in acts)
