"""Property tests over random encounters (hypothesis), including the degenerate ones."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import example, given
from hypothesis import strategies as st

from companion.protection import paper
from companion.protection.config import ProtectionConfig
from companion.protection.solver import Decision, ObstacleEstimate, decide

coord = st.floats(-60.0, 60.0, allow_nan=False, allow_infinity=False)
speed = st.floats(-15.0, 15.0, allow_nan=False, allow_infinity=False)
vec = st.tuples(coord, coord, coord)
vel = st.tuples(speed, speed, speed)
radius = st.floats(0.1, 10.0)
CFG = ProtectionConfig(robot_radius_m=0.0, margin_m=0.0)


def _finite(d: Decision) -> bool:
    nums = [d.rotation_deg, d.speed_change_m_s, d.t_cpa_s, d.d_cpa_m, d.d_cpa_new_m]
    nums += [float(x) for x in d.v_new_ned_m_s] + [float(x) for x in d.accel_ned_m_s2]
    if d.t_contact_s is not None:
        nums.append(d.t_contact_s)
    return all(math.isfinite(x) for x in nums)


def _check_paper(
    p: tuple[float, ...], v_r: tuple[float, ...], v_o: tuple[float, ...], r: float
) -> None:
    d = decide(v_r, [ObstacleEstimate(np.array(p), np.array(v_o), r)], None, CFG)
    assert _finite(d)
    old = float(np.linalg.norm(v_r))
    new = float(np.linalg.norm(d.v_new_ned_m_s))
    assert math.isclose(new, old, rel_tol=1e-9, abs_tol=1e-12)  # the paper keeps the speed
    if d.threat and d.feasible:
        assert d.d_cpa_new_m >= r * (1.0 - 1e-9)
    assert float(np.linalg.norm(d.accel_ned_m_s2)) <= CFG.accel_max_m_s2 * (1 + 1e-12)
    if not d.threat:
        assert np.array_equal(d.v_new_ned_m_s, np.array(v_r, dtype=float))


@given(vec, vel, vel, radius)
@example((0.0, 0.0, 0.0), (5.0, 0.0, 0.0), (-3.0, 0.0, 0.0), 2.0)  # p = 0
@example((20.0, 1.0, 0.0), (5.0, 1.0, 0.0), (5.0, 1.0, 0.0), 2.0)  # w = 0
@example((20.0, 0.0, 0.0), (5.0, 0.0, 0.0), (-3.0, 0.0, 0.0), 2.0)  # w straight at the robot
@example((20.0, 0.0, 0.0), (5.0, 0.0, 0.0), (-5.0, 0.0, 0.0), 2.0)  # V_o = V_R, head-on
@example((20.0, 3.0, 0.0), (0.0, 5.0, 0.0), (-5.0, 0.0, 0.0), 2.0)  # V_o = V_R, crossing
@example((20.0, 0.0, 0.0), (0.0, 0.0, 0.0), (-3.0, 0.0, 0.0), 2.0)  # robot hovering
@example((20.0, 0.0, 0.0), (5.0, 0.0, 0.0), (-12.0, 0.0, 0.0), 2.0)  # faster, head-on
def test_paper_mode_keeps_speed_and_clears(
    p: tuple[float, ...], v_r: tuple[float, ...], v_o: tuple[float, ...], r: float
) -> None:
    _check_paper(p, v_r, v_o, r)


@given(vec, vel, vel, radius)
def test_encounters_on_a_collision_course(
    p: tuple[float, ...], v_r: tuple[float, ...], v_o: tuple[float, ...], r: float
) -> None:
    # aim the obstacle at the robot so most examples are threats
    w = np.array(v_o) - np.array(v_r)
    pp = -w * 2.0 + np.array(p) * 0.01
    _check_paper(tuple(pp), v_r, v_o, r)


@given(vec, vel, vel, radius)
def test_speed_mode_respects_limits(
    p: tuple[float, ...], v_r: tuple[float, ...], v_o: tuple[float, ...], r: float
) -> None:
    cfg = CFG.with_changes(mode="speed", speed_min_m_s=0.0, speed_max_m_s=12.0)
    d = decide(v_r, [ObstacleEstimate(np.array(p), np.array(v_o), r)], None, cfg)
    assert _finite(d)
    if d.threat:
        assert float(np.linalg.norm(d.v_new_ned_m_s)) <= 12.0 + 1e-9
        if d.feasible:
            assert d.d_cpa_new_m >= r * (1.0 - 1e-9)


@given(vel, vel)
@example((5.0, 0.0, 0.0), (-5.0, 0.0, 0.0))  # opposite
@example((5.0, 0.0, 0.0), (5.0, 0.0, 0.0))  # equal
@example((0.0, 0.0, 0.0), (1.0, 0.0, 0.0))  # zero
def test_exact_rotation_is_orthonormal_and_maps_old_to_new(
    a: tuple[float, ...], b: tuple[float, ...]
) -> None:
    va, vb = np.array(a), np.array(b)
    axis, angle, j = paper.rotation_between(va, vb)
    assert np.all(np.isfinite(j)) and math.isfinite(angle)
    assert np.allclose(j @ j.T, np.eye(3), atol=1e-12)
    assert math.isclose(float(np.linalg.det(j)), 1.0, abs_tol=1e-12)
    assert math.isclose(float(np.linalg.norm(axis)), 1.0, abs_tol=1e-12)
    na, nb = float(np.linalg.norm(va)), float(np.linalg.norm(vb))
    if na > 1e-6 and nb > 1e-6:
        # same speed (the paper's mode): J v_old = v_new exactly
        assert np.allclose(j @ (va / na * nb), vb, atol=1e-9 * max(nb, 1.0))


@given(vec, vel, vel, radius)
def test_decision_rotation_is_exact(
    p: tuple[float, ...], v_r: tuple[float, ...], v_o: tuple[float, ...], r: float
) -> None:
    d = decide(v_r, [ObstacleEstimate(np.array(p), np.array(v_o), r)], None, CFG)
    _, angle, j = paper.rotation_between(np.array(v_r), d.v_new_ned_m_s)
    assert np.allclose(
        j @ np.array(v_r), d.v_new_ned_m_s, atol=1e-9 * max(1.0, float(np.linalg.norm(v_r)))
    )
    assert math.isclose(math.degrees(angle), d.rotation_deg, abs_tol=1e-6)


@given(st.floats(0.0, 14.0), st.floats(0.0, math.pi), st.floats(0.5, 15.0))
def test_eq2_root_satisfies_eq1(vo: float, z: float, vr: float) -> None:
    v_o = np.array([vo, 0.0, 0.0])
    u = np.array([math.cos(z), math.sin(z), 0.0])
    vd, ok = paper.v_delta_eq2(v_o, u, vr)
    if ok:
        lhs = vo**2 + vd**2 - 2 * vo * vd * math.cos(z)
        assert math.isclose(lhs, vr**2, rel_tol=1e-9, abs_tol=1e-9)
        assert math.isclose(float(np.linalg.norm(v_o - vd * u)), vr, rel_tol=1e-9, abs_tol=1e-9)
    else:
        # no real root (V_R < V_o |sin z|), or the real root is negative (up to rounding)
        disc = vr**2 - (vo * math.sin(z)) ** 2
        assert disc < 0.0 or vo * math.cos(z) + math.sqrt(disc) < 1e-9 * max(vo, vr)
        assert vd == 0.0
