"""The safety cone of one obstacle and the least rotation that leaves it ("the fast way").

Relative to the robot the obstacle moves on p + w t. It stays outside the safety sphere of radius
R exactly when the direction of w makes an angle of at least alpha = asin(R/|p|) with the axis
a = -p/|p| (from the obstacle towards the robot). The boundary of that cone is the set of tangent
directions (the paper's line OP, Fig. 3):

    u(psi) = cos(alpha) a + sin(alpha) (cos(psi) e1 + sin(psi) e2)

with e1 the direction in which w already leans away from the axis, so psi = 0 is the tangent in
the plane of p and w (the paper's construction) and psi is the azimuth around the cone.

Flying v means w = v_o - v. A tangent u with relative speed s >= 0 needs v = v_o - s u (eq. (3));
keeping the speed |v| = V_R gives eq. (1), s² - 2 s (v_o·u) + V_o² - V_R² = 0, whose roots are the
corrected eq. (2): s = V_o cos z ± sqrt(V_R² - V_o² sin² z), with V_o cos z = v_o·u.

The least rotation maximises v·d (d = old velocity direction) over psi: a smooth 1D problem when
V_o < V_R (one root, always positive). It is solved by a fixed grid of ``GRID`` azimuths and a few
Illinois (regula falsi) steps on the analytic derivative, in scalar floats for one encounter (a
compiled kernel, :func:`min_rotation_fast`) and in numpy for many; both follow the same arithmetic
so they agree to rounding.

A faster obstacle (V_o > V_R) has two roots wherever it has any, on an arc of azimuths whose ends
fold the curve; :func:`min_rotation_arc_batch` reparametrises it so it has no fold and solves it
the same way (grid + Newton).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from companion.jit import kernel

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

GRID = 16
NEWTON_STEPS = 5
# the last Newton step must be smaller than this (rad), else the zoom search takes over
CONVERGED_RAD = 1e-5
_GRID_PSI = [2.0 * math.pi * k / GRID for k in range(GRID)]
_GRID_COS = [math.cos(x) for x in _GRID_PSI]
_GRID_SIN = [math.sin(x) for x in _GRID_PSI]
_GRID_CS = list(zip(_GRID_COS, _GRID_SIN, strict=True))
_GRID_BASIS = np.stack([np.ones(GRID), np.asarray(_GRID_COS), np.asarray(_GRID_SIN)])
_TINY = 1e-12


def _rownorm(x: FloatArray) -> FloatArray:
    """Euclidean norm over the last axis (of length 3)."""
    return np.asarray(np.sqrt(_dot(x, x)), dtype=np.float64)


Vec = tuple[float, float, float]


# -- plain-float fast path (one encounter), compiled ------------------------------------------
# one encounter's maths in plain floats is some 300 interpreted operations (a grid, Newton steps):
# compiled, the least rotation of one obstacle costs about a microsecond
_GRID_PSI_A = np.asarray(_GRID_PSI)
_GRID_COS_A = np.asarray(_GRID_COS)
_GRID_SIN_A = np.asarray(_GRID_SIN)
_V3 = "UniTuple(float64, 3)"


@kernel(f"{_V3}({_V3}, {_V3}, {_V3})")
def _perp_unit_kernel(a: Vec, hint1: Vec, hint2: Vec) -> Vec:
    """A unit vector normal to unit a: along hint1's part normal to a, else hint2's, else any."""
    for t in range(2):
        h = hint1 if t == 0 else hint2
        k = h[0] * a[0] + h[1] * a[1] + h[2] * a[2]
        x, y, z = h[0] - k * a[0], h[1] - k * a[1], h[2] - k * a[2]
        # a second Gram-Schmidt pass: a hint nearly along a leaves a remainder full of rounding
        k = x * a[0] + y * a[1] + z * a[2]
        x, y, z = x - k * a[0], y - k * a[1], z - k * a[2]
        n = math.sqrt(x * x + y * y + z * z)
        hn = math.sqrt(h[0] * h[0] + h[1] * h[1] + h[2] * h[2])
        if n > 1e-9 * (_TINY if hn < _TINY else hn) and n > _TINY:
            return (x / n, y / n, z / n)
    # any perpendicular: cross a with the axis it is least aligned with (the first of equals)
    ax = 0
    if abs(a[1]) < abs(a[ax]):
        ax = 1
    if abs(a[2]) < abs(a[ax]):
        ax = 2
    e0, e1, e2 = (1.0 if ax == 0 else 0.0), (1.0 if ax == 1 else 0.0), (1.0 if ax == 2 else 0.0)
    x, y, z = a[1] * e2 - a[2] * e1, a[2] * e0 - a[0] * e2, a[0] * e1 - a[1] * e0
    n = math.sqrt(x * x + y * y + z * z)
    return (x / n, y / n, z / n)


@kernel(f"Tuple(({_V3}, {_V3}, {_V3}, float64, float64))({_V3}, {_V3}, {_V3}, float64)")
def _cone_frame_kernel(
    p: Vec, w: Vec, d: Vec, radius_m: float
) -> tuple[Vec, Vec, Vec, float, float]:
    """(a, e1, e2, cos alpha, sin alpha) for |p| > R; e1 follows w's lean, then d's: the cone's
    axis a = -p/|p|, e1 and e2 completing an orthonormal frame, alpha = asin(R/|p|)."""
    pn = math.sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2])
    a = (-p[0] / pn, -p[1] / pn, -p[2] / pn)
    e1 = _perp_unit_kernel(a, w, d)
    e2 = (
        a[1] * e1[2] - a[2] * e1[1],
        a[2] * e1[0] - a[0] * e1[2],
        a[0] * e1[1] - a[1] * e1[0],
    )
    sa = radius_m / pn
    y = 1.0 - sa * sa
    ca = math.sqrt(y if y > 0.0 else 0.0)  # max(0.0, y)
    return a, e1, e2, ca, sa


# for Python callers too: every argument a tuple of three floats, the radius a float (the
# kernel's exact types; one call costs about a microsecond)
cone_frame = _cone_frame_kernel


@kernel("UniTuple(float64, 2)(float64[:], float64)")
def _slope_curvature_kernel(coef: FloatArray, psi: float) -> tuple[float, float]:
    """(F', F'') at psi, F(psi) = v(psi) . d the cosine of the rotation times s (less the
    constant v_o . d): F = -S m with S = q + sqrt(k0 + q^2) the root of eq. (2), q = v_o . u,
    m = u . d; ``coef`` = (k0, cA, sB1, sB2, cD0, sD1, sD2) (:func:`min_rotation_fast`'s terms,
    with q = cA + cos psi sB1 + sin psi sB2 and m = cD0 + cos psi sD1 + sin psi sD2)."""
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


@kernel(
    f"Tuple((boolean, float64, float64, float64, float64))({_V3}, {_V3}, {_V3}, float64, float64)"
)
def _min_rotation_kernel(
    p: Vec, v_r: Vec, v_o: Vec, radius_m: float, speed_m_s: float
) -> tuple[bool, float, float, float, float]:
    """(found, v_new (3), psi): :func:`min_rotation_fast`, found False where it gives None."""
    fail = (False, 0.0, 0.0, 0.0, 0.0)
    vo2 = v_o[0] * v_o[0] + v_o[1] * v_o[1] + v_o[2] * v_o[2]
    vr2 = speed_m_s * speed_m_s
    if speed_m_s <= 0.0 or vo2 >= vr2 * (1.0 - 1e-9):
        return fail
    pn2 = p[0] * p[0] + p[1] * p[1] + p[2] * p[2]
    if pn2 <= radius_m * radius_m:
        return fail
    vn = math.sqrt(v_r[0] * v_r[0] + v_r[1] * v_r[1] + v_r[2] * v_r[2])
    if vn <= _TINY:
        return fail
    d = (v_r[0] / vn, v_r[1] / vn, v_r[2] / vn)
    w = (v_o[0] - v_r[0], v_o[1] - v_r[1], v_o[2] - v_r[2])
    a, e1, e2, ca, sa = _cone_frame_kernel(p, w, d, radius_m)
    A = v_o[0] * a[0] + v_o[1] * a[1] + v_o[2] * a[2]
    B1 = v_o[0] * e1[0] + v_o[1] * e1[1] + v_o[2] * e1[2]
    B2 = v_o[0] * e2[0] + v_o[1] * e2[1] + v_o[2] * e2[2]
    D0 = d[0] * a[0] + d[1] * a[1] + d[2] * a[2]
    D1 = d[0] * e1[0] + d[1] * e1[1] + d[2] * e1[2]
    D2 = d[0] * e2[0] + d[1] * e2[1] + d[2] * e2[2]
    k0 = vr2 - vo2
    cA, sB1, sB2, cD0, sD1, sD2 = ca * A, sa * B1, sa * B2, ca * D0, sa * D1, sa * D2
    coef = np.array((k0, cA, sB1, sB2, cD0, sD1, sD2))
    # maximise F(psi) = -s(psi) m(psi), i.e. v.d less the constant v_o.d
    fs = np.empty(GRID)
    for k in range(GRID):
        c, s_ = _GRID_COS_A[k], _GRID_SIN_A[k]
        q = cA + c * sB1 + s_ * sB2
        fs[k] = -(q + math.sqrt(k0 + q * q)) * (cD0 + c * sD1 + s_ * sD2)
    # the tangent curve can have two local optima (an elongated cap): refine the best two
    # peaks, best first (the first of equals)
    k1 = k2 = -1
    for k in range(GRID):
        if fs[k] >= fs[k - 1 if k > 0 else GRID - 1] and fs[k] > fs[(k + 1) % GRID]:
            if k1 < 0 or fs[k] > fs[k1]:
                k1, k2 = k, k1
            elif k2 < 0 or fs[k] > fs[k2]:
                k2 = k
    step = 2.0 * math.pi / GRID
    have = False
    best_f = best_x = 0.0
    for j in range(2):
        k = k1 if j == 0 else k2
        if k < 0:
            break
        x0 = _GRID_PSI_A[k]
        # parabola through the three grid values, then Newton steps kept inside the bracket
        fm, f0, fp = fs[k - 1 if k > 0 else GRID - 1], fs[k], fs[(k + 1) % GRID]
        den = fm - 2.0 * f0 + fp
        x = x0 + (0.5 * step * (fm - fp) / den if den < 0.0 else 0.0)
        last = x
        for _ in range(NEWTON_STEPS):
            g, h = _slope_curvature_kernel(coef, x)
            last = x
            x = x - g / h if h < 0.0 else x + (step / 4 if g > 0.0 else -step / 4)
            lo, hi = x0 - step, x0 + step
            y = lo if lo > x else x  # min(max(x, lo), hi) as Python's min and max
            x = hi if hi < y else y
            if abs(x - last) < 1e-13:  # converged: further steps would not move x
                break
        if abs(x - last) > CONVERGED_RAD:
            return fail  # not converged: the general solver decides
        c, s_ = math.cos(x), math.sin(x)
        q = cA + c * sB1 + s_ * sB2
        f = -(q + math.sqrt(k0 + q * q)) * (cD0 + c * sD1 + s_ * sD2)
        if f < fs[k]:  # never worse than the grid
            x, f = x0, fs[k]
        if not have or f > best_f:
            have, best_f, best_x = True, f, x
    if not have:
        return fail
    x = best_x
    c, s_ = math.cos(x), math.sin(x)
    q = cA + c * sB1 + s_ * sB2
    sd = q + math.sqrt(k0 + q * q)
    u0 = ca * a[0] + sa * (c * e1[0] + s_ * e2[0])
    u1 = ca * a[1] + sa * (c * e1[1] + s_ * e2[1])
    u2 = ca * a[2] + sa * (c * e1[2] + s_ * e2[2])
    return True, v_o[0] - sd * u0, v_o[1] - sd * u1, v_o[2] - sd * u2, x


def min_rotation_fast(
    p: Vec, v_r: Vec, v_o: Vec, radius_m: float, speed_m_s: float
) -> tuple[Vec, float] | None:
    """Least-rotation tangent velocity at ``speed_m_s`` for a slower obstacle, or None.

    Returns (v_new, psi). None means the fast path does not apply (|p| <= R, V_o >= V_R, zero
    speed, or no bracketed optimum) and the caller must use the general solver. Every vector a
    tuple of three floats, the radius and speed floats (a compiled kernel's exact types).
    """
    found, x, y, z, psi = _min_rotation_kernel(p, v_r, v_o, radius_m, speed_m_s)
    return ((x, y, z), psi) if found else None


# -- numpy forms (many encounters) --------------------------------------------------
def _dot(a: FloatArray, b: FloatArray) -> FloatArray:
    """Dot product over the last axis (of length 3): by columns, faster than einsum here."""
    return np.asarray(
        a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2], dtype=np.float64
    )


def _unit(x: FloatArray) -> tuple[FloatArray, FloatArray]:
    n = _rownorm(x)
    return x / np.where(n > _TINY, n, 1.0)[..., None], n


def perp_unit(a: FloatArray, hint1: FloatArray, hint2: FloatArray) -> FloatArray:
    """Row-wise unit vectors perpendicular to unit rows a (as :func:`_perp_unit`)."""

    def attempt(h: FloatArray) -> tuple[FloatArray, BoolArray]:
        x = h - _dot(h, a)[:, None] * a
        x -= _dot(x, a)[:, None] * a  # second pass, as in _perp_unit
        n = _rownorm(x)
        ok = (n > 1e-9 * np.maximum(_rownorm(h), _TINY)) & (n > _TINY)
        return x / np.where(ok, n, 1.0)[:, None], np.asarray(ok, dtype=np.bool_)

    out, done = attempt(hint1)
    if done.all():  # the common case: no masked copies
        return out
    rest = np.flatnonzero(~done)
    x2, ok2 = attempt(hint2)
    take = rest[ok2[rest]]
    out[take] = x2[take]
    done[take] = True
    if not done.all():
        rest = np.flatnonzero(~done)
        ar = a[rest]
        axis = np.argmin(np.abs(ar), axis=-1)
        e = np.zeros_like(ar)
        e[np.arange(ar.shape[0]), axis] = 1.0
        x = np.cross(ar, e)
        out[rest] = x / _rownorm(x)[:, None]
    return out


def cone_frames(
    p: FloatArray,
    w: FloatArray,
    d: FloatArray,
    radius_m: FloatArray,
    pn: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Row-wise (a, e1, e2, cos alpha, sin alpha); rows need |p| > R > 0. ``pn``: |p| if known."""
    if pn is None:
        pn = _rownorm(p)
    a = -p / np.where(pn > _TINY, pn, 1.0)[:, None]
    e1 = perp_unit(a, w, d)
    e2 = np.empty_like(a)
    e2[:, 0] = a[:, 1] * e1[:, 2] - a[:, 2] * e1[:, 1]
    e2[:, 1] = a[:, 2] * e1[:, 0] - a[:, 0] * e1[:, 2]
    e2[:, 2] = a[:, 0] * e1[:, 1] - a[:, 1] * e1[:, 0]
    sa = np.clip(radius_m / np.where(pn > _TINY, pn, 1.0), 0.0, 1.0)
    ca = np.sqrt(1.0 - sa * sa)
    return a, e1, e2, ca, sa


def tangent(
    a: FloatArray, e1: FloatArray, e2: FloatArray, ca: FloatArray, sa: FloatArray, psi: FloatArray
) -> FloatArray:
    """Unit tangent directions u(psi); psi has shape (n,) or (n, k), result (..., 3)."""
    extra = psi.ndim - 1
    shape = (slice(None),) + (None,) * extra
    c = np.cos(psi)[..., None]
    s = np.sin(psi)[..., None]
    return np.asarray(
        ca[shape][..., None] * a[shape] + sa[shape][..., None] * (c * e1[shape] + s * e2[shape]),
        dtype=np.float64,
    )


def _newton_steps(
    cf: FloatArray,
    k0: FloatArray,
    x: FloatArray,
    lo: FloatArray,
    hi: FloatArray,
    sign: FloatArray | float,
    step: float,
    steps: int,
) -> tuple[FloatArray, FloatArray]:
    """``steps`` Newton steps on F'(psi) = 0 for rows (cf is (6, n)); (x, the last step's x).

    The arithmetic of :func:`min_rotation_fast`'s ``newton`` with both derivatives negated
    (G = -F', H = -F''), which leaves the step G/H unchanged and saves the negations.
    """
    cA, sB1, sB2, cD0, sD1, sD2 = cf
    plus = not isinstance(sign, np.ndarray) and sign == 1.0
    quarter = 0.25 * step
    last = x
    for _ in range(steps):
        last = x
        c, s_ = np.cos(x), np.sin(x)
        q = cA + c * sB1 + s_ * sB2
        m = cD0 + c * sD1 + s_ * sD2
        r2 = np.maximum(k0 + q * q, 1e-24)
        r = np.sqrt(r2)
        dq = c * sB2 - s_ * sB1
        dm = c * sD2 - s_ * sD1
        if plus:
            qr = q / r
            qr += 1.0
            s2 = (cA - q) * qr + dq * dq * k0 / (r2 * r)
            sq = q + r
        else:
            qr = sign * q / r
            qr += 1.0
            s2 = (cA - q) * qr + sign * dq * dq * k0 / (r2 * r)
            sq = q + sign * r
        s1 = dq * qr
        big_g = s1 * m + sq * dm
        big_h = s2 * m + 2.0 * s1 * dm + sq * (cD0 - m)
        pos = big_h > 0.0  # F'' < 0: a Newton step towards the maximum
        x = np.where(pos, x - big_g / np.where(pos, big_h, 1.0), x + np.copysign(quarter, -big_g))
        np.clip(x, lo, hi, out=x)
    return x, last


# Newton steps every row takes; rows whose last step is still above _SETTLED_RAD take the rest
# of NEWTON_STEPS. Newton converges quadratically: a last step under 1e-6 rad leaves an error
# near 1e-12 rad, far below the 1e-9 agreement with the one-encounter path (tested)
_FIRST_STEPS = 2
_SETTLED_RAD = 1e-6


def _refine_batch(
    coef: FloatArray,
    k0: FloatArray,
    psi0: FloatArray,
    f_grid: FloatArray,
    sign: FloatArray | float = 1.0,
    step: float = 2.0 * math.pi / GRID,
) -> tuple[FloatArray, FloatArray, BoolArray]:
    """Row-wise parabola + Newton steps as in :func:`min_rotation_fast`; (psi, F, converged).

    ``coef`` rows are (cA, sB1, sB2, cD0, sD1, sD2); ``f_grid`` the grid values at k-1, k, k+1
    spaced ``step`` apart. ``sign`` picks the root of eq. (1), s = q ± sqrt(k0 + q²): always +
    for a slower obstacle; a faster one has two branches. With r = sqrt(k0 + q²):
    s' = q' (1 ± q/r) and s'' = q'' (1 ± q/r) ± q'² k0 / r³, where q'' = cA - q.
    """
    cf = np.ascontiguousarray(coef.T)
    fm, f0, fp = f_grid[:, 0], f_grid[:, 1], f_grid[:, 2]
    den = fm - 2.0 * f0 + fp
    x = psi0 + np.where(den < 0.0, 0.5 * step * (fm - fp) / np.where(den < 0.0, den, -1.0), 0.0)
    lo, hi = psi0 - step, psi0 + step
    x, last = _newton_steps(cf, k0, x, lo, hi, sign, step, _FIRST_STEPS)
    more = np.flatnonzero(np.abs(x - last) > _SETTLED_RAD)
    if more.size:
        sg = sign[more] if isinstance(sign, np.ndarray) else sign
        xm, lm = _newton_steps(
            cf[:, more], k0[more], x[more], lo[more], hi[more], sg, step,
            NEWTON_STEPS - _FIRST_STEPS,
        )  # fmt: skip
        x[more] = xm
        last[more] = lm
    cA, sB1, sB2, cD0, sD1, sD2 = cf
    c, s_ = np.cos(x), np.sin(x)
    q = cA + c * sB1 + s_ * sB2
    disc = k0 + q * q
    sq = q + sign * np.sqrt(np.maximum(disc, 0.0))
    f = np.where((disc >= 0.0) & (sq >= 0.0), -sq * (cD0 + c * sD1 + s_ * sD2), -np.inf)
    worse = f < f0
    conv = np.abs(x - last) <= CONVERGED_RAD
    return np.where(worse, psi0, x), np.where(worse, f0, f), np.asarray(conv, dtype=np.bool_)


def _coefficients(
    v_o: FloatArray,
    d: FloatArray,
    a: FloatArray,
    e1: FloatArray,
    e2: FloatArray,
    ca: FloatArray,
    sa: FloatArray,
) -> FloatArray:
    """Rows (cA, sB1, sB2, cD0, sD1, sD2): v_o·u and d·u are linear in (1, cos psi, sin psi)."""
    # stacked as (6, n) and returned transposed: each coefficient's column is contiguous, which
    # the Newton steps (coef.T) and the grid's matrix products read without copies
    return np.stack(
        [ca * _dot(v_o, a), sa * _dot(v_o, e1), sa * _dot(v_o, e2),
         ca * _dot(d, a), sa * _dot(d, e1), sa * _dot(d, e2)],
    ).T  # fmt: skip


FOLD_GRID = 48
_FOLD_STEP = 2.0 * math.pi / FOLD_GRID
_FOLD_BASIS = np.stack(
    [np.ones(FOLD_GRID), np.cos(np.arange(FOLD_GRID) * _FOLD_STEP),
     np.sin(np.arange(FOLD_GRID) * _FOLD_STEP)]
)  # fmt: skip
_AROUND = np.array([-1, 0, 1])
_NEAR = np.arange(-2, 3)  # azimuths less than 3 grid steps away


def _fold_setup(
    p: FloatArray, v_r: FloatArray, v_o: FloatArray, radius_m: FloatArray, speed_m_s: FloatArray
) -> tuple[
    FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray
]:
    """What both faster-obstacle solvers start from: |v_r|, each cone's frame (a, e1, e2 and
    cos/sin of its half angle), k0 = V_R^2 - |v_o|^2 and eq. (1)'s coefficients over azimuth."""
    d, vn = _unit(v_r)
    a, e1, e2, ca, sa = cone_frames(p, v_o - v_r, d, radius_m)
    k0 = speed_m_s * speed_m_s - _dot(v_o, v_o)
    return vn, a, e1, e2, ca, sa, k0, _coefficients(v_o, d, a, e1, e2, ca, sa)


def min_rotation_fold_batch(
    p: FloatArray, v_r: FloatArray, v_o: FloatArray, radius_m: FloatArray, speed_m_s: FloatArray
) -> tuple[FloatArray, BoolArray]:
    """Least rotation when the obstacle is as fast as the robot or faster; (v_new, ok).

    Eq. (1) then has two roots wherever it has any, and no root on part of the azimuth range:
    the tangent curve folds. A grid of ``FOLD_GRID`` azimuths on both branches, then Newton on
    the branch of the best two separated samples, accepted only when both grid neighbours lie
    on the same branch (away from a fold) and the step converged. Rows not ok need the zoom.
    """
    n = p.shape[0]
    vn, a, e1, e2, ca, sa, k0, coef = _fold_setup(p, v_r, v_o, radius_m, speed_m_s)
    step = 2.0 * math.pi / FOLD_GRID
    q = coef[:, 0:3] @ _FOLD_BASIS
    m = coef[:, 3:6] @ _FOLD_BASIS
    disc = k0[:, None] + q * q
    root = np.sqrt(np.maximum(disc, 0.0))
    # with k0 <= 0, root <= |q|: both roots are non-negative exactly where q >= 0 (and real).
    # F = -(q ± root) m on the two branches; the better one is root |m| - q m, on the - branch
    # where m > 0 (+ on ties)
    f = root * np.abs(m)
    f -= q * m
    f[(disc < 0.0) | (q < 0.0)] = -np.inf
    # rows within rounding of V_o = V_R (k0 >= 0): root >= |q|, only the + root is >= 0 and it
    # is real everywhere (s = 0, v = v_o, where q <= 0)
    edge = k0 >= 0.0
    if edge.any():
        f[edge] = -(q[edge] + root[edge]) * m[edge]
    rows = np.arange(n)
    k1 = np.argmax(f, axis=1)
    f_far = f.copy()  # without the 5 azimuths around k1: the best separated sample
    f_far[rows[:, None], (k1[:, None] + _NEAR) % FOLD_GRID] = -np.inf
    k2 = np.argmax(f_far, axis=1)
    ok = np.isfinite(f[rows, k1]) & (vn > _TINY) & (_dot(p, p) > radius_m * radius_m)
    best_f = np.full(n, -np.inf)
    best_psi = np.zeros(n)
    best_sign = np.ones(n)
    for rank, kp in enumerate((k1, k2)):
        cols = (kp[:, None] + _AROUND) % FOLD_GRID
        qn, mn, rn = q[rows[:, None], cols], m[rows[:, None], cols], root[rows[:, None], cols]
        bsign = np.where((m[rows, kp] > 0.0) & (root[rows, kp] > 0.0) & ~edge, -1.0, 1.0)
        nb = -(qn + bsign[:, None] * rn) * mn  # F on the chosen branch at k-1, k, k+1
        smooth = np.isfinite(f[rows[:, None], cols]).all(axis=1)
        nbf = np.where(smooth[:, None], nb, -1e300)
        psi, fx, conv = _refine_batch(coef, k0, kp * step, nbf, bsign, step)
        good = smooth & conv & np.isfinite(fx)
        if rank == 0:
            ok &= good
        take = good & (fx > best_f)
        best_f = np.where(take, fx, best_f)
        best_psi = np.where(take, psi, best_psi)
        best_sign = np.where(take, bsign, best_sign)
    u = tangent(a, e1, e2, ca, sa, best_psi)
    qq = _dot(u, v_o)
    sv = qq + best_sign * np.sqrt(np.maximum(k0 + qq * qq, 0.0))
    return np.asarray(v_o - sv[:, None] * u, dtype=np.float64), np.asarray(ok, dtype=np.bool_)


def _grid_peaks(f: FloatArray) -> BoolArray:
    """Local maxima of each row of f around the circle: f[k] >= f[k-1] and f[k] > f[k+1]."""
    pk = np.empty(f.shape, dtype=np.bool_)
    mid = f[:, 1:-1]
    np.greater_equal(mid, f[:, :-2], out=pk[:, 1:-1])
    pk[:, 1:-1] &= mid > f[:, 2:]  # slices, not shifted copies of f
    pk[:, 0] = (f[:, 0] >= f[:, -1]) & (f[:, 0] > f[:, 1])
    pk[:, -1] = (f[:, -1] >= f[:, -2]) & (f[:, -1] > f[:, 0])
    return pk


def min_rotation_batch(
    p: FloatArray, v_r: FloatArray, v_o: FloatArray, radius_m: FloatArray, speed_m_s: FloatArray
) -> tuple[FloatArray, BoolArray]:
    """Vectorised :func:`min_rotation_fast`: (v_new rows, ok mask); rows not ok need zoom."""
    n = p.shape[0]
    vo2 = _dot(v_o, v_o)
    vr2 = speed_m_s * speed_m_s
    d, vn = _unit(v_r)
    w = v_o - v_r
    p2 = _dot(p, p)
    a, e1, e2, ca, sa = cone_frames(p, w, d, radius_m, np.sqrt(p2))
    ok = (speed_m_s > 0.0) & (vo2 < vr2 * (1.0 - 1e-9)) & (vn > _TINY)
    ok &= p2 > radius_m * radius_m
    k0 = np.where(ok, vr2 - vo2, 1.0)
    coef = _coefficients(v_o, d, a, e1, e2, ca, sa)
    # grid: q = v_o·u and m = d·u at every azimuth, as two small matrix products
    q = coef[:, 0:3] @ _GRID_BASIS
    m = coef[:, 3:6] @ _GRID_BASIS
    f = q * q
    f += k0[:, None]
    np.sqrt(f, out=f)
    f += q
    f *= m
    np.negative(f, out=f)
    rows = np.arange(n)
    peak = _grid_peaks(f)
    k1 = np.argmax(f, axis=1)
    grid_psi = np.asarray(_GRID_PSI)
    flat = f.ravel()

    def neighbours(r: NDArray[np.intp], k: NDArray[np.intp]) -> FloatArray:
        """f at k - 1, k, k + 1 of rows r, by flat index (cheaper than 2-D fancy indexing)."""
        base = r * GRID
        out = np.empty((r.shape[0], 3))
        out[:, 0] = flat[base + (k - 1) % GRID]
        out[:, 1] = flat[base + k]
        out[:, 2] = flat[base + (k + 1) % GRID]
        return out

    psi, fx, conv = _refine_batch(coef, k0, grid_psi[k1], neighbours(rows, k1))
    ok &= conv
    # the second peak, where the grid shows one (rare: only those rows are looked at again)
    peak[rows, k1] = False
    idx = np.flatnonzero(peak.any(axis=1) & ok)
    if idx.size:
        fo = np.where(peak[idx], f[idx], -np.inf)
        k2 = np.zeros(n, dtype=np.intp)
        k2[idx] = np.argmax(fo, axis=1)
        idx = idx[np.isfinite(f[idx, k2[idx]])]
    if idx.size:
        psi2, f2, conv2 = _refine_batch(
            coef[idx], k0[idx], grid_psi[k2[idx]], neighbours(idx, k2[idx])
        )
        take = (f2 > fx[idx]) & conv2
        ok[idx[~conv2]] = False
        psi[idx[take]] = psi2[take]
    c, s_ = np.cos(psi), np.sin(psi)
    qq = coef[:, 0] + c * coef[:, 1] + s_ * coef[:, 2]
    sd = qq + np.sqrt(k0 + qq * qq)
    u = ca[:, None] * a + sa[:, None] * (c[:, None] * e1 + s_[:, None] * e2)
    return np.asarray(v_o - sd[:, None] * u, dtype=np.float64), np.asarray(ok, dtype=np.bool_)


@kernel("void(float64[:, :], float64[:, :], float64[:, :], float64[:], float64[:], float64[:, :])")
def _escape_tangent_kernel(
    p: FloatArray, v_r: FloatArray, v_o: FloatArray, speed_m_s: FloatArray, gamma: FloatArray,
    out: FloatArray,
) -> None:  # fmt: skip
    """:func:`escape_tangent`'s rows into ``out`` (NED m/s), given ``gamma`` = asin(V/|v_o|)
    (numpy's arcsin: its SIMD rounding differs from the C library's in the last bit, and the
    answer follows numpy's). The arithmetic of the row-wise numpy form it replaced, operation
    by operation: unit vectors as ``x / (|x| if |x| > tiny else 1)``."""
    for i in range(p.shape[0]):
        o0, o1, o2 = v_o[i, 0], v_o[i, 1], v_o[i, 2]
        cn = math.sqrt(o0 * o0 + o1 * o1 + o2 * o2)
        q = cn if cn > _TINY else 1.0
        c = (o0 / q, o1 / q, o2 / q)
        m0, m1, m2 = -p[i, 0], -p[i, 1], -p[i, 2]
        q = math.sqrt(m0 * m0 + m1 * m1 + m2 * m2)
        q = q if q > _TINY else 1.0
        a = (m0 / q, m1 / q, m2 / q)
        r0, r1, r2 = v_r[i, 0], v_r[i, 1], v_r[i, 2]
        q = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
        q = q if q > _TINY else 1.0
        d = (r0 / q, r1 / q, r2 / q)
        # perpendicular to c, pointing away from the axis
        away = _perp_unit_kernel(c, (-a[0], -a[1], -a[2]), (-d[0], -d[1], -d[2]))
        s = speed_m_s[i]
        x = cn * cn - s * s
        wn = math.sqrt(0.0 if x < 0.0 else x)  # np.maximum(x, 0.0), NaN kept
        cg, sg = math.cos(gamma[i]), math.sin(gamma[i])
        out[i, 0] = o0 - wn * (cg * c[0] + sg * away[0])
        out[i, 1] = o1 - wn * (cg * c[1] + sg * away[1])
        out[i, 2] = o2 - wn * (cg * c[2] + sg * away[2])


def escape_tangent(
    p: FloatArray, v_r: FloatArray, v_o: FloatArray, speed_m_s: FloatArray
) -> FloatArray:
    """The velocity at ``speed_m_s`` whose relative velocity makes the largest angle with the axis.

    Reachable relative velocities w = v_o - v fill the sphere of radius V about v_o; the one
    furthest in angle from a = -p/|p| is the tangent from the origin in the plane of a and v_o,
    rotated away from a by gamma = asin(V/|v_o|). That gives the largest miss distance
    |p| sin(angle) when no tangent of the safety cone is reachable. Rows need |v_o| > V.
    Rows of float64 arrays ((n, 3), (n, 3), (n, 3), (n,)); one kernel call
    (:func:`_escape_tangent_kernel`) after numpy's arcsin.
    """
    cn = _rownorm(v_o)
    gamma = np.arcsin(np.clip(speed_m_s / np.where(cn > _TINY, cn, 1.0), 0.0, 1.0))
    out = np.empty((p.shape[0], 3))
    _escape_tangent_kernel(p, v_r, v_o, speed_m_s, gamma, out)
    return out


def feasible_at_speed(
    p: FloatArray, v_o: FloatArray, radius_m: FloatArray, speed_m_s: FloatArray
) -> BoolArray:
    """Whether some velocity of magnitude ``speed_m_s`` keeps the relative velocity off the cone.

    The reachable w form a sphere of radius V about v_o; it leaves the (open) cone of half-angle
    alpha about a unless it lies wholly inside: |v_o| > V and angle(v_o, a) + asin(V/|v_o|) < alpha.
    """
    pn = _rownorm(p)
    a, _ = _unit(-p)
    c_hat, cn = _unit(v_o)
    alpha = np.arcsin(np.clip(radius_m / np.where(pn > _TINY, pn, 1.0), 0.0, 1.0))
    ang = np.arccos(np.clip(_dot(c_hat, a), -1.0, 1.0))
    reach = np.arcsin(np.clip(speed_m_s / np.where(cn > _TINY, cn, 1.0), 0.0, 1.0))
    return np.asarray((cn <= speed_m_s) | (ang + reach >= alpha), dtype=np.bool_)


def min_rotation_zoom(
    p: FloatArray,
    v_r: FloatArray,
    v_o: FloatArray,
    radius_m: FloatArray,
    speed_m_s: FloatArray,
    *,
    samples: int = 64,
    zoom_samples: int = 16,
    levels: int = 7,
) -> tuple[FloatArray, BoolArray]:
    """The general single-obstacle least rotation at fixed speed, both roots of eq. (1).

    Handles obstacles as fast as or faster than the robot, where the tangent curve folds and
    part of the azimuth range has no real root. Dense sampling, then repeated zooming around the
    best sample. Returns (v_new, found); rows with nothing found need :func:`escape_tangent`.
    """
    n = p.shape[0]
    d, vn = _unit(v_r)
    d = np.where((vn > _TINY)[:, None], d, perp_unit(_unit(-p)[0], v_o, v_r))
    w = v_o - v_r
    a, e1, e2, ca, sa = cone_frames(p, w, d, radius_m)
    # v_o·u and d·u are linear in (1, cos psi, sin psi): no tangent vectors until the end
    cA, sB1, sB2 = (
        (ca * _dot(v_o, a))[:, None],
        (sa * _dot(v_o, e1))[:, None],
        (sa * _dot(v_o, e2))[:, None],
    )
    cD0, sD1, sD2 = (
        (ca * _dot(d, a))[:, None],
        (sa * _dot(d, e1))[:, None],
        (sa * _dot(d, e2))[:, None],
    )
    k0 = (speed_m_s * speed_m_s - _dot(v_o, v_o))[:, None]
    rows = np.arange(n)
    all_slow = bool((k0 > 0.0).all())
    all_fold = bool((k0 < 0.0).all())

    def values(psi: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(F, branch sign) at each psi, the better of the two roots of eq. (1)."""
        c, s_ = np.cos(psi), np.sin(psi)
        q = cA + c * sB1 + s_ * sB2
        m = cD0 + c * sD1 + s_ * sD2
        disc = k0 + q * q
        root = np.sqrt(np.maximum(disc, 0.0))
        if all_fold:
            # k0 < 0: root < |q|, both roots are >= 0 exactly where q >= 0 (and real), and the
            # better one, -(q ± root) m, is root |m| - q m: the - root where root m > 0
            valid = (disc >= 0.0) & (q >= 0.0)
            rm = root * m
            f = np.abs(rm)
            f -= q * m
            f[~valid] = -np.inf
            return f, np.where(valid & (rm > 0.0), -1.0, 1.0)
        f_plus = np.where((disc >= 0.0) & (q + root >= 0.0), -(q + root) * m, -np.inf)
        if all_slow:  # k0 > 0: the - root is negative everywhere, only the + branch exists
            return f_plus, np.ones_like(f_plus)
        f_minus = np.where((disc >= 0.0) & (q - root >= 0.0), -(q - root) * m, -np.inf)
        plus = f_plus >= f_minus
        return np.where(plus, f_plus, f_minus), np.where(plus, 1.0, -1.0)

    step0 = 2.0 * math.pi / samples
    psi0 = np.broadcast_to(np.arange(samples) * step0, (n, samples))
    f0, _ = values(psi0)
    # zoom from the best sample and from the best one at least 3 samples away from it: two
    # separate optima of nearly equal cost are common when the obstacle is the faster one
    k1 = np.argmax(f0, axis=1)
    gap = np.abs(np.arange(samples)[None, :] - k1[:, None])
    gap = np.minimum(gap, samples - gap)
    k2 = np.argmax(np.where(gap >= 3, f0, -np.inf), axis=1)
    ks = np.linspace(-1.0, 1.0, zoom_samples)
    # both starts zoom together: columns (start, sample), one evaluation per level
    cur_psi = np.stack([k1, k2], axis=1) * step0  # (n, 2)
    cur_f, cur_root = values(cur_psi)
    width = step0
    r2 = rows[:, None]
    s2 = np.arange(2)[None, :]
    for _ in range(levels - 1):
        psi = (cur_psi[:, :, None] + width * ks[None, None, :]).reshape(n, -1)
        f, sign = values(psi)
        f = f.reshape(n, 2, zoom_samples)
        k = np.argmax(f, axis=2)  # (n, 2)
        fk = f[r2, s2, k]
        better = fk > cur_f
        cur_f = np.where(better, fk, cur_f)
        cur_psi = np.where(better, psi.reshape(n, 2, zoom_samples)[r2, s2, k], cur_psi)
        cur_root = np.where(better, sign.reshape(n, 2, zoom_samples)[r2, s2, k], cur_root)
        width = 2.0 * width / (zoom_samples - 1)
    pick = np.argmax(cur_f, axis=1)  # the first start on ties, as before
    best_f = cur_f[rows, pick]
    best_psi = cur_psi[rows, pick]
    best_root = cur_root[rows, pick]
    u = tangent(a, e1, e2, ca, sa, best_psi)
    q1 = _dot(u, v_o)
    sv1 = q1 + best_root * np.sqrt(np.maximum(k0[:, 0] + q1 * q1, 0.0))
    found = np.isfinite(best_f)
    return np.asarray(v_o - sv1[:, None] * u, dtype=np.float64), np.asarray(found, dtype=np.bool_)


ARC_GRID = 16
# near cos(delta) = -1 the two roots of eq. (1) nearly meet opposite psi_c (a pinch in the
# curve) that a 16-sample grid does not resolve: rows with |cos(delta) + 1| < 0.2 go to
# min_rotation_fold_batch. (Over 1.2 million seeded rows the grid still found the optimum at
# 0.05 from the pinch and missed it at 0.01; 0.2 keeps a margin.)
_PINCH_COS = -0.8
_ARC_STEP = 2.0 * math.pi / ARC_GRID
# half a step off 0 and pi: the grid never sits on a fold, where the root of eq. (1) is zero
_ARC_T = (np.arange(ARC_GRID) + 0.5) * _ARC_STEP
_ARC_COS_T = np.cos(_ARC_T)


def _arc_newton(
    cf: FloatArray, x: FloatArray, lo: FloatArray, hi: FloatArray, steps: int
) -> tuple[FloatArray, FloatArray]:
    """Newton steps on F'(t) = 0 along the unfolded tangent curve; (x, the last step's x).

    ``cf`` rows are (cA, rho, qe, cD0, M1, M2, delta): q = cA + rho cos(theta),
    m = cD0 + M1 cos(theta) + M2 sin(theta), theta = delta cos(t), and the root of eq. (1)
    R = sign(sin t) sqrt(q² - qe²), so S = q + R and F = -S m (see :func:`min_rotation_arc_batch`).
    """
    cA, rho, qe, cD0, m1, m2, delta = cf
    quarter = 0.25 * _ARC_STEP
    last = x
    with np.errstate(divide="ignore", invalid="ignore"):
        for _ in range(steps):
            last = x
            ct, st = np.cos(x), np.sin(x)
            th = delta * ct
            cth, sth = np.cos(th), np.sin(th)
            q = cA + rho * cth
            m = cD0 + m1 * cth + m2 * sth
            root = np.copysign(np.sqrt(np.maximum((q - qe) * (q + qe), 0.0)), st)
            d1 = -delta * st  # theta'
            q_th = -rho * sth
            m_th = m2 * cth - m1 * sth
            dq = q_th * d1
            dm = m_th * d1
            ddq = (cA - q) * d1 * d1 - q_th * th  # theta'' = -theta
            ddm = (cD0 - m) * d1 * d1 - m_th * th
            dr = q * dq / root
            ddr = (dq * dq + q * ddq - dr * dr) / root
            s = q + root
            ds = dq + dr
            dds = ddq + ddr
            big_g = ds * m + s * dm  # -F'
            big_h = dds * m + 2.0 * ds * dm + s * ddm  # -F''
            good = (big_h > 0.0) & np.isfinite(big_g)
            x = np.where(
                good, x - big_g / np.where(good, big_h, 1.0), x + np.copysign(quarter, -big_g)
            )
            np.clip(x, lo, hi, out=x)
    return x, last


def _arc_values(
    cf: FloatArray, t: FloatArray, cos_t: FloatArray | None = None
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(F, S, theta) at parameters t (rows of cf broadcast against t's leading axis)."""
    extra = (slice(None),) + (None,) * (t.ndim - 1)
    cA, rho, qe, cD0, m1, m2, delta = (c[extra] for c in cf)
    th = delta * (np.cos(t) if cos_t is None else cos_t)
    cth, sth = np.cos(th), np.sin(th)
    q = cA + rho * cth
    root = np.sqrt(np.maximum((q - qe) * (q + qe), 0.0))
    s = q + np.where(np.sin(t) < 0.0, -root, root)
    f = -s * (cD0 + m1 * cth + m2 * sth)
    return f, s, th


def min_rotation_arc_batch(
    p: FloatArray, v_r: FloatArray, v_o: FloatArray, radius_m: FloatArray, speed_m_s: FloatArray
) -> tuple[FloatArray, BoolArray]:
    """Least rotation for an obstacle faster than the robot, without a fold; (v, ok).

    With V_o > V_R eq. (1) has real roots only where q = v_o·u >= qe = sqrt(V_o² - V_R²), with
    q = cA + rho cos(psi - psi_c): the arc |psi - psi_c| <= delta, cos(delta) = (qe - cA)/rho.
    Over it the two roots q ± sqrt(q² - qe²) meet at the ends (the folds), where psi is a bad
    parameter. psi = psi_c + delta cos(t), with the root's sign that of sin(t), walks the whole
    closed curve once, smoothly, as t goes round: a 16-sample grid in t and Newton steps (as for a
    slower obstacle) find the optimum. When cos(delta) <= -1 every azimuth has both roots and
    each root is its own smooth loop over psi (:func:`_two_loops`). Rows not ok (no real root,
    near the pinch between those cases, or no convergence) need :func:`min_rotation_fold_batch`.
    """
    n = p.shape[0]
    vn, a, e1, e2, ca, sa, k0, coef = _fold_setup(p, v_r, v_o, radius_m, speed_m_s)
    cA, b1, b2 = coef[:, 0], coef[:, 1], coef[:, 2]
    rho = np.hypot(b1, b2)
    qe = np.sqrt(np.maximum(-k0, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        cos_delta = (qe - cA) / rho
    usable = (k0 < 0.0) & (vn > _TINY) & (_dot(p, p) > radius_m * radius_m)
    arc = np.flatnonzero(
        usable & (rho > _TINY) & (cos_delta > _PINCH_COS) & (cos_delta < 1.0 - 1e-12)
    )
    loops = np.flatnonzero(
        usable
        & np.where(rho > _TINY, cos_delta <= -_PINCH_COS - 2.0, cA > qe * (1.0 + 1e-9) + _TINY)
    )
    ok = np.zeros(n, dtype=np.bool_)
    s = np.zeros(n)
    c = np.ones(n)
    s_ = np.zeros(n)
    if arc.size:
        ra = rho[arc]
        cpc, spc = b1[arc] / ra, b2[arc] / ra
        # rotate the azimuth origin to psi_c: m = cD0 + M1 cos(theta) + M2 sin(theta)
        d1, d2 = coef[arc, 4], coef[arc, 5]
        cf = np.stack(
            [cA[arc], ra, qe[arc], coef[arc, 3], d1 * cpc + d2 * spc, d2 * cpc - d1 * spc,
             np.arccos(cos_delta[arc])]
        )  # fmt: skip
        _, s_a, th, ok_a = _arc_optimum(cf)
        cth, sth = np.cos(th), np.sin(th)
        c[arc] = cpc * cth - spc * sth
        s_[arc] = spc * cth + cpc * sth
        s[arc] = s_a
        ok[arc] = ok_a
    if loops.size:
        cl = coef[loops]
        psi, sign, ok_l = _two_loops(cl, k0[loops])
        cp, sp = np.cos(psi), np.sin(psi)
        ql = cl[:, 0] + cp * cl[:, 1] + sp * cl[:, 2]
        s[loops] = ql + sign * np.sqrt(np.maximum(k0[loops] + ql * ql, 0.0))
        c[loops] = cp
        s_[loops] = sp
        ok[loops] = ok_l
    u = ca[:, None] * a + sa[:, None] * (c[:, None] * e1 + s_[:, None] * e2)
    v = v_o - s[:, None] * u
    return np.asarray(v, dtype=np.float64), ok


def _arc_optimum(cf: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, BoolArray]:
    """(t, S, theta, converged) of the best point on each row's unfolded curve (cf is (7, n))."""
    n = cf.shape[1]
    f, _, _ = _arc_values(cf, np.broadcast_to(_ARC_T, (n, ARC_GRID)), _ARC_COS_T[None, :])
    rows = np.arange(n)
    peak = _grid_peaks(f)
    k1 = np.argmax(f, axis=1)
    fo = np.where(peak, f, -np.inf)
    fo[rows, k1] = -np.inf
    k2 = np.argmax(fo, axis=1)
    ok = np.isfinite(f[rows, k1])
    best_t = _ARC_T[k1]
    best_f = f[rows, k1]
    for rank, kp in enumerate((k1, k2)):
        sel = rows if rank == 0 else np.flatnonzero(np.isfinite(fo[rows, k2]) & ok)
        if sel.size == 0:
            continue
        kk = kp[sel]
        fm, f0, fp = f[sel, (kk - 1) % ARC_GRID], f[sel, kk], f[sel, (kk + 1) % ARC_GRID]
        t0 = _ARC_T[kk]
        den = fm - 2.0 * f0 + fp
        x = t0 + np.where(
            den < 0.0, 0.5 * _ARC_STEP * (fm - fp) / np.where(den < 0.0, den, -1.0), 0.0
        )
        lo, hi = t0 - _ARC_STEP, t0 + _ARC_STEP
        cfs = cf if rank == 0 else cf[:, sel]
        x, last = _arc_newton(cfs, x, lo, hi, _FIRST_STEPS)
        more = np.flatnonzero(np.abs(x - last) > _SETTLED_RAD)
        if more.size:
            xm, lm = _arc_newton(
                cfs[:, more], x[more], lo[more], hi[more], NEWTON_STEPS - _FIRST_STEPS
            )
            x[more] = xm
            last[more] = lm
        conv = np.abs(x - last) <= CONVERGED_RAD
        fx = _arc_values(cfs, x)[0]
        fx = np.where(np.isfinite(fx), fx, -np.inf)
        keep = fx >= f0  # never worse than the grid
        x = np.where(keep, x, t0)
        fx = np.where(keep, fx, f0)
        if rank == 0:
            ok &= conv
            best_t, best_f = x, fx
        else:
            ok[sel[~conv]] = False
            take = fx > best_f[sel]
            best_t[sel[take]] = x[take]
            best_f[sel[take]] = fx[take]
    _, s, th = _arc_values(cf, best_t)
    return best_t, s, th, np.asarray(ok & np.isfinite(best_f), dtype=np.bool_)


_LOOP_GAIN = 0.1


def _two_loops(coef: FloatArray, k0: FloatArray) -> tuple[FloatArray, FloatArray, BoolArray]:
    """Both roots of eq. (1) real at every azimuth: (psi, root sign, converged) per row.

    Each root then traces its own smooth closed curve over psi: a ``GRID`` grid on both, the
    best sample and the best other peak refined by Newton on their own branch.
    """
    n = coef.shape[0]
    q = coef[:, 0:3] @ _GRID_BASIS
    m = coef[:, 3:6] @ _GRID_BASIS
    # both roots are real and positive at every azimuth here (q >= qe + rho / 2 > qe)
    root = q * q
    root += k0[:, None]
    np.sqrt(root, out=root)
    flat = np.empty((n, 2 * GRID))  # the + branch's samples, then the - branch's
    f_plus, f_minus = flat[:, :GRID], flat[:, GRID:]
    np.add(q, root, out=f_plus)
    f_plus *= m
    np.negative(f_plus, out=f_plus)
    np.subtract(q, root, out=f_minus)
    f_minus *= m
    np.negative(f_minus, out=f_minus)
    f = flat.reshape(n, 2, GRID)
    peak = _grid_peaks(flat.reshape(2 * n, GRID)).reshape(n, 2 * GRID)
    rows = np.arange(n)
    k1 = np.argmax(flat, axis=1)
    fo = np.where(peak, flat, -np.inf)
    fo[rows, k1] = -np.inf
    k2 = np.argmax(fo, axis=1)
    grid_psi = np.asarray(_GRID_PSI)
    around = np.array([-1, 0, 1])

    def refine(
        r: NDArray[np.intp], k: NDArray[np.intp]
    ) -> tuple[FloatArray, FloatArray, BoolArray, FloatArray]:
        branch, j = k // GRID, k % GRID
        nb = f[r[:, None], branch[:, None], (j[:, None] + around) % GRID]
        sign = np.where(branch == 0, 1.0, -1.0)
        psi, fx, conv = _refine_batch(coef[r], k0[r], grid_psi[j], nb, sign)
        return psi, fx, conv, sign

    psi, fx, conv, sign = refine(rows, k1)
    # Newton gains little over a grid sample here (under 0.022 sqrt(V_o² - V_R² + 1) in 200,000
    # seeded encounters): the other peak is refined only if it could win with 5 times that
    reach = _LOOP_GAIN * np.sqrt(1.0 - k0)
    two = np.flatnonzero((fo[rows, k2] > fx - reach) & conv)
    if two.size:
        psi2, f2, conv2, sign2 = refine(two, k2[two])
        conv[two[~conv2]] = False
        take = (f2 > fx[two]) & conv2
        psi[two[take]] = psi2[take]
        sign[two[take]] = sign2[take]
    return psi, sign, np.asarray(conv & np.isfinite(fx), dtype=np.bool_)
