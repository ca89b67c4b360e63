"""The command policy and the health supervisor (pure logic)."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from companion.daemon.health import HealthLimits, HealthSupervisor
from companion.daemon.policy import (
    NO_THREAT,
    Accelerate,
    Announce,
    CommandPolicy,
    RequestHandBack,
    RequestTakeover,
    StopCommanding,
    Verdict,
    bound_accel,
)

THREAT = Verdict(threat=True, feasible=True, accel_ned_m_s2=(0.0, 9.0, 0.0), reason="ball")


def kinds(actions: list[object]) -> list[str]:
    return [type(a).__name__ for a in actions]


def test_monitor_never_commands() -> None:
    p = CommandPolicy(mode="monitor")
    acts, cmd = p.step(THREAT, now_s=0.0, healthy=True, link_commanding=False)
    assert kinds(acts) == ["Announce"] and cmd == "none"
    acts, cmd = p.step(NO_THREAT, now_s=1.0, healthy=True, link_commanding=False)
    assert kinds(acts) == ["Announce"] and "cleared" in acts[0].text  # type: ignore[attr-defined]


def test_protect_takes_over_bounds_and_hands_back_after_clear_hold() -> None:
    p = CommandPolicy(mode="protect", accel_max_m_s2=6.0, command_hold_s=0.3, clear_hold_s=1.0)
    acts, cmd = p.step(THREAT, now_s=10.0, healthy=True, link_commanding=False)
    assert kinds(acts) == ["Announce", "RequestTakeover", "Accelerate"] and cmd == "accel"
    acc = acts[2]
    assert isinstance(acc, Accelerate)
    assert np.isclose(np.linalg.norm(acc.accel_ned_m_s2), 6.0)
    assert acc.valid_until_s == 10.3
    acts, _ = p.step(THREAT, now_s=10.1, healthy=True, link_commanding=True)
    assert kinds(acts) == ["Accelerate"]  # no second takeover
    acts, cmd = p.step(NO_THREAT, now_s=10.5, healthy=True, link_commanding=True)
    assert cmd == "hold" and isinstance(acts[-1], Accelerate)
    assert acts[-1].accel_ned_m_s2 == (0.0, 0.0, 0.0)
    acts, cmd = p.step(NO_THREAT, now_s=11.2, healthy=True, link_commanding=True)
    assert cmd == "hand_back" and isinstance(acts[0], RequestHandBack)
    acts, cmd = p.step(NO_THREAT, now_s=11.3, healthy=True, link_commanding=False)
    assert acts == [] and cmd == "none"


def test_unhealthy_stops_commands_without_mode_switch() -> None:
    p = CommandPolicy(mode="protect")
    p.step(THREAT, now_s=0.0, healthy=True, link_commanding=False)
    acts, cmd = p.step(
        THREAT, now_s=0.1, healthy=False, link_commanding=True, problems=("stale scans front",)
    )
    assert cmd == "none"
    assert [type(a) for a in acts] == [StopCommanding]
    assert "stale scans front" in acts[0].reason  # type: ignore[union-attr]
    acts, cmd = p.step(THREAT, now_s=0.2, healthy=False, link_commanding=True)
    assert acts == [] and cmd == "none"
    # data returns, still a threat, link still in control: commanding resumes, no new takeover
    acts, cmd = p.step(THREAT, now_s=0.3, healthy=True, link_commanding=True)
    assert kinds(acts) == ["Accelerate"] and cmd == "accel"


def test_pilot_override_ends_engagement_when_clear() -> None:
    p = CommandPolicy(mode="protect")
    p.step(THREAT, now_s=0.0, healthy=True, link_commanding=True)
    acts, cmd = p.step(NO_THREAT, now_s=0.1, healthy=True, link_commanding=False)
    assert not p.engaged and cmd == "none"
    assert not any(isinstance(a, RequestHandBack | RequestTakeover) for a in acts)
    assert any(isinstance(a, Announce) for a in acts)


@given(
    st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=3, max_size=3),
    st.floats(0.1, 20),
)
def test_bound_accel_is_always_finite_and_bounded(a: list[float], limit: float) -> None:
    out = bound_accel((a[0], a[1], a[2]), limit)
    assert np.all(np.isfinite(out))
    assert np.linalg.norm(out) <= limit * (1 + 1e-12)


def test_health_transitions_name_the_input() -> None:
    h = HealthSupervisor(
        HealthLimits(scan_s=0.2, attitude_s=0.3, heartbeat_s=2.0, encoder_s=0.1),
        scanners=("front",),
        encoder=True,
    )
    assert not h.ok
    ev = h.update(0.0, scans_s={"front": None}, attitude_s=None, heartbeat_s=None)
    assert ev == [] and not h.ok  # start-up: nothing seen yet, nothing announced
    ev = h.update(1.0, scans_s={"front": 0.95}, attitude_s=0.99, heartbeat_s=0.5, encoder_s=0.98)
    assert ev == [] and h.ok  # first sighting is not a "recovery"
    ev = h.update(1.5, scans_s={"front": 0.95}, attitude_s=1.45, heartbeat_s=0.5, encoder_s=1.45)
    assert [e.input for e in ev] == ["scan:front"] and ev[0].lost
    assert ev[0].text.startswith("SP: stale scans front") and len(ev[0].text) <= 50
    assert h.problems == ("stale scans front",) and not h.ok
    ev = h.update(3.0, scans_s={"front": 2.99}, attitude_s=2.99, heartbeat_s=0.5, encoder_s=2.99)
    assert {(e.input, e.lost) for e in ev} == {("scan:front", False), ("heartbeat", True)}
    assert "lost heartbeat" in h.problems


def test_no_hand_back_while_the_mission_course_is_still_unsafe() -> None:
    p = CommandPolicy(mode="protect", clear_hold_s=0.5)
    p.step(THREAT, now_s=0.0, healthy=True, link_commanding=True)
    _, cmd = p.step(NO_THREAT, now_s=1.0, healthy=True, link_commanding=True, resume_clear=False)
    assert cmd == "hold" and p.engaged  # the escape is held: resuming would meet the obstacle
    acts, cmd = p.step(NO_THREAT, now_s=1.1, healthy=True, link_commanding=True)
    assert cmd == "hand_back" and isinstance(acts[-1], RequestHandBack)


def test_a_refused_takeover_is_not_asked_again_every_scan() -> None:
    p = CommandPolicy(mode="protect")
    acts, _ = p.step(THREAT, now_s=0.0, healthy=True, link_commanding=False)
    assert any(isinstance(a, RequestTakeover) for a in acts)
    p.takeover_refused(0.0)  # e.g. the pilot's hold-off
    assert not p.engaged
    acts, cmd = p.step(THREAT, now_s=0.5, healthy=True, link_commanding=False)
    assert cmd == "none" and not any(isinstance(a, RequestTakeover | Accelerate) for a in acts)
    acts, _ = p.step(THREAT, now_s=1.05, healthy=True, link_commanding=False)
    assert any(isinstance(a, RequestTakeover) for a in acts)


@given(
    st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=3, max_size=3),
    st.floats(0.1, 20),
)
def test_bound_accel_is_the_numpy_form(a: list[float], limit: float) -> None:
    # the plain-float bound against the numpy form it replaced (np.linalg.norm may use FMA:
    # a few ulps apart at most)
    v = np.array(a)
    if not np.all(np.isfinite(v)):
        want = np.zeros(3)
    else:
        want = v
        big = float(np.max(np.abs(v)))
        if big > 0.0:
            unit = v / big
            if big * float(np.linalg.norm(unit)) > limit:
                want = unit * (limit / float(np.linalg.norm(unit)))
    out = bound_accel((a[0], a[1], a[2]), limit)
    assert out.shape == (3,)
    np.testing.assert_allclose(out, want, rtol=1e-14, atol=0.0)
