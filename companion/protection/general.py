"""The general solver: several obstacles, floor and ceiling, speed changes, no safe answer.

One encounter at a time. The safe set is the set of velocities v whose relative velocity
v_o,i - v lies outside every obstacle's safety cone, with the vertical speed inside the altitude
limits and the speed inside the allowed set. The best safe v lies on the boundary of that set, so
the search walks the boundary curves (each cone's tangent curve on a sphere of allowed speed,
each altitude limit's circle) plus a few special points, keeps the safe samples, and zooms in
around the best of each curve. When nothing is safe it maximises the smallest clearance
(closest approach minus safety radius) instead.

The set-up is numpy and plain floats; the searches themselves (every candidate against every
obstacle) are compiled kernels (:mod:`companion.protection.compiled`), whose numpy reference
is :func:`safe_mask`, :func:`cost_of` and :func:`clearance`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.protection import compiled
from companion.protection.cone import cone_frames

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

SAMPLES = 64
ZOOM_SAMPLES = 48
ZOOM_LEVELS = 2
ESCAPE_DIRECTIONS = 1024
ANGLE_TOL_RAD = compiled.ANGLE_TOL_RAD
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


class _Curves:
    """Every boundary curve of the safe set at once, two branches each (NaN where none).

    Cone curves (one per obstacle and searched speed): the tangent u(psi) of the obstacle's
    cone and v = v_o - s u with s a root of eq. (1) at that speed. Altitude circles (one per
    finite vertical limit below the speed), v = (rho cos t, rho sin t, v_d), take the same form
    with v_o = (0, 0, v_d), u = -(cos t, sin t, 0), q = 0 and k0 = rho², so s = ±rho and the
    negative branch is dropped like any negative root.
    """

    def __init__(self, frames: FloatArray, vo: FloatArray, pr: Problem) -> None:
        """The curves of the obstacles with cone frames ``frames`` (:func:`_frames`) and
        velocities ``vo``, at ``pr``'s speeds and altitude limits."""
        self.u, self.q, self.k0, self.vo, self.sign = compiled._curves_kernel(
            frames, vo, np.array(pr.speeds_m_s, dtype=np.float64), pr.vd_min_m_s, pr.vd_max_m_s
        )
        self.n = int(self.k0.shape[0])

    @classmethod
    def of(cls, pr: Problem, direction: FloatArray) -> _Curves:
        """The curves of all of ``pr``'s obstacles."""
        m = pr.p_rel_m.shape[0]
        frames = np.empty((m, 3, 3))
        _frames_into(pr, np.asarray(direction, dtype=np.float64), np.arange(m), frames)
        return cls(frames, pr.v_obstacle_m_s, pr)


def _frames_into(
    pr: Problem, direction: FloatArray, rows: NDArray[np.int64], out: FloatArray
) -> None:
    """``out[i]`` (3, 3) for each obstacle row i of ``rows``: its cone frame cos(alpha) a,
    sin(alpha) e1, sin(alpha) e2 (rows here have |p| > R), in one kernel call
    (:func:`compiled._frames_kernel`).

    u(psi) = U0 + cos(psi) U1 + sin(psi) U2; q = v_o·u is linear in (1, cos, sin) too.
    cone.cone_frame is the same arithmetic as cone.cone_frames.
    """
    if not compiled._frames_kernel(
        pr.p_rel_m, pr.v_obstacle_m_s, pr.radius_m, pr.v_robot_m_s, direction, rows, out
    ):
        raise ValueError(
            f"cone frames: the problem's arrays do not fit: {pr.p_rel_m.shape} positions, "
            f"{pr.v_obstacle_m_s.shape} velocities, {pr.radius_m.shape} radii, rows "
            f"{rows.tolist()} into {out.shape}"
        )


def _points(pr: Problem, d: FloatArray, rows: Sequence[int] | None = None) -> FloatArray:
    """Special candidates off the curves: keep the direction ``d``, project, clamp the climb;
    of the obstacles ``rows`` (all by default)."""
    v = pr.v_robot_m_s
    pts = [s * d for s in pr.speeds_m_s]
    if pr.cost == "dv":
        # per obstacle, the nearest relative velocity on its cone: the plane tangent (Fig. 3)
        idx = slice(None) if rows is None else list(rows)
        for p, vo, r in zip(pr.p_rel_m[idx], pr.v_obstacle_m_s[idx], pr.radius_m[idx], strict=True):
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
_PARAMS0 = np.arange(SAMPLES, dtype=np.float64) * (2.0 * math.pi / SAMPLES)
_ZOOM_OFFSETS = np.linspace(-1.0, 1.0, ZOOM_SAMPLES)


