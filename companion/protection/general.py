"""The general solver: several obstacles, floor and ceiling, speed changes, no safe answer.

One encounter at a time, in numpy. The safe set is the set of velocities v whose relative
velocity v_o,i - v lies outside every obstacle's safety cone, with the vertical speed inside the
altitude limits and the speed inside the allowed set. The best safe v lies on the boundary of that
set, so the search walks the boundary curves (each cone's tangent curve on a sphere of allowed
speed, each altitude limit's circle) plus a few special points, keeps the safe samples, and zooms
in around the best of each curve. When nothing is safe it maximises the smallest clearance
(closest approach minus safety radius) instead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.protection.cone import cone_frame, cone_frames, escape_tangent

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

SAMPLES = 64
ZOOM_SAMPLES = 48
ZOOM_LEVELS = 2
ESCAPE_DIRECTIONS = 1024
ANGLE_TOL_RAD = 1e-9
_TINY = 1e-12


@dataclass(frozen=True, slots=True)
class Problem:
    """One decision's data. Arrays are NED; obstacles are rows."""

    v_robot_m_s: FloatArray  # (3,)
    p_rel_m: FloatArray  # (m, 3)
    v_obstacle_m_s: FloatArray  # (m, 3)
    radius_m: FloatArray  # (m,) safety radii
    speeds_m_s: tuple[float, ...]  # spheres to search (paper: the robot's speed)
    speed_min_m_s: float
    speed_max_m_s: float
    vd_min_m_s: float  # vertical speed limits from the ceiling (climb) and floor (descent)
    vd_max_m_s: float
    cost: str  # "angle" (paper mode) or "dv" (speed mode)


def fibonacci_sphere(n: int) -> FloatArray:
    """n nearly evenly spread unit vectors."""
    i = np.arange(n) + 0.5
    polar = np.arccos(1.0 - 2.0 * i / n)
    azim = math.pi * (1.0 + math.sqrt(5.0)) * i
    return np.stack(
        [np.cos(azim) * np.sin(polar), np.sin(azim) * np.sin(polar), np.cos(polar)], axis=1
    )


def _direction(pr: Problem) -> FloatArray:
    v = pr.v_robot_m_s
    n = float(np.linalg.norm(v))
    if n > _TINY:
        return np.asarray(v / n, dtype=np.float64)
    # hovering: no direction to keep; prefer moving away from the nearest obstacle
    k = int(np.argmin(np.linalg.norm(pr.p_rel_m, axis=1)))
    p = pr.p_rel_m[k]
    pn = float(np.linalg.norm(p))
    return np.asarray(-p / pn if pn > _TINY else np.array([1.0, 0.0, 0.0]), dtype=np.float64)


def safe_mask(pr: Problem, v: FloatArray) -> BoolArray:
    """Rows of v (k, 3) that keep every obstacle outside its cone and respect the limits."""
    ok: BoolArray = np.asarray(np.isfinite(v).all(axis=1), dtype=np.bool_)
    vv = np.where(ok[:, None], v, 0.0)
    ok &= (vv[:, 2] >= pr.vd_min_m_s - 1e-9) & (vv[:, 2] <= pr.vd_max_m_s + 1e-9)
    spd = np.sqrt(np.einsum("ki,ki->k", vv, vv))
    ok &= (spd >= pr.speed_min_m_s - 1e-9) & (spd <= pr.speed_max_m_s + 1e-9)
    pn = np.sqrt(np.einsum("mi,mi->m", pr.p_rel_m, pr.p_rel_m))
    if (pn <= pr.radius_m).any():
        return np.zeros(v.shape[0], dtype=np.bool_)  # inside a safety sphere: nothing is safe
    # outside each cone: angle(w, a) >= alpha, i.e. a·w <= cos(alpha - tol) |w|, all at once
    axes = -pr.p_rel_m / pn[:, None]
    cos_limit = np.cos(np.maximum(np.arcsin(pr.radius_m / pn) - ANGLE_TOL_RAD, 0.0))
    w = pr.v_obstacle_m_s[None, :, :] - vv[:, None, :]  # (k, m, 3)
    wn = np.sqrt(np.einsum("kmi,kmi->km", w, w))
    along = np.einsum("kmi,mi->km", w, axes)
    clear = (wn <= _TINY) | (along <= cos_limit[None, :] * wn)
    ok &= clear.all(axis=1)
    return np.asarray(ok, dtype=np.bool_)


