"""warm.tangent_or_warm (the threats' own tangents, then the exact warm answer, in one kernel
call) against the two calls it replaced in the solver (assess.first_tangent, then
warm.warm_answer), bit for bit: ten-obstacle encounter sequences at 75 scans/s with each scan's
hint the last decision's (the solver's case), random hints, altitude limits, no hint."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from companion.protection import assess, general, warm
from companion.protection.config import ProtectionConfig
from companion.protection.scenarios import ten_obstacle_sequences
from companion.protection.solver import decide

CFG = ProtectionConfig()
Vec = tuple[float, float, float]


def _check(v_r: Vec, found: assess.Assessment, lo: float, hi: float, hint: Vec | None) -> int:
    """tangent_or_warm's answer is the two calls'; returns its kind."""
    speed = float(np.sqrt(v_r[0] ** 2 + v_r[1] ** 2 + v_r[2] ** 2))
    near = 0.0 if hint is None else general.WARM_NEAR * max(float(np.linalg.norm(hint)), 1.0)
    kind, n, v = warm.tangent_or_warm(
        v_r, speed, found.pv, found.table, found.hot_rows, found.reach_rows, lo, hi, hint, near
    )
    first = assess.first_tangent(found, found.hot, v_r, speed, lo, hi)
    if first is not None:
        assert kind == 1 and (found.hot[n], v) == first
        return kind
    if hint is None:
        assert kind == 3
        return kind
    answer, applies = warm.warm_answer(
        v_r, speed, found.pv, found.table, found.reach_rows, lo, hi, hint, near
    )
    assert kind == (2 if answer is not None else 0 if applies else -1)
    if answer is not None:
        assert v == answer
    return kind


@pytest.mark.parametrize("seed", [909, 5, 77])
def test_tangent_or_warm_is_the_two_calls(seed: int) -> None:
    rng = np.random.default_rng(seed)
    kinds: Counter[int] = Counter()
    seqs = ten_obstacle_sequences(
        6, 25, seed, CFG, radius_offset_m=-1.5, filler_range_m=(6.0, 30.0),
        filler_radius_m=(0.2, 1.0),
    )  # fmt: skip
    for seq in seqs:
        hint = None
        for v_arr, obs in seq:
            a, b, c = v_arr.tolist()
            v_r: Vec = (a, b, c)
            found = assess.assess(obs, v_r, CFG)
            d = decide(v_r, obs, None, CFG, hint=hint)
            if found.hot and len(obs) > 1:
                v_h: Vec | None = None if hint is None else hint.v_new_ned_m_s
                lo, hi = [(-np.inf, np.inf), (-1.0, 0.5), (-0.1, 0.1)][int(rng.integers(3))]
                kinds[_check(v_r, found, lo, hi, v_h)] += 1
                kinds[_check(v_r, found, -np.inf, np.inf, None)] += 1
                far = tuple((np.array(v_r) + rng.normal(0.0, 1.0, 3)).tolist())
                kinds[_check(v_r, found, -np.inf, np.inf, far)] += 1  # type: ignore[arg-type]
            hint = d.hint
    assert kinds[1] and kinds[3]
    if seed == 909:
        assert kinds[2] and kinds[0] + kinds[-1]
