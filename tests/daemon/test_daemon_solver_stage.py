"""The daemon's solver stage: the hint carried from scan to scan, the global search it defers
until after the setpoint left (Solver.idle), and the threat-only "what if" check.

Over ten-obstacle scan sequences whose track ids are re-numbered now and then (the threats
"change"), every deferred search must be run by idle() and leave the next scan the global
answer's hint; the verdicts must stay those of a solver that searches at once, up to the warm
answer's accuracy.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from companion.daemon.stages import Solver
from companion.perception.snapshot import PerceptionSnapshot, PerceptionStatus, TrackEstimate
from companion.protection.config import ProtectionConfig
from companion.protection.scenarios import ten_obstacle_sequences
from companion.protection.solver import GLOBAL_EVERY_SCANS, ObstacleEstimate, decide, threatened
from companion.types import PoseSample

CFG = ProtectionConfig()
GROUND_DOWN_M = 0.0
POSITION = np.array([0.0, 0.0, -20.0])  # 20 m above the ground


def _snapshot(v_r: np.ndarray, obs: list[ObstacleEstimate], id_offset: int) -> PerceptionSnapshot:
    eye = np.eye(3)
    tracks = tuple(
        TrackEstimate(
            track_id=i + 1 + id_offset,
            position_ned_m=POSITION + ob.p_rel_ned_m,
            p_rel_ned_m=ob.p_rel_ned_m,
            v_obstacle_ned_m_s=ob.v_obstacle_ned_m_s,
            v_rel_ned_m_s=ob.v_obstacle_ned_m_s - v_r,
            radius_m=ob.radius_m,
            position_cov_m2=0.01 * eye,
            velocity_cov_m2_s2=0.01 * eye,
            covariance=0.01 * np.eye(6),
            age_s=5.0,
            since_update_s=0.0,
            updates=100,
            confident=True,
            static=False,
        )
        for i, ob in enumerate(obs)
    )
    return PerceptionSnapshot(0.0, PerceptionStatus.OK, "", tracks, POSITION, v_r)


def _pose(v_r: np.ndarray) -> PoseSample:
    return PoseSample(0.0, POSITION, v_r, 0.0, 0.0, 0.0)


def _sequences() -> list[list[tuple[np.ndarray, list[ObstacleEstimate]]]]:
    return ten_obstacle_sequences(
        10, 40, 77, CFG, radius_offset_m=-1.5, filler_range_m=(6.0, 30.0),
        filler_radius_m=(0.2, 1.0),
    )  # fmt: skip


def test_idle_runs_the_deferred_search_and_hands_on_its_hint() -> None:
    ran = 0
    for seq in _sequences():
        solver = Solver(CFG, ground_down_m=GROUND_DOWN_M)
        for k, (v_r, obs) in enumerate(seq):
            # every 4th scan the tracks are re-numbered: new threat ids, a deferred search
            snap = _snapshot(v_r, obs, 100 * (k // 4))
            verdict = solver(snap, _pose(v_r))
            tracked = [dataclasses.replace(ob, track_id=t.track_id)
                       for ob, t in zip(obs, snap.tracks, strict=True)]  # fmt: skip
            g = decide(v_r, tracked, 20.0, CFG)
            assert verdict.threat == g.threat
            if verdict.threat and verdict.feasible and g.feasible:
                assert abs(verdict.rotation_deg - g.rotation_deg) <= 0.05
            due = solver._due is not None
            solver.idle()
            assert solver._due is None
            if due:
                ran += 1
                assert solver.hint is not None and g.hint is not None
                assert solver.hint == g.hint  # the global answer's, scans_since_global 0
                assert solver.hint.scans_since_global == 0
    assert ran >= 10, ran


def test_what_if_check_is_threat_only_and_leaves_the_hint() -> None:
    seq = _sequences()[0]
    solver = Solver(CFG, ground_down_m=GROUND_DOWN_M)
    checked = 0
    for v_r, obs in seq[:15]:
        snap = _snapshot(v_r, obs, 0)
        solver(snap, _pose(v_r))
        hint, due = solver.hint, solver._due
        for v in (v_r, -v_r, 0.5 * v_r):
            what_if = solver(snap, _pose(v_r), (float(v[0]), float(v[1]), float(v[2])))
            assert what_if.threat == threatened(v, obs, CFG)
            assert what_if.accel_ned_m_s2 == (0.0, 0.0, 0.0)
            checked += what_if.threat
        assert solver.hint is hint and solver._due is due
    assert checked >= 5


def test_hint_survives_a_scan_without_a_threat_due_a_check() -> None:
    seq = _sequences()[0]
    solver = Solver(CFG, ground_down_m=GROUND_DOWN_M)
    v_r, obs = seq[0]
    first = solver(_snapshot(v_r, obs, 0), _pose(v_r))
    assert first.threat and solver.hint is not None
    hint = solver.hint
    # the same scene, flown away from: no threat, the hint kept for the next threat
    away = -v_r
    clear = solver(_snapshot(away, obs, 0), _pose(away))
    assert not clear.threat
    # kept, due a global search: the next threat scan answers warm and checks it after acting
    assert solver.hint is not None and solver.hint.v_new_ned_m_s == hint.v_new_ned_m_s
    assert solver.hint.scans_since_global >= GLOBAL_EVERY_SCANS
    again = solver(_snapshot(v_r, obs, 0), _pose(v_r))
    assert again.threat
    # a warm answer is due its check (run here, as the daemon does after acting); an exact or
    # searched one needs none: either way the next scan starts from a checked answer
    solver.idle()
    assert solver.hint is not None and solver.hint.scans_since_global == 0


def test_a_threat_coming_back_is_checked_by_a_global_search_after_one_scan() -> None:
    """Two balls side by side ahead: climbing, the answer goes over them; after a few clear
    scans the vehicle comes back descending, where going under is the least rotation. The kept
    hint may give the old basin's answer for one scan; the search it defers fixes the next."""
    obs = [
        ObstacleEstimate(np.array([15.0, 1.5, 0.0]), np.zeros(3), 2.0),
        ObstacleEstimate(np.array([15.0, -2.5, 0.0]), np.zeros(3), 2.0),
    ]
    solver = Solver(CFG, ground_down_m=980.0)  # 1000 m up: no floor in play
    climb, side, descend = (
        np.array([5.0, 0.0, -0.4]),
        np.array([0.0, 5.0, 0.0]),
        np.array([5.0, 0.0, 0.4]),
    )

    def step(v: np.ndarray) -> tuple[float, bool]:
        verdict = solver(_snapshot(v, obs, 0), _pose(v))
        solver.idle()
        return verdict.rotation_deg or 0.0, verdict.threat

    step(climb)
    for _ in range(5):
        assert not step(side)[1]
    tracked = [dataclasses.replace(ob, track_id=i + 1) for i, ob in enumerate(obs)]
    best = decide(descend, tracked, 1000.0, CFG).rotation_deg
    rotations = [step(descend)[0] for _ in range(4)]
    for r in rotations[1:]:
        assert abs(r - best) <= 0.05, (rotations, best)


def test_obstacles_built_once_per_snapshot() -> None:
    # the decision and the "what if" check of one scan share one obstacle list; the next
    # snapshot (a new object, other tracks) gets its own, with its own values
    v_r, obs = _sequences()[0][0]
    solver = Solver(CFG, ground_down_m=GROUND_DOWN_M)
    snap = _snapshot(v_r, obs, 0)
    first = solver._obstacles(snap)
    assert solver._obstacles(snap) is first and len(first) == len(obs)
    assert [o.track_id for o in first] == [t.track_id for t in snap.tracks]
    assert all(o.p_rel_ned_m is t.p_rel_ned_m for o, t in zip(first, snap.tracks, strict=True))
    solver(snap, _pose(v_r))
    solver(snap, _pose(v_r), np.array([1.0, 0.0, 0.0]))
    assert solver._obstacles(snap) is first
    other = _snapshot(v_r, obs[:3], 50)
    second = solver._obstacles(other)
    assert second is not first and [o.track_id for o in second] == [51, 52, 53]
