"""The tracker's scan kernel takes its work room from the tracker's buffers (fb, ib's fifth
row, keep's tail) and allocates none; _Rows.keep compacts the rings and deques in place.

What could go wrong: a kernel reading work room it did not write first (a result then depends
on the previous scan's leftovers), a carve-out overlapping another (the costs, the pairs, the
visibility flags), the configuration's numbers in the buffers drifting from the tracker's, or
the in-place compaction leaving another track's entries behind. So: a tracker whose buffers
are poisoned (NaN, garbage ints, True) before every scan decides exactly as a fresh one; a
deletion leaves the kept tracks' rings, deques and state as they were and the rows after them
zero; a reader's x and P of a track keep their values across a deletion."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.typing import NDArray
from perception_synth import SineNod, random_balls, world_scans

from companion.perception.points import ScanPoints
from companion.perception.segmentation import Measurements
from companion.perception.track_rows import _Rows
from companion.perception.tracker import (
    _C_NF,
    _C_NI,
    _FB_HORIZON,
    _FB_WORK,
    Tracker,
    TrackerConfig,
)
from companion.types import PoseSample
from sitl_mock.world import World

F64 = NDArray[np.float64]


def _world(seed: int) -> World:
    balls = random_balls(np.random.default_rng(seed), 6, (6, 14), (-5, 5), (-10.4, -9.6), 3.0)
    return World(balls, ground_down_m=0.0)


def _vehicle(t: float) -> PoseSample:
    return PoseSample(t, np.array([0.4 * t, 0.0, -10.0]), np.array([0.4, 0.0, 0.0]),
                      0.0, 0.0, 0.3 * math.sin(t))  # fmt: skip


def _scans(seed: int, n: int) -> list[tuple[Measurements, ScanPoints]]:
    return world_scans(_world(seed), _vehicle, SineNod(), 0.1, seed, n)


def _poison(tr: Tracker, rng: np.random.Generator) -> None:
    """Every work entry of the tracker's buffers overwritten (the configuration's kept)."""
    ib, fb, keep, _ = tr._buf
    fb[_FB_HORIZON:] = np.nan
    fb[_FB_WORK:] = rng.normal(size=fb.shape[0] - _FB_WORK) * 1e6
    ib[:, :] = rng.integers(-(10**6), 10**6, size=ib.shape)
    ib[4, 0:_C_NI] = tr._cfg_i
    keep[:] = True


def _state(tr: Tracker) -> list[NDArray[np.generic]]:
    rows = tr.rows()
    n = rows.n
    out: list[NDArray[np.generic]] = [a[:n].copy() for a in rows.arrays]
    return out


@pytest.mark.parametrize("seed", [4, 5])
def test_poisoned_work_buffers_decide_as_fresh_ones(seed: int) -> None:
    cfg = TrackerConfig(delete_after_s=0.4, tentative_delete_after_s=0.3)
    fresh, poisoned = Tracker(cfg), Tracker(cfg)
    rng = np.random.default_rng(seed)
    pairs = 0
    for ms, points in _scans(seed, 90):
        _poison(poisoned, rng)
        a = fresh.process_flat(ms, points, points.angle_min_rad, points.angle_max_rad)
        b = poisoned.process_flat(ms, points, points.angle_min_rad, points.angle_max_rad)
        assert a == b
        pairs += len(a) // 2
        for x, y in zip(_state(fresh), _state(poisoned), strict=True):
            np.testing.assert_array_equal(x, y)
        assert fresh._prune_skip[2] == poisoned._prune_skip[2] or (
            math.isnan(fresh._prune_skip[2]) and math.isnan(poisoned._prune_skip[2])
        )
    assert pairs > 100 and fresh.deleted > 0 and fresh.deleted == poisoned.deleted


def test_the_buffers_hold_the_configuration() -> None:
    cfg = TrackerConfig(gate_chi2=9.0, confirm_hits=2, confirm_window=4)
    tr = Tracker(cfg)
    ib, fb, _, _ = tr._buf
    np.testing.assert_array_equal(fb[0:_C_NF], tr._cfg_f)
    np.testing.assert_array_equal(ib[4, 0:_C_NI], [2, 4, cfg.out_of_view_max_misses])
    tr._grow_buffers(100, 100)  # (grown: the configuration copied in again)
    ib, fb, keep, _ = tr._buf
    np.testing.assert_array_equal(fb[0:_C_NF], tr._cfg_f)
    np.testing.assert_array_equal(ib[4, 0:_C_NI], [2, 4, cfg.out_of_view_max_misses])
    assert keep.shape[0] >= 2 * 100 + 2 * 100 + 1


def test_keep_compacts_in_place_and_zeroes_the_rest() -> None:
    rng = np.random.default_rng(7)
    rows = _Rows(8, 4, 6)
    rows.n = 6
    for a in rows.arrays:
        a[:6] = rng.integers(1, 100, size=a[:6].shape)
    before = [a.copy() for a in rows.arrays]
    B, RR, XF, P = rows.B, rows.RR, rows.XF, rows.P
    x_reader, P_reader = rows.X[4], rows.P[4]  # a reader's views of row 4
    x_then, P_then = x_reader.copy(), P_reader.copy()
    version = rows.version
    idx = np.array([0, 2, 4], dtype=np.intp)
    rows.keep(idx)
    assert rows.n == 3 and rows.version == version + 1
    assert rows.B is B and rows.RR is RR  # in place
    assert rows.XF is not XF and rows.P is not P  # new: readers keep their state
    for now, then in zip(rows.arrays, before, strict=True):
        np.testing.assert_array_equal(now[:3], then[idx])
        assert not now[3:].any()
    np.testing.assert_array_equal(x_reader, x_then)
    np.testing.assert_array_equal(P_reader, P_then)
    # the views are of the arrays in use
    assert rows.X.base is rows.XF or rows.X.base is rows.XF.base
    np.testing.assert_array_equal(rows.X[1], before[0][2, 0:6])
