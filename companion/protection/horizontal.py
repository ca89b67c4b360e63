"""Horizontal escapes: every answer keeps the vehicle's vertical velocity.

A level, fixed scanner sees one plane: it cannot observe obstacle heights, and an escape that
climbs or descends takes the obstacle out of the plane (its track is lost). With the vertical
velocity v_d pinned, the velocities left are a horizontal plane z = v_d; in the paper's mode
(the speed kept) a circle of radius rho = sqrt(V² - v_d²) on the speed sphere, where the least
rotation (eqs. (1)-(12) restricted to that circle) is a turn about the vertical only.

The general solver's altitude circles (general._Curves) would find these answers too when the
vertical limits are pinned (vd_min = vd_max), but only by sampling: the cone curves' samples
never hold the equality, and a narrow safe arc between two cones can fall between samples.
Here the problem is one-dimensional (the yaw angle t of v = (rho cos t, rho sin t, v_d)) and
solved directly: the cones' boundaries on the circle are the roots of a quartic, and samples
walked outward from the current heading on both sides (uniform ones, the boundaries and the
midpoints between them), the first safe one on each side narrowed down against its unsafe
neighbour. The safety test is the general
solver's (:func:`general.safe_mask`: outside every cone, with its angle tolerance).

Pure numpy on a :class:`general.Problem` whose vd_min_m_s == vd_max_m_s (the kept v_d).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.jit import kernel
from companion.protection import general
from companion.protection.assess import (
    P_NORM,
    SAFETY_RADIUS,
    _first_clear_kernel,
    cone_cos_limit,
    inside_cone,
)
from companion.protection.compiled import _clearance_kernel

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

YAW_SAMPLES = 1024  # per side of the heading: pi / 1024 (0.18 deg) between samples
BRACKET_SAMPLES = 256  # each zoom narrows the boundary's bracket 255 times
WALK_BLOCK = 128  # the outward walk's samples per safety-test call
ROOT_CHECK_RAD = 1e-9  # a boundary root is the answer when this much nearer is unsafe
EDGE_NUDGE_RAD = 1e-10  # the answer's yaw this far inside the safe arc from its edge
ZOOMS = 4  # pi / 1024 / 255^4: ~7e-13 rad, far below the solver's angle tolerance
# The escape's samples around each circle (1.4 deg apart: a clearance's peaks are a safety
# cone's width, several degrees at any range the horizon reaches), then ESCAPE_ZOOMS zooms of
# ZOOM_SAMPLES each around the best (to ~1e-7 rad). It runs on every scan that has no safe
# velocity, for seconds on end against a wall: 256 + 4 x 48 clearances a circle, not 1024 + 3 x 48.
ESCAPE_YAWS = 256
ESCAPE_ZOOMS = 4
ZOOM_SAMPLES = 48
ZOOM_LEVELS = 3
_TINY = 1e-12
_OFFSETS = np.arange(YAW_SAMPLES + 1, dtype=np.float64) * (math.pi / YAW_SAMPLES)
_BRACKET = np.linspace(0.0, 1.0, BRACKET_SAMPLES)


def kept_vertical_speed(vd_robot_m_s: float, vd_min_m_s: float, vd_max_m_s: float) -> float:
    """The vertical speed every horizontal answer flies: the robot's, unless the floor or
    ceiling limits (:func:`solver.vertical_limits`) forbid it; then the nearest allowed one
    (the limits win: keeping a descent into the floor is no escape)."""
    return min(max(vd_robot_m_s, vd_min_m_s), vd_max_m_s)


def _check(pr: general.Problem) -> float:
    if pr.vd_min_m_s != pr.vd_max_m_s or not math.isfinite(pr.vd_min_m_s):
        raise ValueError(
            f"horizontal: the problem's vertical limits must be one finite value (the kept "
            f"vertical speed), got [{pr.vd_min_m_s}, {pr.vd_max_m_s}]"
        )
    return float(pr.vd_min_m_s)


def _circle(rho: float, vd: float, yaw: FloatArray) -> FloatArray:
    """v = (rho cos t, rho sin t, v_d) for each yaw t, rows."""
    out = np.empty((yaw.shape[0], 3))
    np.cos(yaw, out=out[:, 0])
    np.sin(yaw, out=out[:, 1])
    out[:, :2] *= rho
    out[:, 2] = vd
    return out


def _point(rho: float, vd: float, yaw: float) -> FloatArray:
    """v = (rho cos t, rho sin t, v_d) for one yaw t (as a row of :func:`_circle`)."""
    return np.array([rho * math.cos(yaw), rho * math.sin(yaw), vd], dtype=np.float64)


def _heading(pr: general.Problem) -> float:
    """The yaw the answer should stay closest to: the velocity's (hovering or moving straight
    up or down: away from the nearest obstacle, as general._direction)."""
    v = pr.v_robot_m_s
    if math.hypot(float(v[0]), float(v[1])) > _TINY:
        return math.atan2(float(v[1]), float(v[0]))
    d = general._direction(pr)
    return math.atan2(float(d[1]), float(d[0])) if math.hypot(d[0], d[1]) > _TINY else 0.0


FirstSafe = Callable[[FloatArray], int]


def first_safe_of(pr: general.Problem) -> FirstSafe:
    """The index of the first safe row of a (k, 3) array (:func:`general.safe_mask`), -1 when
    none is; :func:`least_rotation`'s default test."""

    def first(vs: FloatArray) -> int:
        ok = general.safe_mask(pr, vs)
        return int(np.argmax(ok)) if ok.any() else -1

    return first


