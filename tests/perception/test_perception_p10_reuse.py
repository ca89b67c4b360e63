"""Reused output arrays (companion.perception.reuse): a set is written again only when no
earlier result views it, and results made in reused arrays are the ones fresh arrays give."""

from __future__ import annotations

import gc

import numpy as np
import pytest
from numpy.typing import NDArray
from perception_synth import history as _history
from perception_synth import same_measurements as _same_measurements
from perception_synth import same_points as _same_points
from perception_synth import scan as _scan

from companion.autopilot.state import pose_window
from companion.perception.mount import FixedTilt, ScannerMount
from companion.perception.pipeline import Perception, PerceptionConfig
from companion.perception.reuse import ArrayPool, carve
from companion.perception.segmentation import (
    Measurements,
    ScanArrays,
    SegmentationConfig,
    points_and_measurements,
)
from companion.perception.snapshot import StackedTracks
from companion.perception.timing import BeamTimingModel

F64 = NDArray[np.float64]


def test_carve_makes_aligned_disjoint_views_of_one_block() -> None:
    block, f, i, b, e = carve(
        ((3, 5), np.float64), ((7,), np.int64), ((2, 3), np.bool_), ((0, 29), np.float64)
    )
    assert block.dtype == np.uint8
    for view, shape, dtype in (
        (f, (3, 5), np.float64), (i, (7,), np.int64), (b, (2, 3), np.bool_),
        (e, (0, 29), np.float64),
    ):  # fmt: skip
        assert view.shape == shape and view.dtype == dtype and view.base is block
        assert view.flags.c_contiguous and view.flags.aligned and view.flags.writeable
        assert view.ctypes.data % 16 == 0
    f[:] = 1.5
    i[:] = -1
    b[:] = True
    assert (f == 1.5).all() and (i == -1).all() and b.all()  # (no overlap: none overwritten)
    assert f.ctypes.data + f.nbytes <= i.ctypes.data and i.ctypes.data + i.nbytes <= b.ctypes.data


def test_a_pool_hands_back_a_set_only_when_nothing_else_refers_to_its_block() -> None:
    pool: ArrayPool[tuple[np.ndarray, ...]] = ArrayPool(2)
    assert pool.take("a") is None

    def new() -> tuple[np.ndarray, ...]:
        return carve(((4,), np.float64), ((2, 3), np.int64))

    made = pool.make("a", new)
    assert pool.take("b") is None  # another key: another shape
    assert pool.take("a") is made  # (the tuple itself is not an outside reference)
    view = made[2][1:, 0]  # a view of the set's view: it refers to the block
    assert view.base is made[0]
    assert pool.take("a") is None
    del view
    assert pool.take("a") is made
    owner = made[0]
    assert pool.take("a") is None  # so does the block itself
    del owner
    assert pool.take("a") is made
    pool.make("b", new)
    pool.make("c", new)  # full: the oldest ("a") dropped
    assert pool.keys == ["b", "c"] and pool.take("a") is None and pool.take("b") is not None
    with pytest.raises(ValueError):
        ArrayPool(0)


@pytest.mark.parametrize("seed", range(6))
def test_points_and_measurements_in_reused_arrays_are_those_of_new_ones(seed: int) -> None:
    rng = np.random.default_rng(4000 + seed)
    timing = BeamTimingModel(fixed_latency_s=0.001)
    mount = ScannerMount(name="front", tilt=FixedTilt(float(rng.choice([0.0, 3.0]))))
    cfg = SegmentationConfig(min_points=1 + seed % 3)
    pool: ArrayPool[ScanArrays] = ArrayPool(2)
    held = []
    for i in range(12):
        n = [181, 181, 361][i % 3]
        scan = _scan(rng, n, 20.0 + 0.02 * i, ["plain", "odd", "sky"][(i + seed) % 3])
        poses = pose_window(_history(rng, 30, 19.5 + 0.02 * i))
        got_p, got_m = points_and_measurements(
            scan, mount, poses, timing, 0.05, cfg, None, None, pool
        )
        want_p, want_m = points_and_measurements(scan, mount, poses, timing, 0.05, cfg)
        _same_points(got_p, want_p)
        _same_measurements(got_m, want_m)
        if rng.random() < 0.4:  # kept by its reader: never written again
            held.append((got_p, got_m, want_p, want_m))
        del got_p, got_m
    gc.collect()
    assert held
    for got_p, got_m, want_p, want_m in held:
        _same_points(got_p, want_p)
        _same_measurements(got_m, want_m)