def cost_of(pr: Problem, v: FloatArray) -> FloatArray:
    """Lower is better: 1 - cos(rotation) in paper mode, |v - v_robot| in speed mode."""
    if pr.cost == "angle":
        # 1 - cos(rotation): monotone in the rotation angle, cheaper than arccos
        d = _direction(pr)
        n = np.sqrt(np.einsum("ki,ki->k", v, v))
        return np.asarray(1.0 - (v @ d) / np.where(n > _TINY, n, 1.0), dtype=np.float64)
    return np.asarray(np.linalg.norm(v - pr.v_robot_m_s[None, :], axis=1), dtype=np.float64)


def clearance(pr: Problem, v: FloatArray) -> FloatArray:
    """Smallest (closest approach - safety radius) over the obstacles, for rows of v (k, 3)."""
    out = np.full(v.shape[0], np.inf)
    for p, vo, r in zip(pr.p_rel_m, pr.v_obstacle_m_s, pr.radius_m, strict=True):
        w = vo[None, :] - v
        w2 = np.einsum("ki,ki->k", w, w)
        t = np.where(w2 > _TINY, np.maximum(-(w @ p) / np.where(w2 > _TINY, w2, 1.0), 0.0), 0.0)
        d = np.linalg.norm(p[None, :] + w * t[:, None], axis=1)
        out = np.minimum(out, d - r)
    return out


def _clearance_all(pr: Problem, v: FloatArray) -> FloatArray:
    """:func:`clearance` in one evaluation over candidates x obstacles (about 3x faster).

    Same formulas, other rounding (einsum against the loop's matmul): the warm escape uses it;
    the global escape keeps :func:`clearance` so its answers stay bit for bit the recorded ones.
    """
    w = pr.v_obstacle_m_s[None, :, :] - v[:, None, :]  # (k, m, 3)
    w2 = np.einsum("kmi,kmi->km", w, w)
    wp = np.einsum("kmi,mi->km", w, pr.p_rel_m)
    t = np.where(w2 > _TINY, np.maximum(-wp / np.where(w2 > _TINY, w2, 1.0), 0.0), 0.0)
    x = pr.p_rel_m[None, :, :] + w * t[:, :, None]
    d = np.sqrt(np.einsum("kmi,kmi->km", x, x))
    return np.asarray((d - pr.radius_m[None, :]).min(axis=1), dtype=np.float64)


class _Checker:
    """:func:`safe_mask` and :func:`cost_of` with the per-problem parts computed once."""

    def __init__(self, pr: Problem) -> None:
        self.pr = pr
        pn = np.sqrt(np.einsum("mi,mi->m", pr.p_rel_m, pr.p_rel_m))
        self.inside = bool((pn <= pr.radius_m).any())
        self.axes = -pr.p_rel_m / np.where(pn > _TINY, pn, 1.0)[:, None]
        sa = np.clip(pr.radius_m / np.where(pn > _TINY, pn, 1.0), 0.0, 1.0)
        self.cos_limit = np.cos(np.maximum(np.arcsin(sa) - ANGLE_TOL_RAD, 0.0))
        # a·w <= cos_limit |w| with w = v_o - v: a·v_o - a·v <= cos_limit |w|
        self.a_vo = np.einsum("mi,mi->m", self.axes, pr.v_obstacle_m_s)
        self.direction = _direction(pr)

    def safe(self, v: FloatArray) -> BoolArray:
        """As :func:`safe_mask`, all obstacles at once; rows of v (k, 3), NaN rows unsafe.

        NaN fails every comparison below, so invalid rows need no separate pass.
        """
        pr = self.pr
        if self.inside:
            return np.zeros(v.shape[0], dtype=np.bool_)
        vd = v[:, 2]
        ok: BoolArray = (vd >= pr.vd_min_m_s - 1e-9) & (vd <= pr.vd_max_m_s + 1e-9)
        spd = np.sqrt(np.einsum("ki,ki->k", v, v))
        ok &= (spd >= pr.speed_min_m_s - 1e-9) & (spd <= pr.speed_max_m_s + 1e-9)
        w = pr.v_obstacle_m_s[None, :, :] - v[:, None, :]  # (k, m, 3)
        wn = np.sqrt(np.einsum("kmi,kmi->km", w, w))
        along = self.a_vo[None, :] - v @ self.axes.T
        clear = (wn <= _TINY) | (along <= self.cos_limit[None, :] * wn)
        ok &= clear.all(axis=1)
        return ok

    def cost(self, v: FloatArray) -> FloatArray:
        """As :func:`cost_of`."""
        if self.pr.cost == "angle":
            n = np.sqrt(np.einsum("ki,ki->k", v, v))
            return np.asarray(
                1.0 - (v @ self.direction) / np.where(n > _TINY, n, 1.0), dtype=np.float64
            )
        dv = v - self.pr.v_robot_m_s[None, :]
        return np.asarray(np.sqrt(np.einsum("ki,ki->k", dv, dv)), dtype=np.float64)


