"""The "what if" check on the decision's assessment against the whole way, bit for bit.

solver.threatened_assessed (assess._any_threat_kernel on decide_assessed's assessment) must
answer what solver.threatened answers for the same obstacles, configuration and velocity, and
both what a direct numpy expression of the threat test answers. Seeded random scenes: many and
one obstacle, none, receding and closing ones, an obstacle at rest relative to the robot, a
velocity not finite or too fast (refused the same way), a configuration with another horizon.
"""

from __future__ import annotations

import numpy as np
import pytest

from companion.errors import LocalUsageError
from companion.protection import assess
from companion.protection.config import ProtectionConfig
from companion.protection.solver import (
    ObstacleArrays,
    decide_assessed,
    decide_fields,
    threatened,
    threatened_assessed,
)


def _numpy_threat(
    p: np.ndarray, vo: np.ndarray, r: np.ndarray, v: np.ndarray, cfg: ProtectionConfig
) -> bool:
    """The threat test written plainly: closest approach within the horizon inside R."""
    rs = r + cfg.robot_radius_m + cfg.margin_m
    w = vo - v
    pw = (p * w).sum(axis=1)
    w2 = (w * w).sum(axis=1)
    t = np.where(w2 > 1e-12, np.maximum(-pw / np.where(w2 > 0, w2, 1.0), 0.0), 0.0)
    t = np.where(pw >= 0.0, 0.0, np.minimum(t, cfg.horizon_s))
    d = np.linalg.norm(p + w * t[:, None], axis=1)
    return bool((d < rs).any())


def _scene(rng: np.random.Generator, m: int) -> ObstacleArrays:
    p = rng.uniform(-30.0, 30.0, (m, 3))
    vo = rng.uniform(-8.0, 8.0, (m, 3))
    r = rng.uniform(0.0, 2.0, m)
    rows = ObstacleArrays.from_rows(p, vo, r, tuple(range(m)))
    assert rows is not None
    return rows


@pytest.mark.parametrize("seed", range(40))
def test_whatif_on_the_assessment_is_the_whole_way(seed: int) -> None:
    rng = np.random.default_rng(seed)
    cfg = ProtectionConfig() if seed % 3 else ProtectionConfig().with_changes(horizon_s=2.5)
    m = int(rng.integers(0, 12)) if seed % 5 else 1
    obstacles = _scene(rng, m)
    v = tuple(rng.uniform(-6.0, 6.0, 3).tolist())
    fields, found = decide_assessed(v, obstacles, 20.0, cfg)
    assert fields == decide_fields(v, obstacles, 20.0, cfg)
    for _ in range(20):
        vw = rng.uniform(-8.0, 8.0, 3)
        if rng.random() < 0.2 and m:
            vw = obstacles.v_obstacle_ned_m_s[0].copy()  # at rest relative to obstacle 0
        got = threatened_assessed(vw, found, cfg)
        assert got == threatened(vw, obstacles, cfg)
        assert got == _numpy_threat(
            obstacles.p_rel_ned_m, obstacles.v_obstacle_ned_m_s, obstacles.radius_m, vw, cfg
        )


def test_both_answers_occur() -> None:
    cfg = ProtectionConfig()
    p = np.array([[10.0, 0.0, 0.0], [0.0, 15.0, 0.0]])
    vo = np.zeros((2, 3))
    rows = ObstacleArrays.from_rows(p, vo, np.array([0.5, 0.5]), (1, 2))
    assert rows is not None
    _, found = decide_assessed((0.0, 3.0, 0.0), rows, None, cfg)
    assert threatened_assessed(np.array([4.0, 0.0, 0.0]), found, cfg)  # head-on at obstacle 1
    assert not threatened_assessed(np.array([-4.0, 0.0, 0.0]), found, cfg)  # away from both
    assert not threatened_assessed((0.0, 0.0, 0.0), found, cfg)  # at rest, both outside


@pytest.mark.parametrize("bad", [(float("nan"), 0.0, 0.0), (2e3, 0.0, 0.0), (1.0, 2.0), "abc"])
def test_whatif_velocity_refused_the_same_way(bad: object) -> None:
    cfg = ProtectionConfig()
    rows = _scene(np.random.default_rng(1), 3)
    _, found = decide_assessed((1.0, 0.0, 0.0), rows, None, cfg)
    with pytest.raises(LocalUsageError) as general:
        threatened(bad, rows, cfg)  # type: ignore[arg-type]
    with pytest.raises(LocalUsageError) as reused:
        threatened_assessed(bad, found, cfg)  # type: ignore[arg-type]
    assert str(reused.value) == str(general.value)


def test_arrays_that_do_not_fit_are_refused() -> None:
    rows = _scene(np.random.default_rng(2), 3)
    _, found = decide_assessed((1.0, 0.0, 0.0), rows, None, ProtectionConfig())
    short = found._replace(table=found.table[:2])
    with pytest.raises(ValueError, match="do not fit"):
        assess.threatened_by(short, (1.0, 0.0, 0.0), 3.0)
