"""Rotations of the simulated world (frame-to-frame, active; NED/FRD conventions).

The ray intersections and distances are the world's compiled kernels (sitl_mock.world.world);
their plain numpy forms, which the tests compare the kernels with, are in
tests/sitl_scanner/geometry_reference.py.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def rotation_x(angle_rad: float) -> FloatArray:
    """Rotation about x by a right-handed angle (frame-to-frame, active)."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rotation_y(angle_rad: float) -> FloatArray:
    """Rotation about y; with an FRD/NED frame a positive angle lifts the x axis (towards -z)."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rotation_z(angle_rad: float) -> FloatArray:
    """Rotation about z (a yaw in NED: north towards east for a positive angle)."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation_y_many(angle_rad: FloatArray) -> FloatArray:
    """``rotation_y`` for an array of angles, shape (N, 3, 3)."""
    a = np.asarray(angle_rad, dtype=np.float64).reshape(-1)
    c, s = np.cos(a), np.sin(a)
    out = np.zeros((a.shape[0], 3, 3))
    out[:, 0, 0] = c
    out[:, 0, 2] = s
    out[:, 1, 1] = 1.0
    out[:, 2, 0] = -s
    out[:, 2, 2] = c
    return out


def rotation_zyx(roll_rad: float, pitch_rad: float, yaw_rad: float) -> FloatArray:
    """Aerospace ZYX Euler rotation R = Rz(yaw) Ry(pitch) Rx(roll): body (FRD) -> NED.

    The product written out (one array instead of three and two products: the mock scanner
    needs three of these per scan).
    """
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )
