"""Multicopter point-mass dynamics: pure numpy functions, local NED, SI units.

The autopilot's controllers are summarised by an acceleration command ``accel_cmd_ned_m_s2``
(gravity already compensated, as PX4's and ArduCopter's position controllers add hover thrust:
a zero command holds altitude). The airframe follows it with a first-order lag of time constant
``tau_s`` after an acceleration limit, and air drag (linear + quadratic in airspeed) acts on top.
Roll and pitch follow from the thrust direction, yaw is whatever the controller holds.

Closed form of the lagged response from rest to a constant command A (no drag, no limit):
    a(t) = A (1 - e^{-t/tau}),  v(t) = A (t - tau (1 - e^{-t/tau})),
    p(t) = A (t^2/2 - tau t + tau^2 (1 - e^{-t/tau})).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from sitl_mock.world.geometry import rotation_zyx

Vec3 = NDArray[np.float64]
GRAVITY_M_S2 = 9.80665


@dataclass(frozen=True, slots=True)
class DynamicsParams:
    tau_s: float = 0.15
    accel_limit_m_s2: float = 8.0
    drag_linear_per_s: float = 0.05
    drag_quadratic_per_m: float = 0.005
    max_tilt_rad: float = math.radians(45.0)


@dataclass(frozen=True, slots=True)
class VehicleState:
    """Truth state of the airframe (not what the autopilot estimates: here both are equal)."""

    position_ned_m: Vec3 = field(default_factory=lambda: np.zeros(3))
    velocity_ned_m_s: Vec3 = field(default_factory=lambda: np.zeros(3))
    accel_ned_m_s2: Vec3 = field(default_factory=lambda: np.zeros(3))  # lagged actual command
    yaw_rad: float = 0.0
    on_ground: bool = True


def norm3(vec: Vec3) -> float:
    """Length of a short vector (np.linalg.norm's overhead dominates for 3 elements)."""
    return math.sqrt(float(vec.dot(vec)))


def clip_norm(vec: Vec3, limit: float) -> Vec3:
    """``vec`` scaled down to length ``limit`` if longer."""
    norm = norm3(vec)
    if norm > limit > 0.0:
        return vec * (limit / norm)
    return vec


def drag_accel_ned_m_s2(velocity_ned_m_s: Vec3, params: DynamicsParams) -> Vec3:
    """Deceleration by air drag in still air."""
    speed = norm3(velocity_ned_m_s)
    return -(params.drag_linear_per_s + params.drag_quadratic_per_m * speed) * velocity_ned_m_s


def rot_z(yaw_rad: float) -> NDArray[np.float64]:
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def ned_from_body(roll_rad: float, pitch_rad: float, yaw_rad: float) -> NDArray[np.float64]:
    """Rotation of body FRD into local NED, aerospace ZYX (yaw, pitch, roll): the world's."""
    return rotation_zyx(roll_rad, pitch_rad, yaw_rad)


def attitude_from_accel(accel_ned_m_s2: Vec3, yaw_rad: float) -> tuple[float, float]:
    """(roll, pitch) in radians that point the thrust at ``accel - g`` with yaw held.

    Body z (down) is opposite the thrust: z_b = -(a - g)/|a - g|. Expressed in the yaw-rotated
    frame z_b = [cos(roll) sin(pitch), -sin(roll), cos(roll) cos(pitch)].
    """
    # plain floats (once per simulator step): the same equations as the 3-vector forms, which
    # differ from these at rounding level only (numpy's products may fuse multiply-adds)
    ax, ay, az = np.asarray(accel_ned_m_s2, dtype=np.float64).tolist()
    tx, ty, tz = ax - 0.0, ay - 0.0, az - GRAVITY_M_S2
    norm = math.sqrt(tx * tx + ty * ty + tz * tz)
    if norm < 1e-6:
        return 0.0, 0.0
    zx, zy, zz = -tx / norm, -ty / norm, -tz / norm
    # z_yaw = Rz(yaw)^T z_body. The matrix product sums from +0.0, so a zero component is +0.0,
    # never -0.0 (x + 0.0 does the same): atan2 tells them apart (level thrust: pitch 0, not pi)
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    z_yaw_x = (c * zx + s * zy) + 0.0
    z_yaw_y = (-s * zx + c * zy) + 0.0
    z_yaw_z = zz + 0.0
    roll = math.asin(max(-1.0, min(1.0, -z_yaw_y)))
    pitch = math.atan2(z_yaw_x, z_yaw_z)
    return roll, pitch


def step_dynamics(
    state: VehicleState,
    accel_cmd_ned_m_s2: Vec3,
    dt_s: float,
    params: DynamicsParams,
    *,
    thrust_on: bool = True,
    yaw_rad: float | None = None,
) -> VehicleState:
    """Advance the airframe by ``dt_s``.

    With ``thrust_on`` false (disarmed or terminated) the vehicle is unpowered: it falls unless it
    stands on the ground (z >= 0 is the ground plane, local NED origin at home).
    """
    new_yaw = state.yaw_rad if yaw_rad is None else yaw_rad
    # Component by component in plain floats: the same IEEE operations, in the same order, as the
    # numpy expressions on 3-vectors they replace (numpy's per-call overhead dominated the
    # simulator's step); only the lengths stay numpy dot products, whose summation order is
    # numpy's own.
    v0 = state.velocity_ned_m_s
    vx, vy, vz = v0.tolist()
    k_drag = -(params.drag_linear_per_s + params.drag_quadratic_per_m * norm3(v0))
    drag = (k_drag * vx, k_drag * vy, k_drag * vz)
    if thrust_on:
        target = clip_norm(
            np.asarray(accel_cmd_ned_m_s2, dtype=np.float64), params.accel_limit_m_s2
        ).tolist()
        # exact integration of the first-order lag over the step (the command held constant):
        # a(t) = target + (a0 - target) e^{-t/tau}; drag taken at the step's start
        a0 = state.accel_ned_m_s2.tolist()
        tau = params.tau_s
        decay = math.exp(-dt_s / tau) if tau > 0.0 else 0.0
        lag_v = 1.0 - decay
        lag_p = dt_s - tau * (1.0 - decay)
        accel_l: list[float] = []
        dv: list[float] = []
        dp: list[float] = []
        for i, v0_i in enumerate((vx, vy, vz)):
            t_i = target[i]
            gap = a0[i] - t_i
            net = t_i + drag[i]
            accel_l.append(t_i + gap * decay)
            dv.append(net * dt_s + gap * tau * lag_v)
            dp.append(v0_i * dt_s + net * dt_s * dt_s / 2.0 + gap * tau * lag_p)
        accel = np.array(accel_l)
        net_down = accel_l[2] + drag[2]
    else:
        accel = np.zeros(3)
        total = (0.0 + drag[0], 0.0 + drag[1], GRAVITY_M_S2 + drag[2])
        dv = [total[i] * dt_s for i in range(3)]
        dp = [v0_i * dt_s + total[i] * dt_s * dt_s / 2.0 for i, v0_i in enumerate((vx, vy, vz))]
        net_down = total[2]
    if state.on_ground and net_down >= 0.0:
        # standing on the ground: nothing moves until the thrust lifts the vehicle
        return replace(state, velocity_ned_m_s=np.zeros(3), accel_ned_m_s2=accel, yaw_rad=new_yaw)
    p0 = state.position_ned_m.tolist()
    velocity_l = [vx + dv[0], vy + dv[1], vz + dv[2]]
    position_l = [p0[0] + dp[0], p0[1] + dp[1], p0[2] + dp[2]]
    on_ground = False
    if position_l[2] >= 0.0 and velocity_l[2] >= 0.0:
        position_l[2] = 0.0
        velocity_l = [0.0, 0.0, 0.0]
        on_ground = True
    return VehicleState(
        position_ned_m=np.array(position_l),
        velocity_ned_m_s=np.array(velocity_l),
        accel_ned_m_s2=accel,
        yaw_rad=new_yaw,
        on_ground=on_ground,
    )


def lagged_step_response_position_m(accel_m_s2: Vec3, tau_s: float, t_s: float) -> Vec3:
    """Closed-form displacement from rest under a constant command (see module docstring)."""
    shape = t_s * t_s / 2.0 - tau_s * t_s + tau_s * tau_s * (1.0 - math.exp(-t_s / tau_s))
    return np.asarray(accel_m_s2, dtype=np.float64) * shape
