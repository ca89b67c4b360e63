"""The warm start's exact local optimum, compiled (paper mode: the speed is kept).

Scans 1/75 s apart move the least-rotation velocity a little along the same piece of the safe
set's boundary: the last answer sat either on one cone's tangent curve, where the rotation is
stationary along the curve, or where two boundaries meet (two cones, or a cone and an altitude
limit). So the candidates near the last answer (``v_hint``) are:

* on each cone near the hint, the curve's own least-rotation point (Newton on the curve's
  parameter, as cone.min_rotation_fast does from its grid);
* where each such curve crosses another boundary near the hint: another cone's surface or an
  altitude limit (secant steps on the curve's parameter);
* on each altitude limit near the hint, its circle's least-rotation point (closed form).

Every candidate lies on the speed sphere by construction. :func:`candidates` returns them best
first; the caller keeps the first one that passes the exact safety check against every obstacle
in reach, so a wrong or missing candidate can cost optimality (until the periodic global search)
but never safety. The Newton and secant steps run in one kernel (:func:`_candidates_kernel`,
a few microseconds for all candidates), where the sampled refinement (general.refine)
evaluates a thousand velocities against every obstacle.

Curves of obstacles as fast as the robot or faster fold (two roots of eq. (1)); those, and a
robot at rest, are left to general.refine (None).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from companion.jit import kernel
from companion.protection.assess import (
    SAFETY_RADIUS,
    _first_fit_clear_kernel,
    _first_tangent_kernel,
)
from companion.protection.cone import Vec, _cone_frame_kernel, _slope_curvature_kernel

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]

NEAR_CONE_RAD = 0.05  # a cone is near the hint: its relative velocity within this of the surface
MAX_CURVES = 6  # the nearest cones only: crossings grow with the square of their number
NEAR_LIMIT = 0.2  # an altitude limit is near: |v_d - limit| within this share of the speed
WINDOW_RAD = 0.5  # a curve's candidates stay within this of the hint's parameter
_NEWTON_STEPS = 12
_SECANT_STEPS = 40
_STEP_RAD = 0.1  # the largest Newton step
_CONVERGED_RAD = 1e-13
_TINY = 1e-12


# one near cone's row for _candidates_kernel: v_o (3), the axis a (3), e1 (3), e2 (3),
# cos(alpha), sin(alpha) (cone.cone_frame's), cos(alpha) again from alpha itself (the surface
# test's, as computed before the kernel existed: the two differ in rounding)
_ROW = 15


@kernel("float64(float64[:, :], int64, float64, float64, float64, float64)")
def _excess_kernel(cones: F64, k: int, limit: float, x: float, y: float, z: float) -> float:
    """Zero on a boundary, > 0 beyond it: for k >= 0, cone k's a . w - cos(alpha) |w| with
    w = v_o - v (> 0 inside the cone); for k < 0, the altitude limit's v_d - limit."""
    if k < 0:
        return z - limit
    w0, w1, w2 = cones[k, 0] - x, cones[k, 1] - y, cones[k, 2] - z
    along: float = cones[k, 3] * w0 + cones[k, 4] * w1 + cones[k, 5] * w2
    excess: float = along - cones[k, 14] * math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    return excess


@kernel("UniTuple(float64, 3)(float64[:, :], int64, float64[:], float64)")
def _point_kernel(cones: F64, k: int, coef: F64, psi: float) -> tuple[float, float, float]:
    """Cone k's tangent curve at speed s: v(psi) = v_o - S(psi) u(psi) (eqs. (1)-(3)) with
    u(psi) = cos(alpha) a + sin(alpha) (cos psi e1 + sin psi e2), q = v_o . u and
    S = q + sqrt(k0 + q^2); ``coef`` = (k0, cos(alpha) v_o.a, sin(alpha) v_o.e1, sin(alpha)
    v_o.e2, ...) of :func:`_candidates_kernel`."""
    c, sn = math.cos(psi), math.sin(psi)
    ca, sa = cones[k, 12], cones[k, 13]
    u0 = ca * cones[k, 3] + sa * (c * cones[k, 6] + sn * cones[k, 9])
    u1 = ca * cones[k, 4] + sa * (c * cones[k, 7] + sn * cones[k, 10])
    u2 = ca * cones[k, 5] + sa * (c * cones[k, 8] + sn * cones[k, 11])
    q = coef[1] + c * coef[2] + sn * coef[3]
    big_s = q + math.sqrt(coef[0] + q * q)
    return cones[k, 0] - big_s * u0, cones[k, 1] - big_s * u1, cones[k, 2] - big_s * u2


@kernel(
    "int64(float64[:, :], float64[:], UniTuple(float64, 3), float64, UniTuple(float64, 3), "
    "float64[:, :])"
)
def _candidates_kernel(cones: F64, limits: F64, d: Vec, s: float, v_hint: Vec, out: F64) -> int:
    """The local candidates near ``v_hint`` at speed ``s`` into rows of ``out`` (score, v (3)),
    best first; returns how many. ``cones`` (k, 15): the near cones (layout above); ``limits``:
    the near altitude limits; ``d``: the robot's unit direction. Score: v . d (higher is
    better). Found in the order: per cone, its curve's stationary point, then its crossings
    with the later cones and with the limits; then each limit circle's least-rotation point.
    """
    n = 0
    coef = np.empty(7)
    for i in range(cones.shape[0]):
        vo0, vo1, vo2 = cones[i, 0], cones[i, 1], cones[i, 2]
        ca, sa = cones[i, 12], cones[i, 13]
        coef[0] = s * s - (vo0 * vo0 + vo1 * vo1 + vo2 * vo2)
        coef[1] = ca * (vo0 * cones[i, 3] + vo1 * cones[i, 4] + vo2 * cones[i, 5])
        coef[2] = sa * (vo0 * cones[i, 6] + vo1 * cones[i, 7] + vo2 * cones[i, 8])
        coef[3] = sa * (vo0 * cones[i, 9] + vo1 * cones[i, 10] + vo2 * cones[i, 11])
        coef[4] = ca * (d[0] * cones[i, 3] + d[1] * cones[i, 4] + d[2] * cones[i, 5])
        coef[5] = sa * (d[0] * cones[i, 6] + d[1] * cones[i, 7] + d[2] * cones[i, 8])
        coef[6] = sa * (d[0] * cones[i, 9] + d[1] * cones[i, 10] + d[2] * cones[i, 11])
        # the hint's parameter: the tangent nearest w = v_o - v_hint (its angle around the axis)
        w0, w1, w2 = vo0 - v_hint[0], vo1 - v_hint[1], vo2 - v_hint[2]
        psi0 = math.atan2(
            w0 * cones[i, 9] + w1 * cones[i, 10] + w2 * cones[i, 11],
            w0 * cones[i, 6] + w1 * cones[i, 7] + w2 * cones[i, 8],
        )
        # the curve's least-rotation point nearest psi0 (a local maximum of F): Newton
        x = psi0
        ok = False
        for _ in range(_NEWTON_STEPS):
            g, h = _slope_curvature_kernel(coef, x)
            if h >= 0.0:
                break  # not near a maximum: leave it to the other candidates
            step = min(max(-g / h, -_STEP_RAD), _STEP_RAD)
            x += step
            if abs(x - psi0) > WINDOW_RAD:
                break
            if abs(step) < _CONVERGED_RAD:
                ok = True
                break
        else:
            ok = abs(_slope_curvature_kernel(coef, x)[0]) < 1e-9
        if ok:
            px, py, pz = _point_kernel(cones, i, coef, x)
            out[n, 0] = px * d[0] + py * d[1] + pz * d[2]
            out[n, 1], out[n, 2], out[n, 3] = px, py, pz
            n += 1
        # two cones' crossing is one point: found once, on the first one's curve; then the
        # limits. Secant steps on the curve's parameter for the boundary's zero
        for j in range(i + 1, cones.shape[0] + limits.shape[0]):
            k = j if j < cones.shape[0] else -1
            limit = 0.0 if k >= 0 else limits[j - cones.shape[0]]
            x0, x1 = psi0, psi0 + 1e-3
            px, py, pz = _point_kernel(cones, i, coef, x0)
            f0 = _excess_kernel(cones, k, limit, px, py, pz)
            px, py, pz = _point_kernel(cones, i, coef, x1)
            f1 = _excess_kernel(cones, k, limit, px, py, pz)
            hit = False
            for _ in range(_SECANT_STEPS):
                if f1 == 0.0:
                    hit = True
                    break
                den = f1 - f0
                if den == 0.0:
                    break
                x2 = x1 - f1 * (x1 - x0) / den
                if abs(x2 - psi0) > WINDOW_RAD:
                    break
                if abs(x2 - x1) < _CONVERGED_RAD:
                    x1 = x2
                    hit = True
                    break
                px, py, pz = _point_kernel(cones, i, coef, x2)
                x0, f0, x1, f1 = x1, f1, x2, _excess_kernel(cones, k, limit, px, py, pz)
            if hit:
                px, py, pz = _point_kernel(cones, i, coef, x1)
                out[n, 0] = px * d[0] + py * d[1] + pz * d[2]
                out[n, 1], out[n, 2], out[n, 3] = px, py, pz
                n += 1
    for vd in limits:
        # the circle v = (rho cos t, rho sin t, vd): least rotation where (cos t, sin t) is d's
        # horizontal direction
        rho = math.sqrt(s * s - vd * vd)
        h = math.hypot(d[0], d[1])
        if h > _TINY:
            px, py, pz = rho * d[0] / h, rho * d[1] / h, vd
            out[n, 0] = px * d[0] + py * d[1] + pz * d[2]
            out[n, 1], out[n, 2], out[n, 3] = px, py, pz
            n += 1
    # best first, stable (ties keep the order found): an insertion sort, as the few rows are
    # (the scores are finite: every curve here is of a slower obstacle)
    for i in range(1, n):
        j = i
        while j > 0 and out[j, 0] > out[j - 1, 0]:
            for c in range(4):
                out[j, c], out[j - 1, c] = out[j - 1, c], out[j, c]
            j -= 1
    return n


@kernel(
    "int64(float64[:, :], float64[:, :], float64[:], int64[:], UniTuple(float64, 3), float64, "
    "UniTuple(float64, 3), float64[:, :], float64[:])"
)
def _near_cones_kernel(
    p: F64, vo: F64, r: F64, idx: I64, d: Vec, s: float, v_hint: Vec, rows: F64, off: F64
) -> int:
    """The cones near the hint among the obstacles ``idx`` (rows of ``p``, ``vo``, ``r``):
    their rows (the layout above) into ``rows`` and their angles off the surface (rad) into
    ``off``, in the order of ``idx``; returns how many, or -1 when the candidates do not apply
    (the robot inside a safety sphere, or a cone near the hint whose obstacle is as fast as
    the robot or faster: its curve folds; or an index beyond the rows).

    Near: w = v_o - v_hint within NEAR_CONE_RAD of the cone's surface, |angle(a, w) - alpha|
    with the axis a = -p/|p| and alpha = asin(R/|p|).
    """
    n = 0
    for j in range(idx.shape[0]):
        i = idx[j]
        if not 0 <= i < min(p.shape[0], vo.shape[0], r.shape[0]):
            return -1  # (an index beyond the rows: not applied, rather than read beyond them)
        p0, p1, p2 = p[i, 0], p[i, 1], p[i, 2]
        pn = math.sqrt(p0 * p0 + p1 * p1 + p2 * p2)
        if pn <= r[i]:
            return -1  # inside a safety sphere: nothing is safe
        a0, a1, a2 = -p0 / pn, -p1 / pn, -p2 / pn
        sa = r[i] / pn
        alpha = math.asin(1.0 if sa > 1.0 else sa)  # min(r / pn, 1.0)
        w0, w1, w2 = vo[i, 0] - v_hint[0], vo[i, 1] - v_hint[1], vo[i, 2] - v_hint[2]
        wn = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
        if wn <= _TINY:
            continue
        cos_w = (a0 * w0 + a1 * w1 + a2 * w2) / wn
        cos_w = -1.0 if cos_w < -1.0 else cos_w  # min(max(cos_w, -1.0), 1.0) as in Python
        cos_w = 1.0 if cos_w > 1.0 else cos_w
        off_i = abs(math.acos(cos_w) - alpha)
        if off_i > NEAR_CONE_RAD:
            continue
        v0, v1, v2 = vo[i, 0], vo[i, 1], vo[i, 2]
        if s * s - (v0 * v0 + v1 * v1 + v2 * v2) <= 1e-9 * s * s:
            return -1  # as fast as the robot or faster: the curve folds
        fa, e1, e2, ca, sa_ = _cone_frame_kernel((p0, p1, p2), (w0, w1, w2), d, r[i])
        rows[n, 0], rows[n, 1], rows[n, 2] = v0, v1, v2
        rows[n, 3], rows[n, 4], rows[n, 5] = fa
        rows[n, 6], rows[n, 7], rows[n, 8] = e1
        rows[n, 9], rows[n, 10], rows[n, 11] = e2
        rows[n, 12], rows[n, 13], rows[n, 14] = ca, sa_, math.cos(alpha)
        off[n] = off_i
        n += 1
    return n


# the most candidates _candidates_kernel makes: MAX_CURVES curves' stationary points, their
# crossings with each other and with two limits, and the two limit circles' points
_MAX_CANDIDATES = MAX_CURVES + MAX_CURVES * (MAX_CURVES - 1) // 2 + 2 * MAX_CURVES + 2


@kernel(
    "int64(float64[:, :], float64[:, :], float64[:], int64[:], UniTuple(float64, 3), float64, "
    "float64, float64, UniTuple(float64, 3), float64[:, :])"
)
def _candidate_rows_kernel(
    p: F64, vo: F64, r: F64, idx: I64, v_robot: Vec, s: float, vd_min: float, vd_max: float,
    v_hint: Vec, out: F64,
) -> int:  # fmt: skip
    """:func:`candidate_rows_of` in one call: the candidates near ``v_hint`` at speed ``s``
    (|v_robot|) among the obstacles ``idx`` into rows of ``out`` (score, v (3); at least
    ``_MAX_CANDIDATES`` rows of 4), best first; returns how many, -1 when the method does not
    apply (a robot at rest, a hint not finite, :func:`_near_cones_kernel`'s cases), -2 when
    ``out`` is too small.

    The near cones (:func:`_near_cones_kernel`), at most MAX_CURVES of them (the nearest
    surfaces, by their angle off the surface, ties in order), the near altitude limits (finite,
    below the speed, the hint's vertical speed within NEAR_LIMIT of the speed of it), then
    :func:`_candidates_kernel`.
    """
    if out.shape[0] < _MAX_CANDIDATES or out.shape[1] != 4:
        return -2
    hx, hy, hz = v_hint
    if s <= _TINY or not (math.isfinite(hx) and math.isfinite(hy) and math.isfinite(hz)):
        return -1
    d = (v_robot[0] / s, v_robot[1] / s, v_robot[2] / s)
    m = idx.shape[0]
    rows = np.empty((m, _ROW))
    off = np.empty(m)
    k = _near_cones_kernel(p, vo, r, idx, d, s, v_hint, rows, off)
    if k < 0:
        return -1
    if k > MAX_CURVES:
        # many cones at the hint (one object seen as many tracks): the nearest surfaces; a
        # missed one only fails the safety check and the sampled refinement takes over.
        # A stable insertion sort of their order by the angle off the surface.
        order = np.arange(k)
        for i in range(1, k):
            j = i
            while j > 0 and off[order[j]] < off[order[j - 1]]:
                order[j], order[j - 1] = order[j - 1], order[j]
                j -= 1
        rows = rows[order[:MAX_CURVES]]
        k = MAX_CURVES
    limits = np.empty(2)
    nl = 0
    for vd in (vd_min, vd_max):
        if math.isfinite(vd) and abs(vd) < s and abs(hz - vd) <= NEAR_LIMIT * s:
            limits[nl] = vd
            nl += 1
    return _candidates_kernel(rows[:k], limits[:nl], d, s, v_hint, out)


def candidate_rows(
    v_robot: Vec,
    ps: F64 | Sequence[Vec],
    vos: F64 | Sequence[Vec],
    rs: F64 | Sequence[float],
    vd_min: float,
    vd_max: float,
    v_hint: Vec,
) -> F64 | None:
    """Local least-rotation candidates near ``v_hint`` at the robot's speed, best first: rows
    (n, 3) of velocities NED m/s.

    ``ps``, ``vos``, ``rs``: every obstacle in reach (relative position, velocity over ground,
    safety radius; (k, 3), (k, 3), (k,) arrays or sequences). None when this method does not
    apply (a robot at rest, the robot inside a safety sphere, a folding curve near the hint, a
    non-finite hint); the caller refines by sampling instead. The list may be empty.
    """
    s = math.sqrt(v_robot[0] * v_robot[0] + v_robot[1] * v_robot[1] + v_robot[2] * v_robot[2])
    p = np.asarray(ps, dtype=np.float64).reshape(-1, 3)
    idx = np.arange(p.shape[0], dtype=np.int64)
    return candidate_rows_of(
        v_robot, s, p, np.asarray(vos, dtype=np.float64).reshape(-1, 3),
        np.asarray(rs, dtype=np.float64).reshape(-1), idx, vd_min, vd_max, v_hint,
    )  # fmt: skip


def candidate_rows_of(
    v_robot: Vec,
    s: float,
    p: F64,
    vo: F64,
    r: F64,
    idx: I64,
    vd_min: float,
    vd_max: float,
    v_hint: Vec,
) -> F64 | None:
    """:func:`candidate_rows` over the obstacles ``idx`` (rows of ``p``, ``vo``, ``r``: (m, 3),
    (m, 3), (m,) float64, any strides; the solver passes its assessment's arrays as they are,
    no copy of the obstacles in reach), ``s`` the robot's speed (|v_robot|): see
    :func:`_candidate_rows_kernel`."""
    out = np.empty((_MAX_CANDIDATES, 4))
    hint = (float(v_hint[0]), float(v_hint[1]), float(v_hint[2]))
    vr = (float(v_robot[0]), float(v_robot[1]), float(v_robot[2]))
    n = _candidate_rows_kernel(p, vo, r, idx, vr, float(s), vd_min, vd_max, hint, out)
    return None if n < 0 else out[:n, 1:]


@kernel(
    "Tuple((int64, float64, float64, float64))(float64[:, :, :], float64[:, :], int64[:], "
    "UniTuple(float64, 3), float64, float64, float64, UniTuple(float64, 3), float64)"
)
def _warm_answer_kernel(
    pv: F64, table: F64, reach: I64, v_robot: Vec, s: float, vd_min: float, vd_max: float,
    v_hint: Vec, near: float,
) -> tuple[int, float, float, float]:  # fmt: skip
    """The solver's exact warm answer in one call: the first (best) of the candidates near
    ``v_hint`` (:func:`_candidate_rows_kernel` over the obstacles ``reach`` of an assessment's
    ``pv`` (m, 2, 3) and ``table``) that fits the altitude limits, the speed ``s`` and ``near``
    of the hint and keeps every obstacle in reach off its safety cone
    (assess._first_fit_clear_kernel). Returns (1, v) for it, (0, 0, 0, 0) when none passes,
    (-1, 0, 0, 0) when the candidates do not apply."""
    out = np.empty((_MAX_CANDIDATES, 4))
    n = _candidate_rows_kernel(
        pv[:, 0], pv[:, 1], table[:, SAFETY_RADIUS], reach, v_robot, s, vd_min, vd_max, v_hint,
        out,
    )  # fmt: skip
    if n < 0:
        return -1, 0.0, 0.0, 0.0
    blocked = np.empty(reach.shape[0], dtype=np.bool_)
    hx, hy, hz = v_hint
    first = _first_fit_clear_kernel(
        pv, table, reach, out[:n, 1:], vd_min, vd_max, s, hx, hy, hz, near, blocked
    )
    if first < 0:
        return 0, 0.0, 0.0, 0.0
    return 1, out[first, 1], out[first, 2], out[first, 3]


