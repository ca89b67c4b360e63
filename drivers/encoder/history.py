"""Tilt history with receive times: interpolation at beam times, silence and jump detection.

Pure logic on explicit times (no clock inside): the reader task feeds samples, perception asks for
the tilt at each beam's time and for the encoder's health at ``now_s``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.errors import ConfigError
from companion.jit import kernel

from .frame import TiltSample

F64 = NDArray[np.float64]
B1 = NDArray[np.bool_]


@dataclass(frozen=True, slots=True)
class TiltHistoryConfig:
    """Limits that say when the encoder cannot be trusted.

    ``max_rate_deg_s``: a nodding mount cannot turn faster; a step implying more is a jump
    (a slipped or re-zeroed encoder, a corrupted frame). ``silence_s``: no frame for this long
    means the encoder is silent. ``max_gap_s``: beams between two samples further apart than this
    get no tilt. ``jump_hold_s``: after a jump the tilt stays suspect for this long.
    """

    capacity: int = 4096
    max_rate_deg_s: float = 400.0
    jump_tolerance_deg: float = 1.0
    silence_s: float = 0.1
    max_gap_s: float = 0.05
    max_extrapolation_s: float = 0.02
    jump_hold_s: float = 0.5

    def __post_init__(self) -> None:
        if self.capacity < 4:
            raise ConfigError(f"encoder history capacity must be >= 4, got {self.capacity}")
        for name in ("max_rate_deg_s", "silence_s", "max_gap_s"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"encoder.{name} must be > 0, got {getattr(self, name)}")


@dataclass(frozen=True, slots=True)
class EncoderHealth:
    """The encoder's state at ``now_s``: ``ok`` is False when silent or recently jumped."""

    ok: bool
    silent: bool
    jumped: bool
    age_s: float  # since the last sample (inf when none yet)
    samples: int
    jumps: int
    out_of_order: int
    reason: str  # "" when ok


@kernel(
    "void(float64[:], float64[:], float64[:], float64, float64, float64, float64[:], boolean[:])"
)
def _interpolate_kernel(
    t: F64,
    v: F64,
    q: F64,
    max_extrapolation_s: float,
    max_gap_s: float,
    max_rate_rad_s: float,
    tilt: F64,
    ok: B1,
) -> None:  # pragma: no cover (compiled; tested against the same maths in numpy)
    """Per query: the samples around it (numpy's searchsorted, side right, clipped to the
    inner pairs), linear interpolation, and whether it lies inside the trusted span.

    Outside the span the pair's slope is extrapolated, when it is one the mount can turn. Two
    samples close in time (or read in one poll: the same stamp) can differ by up to the jump
    tolerance without being a jump, and their "slope" is then jitter over nothing: the nearer
    sample is held instead, so the error is the mount's true motion only. When they are a
    subnormal apart the weight overflows (inf * 0 = NaN): the pair's own slope is used
    directly. Every answer to a finite query from finite samples is finite, and a tilt that is
    not (a NaN sample handed in) is never trusted.
    """
    n = t.shape[0]
    for k in range(q.shape[0]):
        x = q[k]
        a, b = 0, n
        while a < b:  # first index with t > x
            m = (a + b) >> 1
            if t[m] <= x:
                a = m + 1
            else:
                b = m
        hi = min(max(a, 1), n - 1)
        lo = hi - 1
        dt = t[hi] - t[lo]
        dv = v[hi] - v[lo]
        w = (x - t[lo]) / dt if dt > 0 else 0.0
        within_rate = abs(dv) <= max_rate_rad_s * dt
        if (x < t[lo] or x > t[hi]) and not (within_rate and abs(w) < np.inf):
            edge = lo if x < t[lo] else hi
            if within_rate:
                tilt[k] = v[edge] + dv / dt * (x - t[edge])
            else:
                tilt[k] = v[edge]
        else:
            tilt[k] = v[lo] + w * dv
        ok[k] = (x >= t[0] and x <= t[n - 1] + max_extrapolation_s and dt <= max_gap_s) and tilt[
            k
        ] == tilt[k]


