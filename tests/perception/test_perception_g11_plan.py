"""The speed pass's caches and kernels give the values they replace: points_and_measurements'
plan (the grid's, mount's and configs' numbers in one array) made again whenever one of them
changes, even in place; _segments_kernel's column means as the returns' sums in order;
Perception.snapshot's configuration scalars following its config; StackedTracks of a pool's
rows showing the first k rows, and holding the pool's set while it lives."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import numpy as np
import pytest
from perception_synth import history as _history
from perception_synth import same_measurements as _same_measurements
from perception_synth import same_points as _same_points
from perception_synth import scan as _scan

from companion.autopilot.state import pose_window
from companion.perception.mount import FixedTilt, ScannerMount
from companion.perception.pipeline import Perception, PerceptionConfig
from companion.perception.points import ScanPoints, scan_to_points
from companion.perception.reuse import ArrayPool, carve
from companion.perception.segmentation import (
    SegmentationConfig,
    _segments_kernel,
    points_and_measurements,
    segment_scan,
)
from companion.perception.snapshot import StackedTracks
from companion.perception.timing import BeamTimingModel
from companion.types import PoseSample
from drivers.lms2xx.scan import Scan


def _both(
    scan: Scan,
    mount: ScannerMount,
    poses: Sequence[PoseSample],
    timing: BeamTimingModel,
    extrap: float,
    cfg: SegmentationConfig,
    ground: float | None = None,
) -> ScanPoints:
    """points_and_measurements, checked against the two calls it fuses; its points."""
    got_p, got_m = points_and_measurements(scan, mount, poses, timing, extrap, cfg, ground)
    want_p = scan_to_points(scan, mount, poses, timing, extrap)
    seg_cfg = cfg if ground is None else dataclasses.replace(cfg, ground_down_m=ground)
    _same_points(got_p, want_p)
    _same_measurements(got_m, segment_scan(want_p, seg_cfg))
    return got_p


def test_the_plan_follows_a_mount_frame_changed_in_place() -> None:
    rng = np.random.default_rng(71)
    scan = _scan(rng, 361, 10.0, "plain")
    poses = pose_window(_history(rng, 40, 9.5))
    mount = ScannerMount(position_body_m=(0.1, 0.0, 0.2), tilt=FixedTilt(2.0))
    timing, cfg = BeamTimingModel(), SegmentationConfig()
    first = _both(scan, mount, poses, timing, 0.05, cfg)
    # (the mount is configuration, but its frame is a writable array: a change in place must
    # not leave the previous scan's numbers in use)
    mount.frame_body[3, 2] += 0.5
    moved = _both(scan, mount, poses, timing, 0.05, cfg)
    assert first.beam_index.shape[0] > 0
    assert not np.array_equal(first.points_ned_m, moved.points_ned_m)
    mount.frame_body[0:3] = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    _both(scan, mount, poses, timing, 0.05, cfg)


def test_the_plan_follows_the_extrapolation_limit_the_config_and_the_ground() -> None:
    rng = np.random.default_rng(72)
    received = 10.0
    scan = _scan(rng, 361, received, "plain")
    # poses ending within the scan: how many returns are trusted depends on the limit
    samples = [p for p in _history(rng, 200, received - 0.5) if p.time_s <= received - 0.03]
    poses = pose_window(samples)
    mount = ScannerMount()
    timing = BeamTimingModel(baud=None)
    counts = []
    for extrap in (0.05, 0.0, 0.05, 0.02):
        counts.append(_both(scan, mount, poses, timing, extrap, SegmentationConfig()).n_untimed)
    assert counts[0] == counts[2] and len(set(counts)) > 1
    for cfg in (
        SegmentationConfig(min_points=1),
        SegmentationConfig(min_points=361),
        SegmentationConfig(min_points=10**6),  # (more than any segment: none kept)
        SegmentationConfig(gap_m=0.05, max_segment_m=0.5, range_sigma_m=0.1),
    ):
        for ground in (None, -3.0, 40.0):
            _both(scan, mount, poses, timing, 0.05, cfg, ground)
    _, none_kept = points_and_measurements(
        scan, mount, poses, timing, 0.05, SegmentationConfig(min_points=10**6)
    )
    assert len(none_kept) == 0


@pytest.mark.parametrize("seed", range(8))
def test_segment_rows_hold_the_returns_column_means_summed_in_order(seed: int) -> None:
    rng = np.random.default_rng(730 + seed)
    n = int(rng.integers(1, 60))
    cols = np.zeros((n, 12))
    step = rng.uniform(0.01, 0.12, n)
    step[rng.random(n) < 0.1] = 1.0  # (gaps: several segments)
    cols[:, 0] = np.cumsum(step)  # a line of points
    cols[:, 1] = rng.normal(10.0, 0.05, n)
    cols[:, 2] = rng.normal(-2.0, 0.5, n)  # (all above the ground limit 0)
    cols[:, 3] = rng.uniform(5.0, 15.0, n)
    cols[:, 4:7] = rng.normal(0.0, 1.0, (n, 3))
    cols[:, 7:10] = rng.normal(0.0, 0.1, (n, 3))
    cols[:, 10] = 100.0 + rng.uniform(0.0, 0.01, n)
    cols[:, 11] = np.arange(n)
    if seed % 3 == 0:
        cols[rng.integers(0, n), 3] = np.nan  # (NaN passes through the means)
    seg = np.empty((n, 29))
    per_return = np.empty((2, n, 2))
    starts = np.empty(n + 1, dtype=np.int64)
    occ = np.empty(n, dtype=np.bool_)
    k_n, n_ret = _segments_kernel(
        cols, 0.0, 0.15, 1.5, 0.0087, 4.0, 2, 0.03, seg, per_return, starts, occ
    )
    assert k_n > 0 or n < 2
    starts[k_n] = n_ret
    for s in range(k_n):
        # the segment's returns, found by their north (distinct: a cumulative sum)
        north = per_return[0, starts[s] : starts[s + 1], 0].tolist()
        rows = [int(np.flatnonzero(cols[:, 0] == v)[0]) for v in north]
        means = []
        for col in range(11):
            total = 0.0
            for q in rows:  # (in return order, one addition at a time)
                total += float(cols[q, col])
            means.append(total / len(rows))
        np.testing.assert_array_equal(seg[s, 3:6], means[0:3])  # centroid
        np.testing.assert_array_equal(seg[s, 6:9], means[7:10])  # scanner origin
        np.testing.assert_array_equal(seg[s, 25], means[3])  # mean range
        np.testing.assert_array_equal(seg[s, 22], means[10])  # time


def _tracked(per: Perception, rng: np.random.Generator) -> list[PoseSample]:
    """Forty scans into ``per``; the poses up to the last."""
    samples = _history(rng, 400, 0.0)
    window = samples
    for i in range(40):
        received = 0.2 + i * 0.0133
        window = [s for s in samples if s.time_s <= received + 0.001]
        per.process_scan(_scan(rng, 361, received, "plain"), pose_window(window))
    return window


def test_snapshot_follows_a_replaced_config() -> None:
    rng = np.random.default_rng(74)
    per = Perception([ScannerMount()], PerceptionConfig())
    window = _tracked(per, rng)
    later = window[-1].time_s + 0.1  # beyond the poses by 0.1 s
    assert "no vehicle pose" not in per.snapshot(later, pose_window(window)).reason
    per.config = dataclasses.replace(per.config, pose_timeout_s=0.05)
    assert "no vehicle pose" in per.snapshot(later, pose_window(window)).reason
    per.config = dataclasses.replace(per.config, pose_timeout_s=0.3)
    assert "no vehicle pose" not in per.snapshot(later, pose_window(window)).reason


def test_stacked_tracks_of_pool_rows_show_the_first_rows_and_hold_the_set() -> None:
    pool: ArrayPool[tuple[Any, ...]] = ArrayPool(1)
    made = pool.make(
        8,
        lambda: carve(
            ((8, 6), np.float64), ((8, 6, 6), np.float64), ((8, 2), np.bool_),
            ((8, 4), np.float64),
        ),
    )  # fmt: skip
    # (the set's own views, as Perception.snapshot has them; no reference to the block)
    x, cov, flags, hist = made[1], made[2], made[3], made[4]
    del made
    rng = np.random.default_rng(75)
    x[:] = rng.normal(size=x.shape)
    cov[:] = rng.normal(size=cov.shape)
    flags[:] = rng.random(flags.shape) < 0.5
    hist[:] = rng.uniform(1.0, 2.0, hist.shape)
    hist[:, 3] = 3.0
    k = 3
    assert pool.take(8) is not None  # (free: nothing outside the pool holds the block)
    t = StackedTracks.of_pool_rows([7, 8, 9], x, x, cov, flags, hist, k, 5.0)
    assert len(t) == k and t.state_ned.shape == (k, 6) and t.rel_ned.shape == (k, 6)
    np.testing.assert_array_equal(t.covariance, cov[:k])
    np.testing.assert_array_equal(t.flags, flags[:k])
    np.testing.assert_array_equal(t.radius_m, hist[:k, 0])
    assert t.covariance is not cov and t.flags is not flags  # (new views, not the set's own)
    assert [e.track_id for e in t] == [7, 8, 9]
    assert [e.updates for e in t] == [3, 3, 3]
    np.testing.assert_array_equal(t[2].covariance, cov[2])
    # the set stays taken while the tracks live, whatever is assigned to their attributes
    t.state_ned = np.zeros((k, 6))
    t.rel_ned = np.zeros((k, 6))
    t.radius_m = np.zeros(k)
    assert pool.take(8) is None
    del t
    assert pool.take(8) is not None
