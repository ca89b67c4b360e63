"""The mock autopilot's position/velocity controller: targets in, acceleration command out.

A cascaded P controller per axis, as PX4's and ArduCopter's position controllers are in
structure: position error -> velocity target (speed-limited), velocity error -> acceleration,
with feed-forwards. NaN in a target axis means "not controlled" (PX4's convention for ignored
setpoint fields). The integrators of real firmware are summarised by a drag feed-forward, so a
velocity target is held without steady-state error.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sitl_mock.autopilot.dynamics import DynamicsParams, Vec3


def _nan3() -> Vec3:
    return np.full(3, np.nan)


@dataclass(frozen=True, slots=True)
class Targets:
    """Per-axis position, velocity and acceleration targets, local NED; NaN = not set."""

    position_ned_m: Vec3 = field(default_factory=_nan3)
    velocity_ned_m_s: Vec3 = field(default_factory=_nan3)
    accel_ned_m_s2: Vec3 = field(default_factory=_nan3)
    yaw_rad: float = math.nan
    yaw_rate_rad_s: float = math.nan


@dataclass(frozen=True, slots=True)
class ControllerGains:
    position_p_per_s: float = 1.0
    velocity_p_per_s: float = 2.0
    max_speed_xy_m_s: float = 12.0
    max_speed_z_m_s: float = 3.0


def accel_command_ned_m_s2(
    position_ned_m: Vec3,
    velocity_ned_m_s: Vec3,
    targets: Targets,
    gains: ControllerGains,
    dynamics: DynamicsParams,
) -> Vec3:
    """The acceleration the controller asks of the airframe for these targets.

    Axes with neither position, velocity nor acceleration set brake (velocity target 0).
    Plain floats per axis: this runs every step of every simulation, and 3-element numpy
    arrays cost more in overhead than in arithmetic.
    """
    pos_t = targets.position_ned_m.tolist()
    vel_t = targets.velocity_ned_m_s.tolist()
    acc_t = targets.accel_ned_m_s2.tolist()
    p = position_ned_m.tolist()
    v = velocity_ned_m_s.tolist()
    kp, kv = gains.position_p_per_s, gains.velocity_p_per_s
    v_target = [0.0, 0.0, 0.0]
    loop = [False, False, False]
    for i in range(3):
        has_pos = math.isfinite(pos_t[i])
        has_vel = math.isfinite(vel_t[i])
        loop[i] = has_pos or has_vel or not math.isfinite(acc_t[i])
        v_target[i] = (kp * (pos_t[i] - p[i]) if has_pos else 0.0) + (vel_t[i] if has_vel else 0.0)
    speed_xy = math.hypot(v_target[0], v_target[1])
    if speed_xy > gains.max_speed_xy_m_s > 0.0:
        scale = gains.max_speed_xy_m_s / speed_xy
        v_target[0] *= scale
        v_target[1] *= scale
    v_target[2] = max(-gains.max_speed_z_m_s, min(gains.max_speed_z_m_s, v_target[2]))
    # the integrators of real firmware, summarised: feed the drag forward
    speed = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    drag_per_s = dynamics.drag_linear_per_s + dynamics.drag_quadratic_per_m * speed
    out = [0.0, 0.0, 0.0]
    for i in range(3):
        ff = acc_t[i] if math.isfinite(acc_t[i]) else 0.0
        out[i] = (kv * (v_target[i] - v[i]) + drag_per_s * v[i] if loop[i] else 0.0) + ff
    return np.array(out)
