"""The general solver's compiled kernels (protection.compiled) against plain numpy.

Each kernel that replaced a formula is compared, on seeded random inputs and edge cases (no
obstacles, one, NaN candidates, a relative velocity of zero), with a direct numpy expression of
the same maths written here or with general.safe_mask / cost_of / clearance, the numpy
reference. The searches built from them are checked for what they promise: the answer is safe
and no sample of the boundary grid is cheaper; the escape is no worse than its candidates, and
equals a numpy transcription of its rounds.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.typing import NDArray

from companion.jit import KERNELS
from companion.protection import compiled, general
from companion.protection.cone import escape_tangent
from companion.protection.general import Problem

F64 = NDArray[np.float64]


def _problem(rng: np.random.Generator, m: int, cost: str, vertical: bool = True) -> Problem:
    """m obstacles outside their safety spheres, a moving robot, paper or speed mode."""
    speed = float(rng.uniform(2.0, 8.0))
    v_r = rng.normal(size=3)
    v_r *= speed / np.linalg.norm(v_r)
    dirs = rng.normal(size=(m, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    r = rng.uniform(0.5, 3.0, m)
    p = dirs * (r * rng.uniform(1.2, 8.0, m))[:, None]
    vo = rng.normal(size=(m, 3)) * rng.uniform(0.0, 1.2, (m, 1)) * speed
    vd_min, vd_max = (-0.5 * speed, 0.4 * speed) if vertical else (-math.inf, math.inf)
    if cost == "angle":
        return Problem(v_r, p, vo, r, (speed,), speed, speed, vd_min, vd_max, "angle")
    speeds = (0.5, speed, 9.0)
    return Problem(v_r, p, vo, r, speeds, 0.5, 9.0, vd_min, vd_max, "dv")


def _costs(pr: Problem, v: F64) -> F64:
    """The kernel's cost of each row of v (inf where unsafe)."""
    obs, lim, inside = general._pack(pr)
    assert not inside
    return np.array([compiled._point_cost_kernel(x, y, z, obs, lim) for x, y, z in v.tolist()])


def _reference_costs(pr: Problem, v: F64) -> F64:
    return np.where(general.safe_mask(pr, v), general.cost_of(pr, v), np.inf)


@pytest.mark.parametrize("cost", ["angle", "dv"])
@pytest.mark.parametrize("m", [0, 1, 3, 10])
def test_point_cost_is_safe_mask_and_cost_of(cost: str, m: int) -> None:
    rng = np.random.default_rng(100 + m + (cost == "dv"))
    n_safe = 0
    for _ in range(30):
        pr = _problem(rng, m, cost)
        speed = float(np.linalg.norm(pr.v_robot_m_s))
        v = rng.normal(size=(200, 3))
        if cost == "angle":  # on the speed sphere, where the paper's mode searches
            v *= speed / np.linalg.norm(v, axis=1, keepdims=True)
        else:
            v *= rng.uniform(0.0, 10.0, (200, 1)) / np.linalg.norm(v, axis=1, keepdims=True)
        v[0] = np.nan
        v[1, 1] = np.nan
        if m:
            v[2] = pr.v_obstacle_m_s[0]  # relative velocity zero: clear of that cone
        got, want = _costs(pr, v), _reference_costs(pr, v)
        assert np.array_equal(np.isinf(got), np.isinf(want))
        fin = np.isfinite(want)
        np.testing.assert_allclose(got[fin], want[fin], rtol=1e-12, atol=1e-14)
        assert np.isinf(got[:2]).all()  # NaN rows are unsafe
        n_safe += int(fin.sum())
    assert n_safe > 100  # the comparison saw safe points, not only rejections


def test_pack_flags_a_robot_inside_a_safety_sphere() -> None:
    rng = np.random.default_rng(5)
    pr = _problem(rng, 3, "angle")
    inside = Problem(
        pr.v_robot_m_s, pr.p_rel_m * np.array([[0.1], [1.0], [1.0]]), pr.v_obstacle_m_s,
        np.maximum(pr.radius_m, 1.0), pr.speeds_m_s, pr.speed_min_m_s, pr.speed_max_m_s,
        pr.vd_min_m_s, pr.vd_max_m_s, pr.cost,
    )  # fmt: skip
    if np.linalg.norm(inside.p_rel_m[0]) > inside.radius_m[0]:
        pytest.fail("the test's obstacle 0 should enclose the robot")
    assert general._pack(inside)[2]
    assert not general._pack(pr)[2]
    assert general.search(inside) is None
    assert general.refine(inside, pr.v_robot_m_s) is None


