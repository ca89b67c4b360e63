"""assess._lazy_search_kernel (solver._search_lazily of a moving robot in paper mode, one
call) against the Python loop it replaces there (solver._search_lazily_general over
general.Searcher's subsets), bit for bit.

Seeded random scenes of several obstacles closing on the robot (threats whose searched answer
clears the rest, blocks some of them, or none safe so the whole problem is searched), with and
without altitude limits, threats in urgency order and in another order; speed mode and a
hovering robot keep the Python loop; arrays that do not fit are refused.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence

import numpy as np
import pytest

from companion.protection import assess, general, solver
from companion.protection.config import ProtectionConfig
from companion.protection.solver import ObstacleArrays


def _scene(rng: np.random.Generator, m: int) -> tuple[ObstacleArrays, tuple[float, float, float]]:
    """m obstacles ahead of a robot flying north, most of them coming its way."""
    speed = float(rng.uniform(2.0, 8.0))
    heading = rng.normal(size=3) * np.array([0.3, 0.3, 0.1]) + np.array([1.0, 0.0, 0.0])
    v_r = speed * heading / np.linalg.norm(heading)
    p = np.column_stack(
        [rng.uniform(4.0, 30.0, m), rng.uniform(-8.0, 8.0, m), rng.uniform(-3.0, 3.0, m)]
    )
    towards = -p / np.linalg.norm(p, axis=1)[:, None]
    vo = towards * rng.uniform(0.0, 9.0, m)[:, None] + rng.normal(size=(m, 3)) * 1.5
    rows = ObstacleArrays.from_rows(p, vo, rng.uniform(0.2, 2.5, m), tuple(range(m)))
    assert rows is not None
    return rows, (float(v_r[0]), float(v_r[1]), float(v_r[2]))


def _general(pr: general.Problem, found: assess.Assessment, hot: list[int]) -> tuple[
    np.ndarray | None, int
]:  # fmt: skip
    """The Python loop's answer and how many subsets it searched."""
    searcher = general.Searcher(pr)
    calls = 0
    search = searcher.search

    def counted(rows: Sequence[int] | None = None) -> general.FloatArray | None:
        nonlocal calls
        calls += 1
        return search(rows)

    searcher.search = counted  # type: ignore[method-assign]
    return solver._search_lazily_general(searcher, found, hot), calls


@pytest.mark.parametrize("seed", range(8))
def test_lazy_search_kernel_is_the_python_loop(seed: int) -> None:
    rng = np.random.default_rng(1000 + seed)
    seen: Counter[str] = Counter()
    for k in range(40):
        rows, v_r = _scene(rng, int(rng.integers(2, 9)))
        cfg = ProtectionConfig()
        found = assess.assess(rows, v_r, cfg)
        if not found.hot or found.inside:
            continue
        altitude = None if k % 3 == 0 else float(rng.uniform(3.0, 30.0))
        vd_min, vd_max = solver.vertical_limits(altitude, cfg)
        speed = solver._norm(v_r)
        pr = solver._problem(v_r, speed, found, found.reach, vd_min, vd_max, cfg)
        for hot in (found.hot, found.hot[::-1]):
            got = solver._search_lazily(pr, found, hot)
            want, calls = _general(pr, found, hot)
            assert (got is None) == (want is None)
            if got is not None and want is not None:
                assert np.array_equal(got, want)
            seen["none" if want is None else f"{min(calls, 3)} subsets"] += 1
    # every way through the loop: the threats' answer at once, after adding obstacles, none
    assert seen["1 subsets"] and seen["2 subsets"], seen
    assert sum(seen.values()) >= 40, seen


def test_speed_mode_and_hovering_keep_the_python_loop() -> None:
    rng = np.random.default_rng(7)
    compared = 0
    for _ in range(30):
        rows, v_r = _scene(rng, 5)
        for cfg, v in ((ProtectionConfig(mode="speed"), v_r), (ProtectionConfig(), v_r)):
            found = assess.assess(rows, v, cfg)
            if not found.hot or found.inside:
                continue
            pr = solver._problem(v, solver._norm(v), found, found.reach, -np.inf, np.inf, cfg)
            if cfg.mode == "paper":  # the same problem, the robot hovering
                pr = general.Problem(np.zeros(3), *[getattr(pr, f) for f in pr.__slots__[1:]])
            got = solver._search_lazily(pr, found, found.hot)
            want, _ = _general(pr, found, found.hot)
            assert (got is None) == (want is None)
            if got is not None and want is not None:
                assert np.array_equal(got, want)
                compared += 1
    assert compared >= 10


def test_arrays_that_do_not_fit_are_refused() -> None:
    rows, _ = _scene(np.random.default_rng(3), 4)
    cfg = ProtectionConfig()
    found = assess.assess(rows, (5.0, 0.0, 0.0), cfg)
    pr = solver._problem((5.0, 0.0, 0.0), 5.0, found, list(range(4)), -np.inf, np.inf, cfg)
    s = general.Searcher(pr)
    args = (
        pr.p_rel_m, pr.v_obstacle_m_s, pr.radius_m, pr.v_robot_m_s, s.inside, s.frames,
        s.framed, s.obs, s.lim, np.array([5.0]), -np.inf, np.inf, general._PARAMS0,
        general._ZOOM_OFFSETS, general.ZOOM_LEVELS, found.pv, found.table,
    )  # fmt: skip
    out = np.empty(3)
    # reach of 3 rows for a problem of 4; a threat outside reach; an index beyond the obstacles
    for hot, reach in (([0], [0, 1, 2]), ([3], [0, 1, 2, 1]), ([0], [0, 1, 2, 9])):
        got = assess._lazy_search_kernel(
            *args, np.array(hot, dtype=np.int64), np.array(reach, dtype=np.int64), out
        )
        assert got == -1
    ok = assess._lazy_search_kernel(
        *args, np.array([0], dtype=np.int64), np.arange(4, dtype=np.int64), out
    )
    assert ok in (0, 1)
