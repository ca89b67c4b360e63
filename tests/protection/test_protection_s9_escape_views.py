"""The escape inside a safety sphere on views of the assessment's rows (general.escape_rows,
as the solver calls it when every obstacle is in reach) gives what general.escape gives on a
Problem of copies of them, bit for bit, and decide() answers with that escape there (seeded
random scenes, warm starts and none)."""

from __future__ import annotations

import numpy as np
import pytest

from companion.protection import assess, general, solver
from companion.protection.config import ProtectionConfig
from companion.protection.solver import ObstacleArrays

CFG = ProtectionConfig()


@pytest.mark.parametrize("seed", range(40))
def test_escape_on_views_is_the_escape_on_copies(seed: int) -> None:
    rng = np.random.default_rng(seed)
    m = int(rng.integers(1, 9))
    p = rng.uniform(-6.0, 6.0, (m, 3))
    p[0] = rng.uniform(-0.3, 0.3, 3)  # the robot inside obstacle 0's safety sphere
    vo = rng.uniform(-5.0, 5.0, (m, 3))
    rows = ObstacleArrays.from_rows(p, vo, rng.uniform(0.2, 1.5, m), tuple(range(m)))
    assert rows is not None
    v_r = tuple(rng.uniform(-4.0, 4.0, 3).tolist())
    found = assess.assess(rows, v_r, CFG)  # type: ignore[arg-type]
    assert found.inside and found.hot
    speed = float(np.linalg.norm(v_r))
    lo, hi = solver.vertical_limits(20.0 if seed % 2 else None, CFG)
    copies = solver._problem(v_r, speed, found, found.reach, lo, hi, CFG)  # type: ignore[arg-type]
    assert not np.shares_memory(copies.p_rel_m, found.pv)
    start = None if seed % 3 else rng.uniform(-4.0, 4.0, 3)
    b = general.escape(copies, start)
    if len(found.reach) == m:
        views = (found.pv[:, 0], found.pv[:, 1], found.table[:, assess.SAFETY_RADIUS])
        a = general.escape_rows(
            *views, np.array(v_r), copies.speeds_m_s, copies.cost, lo, hi, start
        )  # fmt: skip
        assert a.tolist() == b.tolist()
    d = solver.decide(v_r, rows, None, CFG)
    assert not d.feasible and d.reason.startswith("no safe velocity (already inside")
    # (the solver's speed: |v_r| as math.sqrt of the plain sum, which np.linalg.norm may round
    # differently)
    speed = solver._norm(v_r)  # type: ignore[arg-type]
    no_limits = solver._problem(v_r, speed, found, found.reach, -np.inf, np.inf, CFG)  # type: ignore[arg-type]
    assert d.v_new_ned_m_s.tolist() == general.escape(no_limits, None).tolist()