@pytest.mark.parametrize("m", [0, 1, 4])
def test_escape_score_is_clearance_less_the_limit_violation(m: int) -> None:
    # the escape kernel without jitter rounds picks the candidate of the largest score
    no_rounds = np.zeros((0, 64, 3))
    for trial in range(20):
        rng = np.random.default_rng(200 + 100 * m + trial)
        pr = _problem(rng, m, "angle")
        v = rng.normal(size=(100, 3)) * 6.0
        if m:
            v[0] = pr.v_obstacle_m_s[0]  # w = 0: the closest approach is now
        viol = np.maximum(pr.vd_min_m_s - v[:, 2], 0.0) + np.maximum(v[:, 2] - pr.vd_max_m_s, 0.0)
        want = general.clearance(pr, v) - 1e6 * viol
        out = np.empty(3)
        compiled._escape_kernel(
            v, pr.p_rel_m, pr.v_obstacle_m_s, pr.radius_m, pr.vd_min_m_s, pr.vd_max_m_s,
            no_rounds, 1.0, 1.0, out,
        )  # fmt: skip
        k = int(np.flatnonzero((v == out).all(axis=1))[0])
        if m == 0:  # every score is inf: the first is kept
            assert np.isinf(want).all() and k == 0
        else:
            assert want[k] >= want.max() - 1e-9 * max(1.0, abs(float(want.max())))


def test_curve_point_is_eq_1_to_3_in_numpy() -> None:
    rng = np.random.default_rng(300)
    n = 50
    u = rng.normal(size=(n, 3, 3))
    q = rng.normal(size=(n, 3))
    k0 = rng.normal(size=n) * 4.0
    cvo = rng.normal(size=(n, 3))
    sign = np.where(rng.random(n) < 0.5, 1.0, -1.0)
    psi = rng.uniform(-4.0, 4.0, n)
    c, s = np.cos(psi), np.sin(psi)
    uu = u[:, 0] + c[:, None] * u[:, 1] + s[:, None] * u[:, 2]
    qq = q[:, 0] + c * q[:, 1] + s * q[:, 2]
    disc = k0 + qq * qq
    big_s = qq + sign * np.sqrt(np.maximum(disc, 0.0))
    want = cvo - big_s[:, None] * uu
    want[(big_s < 0.0) | (disc < 0.0)] = np.nan
    got = np.array(
        [compiled._curve_point_kernel(u, q, k0, cvo, sign, i, float(psi[i])) for i in range(n)]
    )
    assert np.array_equal(np.isnan(got), np.isnan(want))
    assert np.isnan(got).any() and np.isfinite(got).any()
    np.testing.assert_allclose(got[np.isfinite(want)], want[np.isfinite(want)], rtol=1e-12)


def _grid_costs(pr: Problem) -> F64:
    """Every curve's SAMPLES-point grid and the special points, costed in numpy."""
    lim = general._pack(pr)[1]
    curves = general._Curves.of(pr, lim[5:8])
    t = general._PARAMS0
    c, s = np.cos(t)[None, :, None], np.sin(t)[None, :, None]
    u = curves.u[:, None, 0] + c * curves.u[:, None, 1] + s * curves.u[:, None, 2]
    q = curves.q[:, None, 0] + c[..., 0] * curves.q[:, None, 1] + s[..., 0] * curves.q[:, None, 2]
    disc = curves.k0[:, None] + q * q
    big_s = q + curves.sign[:, None] * np.sqrt(np.maximum(disc, 0.0))
    v = curves.vo[:, None, :] - big_s[..., None] * u
    v[(big_s < 0.0) | (disc < 0.0)] = np.nan
    flat = np.concatenate([general._points(pr, lim[5:8]), v.reshape(-1, 3)])
    return _reference_costs(pr, flat)


@pytest.mark.parametrize("cost", ["angle", "dv"])
def test_search_is_safe_and_no_grid_sample_is_cheaper(cost: str) -> None:
    rng = np.random.default_rng(400 + (cost == "dv"))
    found = 0
    for k in range(60):
        pr = _problem(rng, 1 + k % 6, cost, vertical=k % 3 != 0)
        grid = _grid_costs(pr)
        got = general.search(pr)
        if got is None:
            assert np.isinf(grid).all()
            continue
        found += 1
        assert general.safe_mask(pr, got[None, :])[0]
        assert general.cost_of(pr, got[None, :])[0] <= grid.min() + 1e-12
    assert found >= 30


def test_search_with_no_curves_and_no_points_finds_nothing() -> None:
    obs = np.zeros((0, 8))
    lim = np.array([-1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0])
    out = np.full(3, 7.0)
    empty = compiled._search_kernel(
        np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)),
        np.zeros(0), obs, lim, general._PARAMS0, general._ZOOM_OFFSETS, 2, out,
    )  # fmt: skip
    assert not empty
    assert (out == 7.0).all()


