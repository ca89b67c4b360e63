"""Acceleration setpoints: bounded, finite, and encoded as the autopilots expect.

Only one form is ever sent: SET_POSITION_TARGET_LOCAL_NED (84) in MAV_FRAME_LOCAL_NED (1) with
type mask 3135 (ignore position, velocity, yaw and yaw rate; use acceleration; no FORCE_SET). PX4
takes it while in OFFBOARD, ArduCopter in GUIDED (NOTES.md); any other frame or FORCE_SET is
dropped (PX4) or stops the vehicle (ArduCopter), so neither is offered.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.errors import LocalUsageError

MAV_FRAME_LOCAL_NED = 1
TYPE_MASK_ACCELERATION_ONLY = 3135  # 7 + 56 + 1024 + 2048 (NOTES.md)


@dataclass(frozen=True, slots=True)
class AccelLimits:
    """Bounds on a commanded acceleration, m/s^2: per NED component and on the vector's norm."""

    north_max_m_s2: float = 6.0
    east_max_m_s2: float = 6.0
    down_max_m_s2: float = 3.0
    norm_max_m_s2: float = 6.0

    def __post_init__(self) -> None:
        for name in ("north_max_m_s2", "east_max_m_s2", "down_max_m_s2", "norm_max_m_s2"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 < value <= MAX_ACCEL_LIMIT_M_S2):
                raise LocalUsageError(
                    f"acceleration limit {name} must be > 0 and at most "
                    f"{MAX_ACCEL_LIMIT_M_S2:g} m/s^2, got {value!r}"
                )


# Beyond any multirotor (the service's config allows 20); also what keeps the squares of a
# clipped command finite in the norm bound (a limit near 1e154 made them overflow, scaling a
# large command to zero).
MAX_ACCEL_LIMIT_M_S2 = 100.0


def accel_xyz(accel_ned_m_s2: ArrayLike) -> tuple[float, float, float]:
    """The three NED components as Python floats; LocalUsageError if it is not three numbers.

    A tuple of three Python floats (what the policy hands over) is taken as it is: the float64
    round trip through numpy would give the same three values, at more than the arithmetic's
    cost on every setpoint.
    """
    if isinstance(accel_ned_m_s2, tuple) and len(accel_ned_m_s2) == 3:
        x, y, z = accel_ned_m_s2
        if type(x) is float and type(y) is float and type(z) is float:
            return (x, y, z)
    a = np.asarray(accel_ned_m_s2, dtype=np.float64)
    if a.shape != (3,):
        raise LocalUsageError(f"acceleration must be 3 NED components, got shape {a.shape}")
    x, y, z = a.tolist()
    return (x, y, z)


def bound_acceleration_xyz(
    x: float, y: float, z: float, limits: AccelLimits
) -> tuple[float, float, float]:
    """Clip each NED component to its limit, then scale the vector down to the norm limit.

    Scaling (rather than clipping) the norm keeps the direction the solver chose. Raises
    LocalUsageError for a non-finite component: a NaN must never reach the autopilot, and the
    caller has a bug if it offers one. Plain float arithmetic: each numpy call on a 3-vector
    costs more than the arithmetic, and this runs for every setpoint.
    """
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        raise LocalUsageError(f"refusing to send a non-finite acceleration setpoint {[x, y, z]}")
    # min(max(v, -limit), limit) as comparisons (a builtin call each costs more than the
    # arithmetic): the same value, the limits being > 0 and the components finite
    lim = limits.north_max_m_s2
    if x > lim:
        x = lim
    elif x < -lim:
        x = -lim
    lim = limits.east_max_m_s2
    if y > lim:
        y = lim
    elif y < -lim:
        y = -lim
    lim = limits.down_max_m_s2
    if z > lim:
        z = lim
    elif z < -lim:
        z = -lim
    # clipped to limits of at most MAX_ACCEL_LIMIT_M_S2, so the squares cannot overflow
    norm = math.sqrt(x * x + y * y + z * z)
    if norm > limits.norm_max_m_s2:
        scale = limits.norm_max_m_s2 / norm
        x, y, z = x * scale, y * scale, z * scale
    return (x, y, z)


def bound_acceleration_ned_m_s2(
    accel_ned_m_s2: ArrayLike, limits: AccelLimits
) -> NDArray[np.float64]:
    """:func:`bound_acceleration_xyz` of any three numbers (LocalUsageError if they are not
    three finite numbers), as an array."""
    return np.array(bound_acceleration_xyz(*accel_xyz(accel_ned_m_s2), limits))


def setpoint_fields(
    accel_ned_m_s2: NDArray[np.float64],
    *,
    time_boot_ms: int,
    target_system: int,
    target_component: int,
) -> dict[str, float | int]:
    """The SET_POSITION_TARGET_LOCAL_NED fields (pymavlink names) for an acceleration command."""
    return {
        "time_boot_ms": time_boot_ms & 0xFFFFFFFF,
        "target_system": target_system,
        "target_component": target_component,
        "coordinate_frame": MAV_FRAME_LOCAL_NED,
        "type_mask": TYPE_MASK_ACCELERATION_ONLY,
        "x": 0.0,
        "y": 0.0,
        "z": 0.0,
        "vx": 0.0,
        "vy": 0.0,
        "vz": 0.0,
        "afx": float(accel_ned_m_s2[0]),
        "afy": float(accel_ned_m_s2[1]),
        "afz": float(accel_ned_m_s2[2]),
        "yaw": 0.0,
        "yaw_rate": 0.0,
    }
