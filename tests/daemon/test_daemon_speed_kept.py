"""While in control, the paper's mode keeps the speed flown before the takeover.

An autopilot fed acceleration setpoints only (PX4 offboard, ArduPilot guided) does not hold a
speed against drag; the least rotation keeps the *present* speed, so without this every scan
of a long avoidance took what drag left (crossing: 5 m/s down to 3 m/s, and the pass ahead of
the ball became a collision).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from companion.daemon.policy import Accelerate, CommandPolicy, Verdict
from companion.daemon.sim_fast import FastRun, fly_fast
from companion.daemon.stages import KEEP_SPEED_MIN_M_S, Solver, speed_kept
from companion.perception.snapshot import PerceptionSnapshot, PerceptionStatus, TrackEstimate
from companion.protection.config import ProtectionConfig
from companion.protection.solver import ObstacleEstimate, decide
from companion.types import PoseSample
from sitl_mock.scenario import load_scenario

POSITION = np.array([0.0, 0.0, -20.0])


def _snapshot(v: np.ndarray, obs: list[ObstacleEstimate]) -> PerceptionSnapshot:
    eye = np.eye(3)
    tracks = tuple(
        TrackEstimate(
            track_id=i + 1, position_ned_m=POSITION + ob.p_rel_ned_m, p_rel_ned_m=ob.p_rel_ned_m,
            v_obstacle_ned_m_s=ob.v_obstacle_ned_m_s, v_rel_ned_m_s=ob.v_obstacle_ned_m_s - v,
            radius_m=ob.radius_m, position_cov_m2=0.01 * eye, velocity_cov_m2_s2=0.01 * eye,
            covariance=0.01 * np.eye(6), age_s=5.0, since_update_s=0.0, updates=100,
            confident=True, static=False,
        )
        for i, ob in enumerate(obs)
    )  # fmt: skip
    return PerceptionSnapshot(0.0, PerceptionStatus.OK, "", tracks, POSITION, v)


def _pose(v: np.ndarray) -> PoseSample:
    return PoseSample(0.0, POSITION, v, 0.0, 0.0, 0.0)


def test_speed_kept_scales_the_course_to_the_takeover_speed() -> None:
    v = np.array([3.0, -4.0, 0.0])  # 5 m/s
    got = speed_kept(v, 6.0, 12.0)
    assert np.allclose(got, [3.6, -4.8, 0.0])
    assert np.allclose(speed_kept(v, 20.0, 8.0), [4.8, -6.4, 0.0])  # at most speed_max
    assert np.allclose(speed_kept(v, 4.0, 12.0), [2.4, -3.2, 0.0])  # faster than kept: slowed
    # no course to keep (a hover), or no speed to keep: the velocity itself, the same object
    slow = np.array([0.1, 0.0, 0.0])
    assert speed_kept(slow, 5.0, 12.0) is slow
    assert speed_kept(v, KEEP_SPEED_MIN_M_S / 2, 12.0) is v
    assert speed_kept(v, math.nan, 12.0) is v


def test_without_a_threat_the_verdict_brings_the_speed_back() -> None:
    cfg = ProtectionConfig()
    v = np.array([4.0, 0.0, 0.0])
    far = [ObstacleEstimate(np.array([0.0, 30.0, 0.0]), np.zeros(3), 0.5, 0)]  # abeam, static
    for obs in ([], far):
        snap = _snapshot(v, obs)
        assert Solver(cfg)(snap, _pose(v)).accel_ned_m_s2 == (0.0, 0.0, 0.0)  # not in control
        got = Solver(cfg)(snap, _pose(v), None, 4.05)
        assert not got.threat
        # eq. (13) for the speed: (4.05 - 4) / 0.1 along the course
        assert got.accel_ned_m_s2 == pytest.approx((0.5, 0.0, 0.0))
        big = Solver(cfg)(snap, _pose(v), None, 5.0)
        assert big.accel_ned_m_s2 == pytest.approx((cfg.accel_max_m_s2, 0.0, 0.0))  # bounded


def test_a_threat_is_answered_at_the_kept_speed() -> None:
    cfg = ProtectionConfig()
    v = np.array([4.0, 0.0, 0.0])
    ahead = [ObstacleEstimate(np.array([20.0, 0.5, 0.0]), np.zeros(3), 0.5, 0)]
    got = Solver(cfg)(_snapshot(v, ahead), _pose(v), None, 5.0)
    assert got.threat and got.feasible
    want = decide(np.array([5.0, 0.0, 0.0]), ahead, 20.0, cfg)  # the course at 5 m/s
    v_new = np.asarray(want.v_new_ned_m_s)
    assert np.linalg.norm(v_new) == pytest.approx(5.0)
    a = (v_new - v) / cfg.time_constant_s
    a *= min(1.0, cfg.accel_max_m_s2 / float(np.linalg.norm(a)))
    assert np.allclose(got.accel_ned_m_s2, a, atol=1e-9)
    # speed mode chooses its own speed: the kept speed is not applied
    speed = ProtectionConfig(mode="speed")
    assert Solver(speed)(_snapshot(v, ahead), _pose(v), None, 5.0) == Solver(speed)(
        _snapshot(v, ahead), _pose(v)
    )


def test_the_hold_streams_the_verdicts_bounded_acceleration() -> None:
    p = CommandPolicy(mode="protect", accel_max_m_s2=6.0, command_hold_s=0.3, clear_hold_s=1.0)
    p.step(Verdict(True, True, (1.0, 0.0, 0.0), reason="t"), now_s=0.0, healthy=True,
           link_commanding=False)  # fmt: skip
    clear = Verdict(False, True, (30.0, 40.0, 0.0), reason="clear")
    acts, cmd = p.step(clear, now_s=0.5, healthy=True, link_commanding=True)
    assert cmd == "hold" and acts[-1] == Accelerate((3.5999999999999996, 4.8, 0.0), 0.8)


def test_a_long_avoidance_keeps_the_cruise_speed(tmp_path: Path) -> None:
    # crossing: the turn about the vertical passes ahead of the ball and holds for seconds;
    # drag took the speed from 5 to ~3 m/s over it, and the ball caught the vehicle
    truth_file = tmp_path / "truth.json"
    out = fly_fast(FastRun(load_scenario("crossing"), truth_file=truth_file))
    assert not out.collision and out.first_activation_s is not None
    assert out.last_activation_end_s is not None
    truth = json.loads(truth_file.read_text(encoding="utf-8"))
    speeds = [
        math.hypot(*s["velocity_ned_m_s"])
        for s in truth["vehicle_path"]
        if out.first_activation_s <= s["t"] <= out.last_activation_end_s
    ]
    assert len(speeds) > 20  # seconds in control, sampled every 0.05 s
    assert min(speeds) >= 0.9 * 5.0, min(speeds)