def boundary_yaws(pr: general.Problem, rho: float, vd: float) -> FloatArray:
    """The yaws t where v = (rho cos t, rho sin t, v_d) meets a safety cone's surface (the
    general solver's test with its tolerance, c = cos(max(alpha - tol, 0))): the real roots,
    over every obstacle, of F(t) = (a·w)² - c² |w|², w = v_o - v, a = -p / |p|.

    With a·w = A0 - P cos t - Q sin t and |w|² = B0 - R cos t - S sin t, F (1 + u²)² is a
    quartic in u = tan(t / 2) (the Weierstrass substitution); its coefficients below. The
    roots include the mirror cone's (a·w = -c |w|): an extra breakpoint costs one sample.
    t = pi (u infinite) is always included.
    """
    p, vo, r = pr.p_rel_m, pr.v_obstacle_m_s, pr.radius_m
    pn = np.sqrt(np.einsum("mi,mi->m", p, p))
    keep = (pn > r) & (pn > _TINY)
    p, vo, r, pn = p[keep], vo[keep], r[keep], pn[keep]
    a = -p / pn[:, None]
    c = np.cos(np.maximum(np.arcsin(np.clip(r / pn, 0.0, 1.0)) - general.ANGLE_TOL_RAD, 0.0))
    c2 = c * c
    a0 = np.einsum("mi,mi->m", a, vo) - a[:, 2] * vd
    b0 = np.einsum("mi,mi->m", vo, vo) - 2.0 * vd * vo[:, 2] + (rho * rho + vd * vd)
    pp, qq = rho * a[:, 0], rho * a[:, 1]
    rr, ss = 2.0 * rho * vo[:, 0], 2.0 * rho * vo[:, 1]
    k = a0 * a0 - c2 * b0
    even = -2.0 * a0 * pp + c2 * rr  # the (1 - u^4) term's factor
    odd = -4.0 * a0 * qq + 2.0 * c2 * ss  # the (u + u^3) term's
    cross = 4.0 * pp * qq  # the (u - u^3) term's
    coeffs = np.stack([
        k + pp * pp - even,
        odd - cross,
        2.0 * k - 2.0 * pp * pp + 4.0 * qq * qq,
        odd + cross,
        k + pp * pp + even,
    ], axis=1)  # fmt: skip
    coeffs = coeffs[np.isfinite(coeffs).all(axis=1)]
    size = np.abs(coeffs).max(axis=1) if coeffs.shape[0] else np.empty(0)
    quartic = np.abs(coeffs[:, 0]) > 1e-12 * size
    out = [np.array([math.pi])]
    if quartic.any():
        # the roots of every monic quartic at once: the eigenvalues of its companion matrix
        # (np.roots' method, one call for all obstacles)
        q = coeffs[quartic]
        comp = np.zeros((q.shape[0], 4, 4))
        comp[:, 0, :] = -q[:, 1:] / q[:, :1]
        comp[:, 1, 0] = comp[:, 2, 1] = comp[:, 3, 2] = 1.0
        out.append(_real_yaws(np.linalg.eigvals(comp).ravel()))
    for row in coeffs[~quartic & (size > 0.0)]:  # (a root at t = pi: a lower degree)
        out.append(_real_yaws(np.roots(row)))
    return np.concatenate(out)


def _real_yaws(roots: NDArray[Any]) -> FloatArray:
    """t = 2 atan(u) of the real roots u (up to the eigenvalues' rounding)."""
    real = roots.real[np.abs(roots.imag) <= 1e-7 * np.maximum(np.abs(roots), 1.0)]
    return np.asarray(2.0 * np.arctan(real), dtype=np.float64)


def _side_offsets(t0: float, side: float, yaws: FloatArray) -> tuple[FloatArray, BoolArray]:
    """The offsets (0..pi, ascending) to try on one side of the heading t0: the uniform
    samples, the cone boundaries ``yaws`` on that side, and the midpoints between them all
    (an arc narrower than the samples' spacing is bounded by two boundaries: its midpoint);
    and which of them are boundaries."""
    off = np.mod(side * (yaws - t0), 2.0 * math.pi)
    off = off[(off > 0.0) & (off <= math.pi)]
    vals = np.concatenate([_OFFSETS, off])
    order = np.argsort(vals, kind="stable")
    vals = vals[order]
    out = np.empty(2 * vals.shape[0] - 1)
    out[0::2] = vals
    out[1::2] = 0.5 * (vals[:-1] + vals[1:])
    is_root = np.zeros(out.shape[0], dtype=np.bool_)
    is_root[0::2] = order >= _OFFSETS.shape[0]
    return out, is_root


def least_rotation(pr: general.Problem, first_safe: FirstSafe | None = None) -> FloatArray | None:
    """Paper mode (``pr.speeds_m_s``: the robot's speed V): the safe velocity of speed V and
    vertical speed v_d that needs the least rotation of the robot's velocity, None when no
    yaw is safe (or |v_d| > V).

    With V and v_d fixed, cos(rotation) = (rho_r rho cos(t - t0) + v_dr v_d) / V² falls with
    |t - t0| (t0: the robot's heading, rho_r its horizontal speed), so the answer is the safe
    yaw nearest t0 on either side. On each side the offsets tried walking outward are the
    uniform samples, every cone boundary (:func:`boundary_yaws`) and the midpoints between
    them, so no safe arc is missed; the bracket between the first safe one and its unsafe
    neighbour is then narrowed ``ZOOMS`` times by ``BRACKET_SAMPLES`` samples (to ~1e-12
    rad), keeping the safe end. ``first_safe``: the safety test, the first safe row of an
    array or -1 (default :func:`first_safe_of`; the solver passes its own compiled cone test
    over the obstacles in reach, the same test).
    """
    vd = _check(pr)
    first = first_safe if first_safe is not None else first_safe_of(pr)
    speed = float(pr.speeds_m_s[0])
    if vd * vd > speed * speed:
        return None
    rho = math.sqrt(speed * speed - vd * vd)
    t0 = _heading(pr)
    yaws = boundary_yaws(pr, rho, vd)
    best: FloatArray | None = None
    best_off = math.inf
    for side in (1.0, -1.0):
        offsets, is_root = _side_offsets(t0, side, yaws)
        if best is not None:
            # the other side's answer: nothing beyond it can beat it, but the first offset
            # past it stays, as the safe end of a bracket whose unsafe end is nearer (a cone
            # boundary that rounding puts just inside its cone is such an unsafe end)
            cut = int(np.searchsorted(offsets, best_off, side="right")) + 1
            offsets, is_root = offsets[:cut], is_root[:cut]
        # walked outward a block at a time: most answers are a few degrees from the heading,
        # and the circle's points (cos, sin) of a whole side cost more than the rest
        k = -1
        for start in range(0, offsets.shape[0], WALK_BLOCK):
            j = first(_circle(rho, vd, t0 + side * offsets[start : start + WALK_BLOCK]))
            if j >= 0:
                k = start + j
                break
        if k < 0:
            continue
        if k == 0:  # the heading itself is safe (a kept v_d that the limits changed)
            here: FloatArray = _circle(rho, vd, offsets[:1] + t0)[0].copy()
            return here
        lo, hi = float(offsets[k - 1]), float(offsets[k])  # unsafe, safe
        if is_root[k]:
            # a safe cone boundary (a quartic's root) right after an unsafe sample: the safe
            # set's edge, unless the root is off by more than the tolerance (a double root,
            # a tangency, is found to ~sqrt(eps)): then narrow down as for a sample
            near = _circle(rho, vd, np.array([t0 + side * max(hi - ROOT_CHECK_RAD, lo)]))
            if first(near) < 0:
                lo = hi  # (no zoom)
        for _ in range(ZOOMS if lo < hi else 0):
            offs = lo + (hi - lo) * _BRACKET
            j = first(_circle(rho, vd, t0 + side * offs))
            if j <= 0:  # (0: rounding made lo safe; -1: hi unsafe by rounding) keep the bracket
                break
            lo, hi = float(offs[j - 1]), float(offs[j])
        if hi < best_off:
            # a hair inside the safe arc (EDGE_NUDGE_RAD): on the edge itself, the cone tests'
            # roundings (the compiled one, general.safe_mask) may disagree
            ends = np.array([hi + EDGE_NUDGE_RAD, hi])
            pts = _circle(rho, vd, t0 + side * ends)
            j = first(pts)
            if j >= 0:
                best_off, best = float(ends[j]), pts[j].copy()
    return best


