"""The vectorised solver: arrays of single-obstacle encounters in, arrays of decisions out.

For benchmarks, Monte Carlo tables and replay. Row i is one encounter: the obstacle at
``p_rel_m[i]`` (obstacle minus robot, NED) moving at ``v_obstacle_m_s[i]`` over ground, the robot at
``v_robot_m_s[i]``, safety radius ``radius_m[i]`` (already the sum of radii and margin). No
altitude limits here; several obstacles and floor/ceiling go through :func:`decide`.

The paper's mode with the least-rotation tangent follows :func:`cone.min_rotation_fast`'s
arithmetic row by row for obstacles slower than the robot (so it equals :func:`decide` to
rounding). Faster obstacles go to :func:`cone.min_rotation_arc_batch` (the tangent curve
unfolded), the few rows it declines to :func:`cone.min_rotation_fold_batch`; rows no fast path
takes go to :func:`cone.min_rotation_zoom`, and rows with no safe velocity to
:func:`cone.escape_tangent`. Work is done in cache-sized chunks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.errors import LocalUsageError
from companion.protection import cone
from companion.protection.config import ProtectionConfig

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
# rows per chunk: fewer chunks cost less Python overhead, but past 16384 the (rows, 16) grids
# leave the cache (throughput halves at 32768 on the 2-core test machine)
CHUNK = 8192
_TINY = 1e-12


def _rownorm(x: FloatArray) -> FloatArray:
    """Euclidean norm over the last axis (of length 3)."""
    return np.asarray(np.sqrt(_dot(x, x)), dtype=np.float64)


@dataclass(frozen=True, slots=True)
class BatchDecisions:
    """Row-wise decisions; the fields mean what :class:`solver.Decision`'s do."""

    threat: BoolArray
    feasible: BoolArray
    v_new_m_s: FloatArray
    accel_m_s2: FloatArray
    rotation_deg: FloatArray
    t_cpa_s: FloatArray
    d_cpa_m: FloatArray
    d_cpa_new_m: FloatArray
    has_contact: BoolArray
    t_contact_s: FloatArray


def _dot(a: FloatArray, b: FloatArray) -> FloatArray:
    """Dot product over the last axis (of length 3): by columns, faster than einsum here."""
    return np.asarray(
        a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2], dtype=np.float64
    )


def _unit(x: FloatArray) -> FloatArray:
    n = _rownorm(x)
    return np.asarray(x / np.where(n > _TINY, n, 1.0)[:, None], dtype=np.float64)


def _away(p: FloatArray, v_r: FloatArray) -> FloatArray:
    """Unit directions away from the obstacle; with p = 0, the robot's own direction (or north)."""
    away = -_unit(p)
    lost = _dot(away, away) < 0.5
    if lost.any():
        keep = _unit(v_r[lost])
        keep[_dot(keep, keep) < 0.5] = (1.0, 0.0, 0.0)
        away[lost] = keep
    return away


def _outside_cone(p: FloatArray, v_o: FloatArray, v: FloatArray, r: FloatArray) -> BoolArray:
    pn = _rownorm(p)
    w = v_o - v
    wn = _rownorm(w)
    cosang = _dot(w, -p) / np.where(wn * pn > _TINY, wn * pn, 1.0)
    alpha = np.arcsin(np.clip(r / np.where(pn > _TINY, pn, 1.0), 0.0, 1.0))
    ang = np.arccos(np.clip(cosang, -1.0, 1.0))
    return np.asarray((pn > r) & ((wn <= _TINY) | (ang >= alpha - 1e-9)), dtype=np.bool_)


def _fold_rows(
    p: FloatArray, v_r: FloatArray, v_o: FloatArray, r: FloatArray, speed: FloatArray
) -> tuple[FloatArray, BoolArray]:
    """Least rotation for obstacles as fast as the robot or faster; (v, ok)."""
    v, ok = cone.min_rotation_arc_batch(p, v_r, v_o, r, speed)
    if not ok.all():
        j = np.flatnonzero(~ok)
        vj, okj = cone.min_rotation_fold_batch(p[j], v_r[j], v_o[j], r[j], speed[j])
        v[j] = vj
        ok[j] = okj
    return v, ok


