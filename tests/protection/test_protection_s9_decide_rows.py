"""decide_rows (the daemon's rows, no obstacle objects) against decide_assessed on the
ObstacleArrays of the same rows, field by field and array by array.

Seeded random scenes (none, one and many obstacles, threats and clear ones, strided row views
as perception hands them over, with and without a hint), and the rows decide_rows must leave to
the general way (None): not float64, the wrong shapes, an id too few, a NaN, a negative radius,
a position too far; the robot's velocity and the altitude are refused first, as there.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from companion.errors import LocalUsageError
from companion.protection import assess
from companion.protection.config import ProtectionConfig
from companion.protection.solver import ObstacleArrays, decide_assessed, decide_rows


def _rows(rng: np.random.Generator, m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Perception's layout: p and v_o as column views of (m, 6) states, radii a column."""
    rel = np.empty((m, 6))
    rel[:, :3] = rng.uniform(-25.0, 25.0, (m, 3))
    rel[:, 3:] = rng.uniform(-8.0, 8.0, (m, 3))
    hist = np.empty((m, 4))
    hist[:, 0] = rng.uniform(0.0, 2.0, m)
    return rel[:, 0:3], rel[:, 3:6], hist[:, 0]


def _same(a: Any, b: Any) -> None:
    (fa, sa), (fb, sb) = a, b
    assert fa == fb
    assert np.array_equal(sa.pv, sb.pv) and np.array_equal(sa.table, sb.table)
    assert sa[2:7] == sb[2:7]
    assert np.array_equal(sa.reach_rows, sb.reach_rows)
    assert np.array_equal(sa.hot_rows, sb.hot_rows)


@pytest.mark.parametrize("seed", range(60))
def test_decide_rows_is_decide_assessed_on_the_rows(seed: int) -> None:
    rng = np.random.default_rng(seed)
    cfg = ProtectionConfig() if seed % 4 else ProtectionConfig(mode="speed")
    m = int(rng.integers(0, 10)) if seed % 5 else 1
    p, vo, r = _rows(rng, m)
    ids = list(range(100, 100 + m))
    v = rng.uniform(-6.0, 6.0, 3)
    alt = None if seed % 7 == 0 else 15.0
    obstacles = ObstacleArrays.from_rows(p, vo, r, ids)
    assert obstacles is not None
    want = decide_assessed(v, obstacles, alt, cfg, hint=None, defer_global=True)
    got = decide_rows(v, p, vo, r, ids, alt, cfg, None, True)
    assert got is not None
    _same(got, want)
    hint = want[0].hint
    if hint is not None:  # the next scan, refined around this one's answer
        _same(
            decide_rows(v, p, vo, r, ids, alt, cfg, hint, True),
            decide_assessed(v, obstacles, alt, cfg, hint=hint, defer_global=True),
        )


def _bad_rows() -> list[tuple[str, Any, Any, Any, list[int]]]:
    p, vo, r = _rows(np.random.default_rng(1), 3)
    nan_p = p.copy()
    nan_p[1, 2] = np.nan
    far = p.copy()
    far[0, 0] = 2 * assess.MAX_POSITION_M
    neg = r.copy()
    neg[2] = -0.5
    return [
        ("float32 positions", p.astype(np.float32), vo, r, [1, 2, 3]),
        ("radii as a list", p, vo, r.tolist(), [1, 2, 3]),
        ("positions as lists", p.tolist(), vo, r, [1, 2, 3]),
        ("an id too few", p, vo, r, [1, 2]),
        ("a row too few", p[:2], vo, r, [1, 2, 3]),
        ("one-dimensional rows", p.reshape(-1), vo, r, [1, 2, 3]),
        ("a NaN position", nan_p, vo, r, [1, 2, 3]),
        ("a position too far", far, vo, r, [1, 2, 3]),
        ("a negative radius", p, vo, neg, [1, 2, 3]),
        # (refused by the kernel's signature: its dispatcher's TypeError, no dtype test)
        ("big-endian positions", p.astype(">f8"), vo, r, [1, 2, 3]),
        ("integer radii", p, vo, np.ones(3, dtype=np.int64), [1, 2, 3]),
        ("radii as a column", p, vo, r.reshape(-1, 1), [1, 2, 3]),
        ("one radius, unsized", p, vo, np.array(1.0), [1, 2, 3]),
        ("masked positions", np.ma.masked_array(p, mask=np.zeros_like(p, bool)), vo, r, [1, 2, 3]),
    ]


@pytest.mark.parametrize("case", _bad_rows(), ids=lambda c: c[0])
def test_rows_it_cannot_use_go_the_general_way(case: tuple[str, Any, Any, Any, list[int]]) -> None:
    _, p, vo, r, ids = case
    cfg = ProtectionConfig()
    v = np.array([4.0, 0.5, 0.0])
    assert decide_rows(v, p, vo, r, ids, 15.0, cfg, None, True) is None


def test_velocity_and_altitude_refused_first() -> None:
    p, vo, r = _rows(np.random.default_rng(2), 2)
    cfg = ProtectionConfig()
    with pytest.raises(LocalUsageError, match="v_robot_ned_m_s"):
        decide_rows(np.array([np.nan, 0.0, 0.0]), p, vo, r, [1, 2], 15.0, cfg, None, True)
    with pytest.raises(LocalUsageError, match="altitude_m"):
        decide_rows(np.array([1.0, 0.0, 0.0]), p, vo, r, [1, 2], np.inf, cfg, None, True)
