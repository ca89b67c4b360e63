"""The warm start's exact local candidates (protection.warm), the deferred global search, and
the threat-only check.

warm.candidates must put each candidate on the speed sphere and on the boundaries it claims
(the cone's surface, two cones' crossing, an altitude limit), agree with the single-obstacle
closed form, and decline what it does not handle. decide(defer_global=True) must send a
verified warm answer where the threats changed, flag the deferred search, and the deferred
search must give what decide() without a hint gives. threatened() must be decide()'s threat.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from companion.protection import warm
from companion.protection.cone import min_rotation_fast
from companion.protection.config import ProtectionConfig
from companion.protection.scenarios import ten_obstacle_encounters, ten_obstacle_sequences
from companion.protection.solver import Hint, ObstacleEstimate, decide, threatened

CFG = ProtectionConfig()
ALTITUDE_M = 20.0


def _norm(v: tuple[float, ...]) -> float:
    return math.sqrt(sum(x * x for x in v))


def _cone_excess(
    v: tuple[float, ...], p: tuple[float, ...], vo: tuple[float, ...], r: float
) -> float:
    """angle(w, axis) - alpha (rad) for w = vo - v: zero on the cone's surface."""
    w = np.subtract(vo, v)
    axis = -np.asarray(p) / _norm(p)
    cos_w = float(w @ axis) / float(np.linalg.norm(w))
    return math.acos(min(max(cos_w, -1.0), 1.0)) - math.asin(r / _norm(p))


@settings(max_examples=60, deadline=None)
@given(
    px=st.floats(8.0, 30.0),
    py=st.floats(-3.0, 3.0),
    pz=st.floats(-2.0, 2.0),
    r=st.floats(1.0, 4.0),
    vo_scale=st.floats(0.0, 0.8),
    speed=st.floats(2.0, 8.0),
)
def test_one_cone_candidate_is_the_closed_form_least_rotation(
    px: float, py: float, pz: float, r: float, vo_scale: float, speed: float
) -> None:
    # not a (nearly) static obstacle dead ahead: its least rotations form a ring (every azimuth
    # equal to rounding), the curve has no maximum for Newton to find and warm.candidates
    # rightly declines or picks another point of the ring
    assume(max(math.hypot(py, pz) / px, vo_scale) > 1e-3)
    p, v_r = (px, py, pz), (speed, 0.0, 0.0)
    vo = (-vo_scale * speed, 0.3 * vo_scale, 0.0)
    exact = min_rotation_fast(p, v_r, vo, r, speed)
    if exact is None:
        return
    v_star = exact[0]
    # a hint near the answer, as the last scan's would be
    hint = (v_star[0] * 0.999, v_star[1] + 0.01, v_star[2] - 0.01)
    got = warm.candidates(v_r, [p], [vo], [r], -math.inf, math.inf, hint)
    assert got is not None and got
    best = got[0]
    assert math.isclose(_norm(best), speed, rel_tol=1e-12)
    assert abs(_cone_excess(best, p, vo, r)) < 1e-9
    assert np.allclose(best, v_star, atol=1e-7 * speed), (best, v_star)


def _two_cones() -> tuple[tuple[float, float, float], list[tuple[float, float, float]],
                          list[tuple[float, float, float]], list[float]]:  # fmt: skip
    v_r = (5.0, 0.0, 0.0)
    ps = [(15.0, 1.5, 0.0), (15.0, -2.5, 0.0)]
    vos = [(0.0, 0.0, 0.0), (0.0, 0.0, 0.0)]
    rs = [2.5, 2.5]
    return v_r, ps, vos, rs


def test_two_cones_crossing_lies_on_both_surfaces() -> None:
    """Two balls side by side ahead: each one's own least rotation turns into the other, so the
    answer is where the two cones cross (over or under both)."""
    v_r, ps, vos, rs = _two_cones()
    pad = CFG.robot_radius_m + CFG.margin_m
    obs = [
        ObstacleEstimate(np.array(p), np.array(vo), r - pad)
        for p, vo, r in zip(ps, vos, rs, strict=True)
    ]
    g = decide(v_r, obs)
    assert g.threat and g.feasible and g.search == "global"
    v_g = tuple(g.v_new_ned_m_s.tolist())
    got = warm.candidates(v_r, ps, vos, rs, -math.inf, math.inf, v_g)
    assert got
    on_both = [
        v for v in got
        if all(abs(_cone_excess(v, p, vo, r)) < 1e-9 for p, vo, r in zip(ps, vos, rs, strict=True))
    ]  # fmt: skip
    assert on_both, got
    for v in on_both:
        assert math.isclose(_norm(v), 5.0, rel_tol=1e-12)


def test_altitude_crossing_lies_on_the_limit() -> None:
    v_r = (5.0, 0.0, 0.0)
    p, vo, r = (12.0, 0.0, -1.0), (0.0, 0.0, 0.0), 3.0
    vd_max = 0.5  # the floor allows a slow descent only
    exact = min_rotation_fast(p, v_r, vo, r, 5.0)
    assert exact is not None
    # the closed form climbs or descends; push the hint to the floor's side
    hint = (4.9, 0.5, 0.5)
    got = warm.candidates(v_r, [p], [vo], [r], -math.inf, vd_max, hint)
    assert got is not None
    on_limit = [v for v in got if abs(v[2] - vd_max) < 1e-9]
    assert on_limit
    for v in on_limit:
        assert math.isclose(_norm(v), 5.0, rel_tol=1e-12)


@pytest.mark.parametrize(
    "what, v_r, p, vo, hint",
    [
        ("at rest", (0.0, 0.0, 0.0), (10.0, 0.0, 0.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0)),
        ("inside", (5.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.0, 0.0, 0.0), (5.0, 0.0, 0.0)),
        ("faster", (3.0, 0.0, 0.0), (10.0, 0.5, 0.0), (-4.0, 0.0, 0.0), (3.0, 0.8, 0.0)),
        ("nan hint", (5.0, 0.0, 0.0), (10.0, 0.0, 0.0), (0.0, 0.0, 0.0), (math.nan, 0.0, 0.0)),
    ],
)
def test_declines_what_it_does_not_handle(
    what: str,
    v_r: tuple[float, float, float],
    p: tuple[float, float, float],
    vo: tuple[float, float, float],
    hint: tuple[float, float, float],
) -> None:
    if what == "faster":
        # a hint on the faster obstacle's cone (w = vo - hint along the surface), so that the
        # cone is near and its folding curve is what is declined
        a = -np.asarray(p) / _norm(p)
        e = np.array([-a[1], a[0], 0.0]) / math.hypot(a[0], a[1])
        alpha = math.asin(2.0 / _norm(p))
        u = math.cos(alpha) * a + math.sin(alpha) * e
        hint = tuple((np.asarray(vo) - 3.0 * u).tolist())
    assert warm.candidates(v_r, [p], [vo], [2.0], -math.inf, math.inf, hint) is None, what


def _sequences(
    seed: int, n: int, steps: int
) -> list[list[tuple[np.ndarray, list[ObstacleEstimate]]]]:
    return ten_obstacle_sequences(
        n, steps, seed, CFG, radius_offset_m=-1.5, filler_range_m=(6.0, 30.0),
        filler_radius_m=(0.2, 1.0),
    )  # fmt: skip


def test_deferred_global_sends_warm_and_the_deferred_search_is_the_global_one() -> None:
    """The threats' ids change between scans (re-numbered tracks): without deferral the global
    search runs at once; with it a verified warm answer is sent, global_due is set, and
    decide() without a hint on the same inputs is what the caller passes on. Not deferred: a
    hint whose threats only went away, and an escape."""
    deferred = 0
    for seq in _sequences(20261214, 8, 12):
        prev = decide(seq[0][0], seq[0][1], ALTITUDE_M, CFG)
        for v_r, obs in seq[1:]:
            if prev.hint is None:
                prev = decide(v_r, obs, ALTITUDE_M, CFG)
                continue
            renamed = tuple(k + 1000 for k in prev.hint.threat_key)
            other = Hint(prev.hint.v_new_ned_m_s, prev.hint.feasible, renamed)
            now = decide(v_r, obs, ALTITUDE_M, CFG, hint=other)
            assert now.search in ("", "global")  # not deferred: the search ran
            # threats that only went away, or a last escape: the search runs at once
            gone = Hint(prev.hint.v_new_ned_m_s, True, (*prev.hint.threat_key, 999))
            escaped = Hint(prev.hint.v_new_ned_m_s, False, renamed)
            for h in (gone, escaped):
                e = decide(v_r, obs, ALTITUDE_M, CFG, hint=h, defer_global=True)
                assert not e.global_due and e.search in ("", "global")
            d = decide(v_r, obs, ALTITUDE_M, CFG, hint=other, defer_global=True)
            g = decide(v_r, obs, ALTITUDE_M, CFG)
            if d.search == "warm":
                assert d.global_due
                deferred += 1
                assert d.threat == g.threat and d.drivers == g.drivers
                if d.feasible:
                    assert abs(d.rotation_deg - g.rotation_deg) <= 0.05
                    for ob in obs:
                        r = ob.radius_m + CFG.robot_radius_m + CFG.margin_m
                        w = ob.v_obstacle_ned_m_s - d.v_new_ned_m_s
                        p = ob.p_rel_ned_m
                        t = max(-float(p @ w) / float(w @ w), 0.0)
                        assert float(np.linalg.norm(p + t * w)) >= r * (1 - 1e-9)
            else:
                assert not d.global_due
                assert np.array_equal(d.v_new_ned_m_s, g.v_new_ned_m_s)
            prev = g
    assert deferred >= 20, deferred


def test_threatened_is_decides_threat() -> None:
    cases = ten_obstacle_encounters(
        150, 4242, CFG, radius_offset_m=-1.5, filler_range_m=(6.0, 30.0),
        filler_radius_m=(0.2, 1.0),
    )  # fmt: skip
    seen = {True: 0, False: 0}
    for v_r, obs in cases:
        for v in (v_r, 0.3 * v_r, np.array([0.0, 0.0, 0.0]), -v_r):
            t = threatened(v, obs, CFG)
            assert t == decide(v, obs, ALTITUDE_M, CFG).threat
            seen[t] += 1
    assert seen[True] >= 50 and seen[False] >= 50, seen
