"""Perception.snapshot hands its tracks over stacked (StackedTracks): the rows are what each
track predicted to the snapshot's time gives, nearest first; the TrackEstimate objects built
from them on demand carry those values, and a snapshot keeps them while the tracks move on.
"""

from __future__ import annotations

import numpy as np
from perception_simscan import SimScanner, level_vehicle, run

from companion.perception import (
    FixedTilt,
    Perception,
    PerceptionSnapshot,
    ScannerMount,
    StackedTracks,
    TrackEstimate,
    TrackStatus,
)
from sitl_mock.world import World, box, sphere


def _setup(seed: int) -> tuple[Perception, SimScanner]:
    world = World(
        (
            sphere("a", 0.5, [12.0, 4.0, -10.0], [0.0, -1.0, 0.0]),
            sphere("b", 0.8, [9.0, -3.0, -10.2], [0.5, 0.5, 0.0]),
            sphere("c", 0.4, [15.0, 1.0, -9.8], [-0.5, 0.0, 0.0]),
            box("wall", [0.5, 9.0, 4.0], [20.0, 0.0, -10.0], yaw_rad=0.2),
        ),
        ground_down_m=0.0,
    )
    vehicle = level_vehicle(np.array([0.0, 0.0, -10.0]), np.array([1.0, 0.2, 0.0]))
    sim = SimScanner(world, vehicle, rng=np.random.default_rng(seed))
    return Perception([ScannerMount(tilt=FixedTilt())]), sim


def _snap(per: Perception, sim: SimScanner, t: float) -> PerceptionSnapshot:
    return per.snapshot(t, sim.poses(max(0.0, t - 1.0), t))


def _fields(e: TrackEstimate) -> list[object]:
    return [getattr(e, f) for f in TrackEstimate.__dataclass_fields__]


def _same(a: TrackEstimate, b: TrackEstimate) -> None:
    for x, y in zip(_fields(a), _fields(b), strict=True):
        if isinstance(x, np.ndarray):
            np.testing.assert_array_equal(x, y)
        else:
            assert x == y


def test_rows_are_each_fresh_track_predicted_to_the_snapshot_time_nearest_first() -> None:
    per, sim = _setup(11)
    run(sim, per, 2.0)
    t = 2.01  # between scans: every track is predicted forward
    poses = sim.poses(t - 1.0, t)
    snap = per.snapshot(t, poses)
    assert snap.ok, snap.reason
    tracks = snap.tracks
    assert isinstance(tracks, StackedTracks) and len(tracks) >= 3
    cfg = per.config.tracker
    p_veh, v_veh = snap.vehicle_position_ned_m, snap.vehicle_velocity_ned_m_s
    want = []
    for tr in per.tracker.tracks:
        misses = 0
        for seen in reversed(list(tr.opportunities)):
            if seen:
                break
            misses += 1
        out_of_view = (
            t - tr.last_update_s <= cfg.out_of_view_keep_s and misses <= cfg.out_of_view_max_misses
        )
        if tr.status is TrackStatus.TENTATIVE or (
            t - tr.last_update_s > cfg.stale_after_s and not out_of_view
        ):
            continue
        x, P = tr.at(t, cfg.accel_noise_m2_s3)
        rel = np.concatenate([x[0:3] - p_veh, x[3:6] - v_veh])
        want.append((float(np.linalg.norm(rel[0:3])), tr, x, P, rel))
    want.sort(key=lambda w: w[0])  # stable: as the kernel's insertion sort
    assert tracks.track_ids == [w[1].track_id for w in want]
    for n, (_, tr, x, P, rel) in enumerate(want):
        np.testing.assert_array_equal(tracks.state_ned[n], x)
        np.testing.assert_array_equal(tracks.covariance[n], P)
        np.testing.assert_array_equal(tracks.rel_ned[n], rel)
        np.testing.assert_array_equal(tracks.p_rel_ned_m[n], rel[0:3])
        np.testing.assert_array_equal(tracks.v_obstacle_ned_m_s[n], x[3:6])
        assert tracks.radius_m[n] == tr.radius_m()
        e = tracks[n]
        assert e.track_id == tr.track_id and e.radius_m == tr.radius_m()
        np.testing.assert_array_equal(e.position_ned_m, x[0:3])
        np.testing.assert_array_equal(e.p_rel_ned_m, rel[0:3])
        np.testing.assert_array_equal(e.v_obstacle_ned_m_s, x[3:6])
        np.testing.assert_array_equal(e.v_rel_ned_m_s, rel[3:6])
        np.testing.assert_array_equal(e.position_cov_m2, P[0:3, 0:3])
        np.testing.assert_array_equal(e.velocity_cov_m2_s2, P[3:6, 3:6])
        np.testing.assert_array_equal(e.covariance, P)
        assert (e.age_s, e.since_update_s, e.updates) == (
            t - tr.born_s, t - tr.last_update_s, tr.updates,
        )  # fmt: skip
        sigma_m = float(np.sqrt(max(np.trace(P[0:3, 0:3]), 0.0)))
        assert e.confident == (sigma_m <= cfg.confident_position_sigma_m)
        assert e.static == (float(np.linalg.norm(x[3:6])) < cfg.static_speed_m_s)


def test_sequence_behaviour_and_objects_built_once() -> None:
    per, sim = _setup(12)
    run(sim, per, 1.5)
    tracks = _snap(per, sim, 1.51).tracks
    assert isinstance(tracks, StackedTracks)
    k = len(tracks)
    assert k >= 2 and bool(tracks)
    objs = list(tracks)
    assert len(objs) == k and all(isinstance(e, TrackEstimate) for e in objs)
    assert all(a is b for a, b in zip(objs, tracks, strict=True))  # the same objects again
    assert tracks[0] is objs[0] and tracks[-1] is objs[-1]
    assert tracks[1:] == tuple(objs[1:])
    assert [e.track_id for e in objs] == tracks.track_ids
    assert [e.range_m for e in objs] == sorted(e.range_m for e in objs)
    assert "StackedTracks(" in repr(tracks)


def test_snapshot_keeps_its_values_while_the_tracks_move_on() -> None:
    # two snapshots of the same state: one read at once, one only after more scans
    per, sim = _setup(13)
    run(sim, per, 1.5)
    early, late = _snap(per, sim, 1.51), _snap(per, sim, 1.51)
    at_once = list(early.tracks)
    run(sim, per, 1.0, t0=1.5)
    assert len(late.tracks) == len(at_once) >= 2
    for a, b in zip(at_once, late.tracks, strict=True):
        _same(a, b)
    moved = _snap(per, sim, 2.51).tracks
    assert any(
        not np.array_equal(a.position_ned_m, b.position_ned_m)
        for a, b in zip(at_once, moved, strict=False)
    )


def test_no_fresh_tracks_is_the_empty_tuple() -> None:
    per, sim = _setup(14)
    assert _snap(per, sim, 0.0).tracks == ()
