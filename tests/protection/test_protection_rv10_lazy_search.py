"""Adversarial review of solver._search_lazily's compiled loop (assess._lazy_search_kernel,
round 10) against the Python loop (solver._search_lazily_general), bit for bit: 1-12
obstacles, the threats in every order seen (urgency, reversed, shuffled, a subset), altitude
limits tight and loose, robots slow and fast, hovering (the Python loop both ways), and inside
a safety sphere (no search: None both ways)."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from companion.protection import assess, general, solver
from companion.protection.config import ProtectionConfig
from companion.protection.solver import ObstacleArrays


def _scene(
    rng: np.random.Generator, m: int, inside: bool
) -> tuple[ObstacleArrays, tuple[float, float, float]]:
    speed = float(rng.choice([0.3, rng.uniform(1.0, 10.0)]))
    heading = rng.normal(size=3) * np.array([0.4, 0.4, 0.3]) + np.array([1.0, 0.0, 0.0])
    v_r = speed * heading / np.linalg.norm(heading)
    p = np.column_stack(
        [rng.uniform(2.0, 30.0, m), rng.uniform(-10.0, 10.0, m), rng.uniform(-4.0, 4.0, m)]
    )
    if inside:
        p[int(rng.integers(0, m))] = rng.normal(size=3) * 0.2
    towards = -p / np.maximum(np.linalg.norm(p, axis=1), 1e-9)[:, None]
    vo = towards * rng.uniform(0.0, 11.0, m)[:, None] + rng.normal(size=(m, 3)) * 2.0
    rows = ObstacleArrays.from_rows(p, vo, rng.uniform(0.1, 3.0, m), tuple(range(m)))
    assert rows is not None
    return rows, (float(v_r[0]), float(v_r[1]), float(v_r[2]))


@pytest.mark.parametrize("seed", range(8))
def test_compiled_loop_is_the_python_loop(seed: int) -> None:
    rng = np.random.default_rng(77_000 + seed)
    seen: Counter[str] = Counter()
    cfg = ProtectionConfig()
    for k in range(120):
        m = int(rng.integers(1, 13))
        rows, v_r = _scene(rng, m, inside=k % 9 == 0)
        found = assess.assess(rows, v_r, cfg)
        if not found.hot:
            continue
        altitude = [None, float(rng.uniform(0.5, 3.0)), float(rng.uniform(3.0, 40.0))][k % 3]
        vd_min, vd_max = solver.vertical_limits(altitude, cfg)
        pr = solver._problem(v_r, solver._norm(v_r), found, found.reach, vd_min, vd_max, cfg)
        hot = found.hot
        orders = [hot, hot[::-1], [int(i) for i in rng.permutation(hot)], hot[: len(hot) // 2 + 1]]
        for order in orders:
            got = solver._search_lazily(pr, found, order)
            want = solver._search_lazily_general(general.Searcher(pr), found, order)
            assert (got is None) == (want is None), (seed, k, order)
            if got is not None and want is not None:
                assert got.tobytes() == want.tobytes(), (seed, k, order)
            seen["inside" if found.inside else ("none" if want is None else "found")] += 1
    assert seen["found"] > 20 and seen["none"] > 0, seen
    assert seen["inside"] > 0, seen
