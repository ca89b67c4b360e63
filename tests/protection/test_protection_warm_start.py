"""decide() with a warm start (the last scan's hint) against the global search, scan by scan.

A warm answer must pass the exact safety check (every cone, the floor, the speed), be as good
as the global search's to within 0.05 degrees of rotation over slowly changing encounters, be
deterministic, and fall back to the global search when the threats change or the hint is stale.
Without a hint decide() must give bit for bit what it gave before warm starts existed (the
golden file was written by the code before the change, over the same cases as below).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from companion.protection import general
from companion.protection.config import ProtectionConfig
from companion.protection.scenarios import (
    generate,
    ten_obstacle_encounters,
    ten_obstacle_sequences,
)
from companion.protection.solver import (
    GLOBAL_EVERY_SCANS,
    Decision,
    Hint,
    ObstacleEstimate,
    decide,
    vertical_limits,
)
from companion.protection.threat import closest_approach

CFG = ProtectionConfig()
ALTITUDE_M = 20.0
GOLDEN = Path(__file__).parent / "data" / "decide_golden_before_warm.json"
CONFIGS = {"paper": CFG, "speed": ProtectionConfig(mode="speed")}
ROTATION_TOL_DEG = 0.05  # measured: at most 0.003 deg over 60 sequences of 30 scans


def _sequences(
    seed: int, n: int, steps: int
) -> list[list[tuple[np.ndarray, list[ObstacleEstimate]]]]:
    return ten_obstacle_sequences(
        n,
        steps,
        seed,
        CFG,
        radius_offset_m=-1.5,
        filler_range_m=(6.0, 30.0),
        filler_radius_m=(0.2, 1.0),
    )


def _assert_safe(d: Decision, v_r: np.ndarray, obs: list[ObstacleEstimate]) -> None:
    """The exact check: speed kept, floor kept, the threats passed outside their radius (on or
    outside their cones: at any time) and every other obstacle within the horizon.

    The others within the horizon, as decide() defines a threat (config.horizon_s): one that
    cannot reach its safety sphere within it is no constraint, and the answer may pass it
    closer later (seed 25289: one at 29 m passed at 2.01 m < 2.07 m after 8.4 s, 12 m away
    within the 5 s; the global search's answer too)."""
    cfg = CFG
    v = d.v_new_ned_m_s
    assert math.isclose(float(np.linalg.norm(v)), float(np.linalg.norm(v_r)), rel_tol=1e-9)
    _, vd_max = vertical_limits(ALTITUDE_M, cfg)
    assert v[2] <= vd_max + 1e-9
    for i, ob in enumerate(obs):
        r = ob.radius_m + cfg.robot_radius_m + cfg.margin_m
        horizon_s = math.inf if i in d.drivers else cfg.horizon_s
        w = ob.v_obstacle_ned_m_s - v
        miss = float(closest_approach(ob.p_rel_ned_m, w, horizon_s)[1])
        assert miss >= r * (1 - 1e-9), (miss, r, d.reason, d.search)


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = float(a @ b) / float(np.linalg.norm(a) * np.linalg.norm(b))
    return math.degrees(math.acos(min(max(c, -1.0), 1.0)))


def _golden_cases() -> list[tuple[str, np.ndarray, list[ObstacleEstimate], float]]:
    out = []
    for mode, cfg in CONFIGS.items():
        cases = ten_obstacle_encounters(
            120, 777, cfg, radius_offset_m=-1.5, filler_range_m=(6.0, 30.0),
            filler_radius_m=(0.2, 1.0),
        )  # fmt: skip
        out += [(mode, v_r, obs, 20.0) for v_r, obs in cases]
        enc = generate("several", 120, 778)
        for i in range(enc.n):
            obs = [
                ObstacleEstimate(enc.p_rel_m[i, j], enc.v_obstacle_m_s[i, j],
                                 float(enc.safety_radius_m[i, j]) - 1.5)
                for j in range(3)
            ]  # fmt: skip
            out.append((mode, enc.v_robot_m_s[i], obs, 3.0))
    return out


def test_no_hint_matches_before_warm_starts() -> None:
    # recorded (as float.hex) before warm starts existed; bit for bit until the searches were
    # compiled (protection.compiled sums in another order than numpy's einsum): now to 1e-9
    golden = json.loads(GOLDEN.read_text())
    cases = _golden_cases()
    assert len(golden) == len(cases) == 480
    searched = 0
    for (mode, v_r, obs, alt), want in zip(cases, golden, strict=True):
        d = decide(v_r, obs, alt, CONFIGS[mode])
        assert [d.reason, d.feasible] == want[3:]
        np.testing.assert_allclose(
            d.v_new_ned_m_s, [float.fromhex(x) for x in want[:3]], rtol=1e-9, atol=1e-12
        )
        assert d.search in ("", "global")
        searched += d.search == "global"
    assert searched >= 300  # the general search itself was compared, not only the shortcuts


def test_warm_answers_are_safe_and_match_the_global_search() -> None:
    warm = worst = 0.0
    n_warm = 0
    for seq in _sequences(20261216, 12, 30):
        hint: Hint | None = None
        for v_r, obs in seq:
            g = decide(v_r, obs, ALTITUDE_M, CFG)
            d = decide(v_r, obs, ALTITUDE_M, CFG, hint=hint)
            assert d.threat == g.threat and d.drivers == g.drivers
            if d.search == "warm":
                n_warm += 1
                assert d.feasible
                _assert_safe(d, v_r, obs)
                gap = d.rotation_deg - g.rotation_deg
                worst = max(worst, abs(gap))
                warm = max(warm, _angle_deg(d.v_new_ned_m_s, g.v_new_ned_m_s))
                assert abs(gap) <= ROTATION_TOL_DEG, (d.rotation_deg, g.rotation_deg)
                assert d.hint is not None and hint is not None
                assert d.hint.scans_since_global == hint.scans_since_global + 1
            else:
                # everything but a warm answer is the global one, bit for bit
                assert np.array_equal(d.v_new_ned_m_s, g.v_new_ned_m_s)
                assert d.reason == g.reason and d.search == g.search
            hint = d.hint
    assert n_warm >= 50, n_warm
    print(f"warm: {n_warm} answers, |rotation - global| <= {worst:.4f} deg, apart <= {warm:.4f}")


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1), stride=st.integers(1, 3))
@example(seed=1236, stride=1)  # a better basin opens while the warm answer keeps the old one
@example(seed=25289, stride=1)  # an obstacle out of reach within the horizon, passed closer later
def test_warm_property_over_slowly_changing_encounters(seed: int, stride: int) -> None:
    """Any seeded encounter, flown forward 1-3 scans per step: every warm answer is safe, and
    one that is worse than the global search's is kept at most until the next global search.

    Closeness to the global answer is not a guarantee here: when a better basin opens while
    the warm answer's basin stays feasible, the refinement stays in the old one (seed 1236: up
    to 0.34 deg worse) until the global search due every GLOBAL_EVERY_SCANS scans, or at a
    change of threats, finds it. The fixed sequences above check how close warm answers are in
    the usual case."""
    seq = _sequences(seed, 1, 2 * GLOBAL_EVERY_SCANS + 8)[0][::stride]
    hint: Hint | None = None
    worse_since: int | None = None  # step of the first warm answer of a worse run
    for step, (v_r, obs) in enumerate(seq):
        d = decide(v_r, obs, ALTITUDE_M, CFG, hint=hint)
        if d.search == "warm" and d.feasible:
            _assert_safe(d, v_r, obs)
            assert d.hint is not None and d.hint.scans_since_global < GLOBAL_EVERY_SCANS
            g = decide(v_r, obs, ALTITUDE_M, CFG)
            if abs(d.rotation_deg - g.rotation_deg) > ROTATION_TOL_DEG:
                worse_since = step if worse_since is None else worse_since
                assert step - worse_since < GLOBAL_EVERY_SCANS
            else:
                worse_since = None
        else:
            worse_since = None  # a global search (or no threat): nothing carried over
        hint = d.hint


