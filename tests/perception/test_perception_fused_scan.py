"""The fused per-scan calls give the same bits as the calls they fuse: points_and_measurements
(_points_segments_kernel) as scan_to_points then segment_scan (the ground plane overridden or
not; fixed tilts with the pose window's rows in one call, everything else through the two
functions), and Perception.snapshot (_snapshot_kernel) as position_velocity_at then
_stacked_estimates, on seeded random scans and pose histories: blind codes, NaN and infinite
ranges, sky, one-beam scans, poses starting within the scan, stale poses, no poses."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from numpy.typing import NDArray
from perception_synth import history as _history
from perception_synth import same_measurements as _same_measurements
from perception_synth import same_points as _same_points
from perception_synth import scan as _scan

from companion.autopilot.state import pose_window
from companion.jit import KERNELS
from companion.perception import pipeline
from companion.perception.geometry import position_velocity_at
from companion.perception.mount import FixedTilt, ScannerMount
from companion.perception.pipeline import Perception, PerceptionConfig
from companion.perception.points import ScanPoints, scan_to_points
from companion.perception.reuse import ArrayPool
from companion.perception.segmentation import (
    SegmentationConfig,
    points_and_measurements,
    segment_scan,
)
from companion.perception.snapshot import StackedTracks
from companion.perception.timing import BeamTimingModel
from companion.types import PoseSample

F64 = NDArray[np.float64]


@pytest.mark.parametrize("seed", range(40))
def test_points_and_measurements_are_the_two_calls(seed: int) -> None:
    rng = np.random.default_rng(900 + seed)
    n = [1, 2, 181, 361, 361][seed % 5]
    kind = ["plain", "odd", "sky", "plain"][seed % 4]
    received = 20.0
    scan = _scan(rng, n, received, kind)
    timing = BeamTimingModel(baud=None if seed % 4 == 0 else 500_000, fixed_latency_s=0.001)
    start = received - (0.5 if seed % 5 else 0.012)  # poses covering the scan, or from within
    samples = [] if seed % 11 == 10 else _history(rng, 30, start)
    # the daemon's window (the one-call path), or a plain list (the two functions)
    poses = pose_window(samples) if seed % 3 else samples
    tilt = FixedTilt(float(rng.choice([0.0, 3.0, -5.0])))
    mount = ScannerMount(
        name="front",
        position_body_m=tuple(rng.normal(0.0, 0.3, 3)),
        orientation_rpy_deg=tuple(rng.uniform(-15.0, 15.0, 3)),
        tilt=tilt,
    )
    cfg = SegmentationConfig(ground_down_m=float(rng.uniform(0.0, 3.0)), min_points=1 + seed % 3)
    ground = None if seed % 2 else float(rng.uniform(-2.0, 3.0))
    got_p, got_m = points_and_measurements(scan, mount, poses, timing, 0.05, cfg, ground)
    want_p = scan_to_points(scan, mount, poses, timing, 0.05)
    seg_cfg = cfg if ground is None else dataclasses.replace(cfg, ground_down_m=ground)
    want_m = segment_scan(want_p, seg_cfg)
    _same_points(got_p, want_p)
    _same_measurements(got_m, want_m)
    # twice (the previous scan's grid and directions reused): the same again
    again_p, again_m = points_and_measurements(scan, mount, poses, timing, 0.05, cfg, ground)
    _same_points(again_p, want_p)
    _same_measurements(again_m, want_m)


def test_points_and_measurements_with_another_mount_rotation_recompute_the_directions() -> None:
    rng = np.random.default_rng(5)
    scan = _scan(rng, 361, 10.0, "plain")
    poses = pose_window(_history(rng, 30, 9.5))
    timing = BeamTimingModel()
    cfg = SegmentationConfig()
    for rpy in ((0.0, 0.0, 0.0), (0.0, 0.0, 30.0), (0.0, 0.0, 0.0)):
        mount = ScannerMount(orientation_rpy_deg=rpy)
        got_p, got_m = points_and_measurements(scan, mount, poses, timing, 0.05, cfg)
        want_p = scan_to_points(scan, mount, poses, timing, 0.05)
        _same_points(got_p, want_p)
        _same_measurements(got_m, segment_scan(want_p, cfg))


def test_the_fused_kernels_are_compiled_at_import() -> None:
    names = {k.rsplit(".", 1)[-1] for k in KERNELS if ".perception." in k}
    assert {"_points_segments_kernel", "_snapshot_kernel"} <= names


def _snapshot_plain(per: Perception, now_s: float, poses: list[PoseSample]) -> tuple:  # type: ignore[type-arg]
    """What Perception.snapshot computed before its one call: the two steps."""
    cfg = per.config
    p, v, ok = position_velocity_at(poses, now_s, cfg.pose_timeout_s)
    last_scan_s = max(st.last_accepted_s for st in per._scanners.values())
    keep_s = pipeline.out_of_view_keep_s_at(cfg, now_s, last_scan_s)
    tent, coast, fresh = pipeline._stacked_estimates(
        per.tracker, cfg.tracker, now_s, p, v, None, ArrayPool(1), keep_s
    )
    return p, v, ok, tent, coast, fresh


@pytest.mark.parametrize("seed", range(6))
def test_snapshot_is_position_velocity_at_then_the_stacked_estimates(seed: int) -> None:
    rng = np.random.default_rng(300 + seed)
    mount = ScannerMount(name="front")
    per = Perception([mount], PerceptionConfig())
    samples = _history(rng, 400, 0.0)
    t_end = samples[-1].time_s
    checked = 0
    for i in range(60):
        received = 0.2 + i * 0.0133
        if received > t_end:
            break
        window = [s for s in samples if s.time_s <= received + 0.001]
        scan = _scan(rng, 361, received, "plain")
        per.process_scan(scan, pose_window(window))
        # now: at the poses, or beyond them (stale: not ok), as a window or a plain list
        now = received + (0.0 if i % 4 else 0.5)
        poses = pose_window(window) if i % 2 else window
        per.tracker.prune(now)  # (snapshot prunes first: the plain steps see the same tracks)
        p, v, ok, tent, coast, fresh = _snapshot_plain(per, now, window)
        snap = per.snapshot(now, poses)
        np.testing.assert_array_equal(snap.vehicle_position_ned_m, p)
        np.testing.assert_array_equal(snap.vehicle_velocity_ned_m_s, v)
        assert ("no vehicle pose at the snapshot time" in snap.reason) == (not ok)
        assert (snap.tentative, snap.coasting) == (tent, coast)
        assert len(snap.tracks) == len(fresh)
        if len(fresh):
            got, want = snap.tracks, fresh
            assert isinstance(got, StackedTracks)
            assert isinstance(want, StackedTracks)
            assert got.track_ids == want.track_ids
            for name in ("state_ned", "rel_ned", "covariance", "flags", "radius_m"):
                np.testing.assert_array_equal(getattr(got, name), getattr(want, name))
            checked += 1
    assert checked > 0  # (tracks were confirmed: the fresh rows were compared)


def test_scan_points_views_of_columns_copy_and_pickle_as_plain_scan_points() -> None:
    import copy
    import pickle

    rng = np.random.default_rng(11)
    scan = _scan(rng, 361, 10.0, "plain")
    poses = pose_window(_history(rng, 300, 9.5))  # (covering the scan)
    p = scan_to_points(scan, ScannerMount(), poses, BeamTimingModel(), 0.05)
    assert p.columns is not None and p.points_ned_m.shape[0] > 0
    for name, cols in (
        ("points_ned_m", slice(0, 3)), ("range_m", 3), ("plane_normal_ned", slice(4, 7)),
        ("origin_ned_m", slice(7, 10)), ("time_s", 10),
    ):  # fmt: skip
        view = getattr(p, name)
        assert np.shares_memory(view, p.columns), name
        np.testing.assert_array_equal(view, p.columns[:, cols])
    for other in (copy.copy(p), copy.deepcopy(p), pickle.loads(pickle.dumps(p))):
        assert type(other) is ScanPoints
        _same_points(other, p)
