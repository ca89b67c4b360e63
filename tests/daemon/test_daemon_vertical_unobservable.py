"""With only fixed scanners the solver does not believe the tracks' vertical velocities.

A random crossing (`selfprotect encounters --mount body`, crossing-126, session 25) collided: the
tracker's vertical velocity of the ball, from the sphere-cut height as the vehicle pitched,
swung between -1.5 and +1 m/s; the solver predicted the ball passing metres above, called the
course clear, handed back, and the mission flew into it. The stage now takes such obstacles at
the height they were seen, moving vertically with the vehicle (Solver.vertical_velocity_observable,
False when config.heights_observable is).
"""

from __future__ import annotations

import numpy as np

from companion.config import config_from_mapping
from companion.daemon.stages import Solver, build_stages
from companion.perception.snapshot import PerceptionSnapshot, PerceptionStatus, StackedTracks
from companion.protection.config import ProtectionConfig

POSITION = np.array([0.0, 0.0, -10.0])
V_VEHICLE = np.array([5.0, 0.0, 0.0])


def _snapshot(v_obstacle: np.ndarray) -> PerceptionSnapshot:
    # a ball 20 m ahead at the vehicle's height, closing head-on
    p = np.array([[20.0, 0.0, 0.0]])
    v = v_obstacle.reshape(1, 3)
    tracks = StackedTracks(
        [1], np.hstack([POSITION + p, v]), np.hstack([p, v - V_VEHICLE]),
        np.tile(0.01 * np.eye(6), (1, 1, 1)), np.ones((1, 2), dtype=np.bool_), [0.6], 0.0,
        [(-10.5, -9.5, 100)],
    )  # fmt: skip
    return PerceptionSnapshot(0.0, PerceptionStatus.OK, "", tracks, POSITION, V_VEHICLE.copy())


def test_a_climb_the_plane_cannot_see_does_not_clear_the_course() -> None:
    climbing = _snapshot(np.array([-3.0, 0.0, -2.0]))  # "climbing" 2 m/s: passes 4 m above
    believed = Solver(ProtectionConfig(), ground_down_m=0.0)
    assert not believed(climbing, None).threat
    doubted = Solver(ProtectionConfig(), ground_down_m=0.0, vertical_velocity_observable=False)
    verdict = doubted(climbing, None)
    assert verdict.threat and verdict.t_cpa_s is not None
    # the snapshot (what is recorded) is left as tracked
    assert climbing.tracks.v_obstacle_ned_m_s[0, 2] == -2.0
    # the "what if" check (the mission's course before a hand-back) doubts it too
    assert doubted(climbing, None, velocity_ned_m_s=V_VEHICLE).threat
    assert not believed(climbing, None, velocity_ned_m_s=V_VEHICLE).threat
    # a level ball is a threat either way
    level = _snapshot(np.array([-3.0, 0.0, 0.0]))
    assert believed(level, None).threat and doubted(level, None).threat


def _stages_solver(extra: dict[str, object]) -> Solver:
    cfg = config_from_mapping(
        {"mode": "protect", "scanner": [{"name": "front", "tcp": "127.0.0.1:2111", **extra}]}
    )
    solver = build_stages(cfg).pipeline.solve
    assert isinstance(solver, Solver)
    return solver


def test_the_daemon_doubts_vertical_velocities_only_without_a_nodding_scanner() -> None:
    assert not _stages_solver({}).vertical_velocity_observable
    nod = {"nod": {"amplitude_deg": 10.0, "period_s": 1.0}}
    assert _stages_solver(nod).vertical_velocity_observable