class _Curves:
    """Every boundary curve of the safe set at once, two branches each (NaN where none).

    Cone curves (one per obstacle and searched speed): the tangent u(psi) of the obstacle's
    cone and v = v_o - s u with s a root of eq. (1) at that speed. Altitude circles (one per
    finite vertical limit below the speed), v = (rho cos t, rho sin t, v_d), take the same form
    with v_o = (0, 0, v_d), u = -(cos t, sin t, 0), q = 0 and k0 = rho², so s = ±rho and the
    negative branch is dropped like any negative root.
    """

    def __init__(self, pr: Problem, direction: FloatArray) -> None:
        m = pr.p_rel_m.shape[0]
        cone_speeds = [s for s in pr.speeds_m_s if s > 0.0]
        idx = np.tile(np.arange(m), len(cone_speeds))
        spd = np.repeat(np.asarray(cone_speeds, dtype=np.float64), m)
        vo = pr.v_obstacle_m_s[idx]
        # u(psi) = U0 + cos(psi) U1 + sin(psi) U2; q = v_o·u is linear in (1, cos, sin) too.
        # The frames of these few cones in plain floats: cone.cone_frame is the same arithmetic
        # as cone.cone_frames (rows here have |p| > R), without numpy's per-call cost
        d = (float(direction[0]), float(direction[1]), float(direction[2]))
        v_r = pr.v_robot_m_s.tolist()
        frames = []
        for p, vo_i, r in zip(
            pr.p_rel_m.tolist(), pr.v_obstacle_m_s.tolist(), pr.radius_m.tolist(), strict=True
        ):
            w = (vo_i[0] - v_r[0], vo_i[1] - v_r[1], vo_i[2] - v_r[2])
            a, e1, e2, ca, sa = cone_frame((p[0], p[1], p[2]), w, d, r)
            frames.append(
                [[ca * a[0], ca * a[1], ca * a[2]], [sa * e1[0], sa * e1[1], sa * e1[2]],
                 [sa * e2[0], sa * e2[1], sa * e2[2]]]
            )  # fmt: skip
        u = np.array(frames * len(cone_speeds), dtype=np.float64).reshape(-1, 3, 3)
        q = np.einsum("cji,ci->cj", u, vo)
        k0 = spd * spd - np.einsum("ci,ci->c", vo, vo)
        circles = []
        for speed in pr.speeds_m_s:
            if speed <= 0.0:
                continue
            for vd in (pr.vd_min_m_s, pr.vd_max_m_s):
                if math.isfinite(vd) and abs(vd) < speed:
                    circles.append((math.sqrt(max(speed * speed - vd * vd, 0.0)), vd))
        if circles:
            nc = len(circles)
            cu = np.zeros((nc, 3, 3))
            cu[:, 1, 0] = -1.0
            cu[:, 2, 1] = -1.0
            cvo = np.zeros((nc, 3))
            cvo[:, 2] = [c[1] for c in circles]
            u = np.concatenate([u, cu])
            q = np.concatenate([q, np.zeros((nc, 3))])
            k0 = np.concatenate([k0, np.asarray([c[0] ** 2 for c in circles])])
            vo = np.concatenate([vo, cvo])
        # one row per branch: the + root of eq. (1) always, the - root only where it can be
        # non-negative (k0 <= 0: an obstacle as fast as the robot or faster, the curve folds)
        rows = np.concatenate([np.arange(k0.shape[0]), np.flatnonzero(k0 <= 0.0)])
        self.sign = np.where(np.arange(rows.shape[0]) < k0.shape[0], 1.0, -1.0)
        self.u, self.q, self.k0, self.vo = u[rows], q[rows], k0[rows], vo[rows]
        self.n = int(rows.shape[0])

    def take(self, rows: NDArray[np.intp]) -> _Curves:
        """The branch rows ``rows`` only (gathered once for the zoom levels)."""
        sub = object.__new__(_Curves)
        sub.u, sub.q, sub.k0 = self.u[rows], self.q[rows], self.k0[rows]
        sub.vo, sub.sign = self.vo[rows], self.sign[rows]
        sub.n = int(rows.shape[0])
        return sub

    def points(self, params: FloatArray, rows: NDArray[np.intp] | None = None) -> FloatArray:
        """params (r, k) for branch rows ``rows`` (r,), all by default -> points (r, k, 3).

        NaN where the row's root of eq. (1) is not real and non-negative.
        """
        if rows is None:
            uc, qc, k0, vo, sign = self.u, self.q, self.k0, self.vo, self.sign
        else:
            uc, qc, k0 = self.u[rows], self.q[rows], self.k0[rows]
            vo, sign = self.vo[rows], self.sign[rows]
        c, s_ = np.cos(params), np.sin(params)
        cc, sc = c[..., None], s_[..., None]
        u = uc[:, None, 0, :] + cc * uc[:, None, 1, :] + sc * uc[:, None, 2, :]  # (r, k, 3)
        q = qc[:, None, 0] + c * qc[:, None, 1] + s_ * qc[:, None, 2]  # (r, k)
        disc = k0[:, None] + q * q
        s = q + sign[:, None] * np.sqrt(np.maximum(disc, 0.0))
        s[(s < 0.0) | (disc < 0.0)] = np.nan
        out: FloatArray = vo[:, None, :] - s[..., None] * u
        return out


