"""Scans of sitl_mock.world as an LMS291 on a (nodding) mount would measure them.

Independent of companion.perception on purpose (its own beam timing and rotations, the world's
ray cast), so tests compare perception against the convention in drivers/lms2xx/scan.py rather
than against itself.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.types import PoseSample
from drivers.lms2xx.scan import MIRROR_PERIOD_S, Scan, SpecialValue, beam_directions_scanner
from sitl_mock.world import World
from sitl_mock.world.geometry import rotation_y, rotation_zyx

F64 = NDArray[np.float64]
ANGLES_361 = np.radians(np.arange(361) * 0.5)


def level_vehicle(
    start_ned_m: F64, velocity_ned_m_s: F64, yaw_rad: float = 0.0
) -> Callable[[float], PoseSample]:
    p0 = np.asarray(start_ned_m, dtype=float)
    v = np.asarray(velocity_ned_m_s, dtype=float)

    def at(t: float) -> PoseSample:
        return PoseSample(t, p0 + v * t, v.copy(), 0.0, 0.0, yaw_rad)

    return at


@dataclass
class SimScanner:
    world: World
    vehicle_at: Callable[[float], PoseSample]
    tilt_at: Callable[[float], float] = lambda t: 0.0
    position_body_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    orientation_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    baud: int | None = 500_000
    range_sigma_m: float = 0.01
    resolution_m: float = 0.01  # cm mode
    dropout_rate: float = 0.0
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(1))
    angles_rad: F64 = field(default_factory=lambda: ANGLES_361.copy())

    def beam_times(self, received_s: float) -> F64:
        n = self.angles_rad.shape[0]
        wire = 0.0 if self.baud is None else (2 * n + 10) * 10.0 / self.baud
        end = received_s - wire
        # The LMS291's 0.5-degree scan: two mirror turns, beam i in turn i % 2, fired at
        # angle / 360 of its turn (right to left); the telegram follows the last beam.
        turns = max(1, round(np.radians(1.0) / float(np.median(np.diff(self.angles_rad)))))
        offset = (np.arange(n) % turns + self.angles_rad / (2 * np.pi)) * MIRROR_PERIOD_S
        out: F64 = end - (offset.max() - offset)
        return out

    def scan(self, received_s: float) -> Scan:
        times = self.beam_times(received_s)
        R_mount = rotation_zyx(*np.radians(self.orientation_rpy_deg))
        d_S = beam_directions_scanner(self.angles_rad)
        origins = np.empty((times.shape[0], 3))
        dirs = np.empty((times.shape[0], 3))
        for i, t in enumerate(times):
            pose = self.vehicle_at(float(t))
            R_nb = rotation_zyx(pose.roll_rad, pose.pitch_rad, pose.yaw_rad)
            origins[i] = pose.position_ned_m + R_nb @ np.asarray(self.position_body_m)
            dirs[i] = R_nb @ R_mount @ rotation_y(float(self.tilt_at(float(t)))) @ d_S[i]
        r = self.world.raycast(origins, dirs, times)
        hit = np.isfinite(r)
        r = r + self.rng.normal(0.0, self.range_sigma_m, r.shape)
        r = np.round(r / self.resolution_m) * self.resolution_m
        drop = self.rng.random(r.shape) < self.dropout_rate
        ok = hit & ~drop
        codes = np.where(ok, SpecialValue.MEASURED, SpecialValue.NO_ECHO).astype(np.uint8)
        return Scan(np.where(ok, r, np.nan), codes, self.angles_rad.copy(), "cm", 0x10, received_s)

    def poses(self, t0: float, t1: float, rate_hz: float = 50.0) -> list[PoseSample]:
        n = int(np.floor((t1 - t0) * rate_hz)) + 1
        return [self.vehicle_at(t0 + k / rate_hz) for k in range(n)]


def run(
    sim: SimScanner,
    perception: object,
    duration_s: float,
    scan_rate_hz: float = 37.5,
    t0: float = 0.0,
    on_scan: Callable[[float, Any], None] | None = None,
) -> None:
    """Feed scans at the rate to ``perception.process_scan`` with a 1 s pose window."""
    from companion.perception import Perception

    assert isinstance(perception, Perception)
    k = 0
    while True:
        t = t0 + 0.05 + k / scan_rate_hz
        if t > t0 + duration_s:
            break
        res = perception.process_scan(sim.scan(t), sim.poses(max(t0, t - 1.0), t))
        if on_scan is not None:
            on_scan(t, res)
        k += 1
