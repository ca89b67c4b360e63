"""The general solver's inner loops, compiled (:mod:`companion.jit`).

:func:`companion.protection.general.search`, ``refine`` and ``escape`` evaluate hundreds to a few
thousand candidate velocities against every obstacle in reach; in numpy that was some forty
array operations per call and the interpreter's per-call cost, not the arithmetic, dominated.
Here each search is one kernel call. The formulas are those of :func:`general.safe_mask`,
:func:`general.cost_of` and :func:`general.clearance` (the numpy reference, tested equal).

Packed inputs (built once per problem by ``general._pack`` and ``general._Curves``), NED, m and
m/s:

* ``obs`` (m, 8), one row per obstacle: v_o (3), the cone axis a = -p/|p| (3), a . v_o, and
  cos(alpha - tol) with alpha = asin(R/|p|), the cone's half angle (eq. (1)'s tangent cone).
* ``lim`` (11,): vd_min, vd_max, speed_min, speed_max, 1.0 for the angle cost (paper mode) else
  0.0 (speed mode, |v - v_robot|), the unit direction kept (3), v_robot (3).
* curves, one row per branch (:func:`_curves_kernel`): ``u`` (n, 3, 3) with
  u(psi) = u[0] + cos psi u[1] + sin psi u[2], ``q`` (n, 3) likewise for v_o . u, ``k0`` (n,)
  = s^2 - |v_o|^2, ``cvo`` (n, 3) the curve's v_o, ``sign`` (n,) the root of eq. (1) taken.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from companion.jit import kernel
from companion.protection.cone import _cone_frame_kernel, _escape_tangent_kernel

F64 = NDArray[np.float64]
_TINY = 1e-12
_LIMIT_TOL = 1e-9  # the vertical and speed limits' tolerance (general.safe_mask's)
ANGLE_TOL_RAD = 1e-9  # the cone test's angle tolerance (general.ANGLE_TOL_RAD)


@kernel(
    "boolean(float64[:, :], float64[:, :], float64[:], float64[:], float64[:], int64[:], "
    "float64[:, :, :])"
)
def _frames_kernel(
    p: F64, vo: F64, r: F64, v_robot: F64, d: F64, rows: NDArray[np.int64], out: F64
) -> bool:
    """The cone frames of the obstacles ``rows`` (rows of ``p``, ``vo``, ``r``), each written
    into ``out[i]`` (3, 3): cos(alpha) a, sin(alpha) e1, sin(alpha) e2 of
    cone._cone_frame_kernel for p_i, w = v_o,i - v_robot and the direction ``d`` (rows need
    |p| > R). The arithmetic of general._frames's Python loop over that kernel, which it
    replaces, bit for bit. False (nothing written) unless the shapes fit (3 columns, 3
    values, rows within every array)."""
    m = p.shape[0]
    if (
        p.shape[1] != 3 or vo.shape[0] != m or vo.shape[1] != 3 or r.shape[0] != m
        or v_robot.shape[0] != 3 or d.shape[0] != 3 or out.shape[1] != 3 or out.shape[2] != 3
    ):  # fmt: skip
        return False
    for j in range(rows.shape[0]):
        if not 0 <= rows[j] < m or rows[j] >= out.shape[0]:
            return False
    dd = (d[0], d[1], d[2])
    for j in range(rows.shape[0]):
        i = rows[j]
        w = (vo[i, 0] - v_robot[0], vo[i, 1] - v_robot[1], vo[i, 2] - v_robot[2])
        a, e1, e2, ca, sa = _cone_frame_kernel((p[i, 0], p[i, 1], p[i, 2]), w, dd, r[i])
        out[i, 0, 0], out[i, 0, 1], out[i, 0, 2] = ca * a[0], ca * a[1], ca * a[2]
        out[i, 1, 0], out[i, 1, 1], out[i, 1, 2] = sa * e1[0], sa * e1[1], sa * e1[2]
        out[i, 2, 0], out[i, 2, 1], out[i, 2, 2] = sa * e2[0], sa * e2[1], sa * e2[2]
    return True


@kernel("boolean(float64[:, :], float64[:, :], float64[:], float64[:, :])")
def _pack_kernel(p: F64, vo: F64, r: F64, obs: F64) -> bool:
    """Fill ``obs`` (m, 8) from the obstacles' relative positions ``p``, velocities ``vo`` and
    safety radii ``r`` (the layout above); True when the robot is inside a safety sphere
    (|p| <= R: nothing is safe)."""
    inside = False
    for i in range(p.shape[0]):
        pn = math.sqrt(p[i, 0] * p[i, 0] + p[i, 1] * p[i, 1] + p[i, 2] * p[i, 2])
        inside = inside or pn <= r[i]
        pd = pn if pn > _TINY else 1.0
        ax, ay, az = -p[i, 0] / pd, -p[i, 1] / pd, -p[i, 2] / pd
        obs[i, 0], obs[i, 1], obs[i, 2] = vo[i, 0], vo[i, 1], vo[i, 2]
        obs[i, 3], obs[i, 4], obs[i, 5] = ax, ay, az
        obs[i, 6] = ax * vo[i, 0] + ay * vo[i, 1] + az * vo[i, 2]
        sin_alpha = min(max(r[i] / pd, 0.0), 1.0)
        obs[i, 7] = math.cos(max(math.asin(sin_alpha) - ANGLE_TOL_RAD, 0.0))
    return inside


@kernel(
    "Tuple((float64[:, :, :], float64[:, :], float64[:], float64[:, :], float64[:]))"
    "(float64[:, :, :], float64[:, :], float64[:], float64, float64)"
)
def _curves_kernel(
    frames: F64, vo: F64, speeds: F64, vd_min: float, vd_max: float
) -> tuple[F64, F64, F64, F64, F64]:
    """The boundary curves' rows (u, q, k0, cvo, sign; the layout above) from each obstacle's
    cone frame ``frames`` (m, 3, 3): cos(alpha) a, sin(alpha) e1, sin(alpha) e2.

    Rows: each cone at each positive speed (speed-major), then each finite vertical limit
    below each positive speed (an altitude circle: v_o = (0, 0, v_d), u = -(cos t, sin t, 0),
    q = 0, k0 = rho^2), all with the + root of eq. (1); then again, with the - root, the rows
    where it can be non-negative (k0 <= 0: an obstacle as fast as the robot or faster).
    """
    m = frames.shape[0]
    n_cone_speeds = 0
    n_circles = 0
    for s in speeds:
        if s > 0.0:
            n_cone_speeds += 1
            for vd in (vd_min, vd_max):
                if math.isfinite(vd) and abs(vd) < s:
                    n_circles += 1
    base = m * n_cone_speeds + n_circles
    bu = np.zeros((base, 3, 3))
    bq = np.zeros((base, 3))
    bk0 = np.empty(base)
    bvo = np.zeros((base, 3))
    row = 0
    for s in speeds:
        if s <= 0.0:
            continue
        for i in range(m):
            for j in range(3):
                bvo[row, j] = vo[i, j]
                for c in range(3):
                    bu[row, j, c] = frames[i, j, c]
                bq[row, j] = (
                    frames[i, j, 0] * vo[i, 0]
                    + frames[i, j, 1] * vo[i, 1]
                    + (frames[i, j, 2] * vo[i, 2])
                )
            bk0[row] = s * s - (vo[i, 0] * vo[i, 0] + vo[i, 1] * vo[i, 1] + vo[i, 2] * vo[i, 2])
            row += 1
    for s in speeds:
        if s <= 0.0:
            continue
        for vd in (vd_min, vd_max):
            if math.isfinite(vd) and abs(vd) < s:
                rho = math.sqrt(max(s * s - vd * vd, 0.0))
                bu[row, 1, 0] = -1.0
                bu[row, 2, 1] = -1.0
                bvo[row, 2] = vd
                bk0[row] = rho * rho
                row += 1
    n = base
    for r in range(base):
        if bk0[r] <= 0.0:
            n += 1
    u = np.empty((n, 3, 3))
    q = np.empty((n, 3))
    k0 = np.empty(n)
    cvo = np.empty((n, 3))
    sign = np.empty(n)
    row = 0
    for folded in (False, True):
        for r in range(base):
            if folded and not bk0[r] <= 0.0:
                continue
            for j in range(3):
                q[row, j] = bq[r, j]
                cvo[row, j] = bvo[r, j]
                for c in range(3):
                    u[row, j, c] = bu[r, j, c]
            k0[row] = bk0[r]
            sign[row] = -1.0 if folded else 1.0
            row += 1
    return u, q, k0, cvo, sign


@kernel("float64(float64, float64, float64, float64[:, :], float64[:])")
def _point_cost_kernel(x: float, y: float, z: float, obs: F64, lim: F64) -> float:
    """The cost of flying v = (x, y, z) (lower is better), inf when v is not safe.

    Safe: the vertical speed and the speed within their limits and, for every obstacle, the
    relative velocity w = v_o - v outside its cone: a . w <= cos(alpha - tol) |w| (or w ~ 0).
    NaN fails every comparison, so a NaN point is unsafe. Cost: 1 - cos(rotation) in paper mode,
    |v - v_robot| in speed mode.
    """
    if not (z >= lim[0] - _LIMIT_TOL and z <= lim[1] + _LIMIT_TOL):
        return math.inf
    spd = math.sqrt(x * x + y * y + z * z)
    if not (spd >= lim[2] - _LIMIT_TOL and spd <= lim[3] + _LIMIT_TOL):
        return math.inf
    for i in range(obs.shape[0]):
        wx, wy, wz = obs[i, 0] - x, obs[i, 1] - y, obs[i, 2] - z
        wn = math.sqrt(wx * wx + wy * wy + wz * wz)
        along = obs[i, 6] - (x * obs[i, 3] + y * obs[i, 4] + z * obs[i, 5])
        if not (wn <= _TINY or along <= obs[i, 7] * wn):
            return math.inf
    if lim[4] != 0.0:
        n = spd if spd > _TINY else 1.0
        along_d: float = x * lim[5] + y * lim[6] + z * lim[7]
        return 1.0 - along_d / n
    dx, dy, dz = x - lim[8], y - lim[9], z - lim[10]
    return math.sqrt(dx * dx + dy * dy + dz * dz)


@kernel(
    "UniTuple(float64, 3)(float64[:, :, :], float64[:, :], float64[:], float64[:, :], "
    "float64[:], int64, float64)"
)
def _curve_point_kernel(
    u: F64, q: F64, k0: F64, cvo: F64, sign: F64, row: int, psi: float
) -> tuple[float, float, float]:
    """The point of branch ``row`` at parameter ``psi``: v = v_o - S u(psi) with S the branch's
    root of eq. (1), S = q + sign sqrt(k0 + q^2) (eqs. (2)-(3)); NaN where that root is not real
    and non-negative."""
    c, s = math.cos(psi), math.sin(psi)
    qq = q[row, 0] + c * q[row, 1] + s * q[row, 2]
    disc = k0[row] + qq * qq
    big_s = qq + sign[row] * math.sqrt(max(disc, 0.0))
    if big_s < 0.0 or disc < 0.0:
        return math.nan, math.nan, math.nan
    ux = u[row, 0, 0] + c * u[row, 1, 0] + s * u[row, 2, 0]
    uy = u[row, 0, 1] + c * u[row, 1, 1] + s * u[row, 2, 1]
    uz = u[row, 0, 2] + c * u[row, 1, 2] + s * u[row, 2, 2]
    return cvo[row, 0] - big_s * ux, cvo[row, 1] - big_s * uy, cvo[row, 2] - big_s * uz


@kernel(
    "float64(float64[:, :, :], float64[:, :], float64[:], float64[:, :], float64[:], int64, "
    "float64, float64, float64[:], float64, float64[:], int64, float64[:, :], float64[:])"
)
def _zoom_row_kernel(
    u: F64,
    q: F64,
    k0: F64,
    cvo: F64,
    sign: F64,
    row: int,
    t: float,
    c: float,
    v: F64,
    step: float,
    offsets: F64,
    levels: int,
    obs: F64,
    lim: F64,
) -> float:
    """Refine branch ``row``'s best parameter ``t`` (cost ``c``, point ``v``, updated in place)
    by ``levels`` rounds of samples at ``t + step * offsets``, the window shrinking each round
    to the spacing of the last; returns the cost."""
    n = offsets.shape[0]
    for _ in range(levels):
        best_c, best_t = math.inf, t
        bx = by = bz = math.nan
        first = True
        for j in range(n):
            tj = t + step * offsets[j]
            x, y, z = _curve_point_kernel(u, q, k0, cvo, sign, row, tj)
            cj = _point_cost_kernel(x, y, z, obs, lim)
            if first or cj < best_c:  # the first least sample, as numpy's argmin
                best_c, best_t, bx, by, bz = cj, tj, x, y, z
                first = False
        if best_c < c:
            t, c = best_t, best_c
            v[0], v[1], v[2] = bx, by, bz
        step = 2.0 * step / (n - 1)
    return c


@kernel(
    "boolean(float64[:, :], float64[:, :, :], float64[:, :], float64[:], float64[:, :], "
    "float64[:], float64[:, :], float64[:], float64[:], float64[:], int64, float64[:])"
)
def _search_kernel(
    pts: F64,
    u: F64,
    q: F64,
    k0: F64,
    cvo: F64,
    sign: F64,
    obs: F64,
    lim: F64,
    params0: F64,
    offsets: F64,
    levels: int,
    out: F64,
) -> bool:
    """The lowest-cost safe velocity on the sampled boundary into ``out``; False when none.

    The special points ``pts`` and every branch sampled at ``params0`` (evenly spaced), then each
    branch zoomed (``levels`` rounds over ``offsets``) around its best sample and its best one
    at least 3 samples away, unless the triangle inequality shows the zoom cannot beat the best
    cost so far (the arc to the neighbours, taken as twice the longer chord; a neighbour that
    is no point keeps the start).
    """
    best_c = math.inf
    found = False
    for i in range(pts.shape[0]):
        ci = _point_cost_kernel(pts[i, 0], pts[i, 1], pts[i, 2], obs, lim)
        if ci < best_c:
            best_c = ci
            out[0], out[1], out[2] = pts[i, 0], pts[i, 1], pts[i, 2]
            found = True
    n_rows, n = u.shape[0], params0.shape[0]
    if n_rows == 0:
        return found
    c0 = np.empty((n_rows, n))
    v0 = np.empty((n_rows, n, 3))
    c_min = math.inf
    for r in range(n_rows):
        for j in range(n):
            x, y, z = _curve_point_kernel(u, q, k0, cvo, sign, r, params0[j])
            v0[r, j, 0], v0[r, j, 1], v0[r, j, 2] = x, y, z
            c0[r, j] = _point_cost_kernel(x, y, z, obs, lim)
            c_min = min(c_min, c0[r, j])
    starts = np.zeros((n_rows, 2), dtype=np.int64)
    any_live = False
    for r in range(n_rows):
        k1 = 0
        for j in range(1, n):
            if c0[r, j] < c0[r, k1]:
                k1 = j
        k2, c2 = 0, math.inf
        first = True
        for j in range(n):
            gap = abs(j - k1)
            gap = min(gap, n - gap)
            cj = c0[r, j] if gap >= 3 else math.inf
            if first or cj < c2:
                k2, c2 = j, cj
                first = False
        starts[r, 0], starts[r, 1] = k1, k2
        any_live = any_live or c0[r, k1] < math.inf or c0[r, k2] < math.inf
    if not any_live:
        return found
    bound_c = min(best_c, c_min)
    best_ang = math.acos(min(max(1.0 - bound_c, -1.0), 1.0))
    step0 = params0[1] - params0[0] if n > 1 else 2.0 * math.pi
    zc = math.inf
    zv = np.empty(3)
    v = np.empty(3)
    for r in range(n_rows):
        for si in range(2):
            k = starts[r, si]
            c_here = c0[r, k]
            if not c_here < math.inf:
                continue
            # _may_improve: the zoom stays between the grid neighbours
            chord = 0.0
            for off in (-1, 1):
                kk = (k + off) % n
                dx = v0[r, k, 0] - v0[r, kk, 0]
                dy = v0[r, k, 1] - v0[r, kk, 1]
                dz = v0[r, k, 2] - v0[r, kk, 2]
                g = math.sqrt(dx * dx + dy * dy + dz * dz)
                chord = max(chord, g if math.isfinite(g) else math.inf)
            reach = 2.0 * chord
            if lim[4] != 0.0:
                hx, hy, hz = v0[r, k, 0], v0[r, k, 1], v0[r, k, 2]
                speed = math.sqrt(hx * hx + hy * hy + hz * hz)
                ang = math.acos(min(max(1.0 - c_here, -1.0), 1.0))
                arc = 2.0 * math.asin(min(reach / max(2.0 * speed, _TINY), 1.0))
                if not ang - arc <= best_ang + 1e-12:
                    continue
            elif not c_here - reach <= bound_c + 1e-12:
                continue
            v[0], v[1], v[2] = v0[r, k, 0], v0[r, k, 1], v0[r, k, 2]
            c = _zoom_row_kernel(
                u, q, k0, cvo, sign, r, params0[k], c_here, v, step0, offsets, levels, obs, lim
            )
            if c < zc:
                zc = c
                zv[0], zv[1], zv[2] = v[0], v[1], v[2]
    if zc < best_c:
        out[0], out[1], out[2] = zv[0], zv[1], zv[2]
        found = True
    return found


@kernel(
    "boolean(float64[:, :], float64[:, :, :], float64[:, :], float64[:], float64[:, :], "
    "float64[:], float64[:, :], float64[:], float64[:], float64, float64, float64[:], int64, "
    "float64[:])"
)
def _refine_kernel(
    pts: F64,
    u: F64,
    q: F64,
    k0: F64,
    cvo: F64,
    sign: F64,
    obs: F64,
    lim: F64,
    psi: F64,
    window: float,
    wide: float,
    offsets: F64,
    levels: int,
    out: F64,
) -> bool:
    """:func:`_search_kernel` restricted to windows ``psi +- window`` (one per branch), into
    ``out``; False when nothing safe is found or the best sample of all branches sits on its
    window's edge even with the window widened to ``wide`` (the optimum may lie beyond)."""
    n_rows, n = u.shape[0], offsets.shape[0]
    t = np.empty(n_rows)
    c = np.full(n_rows, math.inf)
    v = np.full((n_rows, 3), math.nan)
    for attempt in range(2):
        w = window if attempt == 0 else wide
        kk, edge = -1, False
        for r in range(n_rows):
            first, edge_r = True, False
            for j in range(n):
                tj = psi[r] + w * offsets[j]
                x, y, z = _curve_point_kernel(u, q, k0, cvo, sign, r, tj)
                cj = _point_cost_kernel(x, y, z, obs, lim)
                if first or cj < c[r]:
                    c[r], t[r] = cj, tj
                    v[r, 0], v[r, 1], v[r, 2] = x, y, z
                    edge_r = j == 0 or j == n - 1
                    first = False
            if kk < 0 or c[r] < c[kk]:
                kk, edge = r, edge_r
        if n_rows == 0 or not edge:
            break
        if attempt == 1:
            return False
    best_c = math.inf
    found = False
    for i in range(pts.shape[0]):
        ci = _point_cost_kernel(pts[i, 0], pts[i, 1], pts[i, 2], obs, lim)
        if ci < best_c:
            best_c = ci
            out[0], out[1], out[2] = pts[i, 0], pts[i, 1], pts[i, 2]
            found = True
    if n_rows == 0:
        return found
    any_finite = False
    for r in range(n_rows):
        any_finite = any_finite or c[r] < math.inf
    if not any_finite:
        return found
    step = 2.0 * w / (n - 1)
    zc = math.inf
    zv = np.empty(3)
    vr = np.empty(3)
    for r in range(n_rows):
        vr[0], vr[1], vr[2] = v[r, 0], v[r, 1], v[r, 2]
        cr = _zoom_row_kernel(
            u, q, k0, cvo, sign, r, t[r], c[r], vr, step, offsets, levels, obs, lim
        )
        if cr < zc or r == 0:
            zc = cr
            zv[0], zv[1], zv[2] = vr[0], vr[1], vr[2]
    if zc < best_c:
        out[0], out[1], out[2] = zv[0], zv[1], zv[2]
        found = True
    return found


# The escape's scores: a candidate's score is only compared with the best so far (the first of
# each list is taken whatever its score), so its smallest clearance stops being computed once
# it cannot exceed that (the minimum only falls with each obstacle, and rounding is monotonic:
# the comparison comes out as in full). That holds when every value on the way is finite (no
# NaN to make a later minimum jump back up), which these bounds guarantee: with |p|, |R| <=
# 1e7 m and |v_o|, |v| <= 1e4 m/s per component, the closest approach's time is at most
# ~6e23 s (|w|^2 > _TINY) and every product below 1e60. Beyond them (the solver's inputs never
# are: assess's limits are 1e6 m and 1e3 m/s) every score is computed in full.
_PRUNE_POSITION_M = 1e7
_PRUNE_SPEED_M_S = 1e4


@kernel("float64(float64[:, :], float64[:, :], float64[:], int64, float64, float64, float64)")
def _clearance_kernel(p: F64, vo: F64, r: F64, i: int, x: float, y: float, z: float) -> float:
    """Obstacle i's clearance if v = (x, y, z) is flown: its closest approach over all future
    time less its safety radius (one term of :func:`general.clearance`)."""
    wx, wy, wz = vo[i, 0] - x, vo[i, 1] - y, vo[i, 2] - z
    w2 = wx * wx + wy * wy + wz * wz
    t = 0.0
    if w2 > _TINY:
        t = max(-(wx * p[i, 0] + wy * p[i, 1] + wz * p[i, 2]) / w2, 0.0)
    dx, dy, dz = p[i, 0] + wx * t, p[i, 1] + wy * t, p[i, 2] + wz * t
    clear: float = math.sqrt(dx * dx + dy * dy + dz * dz) - r[i]
    return clear


