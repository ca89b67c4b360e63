"""Where a scanner sits and looks: its mount on the vehicle, the nodding profile, its NED pose.

Convention (drivers/lms2xx/scan.py): scanner frame S has x through the 90-degree beam, y to the
sensor's right, z down. The mount's fixed roll/pitch/yaw (ZYX) takes S-at-zero-tilt into body
FRD; a nodding mount tilts S about its own y axis by the tilt angle t (positive lifts the beams
ahead):  p_body = p_mount_body_m + R_mount @ R_y(t) @ (r * d_S(a)).

The nodding profile itself is :class:`drivers.encoder.profile.SweepProfile` (shared with the mock
tilt encoder); ``SweepProfile.tilt_rad`` is a valid ``tilt_at``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.types import PoseSample
from sitl_mock.world.geometry import rotation_zyx

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True, eq=False)
class ScannerPose:
    """The scanner's origin and its orientation (S at zero tilt -> NED) at one instant."""

    origin_ned_m: FloatArray
    rotation_ned_from_scanner: FloatArray


PoseFn = Callable[[float], ScannerPose]
"""``pose_at(time_s) -> ScannerPose``: where the (untilted) scanner is at a scenario time."""

TiltFn = Callable[[float], "float | FloatArray"]
"""``tilt_at(time_s) -> tilt_rad``: the nodding mount's tilt at a scenario time (a float or a
0-d array, so ``SweepProfile.tilt_rad`` fits)."""

VehiclePoseFn = Callable[[float], PoseSample]
"""``vehicle_at(time_s) -> PoseSample``: the vehicle's state at a scenario time."""

VehicleFloatsFn = Callable[[float], tuple[float, float, float, float, float, float]]
"""``(north, east, down, roll, pitch, yaw)`` of the vehicle at a scenario time, plain floats."""