def _points(pr: Problem) -> FloatArray:
    """Special candidates off the curves: keep the direction, project, clamp the climb."""
    d = _direction(pr)
    v = pr.v_robot_m_s
    pts = [s * d for s in pr.speeds_m_s]
    if pr.cost == "dv":
        # per obstacle, the nearest relative velocity on its cone: the plane tangent (Fig. 3)
        for p, vo, r in zip(pr.p_rel_m, pr.v_obstacle_m_s, pr.radius_m, strict=True):
            pn = float(np.linalg.norm(p))
            if pn <= r:
                continue
            w = vo - v
            a, e1, _, ca, sa = cone_frames(p[None], w[None], d[None], np.array([r]))
            u = ca[0] * a[0] + sa[0] * e1[0]
            s = max(float(w @ u), 0.0)
            pts.append(vo - s * u)
        vc = v.copy()
        vc[2] = min(max(vc[2], pr.vd_min_m_s), pr.vd_max_m_s)
        pts.append(vc)
    return np.asarray(pts, dtype=np.float64).reshape(-1, 3)


# per-call constants of search, made once (numpy's per-call cost matters at these sizes)
_STEP0 = 2.0 * math.pi / SAMPLES
_PARAMS0 = np.arange(SAMPLES, dtype=np.float64) * _STEP0
_SAMPLE_INDEX = np.arange(SAMPLES)[None, :]
_ZOOM_OFFSETS = np.linspace(-1.0, 1.0, ZOOM_SAMPLES)


