"""'The fast way': the solver's least rotation against a brute-force search over the sphere.

The brute force tries 400,000 robot-velocity directions at the robot's speed (a Fibonacci
sphere, spacing about 0.36°), keeps those whose relative velocity lies outside the safety cone,
and takes the smallest rotation. The solver must be within 0.5° of it: no worse (it found the
minimum) and no better by more than the grid spacing (it is not cutting into the cone).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.protection.batch import solve_batch
from companion.protection.config import ProtectionConfig
from companion.protection.general import fibonacci_sphere
from companion.protection.solver import ObstacleEstimate, decide
from companion.protection.threat import closest_approach

DIRS = fibonacci_sphere(400_000)
CFG = ProtectionConfig(robot_radius_m=0.0, margin_m=0.0)


def _brute_min_rotation_deg(p: np.ndarray, v_r: np.ndarray, v_o: np.ndarray, r: float) -> float:
    speed = float(np.linalg.norm(v_r))
    v = DIRS * speed
    w = v_o[None, :] - v
    a = -p / np.linalg.norm(p)
    cosang = (w @ a) / np.maximum(np.linalg.norm(w, axis=1), 1e-12)
    safe = cosang <= math.cos(math.asin(r / float(np.linalg.norm(p))))
    if not safe.any():
        return math.nan
    c = (v[safe] @ v_r) / speed**2
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))).min())


def _encounters(seed: int, n: int, ratio: tuple[float, float]) -> list[tuple[np.ndarray, ...]]:
    rng = np.random.default_rng(seed)
    out: list[tuple[np.ndarray, ...]] = []
    while len(out) < n:
        speed = rng.uniform(2.0, 9.0)
        v_r = rng.normal(size=3)
        v_r *= speed / np.linalg.norm(v_r)
        v_o = rng.normal(size=3)
        v_o *= rng.uniform(*ratio) * speed / np.linalg.norm(v_o)
        r = rng.uniform(0.5, 4.0)
        w = v_o - v_r
        normal = np.cross(w, rng.normal(size=3))
        normal /= np.linalg.norm(normal)
        p = -w * rng.uniform(0.8, 5.0) + rng.uniform(0.0, 0.9) * r * normal
        if np.linalg.norm(p) > 1.05 * r:
            out.append((p, v_r, v_o, np.array(r)))
    return out


@pytest.mark.parametrize(
    ("family", "ratio"),
    [("slower obstacle", (0.0, 0.95)), ("as fast or faster", (0.95, 1.6))],
)
def test_least_rotation_matches_brute_force(family: str, ratio: tuple[float, float]) -> None:
    worst = 0.0
    checked = 0
    for p, v_r, v_o, r in _encounters(7 if ratio[0] == 0.0 else 8, 25, ratio):
        d = decide(v_r, [ObstacleEstimate(p, v_o, float(r))], None, CFG)
        assert d.threat
        brute = _brute_min_rotation_deg(p, v_r, v_o, float(r))
        if math.isnan(brute):
            assert not d.feasible  # nothing safe on the sphere: the solver must say so
            continue
        assert d.feasible
        checked += 1
        gap = d.rotation_deg - brute
        worst = max(worst, abs(gap))
        assert gap <= 0.5, (family, p, v_r, v_o, r, d.rotation_deg, brute)
        assert gap >= -0.5, (family, p, v_r, v_o, r, d.rotation_deg, brute)
    assert checked >= 15
    print(f"{family}: {checked} encounters, largest |solver - brute force| = {worst:.3f} deg")


def test_batch_form_matches_brute_force_too() -> None:
    rows = _encounters(9, 20, (0.0, 0.95)) + _encounters(10, 20, (0.95, 2.0))
    p, v_r, v_o, r = (np.array([row[i] for row in rows]) for i in range(4))
    b = solve_batch(p, v_r, v_o, r, CFG)
    worst = 0.0
    for i in range(p.shape[0]):
        brute = _brute_min_rotation_deg(p[i], v_r[i], v_o[i], float(r[i]))
        assert bool(b.feasible[i]) is (not math.isnan(brute))
        if b.feasible[i]:
            gap = float(b.rotation_deg[i]) - brute
            worst = max(worst, abs(gap))
            assert -0.5 <= gap <= 0.5
    print(f"batch: largest |solver - brute force| = {worst:.3f} deg")


def test_several_obstacles_and_floor_match_brute_force() -> None:
    """The general solver (several cones, a floor) against the same brute force."""
    from companion.protection.scenarios import generate

    enc = generate("several", 28, seed=21)
    cfg = CFG.with_changes(floor_m=1.0, horizon_s=5.0)
    altitude = 4.0
    vd_max = (altitude - cfg.floor_m) / cfg.horizon_s
    worse, better = 0.0, 0.0
    checked = 0
    for i in range(enc.n):
        v_r = enc.v_robot_m_s[i]
        obs = [
            ObstacleEstimate(enc.p_rel_m[i, j], enc.v_obstacle_m_s[i, j],
                             float(enc.safety_radius_m[i, j]))
            for j in range(enc.p_rel_m.shape[1])
        ]  # fmt: skip
        d = decide(v_r, obs, altitude, cfg)
        if not d.threat:
            continue
        speed = float(np.linalg.norm(v_r))
        v = DIRS * speed
        safe = v[:, 2] <= vd_max
        for ob in obs:
            p = ob.p_rel_ned_m
            w = ob.v_obstacle_ned_m_s[None, :] - v
            cos_lim = math.cos(math.asin(ob.radius_m / float(np.linalg.norm(p))))
            along = w @ (-p / np.linalg.norm(p))
            safe &= along <= cos_lim * np.linalg.norm(w, axis=1)
        if not safe.any():
            assert not d.feasible
            continue
        assert d.feasible, d.reason
        brute = float(np.degrees(np.arccos(np.clip(v[safe] @ v_r / speed**2, -1, 1))).min())
        gap = d.rotation_deg - brute
        worse, better = max(worse, gap), min(better, gap)
        assert -0.5 <= gap <= 0.5, (i, d.rotation_deg, brute)
        # better than the brute force is fine only if it is safe: thin safe slivers between two
        # cones fall between the brute force's directions
        assert d.v_new_ned_m_s[2] <= vd_max + 1e-9
        for ob in obs:
            w_new = ob.v_obstacle_ned_m_s - d.v_new_ned_m_s
            assert float(closest_approach(ob.p_rel_ned_m, w_new)[1]) >= ob.radius_m * (1 - 1e-9)
        checked += 1
    assert checked >= 20
    print(
        f"several + floor: {checked} encounters, solver - brute force between {better:.3f} and "
        f"{worse:.3f} deg"
    )
