"""The unfolded-curve solver for obstacles faster than the robot against the older searches.

``min_rotation_arc_batch`` replaced the 48-azimuth grid on both branches of eq. (1) for most
faster-obstacle rows; where it answers, its rotation must be no larger than that of the old
fold grid (+ Newton) or of the dense zoom search, and its velocity must be on the tangent at
the robot's speed (so the miss distance is the safety radius, as before).
"""

from __future__ import annotations

import numpy as np

from companion.protection import cone
from companion.protection.batch import least_rotation_at_speed


def _faster_rows(seed: int, n: int) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    speed = rng.uniform(1.0, 10.0, n)
    v_r = rng.normal(size=(n, 3))
    v_r *= (speed / np.linalg.norm(v_r, axis=1))[:, None]
    v_o = rng.normal(size=(n, 3))
    v_o *= (rng.uniform(1.0 + 1e-6, 3.0, n) * speed / np.linalg.norm(v_o, axis=1))[:, None]
    r = rng.uniform(0.3, 3.0, n)
    w = v_o - v_r
    side = np.cross(w, rng.normal(size=(n, 3)))
    side /= np.linalg.norm(side, axis=1)[:, None]
    p = -w * rng.uniform(0.2, 6.0, n)[:, None] + (rng.uniform(0.0, 0.9, n) * r)[:, None] * side
    keep = np.linalg.norm(p, axis=1) > r
    return p[keep], v_r[keep], v_o[keep], r[keep], speed[keep]


def _rotation_deg(v: np.ndarray, v_r: np.ndarray) -> np.ndarray:
    c = np.linalg.norm(np.cross(v_r, v), axis=1)
    return np.asarray(np.degrees(np.arctan2(c, np.einsum("ij,ij->i", v_r, v))))


def _miss_m(p: np.ndarray, w: np.ndarray) -> np.ndarray:
    w2 = np.einsum("ij,ij->i", w, w)
    t = np.maximum(-np.einsum("ij,ij->i", p, w) / w2, 0.0)
    return np.asarray(np.linalg.norm(p + w * t[:, None], axis=1))


def test_arc_solver_no_worse_than_fold_grid_and_zoom() -> None:
    p, v_r, v_o, r, speed = _faster_rows(31, 20_000)
    v, ok = cone.min_rotation_arc_batch(p, v_r, v_o, r, speed)
    assert ok.mean() > 0.8  # it takes most rows (the rest go to the fold grid)
    v_f, ok_f = cone.min_rotation_fold_batch(p, v_r, v_o, r, speed)
    v_z, ok_z = cone.min_rotation_zoom(p, v_r, v_o, r, speed)
    rot = _rotation_deg(v[ok], v_r[ok])
    both_f = ok_f[ok]
    both_z = ok_z[ok]
    assert both_f.sum() > 1000 and both_z.sum() > 1000
    assert (rot[both_f] <= _rotation_deg(v_f[ok], v_r[ok])[both_f] + 1e-7).all()
    assert (rot[both_z] <= _rotation_deg(v_z[ok], v_r[ok])[both_z] + 1e-7).all()
    # on the tangent at the robot's speed: the miss distance is the safety radius, as before
    assert np.allclose(np.linalg.norm(v[ok], axis=1), speed[ok], rtol=1e-12, atol=1e-9)
    miss = _miss_m(p[ok], v_o[ok] - v[ok])
    assert (miss >= r[ok] * (1.0 - 1e-9)).all()
    assert np.allclose(miss, r[ok], rtol=1e-7, atol=1e-9)
    miss_f = _miss_m(p[ok][both_f], v_o[ok][both_f] - v_f[ok][both_f])
    assert (miss[both_f] >= miss_f - 1e-9).all()


def test_least_rotation_at_speed_faster_rows_finite_and_on_tangent() -> None:
    p, v_r, v_o, r, speed = _faster_rows(32, 5_000)
    v, feasible = least_rotation_at_speed(p, v_r, v_o, r, speed)
    assert np.isfinite(v).all()
    assert np.allclose(np.linalg.norm(v, axis=1), speed, rtol=1e-9, atol=1e-9)
    assert feasible.mean() > 0.5
    miss = _miss_m(p[feasible], v_o[feasible] - v[feasible])
    assert (miss >= r[feasible] * (1.0 - 1e-7)).all()
    # rows with no safe velocity get the escape: never closer than flying straight on
    bad = ~feasible
    assert bad.any()
    assert (_miss_m(p[bad], v_o[bad] - v[bad]) >= _miss_m(p[bad], v_o[bad] - v_r[bad]) - 1e-9).all()


def test_arc_solver_declines_degenerate_rows() -> None:
    # inside the sphere, hovering, and an obstacle slower than the robot: not this solver's rows;
    # and a head-on obstacle too fast to leave its cone (no real root of eq. (1) at all)
    p = np.array([[0.5, 0, 0], [20.0, 0, 0], [20.0, 0.5, 0], [5.0, 0, 0]])
    v_r = np.array([[3.0, 0, 0], [0.0, 0, 0], [5.0, 0, 0], [3.0, 0, 0]])
    v_o = np.array([[-6.0, 0, 0], [-6.0, 0, 0], [-2.0, 0, 0], [-12.0, 0, 0]])
    r = np.full(4, 2.0)
    speed = np.linalg.norm(v_r, axis=1)
    v, ok = cone.min_rotation_arc_batch(p, v_r, v_o, r, speed)
    assert not ok.any() and np.isfinite(v).all()