@settings(max_examples=40, deadline=None)
@given(
    k=st.integers(0, 39),
    hint_v=st.tuples(*[st.floats(-10.0, 10.0, allow_nan=False)] * 3),
)
def test_any_hint_gives_a_safe_answer_or_the_global_one(
    k: int, hint_v: tuple[float, float, float]
) -> None:
    """A wrong hint must not make a wrong answer: verified warm, or the global search."""
    v_r, obs = _sequences(5, 40, 1)[k][0]
    g = decide(v_r, obs, ALTITUDE_M, CFG)
    if g.hint is None:
        return
    bad = Hint(hint_v, True, g.hint.threat_key, 0)
    d = decide(v_r, obs, ALTITUDE_M, CFG, hint=bad)
    assert d.feasible == g.feasible or d.search == "warm"
    if d.search == "warm":
        _assert_safe(d, v_r, obs)
        gap = np.asarray(hint_v) - d.v_new_ned_m_s
        assert (
            float(np.linalg.norm(gap))
            <= general.WARM_NEAR * max(float(np.linalg.norm(hint_v)), 1.0) + 1e-9
        )
    else:
        assert np.array_equal(d.v_new_ned_m_s, g.v_new_ned_m_s)


def _first_warm() -> tuple[np.ndarray, list[ObstacleEstimate], Hint]:
    for seq in _sequences(20261216, 12, 30):
        prev = decide(seq[0][0], seq[0][1], ALTITUDE_M, CFG)
        for v_r, obs in seq[1:]:
            d = decide(v_r, obs, ALTITUDE_M, CFG, hint=prev.hint)
            if d.search == "warm" and prev.hint is not None:
                return v_r, obs, prev.hint
            prev = d
    raise AssertionError("no warm answer in the sequences")