def search(pr: Problem) -> FloatArray | None:
    """The lowest-cost safe velocity, or None when the sampled boundary holds nothing safe.

    Every curve is sampled at ``SAMPLES`` parameters, then zoomed in ``ZOOM_LEVELS`` times with
    ``ZOOM_SAMPLES`` each around its best sample and its best one at least 3 samples away; all
    curves and both starts move together, so each level is one array evaluation over
    candidates x obstacles.
    """
    chk = _Checker(pr)
    if chk.inside:  # inside a safety sphere: nothing is safe
        return None
    pts = _points(pr)
    curves = _Curves(pr, chk.direction)
    step0 = _STEP0
    params0 = np.broadcast_to(_PARAMS0, (curves.n, SAMPLES))
    # the special points and every curve's samples in one evaluation
    raw = curves.points(params0)
    flat = np.concatenate([pts, raw.reshape(-1, 3)])
    c_all = np.where(chk.safe(flat), chk.cost(flat), np.inf)
    n_pts = pts.shape[0]
    best_v: FloatArray | None = None
    best_c = math.inf
    k = int(np.argmin(c_all[:n_pts]))
    if np.isfinite(c_all[k]):
        best_v, best_c = pts[k], float(c_all[k])
    if curves.n == 0:
        return None if best_v is None else np.asarray(best_v, dtype=np.float64)
    c0 = c_all[n_pts:].reshape(curves.n, SAMPLES)
    v0 = raw
    n = SAMPLES
    k1 = np.argmin(c0, axis=1)
    gap = np.abs(_SAMPLE_INDEX - k1[:, None])
    gap = np.minimum(gap, n - gap)
    k2 = np.argmin(np.where(gap >= 3, c0, np.inf), axis=1)
    starts = np.stack([k1, k2], axis=1)  # (curves, 2)
    rows = np.arange(curves.n)[:, None]
    cur_c = c0[rows, starts]
    live = np.isfinite(cur_c)
    if not live.any():
        return None if best_v is None else np.asarray(best_v, dtype=np.float64)
    live &= _may_improve(pr, c0, v0, starts, live, min(best_c, float(c0.min())))
    if not live.any():
        return None if best_v is None else np.asarray(best_v, dtype=np.float64)
    ci, si = np.nonzero(live)  # only starts with a safe sample that could win are zoomed
    t = params0[ci, starts[ci, si]].copy()
    v = v0[ci, starts[ci, si]].copy()
    c = cur_c[ci, si].copy()
    c, v = _zoom(chk, curves.take(ci), t, c, v, step0, ZOOM_LEVELS)
    k = int(np.argmin(c))
    if c[k] < best_c:
        best_v = v[k]
    return None if best_v is None else np.asarray(best_v, dtype=np.float64)


def _zoom(
    chk: _Checker,
    curves: _Curves,
    t: FloatArray,
    c: FloatArray,
    v: FloatArray,
    step: float,
    levels: int,
) -> tuple[FloatArray, FloatArray]:
    """Refine each curve's best parameter ``t`` (cost ``c``, velocity ``v``, updated in place)
    by ``levels`` rounds of ZOOM_SAMPLES samples around it, the window shrinking each round."""
    j_all = np.arange(t.shape[0])
    for _ in range(levels):
        params = t[:, None] + step * _ZOOM_OFFSETS[None, :]
        cs, vs = _costs(chk, curves, params, None)
        j = np.argmin(cs, axis=1)
        cj = cs[j_all, j]
        better = cj < c
        t = np.where(better, params[j_all, j], t)
        c = np.where(better, cj, c)
        v[better] = vs[j_all, j][better]
        step = 2.0 * step / (ZOOM_SAMPLES - 1)
    return c, v


def _may_improve(
    pr: Problem,
    c0: FloatArray,
    v0: FloatArray,
    starts: NDArray[np.intp],
    live: BoolArray,
    best_c: float,
) -> BoolArray:
    """Zoom starts whose neighbourhood could hold something cheaper than ``best_c``.

    The zoom only looks between a start's two grid neighbours, so it cannot get closer to the
    wanted velocity than the start's cost less the arc to those neighbours (triangle
    inequality), taken as twice the longer chord; a neighbour with no valid point (a fold)
    gives no bound and the start is kept.
    """
    n = c0.shape[1]
    rows = np.arange(c0.shape[0])[:, None]
    here = v0[rows, starts]  # (b, 2, 3)
    c_here = np.where(live, c0[rows, starts], 0.0)
    chord = np.zeros(starts.shape)
    for off in (-1, 1):
        there = v0[rows, (starts + off) % n]
        gap = np.sqrt(np.einsum("bsi,bsi->bs", here - there, here - there))
        chord = np.maximum(chord, np.where(np.isfinite(gap), gap, np.inf))
    reach = 2.0 * chord
    if pr.cost == "angle":
        speed = np.sqrt(np.einsum("bsi,bsi->bs", here, here))
        ang = np.arccos(np.clip(1.0 - c_here, -1.0, 1.0))
        lower = ang - 2.0 * np.arcsin(np.minimum(reach / np.maximum(2.0 * speed, _TINY), 1.0))
        best_ang = math.acos(min(max(1.0 - best_c, -1.0), 1.0))
        return np.asarray(lower <= best_ang + 1e-12, dtype=np.bool_)
    return np.asarray(c_here - reach <= best_c + 1e-12, dtype=np.bool_)


