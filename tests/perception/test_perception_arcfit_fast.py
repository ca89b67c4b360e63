"""The fast paths of the sphere-cut height model against straightforward references:
segmentation.fit_arcs (closed-form 3x3 solves in Python floats) against the batched-LAPACK
formulation it replaced, and tracker.sphere_centre_unknown_height against the general
sphere_centre_from_cut with an unknown cut radius."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from companion.perception.segmentation import (
    ARC_MAX_REL_SIGMA,
    Measurement,
    _new_measurement,
    fit_arcs,
)
from companion.perception.tracker import sphere_centre_from_cut, sphere_centre_unknown_height

F64 = NDArray[np.float64]


def _fit_arcs_lapack(
    u_m: F64, v_m: F64, all_starts: NDArray[np.intp], ok: NDArray[np.bool_], min_points: int,
    sigma_m: float,
) -> tuple[F64, F64]:  # fmt: skip
    """The Kasa fit + one Gauss-Newton step with numpy.linalg, segment by segment."""
    ends = np.append(all_starts[1:], len(u_m))
    r_out, var_out = [], []
    for s, e, sel in zip(all_starts.tolist(), ends.tolist(), ok.tolist(), strict=True):
        if not sel:
            continue
        u, v = u_m[s:e], v_m[s:e]
        n = e - s
        if n < max(min_points, 4):
            r_out.append(math.nan)
            var_out.append(math.nan)
            continue
        rows = np.column_stack((u, v, np.ones(n)))
        A = rows.T @ rows
        if abs(np.linalg.det(A)) <= 1e-12:
            r_out.append(math.nan)
            var_out.append(math.nan)
            continue
        sol = np.linalg.solve(A, rows.T @ -(u * u + v * v))
        a, b = -0.5 * sol[0], -0.5 * sol[1]
        r = math.sqrt(max(a * a + b * b - sol[2], 0.0))
        var = math.nan
        good = True
        for final in (False, True):
            du, dv = u - a, v - b
            dist = np.maximum(np.hypot(du, dv), 1e-9)
            J = np.column_stack((-du / dist, -dv / dist, -np.ones(n)))
            res = dist - r
            JtJ = J.T @ J
            if abs(np.linalg.det(JtJ)) <= 1e-12:
                good = False
                break
            if final:
                s2 = max(float(res @ res) / max(n - 3.0, 1.0), sigma_m * sigma_m)
                var = s2 * float(np.linalg.inv(JtJ)[2, 2])
            else:
                step = np.linalg.solve(JtJ, J.T @ res)
                a, b, r = a - step[0], b - step[1], r - step[2]
        good = good and math.isfinite(r) and r > 0 and math.isfinite(var)
        r_out.append(r if good else math.nan)
        var_out.append(var if good else math.nan)
    return np.array(r_out), np.array(var_out)


@st.composite
def _arcs(draw: st.DrawFn) -> tuple[F64, F64, NDArray[np.intp], NDArray[np.bool_]]:
    n_seg = draw(st.integers(1, 6))
    rng = np.random.default_rng(draw(st.integers(0, 2**31)))
    us, vs, starts, ok = [], [], [], []
    at = 0
    for _ in range(n_seg):
        n = int(rng.integers(1, 20))  # some too short for a fit
        radius = rng.uniform(0.1, 2.0)
        span = rng.uniform(0.2, math.pi)  # a short arc to a half circle
        ang = rng.uniform(-span / 2, span / 2, n) + math.pi
        cu, cv = rng.normal(0, 0.5, 2)
        noise = rng.choice([0.0, 0.003, 0.02])
        us.append(cu + radius * np.cos(ang) + rng.normal(0, noise + 1e-12, n))
        vs.append(cv + radius * np.sin(ang) + rng.normal(0, noise + 1e-12, n))
        starts.append(at)
        ok.append(bool(rng.random() < 0.8))
        at += n
    return (
        np.concatenate(us),
        np.concatenate(vs),
        np.array(starts, dtype=np.intp),
        np.array(ok, dtype=bool),
    )


@settings(max_examples=150, deadline=None)
@given(_arcs())
def test_fit_arcs_matches_the_lapack_formulation(
    case: tuple[F64, F64, NDArray[np.intp], NDArray[np.bool_]],
) -> None:
    u, v, starts, ok = case
    r, var = fit_arcs(u, v, starts, ok, 4, 0.03)
    r_ref, var_ref = _fit_arcs_lapack(u, v, starts, ok, 4, 0.03)
    assert r.shape == var.shape == (int(ok.sum()),)
    np.testing.assert_array_equal(np.isnan(r), np.isnan(r_ref))
    np.testing.assert_array_equal(np.isnan(var), np.isnan(var_ref))
    fin = ~np.isnan(r_ref)
    # Different (equally valid) solvers of the same normal equations: short arcs are poorly
    # conditioned, so agreement is to rounding amplified by the condition, not to the last bit
    # (a 4-point noisy arc fitted with a 1.5 cm circle differed by 1.5e-8 m). The condition
    # shows in the fit's own uncertainty: a millionth of the radius' standard deviation is
    # allowed on top of 0.1 um (a 1.5 cm fit with sigma 0.13 m differed by 4e-8 m over rtol,
    # one with a larger sigma by 3.2e-7 m in a stress run of ~1.7 M examples).
    sigma = np.sqrt(np.where(np.isfinite(var_ref[fin]), var_ref[fin], 0.0))
    np.testing.assert_array_less(
        np.abs(r[fin] - r_ref[fin]), 1e-6 * np.abs(r_ref[fin]) + 1e-7 + 1e-6 * sigma
    )
    # The reference's variance is the plain linearised one; fit_arcs makes it infinite past
    # ARC_MAX_REL_SIGMA of the radius (fits within rounding of the limit may go either way).
    rel = np.sqrt(var_ref[fin]) / r_ref[fin]
    clear = np.abs(rel - ARC_MAX_REL_SIGMA) > 1e-4
    np.testing.assert_array_equal(np.isinf(var[fin])[clear], (rel > ARC_MAX_REL_SIGMA)[clear])
    both = np.isfinite(var[fin])
    np.testing.assert_allclose(var[fin][both], var_ref[fin][both], rtol=1e-5)


def test_fit_arcs_recovers_exact_circles_and_rejects_short_segments() -> None:
    ang = np.linspace(2.0, 4.2, 9)
    u = np.concatenate((0.3 + 0.7 * np.cos(ang), [0.0, 0.1, 0.2], 1.5 * np.cos(ang) - 1.0))
    v = np.concatenate((0.7 * np.sin(ang) - 0.2, [0.0, 0.1, 0.0], 1.5 * np.sin(ang)))
    starts = np.array([0, 9, 12], dtype=np.intp)
    r, var = fit_arcs(u, v, starts, np.ones(3, bool), 4, 0.03)
    np.testing.assert_allclose(r[[0, 2]], [0.7, 1.5], rtol=1e-9)
    assert np.isnan(r[1]) and np.isnan(var[1])  # three returns: no fit
    assert np.all(var[[0, 2]] > 0)
    # only the selected segments come back, in order
    r_sel, _ = fit_arcs(u, v, starts, np.array([False, True, True]), 4, 0.03)
    assert np.isnan(r_sel[0])
    np.testing.assert_allclose(r_sel[1], 1.5, rtol=1e-9)


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 6), st.integers(0, 2**31))
def test_unknown_height_is_the_general_formula_with_an_unknown_radius(k: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    centre = rng.normal(0, 10, (k, 3))
    normal = rng.normal(0, 1, (k, 3))
    normal /= np.linalg.norm(normal, axis=1)[:, None]
    radius = rng.uniform(0.005, 2.0, k)
    inplane = rng.uniform(1e-4, 0.05, k)
    pred = centre + rng.normal(0, 1, (k, 3))
    A = rng.normal(0, 0.3, (k, 3, 3))
    pred_cov = A @ A.transpose(0, 2, 1) + 0.01 * np.eye(3)
    z_ref, cov_ref, _, _ = sphere_centre_from_cut(
        centre, normal, radius, np.full(k, np.inf), radius, inplane, inplane, pred, pred_cov
    )
    z, cov = sphere_centre_unknown_height(centre, normal, radius, inplane)
    np.testing.assert_array_equal(z, z_ref)
    np.testing.assert_allclose(cov, cov_ref, rtol=1e-12, atol=1e-15)


def test_segment_scan_measurements_equal_constructed_ones() -> None:
    a, c = np.arange(3.0), np.eye(2)
    vals = (0.1, a, c, 0.5, 5, "front", 10.0, 1.0, 2.0, True, a, a, a, 3.0, c, a, a, 0.01, c)
    fast, ref = _new_measurement(*vals), Measurement(*vals)
    assert type(fast) is Measurement
    for f in dataclasses.fields(Measurement):
        assert getattr(fast, f.name) is getattr(ref, f.name), f.name
    try:
        fast.radius_m = 1.0  # type: ignore[misc]
    except dataclasses.FrozenInstanceError:
        pass
    else:
        raise AssertionError("a fast-made Measurement must stay frozen")