def _pack(pr: Problem) -> tuple[FloatArray, FloatArray, bool]:
    """(obs, lim, inside): the problem as :mod:`companion.protection.compiled`'s kernels take it
    (the safety check's per-obstacle parts computed once); ``inside``: the robot is inside a
    safety sphere, so nothing is safe."""
    obs = np.empty((pr.p_rel_m.shape[0], 8))
    inside = compiled._pack_kernel(pr.p_rel_m, pr.v_obstacle_m_s, pr.radius_m, obs)
    lim = np.empty(11)
    lim[:5] = (
        pr.vd_min_m_s,
        pr.vd_max_m_s,
        pr.speed_min_m_s,
        pr.speed_max_m_s,
        1.0 if pr.cost == "angle" else 0.0,
    )
    lim[5:8] = _direction(pr)
    lim[8:] = pr.v_robot_m_s
    return obs, lim, inside


def search(pr: Problem) -> FloatArray | None:
    """The lowest-cost safe velocity, or None when the sampled boundary holds nothing safe.

    Every curve is sampled at ``SAMPLES`` parameters, then zoomed in ``ZOOM_LEVELS`` times with
    ``ZOOM_SAMPLES`` each around its best sample and its best one at least 3 samples away
    (those whose neighbourhood could beat the best so far): one kernel call
    (:func:`compiled._search_kernel`).
    """
    return Searcher(pr).search()


class Searcher:
    """:func:`search` over subsets of one problem's obstacles, as the solver's lazy search adds
    constraints: each obstacle's cone test is packed once and its cone frame made once (when a
    subset first needs it), not once per subset. A subset's answer is :func:`search`'s on the
    problem of those obstacles, in the order given."""

    def __init__(self, pr: Problem) -> None:
        self.pr = pr
        self.obs, self.lim, _ = _pack(pr)
        pn = np.sqrt(np.einsum("mi,mi->m", pr.p_rel_m, pr.p_rel_m))
        self.inside = pn <= pr.radius_m
        # moving: the direction kept is the velocity's, whatever the subset (hovering, it is
        # away from the subset's nearest obstacle: such subsets are searched from scratch)
        self.moving = float(np.sqrt(pr.v_robot_m_s @ pr.v_robot_m_s)) > _TINY
        m = pr.p_rel_m.shape[0]
        self.frames = np.empty((m, 3, 3))
        self.framed = np.zeros(m, dtype=np.bool_)

    def search(self, rows: Sequence[int] | None = None) -> FloatArray | None:
        """The answer for the obstacles ``rows`` (indices into the problem's), all by default."""
        pr = self.pr
        if rows is None:
            idx: NDArray[np.intp] = np.arange(pr.p_rel_m.shape[0])
        elif not self.moving:
            return Searcher(_take(pr, rows)).search()
        else:
            idx = np.asarray(rows, dtype=np.intp)
        if self.inside[idx].any():  # inside a safety sphere: nothing is safe
            return None
        new = idx[~self.framed[idx]]
        if new.shape[0]:
            _frames_into(pr, self.lim[5:8], new, self.frames)
            self.framed[new] = True
        curves = _Curves(self.frames[idx], pr.v_obstacle_m_s[idx], pr)
        out = np.empty(3)
        direction = self.lim[5:8]
        found = compiled._search_kernel(
            _points(pr, direction, None if rows is None else idx.tolist()), curves.u, curves.q,
            curves.k0, curves.vo, curves.sign, self.obs[idx], self.lim, _PARAMS0, _ZOOM_OFFSETS,
            ZOOM_LEVELS, out,
        )  # fmt: skip
        return out if found else None


def _take(pr: Problem, rows: Sequence[int]) -> Problem:
    """The problem of the obstacles ``rows`` only."""
    idx = list(rows)
    return Problem(
        pr.v_robot_m_s, pr.p_rel_m[idx], pr.v_obstacle_m_s[idx], pr.radius_m[idx], pr.speeds_m_s,
        pr.speed_min_m_s, pr.speed_max_m_s, pr.vd_min_m_s, pr.vd_max_m_s, pr.cost,
    )  # fmt: skip


# the escape's six rounds of 64 jittered candidates: the same seeded draws every call, made once
# (a generator and six draws per call cost ~35 us)
_ESCAPE_NORMALS = np.random.default_rng(0).normal(size=(6, 64, 3))
# the global escape's sphere of directions, made once (~100 us a call)
_ESCAPE_DIRS = fibonacci_sphere(ESCAPE_DIRECTIONS)
_NO_START = np.empty(0)


def escape(pr: Problem, start: FloatArray | None = None) -> FloatArray:
    """No safe velocity: the one that maximises the smallest clearance, limits kept if possible.

    ``start`` (warm start: the last scan's escape) replaces the ``ESCAPE_DIRECTIONS`` sphere of
    candidates; the refinement around the best candidate is the same.
    """
    return escape_rows(
        pr.p_rel_m, pr.v_obstacle_m_s, pr.radius_m, pr.v_robot_m_s, pr.speeds_m_s, pr.cost,
        pr.vd_min_m_s, pr.vd_max_m_s, start,
    )  # fmt: skip