def _costs(
    chk: _Checker, curves: _Curves, params: FloatArray, rows: NDArray[np.intp] | None
) -> tuple[FloatArray, FloatArray]:
    """(cost (r, k), point (r, k, 3)) per branch row and parameter, inf where not safe."""
    pts = curves.points(params, rows)
    n, k = params.shape
    flat = pts.reshape(-1, 3)
    c = np.where(chk.safe(flat), chk.cost(flat), np.inf).reshape(n, k)
    return c, pts


# the escape's six rounds of 64 jittered candidates: the same seeded draws every call, made once
# (a generator and six draws per call cost ~35 us)
_ESCAPE_NORMALS = np.random.default_rng(0).normal(size=(6, 64, 3))
_ESCAPE_NORMALS.setflags(write=False)


def escape(pr: Problem, start: FloatArray | None = None) -> FloatArray:
    """No safe velocity: the one that maximises the smallest clearance, limits kept if possible.

    ``start`` (warm start: the last scan's escape) replaces the ``ESCAPE_DIRECTIONS`` sphere of
    candidates; the refinement around the best candidate is the same.
    """
    speeds = sorted({s for s in pr.speeds_m_s if s >= 0.0})
    cands: list[FloatArray] = [np.zeros((1, 3))] if 0.0 in speeds else []
    if start is not None:
        n0 = float(np.sqrt(start @ start))
        target0 = min(max(n0, min(speeds)), max(speeds)) if pr.cost == "dv" else speeds[0]
        cands.append(np.asarray(start * (target0 / (n0 if n0 > _TINY else 1.0)))[None, :])
        dirs = np.zeros((0, 3))
    else:
        dirs = fibonacci_sphere(ESCAPE_DIRECTIONS)
    for s in speeds:
        if s > 0.0:
            if start is None:
                cands.append(np.asarray(s * dirs, dtype=np.float64))
            fast = np.linalg.norm(pr.v_obstacle_m_s, axis=1) > s
            if fast.any():
                cands.append(
                    escape_tangent(
                        pr.p_rel_m[fast],
                        np.repeat(pr.v_robot_m_s[None], int(fast.sum()), 0),
                        pr.v_obstacle_m_s[fast],
                        np.full(int(fast.sum()), s),
                    )
                )
    v = np.concatenate(cands, axis=0)
    clear = clearance if start is None else _clearance_all

    def score(x: FloatArray) -> FloatArray:
        viol = np.maximum(pr.vd_min_m_s - x[:, 2], 0.0) + np.maximum(x[:, 2] - pr.vd_max_m_s, 0.0)
        return np.asarray(clear(pr, x) - 1e6 * viol, dtype=np.float64)

    sc = score(v)
    k = int(np.argmax(sc))
    best, best_s = v[k], float(sc[k])
    spread = 0.05
    for draw in _ESCAPE_NORMALS:
        jitter = draw * spread * max(float(np.linalg.norm(best)), 1.0)
        trial = best[None, :] + jitter
        n = np.linalg.norm(trial, axis=1)
        target = np.clip(n, min(speeds), max(speeds)) if pr.cost == "dv" else np.full(64, speeds[0])
        trial = trial * (target / np.where(n > _TINY, n, 1.0))[:, None]
        ts = score(trial)
        j = int(np.argmax(ts))
        if ts[j] > best_s:
            best, best_s = trial[j], float(ts[j])
        spread *= 0.5
    return np.asarray(best, dtype=np.float64)


# warm start (temporal coherence): consecutive scans 1/75 s apart move the answer little
WARM_CONE_RAD = 0.2  # a cone may be active near the hint: w within this angle of its surface
WARM_NEAR = 0.1  # a warm answer is within this share of the speed of the hint, or not taken
WARM_WINDOW_RAD = 0.3  # half-window of each curve's parameter around the hint's
WARM_ZOOM_LEVELS = 1  # the window's 48 samples are already close: one zoom level
_WARM_OFFSETS = np.linspace(-1.0, 1.0, ZOOM_SAMPLES)


