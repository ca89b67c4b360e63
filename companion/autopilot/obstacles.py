"""OBSTACLE_DISTANCE (330): what the scanner sees, as 72 bins around the vehicle.

The message's convention (common.xml): ``distances[i]`` in cm is the nearest return in the
sector centred on ``angle_offset + i * increment`` degrees, measured in MAV_FRAME_BODY_FRD from
straight ahead, positive clockwise seen from above (towards the right). UINT16_MAX marks a sector
the sensor cannot see, ``max_distance + 1`` a sector it sees with nothing in range, and 0 an object
touching. Body FRD points give bearing atan2(y, x) and horizontal range hypot(x, y).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

BIN_COUNT = 72
UNKNOWN_CM = 0xFFFF
MAV_FRAME_BODY_FRD = 12
MAV_DISTANCE_SENSOR_LASER = 0


@dataclass(frozen=True, slots=True)
class ObstacleDistance:
    """The fields of one OBSTACLE_DISTANCE message (pymavlink names, wire units)."""

    distances_cm: NDArray[np.uint16]  # (72,)
    increment_deg: float
    angle_offset_deg: float
    min_distance_cm: int
    max_distance_cm: int
    sensor_type: int = MAV_DISTANCE_SENSOR_LASER
    frame: int = MAV_FRAME_BODY_FRD


def obstacle_bins_from_bearings(
    bearing_rad: ArrayLike,
    range_m: ArrayLike,
    *,
    fov_min_rad: float,
    fov_max_rad: float,
    min_range_m: float,
    max_range_m: float,
    increment_deg: float = 5.0,
    angle_offset_deg: float = 0.0,
) -> ObstacleDistance:
    """Bin (bearing, horizontal range) returns into OBSTACLE_DISTANCE's 72 sectors.

    ``bearing_rad`` is body FRD, clockwise from forward; the sensor sees the bearings in
    [fov_min_rad, fov_max_rad] (e.g. -pi/2..pi/2 for a forward LMS291 at 180 degrees). Returns that
    are NaN or outside [min_range_m, max_range_m] are ignored. A sector whose centre is in view
    and holds no valid return reads ``max_distance + 1`` (nothing there); one out of view reads
    UINT16_MAX (unknown).
    """
    if not (increment_deg > 0.0 and increment_deg * BIN_COUNT <= 360.0 + 1e-9):
        raise ValueError(f"increment_deg must be in (0, 5] for 72 bins, got {increment_deg}")
    if not (0.0 <= min_range_m < max_range_m):
        raise ValueError(f"need 0 <= min_range_m < max_range_m, got {min_range_m}, {max_range_m}")
    b = np.asarray(bearing_rad, dtype=np.float64).ravel()
    r = np.asarray(range_m, dtype=np.float64).ravel()
    if b.shape != r.shape:
        raise ValueError(f"bearing and range differ in length: {b.shape} vs {r.shape}")
    min_cm = math.floor(min_range_m * 100.0)
    max_cm = int(min(math.ceil(max_range_m * 100.0), UNKNOWN_CM - 2))
    distances = _empty_bins(
        float(increment_deg),
        float(angle_offset_deg),
        float(fov_min_rad),
        float(fov_max_rad),
        max_cm,
    ).copy()
    # NaN fails both comparisons and max_range_m is finite (max_cm above), so this is
    # "finite and in range" without the isfinite(r) pass
    ok = (r >= min_range_m) & (r <= max_range_m) & np.isfinite(b)
    if ok.any():
        b_deg = np.rad2deg(b[ok])
        idx = np.rint((b_deg - angle_offset_deg) / increment_deg).astype(np.int64)
        idx = np.mod(idx, round(360.0 / increment_deg))
        # r >= min_range_m >= 0, so the floor needs no lower clip
        cm = np.minimum(np.floor(r[ok] * 100.0), max_cm).astype(np.int64)
        keep = idx < BIN_COUNT  # with increments < 5 degrees the bins do not close the circle
        if not keep.all():
            idx, cm = idx[keep], cm[keep]
        # Every cm is <= max_cm, below both empty values (max_cm + 1, UNKNOWN_CM): the minimum
        # with them is the nearest return wherever a sector has one.
        np.minimum.at(distances, idx, cm)
    return ObstacleDistance(
        distances_cm=distances.astype(np.uint16),
        increment_deg=float(increment_deg),
        angle_offset_deg=float(angle_offset_deg),
        min_distance_cm=min_cm,
        max_distance_cm=max_cm,
    )


@functools.lru_cache(maxsize=16)
def _empty_bins(
    increment_deg: float,
    angle_offset_deg: float,
    fov_min_rad: float,
    fov_max_rad: float,
    max_cm: int,
) -> NDArray[np.int64]:
    """The 72 sectors with no return: ``max_cm + 1`` in view, UNKNOWN_CM out of it (the same
    for every scan of one configuration: computed once, copied per call)."""
    centres_deg = angle_offset_deg + increment_deg * np.arange(BIN_COUNT)
    centres_rad = np.deg2rad(centres_deg)
    # Whether a sector centre lies inside the field of view, both wrapped to (-pi, pi].
    rel = _wrap_rad(centres_rad - fov_min_rad)
    rel = np.where(rel < -1e-9, rel + 2.0 * math.pi, rel)
    width = fov_max_rad - fov_min_rad
    in_view = rel <= width + 1e-9 if width < 2.0 * math.pi - 1e-9 else np.ones(BIN_COUNT, bool)
    out: NDArray[np.int64] = np.where(in_view, max_cm + 1, UNKNOWN_CM).astype(np.int64)
    out.flags.writeable = False
    return out


def obstacle_bins_from_points(
    points_body_frd_m: ArrayLike,
    *,
    fov_min_rad: float,
    fov_max_rad: float,
    min_range_m: float,
    max_range_m: float,
    max_abs_height_m: float = math.inf,
    increment_deg: float = 5.0,
    angle_offset_deg: float = 0.0,
) -> ObstacleDistance:
    """Bin body-FRD points (N, 3) by bearing; points more than max_abs_height_m above or below
    the vehicle are dropped (the message is horizontal)."""
    p = np.asarray(points_body_frd_m, dtype=np.float64).reshape(-1, 3)
    p = p[np.abs(p[:, 2]) <= max_abs_height_m]
    return obstacle_bins_from_bearings(
        np.arctan2(p[:, 1], p[:, 0]),
        np.hypot(p[:, 0], p[:, 1]),
        fov_min_rad=fov_min_rad,
        fov_max_rad=fov_max_rad,
        min_range_m=min_range_m,
        max_range_m=max_range_m,
        increment_deg=increment_deg,
        angle_offset_deg=angle_offset_deg,
    )


def _wrap_rad(a: NDArray[np.float64]) -> NDArray[np.float64]:
    out: NDArray[np.float64] = (a + math.pi) % (2.0 * math.pi) - math.pi
    return out
