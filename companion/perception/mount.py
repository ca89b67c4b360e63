"""Each scanner's place on the vehicle and where its tilt comes from.

The geometry follows drivers/lms2xx/scan.py: p_body = p_mount + R_mount @ R_y(tilt) @ (r d_S(a)).
The tilt source is fixed, a configured sweep profile (nodding without an encoder) or the CAN
encoder's history; each answers "tilt at these beam times, and can I trust it?".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from drivers.encoder.history import TiltHistory
from drivers.encoder.profile import SweepProfile

from .geometry import rot_ned_from_body

F64 = NDArray[np.float64]


class TiltSource(Protocol):
    def tilt_rad_at(self, times_s: F64) -> tuple[F64, NDArray[np.bool_]]:
        """Tilt at each time and whether it is trustworthy there."""
        ...

    def problem(self, now_s: float) -> str:
        """Why the tilt cannot be trusted at ``now_s``, or "" when it can."""
        ...


@dataclass(frozen=True, slots=True)
class FixedTilt:
    tilt_deg: float = 0.0

    def tilt_rad_at(self, times_s: F64) -> tuple[F64, NDArray[np.bool_]]:
        n = np.asarray(times_s).shape[0]
        return np.full(n, math.radians(self.tilt_deg)), np.ones(n, dtype=bool)

    def problem(self, now_s: float) -> str:
        return ""


@dataclass(frozen=True, slots=True)
class ProfileTilt:
    """A nodding mount without an encoder: the tilt is the configured profile (open loop)."""

    profile: SweepProfile

    def tilt_rad_at(self, times_s: F64) -> tuple[F64, NDArray[np.bool_]]:
        t = np.asarray(times_s, dtype=np.float64)
        return self.profile.tilt_rad(t), np.ones(t.shape[0], dtype=bool)

    def problem(self, now_s: float) -> str:
        return ""


@dataclass(slots=True)
class EncoderTilt:
    """The CAN encoder's history (drivers.encoder.EncoderReader.history)."""

    history: TiltHistory

    def tilt_rad_at(self, times_s: F64) -> tuple[F64, NDArray[np.bool_]]:
        return self.history.tilt_rad_at(np.asarray(times_s, dtype=np.float64))

    def problem(self, now_s: float) -> str:
        return self.history.health(now_s).reason


@dataclass(slots=True)
class ScannerMount:
    """One scanner on the vehicle: position (body FRD, m), fixed orientation (S -> body, ZYX
    roll/pitch/yaw in degrees) and its tilt source."""

    name: str = "front"
    position_body_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    orientation_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tilt: TiltSource = field(default_factory=FixedTilt)

    _R: F64 = field(init=False, repr=False)
    _p: F64 = field(init=False, repr=False)
    _frame: F64 = field(init=False, repr=False)

    def __post_init__(self) -> None:
        # Computed once: the mount is configuration (make a new one to change it).
        r, p, y = (math.radians(v) for v in self.orientation_rpy_deg)
        R = rot_ned_from_body(np.array(r), np.array(p), np.array(y))[0]
        p_m = np.asarray(self.position_body_m, dtype=np.float64).reshape(3)
        # One (4, 3) array, rotation rows then position, as scan_to_points' kernel takes it
        # (one argument, not two); the rotation and the position are views of it.
        self._frame = np.vstack((R, p_m))
        self._R = self._frame[0:3]
        self._p = self._frame[3]

    @property
    def rotation_body_from_scanner(self) -> F64:
        return self._R

    @property
    def p_body_m(self) -> F64:
        return self._p

    @property
    def frame_body(self) -> F64:
        """(4, 3): rows 0-2 :attr:`rotation_body_from_scanner`, row 3 :attr:`p_body_m`."""
        return self._frame