def test_same_inputs_and_hint_give_the_same_output() -> None:
    v_r, obs, hint = _first_warm()
    a = decide(v_r, obs, ALTITUDE_M, CFG, hint=hint)
    b = decide(v_r, obs, ALTITUDE_M, CFG, hint=hint)
    assert a.search == b.search == "warm"
    assert a.v_new_ned_m_s.tobytes() == b.v_new_ned_m_s.tobytes()
    assert a.accel_ned_m_s2.tobytes() == b.accel_ned_m_s2.tobytes()
    assert a.hint == b.hint


def test_changed_threats_or_a_stale_hint_search_globally() -> None:
    v_r, obs, hint = _first_warm()
    g = decide(v_r, obs, ALTITUDE_M, CFG)
    assert g.search == "global"
    other = Hint(hint.v_new_ned_m_s, True, (*hint.threat_key, 99), 0)
    stale = Hint(hint.v_new_ned_m_s, True, hint.threat_key, GLOBAL_EVERY_SCANS - 1)
    fresh = Hint(hint.v_new_ned_m_s, True, hint.threat_key, GLOBAL_EVERY_SCANS - 2)
    for h in (other, stale):
        d = decide(v_r, obs, ALTITUDE_M, CFG, hint=h)
        assert d.search == "global"
        assert np.array_equal(d.v_new_ned_m_s, g.v_new_ned_m_s)
        assert d.hint is not None and d.hint.scans_since_global == 0
    d = decide(v_r, obs, ALTITUDE_M, CFG, hint=fresh)
    assert d.search == "warm"
    assert d.hint is not None and d.hint.scans_since_global == GLOBAL_EVERY_SCANS - 1


def test_speed_mode_ignores_the_hint() -> None:
    cfg = ProtectionConfig(mode="speed")
    v_r, obs, hint = _first_warm()
    g = decide(v_r, obs, ALTITUDE_M, cfg)
    d = decide(v_r, obs, ALTITUDE_M, cfg, hint=hint)
    assert d.search == g.search != "warm"
    assert np.array_equal(d.v_new_ned_m_s, g.v_new_ned_m_s)


def test_warm_escape_starts_from_the_last_escape() -> None:
    """Inside a safety sphere nothing is safe: the escape refines the last scan's escape."""
    v_r = np.array([5.0, 0.0, 0.0])
    obs = [
        ObstacleEstimate(np.array([1.0, 0.2, 0.0]), np.array([-2.0, 0.0, 0.0]), 0.5, 1),
        ObstacleEstimate(np.array([9.0, -3.0, 0.0]), np.array([-3.0, 1.0, 0.0]), 0.5, 2),
    ]
    g = decide(v_r, obs, ALTITUDE_M, CFG)
    assert not g.feasible and g.search == "global" and g.hint is not None
    d = decide(v_r, obs, ALTITUDE_M, CFG, hint=g.hint)
    assert not d.feasible and d.search == "warm"
    assert np.isfinite(d.v_new_ned_m_s).all()
    assert math.isclose(float(np.linalg.norm(d.v_new_ned_m_s)), 5.0, rel_tol=1e-9)
    again = decide(v_r, obs, ALTITUDE_M, CFG, hint=g.hint)
    assert again.v_new_ned_m_s.tobytes() == d.v_new_ned_m_s.tobytes()
    # it starts from the global escape and only keeps improvements: no worse clearance
    assert d.d_cpa_new_m >= g.d_cpa_new_m - 1e-9
