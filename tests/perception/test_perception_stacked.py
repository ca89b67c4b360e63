"""The tracker reads measurements stacked and keeps the tracks' state stacked:

- segment_scan returns ``Measurements``: the stacked arrays, with the Measurement objects built
  from the same rows only when asked for; a list of Measurement objects stacks to the same
  arrays (MeasurementArrays.of), so both feed the tracker identically.
- ``arcs_of`` (the tracker's arc fits of some measurements, any order) equals
  ``measurement_arcs`` of those measurements' objects.
- ``Tracker.stacked_state``: the tracks' x and P are its rows; a track added, deleted or given
  a new array is restacked, and the update writes its result into the rows.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.typing import NDArray
from perception_simscan import ANGLES_361, SimScanner
from perception_synth import SineNod

from companion.perception import BeamTimingModel, Perception, PerceptionConfig, ScannerMount
from companion.perception.points import ScanPoints, scan_to_points
from companion.perception.segmentation import (
    ARC_MIN_POINTS,
    ARC_SIGMA_M,
    Measurement,
    MeasurementArrays,
    Measurements,
    SegmentationConfig,
    _fit_arcs_kernel,
    arcs_of,
    measurement_arcs,
    segment_scan,
)
from companion.perception.tracker import Track, Tracker
from companion.types import PoseSample
from sitl_mock.world import World, box, sphere

F64 = NDArray[np.float64]
NOD_RAD = math.radians(4.0)


def _vehicle(t: float) -> PoseSample:
    return PoseSample(t, np.array([1.0 * t, 0.2 * t, -10.0]), np.array([1.0, 0.2, 0.0]),
                      0.02, -0.03, 0.3)  # fmt: skip


def _world() -> World:
    return World(
        (
            sphere("a", 0.5, [12.0, 4.0, -10.0], [0.0, -1.0, 0.0]),
            sphere("b", 0.8, [9.0, -3.0, -10.2], [0.5, 0.5, 0.0]),
            sphere("c", 0.4, [15.0, 1.0, -9.8], [-0.5, 0.0, 0.0]),
            box("wall", [0.5, 9.0, 4.0], [20.0, 0.0, -10.0], yaw_rad=0.2),
        ),
        ground_down_m=0.0,
    )


def _sim(seed: int, nod: bool) -> SimScanner:
    return SimScanner(
        _world(),
        _vehicle,
        tilt_at=(lambda t: NOD_RAD * math.sin(2 * math.pi * t)) if nod else (lambda t: 0.0),
        dropout_rate=0.02,
        rng=np.random.default_rng(seed),
        angles_rad=ANGLES_361.copy(),
    )


def _mount(nod: bool) -> ScannerMount:
    return ScannerMount(tilt=SineNod(NOD_RAD)) if nod else ScannerMount()


def _scans(seed: int, nod: bool, n: int) -> list[tuple[Measurements, ScanPoints, PoseSample]]:
    """(measurements, points, last pose) of n scans at 37.5 scans/s."""
    sim, mount = _sim(seed, nod), _mount(nod)
    timing = BeamTimingModel(baud=500_000)
    out = []
    for k in range(n):
        t = 0.5 + k / 37.5
        poses = sim.poses(t - 1.0, t)
        points = scan_to_points(sim.scan(t), mount, poses, timing)
        out.append((segment_scan(points, SegmentationConfig()), points, poses[-1]))
    return out


def _fields(m: Measurement) -> list[object]:
    return [getattr(m, f) for f in Measurement.__dataclass_fields__]


@pytest.mark.parametrize("nod", [False, True])
def test_measurement_objects_are_views_of_the_stacked_rows(nod: bool) -> None:
    checked = 0
    for ms, points, _ in _scans(3, nod, 12):
        arr = ms.arrays
        n = len(ms)
        assert n == arr.time_s.shape[0] == arr.ne_offsets.shape[0] - 1
        objs = list(ms)
        assert ms[0:n] == objs and list(ms) == objs  # built once: the same objects again
        assert all(a is b for a, b in zip(objs, ms, strict=True))
        assert ms == objs and ms == tuple(objs) and (ms == objs[:-1]) == (n == 0)
        off = arr.ne_offsets.tolist()
        for j, m in enumerate(objs):
            assert m.scanner == points.scanner
            assert m.time_s == arr.time_s[j] and m.radius_m == arr.radius_m[j]
            assert m.down_min_m == arr.down_min_m[j] and m.down_max_m == arr.down_max_m[j]
            assert m.occluded == bool(arr.occluded[j])
            assert m.n_points == off[j + 1] - off[j]
            np.testing.assert_array_equal(m.center_ned_m, arr.center_ned_m[j])
            np.testing.assert_array_equal(m.horizontal_cov_m2, arr.horizontal_cov_m2[j])
            np.testing.assert_array_equal(m.points_ne_m, arr.points_ne_m[off[j] : off[j + 1]])
            np.testing.assert_array_equal(m.points_uv_m, arr.points_uv_m[off[j] : off[j + 1]])
            checked += 1
        # Stacking the objects again (a hand-made list) gives the same arrays.
        again = MeasurementArrays.of(objs)
        for name in MeasurementArrays._fields:
            a, b = getattr(again, name), getattr(arr, name)
            if name in ("points_ne_m", "points_uv_m"):
                b = b[: int(arr.ne_offsets[-1])]  # (segment_scan's buffer has spare rows)
            np.testing.assert_array_equal(a, b, err_msg=name)
    assert checked > 30


def test_stacking_measurements_without_returns() -> None:
    ms = _scans(4, False, 3)[-1][0]
    objs = list(ms)
    assert len(objs) >= 2
    bare = [
        Measurement(
            m.time_s,
            m.center_ned_m,
            m.horizontal_cov_m2,
            m.radius_m,
            m.n_points,
            m.scanner,
            m.range_m,
            m.down_min_m,
            m.down_max_m,
        )
        for m in objs[:2]
    ]
    arr = MeasurementArrays.of([bare[0], objs[1], bare[1]])
    assert arr.ne_offsets.tolist() == [0, 0, objs[1].n_points, objs[1].n_points]
    np.testing.assert_array_equal(arr.points_ne_m, objs[1].points_ne_m)
    los = objs[1].los_ned
    assert los is not None
    np.testing.assert_array_equal(arr.los_ne, np.vstack([np.zeros(2), los[0:2], np.zeros(2)]))
    empty = MeasurementArrays.of(())
    assert empty.ne_offsets.tolist() == [0] and empty.points_ne_m.shape == (0, 2)
    points = _scans(4, False, 1)[0][1]
    assert segment_scan(points, SegmentationConfig(ground_down_m=-100.0)) == []


@pytest.mark.parametrize("seed", range(6))
def test_arcs_of_equals_measurement_arcs_of_the_objects(seed: int) -> None:
    rng = np.random.default_rng(seed)
    tried = 0
    for ms, _, _ in _scans(10 + seed, True, 6):
        n = len(ms)
        for size in {0, 1, n // 2, n}:
            which = rng.permutation(n)[:size].astype(np.int64)
            got_r, got_var = arcs_of(ms.arrays, which)
            want_r, want_var = measurement_arcs([ms[j] for j in which.tolist()])
            np.testing.assert_array_equal(got_r, want_r)
            np.testing.assert_array_equal(got_var, want_var)
            tried += int(np.isfinite(want_r).sum())
    assert tried > 10  # fits that gave a radius were compared, not only NaN


@pytest.mark.parametrize("seed", range(4))
def test_one_segment_arc_fits_equal_the_batched_fits(seed: int) -> None:
    # The tracker's update kernel fits each sphere-like pair's arc on that segment's returns
    # alone (_fit_arcs_kernel of one segment): the numbers of the scan's batched fits.
    tried = 0
    for ms, _, _ in _scans(10 + seed, True, 6):
        arr = ms.arrays
        n = len(ms)
        want_r, want_var = arcs_of(arr, np.arange(n, dtype=np.int64))
        for j in range(n):
            a, e = int(arr.uv_offsets[j]), int(arr.uv_offsets[j + 1])
            r, var = np.full(1, np.nan), np.full(1, np.nan)
            _fit_arcs_kernel(
                arr.points_uv_m[a:e, 0], arr.points_uv_m[a:e, 1], np.zeros(1, np.int64),
                np.ones(1, np.bool_), ARC_MIN_POINTS, ARC_SIGMA_M, r, var,
            )  # fmt: skip
            np.testing.assert_array_equal(r, want_r[j : j + 1])
            np.testing.assert_array_equal(var, want_var[j : j + 1])
            tried += int(np.isfinite(r[0]))
    assert tried > 10  # fits that gave a radius were compared, not only NaN


@pytest.mark.parametrize("nod", [False, True])
def test_tracker_fed_objects_equals_tracker_fed_stacked(nod: bool) -> None:
    """The pipeline's path (segment_scan's arrays) and the hand-made one (a list of objects,
    stacked by MeasurementArrays.of) give bit-identical tracks and associations."""
    a, b = Tracker(), Tracker()
    sphere_like = 0
    for ms, points, _ in _scans(5, nod, 60):
        pa = a.process(ms, points)
        pb = b.process(list(ms), points)
        assert pa == pb
        assert [t.track_id for t in a.tracks] == [t.track_id for t in b.tracks]
        for ta, tb in zip(a.tracks, b.tracks, strict=True):
            np.testing.assert_array_equal(ta.x, tb.x)
            np.testing.assert_array_equal(ta.P, tb.P)
            assert (ta.time_s, ta.band_lo_m, ta.band_hi_m, ta.radius_m()) == (
                tb.time_s, tb.band_lo_m, tb.band_hi_m, tb.radius_m(),
            )  # fmt: skip
            sphere_like += ta.band_hi_m - ta.band_lo_m > 0.3
    assert len(a.tracks) >= 3
    assert (sphere_like > 0) == nod  # the nodding run had bands tall enough for arc fits


def _track(rng: np.random.Generator, track_id: int) -> Track:
    A = rng.normal(size=(6, 6))
    return Track(track_id, rng.normal(size=6), A @ A.T + np.eye(6), 0.0, 0.0, 0.0)


def test_stacked_state_rows_are_the_tracks_arrays() -> None:
    rng = np.random.default_rng(1)
    tr = Tracker()
    X, P = tr.stacked_state()
    assert X.shape == (0, 6) and P.shape == (0, 6, 6)
    tr.tracks = [_track(rng, i) for i in range(4)]
    want_x = [t.x.copy() for t in tr.tracks]
    X, P = tr.stacked_state()
    np.testing.assert_array_equal(X, np.array(want_x))
    assert all(np.shares_memory(t.x, X) and np.shares_memory(t.P, P) for t in tr.tracks)
    assert tr.stacked_state()[0] is X  # unchanged tracks: not stacked again
    tr.tracks[2].x[0] = 99.0  # written in place: the stack is the track's array
    assert tr.stacked_state()[0][2, 0] == 99.0
    tr.tracks[1].x = np.full(6, 7.0)  # a new array: stacked again, with it
    X2, _ = tr.stacked_state()
    assert X2 is not X and X2[1].tolist() == [7.0] * 6 and X2[2, 0] == 99.0
    del tr.tracks[0]  # deleted
    tr.tracks.append(_track(rng, 9))  # and added: same count, other tracks
    X3, P3 = tr.stacked_state()
    assert X3.shape == (4, 6)
    for k, t in enumerate(tr.tracks):
        np.testing.assert_array_equal(X3[k], t.x)
        np.testing.assert_array_equal(P3[k], t.P)


def test_update_writes_into_the_rows() -> None:
    """A matched track's new state lands in its rows (the arrays it holds), the others'
    rows stay as they were, as when each update handed the track new arrays."""
    per = Perception([ScannerMount()], PerceptionConfig(timing=BeamTimingModel(baud=500_000)))
    sim = _sim(7, False)
    updated = 0
    for k in range(30):
        t = 0.5 + k / 37.5
        poses = sim.poses(t - 1.0, t)
        tracker = per.tracker
        before = {tr.track_id: (tr.x, tr.x.copy(), tr.updates) for tr in tracker.tracks}
        per.process_scan(sim.scan(t), poses)
        X, P = tracker.stacked_state()
        for i, tr in enumerate(tracker.tracks):
            np.testing.assert_array_equal(X[i], tr.x)
            np.testing.assert_array_equal(P[i], tr.P)
            if tr.track_id in before:
                _, x_was, n_was = before[tr.track_id]
                if tr.updates == n_was:
                    np.testing.assert_array_equal(tr.x, x_was)  # not matched: unchanged
                else:
                    updated += 1
                    assert not np.array_equal(tr.x, x_was)
    assert updated > 20


def test_scan_points_carry_the_angle_extremes() -> None:
    sim, mount = _sim(2, False), _mount(False)
    angles = np.radians(np.arange(40, 141) * 1.0)  # a 100-degree window
    sim.angles_rad = angles
    scan = sim.scan(0.5)
    points = scan_to_points(scan, mount, sim.poses(-0.5, 0.5), BeamTimingModel(baud=500_000))
    assert points.angle_min_rad == float(angles.min())
    assert points.angle_max_rad == float(angles.max())
    assert points.scanner == mount.name and points.n_beams == angles.shape[0]
    assert points.columns is not None
    np.testing.assert_array_equal(points.points_ned_m, points.columns[:, 0:3])
    np.testing.assert_array_equal(points.time_s, points.columns[:, 10])


def test_positional_constructor_makes_what_the_init_makes() -> None:
    from companion.perception.slots import positional_constructor
    from companion.perception.snapshot import PerceptionSnapshot, PerceptionStatus

    new = positional_constructor(PerceptionSnapshot)
    p, v = np.zeros(3), np.ones(3)
    args = (1.5, PerceptionStatus.UNKNOWN, "why", (), p, v, 2, 3)
    got, want = new(*args), PerceptionSnapshot(*args)
    assert type(got) is PerceptionSnapshot
    assert [getattr(got, f) for f in PerceptionSnapshot.__dataclass_fields__] == list(args)
    assert got.vehicle_position_ned_m is p and got == want
    with pytest.raises(ValueError):
        new(*args[:-1])  # every field, by position: a missing one is refused
