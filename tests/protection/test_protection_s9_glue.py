"""The solver's positional and memoised helpers against what they stand for.

solver._new_problem is general.Problem(...) by keyword; solver._threat_key's one-threat case is
the sorted tuple of the general case (with and without track ids); solver._passed's memo gives
the reason the formula writes, for both modes, also after it forgets (bounded).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from companion.protection import general, solver
from companion.protection.config import ProtectionConfig


def test_new_problem_is_the_dataclass() -> None:
    rng = np.random.default_rng(3)
    p, vo, r = rng.normal(size=(4, 3)), rng.normal(size=(4, 3)), rng.uniform(1, 2, 4)
    v = np.array([3.0, 1.0, 0.0])
    want = general.Problem(
        v_robot_m_s=v, p_rel_m=p, v_obstacle_m_s=vo, radius_m=r, speeds_m_s=(3.0, 4.0),
        speed_min_m_s=0.5, speed_max_m_s=9.0, vd_min_m_s=-1.0, vd_max_m_s=2.0, cost="dv",
    )  # fmt: skip
    got = solver._new_problem(v, p, vo, r, (3.0, 4.0), 0.5, 9.0, -1.0, 2.0, "dv")
    assert type(got) is general.Problem
    for f in dataclasses.fields(general.Problem):
        assert getattr(got, f.name) is getattr(want, f.name), f.name
    with pytest.raises(dataclasses.FrozenInstanceError):
        got.cost = "angle"  # type: ignore[misc]


@pytest.mark.parametrize(
    ("ids", "hot"),
    [((7, 3, 9), [1]), ((None, 3, 9), [0]), ((7, None), [1]), ((7, 3, 9), [2, 0]),
     ((None, 3, None), [2, 1, 0]), ((5,), [0])],
)  # fmt: skip
def test_threat_key_is_the_sorted_ids(ids: tuple[int | None, ...], hot: list[int]) -> None:
    keys = []
    for i in hot:
        tid = ids[i]
        keys.append(-1 - i if tid is None else tid)
    want = tuple(sorted(keys))
    assert solver._threat_key(ids, hot) == want


def _formula(hot: list[int], cfg: ProtectionConfig) -> str:
    turned = "turned" if cfg.mode == "paper" else "changed velocity"
    return f"{turned} to pass obstacle(s) {', '.join(str(i) for i in hot)} on or outside their safety cones"  # noqa: E501


def test_passed_reason_is_the_formula_and_bounded() -> None:
    paper, speed = ProtectionConfig(), ProtectionConfig(mode="speed")
    for n in range(solver._PASSED_MAX + 40):  # past the bound: forgotten, made again
        hot = [n % 7, n]
        for cfg in (paper, speed):
            assert solver._passed(hot, cfg) == _formula(hot, cfg)
            assert solver._passed(hot, cfg) == _formula(hot, cfg)  # (the memo's answer)
        assert len(solver._PASSED) <= solver._PASSED_MAX
    assert solver._passed([], paper) == _formula([], paper)
