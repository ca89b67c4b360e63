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
from companion.protection.cone import Vec, cone_frame

F64 = NDArray[np.float64]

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


@kernel("UniTuple(float64, 2)(float64[:], float64)")
def _slope_curvature_kernel(coef: F64, psi: float) -> tuple[float, float]:
    """(F', F'') at psi, F(psi) = v(psi) . d the cosine of the rotation times s:
    F = v_o . d - S m with m = u . d (cone.min_rotation_fast's terms); ``coef`` = (k0, cA, sB1,
    sB2, cD0, sD1, sD2)."""
    c, sn = math.cos(psi), math.sin(psi)
    k0, cA, sB1, sB2, cD0, sD1, sD2 = coef[0], coef[1], coef[2], coef[3], coef[4], coef[5], coef[6]
    q = cA + c * sB1 + sn * sB2
    m = cD0 + c * sD1 + sn * sD2
    r = math.sqrt(k0 + q * q)
    dq = -sn * sB1 + c * sB2
    dm = -sn * sD1 + c * sD2
    s1 = dq * (1.0 + q / r)
    s2 = (cA - q) * (1.0 + q / r) + dq * dq * k0 / (r * r * r)
    return -(s1 * m + (q + r) * dm), -(s2 * m + 2.0 * s1 * dm + (q + r) * (cD0 - m))


@kernel("int64(float64[:, :], float64[:], float64[:], float64, float64[:], float64[:, :])")
def _candidates_kernel(cones: F64, limits: F64, d: F64, s: float, v_hint: F64, out: F64) -> int:
    """The local candidates near ``v_hint`` at speed ``s`` into rows of ``out`` (score, v (3)),
    unsorted; returns how many. ``cones`` (k, 15): the near cones (layout above); ``limits``:
    the near altitude limits; ``d``: the robot's unit direction. Score: v . d (higher is
    better). In the order: per cone, its curve's stationary point, then its crossings with the
    later cones and with the limits; then each limit circle's least-rotation point.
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
    return n


def candidates(
    v_robot: Vec,
    ps: Sequence[Vec],
    vos: Sequence[Vec],
    rs: Sequence[float],
    vd_min: float,
    vd_max: float,
    v_hint: Vec,
) -> list[Vec] | None:
    """Local least-rotation candidates near ``v_hint`` at the robot's speed, best first.

    ``ps``, ``vos``, ``rs``: every obstacle in reach (relative position, velocity over ground,
    safety radius). None when this method does not apply (a robot at rest, the robot inside a
    safety sphere, a folding curve near the hint, a non-finite hint); the caller refines by
    sampling instead. The list may be empty.
    """
    s = math.sqrt(v_robot[0] * v_robot[0] + v_robot[1] * v_robot[1] + v_robot[2] * v_robot[2])
    if s <= _TINY or not all(math.isfinite(x) for x in v_hint):
        return None
    d = (v_robot[0] / s, v_robot[1] / s, v_robot[2] / s)
    found: list[tuple[float, list[float]]] = []  # (angle off the surface, the cone's row)
    for p, vo, r in zip(ps, vos, rs, strict=True):
        pn = math.sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2])
        if pn <= r:
            return None  # inside a safety sphere: nothing is safe
        a = (-p[0] / pn, -p[1] / pn, -p[2] / pn)
        alpha = math.asin(min(r / pn, 1.0))
        w = (vo[0] - v_hint[0], vo[1] - v_hint[1], vo[2] - v_hint[2])
        wn = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
        if wn <= _TINY:
            continue
        cos_w = (a[0] * w[0] + a[1] * w[1] + a[2] * w[2]) / wn
        off = abs(math.acos(min(max(cos_w, -1.0), 1.0)) - alpha)
        if off > NEAR_CONE_RAD:
            continue
        if s * s - (vo[0] * vo[0] + vo[1] * vo[1] + vo[2] * vo[2]) <= 1e-9 * s * s:
            return None  # as fast as the robot or faster: the curve folds
        fa, e1, e2, ca, sa = cone_frame(p, w, d, r)
        found.append((off, [*vo, *fa, *e1, *e2, ca, sa, math.cos(alpha)]))
    if len(found) > MAX_CURVES:
        # many cones at the hint (one object seen as many tracks): the nearest surfaces; a
        # missed one only fails the safety check and the sampled refinement takes over
        found.sort(key=lambda f: f[0])
        del found[MAX_CURVES:]
    limits = [
        vd for vd in (vd_min, vd_max) if math.isfinite(vd) and abs(vd) < s
        and abs(v_hint[2] - vd) <= NEAR_LIMIT * s
    ]  # fmt: skip
    k, nl = len(found), len(limits)
    out = np.empty((k + k * (k - 1) // 2 + k * nl + nl, 4))
    n = _candidates_kernel(
        np.array([f[1] for f in found], dtype=np.float64).reshape(-1, _ROW),
        np.array(limits, dtype=np.float64),
        np.array(d),
        s,
        np.array(v_hint, dtype=np.float64),
        out,
    )
    rows = out[:n].tolist()
    rows.sort(key=lambda sv: -sv[0])  # best first (stable: ties keep the order found)
    return [(v[1], v[2], v[3]) for v in rows]
