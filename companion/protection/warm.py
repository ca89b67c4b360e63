"""The warm start's exact local optimum, in plain floats (paper mode: the speed is kept).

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
but never safety. Each candidate costs a few microseconds, where the sampled refinement
(general.refine) evaluates a thousand velocities against every obstacle in numpy.

Curves of obstacles as fast as the robot or faster fold (two roots of eq. (1)); those, and a
robot at rest, are left to general.refine (None).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from companion.protection.cone import Vec, cone_frame

NEAR_CONE_RAD = 0.05  # a cone is near the hint: its relative velocity within this of the surface
MAX_CURVES = 6  # the nearest cones only: crossings grow with the square of their number
NEAR_LIMIT = 0.2  # an altitude limit is near: |v_d - limit| within this share of the speed
WINDOW_RAD = 0.5  # a curve's candidates stay within this of the hint's parameter
_NEWTON_STEPS = 12
_SECANT_STEPS = 40
_STEP_RAD = 0.1  # the largest Newton step
_CONVERGED_RAD = 1e-13
_TINY = 1e-12


class _Curve:
    """One cone's tangent curve at speed s: v(psi) = v_o - S(psi) u(psi) (eqs. (1)-(3)).

    u(psi) = cos(alpha) a + sin(alpha) (cos psi e1 + sin psi e2) is the cone's tangent,
    q = v_o . u and S = q + sqrt(k0 + q^2), k0 = s^2 - |v_o|^2 > 0 (a slower obstacle: one
    positive root). F(psi) = v(psi) . d is the cosine of the rotation times s.
    """

    __slots__ = ("a", "cA", "cD0", "ca", "e1", "e2", "k0", "sB1", "sB2", "sD1", "sD2", "sa", "vo")

    def __init__(self, p: Vec, vo: Vec, r: float, s: float, d: Vec, w: Vec) -> None:
        a, e1, e2, ca, sa = cone_frame(p, w, d, r)
        self.vo, self.a, self.e1, self.e2, self.ca, self.sa = vo, a, e1, e2, ca, sa
        self.k0 = s * s - (vo[0] * vo[0] + vo[1] * vo[1] + vo[2] * vo[2])
        self.cA = ca * (vo[0] * a[0] + vo[1] * a[1] + vo[2] * a[2])
        self.sB1 = sa * (vo[0] * e1[0] + vo[1] * e1[1] + vo[2] * e1[2])
        self.sB2 = sa * (vo[0] * e2[0] + vo[1] * e2[1] + vo[2] * e2[2])
        self.cD0 = ca * (d[0] * a[0] + d[1] * a[1] + d[2] * a[2])
        self.sD1 = sa * (d[0] * e1[0] + d[1] * e1[1] + d[2] * e1[2])
        self.sD2 = sa * (d[0] * e2[0] + d[1] * e2[1] + d[2] * e2[2])

    def psi_of(self, v: Vec) -> float:
        """The parameter whose tangent is nearest w = v_o - v (its angle around the axis)."""
        w = (self.vo[0] - v[0], self.vo[1] - v[1], self.vo[2] - v[2])
        e1, e2 = self.e1, self.e2
        return math.atan2(
            w[0] * e2[0] + w[1] * e2[1] + w[2] * e2[2], w[0] * e1[0] + w[1] * e1[1] + w[2] * e1[2]
        )

    def point(self, psi: float) -> Vec:
        c, sn = math.cos(psi), math.sin(psi)
        ca, sa, a, e1, e2 = self.ca, self.sa, self.a, self.e1, self.e2
        u0 = ca * a[0] + sa * (c * e1[0] + sn * e2[0])
        u1 = ca * a[1] + sa * (c * e1[1] + sn * e2[1])
        u2 = ca * a[2] + sa * (c * e1[2] + sn * e2[2])
        q = self.cA + c * self.sB1 + sn * self.sB2
        big_s = q + math.sqrt(self.k0 + q * q)
        vo = self.vo
        return (vo[0] - big_s * u0, vo[1] - big_s * u1, vo[2] - big_s * u2)

    def slope_curvature(self, psi: float) -> tuple[float, float]:
        """(F', F'') at psi: F = v_o . d - S m with m = u . d (cone.min_rotation_fast's terms)."""
        c, sn = math.cos(psi), math.sin(psi)
        cA, sB1, sB2, k0 = self.cA, self.sB1, self.sB2, self.k0
        q = cA + c * sB1 + sn * sB2
        m = self.cD0 + c * self.sD1 + sn * self.sD2
        r = math.sqrt(k0 + q * q)
        dq = -sn * sB1 + c * sB2
        dm = -sn * self.sD1 + c * self.sD2
        s1 = dq * (1.0 + q / r)
        s2 = (cA - q) * (1.0 + q / r) + dq * dq * k0 / (r * r * r)
        return -(s1 * m + (q + r) * dm), -(s2 * m + 2.0 * s1 * dm + (q + r) * (self.cD0 - m))

    def stationary(self, psi0: float) -> float | None:
        """The curve's least-rotation point nearest psi0 (a local maximum of F), or None."""
        x = psi0
        for _ in range(_NEWTON_STEPS):
            g, h = self.slope_curvature(x)
            if h >= 0.0:
                return None  # not near a maximum: leave it to the other candidates
            step = min(max(-g / h, -_STEP_RAD), _STEP_RAD)
            x += step
            if abs(x - psi0) > WINDOW_RAD:
                return None
            if abs(step) < _CONVERGED_RAD:
                return x
        return x if abs(self.slope_curvature(x)[0]) < 1e-9 else None