def test_perception_keeps_the_results_and_snapshots_its_readers_hold() -> None:
    # two Perceptions on the same scans: one whose results are all kept (fresh arrays every
    # time), one whose results are dropped at once (reused arrays): the same numbers, and the
    # kept ones unchanged by the scans after them
    mounts = [ScannerMount(name="front", tilt=FixedTilt(0.0))]
    keeper, dropper = Perception(mounts), Perception(mounts, PerceptionConfig())
    kept = []
    with_tracks = 0
    for i in range(40):
        t = 10.0 + 0.0134 * i
        scan = _scan(np.random.default_rng(i % 5), 181, t, "plain")
        poses = pose_window(_history(np.random.default_rng(1), 60, 9.5))
        a = keeper.process_scan(scan, poses)
        sa = keeper.snapshot(t + 0.001, poses)
        b = dropper.process_scan(scan, poses)
        sb = dropper.snapshot(t + 0.001, poses)
        assert (a.accepted, a.n_points, list(a.pairs)) == (b.accepted, b.n_points, list(b.pairs))
        assert a.points is not None and b.points is not None
        _same_points(a.points, b.points)
        np.testing.assert_array_equal(sa.vehicle_position_ned_m, sb.vehicle_position_ned_m)
        assert len(sa.tracks) == len(sb.tracks)
        if len(sa.tracks):
            with_tracks += 1
            assert isinstance(sa.tracks, StackedTracks) and isinstance(sb.tracks, StackedTracks)
            np.testing.assert_array_equal(sa.tracks.state_ned, sb.tracks.state_ned)
        copies = (a.points.columns.copy(), sa.vehicle_position_ned_m.copy())  # type: ignore[union-attr]
        kept.append((a, sa, copies))
        del b, sb
    assert with_tracks > 10
    # the dropped results' arrays were taken again every scan (one set for each shape), the
    # kept ones' never (new sets, the pools bounded)
    for pool in (dropper._scan_arrays, dropper._snapshot_arrays):
        assert len(set(pool.keys)) == len(pool.keys)
    assert len(keeper._scan_arrays.keys) == 2 and len(keeper._snapshot_arrays.keys) == 3
    for a, sa, (columns, position) in kept:
        assert a.points is not None
        np.testing.assert_array_equal(a.points.columns, columns)
        np.testing.assert_array_equal(sa.vehicle_position_ned_m, position)


def test_arrays_taken_out_of_dropped_results_are_never_written_again() -> None:
    # a reader keeps some arrays of each result (each field a result hands out) and drops the
    # results themselves: the arrays must keep their values while later scans reuse the pools
    mounts = [ScannerMount(name="front", tilt=FixedTilt(0.0))]
    per = Perception(mounts)
    kept: list[tuple[np.ndarray, np.ndarray]] = []  # (array, its values)
    for i in range(40):
        t = 10.0 + 0.0134 * i
        scan = _scan(np.random.default_rng(i % 5), 181, t, "sky" if i % 7 == 6 else "plain")
        poses = pose_window(_history(np.random.default_rng(1), 60, 9.5))
        r = per.process_scan(scan, poses)
        snap = per.snapshot(t + 0.001, poses)
        assert r.points is not None
        arrays: list[object] = [r.points.columns, r.points.beam_index]
        arrays.append(r.points.R_ned_from_scanner_mid)
        arrays.append(r.points.mid_rows)  # type: ignore[attr-defined]  # (the column form's)
        if isinstance(r.measurements, Measurements):
            arrays.extend(r.measurements.rows)
        arrays += [snap.vehicle_position_ned_m, snap.vehicle_velocity_ned_m_s]
        if isinstance(snap.tracks, StackedTracks):
            tr = snap.tracks
            arrays += [tr.state_ned, tr.rel_ned, tr.covariance, tr.flags, tr.radius_m]
        keep = arrays[i % len(arrays)]  # one of them, the rest dropped with the results
        assert isinstance(keep, np.ndarray)
        kept.append((keep, keep.copy()))
        del r, snap, arrays, keep
    for a, values in kept:
        np.testing.assert_array_equal(a, values)