def least_rotation_at_speed(
    p: FloatArray, v_r: FloatArray, v_o: FloatArray, r: FloatArray, speed: FloatArray
) -> tuple[FloatArray, BoolArray]:
    """Least rotation onto a tangent at the given speeds; (v, feasible). Rows need |p| > R."""
    n = p.shape[0]
    v = np.empty((n, 3))
    ok = np.zeros(n, dtype=np.bool_)
    feas = np.ones(n, dtype=np.bool_)
    is_fold = _dot(v_o, v_o) >= speed * speed * (1.0 - 1e-9)
    for rows, solver in (
        (np.flatnonzero(~is_fold), cone.min_rotation_batch),
        # obstacles as fast or faster: Newton along the unfolded tangent curve, then (rows it
        # cannot take) on both branches of eq. (1) where it is smooth
        (np.flatnonzero(is_fold), _fold_rows),
    ):
        if rows.size == n:  # one kind only (common in practice): no gathered copies
            v, ok = solver(p, v_r, v_o, r, speed)
        elif rows.size:
            vs, oks = solver(p[rows], v_r[rows], v_o[rows], r[rows], speed[rows])
            v[rows] = vs
            ok[rows] = oks
    rest = ~ok
    if rest.any():
        idx = np.flatnonzero(rest)
        can = cone.feasible_at_speed(p[idx], v_o[idx], r[idx], speed[idx])
        vz = np.empty((idx.size, 3))
        if can.any():
            j = idx[can]
            vz_can, found = cone.min_rotation_zoom(p[j], v_r[j], v_o[j], r[j], speed[j])
            vz[can] = vz_can
            can_found = can.copy()
            can_found[can] = found
            can = can_found
        if (~can).any():
            j = idx[~can]
            vz[~can] = cone.escape_tangent(p[j], v_r[j], v_o[j], speed[j])
        v[idx] = vz
        feas[idx] = can
    return v, feas


def assess(
    p: FloatArray, w: FloatArray, r: FloatArray, horizon_s: float
) -> tuple[FloatArray, FloatArray, BoolArray, BoolArray, FloatArray]:
    """Fused :mod:`threat` for rows: (t_cpa, d_cpa, threat, has_contact, t_contact).

    Same formulas as :func:`threat.closest_approach` and :func:`threat.time_to_contact`
    (tested equal), sharing |p|², p·w and |w|².
    """
    p2 = _dot(p, p)
    pw = _dot(p, w)
    w2 = _dot(w, w)
    moving = w2 > 1e-18
    w2s = np.where(moving, w2, 1.0)
    t = np.where(moving, np.maximum(-pw / w2s, 0.0), 0.0)
    d = np.sqrt(np.maximum(p2 + t * (2.0 * pw + w2 * t), 0.0))
    th = np.minimum(t, horizon_s)
    dh2 = p2 + th * (2.0 * pw + w2 * th)
    c = p2 - r * r
    disc = pw * pw - w2 * c
    root = (-pw - np.sqrt(np.maximum(disc, 0.0))) / w2s
    inside = c <= 0.0
    hits = moving & (disc >= 0.0) & (root >= 0.0)
    t_c = np.where(inside, 0.0, np.where(hits, root, 0.0))
    return (
        np.asarray(t, dtype=np.float64),
        np.asarray(d, dtype=np.float64),
        np.asarray(dh2 < r * r, dtype=np.bool_),
        np.asarray(inside | hits, dtype=np.bool_),
        np.asarray(t_c, dtype=np.float64),
    )


def _miss(p: FloatArray, w: FloatArray) -> FloatArray:
    """:func:`assess`'s closest approach only (same arithmetic), for the new velocities."""
    p2 = _dot(p, p)
    pw = _dot(p, w)
    w2 = _dot(w, w)
    moving = w2 > 1e-18
    t = np.where(moving, np.maximum(-pw / np.where(moving, w2, 1.0), 0.0), 0.0)
    return np.asarray(np.sqrt(np.maximum(p2 + t * (2.0 * pw + w2 * t), 0.0)), dtype=np.float64)