class TiltHistory:
    """Ring buffer of (receive time, tilt) samples.

    Each sample is stored twice, at ``i`` and ``i + capacity``, so the samples oldest first are
    always one contiguous slice: the per-scan interpolation reads a view instead of gathering
    the whole ring (a 4096-sample copy per scan once the ring has wrapped).
    """

    def __init__(self, config: TiltHistoryConfig | None = None) -> None:
        self.config = config or TiltHistoryConfig()
        n = self.config.capacity
        self._t = np.zeros(2 * n)
        self._v = np.zeros(2 * n)
        self._count = 0  # total accepted
        self.jumps = 0
        self.out_of_order = 0
        self._jump_times: list[float] = []
        # the newest sample as Python floats: every add compares with it (no array reads)
        self._last: tuple[float, float] | None = None

    def __len__(self) -> int:
        return min(self._count, self.config.capacity)

    def _ordered(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        n = self.config.capacity
        if self._count <= n:
            return self._t[: self._count], self._v[: self._count]
        start = self._count % n
        return self._t[start : start + n], self._v[start : start + n]

    @property
    def last(self) -> tuple[float, float] | None:
        return self._last

    def add(self, sample: TiltSample) -> bool:
        """Store a sample; returns False when it was a jump (it is stored anyway, as the new
        truth after a re-zero) and counts samples older than the newest (dropped)."""
        return self.add_reading(sample.time_s, sample.tilt_rad)

    def add_reading(self, time_s: float, tilt_rad: float) -> bool:
        """:meth:`add` of the sample with these fields (replay has them without the object)."""
        last = self._last
        is_jump = False
        if last is not None:
            dt = time_s - last[0]
            if dt < 0.0:
                self.out_of_order += 1
                return True
            allowed = math.radians(self.config.max_rate_deg_s * dt + self.config.jump_tolerance_deg)
            if abs(tilt_rad - last[1]) > allowed:
                is_jump = True
                self.jumps += 1
                self._jump_times.append(time_s)
                del self._jump_times[:-16]
        n = self.config.capacity
        i = self._count % n
        self._t[i] = self._t[i + n] = time_s
        self._v[i] = self._v[i + n] = tilt_rad
        self._count += 1
        # float() gives the value the float64 ring holds: ``last`` is what interpolation reads
        self._last = (float(time_s), float(tilt_rad))
        return not is_jump

    def tilt_rad_at(
        self, times_s: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """Tilt at each time (linear interpolation) and whether it is trustworthy.

        Not trustworthy: before the oldest sample, beyond the newest by more than
        ``max_extrapolation_s``, between samples more than ``max_gap_s`` apart, or across a jump.
        """
        t, v = self._ordered()
        shape = np.shape(times_s)  # the answers have the query's shape (the kernel's is flat)
        q = np.ascontiguousarray(times_s, dtype=np.float64).reshape(-1)
        if t.shape[0] < 2:
            return np.zeros(shape), np.zeros(shape, dtype=bool)
        cfg = self.config
        tilt = np.empty_like(q)
        ok = np.empty(q.shape, dtype=bool)
        rate = math.radians(cfg.max_rate_deg_s)
        _interpolate_kernel(t, v, q, cfg.max_extrapolation_s, cfg.max_gap_s, rate, tilt, ok)
        for tj in self._jump_times:
            # The sample before a jump and the jump sample are from different "zeros": no
            # interpolation across it, and a hold afterwards while it may still be settling.
            ok &= ~((q < tj + cfg.jump_hold_s) & (q > tj - cfg.max_gap_s))
        return tilt.reshape(shape), ok.reshape(shape)

    def health(self, now_s: float) -> EncoderHealth:
        last = self.last
        age = math.inf if last is None else now_s - last[0]
        silent = age > self.config.silence_s
        jumped = any(now_s - tj < self.config.jump_hold_s for tj in self._jump_times)
        reason = ""
        if last is None:
            reason = "encoder: no frame received yet"
        elif silent:
            reason = f"encoder silent for {age:.3f} s"
        elif jumped:
            reason = "encoder tilt jumped (re-zeroed, slipped or corrupted frame)"
        return EncoderHealth(
            ok=not (silent or jumped),
            silent=silent,
            jumped=jumped,
            age_s=age,
            samples=self._count,
            jumps=self.jumps,
            out_of_order=self.out_of_order,
            reason=reason,
        )