def test_refine_answer_is_safe_and_near_the_hint() -> None:
    rng = np.random.default_rng(500)
    taken = 0
    for k in range(60):
        pr = _problem(rng, 1 + k % 5, "angle")
        glob = general.search(pr)
        if glob is None:
            continue
        hint = glob + rng.normal(size=3) * 0.05
        got = general.refine(pr, hint)
        if got is None:
            continue
        taken += 1
        assert general.safe_mask(pr, got[None, :])[0]
        near = general.WARM_NEAR * max(float(np.linalg.norm(hint)), 1.0)
        assert float(np.linalg.norm(got - hint)) <= near
    assert taken >= 20


def _score(pr: Problem, x: F64) -> F64:
    """The escape's score: smallest clearance less 1e6 x the vertical limits' violation."""
    viol = np.maximum(pr.vd_min_m_s - x[:, 2], 0.0) + np.maximum(x[:, 2] - pr.vd_max_m_s, 0.0)
    return np.asarray(general.clearance(pr, x) - 1e6 * viol, dtype=np.float64)


def _escape_numpy(pr: Problem, cands: F64) -> F64:
    """general.escape's rounds, transcribed in numpy (what the kernel replaced)."""
    speeds = sorted({s for s in pr.speeds_m_s if s >= 0.0})
    sc = _score(pr, cands)
    k = int(np.argmax(sc))
    best, best_s = cands[k], float(sc[k])
    spread = 0.05
    for draw in general._ESCAPE_NORMALS:
        trial = best[None, :] + draw * spread * max(float(np.linalg.norm(best)), 1.0)
        n = np.linalg.norm(trial, axis=1)
        target = np.clip(n, min(speeds), max(speeds))
        trial = trial * (target / np.where(n > 1e-12, n, 1.0))[:, None]
        ts = _score(pr, trial)
        j = int(np.argmax(ts))
        if ts[j] > best_s:
            best, best_s = trial[j], float(ts[j])
        spread *= 0.5
    return np.asarray(best, dtype=np.float64)


@pytest.mark.parametrize("cost", ["angle", "dv"])
def test_escape_equals_its_numpy_transcription(cost: str) -> None:
    rng = np.random.default_rng(600 + (cost == "dv"))
    for k in range(25):
        pr = _problem(rng, 1 + k % 7, cost)
        start = rng.normal(size=3) * 4.0
        got = general.escape(pr, start)
        speed = pr.speeds_m_s[0] if cost == "angle" else None
        n0 = float(np.linalg.norm(start))
        s0 = speed if speed is not None else min(max(n0, pr.speed_min_m_s), pr.speed_max_m_s)
        cands = [start * (s0 / n0)]
        for s in sorted(set(pr.speeds_m_s)):
            fast = np.linalg.norm(pr.v_obstacle_m_s, axis=1) > s
            if fast.any():
                cands.append(
                    escape_tangent(
                        pr.p_rel_m[fast], np.repeat(pr.v_robot_m_s[None], int(fast.sum()), 0),
                        pr.v_obstacle_m_s[fast], np.full(int(fast.sum()), s),
                    )
                )  # fmt: skip
        want = _escape_numpy(pr, np.concatenate([np.reshape(c, (-1, 3)) for c in cands]))
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)
        # and no worse than the start it was given
        first = np.concatenate([np.reshape(c, (-1, 3)) for c in cands])[:1]
        assert _score(pr, got[None, :])[0] >= _score(pr, first)[0]


def test_the_kernels_are_registered() -> None:
    names = {k for k in KERNELS if k.startswith("companion.protection.compiled.")}
    assert names == {
        f"companion.protection.compiled.{n}"
        for n in (
            "_pack_kernel",
            "_curves_kernel",
            "_point_cost_kernel",
            "_curve_point_kernel",
            "_zoom_row_kernel",
            "_search_kernel",
            "_refine_kernel",
            "_clearance_kernel",
            "_escape_kernel",
            "_escape_sines_kernel",
            "_escape_search_kernel",
            "_frames_kernel",
        )
    }


@pytest.mark.parametrize("cost", ["angle", "dv"])
def test_searcher_subsets_are_the_subproblems_searches(cost: str) -> None:
    rng = np.random.default_rng(700 + (cost == "dv"))
    compared = 0
    for k in range(30):
        pr = _problem(rng, 6, cost, vertical=k % 2 == 0)
        if cost == "dv" and k % 3 == 0:  # hovering: the direction is the subset's own
            pr = general._take(pr, range(6))
            pr = Problem(np.zeros(3), *[getattr(pr, f) for f in list(Problem.__slots__)[1:]])
        searcher = general.Searcher(pr)
        for rows in ([2], [4, 1], [0, 3, 5], [5, 4, 3, 2, 1, 0], None):
            got = searcher.search(rows)
            sub = pr if rows is None else general._take(pr, rows)
            want = general.search(sub) if rows is not None else general.Searcher(pr).search()
            assert (got is None) == (want is None)
            if got is not None and want is not None:
                np.testing.assert_array_equal(got, want)
                compared += 1
                assert general.safe_mask(sub, got[None, :])[0]
    assert compared >= 40