def _chunk(
    p: FloatArray,
    v_r: FloatArray,
    v_o: FloatArray,
    r: FloatArray,
    cfg: ProtectionConfig,
    out: BatchDecisions,
    lo: int,
    hi: int,
) -> None:
    """Decide rows lo:hi (p etc. are those rows), writing straight into ``out``'s arrays."""
    w = v_o - v_r
    t_cpa, d_cpa, threat, has_c, t_c = assess(p, w, r, cfg.horizon_s)
    out.threat[lo:hi] = threat
    out.t_cpa_s[lo:hi] = t_cpa
    out.d_cpa_m[lo:hi] = d_cpa
    out.has_contact[lo:hi] = has_c
    out.t_contact_s[lo:hi] = t_c
    v_new = out.v_new_m_s[lo:hi]
    feas = out.feasible[lo:hi]
    accel = out.accel_m_s2[lo:hi]
    rot = out.rotation_deg[lo:hi]
    d_new = out.d_cpa_new_m[lo:hi]
    # rows that are no threat keep their velocity: no command, no rotation, same miss
    v_new[...] = v_r
    feas[...] = True
    accel[...] = 0.0
    rot[...] = 0.0
    d_new[...] = d_cpa
    idx = np.flatnonzero(threat)
    if idx.size:
        pi, vri, voi = p[idx], v_r[idx], v_o[idx]
        vn, fe = _solve_rows(pi, vri, voi, r[idx], cfg)
        v_new[idx] = vn
        feas[idx] = fe
        dv = (vn - vri) / cfg.time_constant_s
        dvn = _rownorm(dv)
        lim = np.minimum(1.0, cfg.accel_max_m_s2 / np.where(dvn > _TINY, dvn, 1.0))
        accel[idx] = dv * lim[:, None]
        a_n = _rownorm(vri)
        b_n = _rownorm(vn)
        ax, ay, az = vri[:, 0], vri[:, 1], vri[:, 2]
        bx, by, bz = vn[:, 0], vn[:, 1], vn[:, 2]
        # |a x b| by components: np.cross costs several times more on (n, 3) rows
        cx = ay * bz - az * by
        cy = az * bx - ax * bz
        cz = ax * by - ay * bx
        cross = np.sqrt(cx * cx + cy * cy + cz * cz)
        rot[idx] = np.where(
            (a_n > _TINY) & (b_n > _TINY), np.degrees(np.arctan2(cross, _dot(vri, vn))), 0.0
        )
        d_new[idx] = _miss(pi, voi - vn)


def _solve_rows(
    p: FloatArray, v_r: FloatArray, v_o: FloatArray, r: FloatArray, cfg: ProtectionConfig
) -> tuple[FloatArray, BoolArray]:
    n = p.shape[0]
    speed = _rownorm(v_r)
    inside = _dot(p, p) <= r * r
    v = v_r.copy()
    feas = np.zeros(n, dtype=np.bool_)
    if cfg.mode == "paper":
        moving = speed > _TINY
        out = moving & ~inside
        if inside.any():  # flee straight away from the obstacle at the same speed
            v[inside] = _away(p[inside], v_r[inside]) * speed[inside, None]
        if not out.any():
            return v, feas
        solve = _plane_rows if cfg.tangent == "plane" else least_rotation_at_speed
        if out.all():  # the common case: no gathered copies
            return solve(p, v_r, v_o, r, speed)
        j = np.flatnonzero(out)
        vj, fj = solve(p[j], v_r[j], v_o[j], r[j], speed[j])
        v[j] = vj
        feas[j] = fj
        return v, feas
    # speed mode: the nearest point of the cone (the plane tangent) if its speed is allowed, else
    # the best of the two limiting spheres (see the module docs of companion.protection.general)
    vmax = np.full(n, cfg.speed_max_m_s)
    if inside.any():
        v[inside] = _away(p[inside], v_r[inside]) * vmax[inside, None]
    j = np.flatnonzero(~inside)
    if j.size == 0:
        return v, feas
    pj, vrj, voj, rj = p[j], v_r[j], v_o[j], r[j]
    w = voj - vrj
    d = _unit(vrj)
    a, e1, _, ca, sa = cone.cone_frames(pj, w, d, rj)
    u = ca[:, None] * a + sa[:, None] * e1
    s = np.maximum(_dot(w, u), 0.0)
    proj = voj - s[:, None] * u
    ps = _rownorm(proj)
    best = proj.copy()
    cost = np.where(
        (ps >= cfg.speed_min_m_s - 1e-9) & (ps <= cfg.speed_max_m_s + 1e-9),
        _rownorm(proj - vrj),
        np.inf,
    )
    need = ~np.isfinite(cost)
    if need.any():
        k = np.flatnonzero(need)
        for lim in sorted({cfg.speed_min_m_s, cfg.speed_max_m_s}):
            sp = np.full(k.size, lim)
            if lim <= 0.0:
                cand = np.zeros((k.size, 3))
                ok = _outside_cone(pj[k], voj[k], cand, rj[k])
            else:
                radial = d[k] * lim
                rad_ok = _outside_cone(pj[k], voj[k], radial, rj[k])
                cand, ok = least_rotation_at_speed(pj[k], vrj[k], voj[k], rj[k], sp)
                cand = np.where(rad_ok[:, None], radial, cand)
                ok = ok | rad_ok
            c = np.where(ok, _rownorm(cand - vrj[k]), np.inf)
            better = c < cost[k]
            best[k[better]] = cand[better]
            cost[k[better]] = c[better]
    found = np.isfinite(cost)
    if (~found).any():
        m = np.flatnonzero(~found)
        best[m] = cone.escape_tangent(pj[m], vrj[m], voj[m], vmax[j[m]])
    v[j] = best
    feas[j] = found
    return v, feas


def _plane_rows(
    p: FloatArray, v_r: FloatArray, v_o: FloatArray, r: FloatArray, speed: FloatArray
) -> tuple[FloatArray, BoolArray]:
    """The literal paper per row: plane tangent, eq. (2) (corrected), eq. (3); no root: no turn."""
    w = v_o - v_r
    a, e1, _, ca, sa = cone.cone_frames(p, w, _unit(v_r), r)
    u = ca[:, None] * a + sa[:, None] * e1
    q = _dot(v_o, u)
    disc = speed * speed - (_dot(v_o, v_o) - q * q)
    vd = q + np.sqrt(np.maximum(disc, 0.0))
    ok = (disc >= 0.0) & (vd >= 0.0)
    v = np.where(ok[:, None], v_o - vd[:, None] * u, v_r)
    return np.asarray(v, dtype=np.float64), np.asarray(ok, dtype=np.bool_)


def solve_batch(
    p_rel_m: FloatArray,
    v_robot_m_s: FloatArray,
    v_obstacle_m_s: FloatArray,
    radius_m: FloatArray | float,
    config: ProtectionConfig | None = None,
) -> BatchDecisions:
    """Decide every row; inputs are (n, 3) arrays (radius (n,) or a scalar), all finite."""
    cfg = config if config is not None else ProtectionConfig()
    if cfg.escapes != "3d":
        # the batch form is the fast path's 3D arithmetic: a horizontal answer it cannot give
        raise LocalUsageError(
            f"solve_batch: escapes = {cfg.escapes!r} is not supported (3D only); use decide"
        )
    p = np.ascontiguousarray(p_rel_m, dtype=np.float64).reshape(-1, 3)
    v_r = np.ascontiguousarray(v_robot_m_s, dtype=np.float64).reshape(-1, 3)
    v_o = np.ascontiguousarray(v_obstacle_m_s, dtype=np.float64).reshape(-1, 3)
    n = p.shape[0]
    r = np.asarray(radius_m, dtype=np.float64)
    if r.shape != (n,):  # a scalar (or other broadcastable shape); rows are only read
        r = np.broadcast_to(r, (n,)).copy()
    out = BatchDecisions(
        threat=np.empty(n, dtype=np.bool_),
        feasible=np.empty(n, dtype=np.bool_),
        v_new_m_s=np.empty((n, 3)),
        accel_m_s2=np.empty((n, 3)),
        rotation_deg=np.empty(n),
        t_cpa_s=np.empty(n),
        d_cpa_m=np.empty(n),
        d_cpa_new_m=np.empty(n),
        has_contact=np.empty(n, dtype=np.bool_),
        t_contact_s=np.empty(n),
    )
    for i in range(0, n, CHUNK):
        j = min(i + CHUNK, n)
        _chunk(p[i:j], v_r[i:j], v_o[i:j], r[i:j], cfg, out, i, j)
    return out


__all__ = ["BatchDecisions", "least_rotation_at_speed", "solve_batch"]
