"""What perception hands to the protection: tracked obstacles at one instant, and a status.

The solver (companion/protection) reads ``p_rel_ned_m`` (obstacle centre minus vehicle),
``v_obstacle_ned_m_s``, ``v_rel_ned_m_s`` (obstacle minus vehicle) and ``radius_m``. A snapshot
whose status is UNKNOWN must not be taken as "nothing there": ``reason`` says what is missing.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np
from numpy.typing import NDArray

from .slots import slot_setters

F64 = NDArray[np.float64]


class PerceptionStatus(Enum):
    OK = "ok"
    UNKNOWN = "unknown"


@dataclass(frozen=True, slots=True)
class TrackEstimate:
    """One confirmed, fresh track predicted to the snapshot's time."""

    track_id: int
    position_ned_m: F64  # obstacle centre, local NED
    p_rel_ned_m: F64  # centre minus vehicle position
    v_obstacle_ned_m_s: F64  # over ground
    v_rel_ned_m_s: F64  # obstacle minus vehicle
    radius_m: float
    position_cov_m2: F64  # (3, 3)
    velocity_cov_m2_s2: F64  # (3, 3)
    covariance: F64  # (6, 6) full state [p, v]
    age_s: float  # since the track was born
    since_update_s: float
    updates: int
    confident: bool  # small position uncertainty and recently updated
    static: bool  # speed over ground below the configured threshold

    @property
    def range_m(self) -> float:
        return float(np.linalg.norm(self.p_rel_ned_m))


# Perception.snapshot makes a TrackEstimate per fresh track per scan: a frozen dataclass's
# __init__ sets each field through object.__setattr__; the slots' own setters cost a third of
# that (as segmentation._new_measurement). The instances are the same (frozen to their users).
_FIELDS = (
    "track_id",
    "position_ned_m",
    "p_rel_ned_m",
    "v_obstacle_ned_m_s",
    "v_rel_ned_m_s",
    "radius_m",
    "position_cov_m2",
    "velocity_cov_m2_s2",
    "covariance",
    "age_s",
    "since_update_s",
    "updates",
    "confident",
    "static",
)
_SET = slot_setters(TrackEstimate, _FIELDS)  # ImportError if the fields are not these
_NEW = object.__new__


def new_track_estimate(
    track_id: int,
    position_ned_m: F64,
    p_rel_ned_m: F64,
    v_obstacle_ned_m_s: F64,
    v_rel_ned_m_s: F64,
    radius_m: float,
    position_cov_m2: F64,
    velocity_cov_m2_s2: F64,
    covariance: F64,
    age_s: float,
    since_update_s: float,
    updates: int,
    confident: bool,
    static: bool,
) -> TrackEstimate:
    """``TrackEstimate(*fields)`` (positional, in field order) without the frozen __init__."""
    e: TrackEstimate = _NEW(TrackEstimate)
    _SET[0](e, track_id)
    _SET[1](e, position_ned_m)
    _SET[2](e, p_rel_ned_m)
    _SET[3](e, v_obstacle_ned_m_s)
    _SET[4](e, v_rel_ned_m_s)
    _SET[5](e, radius_m)
    _SET[6](e, position_cov_m2)
    _SET[7](e, velocity_cov_m2_s2)
    _SET[8](e, covariance)
    _SET[9](e, age_s)
    _SET[10](e, since_update_s)
    _SET[11](e, updates)
    _SET[12](e, confident)
    _SET[13](e, static)
    return e


@dataclass(frozen=True, slots=True)
class PerceptionSnapshot:
    time_s: float
    status: PerceptionStatus
    reason: str  # "" when OK; otherwise what is missing, e.g. "no scan from 'front' for 0.52 s"
    tracks: tuple[TrackEstimate, ...]
    vehicle_position_ned_m: F64
    vehicle_velocity_ned_m_s: F64
    coasting: int = 0  # confirmed tracks not updated recently (not in ``tracks``)
    tentative: int = 0

    @property
    def ok(self) -> bool:
        return self.status is PerceptionStatus.OK