def escape_rows(
    p_rel_m: FloatArray, v_obstacle_m_s: FloatArray, radius_m: FloatArray,
    v_robot_m_s: FloatArray, speeds_m_s: tuple[float, ...], cost: str, vd_min_m_s: float,
    vd_max_m_s: float, start: FloatArray | None = None,
) -> FloatArray:  # fmt: skip
    """:func:`escape` of the problem of these fields (:class:`Problem`'s), without building it:
    for the solver's escape inside a safety sphere, on the assessment's rows as they are."""
    if len(speeds_m_s) == 1:  # (paper mode: the robot's speed; a set of one, sorted)
        speeds = [s for s in speeds_m_s if s >= 0.0]
    else:
        speeds = sorted({s for s in speeds_m_s if s >= 0.0})
    if not speeds:
        raise ValueError("escape needs at least one allowed speed >= 0")
    first = _NO_START
    if start is not None:
        n0 = math.sqrt(start @ start)  # (a square root rounds the same in math and numpy)
        target0 = min(max(n0, min(speeds)), max(speeds)) if cost == "dv" else speeds[0]
        first = np.asarray(start * (target0 / (n0 if n0 > _TINY else 1.0)), dtype=np.float64)
    # the candidates (the zero velocity, the start or the sphere of directions at each speed,
    # the escape tangents of the obstacles faster than each speed), their scoring and the six
    # jittered rounds: compiled._escape_search_kernel, with numpy's arcsin between
    speed_arr = np.array(speeds, dtype=np.float64)
    sines = np.empty(speed_arr.shape[0] * v_obstacle_m_s.shape[0])
    n = compiled._escape_sines_kernel(v_obstacle_m_s, speed_arr, sines)
    best = np.empty(3)
    # (no obstacle faster than a speed, the common case: no angles, no arcsin call)
    gamma = np.arcsin(sines[:n]) if n else _NO_START
    if not compiled._escape_search_kernel(
        first, speed_arr, _ESCAPE_DIRS, p_rel_m, v_obstacle_m_s, radius_m, v_robot_m_s, gamma,
        vd_min_m_s, vd_max_m_s, _ESCAPE_NORMALS, best,
    ):  # fmt: skip
        raise ValueError(
            f"escape: the problem's arrays do not fit: {p_rel_m.shape} positions, "
            f"{v_obstacle_m_s.shape} velocities, {radius_m.shape} radii, "
            f"{v_robot_m_s.shape} robot velocity"
        )
    return best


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
    obs, lim, inside = _pack(pr)
    if inside or not np.isfinite(v_hint).all():
        return None
    # _Curves makes each cone's frame in Python: only the cones that may be active near the
    # hint (the angle of w = v_o - v_hint to the cone's surface is small)
    w_h = pr.v_obstacle_m_s - v_hint[None, :]
    wn = np.sqrt(np.einsum("mi,mi->m", w_h, w_h))
    cos_w = np.einsum("mi,mi->m", w_h, obs[:, 3:6]) / np.where(wn > _TINY, wn, 1.0)
    off_rad = np.abs(np.arccos(np.clip(cos_w, -1.0, 1.0)) - np.arccos(obs[:, 7]))
    sub = _take(pr, np.flatnonzero(off_rad <= WARM_CONE_RAD).tolist())
    direction = lim[5:8]
    curves = _Curves.of(sub, direction)
    # the hint's parameter on every curve: u(psi) = U0 + cos psi U1 + sin psi U2 with U1, U2
    # orthogonal to U0 and of equal length, so psi is the angle of w = v_o - v in (U1, U2)
    w = curves.vo - v_hint[None, :]
    psi = np.arctan2(
        np.einsum("ci,ci->c", w, curves.u[:, 2, :]), np.einsum("ci,ci->c", w, curves.u[:, 1, :])
    )
    best_v = np.empty(3)
    found = compiled._refine_kernel(
        _points(pr, direction), curves.u, curves.q, curves.k0, curves.vo, curves.sign,
        obs, lim, psi, WARM_WINDOW_RAD, 4.0 * WARM_WINDOW_RAD, _WARM_OFFSETS, WARM_ZOOM_LEVELS,
        best_v,
    )  # fmt: skip
    if not found:
        return None
    gap = best_v - v_hint
    if float(np.sqrt(gap @ gap)) > WARM_NEAR * max(float(np.sqrt(v_hint @ v_hint)), 1.0):
        return None
    return best_v


def _warm_up() -> None:
    """Run every kernel once on a small problem, at import.

    numba's first call of a kernel costs 0.2-16 ms (the cached machine code is linked then):
    paid here, before the daemon says READY, rather than on the first threat's scan.
    """
    pr = Problem(
        np.array([5.0, 0.0, 0.0]),
        np.array([[10.0, 0.5, 0.0], [12.0, -3.0, 0.0]]),
        np.array([[-1.0, 0.0, 0.0], [0.0, 6.0, 0.0]]),
        np.array([2.0, 1.0]),
        (5.0,),
        5.0,
        5.0,
        -1.0,
        1.0,
        "angle",
    )
    found = search(pr)
    refine(pr, found if found is not None else pr.v_robot_m_s)
    escape(pr, pr.v_robot_m_s)


_warm_up()
