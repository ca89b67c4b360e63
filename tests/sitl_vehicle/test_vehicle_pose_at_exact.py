"""Flight.pose_at in plain floats gives bit for bit what the numpy 3-vector formulas gave.

The reference is the previous numpy interpolation (the mock LMS291 casts each scan from these
poses: one ulp moved would change a --fast recording's scanner bytes).
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from sitl_mock.autopilot.flight import _wrap
from sitl_mock.autopilot.personality import PX4
from sitl_mock.autopilot.vehicle import MissionLeg, MockVehicle, VehicleConfig


def _bits(x: np.ndarray) -> bytes:
    return np.asarray(x, dtype=np.float64).tobytes()


@settings(max_examples=60, deadline=None)
@given(
    vx=st.floats(-12.0, 12.0),
    vy=st.floats(-12.0, 12.0),
    steps=st.integers(2, 40),
    fraction=st.floats(0.0, 1.0),
)
def test_pose_at_between_steps_is_the_numpy_interpolation(
    vx: float, vy: float, steps: int, fraction: float
) -> None:
    config = VehicleConfig(
        PX4,
        mission=(MissionLeg((vx, vy, 0.0), 0.1), MissionLeg((-vy, vx, 0.5))),
        armed_in_mission=True,
        start_position_ned_m=(1.0 / 3.0, -2.0 / 7.0, -10.0),
    )
    vehicle = MockVehicle(config)
    for _ in range(steps):
        vehicle.step(0.01)
    history = list(vehicle._pose_history)
    i = len(history) // 2
    a, b = history[i - 1], history[i]
    t = a.time_s + fraction * (b.time_s - a.time_s)
    got = vehicle.pose_at(t)
    # the search takes the last sample at or before t
    lo = max(j for j, s in enumerate(history) if s.time_s <= t)
    a, b = history[lo], history[min(lo + 1, len(history) - 1)]
    if b is a:
        return  # (t at the newest sample: extrapolated, not interpolated)
    w = (t - a.time_s) / (b.time_s - a.time_s)
    assert got.time_s == t
    assert _bits(got.position_ned_m) == _bits(
        a.position_ned_m + w * (b.position_ned_m - a.position_ned_m)
    )
    assert _bits(got.velocity_ned_m_s) == _bits(
        a.velocity_ned_m_s + w * (b.velocity_ned_m_s - a.velocity_ned_m_s)
    )
    assert got.position_ned_m.dtype == np.float64 and got.position_ned_m.shape == (3,)
    assert got.roll_rad == a.roll_rad + w * (b.roll_rad - a.roll_rad)
    assert got.yaw_rad == a.yaw_rad + w * _wrap(b.yaw_rad - a.yaw_rad)
    assert math.isfinite(got.pitch_rad)