@kernel(
    "void(float64[:, :], float64[:, :], float64[:, :], float64[:], float64, float64, "
    "float64[:, :, :], float64, float64, float64[:])"
)
def _escape_kernel(
    cands: F64,
    p: F64,
    vo: F64,
    r: F64,
    vd_min: float,
    vd_max: float,
    normals: F64,
    speed_lo: float,
    speed_hi: float,
    out: F64,
) -> None:
    """The escape (no safe velocity): the candidate with the largest score, then one round of
    jittered trials per ``normals`` slice around the best (spread 0.05 x max(|best|, 1), halved
    each round), each trial scaled onto the speed range [speed_lo, speed_hi]; into ``out``.

    Score: the smallest clearance over the obstacles (closest approach over all future time
    minus the safety radius, :func:`general.clearance`) less 1e6 per m/s outside the vertical
    limits. ``cands`` must hold at least one row. The first candidate, and each round's first
    trial, is taken whatever its score; a later one when its score is higher than the best so
    far (of the candidates; of the round's trials, and the round's best when higher than the
    candidates' best). One loop over the candidates then the rounds' trials, the score
    written once in it (a kernel called per candidate cost more than the scoring).
    """
    lim = _PRUNE_SPEED_M_S
    bounded = True  # every obstacle value finite and within the pruning bounds (see above)
    for i in range(p.shape[0]):
        bounded = bounded and abs(r[i]) <= _PRUNE_POSITION_M
        for c in range(3):
            bounded = bounded and abs(p[i, c]) <= _PRUNE_POSITION_M and abs(vo[i, c]) <= lim
    n_cands, per_round = cands.shape[0], normals.shape[1]
    best_s = -math.inf
    bx = by = bz = 0.0
    tb_s = -math.inf  # the round's best trial
    tx = ty = tz = 0.0
    spread = 0.05
    scale = 1.0
    d = j = 0
    for step in range(n_cands + normals.shape[0] * per_round):
        if step < n_cands:
            x, y, z = cands[step, 0], cands[step, 1], cands[step, 2]
            first = step == 0
            beat = best_s
        else:
            d, j = (step - n_cands) // per_round, (step - n_cands) % per_round
            if j == 0:
                scale = max(math.sqrt(bx * bx + by * by + bz * bz), 1.0)
                tb_s = -math.inf
                tx = ty = tz = 0.0
            x = bx + normals[d, j, 0] * spread * scale
            y = by + normals[d, j, 1] * spread * scale
            z = bz + normals[d, j, 2] * spread * scale
            n = math.sqrt(x * x + y * y + z * z)
            f = min(max(n, speed_lo), speed_hi) / (n if n > _TINY else 1.0)
            x, y, z = x * f, y * f, z * f
            first = j == 0
            beat = tb_s
        # the score; once it cannot exceed ``beat`` (not for a first: taken whatever it is),
        # the rest of the obstacles cannot change the comparison
        viol = max(vd_min - z, 0.0) + max(z - vd_max, 0.0)
        penalty = 1e6 * viol
        prune = (
            bounded and not first and beat > -math.inf and math.isfinite(penalty)
            and abs(x) <= lim and abs(y) <= lim and abs(z) <= lim
        )  # fmt: skip
        clear = math.inf
        for i in range(p.shape[0]):
            clear = min(clear, _clearance_kernel(p, vo, r, i, x, y, z))
            if prune and clear - penalty <= beat:
                break
        s = clear - penalty
        if step < n_cands:
            if first or s > best_s:
                best_s, bx, by, bz = s, x, y, z
            continue
        if first or s > tb_s:
            tb_s, tx, ty, tz = s, x, y, z
        if j == per_round - 1:  # the round's end
            if tb_s > best_s:
                best_s, bx, by, bz = tb_s, tx, ty, tz
            spread *= 0.5
    out[0], out[1], out[2] = bx, by, bz


@kernel("int64(float64[:, :], float64[:], float64[:])")
def _escape_sines_kernel(vo: F64, speeds: F64, out: F64) -> int:
    """The sines of the escape tangents' angles (cone.escape_tangent's gamma = asin(V/|v_o|)),
    for each positive speed V of ``speeds`` in order and each obstacle faster than it
    (|v_o| > V) in obstacle order, into ``out``; returns how many.

    The numpy form's operations: |v_o| = sqrt((x^2 + y^2) + z^2) as np.linalg.norm and
    cone._rownorm sum it, then clip(V / (|v_o| if |v_o| > tiny else 1), 0, 1) (NaN kept). numpy's
    arcsin takes them next (its SIMD rounding is the answer's, see _escape_tangent_kernel).
    None (0) when ``vo`` has not 3 columns or ``out`` is shorter than len(speeds) x rows."""
    n = 0
    if vo.shape[1] != 3 or out.shape[0] < speeds.shape[0] * vo.shape[0]:
        return 0
    for s in speeds:
        if not s > 0.0:
            continue
        for i in range(vo.shape[0]):
            cn = math.sqrt(vo[i, 0] * vo[i, 0] + vo[i, 1] * vo[i, 1] + vo[i, 2] * vo[i, 2])
            if cn > s:
                x = s / (cn if cn > _TINY else 1.0)
                if x < 0.0:
                    x = 0.0
                elif x > 1.0:
                    x = 1.0
                out[n] = x
                n += 1
    return n


@kernel(
    "boolean(float64[:], float64[:], float64[:, :], float64[:, :], float64[:, :], float64[:], "
    "float64[:], float64[:], float64, float64, float64[:, :, :], float64[:])"
)
def _escape_search_kernel(
    start: F64, speeds: F64, dirs: F64, p: F64, vo: F64, r: F64, v_robot: F64, gamma: F64,
    vd_min: float, vd_max: float, normals: F64, out: F64,
) -> bool:  # fmt: skip
    """general.escape's candidates, in its order, scored by :func:`_escape_kernel` (into
    ``out``): the zero velocity when a speed of ``speeds`` (sorted, none negative) is 0; then
    ``start`` (3 values, scaled already) or else, per positive speed V, V x each row of
    ``dirs``; per positive speed, the escape tangents at V (cone.escape_tangent's rows, its
    kernel) of the obstacles faster than V, their angles ``gamma`` in
    :func:`_escape_sines_kernel`'s order. One call instead of a numpy array per part and their
    concatenation; the same rows, bit for bit. False (nothing written) unless the shapes fit:
    rows of ``p``, ``vo``, ``r`` alike, ``v_robot`` and ``out`` 3 values, ``dirs`` 3 columns,
    one angle per tangent, some speed."""
    m = p.shape[0]
    if (
        vo.shape[0] != m
        or r.shape[0] != m
        or p.shape[1] != 3
        or vo.shape[1] != 3
        or dirs.shape[1] != 3
        or speeds.shape[0] == 0
    ):
        return False
    warm = start.shape[0] == 3
    total = 1 if warm else 0
    n_tangents = 0
    for s in speeds:
        if s == 0.0:
            total += 1
        elif s > 0.0:
            total += 0 if warm else dirs.shape[0]
            for i in range(m):
                cn = math.sqrt(vo[i, 0] * vo[i, 0] + vo[i, 1] * vo[i, 1] + vo[i, 2] * vo[i, 2])
                if cn > s:
                    n_tangents += 1
    total += n_tangents
    if v_robot.shape[0] != 3 or out.shape[0] != 3 or gamma.shape[0] != n_tangents or not total:
        return False
    v = np.empty((total, 3))
    row = 0
    for s in speeds:
        if s == 0.0:
            v[0, 0], v[0, 1], v[0, 2] = 0.0, 0.0, 0.0
            row = 1
            break
    if warm:
        v[row, 0], v[row, 1], v[row, 2] = start[0], start[1], start[2]
        row += 1
    g = 0
    for s in speeds:
        if not s > 0.0:
            continue
        if not warm:
            for j in range(dirs.shape[0]):
                v[row, 0], v[row, 1], v[row, 2] = s * dirs[j, 0], s * dirs[j, 1], s * dirs[j, 2]
                row += 1
        nf = 0
        for i in range(m):
            cn = math.sqrt(vo[i, 0] * vo[i, 0] + vo[i, 1] * vo[i, 1] + vo[i, 2] * vo[i, 2])
            if cn > s:
                nf += 1
        if nf:
            pf, vof, vrf = np.empty((nf, 3)), np.empty((nf, 3)), np.empty((nf, 3))
            k = 0
            for i in range(m):
                cn = math.sqrt(vo[i, 0] * vo[i, 0] + vo[i, 1] * vo[i, 1] + vo[i, 2] * vo[i, 2])
                if cn > s:
                    for c in range(3):
                        pf[k, c], vof[k, c], vrf[k, c] = p[i, c], vo[i, c], v_robot[c]
                    k += 1
            sf = np.full(nf, s)
            _escape_tangent_kernel(pf, vrf, vof, sf, gamma[g : g + nf], v[row : row + nf])
            g += nf
            row += nf
    _escape_kernel(v, p, vo, r, vd_min, vd_max, normals, speeds[0], speeds[-1], out)
    return True
