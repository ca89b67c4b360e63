"""general.escape's candidates built in one kernel (compiled._escape_search_kernel, the tangent
angles' sines by compiled._escape_sines_kernel, numpy's arcsin between) give, bit for bit, what
the numpy assembly of the same candidates gives (written out plainly here: the zero velocity,
the start or the sphere of directions, cone.escape_tangent per speed, one concatenation, then
compiled._escape_kernel)."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from companion.protection import compiled, general
from companion.protection.cone import escape_tangent
from companion.protection.general import Problem

F64 = np.ndarray


def _numpy_escape(pr: Problem, start: F64 | None) -> F64:
    speeds = sorted({s for s in pr.speeds_m_s if s >= 0.0})
    cands = [np.zeros((1, 3))] if 0.0 in speeds else []
    if start is not None:
        n0 = float(np.sqrt(start @ start))
        target0 = min(max(n0, min(speeds)), max(speeds)) if pr.cost == "dv" else speeds[0]
        cands.append(np.asarray(start * (target0 / (n0 if n0 > 1e-12 else 1.0)))[None, :])
    vo_norm = np.linalg.norm(pr.v_obstacle_m_s, axis=1)
    for s in speeds:
        if s > 0.0:
            if start is None:
                cands.append(s * general._ESCAPE_DIRS)
            fast = vo_norm > s
            n = int(np.count_nonzero(fast))
            if n:
                cands.append(
                    escape_tangent(
                        pr.p_rel_m[fast], np.repeat(pr.v_robot_m_s[None], n, 0),
                        pr.v_obstacle_m_s[fast], np.full(n, s),
                    )
                )  # fmt: skip
    v = np.concatenate(cands, axis=0)
    best = np.empty(3)
    compiled._escape_kernel(
        v, pr.p_rel_m, pr.v_obstacle_m_s, pr.radius_m, pr.vd_min_m_s, pr.vd_max_m_s,
        general._ESCAPE_NORMALS, speeds[0], speeds[-1], best,
    )  # fmt: skip
    return best


def _problem(rng: np.random.Generator, m: int, speeds: tuple[float, ...], cost: str) -> Problem:
    v_r = rng.normal(size=3) * 4.0
    p = rng.normal(size=(m, 3)) * 6.0
    # some obstacles faster than the robot (escape tangents), some slower
    vo = rng.normal(size=(m, 3)) * rng.choice([0.5, 3.0, 12.0], size=(m, 1))
    radius = rng.uniform(0.5, 9.0, m)  # often inside a sphere: the escape's case
    vd = sorted(rng.normal(size=2) * 3.0)
    return Problem(
        v_r, p, vo, radius, speeds, min(speeds), max(speeds), vd[0], vd[1], cost
    )  # fmt: skip


def _bits(a: F64) -> bytes:
    return np.asarray(a, dtype=np.float64).tobytes()


@pytest.mark.parametrize("cost", ["angle", "dv"])
def test_escape_is_the_numpy_assembly_bit_for_bit(cost: str) -> None:
    rng = np.random.default_rng(808 + (cost == "dv"))
    for k in range(120):
        m = int(rng.integers(1, 9))
        if cost == "angle":
            speeds: tuple[float, ...] = (float(rng.uniform(0.5, 8.0)),)
        else:  # the speed mode's spheres, sometimes with a hover (0 m/s)
            lo = 0.0 if k % 3 == 0 else float(rng.uniform(0.2, 2.0))
            speeds = tuple(sorted({lo, float(rng.uniform(2.0, 5.0)), float(rng.uniform(5, 9))}))
        pr = _problem(rng, m, speeds, cost)
        start = None if k % 4 == 0 else rng.normal(size=3) * 5.0
        assert _bits(general.escape(pr, start)) == _bits(_numpy_escape(pr, start)), k


def test_escape_edge_cases() -> None:
    rng = np.random.default_rng(9)
    pr = _problem(rng, 3, (4.0,), "angle")
    # a start of zero length, a float32 start, one obstacle, obstacles all slower, all faster
    starts: list[Any] = [np.zeros(3), np.array([1.0, 2.0, 3.0], dtype=np.float32), None]
    for start in starts:
        assert _bits(general.escape(pr, start)) == _bits(_numpy_escape(pr, start))
    one = replace(pr, p_rel_m=pr.p_rel_m[:1], v_obstacle_m_s=pr.v_obstacle_m_s[:1],
                  radius_m=pr.radius_m[:1])  # fmt: skip
    assert _bits(general.escape(one, None)) == _bits(_numpy_escape(one, None))
    for scale in (0.01, 100.0):
        fast = replace(pr, v_obstacle_m_s=pr.v_obstacle_m_s * scale)
        for start in (None, np.ones(3)):
            assert _bits(general.escape(fast, start)) == _bits(_numpy_escape(fast, start))
    hover = Problem(pr.v_robot_m_s, pr.p_rel_m, pr.v_obstacle_m_s, pr.radius_m, (0.0,), 0.0,
                    0.0, pr.vd_min_m_s, pr.vd_max_m_s, "dv")  # fmt: skip
    assert (
        _bits(general.escape(hover, None))
        == _bits(_numpy_escape(hover, None))
        == _bits(np.zeros(3))
    )
    with pytest.raises(ValueError, match="allowed speed"):
        general.escape(Problem(pr.v_robot_m_s, pr.p_rel_m, pr.v_obstacle_m_s, pr.radius_m, (),
                               0.0, 0.0, -1.0, 1.0, "dv"))  # fmt: skip


def test_escape_sines_are_the_numpy_ratio() -> None:
    rng = np.random.default_rng(10)
    vo = rng.normal(size=(7, 3)) * rng.choice([0.0, 1e-13, 1.0, 10.0], size=(7, 1))
    speeds = np.array([0.0, 1e-14, 0.5, 3.0])
    out = np.empty(speeds.shape[0] * 7)
    n = compiled._escape_sines_kernel(vo, speeds, out)
    want = []
    cn = np.linalg.norm(vo, axis=1)
    for s in speeds:
        if s > 0.0:
            f = cn > s
            want.extend(np.clip(s / np.where(cn[f] > 1e-12, cn[f], 1.0), 0.0, 1.0).tolist())
    assert n == len(want)
    assert _bits(out[:n]) == _bits(np.array(want))
    assert compiled._escape_sines_kernel(np.empty((0, 3)), speeds, out) == 0


def test_escape_kernels_refuse_arrays_that_do_not_fit() -> None:
    rng = np.random.default_rng(11)
    pr = _problem(rng, 3, (4.0,), "angle")
    speeds, out = np.array([4.0]), np.empty(3)
    g = np.arcsin(np.full(3, 0.5))
    args: list[Any] = [
        np.empty(0), speeds, general._ESCAPE_DIRS, pr.p_rel_m, pr.v_obstacle_m_s, pr.radius_m,
        pr.v_robot_m_s, g, pr.vd_min_m_s, pr.vd_max_m_s, general._ESCAPE_NORMALS, out,
    ]  # fmt: skip
    n_fast = int((np.linalg.norm(pr.v_obstacle_m_s, axis=1) > 4.0).sum())
    args[7] = g[:n_fast]
    assert compiled._escape_search_kernel(*args)
    for i, bad in ((5, pr.radius_m[:2]), (4, pr.v_obstacle_m_s[:2]), (6, np.zeros(2)),
                   (7, np.zeros(n_fast + 1)), (1, np.empty(0)), (11, np.empty(2)),
                   (3, pr.p_rel_m[:, :2]), (2, np.zeros((4, 2)))):  # fmt: skip
        wrong = list(args)
        wrong[i] = bad
        assert not compiled._escape_search_kernel(*wrong), i
    assert compiled._escape_sines_kernel(np.zeros((2, 2)), speeds, np.empty(2)) == 0
    assert compiled._escape_sines_kernel(np.ones((2, 3)) * 9, speeds, np.empty(1)) == 0
    with pytest.raises(ValueError, match="do not fit"):
        general.escape(replace(pr, radius_m=pr.radius_m[:2]))
