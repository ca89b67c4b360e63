"""Tracks that leave the field of view are still obstacles; tracks looked at and not found are not.

A level scanner's plane leaves an obstacle whenever the vehicle climbs, banks or pitches. The
tracker keeps such a track, predicted, for ``out_of_view_keep_s`` after its last update, and the
snapshot presents it (so the solver keeps avoiding it). A track the scans look at and miss more
than ``out_of_view_max_misses`` times goes stale after ``stale_after_s`` as before, and so does
every track while the scans have stopped (a silent scanner looked nowhere).
"""

from __future__ import annotations

import numpy as np
from perception_simscan import SimScanner

from companion.perception import Perception, PerceptionConfig, ScannerMount, TrackerConfig
from companion.types import PoseSample
from sitl_mock.world import World, sphere

BALL_START = np.array([20.0, 0.0, -10.0])
BALL_VELOCITY = np.array([0.0, 1.0, 0.0])
CLIMB_START_S, CLIMB_M_S, CLIMB_END_S = 1.0, 2.0, 1.75  # 1.5 m up: the plane passes above


def _climbing(t: float) -> PoseSample:
    """Hovering at 10 m, climbing 1.5 m from 1.0 s to 1.75 s, then hovering again."""
    up = CLIMB_M_S * min(max(t - CLIMB_START_S, 0.0), CLIMB_END_S - CLIMB_START_S)
    climbing = CLIMB_START_S <= t < CLIMB_END_S
    v = np.array([0.0, 0.0, -CLIMB_M_S if climbing else 0.0])
    return PoseSample(t, np.array([0.0, 0.0, -10.0 - up]), v, 0.0, 0.0, 0.0)


def _hovering(t: float) -> PoseSample:
    return PoseSample(t, np.array([0.0, 0.0, -10.0]), np.zeros(3), 0.0, 0.0, 0.0)


def _fly(per: Perception, sim: SimScanner, t0: float, t1: float, rate_hz: float = 37.5) -> float:
    """Scans from t0 to t1; the last scan's time."""
    t = t0
    k = 0
    while t0 + k / rate_hz <= t1:
        t = t0 + k / rate_hz
        per.process_scan(sim.scan(t), sim.poses(max(0.0, t - 1.0), t))
        k += 1
    return t


def _ball() -> World:
    return World((sphere("ball", 0.6, BALL_START, BALL_VELOCITY),), ground_down_m=0.0)


def _truth(t: float) -> np.ndarray:
    return BALL_START + BALL_VELOCITY * t


def _snapshot(per: Perception, sim: SimScanner, t: float):  # type: ignore[no-untyped-def]
    return per.snapshot(t, sim.poses(max(0.0, t - 1.0), t))


def test_a_track_the_plane_climbed_away_from_is_presented_predicted_until_the_keep() -> None:
    per = Perception([ScannerMount()])
    cfg = per.config.tracker
    sim = SimScanner(_ball(), _climbing)
    _fly(per, sim, 0.0, 0.95)
    seen = _snapshot(per, sim, 0.95).tracks
    assert len(seen) == 1, "the ball is tracked before the climb"
    # the climb takes the plane 1.5 m above the ball's centre (radius 0.6): no echo after it
    last = _fly(per, sim, 1.0, 3.5)
    snap = _snapshot(per, sim, last)
    assert snap.ok, snap.reason
    assert len(snap.tracks) == 1, "the ball left the plane, not the world"
    est = snap.tracks[0]
    assert est.since_update_s > cfg.stale_after_s + 1.0  # not updated: predicted
    # its prediction follows the ball east (1 m/s: 2.3 m since its last update), within the
    # bias of a cut near the ball's top (the centre is put one cut radius behind the near side)
    np.testing.assert_allclose(est.position_ned_m[:2], _truth(last)[:2], atol=0.5)
    # beyond the keep it is neither presented nor kept
    last = _fly(per, sim, 3.5 + 1 / 37.5, 1.0 + cfg.out_of_view_keep_s + 0.3)
    snap = _snapshot(per, sim, last)
    assert snap.tracks == () and per.tracker.tracks == []


def test_without_the_keep_the_same_track_goes_stale() -> None:
    # the behaviour before out-of-view tracks were kept: counted as gone after stale_after_s
    cfg = PerceptionConfig(tracker=TrackerConfig(out_of_view_keep_s=0.0))
    per = Perception([ScannerMount()], cfg)
    sim = SimScanner(_ball(), _climbing)
    last = _fly(per, sim, 0.0, 3.5)
    snap = _snapshot(per, sim, last)
    assert snap.ok and snap.tracks == () and snap.coasting + len(per.tracker.tracks) <= 1


def _hovering_with_the_ball_tracked() -> tuple[Perception, TrackerConfig, SimScanner, float]:
    """(perception, its tracker config, the scanner, the last scan's time): the ball tracked
    from a hovering vehicle for 0.95 s."""
    per = Perception([ScannerMount()])
    sim = SimScanner(_ball(), _hovering)
    last = _fly(per, sim, 0.0, 0.95)
    assert len(_snapshot(per, sim, last).tracks) == 1
    return per, per.config.tracker, sim, last


def test_a_track_looked_at_and_not_found_is_not_kept_out_of_view() -> None:
    per, cfg, sim, last = _hovering_with_the_ball_tracked()
    sim.world = World((), ground_down_m=0.0)  # gone, where the plane still looks
    last = _fly(per, sim, 1.0, 1.0 + cfg.stale_after_s + 0.2)
    snap = _snapshot(per, sim, last)
    assert snap.ok and snap.tracks == () and snap.coasting == 1  # missed: stale, not presented
    last = _fly(per, sim, last + 1 / 37.5, 1.0 + cfg.delete_after_s + 0.1)
    assert per.tracker.tracks == []  # deleted after delete_after_s, not out_of_view_keep_s


def test_while_the_scans_stop_no_track_is_out_of_view() -> None:
    per, cfg, sim, last = _hovering_with_the_ball_tracked()
    # no scan since: not a scan that looked away, so the track goes stale and is deleted
    snap = _snapshot(per, sim, last + cfg.stale_after_s + 0.1)
    assert not snap.ok and snap.tracks == () and snap.coasting == 1
    per.tracker.prune(last + cfg.delete_after_s + 0.1)
    assert per.tracker.tracks == []