def warm_answer(
    v_robot: Vec,
    s: float,
    pv: F64,
    table: F64,
    reach: I64,
    vd_min: float,
    vd_max: float,
    v_hint: Vec,
    near: float,
) -> tuple[Vec | None, bool]:
    """(answer, applies): the first of :func:`candidate_rows_of` over the obstacles ``reach``
    of an assessment (``pv``, ``table``: :class:`companion.protection.assess.Assessment`'s)
    that passes assess.first_fit_clear's check (altitude limits, speed ``s`` = |v_robot|,
    within ``near`` of the hint, off every cone in reach), None when none does; ``applies``
    is False when the candidates do not apply at all. One kernel call
    (:func:`_warm_answer_kernel`)."""
    hint = (float(v_hint[0]), float(v_hint[1]), float(v_hint[2]))
    got, x, y, z = _warm_answer_kernel(pv, table, reach, v_robot, s, vd_min, vd_max, hint, near)
    return ((x, y, z) if got > 0 else None), got >= 0


@kernel(
    "Tuple((int64, int64, float64, float64, float64))(float64[:, :, :], float64[:, :], "
    "int64[:], int64[:], UniTuple(float64, 3), float64, float64, float64, boolean, "
    "UniTuple(float64, 3), float64)"
)
def _tangent_or_warm_kernel(
    pv: F64, table: F64, hot: I64, reach: I64, v_robot: Vec, s: float, vd_min: float,
    vd_max: float, warm: bool, v_hint: Vec, near: float,
) -> tuple[int, int, float, float, float]:  # fmt: skip
    """The solver's two answers tried before a search, in its order, in one call: the first
    threat of ``hot`` whose own least-rotation tangent clears every other cone in reach
    (assess._first_tangent_kernel): (1, its position in ``hot``, v); else, with ``warm``,
    the exact warm answer near ``v_hint`` (:func:`_warm_answer_kernel`): (2, 0, v), (0, 0, 0,
    0, 0) when none passes, (-1, 0, 0, 0, 0) when its candidates do not apply; without
    ``warm``, (3, 0, 0, 0, 0). ``pv``, ``table``: an assessment's; ``s``: |v_robot|."""
    vx, vy, vz = v_robot
    n, x, y, z = _first_tangent_kernel(pv, table, hot, reach, vx, vy, vz, s, vd_min, vd_max)
    if n >= 0:
        return 1, n, x, y, z
    if not warm:
        return 3, 0, 0.0, 0.0, 0.0
    got, x, y, z = _warm_answer_kernel(pv, table, reach, v_robot, s, vd_min, vd_max, v_hint, near)
    return (2 if got > 0 else got), 0, x, y, z


# tangent_or_warm's kinds of answer (the kernel's first value)
TANGENT = 1  # the tangent of threat hot[n]
WARM = 2  # the exact warm answer
NO_WARM = 0  # no warm answer passed
WARM_NOT_APPLICABLE = -1  # the warm candidates do not apply
NOT_TRIED = 3  # no tangent and no hint


def tangent_or_warm(
    v_robot: Vec,
    s: float,
    pv: F64,
    table: F64,
    hot: I64,
    reach: I64,
    vd_min: float,
    vd_max: float,
    v_hint: Vec | None,
    near: float,
) -> tuple[int, int, Vec]:
    """(kind, n, v): :func:`_tangent_or_warm_kernel`, the warm answer tried when ``v_hint``
    is given: kind TANGENT (1), the tangent of threat ``hot[n]``; WARM (2), the warm answer;
    NO_WARM (0), no warm answer passed; WARM_NOT_APPLICABLE (-1), the warm candidates do not
    apply; NOT_TRIED (3), no tangent and no hint."""
    hint = _NO_HINT if v_hint is None else (float(v_hint[0]), float(v_hint[1]), float(v_hint[2]))
    kind, n, x, y, z = _tangent_or_warm_kernel(
        pv, table, hot, reach, v_robot, s, vd_min, vd_max, v_hint is not None, hint, near
    )
    return kind, n, (x, y, z)


_NO_HINT = (0.0, 0.0, 0.0)


def candidates(
    v_robot: Vec,
    ps: F64 | Sequence[Vec],
    vos: F64 | Sequence[Vec],
    rs: F64 | Sequence[float],
    vd_min: float,
    vd_max: float,
    v_hint: Vec,
) -> list[Vec] | None:
    """:func:`candidate_rows` as a list of velocities (three floats each)."""
    rows = candidate_rows(v_robot, ps, vos, rs, vd_min, vd_max, v_hint)
    return None if rows is None else [(x, y, z) for x, y, z in rows.tolist()]
