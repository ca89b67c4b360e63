"""The warm start's compiled pieces (protection.warm's kernels) against plain numpy.

The curve point is eqs. (1)-(3) written in numpy here; the slope and curvature are checked
against central differences of F(psi) = v(psi) . d; the boundary excess against a . w -
cos(alpha) |w| in numpy; and candidates() with nothing near the hint gives an empty list.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from companion.protection import warm
from companion.protection.cone import _slope_curvature_kernel, cone_frame

F64 = NDArray[np.float64]


def _random_cone(rng: np.random.Generator, s: float) -> tuple[F64, F64, F64]:
    """(the cone's kernel row, d, coef) for a random slower obstacle at robot speed s."""
    p = rng.normal(size=3) * 10.0
    pn = float(np.linalg.norm(p))
    r = float(rng.uniform(0.2, 0.9)) * pn
    vo = rng.normal(size=3)
    vo *= float(rng.uniform(0.0, 0.9)) * s / float(np.linalg.norm(vo))
    d = rng.normal(size=3)
    d /= float(np.linalg.norm(d))
    w = vo - s * d
    a, e1, e2, ca, sa = cone_frame(tuple(p), tuple(w), tuple(d), r)  # type: ignore[arg-type]
    row = np.array([*vo, *a, *e1, *e2, ca, sa, math.cos(math.asin(r / pn))])
    va, ve1, ve2 = np.asarray(a), np.asarray(e1), np.asarray(e2)
    coef = np.array(
        [
            s * s - float(vo @ vo),
            ca * float(vo @ va),
            sa * float(vo @ ve1),
            sa * float(vo @ ve2),
            ca * float(d @ va),
            sa * float(d @ ve1),
            sa * float(d @ ve2),
        ]
    )
    return row, d, coef


def _point_numpy(row: F64, s: float, psi: F64) -> F64:
    """v(psi) = v_o - S u(psi), S = v_o.u + sqrt(s^2 - |v_o|^2 + (v_o.u)^2) (eqs. (1)-(3))."""
    vo, a, e1, e2, ca, sa = row[:3], row[3:6], row[6:9], row[9:12], row[12], row[13]
    u = ca * a[None, :] + sa * (np.cos(psi)[:, None] * e1 + np.sin(psi)[:, None] * e2)
    q = u @ vo
    big_s = q + np.sqrt(s * s - vo @ vo + q * q)
    return np.asarray(vo[None, :] - big_s[:, None] * u, dtype=np.float64)


def test_point_is_eq_1_to_3_and_on_the_speed_sphere() -> None:
    rng = np.random.default_rng(11)
    for _ in range(40):
        s = float(rng.uniform(2.0, 8.0))
        row, _, coef = _random_cone(rng, s)
        psi = rng.uniform(-math.pi, math.pi, 16)
        cones = row[None, :]
        got = np.array([warm._point_kernel(cones, 0, coef, float(x)) for x in psi])
        want = _point_numpy(row, s, psi)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(got, axis=1), s, rtol=1e-12)


def test_slope_and_curvature_are_the_derivatives_of_the_rotation_cosine() -> None:
    rng = np.random.default_rng(12)
    h = 1e-4
    for _ in range(40):
        s = float(rng.uniform(2.0, 8.0))
        row, d, coef = _random_cone(rng, s)
        for x in rng.uniform(-math.pi, math.pi, 4):
            f = _point_numpy(row, s, np.array([x - h, x, x + h])) @ d
            g, c = _slope_curvature_kernel(coef, float(x))
            assert math.isclose(g, (f[2] - f[0]) / (2 * h), rel_tol=1e-5, abs_tol=1e-6 * s)
            assert math.isclose(
                c, (f[2] - 2 * f[1] + f[0]) / (h * h), rel_tol=1e-3, abs_tol=1e-3 * s
            )


def test_excess_is_the_cone_test_and_the_limit_offset() -> None:
    rng = np.random.default_rng(13)
    rows = np.stack([_random_cone(rng, 5.0)[0] for _ in range(5)])
    v = rng.normal(size=(50, 3)) * 5.0
    for k in range(5):
        # with points inside the cone: w = v_o - v along the axis
        v = np.concatenate([v[:45], rows[k, :3] - rng.uniform(0.5, 4.0, (5, 1)) * rows[k, 3:6]])
        w = rows[k, :3][None, :] - v
        want = w @ rows[k, 3:6] - rows[k, 14] * np.linalg.norm(w, axis=1)
        got = np.array([warm._excess_kernel(rows, k, 0.0, *map(float, x)) for x in v])
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
        assert (got > 0).any() and (got < 0).any()  # both sides of the surface were seen
    limit = 1.25
    got = np.array([warm._excess_kernel(rows, -1, limit, *map(float, x)) for x in v])
    np.testing.assert_allclose(got, v[:, 2] - limit, rtol=0, atol=1e-15)


def test_nothing_near_the_hint_gives_no_candidates() -> None:
    # one obstacle far off the hint's relative velocity, no altitude limit: an empty list
    got = warm.candidates(
        (5.0, 0.0, 0.0), [(20.0, 0.0, 0.0)], [(0.0, 0.0, 0.0)], [2.0], -math.inf, math.inf,
        (0.0, 5.0, 0.0),
    )  # fmt: skip
    assert got == []
    # no obstacle at all, one limit near the hint: its circle's least-rotation point only
    got = warm.candidates((5.0, 0.0, 0.0), [], [], [], -math.inf, 0.5, (4.97, 0.0, 0.5))
    assert got is not None and len(got) == 1
    np.testing.assert_allclose(got[0], (math.sqrt(25.0 - 0.25), 0.0, 0.5), rtol=1e-12)
