"""When each beam was measured: the explicit latency model.

    scan_end_s = received_s - wire_time_s - fixed_latency_s
    wire_time_s = telegram_bytes * 10 / baud      (8N1: 10 bits a byte; 0 when baud is None)
    telegram_bytes = 2 * n_values + 10 (+ 2 with real-time indices)   (PROTOCOL.md: 732 for 361)

The mirror turns at 75 Hz (13.32 ms); within a turn the beam at angle a (0 = right) fires
a / (2 pi) of a turn after the turn starts (the 180-degree field sweeps right to left in half a
turn). Scans finer than 1 degree are interleaved over several turns (0.5 degree: 2, 0.25: 4),
beam i in turn i mod turns (sitl_mock/lms291/optics.py casts the same way). So with
offset_i = (i mod turns) T + a_i T / (2 pi), beam i fired at scan_end_s - (max offset - offset_i):
the scan ends with the last beam to fire. ``turns_per_scan`` None = from the angle step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.errors import ConfigError
from drivers.lms2xx.scan import MIRROR_PERIOD_S


@dataclass(frozen=True, slots=True)
class BeamTimingModel:
    baud: int | None = 500_000  # None over TCP converters where pacing is unknown: no wire time
    fixed_latency_s: float = 0.0  # sensor-internal delay + host receive latency
    mirror_period_s: float = MIRROR_PERIOD_S
    turns_per_scan: int | None = None
    with_indices: bool = False

    def __post_init__(self) -> None:
        if self.baud is not None and self.baud <= 0:
            raise ConfigError(f"timing.baud must be > 0 or unset, got {self.baud}")
        if self.turns_per_scan is not None and self.turns_per_scan < 1:
            raise ConfigError(f"timing.turns_per_scan must be >= 1, got {self.turns_per_scan}")
        if not (math.isfinite(self.fixed_latency_s) and self.fixed_latency_s >= 0):
            raise ConfigError(f"timing.fixed_latency_s must be >= 0, got {self.fixed_latency_s}")

    def wire_time_s(self, n_values: int) -> float:
        if self.baud is None:
            return 0.0
        n_bytes = 2 * n_values + 10 + (2 if self.with_indices else 0)
        return n_bytes * 10.0 / self.baud

    def scan_end_s(self, received_s: float, n_values: int) -> float:
        return received_s - self.wire_time_s(n_values) - self.fixed_latency_s

    def beam_times_s(
        self, received_s: float, angles_rad: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        n = angles_rad.shape[0]
        end = self.scan_end_s(received_s, n)
        if n == 0:
            return np.zeros(0)
        out: NDArray[np.float64] = end - self.beam_lags_s(angles_rad)
        return out

    def beam_lags_s(self, angles_rad: NDArray[np.float64]) -> NDArray[np.float64]:
        """How long before the scan's end each beam fired (>= 0): beam_times_s is
        scan_end_s - this, and it depends on the angles only (cache it per angle grid)."""
        n = angles_rad.shape[0]
        if n == 0:
            return np.zeros(0)
        k = self.turns_per_scan
        if k is None:
            span = abs(float(angles_rad[-1] - angles_rad[0]))
            step_deg = math.degrees(span / (n - 1)) if n > 1 else 1.0
            k = max(1, round(1.0 / step_deg)) if step_deg > 0 else 1
        T = self.mirror_period_s
        offset = (np.arange(n) % k) * T + angles_rad * (T / (2.0 * math.pi))
        out: NDArray[np.float64] = float(offset.max()) - offset
        return out