# A boundary the curves can cross: ("cone", v_o, axis a, cos alpha) or ("limit", v_d).
_Cone = tuple[Vec, Vec, float]


def _cone_excess(v: Vec, cone: _Cone) -> float:
    """a . w - cos(alpha) |w| for w = v_o - v: zero on the cone's surface, > 0 inside."""
    vo, a, cos_alpha = cone
    w0, w1, w2 = vo[0] - v[0], vo[1] - v[1], vo[2] - v[2]
    return a[0] * w0 + a[1] * w1 + a[2] * w2 - cos_alpha * math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)


def _crossing(curve: _Curve, psi0: float, excess: _Excess) -> float | None:
    """The curve's parameter nearest psi0 where ``excess`` (of a point) is zero, by secant
    steps, or None."""
    x0, x1 = psi0, psi0 + 1e-3
    f0, f1 = excess(curve.point(x0)), excess(curve.point(x1))
    for _ in range(_SECANT_STEPS):
        if f1 == 0.0:
            return x1
        den = f1 - f0
        if den == 0.0:
            return None
        x2 = x1 - f1 * (x1 - x0) / den
        if abs(x2 - psi0) > WINDOW_RAD:
            return None
        if abs(x2 - x1) < _CONVERGED_RAD:
            return x2
        x0, f0, x1, f1 = x1, f1, x2, excess(curve.point(x2))
    return None


class _Excess:
    """A boundary as a function of a point (typed callable for :func:`_crossing`)."""

    __slots__ = ("cone", "limit")

    def __init__(self, cone: _Cone | None, limit: float = 0.0) -> None:
        self.cone, self.limit = cone, limit

    def __call__(self, v: Vec) -> float:
        return _cone_excess(v, self.cone) if self.cone is not None else v[2] - self.limit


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
    found: list[tuple[float, _Curve, _Excess]] = []  # (angle off the surface, curve, boundary)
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
        found.append((off, _Curve(p, vo, r, s, d, w), _Excess((vo, a, math.cos(alpha)))))
    if len(found) > MAX_CURVES:
        # many cones at the hint (one object seen as many tracks): the nearest surfaces; a
        # missed one only fails the safety check and the sampled refinement takes over
        found.sort(key=lambda f: f[0])
        del found[MAX_CURVES:]
    curves = [f[1] for f in found]
    near = [f[2] for f in found]
    limits = [
        vd for vd in (vd_min, vd_max) if math.isfinite(vd) and abs(vd) < s
        and abs(v_hint[2] - vd) <= NEAR_LIMIT * s
    ]  # fmt: skip
    out: list[tuple[float, Vec]] = []
    for i, curve in enumerate(curves):
        psi0 = curve.psi_of(v_hint)
        x = curve.stationary(psi0)
        if x is not None:
            out.append((_score(curve.point(x), d), curve.point(x)))
        # two cones' crossing is one point: found once, on the first one's curve
        others = near[i + 1 :] + [_Excess(None, vd) for vd in limits]
        for other in others:
            x = _crossing(curve, psi0, other)
            if x is not None:
                v = curve.point(x)
                out.append((_score(v, d), v))
    for vd in limits:
        # the circle v = (rho cos t, rho sin t, vd): least rotation where (cos t, sin t) is d's
        # horizontal direction
        rho = math.sqrt(s * s - vd * vd)
        h = math.hypot(d[0], d[1])
        if h > _TINY:
            v = (rho * d[0] / h, rho * d[1] / h, vd)
            out.append((_score(v, d), v))
    out.sort(key=lambda sv: -sv[0])
    return [v for _, v in out]


def _score(v: Vec, d: Vec) -> float:
    """cos(rotation) times the speed: higher is better."""
    return v[0] * d[0] + v[1] * d[1] + v[2] * d[2]