@dataclass(frozen=True, slots=True, eq=False)
class ScannerMount:
    """A scanner's fixed place on the vehicle (body FRD)."""

    position_body_m: FloatArray = field(default_factory=lambda: np.zeros(3))
    rotation_body_from_scanner: FloatArray = field(default_factory=lambda: np.eye(3))

    @staticmethod
    def from_rpy_deg(position_body_m: ArrayLike, orientation_rpy_deg: ArrayLike) -> ScannerMount:
        roll, pitch, yaw = np.radians(np.asarray(orientation_rpy_deg, dtype=np.float64))
        return ScannerMount(
            position_body_m=np.asarray(position_body_m, dtype=np.float64).reshape(3),
            rotation_body_from_scanner=rotation_zyx(float(roll), float(pitch), float(yaw)),
        )

    def pose_in_ned(
        self, vehicle_position_ned_m: ArrayLike, rotation_ned_from_body: FloatArray
    ) -> ScannerPose:
        p = np.asarray(vehicle_position_ned_m, dtype=np.float64).reshape(3)
        return ScannerPose(
            origin_ned_m=p + rotation_ned_from_body @ self.position_body_m,
            rotation_ned_from_scanner=rotation_ned_from_body @ self.rotation_body_from_scanner,
        )

    def pose_from_sample(self, sample: PoseSample) -> ScannerPose:
        """:meth:`pose_in_ned` at the sample's position and attitude (R = rotation_zyx)."""
        origin, rotation = self._pose_floats(sample)
        return ScannerPose(
            origin_ned_m=np.array(origin), rotation_ned_from_scanner=np.array(rotation)
        )

    def _pose_floats(self, sample: PoseSample) -> tuple[list[float], list[list[float]]]:
        """(origin, rotation rows) of :meth:`pose_from_sample` as plain floats."""
        px, py, pz = np.asarray(sample.position_ned_m, dtype=np.float64).tolist()
        return self._pose_floats_of((px, py, pz, sample.roll_rad, sample.pitch_rad, sample.yaw_rad))

    def _pose_floats_of(
        self, state: tuple[float, float, float, float, float, float]
    ) -> tuple[list[float], list[list[float]]]:
        """(origin, rotation rows) for a vehicle at (north, east, down, roll, pitch, yaw).

        Written out (the mock LMS291 asks for three of these a scan): the same products as the
        matrix forms, which differ from these at rounding level only (numpy's products may fuse
        multiply-adds)."""
        px, py, pz, roll, pitch, yaw = state
        cr, sr = math.cos(roll), math.sin(roll)
        cp, sp = math.cos(pitch), math.sin(pitch)
        cy, sy = math.cos(yaw), math.sin(yaw)
        rows = (
            (cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr),
            (sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr),
            (-sp, cp * sr, cp * cr),
        )
        mx, my, mz = self.position_body_m.tolist()
        (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = self.rotation_body_from_scanner.tolist()
        origin = [
            p_i + (r0 * mx + r1 * my + r2 * mz)
            for p_i, (r0, r1, r2) in zip((px, py, pz), rows, strict=True)
        ]
        rotation = [
            [
                r0 * m00 + r1 * m10 + r2 * m20,
                r0 * m01 + r1 * m11 + r2 * m21,
                r0 * m02 + r1 * m12 + r2 * m22,
            ]
            for r0, r1, r2 in rows
        ]
        return origin, rotation

    def pose_fn(
        self, vehicle_at: VehiclePoseFn, vehicle_floats_at: VehicleFloatsFn | None = None
    ) -> MountedPoseFn:
        """Turn a vehicle-state callback into the scanner's ``pose_at`` callback.

        ``vehicle_floats_at`` (optional) gives the same state as plain floats
        (``Flight.position_attitude_at``): the batch of a scan's samples is made from it."""
        return MountedPoseFn(self, vehicle_at, vehicle_floats_at)


@dataclass(frozen=True, slots=True, eq=False)
class MountedPoseFn:
    """``pose_at`` of a scanner on its mount (a :data:`PoseFn`), with a batch form."""

    mount: ScannerMount
    vehicle_at: VehiclePoseFn
    vehicle_floats_at: VehicleFloatsFn | None = None

    def __call__(self, time_s: float) -> ScannerPose:
        return self.mount.pose_from_sample(self.vehicle_at(time_s))

    def poses_at(self, times_s: list[float]) -> tuple[FloatArray, FloatArray]:
        """(origins (S, 3), rotations (S, 3, 3)) at each time: what stacking ``self(t)``
        gives, one array each (the mock LMS291's pose samples of a scan)."""
        m = self.mount
        floats_at = self.vehicle_floats_at
        if floats_at is not None:
            floats = [m._pose_floats_of(floats_at(t)) for t in times_s]
        else:
            floats = [m._pose_floats(self.vehicle_at(t)) for t in times_s]
        return np.array([o for o, _ in floats]), np.array([r for _, r in floats])


def cruise_vehicle(
    start_ned_m: ArrayLike, velocity_ned_m_s: ArrayLike, yaw_rad: float = 0.0
) -> VehiclePoseFn:
    """A vehicle that flies a constant velocity from ``start_ned_m`` at t = 0, level."""
    p0 = np.asarray(start_ned_m, dtype=np.float64).reshape(3)
    v = np.asarray(velocity_ned_m_s, dtype=np.float64).reshape(3)

    def vehicle_at(time_s: float) -> PoseSample:
        return PoseSample(
            time_s=time_s,
            position_ned_m=p0 + v * time_s,
            velocity_ned_m_s=v.copy(),
            roll_rad=0.0,
            pitch_rad=0.0,
            yaw_rad=yaw_rad,
        )

    return vehicle_at


def fixed_tilt(tilt_rad: float = 0.0) -> TiltFn:
    """A mount that does not nod."""

    def tilt_at(time_s: float) -> float:
        return tilt_rad

    return tilt_at