def refine(pr: Problem, v_hint: FloatArray) -> FloatArray | None:
    """The lowest-cost safe velocity near ``v_hint`` (the last scan's answer), or None.

    :func:`search`'s boundary walk restricted to the cones whose surface passes within
    ``WARM_CONE_RAD`` of the hint's relative velocity (and the altitude circles), each over
    ``WARM_WINDOW_RAD`` either side of the hint's parameter (the angle of the hint's relative
    velocity around the cone axis; for an altitude circle, its azimuth), then zoomed as
    :func:`search` does. Every candidate goes through the same safety check as :func:`search`.
    None (the caller then searches globally) when nothing safe is found, when the best sample
    sits on a window's edge even after widening it four times (the optimum may lie beyond),
    or when the answer is not within ``WARM_NEAR`` x speed of the hint (it jumped: a global
    search should say where).
    """
    chk = _Checker(pr)
    if chk.inside or not np.isfinite(v_hint).all():
        return None
    # _Curves makes each cone's frame in Python: only the cones that may be active near the
    # hint (the angle of w = v_o - v_hint to the cone's surface is small)
    w_h = pr.v_obstacle_m_s - v_hint[None, :]
    wn = np.sqrt(np.einsum("mi,mi->m", w_h, w_h))
    cos_w = np.einsum("mi,mi->m", w_h, chk.axes) / np.where(wn > _TINY, wn, 1.0)
    off_rad = np.abs(np.arccos(np.clip(cos_w, -1.0, 1.0)) - np.arccos(chk.cos_limit))
    keep = np.flatnonzero(off_rad <= WARM_CONE_RAD)
    sub = Problem(
        pr.v_robot_m_s,
        pr.p_rel_m[keep],
        pr.v_obstacle_m_s[keep],
        pr.radius_m[keep],
        pr.speeds_m_s,
        pr.speed_min_m_s,
        pr.speed_max_m_s,
        pr.vd_min_m_s,
        pr.vd_max_m_s,
        pr.cost,
    )
    curves = _Curves(sub, chk.direction)
    pts = _points(pr)
    n_pts = pts.shape[0]
    # the hint's parameter on every curve: u(psi) = U0 + cos psi U1 + sin psi U2 with U1, U2
    # orthogonal to U0 and of equal length, so psi is the angle of w = v_o - v in (U1, U2)
    w = curves.vo - v_hint[None, :]
    psi = np.arctan2(
        np.einsum("ci,ci->c", w, curves.u[:, 2, :]), np.einsum("ci,ci->c", w, curves.u[:, 1, :])
    )
    window = WARM_WINDOW_RAD
    j_all = np.arange(curves.n)
    for _ in range(2):
        params = psi[:, None] + window * _WARM_OFFSETS[None, :]
        raw = curves.points(params)
        flat = np.concatenate([pts, raw.reshape(-1, 3)])
        c_all = np.where(chk.safe(flat), chk.cost(flat), np.inf)
        cs = c_all[n_pts:].reshape(curves.n, ZOOM_SAMPLES)
        j = np.argmin(cs, axis=1)
        c = cs[j_all, j]
        kk = int(np.argmin(c)) if curves.n else 0
        if curves.n == 0 or not (j[kk] == 0 or j[kk] == ZOOM_SAMPLES - 1):
            break
        window = 4.0 * WARM_WINDOW_RAD
    else:
        return None  # the best lies beyond even the widened window: search globally
    best_v: FloatArray | None = None
    best_c = math.inf
    k = int(np.argmin(c_all[:n_pts]))
    if np.isfinite(c_all[k]):
        best_v, best_c = pts[k], float(c_all[k])
    if curves.n and np.isfinite(c).any():
        step = 2.0 * window / (ZOOM_SAMPLES - 1)
        c, v = _zoom(chk, curves, params[j_all, j], c, raw[j_all, j].copy(), step, WARM_ZOOM_LEVELS)
        k = int(np.argmin(c))
        if c[k] < best_c:
            best_v = v[k]
    if best_v is None:
        return None
    gap = best_v - v_hint
    if float(np.sqrt(gap @ gap)) > WARM_NEAR * max(float(np.sqrt(v_hint @ v_hint)), 1.0):
        return None
    return np.asarray(best_v, dtype=np.float64)