def _speed_candidates(pr: general.Problem, vd: float) -> list[FloatArray]:
    """Speed mode's curves in the plane z = v_d, sampled: the circles of the speed limits and
    each cone's section by the plane (its generatrices u, v = v_o - lambda u with
    lambda = (v_o,d - v_d) / u_d >= 0), and the robot's velocity with v_d kept, its speed
    clamped into the limits."""
    out: list[FloatArray] = []
    yaw = np.arange(YAW_SAMPLES * 2, dtype=np.float64) * (math.pi / YAW_SAMPLES)
    for s in (pr.speed_min_m_s, pr.speed_max_m_s):
        if s > 0.0 and vd * vd <= s * s:
            out.append(_circle(math.sqrt(s * s - vd * vd), vd, yaw))
    v = pr.v_robot_m_s
    rho_r = math.hypot(float(v[0]), float(v[1]))
    lo2 = max(pr.speed_min_m_s**2 - vd * vd, 0.0)
    hi2 = pr.speed_max_m_s**2 - vd * vd
    if hi2 >= 0.0:
        rho = min(max(rho_r, math.sqrt(lo2)), math.sqrt(hi2))
        t0 = _heading(pr)
        out.append(_circle(rho, vd, np.array([t0])))
    if pr.speed_min_m_s - 1e-9 <= abs(vd) <= pr.speed_max_m_s + 1e-9:
        out.append(np.array([[0.0, 0.0, vd]]))  # no horizontal motion at all
    for p, vo, r in zip(pr.p_rel_m, pr.v_obstacle_m_s, pr.radius_m, strict=True):
        pn = float(np.linalg.norm(p))
        if pn <= r:
            continue
        a = -p / pn  # the cone's axis: w along -p is head-on
        ca, sa = math.sqrt(max(1.0 - (r / pn) ** 2, 0.0)), r / pn
        e1 = np.cross(a, [0.0, 0.0, 1.0] if abs(a[2]) < 0.9 else [1.0, 0.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(a, e1)
        u = ca * a[None, :] + sa * (np.cos(yaw)[:, None] * e1 + np.sin(yaw)[:, None] * e2)
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = (vo[2] - vd) / u[:, 2]
        keep = np.isfinite(lam) & (lam >= 0.0)
        pts = vo[None, :] - lam[keep, None] * u[keep]
        pts[:, 2] = vd  # (exactly: the rounding of v_o,d - lambda u_d is not the constraint)
        out.append(pts)
    return out


def least_change(pr: general.Problem) -> FloatArray | None:
    """Speed mode: the safe velocity of vertical speed v_d and speed within the limits nearest
    the robot's velocity, None when no sample is safe. Sampled, then zoomed around the best
    sample (a boundary curve's point: in the plane z = v_d the safe set's boundary is made of
    the cones' sections and the speed circles)."""
    vd = _check(pr)
    cands = _speed_candidates(pr, vd)
    if not cands:
        return None
    pts = np.concatenate(cands)
    ok = general.safe_mask(pr, pts)
    if not ok.any():
        return None
    cost = general.cost_of(pr, pts)
    cost[~ok] = np.inf
    best: FloatArray = pts[int(np.argmin(cost))].copy()
    best_cost = float(cost.min())
    # zoom: jitter in the plane around the best, scaled down each level, keeping only safe
    # points (the curve the best lies on is not tracked: the plane is two-dimensional)
    step = math.pi / YAW_SAMPLES * max(float(np.linalg.norm(best[:2])), 1.0)
    grid = np.linspace(-1.0, 1.0, 13)
    gx, gy = np.meshgrid(grid, grid)
    offsets = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)
    for _ in range(ZOOM_LEVELS * 3):
        trial = best[None, :] + offsets * step
        ok = general.safe_mask(pr, trial)
        if ok.any():
            c = general.cost_of(pr, trial)
            c[~ok] = np.inf
            i = int(np.argmin(c))
            if c[i] < best_cost:
                best, best_cost = trial[i].copy(), float(c[i])
        step *= 0.4
    return best


@kernel("float64(float64[:, :], float64[:, :], float64[:], float64, float64, float64)")
def _clearance_at_yaw(
    p: FloatArray, vo: FloatArray, r: FloatArray, rho: float, vd: float, t: float
) -> float:
    """general.clearance of v = (rho cos t, rho sin t, v_d): the smallest (closest approach
    over all future time - safety radius) over the obstacles."""
    vx, vy = math.cos(t) * rho, math.sin(t) * rho
    least = math.inf
    for i in range(p.shape[0]):
        least = min(least, _clearance_kernel(p, vo, r, i, vx, vy, vd))
    return least


@kernel("void(float64[:, :], float64[:, :], float64[:], float64, float64, float64[:], float64[:])")
def _circle_clearance_kernel(
    p: FloatArray, vo: FloatArray, r: FloatArray, rho: float, vd: float, yaws: FloatArray,
    out: FloatArray,
) -> None:  # fmt: skip
    """:func:`_clearance_at_yaw` for each yaw t, into ``out``."""
    for k in range(yaws.shape[0]):
        out[k] = _clearance_at_yaw(p, vo, r, rho, vd, yaws[k])


def clearance_on_circle(pr: general.Problem, rho: float, vd: float, yaws: FloatArray) -> FloatArray:
    """:func:`general.clearance` of the circle's points at ``yaws`` (one compiled call; the
    same up to rounding)."""
    out = np.empty(yaws.shape[0])
    _circle_clearance_kernel(
        np.asarray(pr.p_rel_m, dtype=np.float64), np.asarray(pr.v_obstacle_m_s, dtype=np.float64),
        np.asarray(pr.radius_m, dtype=np.float64), rho, vd, np.asarray(yaws, dtype=np.float64), out,
    )  # fmt: skip
    return out


def _escape_radii(pr: general.Problem, vd: float) -> list[float]:
    """The radii of the allowed speeds' circles in the plane z = v_d, ascending speeds."""
    speeds = sorted({s for s in pr.speeds_m_s if s >= 0.0})
    return [math.sqrt(s * s - vd * vd) for s in speeds if vd * vd <= s * s]


def _no_circle(pr: general.Problem, vd: float) -> FloatArray:
    """No speed can hold v_d: the fastest allowed vertical velocity of its sign."""
    speeds = [s for s in pr.speeds_m_s if s >= 0.0]
    return np.array([0.0, 0.0, math.copysign(max(speeds) if speeds else 0.0, vd)])


def escape(pr: general.Problem) -> FloatArray:
    """No safe velocity of vertical speed v_d: the one that maximises the smallest clearance
    (:func:`general.clearance`), on the circles of the allowed speeds in the plane z = v_d
    (paper mode: the robot's speed; speed mode: the limits and the robot's speed in them).
    The vertical speed is kept whatever the clearance: that is the point of the mode. With
    no speed that can hold v_d (|v_d| above every allowed speed), the fastest allowed vertical
    velocity of its sign.

    One compiled call (:func:`_escape_kernel`); :func:`escape_numpy` is its reference, the
    same answer bit for bit. The daemon runs this on every scan with no safe velocity (most
    scans of a wall of obstacles): four kernel calls and their arrays a scan cost 0.1 ms."""
    vd = _check(pr)
    radii = _escape_radii(pr, vd)
    if not radii:
        return _no_circle(pr, vd)
    out = np.empty(2)
    _escape_kernel(
        np.asarray(pr.p_rel_m, dtype=np.float64), np.asarray(pr.v_obstacle_m_s, dtype=np.float64),
        np.asarray(pr.radius_m, dtype=np.float64), np.array(radii, dtype=np.float64), vd, out,
    )  # fmt: skip
    return _point(float(out[0]), vd, float(out[1]))


@kernel(
    "UniTuple(float64, 2)(float64[:, :], float64[:, :], float64[:], float64, float64, float64,"
    " float64, float64, int64, boolean, float64, float64, boolean)"
)
def _best_on_arc(
    p: FloatArray, vo: FloatArray, r: FloatArray, rho: float, vd: float, base: float,
    step: float, start: float, n: int, last_is_end: bool, end: float, beat: float,
    prune: bool,
) -> tuple[float, float]:  # fmt: skip
    """(the largest clearance, its yaw) over the yaws base + (k step + start), k < n, the last
    one base + end when ``last_is_end`` (np.linspace's endpoint): np.argmax's first maximum, a
    NaN counting as the maximum, as :func:`escape_numpy` takes it of its samples.

    ``prune`` (no NaN can arise): a sample's clearances stop once their least is no more than
    the best so far or ``beat`` (it cannot be the first maximum, or that maximum does not beat
    ``beat``); the answer is the same whenever its clearance is above ``beat``. The obstacle
    that was least at the last sample is tried first (against a wall: most samples stop there)."""
    s_best, t_best, nan_seen = -math.inf, 0.0, False
    lead = 0
    m = p.shape[0]
    for k in range(n):
        y = end if last_is_end and k == n - 1 else k * step + start
        t = base + y
        if not prune:
            sc = _clearance_at_yaw(p, vo, r, rho, vd, t)
            if math.isnan(sc):
                if not nan_seen:
                    s_best, t_best, nan_seen = sc, t, True
            elif not nan_seen and (k == 0 or sc > s_best):
                s_best, t_best = sc, t
            continue
        # (k == 0 is taken whatever its clearance, unless it cannot beat ``beat``)
        floor = beat if k == 0 else max(s_best, beat)
        vx, vy = math.cos(t) * rho, math.sin(t) * rho  # (as _clearance_at_yaw)
        least = _clearance_kernel(p, vo, r, lead, vx, vy, vd)
        for i in range(m):
            if least <= floor:
                break
            if i != lead:
                ci = _clearance_kernel(p, vo, r, i, vx, vy, vd)
                if ci < least:
                    least, lead = ci, i
        if least > floor or (k == 0 and beat == -math.inf):
            s_best, t_best = least, t
    return s_best, t_best


@kernel("boolean(float64[:, :], float64[:, :], float64[:], float64[:], float64)")
def _no_nan(p: FloatArray, vo: FloatArray, r: FloatArray, radii: FloatArray, vd: float) -> bool:
    """Every input finite and far from overflow: no clearance can be NaN (see _best_on_arc)."""
    ok = abs(vd) < 1e100
    for k in range(radii.shape[0]):
        ok = ok and abs(radii[k]) < 1e100
    for i in range(p.shape[0]):
        ok = ok and abs(r[i]) < 1e100
        for c in range(3):
            ok = ok and abs(p[i, c]) < 1e100 and abs(vo[i, c]) < 1e100
    return ok


@kernel("void(float64[:, :], float64[:, :], float64[:], float64[:], float64, float64[:])")
def _escape_kernel(
    p: FloatArray, vo: FloatArray, r: FloatArray, radii: FloatArray, vd: float, out: FloatArray
) -> None:  # fmt: skip
    """:func:`escape_numpy`'s search, its arithmetic step for step (the yaws as np.arange and
    np.linspace make them, np.argmax's first maximum): out = (the circle's radius, the yaw).
    A sample that cannot beat the best so far is not scored to the end (_best_on_arc)."""
    prune = _no_nan(p, vo, r, radii, vd)
    step = 2.0 * math.pi / ESCAPE_YAWS
    best_score, best_rho, best_t = -math.inf, radii[0], 0.0
    for ri in range(radii.shape[0]):
        # (0.0 + (k step + 0.0) is k step, as np.arange(n) * step makes it)
        s_best, t_best = _best_on_arc(
            p, vo, r, radii[ri], vd, 0.0, step, 0.0, ESCAPE_YAWS, False, 0.0, best_score, prune
        )  # fmt: skip
        if s_best > best_score:
            best_score, best_rho, best_t = s_best, radii[ri], t_best
    width = 2.0 * math.pi / ESCAPE_YAWS
    for _ in range(ESCAPE_ZOOMS):
        # best_t + np.linspace(-width, width, ZOOM_SAMPLES)
        lin_step = (width - (-width)) / (ZOOM_SAMPLES - 1)
        s_best, t_best = _best_on_arc(
            p, vo, r, best_rho, vd, best_t, lin_step, -width, ZOOM_SAMPLES, True, width,
            best_score, prune,
        )  # fmt: skip
        if s_best > best_score:
            best_score, best_t = s_best, t_best
        width *= 2.0 / ZOOM_SAMPLES
    out[0] = best_rho
    out[1] = best_t


def escape_numpy(pr: general.Problem) -> FloatArray:
    """:func:`escape` in numpy (its reference): every circle sampled at ESCAPE_YAWS yaws, the
    best sample zoomed ESCAPE_ZOOMS times by ZOOM_SAMPLES around it."""
    vd = _check(pr)
    radii = _escape_radii(pr, vd)
    if not radii:
        return _no_circle(pr, vd)
    yaw = np.arange(ESCAPE_YAWS, dtype=np.float64) * (2.0 * math.pi / ESCAPE_YAWS)
    best_score, best_rho, best_t = -math.inf, radii[0], 0.0
    for rho in radii:
        sc = clearance_on_circle(pr, rho, vd, yaw)
        i = int(np.argmax(sc))
        if sc[i] > best_score:
            best_score, best_rho, best_t = float(sc[i]), rho, float(yaw[i])
    width = 2.0 * math.pi / ESCAPE_YAWS
    for _ in range(ESCAPE_ZOOMS):
        ts = best_t + np.linspace(-width, width, ZOOM_SAMPLES)
        sc = clearance_on_circle(pr, best_rho, vd, ts)
        i = int(np.argmax(sc))
        if sc[i] > best_score:
            best_score, best_t = float(sc[i]), float(ts[i])
        width *= 2.0 / ZOOM_SAMPLES
    return _point(best_rho, vd, best_t)


# The daemon's path: least_rotation's answer in one compiled call (_least_rotation_kernel), with
# least_rotation itself (numpy, the boundaries as a quartic's roots) as its reference and its
# fallback. About 1 ms a threat scan in numpy was the solver's whole budget at 75 scans/s.
_BISECTIONS = 64  # (pi / 1024) / 2^64: below a double's spacing; the loop stops there anyway


@kernel("boolean(float64[:], float64[:], float64[:], float64, float64, float64, int64)")
def _blocks(axis: FloatArray, cos_limit: FloatArray, vo: FloatArray,
            vx: float, vy: float, vz: float, j: int) -> bool:  # fmt: skip
    """Whether v = (vx, vy, vz) is inside obstacle j's safety cone (assess.inside_cone, the
    test of _first_clear_kernel, on axis[3 j:] and cos_limit[j] made as it makes them), so
    the walk and the final check agree to the last bit."""
    return inside_cone(
        vo[3 * j] - vx, vo[3 * j + 1] - vy, vo[3 * j + 2] - vz,
        axis[3 * j], axis[3 * j + 1], axis[3 * j + 2], cos_limit[j],
    )  # fmt: skip


# The walk's certificates. Along the circle, obstacle j's cone test is the sign of
# g(t) = a.w - c |w| (w = v_o - v(t), v(t) = (rho cos t, rho sin t, v_d)); inside_cone's
# rounding of it is far below _MARGIN (a few ulps of the speeds). Where the test is evaluated
# (a "centre"), g and g' = dg/dt are kept, and |g''| <= rho |a_xy| + c (rho + rho^2 / |w|min)
# (a.w'' = a.(rho cos t, rho sin t, 0); |w|'' = (|w'|^2 + w.w'' - |w|'^2) / |w| with
# |w'| = |w''| = rho) bounds g between centres: where |g| cannot reach _MARGIN, the test
# cannot change, and is not evaluated. The walk's outcome is the full walk's, sample for sample.
_CENTRE, _G, _DG, _WN = 0, 1, 2, 3  # a model row: centre (offset), g, dg/dt, |w| there
_T_SLACK_RAD = 1e-12  # the yaws' rounding (t0 + side offset) in the distance from a centre
_WN_MIN = 1e-10  # no certificate where |w| is this small (|w| stays > _TINY: inside_cone's case)


@kernel("float64(float64, float64, float64[:])")
def _margin(rho: float, vd: float, vo: FloatArray) -> float:
    """A bound, with a wide safety factor, on |inside_cone's a.w - c |w| - the exact g| (and
    on g's rounding here): 1e-13 of the speeds involved (the roundings are ~20 ulps of them).
    """
    big = rho + abs(vd)
    for k in range(vo.shape[0]):
        big = max(big, rho + abs(vd) + abs(vo[k]) * 3.0)
    return 1e-13 * big + 1e-300


@kernel("boolean(float64[:], float64[:], float64[:], float64[:, :], float64, float64, float64,"
        " int64, float64)")  # fmt: skip
def _evaluate(axis: FloatArray, cos_limit: FloatArray, vo: FloatArray, model: FloatArray,
              vx: float, vy: float, vd: float, j: int, off: float) -> bool:  # fmt: skip
    """:func:`_blocks` (bit for bit), and obstacle j's model row re-centred at offset ``off``
    (v = (vx, vy, v_d) there)."""
    inside = _blocks(axis, cos_limit, vo, vx, vy, vd, j)
    wx, wy, wz = vo[3 * j] - vx, vo[3 * j + 1] - vy, vo[3 * j + 2] - vd
    ax, ay, az = axis[3 * j], axis[3 * j + 1], axis[3 * j + 2]
    wn = math.sqrt(wx * wx + wy * wy + wz * wz)
    model[j, _CENTRE] = off
    model[j, _G] = wx * ax + wy * ay + wz * az - cos_limit[j] * wn
    # w' = -v' = (vy, -vx, 0): (a.w)' = a.w', |w|' = w.w' / |w|
    dwn = (wx * vy - wy * vx) / wn if wn > _TINY else 0.0
    model[j, _DG] = ax * vy - ay * vx - cos_limit[j] * dwn
    model[j, _WN] = wn
    return inside


@kernel("float64(float64[:], float64[:], float64[:, :], int64, float64, float64)")
def _curvature(axis: FloatArray, cos_limit: FloatArray, model: FloatArray, j: int,
               rho: float, wn_min: float) -> float:  # fmt: skip
    """The bound on |g''| while |w| >= wn_min (> 0), 1 % wider for the roundings."""
    axy = abs(axis[3 * j]) + abs(axis[3 * j + 1])
    bound: float = 1.01 * (rho * axy + cos_limit[j] * (rho + rho * rho / wn_min))
    return bound


@kernel("int64(float64[:], float64[:], float64[:, :], int64, float64, float64, float64, float64)")
def _predict(axis: FloatArray, cos_limit: FloatArray, model: FloatArray, j: int,
             off: float, side: float, rho: float, margin: float) -> int:  # fmt: skip
    """Obstacle j's cone test at offset ``off`` from its model, when certain: 1 inside, 0
    outside, -1 unknown (evaluate it)."""
    wn = model[j, _WN]
    u = off - model[j, _CENTRE]
    au = abs(u) + _T_SLACK_RAD
    if wn <= _WN_MIN or rho * au > 0.49 * wn:
        return -1
    bound = 0.5 * _curvature(axis, cos_limit, model, j, rho, 0.51 * wn) * au * au
    bound += 2.0 * margin + 1e-12 * (1.0 + rho) * au  # (g' rounded too)
    g = model[j, _G] + model[j, _DG] * side * u
    if g > bound:
        return 1
    if g < -bound:
        return 0
    return -1


@kernel("int64(float64[:], float64[:], float64[:, :], int64, float64, float64, float64, int64,"
        " int64)")  # fmt: skip
def _next_sample(axis: FloatArray, cos_limit: FloatArray, model: FloatArray, j: int,
                 side: float, rho: float, margin: float, k: int, k_end: int) -> int:  # fmt: skip
    """The first sample after sample k (obstacle j's model centre) where its test may differ
    from sample k's: the samples before it are certified (k_end + 1: all of them)."""
    step = math.pi / YAW_SAMPLES
    if rho <= 0.0:  # (one point: nothing changes along it)
        return k_end + 1
    g, wn = model[j, _G], model[j, _WN]
    room = abs(g) - 2.0 * margin
    if room <= 0.0 or wn <= _WN_MIN:
        return k + 1
    # |g| falls at most at rate D forward, curvature M: safe while room - D u - M u^2 / 2 > 0
    rate = (-model[j, _DG] if g > 0.0 else model[j, _DG]) * side + 1e-12 * (1.0 + rho)
    curv = _curvature(axis, cos_limit, model, j, rho, 0.51 * wn)
    den = rate + math.sqrt(rate * rate + 2.0 * curv * room)
    reach = 2.0 * room / den if den > 0.0 else math.inf
    reach = min(reach, 0.49 * wn / rho) - _T_SLACK_RAD
    last = (k * step + reach) / step
    if last >= k_end + 1:
        return k_end + 1
    first: int = max(k + 1, math.floor(last))
    return first


@kernel("boolean(float64[:], float64[:], float64[:], float64[:, :], float64, float64, float64,"
        " float64, float64, int64, float64)")  # fmt: skip
def _clear_at(axis: FloatArray, cos_limit: FloatArray, vo: FloatArray, model: FloatArray,
              rho: float, vd: float, t0: float, side: float, off: float, m: int,
              margin: float) -> bool:  # fmt: skip
    """v at offset ``off`` outside every cone (every obstacle's :func:`_blocks` at
    t0 + side off, bit for bit), the obstacles whose model is certain not evaluated (the
    others re-centred there)."""
    unknown = 0
    for j in range(m):
        got = _predict(axis, cos_limit, model, j, off, side, rho, margin)
        if got == 1:
            return False
        if got < 0:
            unknown += 1
    if unknown == 0:
        return True
    t = t0 + side * off
    vx, vy = math.cos(t) * rho, math.sin(t) * rho
    clear = True
    for j in range(m):
        if _predict(axis, cos_limit, model, j, off, side, rho, margin) < 0 and _evaluate(
            axis, cos_limit, vo, model, vx, vy, vd, j, off
        ):
            clear = False
    return clear


@kernel("float64(float64[:], float64[:], float64[:], float64, float64, float64, float64, int64,"
        " boolean[:], boolean[:], float64[:], float64[:, :], int64[:], float64)")  # fmt: skip
def _visit(
    axis: FloatArray, cos_limit: FloatArray, vo: FloatArray, rho: float, vd: float, t0: float,
    side: float, k: int, prev: NDArray[np.bool_], cur: NDArray[np.bool_], edges: FloatArray,
    model: FloatArray, nxt: NDArray[np.int64], margin: float,
) -> float:  # fmt: skip
    """Sample k of one side of :func:`_least_rotation_kernel`'s walk (``prev``: the tests at
    the sample before; updated): the offset of the safe piece found there, inf when none.
    The obstacles whose next uncertain sample (``nxt``) is later keep their test (certified
    by their model); the others are tested as the full walk tests them, and given their next
    uncertain sample."""
    m = prev.shape[0]
    step = math.pi / YAW_SAMPLES
    a_off, b_off = (k - 1) * step, k * step
    changed = 0
    t = t0 + side * b_off
    vx, vy = math.cos(t) * rho, math.sin(t) * rho  # (once a sample, not an obstacle)
    for j in range(m):
        if nxt[j] > k:  # certified: as at the sample before
            cur[j] = prev[j]
            continue
        cur[j] = _evaluate(axis, cos_limit, vo, model, vx, vy, vd, j, b_off)
        nxt[j] = _next_sample(axis, cos_limit, model, j, side, rho, margin, k, YAW_SAMPLES)
        if cur[j] != prev[j]:
            changed += 1
    if changed:
        # the boundaries in (a, b): each changed obstacle's, by bisection of its test
        n = 1
        edges[0] = a_off
        for j in range(m):
            if cur[j] == prev[j]:
                continue
            lo, hi = a_off, b_off
            for _ in range(_BISECTIONS):
                mid = 0.5 * (lo + hi)
                if mid <= lo or mid >= hi:
                    break
                got = _predict(axis, cos_limit, model, j, mid, side, rho, margin)
                if got < 0:
                    t = t0 + side * mid
                    vx, vy = math.cos(t) * rho, math.sin(t) * rho
                    inside = _evaluate(axis, cos_limit, vo, model, vx, vy, vd, j, mid)
                else:
                    inside = got == 1
                if inside == prev[j]:
                    lo = mid
                else:
                    hi = mid
            edges[n] = hi
            n += 1
        edges[n] = b_off
        n += 1
        edges[1 : n - 1].sort()
        for q in range(n - 1):
            lo, hi = edges[q], edges[q + 1]
            probe = hi if q == n - 2 else 0.5 * (lo + hi)
            if _clear_at(axis, cos_limit, vo, model, rho, vd, t0, side, probe, m, margin):
                # the safe piece's start, to the last bit (lo is not safe: a sample,
                # or a boundary where the test's rounding may still say inside)
                for _ in range(_BISECTIONS):
                    mid = 0.5 * (lo + probe)
                    if mid <= lo or mid >= probe:
                        break
                    if _clear_at(axis, cos_limit, vo, model, rho, vd, t0, side, mid, m,
                                 margin):  # fmt: skip
                        probe = mid
                    else:
                        lo = mid
                # a hair inside (least_rotation's nudge), where it is safe too: on
                # the edge itself the numpy test's rounding may disagree (the piece
                # may be shorter than the nudge: two cones' boundaries at one yaw)
                nudged = probe + EDGE_NUDGE_RAD
                if _clear_at(axis, cos_limit, vo, model, rho, vd, t0, side, nudged, m,
                             margin):  # fmt: skip
                    probe = nudged
                found: float = probe
                return found
    for j in range(m):
        prev[j] = cur[j]
    return math.inf


@kernel("int64(float64[:, :, :], float64[:, :], int64[:], float64, float64, float64, float64[:])")
def _least_rotation_kernel(
    pv: FloatArray, table: FloatArray, idx: NDArray[np.int64], rho: float, vd: float,
    t0: float, out: FloatArray,
) -> int:  # fmt: skip
    """:func:`least_rotation` over the obstacles ``idx`` of an assessment (``pv``, ``table``:
    assess.Assessment's), on the circle v = (rho cos t, rho sin t, v_d) from the heading t0:
    1 with the answer in ``out``, 0 when an obstacle's safety sphere holds the robot (nothing
    is safe), -1 when the walk found nothing safe.

    Walked outward from the heading by least_rotation's uniform samples (pi / 1024), on each
    side (:func:`_walk_side`); per obstacle, whether each sample is inside its cone. Between
    two samples where some obstacle's state changes, that obstacle's cone boundary is bisected
    (so a safe arc narrower than the samples' spacing, between two cones, is found), and each
    piece between the boundaries is tested at its middle; the first safe piece's lower end is
    bisected against the whole test to the last bit, and the answer is EDGE_NUDGE_RAD inside
    when that is safe too (least_rotation's nudge). The nearer side's first find wins (by
    sample, then by offset; the + side on a tie), as walking both sides sample by sample.
    The answer passes _first_clear_kernel's test. Not found here: a safe arc that lies wholly
    between two samples inside one cone's own boundary pair (a tangency)."""
    m = idx.shape[0]
    axis = np.empty(3 * m)
    vo = np.empty(3 * m)
    cos_limit = np.empty(m)
    for j in range(m):
        i = idx[j]
        pn, r = table[i, P_NORM], table[i, SAFETY_RADIUS]
        if pn <= r:
            return 0
        cos_limit[j] = cone_cos_limit(pn, r)
        pd = pn if pn > _TINY else 1.0
        for c in range(3):
            axis[3 * j + c] = -pv[i, 0, c] / pd
            vo[3 * j + c] = pv[i, 1, c]
    start = np.empty(m, dtype=np.bool_)
    clear = True
    vx, vy = math.cos(t0) * rho, math.sin(t0) * rho
    for j in range(m):
        start[j] = _blocks(axis, cos_limit, vo, vx, vy, vd, j)
        clear = clear and not start[j]
    best_t = t0
    if not clear:
        # both sides sample by sample (the + side first at a sample), each only at the samples
        # where a test may change, until the first find and the other side's same sample
        margin = _margin(rho, vd, vo)
        model = np.empty((2, m, 4))
        nxt = np.empty((2, m), dtype=np.int64)
        prev = np.empty((2, m), dtype=np.bool_)
        cur = np.empty(m, dtype=np.bool_)
        edges = np.empty(m + 2)
        upcoming = np.empty(2, dtype=np.int64)
        for s in range(2):
            side = 1.0 if s == 0 else -1.0
            upcoming[s] = YAW_SAMPLES + 1
            for j in range(m):
                prev[s, j] = start[j]
                _evaluate(axis, cos_limit, vo, model[s], vx, vy, vd, j, 0.0)
                nxt[s, j] = _next_sample(
                    axis, cos_limit, model[s], j, side, rho, margin, 0, YAW_SAMPLES
                )  # fmt: skip
                upcoming[s] = min(upcoming[s], nxt[s, j])
        found_k, best_off, best_s = YAW_SAMPLES + 1, math.inf, 0
        while True:
            s = 0 if upcoming[0] <= upcoming[1] else 1
            k = upcoming[s]
            if k > YAW_SAMPLES or k > found_k:
                break
            side = 1.0 if s == 0 else -1.0
            off = _visit(
                axis, cos_limit, vo, rho, vd, t0, side, k, prev[s], cur, edges, model[s],
                nxt[s], margin,
            )  # fmt: skip
            if off < math.inf:
                if off < best_off:
                    found_k, best_off, best_s = k, off, s
                upcoming[s] = YAW_SAMPLES + 1  # (this side is done)
                continue
            upcoming[s] = YAW_SAMPLES + 1
            for j in range(m):
                upcoming[s] = min(upcoming[s], nxt[s, j])
        if best_off == math.inf:
            return -1
        best_t = t0 + (1.0 if best_s == 0 else -1.0) * best_off
    one = np.empty((1, 3))
    one[0, 0], one[0, 1], one[0, 2] = math.cos(best_t) * rho, math.sin(best_t) * rho, vd
    out[0], out[1], out[2] = one[0, 0], one[0, 1], one[0, 2]
    blocked = np.empty(m, dtype=np.bool_)
    if _first_clear_kernel(pv, table, idx, -1, one, False, blocked) != 0:
        return -1  # (cannot happen: the same test)
    return 1


def least_rotation_rows(
    pv: FloatArray, table: FloatArray, rows: NDArray[np.int64], pr: general.Problem
) -> FloatArray | None:
    """:func:`least_rotation` of ``pr`` (paper mode, the obstacles ``rows`` of an assessment:
    ``pv``, ``table``, as the solver's safety test takes them), in one compiled call; the numpy
    reference :func:`least_rotation` is the same up to an arc narrower than its samples at a
    cone's tangency (None here: the caller escapes)."""
    vd = _check(pr)
    speed = float(pr.speeds_m_s[0])
    if vd * vd > speed * speed:
        return None
    rho = math.sqrt(speed * speed - vd * vd)
    out = np.empty(3)
    got = _least_rotation_kernel(pv, table, rows, rho, vd, _heading(pr), out)
    if got == 1:
        return out
    # (nothing safe on the walk: the numpy reference would walk the whole circle again, ~ms,
    # to find at most an arc narrower than the samples inside one cone's boundary pair, a
    # tangency; the caller's escape maximises the clearance instead)
    return None
