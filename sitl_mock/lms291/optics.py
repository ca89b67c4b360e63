"""Which way and when each beam of a scan looks, and what it hits in the world.

Beam timing (PROTOCOL.md, "Rates and range"): the mirror turns at 75 Hz (13.32 ms). One turn
sweeps the 180-degree field right to left in half a turn (6.66 ms): the beam at angle a
(0 = right) fires a/360 of a turn after the turn starts. A 1-degree scan takes one turn; finer
scans are interleaved over several turns (0.5 degree: two turns, 0.25 degree: four), turn k
measuring the beams i with i mod turns = k.

Each beam is cast from the scanner pose at its own instant: ``pose_at`` is sampled at the
scan's first, middle and last beam; the origin is interpolated linearly, each beam takes the
orientation of the nearest sample (a vehicle yawing at 90 deg/s turns 0.45 deg in the 5 ms one
sample stands for). The nodding tilt is evaluated at every beam's own time when ``tilt_at``
takes arrays (``SweepProfile.tilt_rad`` does), else sampled 9 times across the scan.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import NDArray

from drivers.lms2xx.scan import MIRROR_PERIOD_S, beam_directions_scanner
from sitl_mock.world import PoseFn, RayHits, TiltFn, World

FloatArray = NDArray[np.float64]

_POSE_SAMPLES = 3
_TILT_SAMPLES = 9


@dataclass(frozen=True, slots=True)
class Variant:
    """Scan angle (100 or 180 degrees) and resolution (in 1/100 degree: 100, 50, 25)."""

    angle_deg: int = 180
    resolution_cdeg: int = 50

    @property
    def n_values(self) -> int:
        return self.angle_deg * 100 // self.resolution_cdeg + 1

    @property
    def start_deg(self) -> float:
        return (180 - self.angle_deg) / 2.0

    @property
    def turns(self) -> int:
        """Mirror turns one full scan takes (its beams are interleaved over them)."""
        return max(1, 100 // self.resolution_cdeg)

    @property
    def scan_period_s(self) -> float:
        return self.turns * MIRROR_PERIOD_S

    def angles_rad(self) -> FloatArray:
        deg = self.start_deg + np.arange(self.n_values) * (self.resolution_cdeg / 100.0)
        out: FloatArray = np.radians(deg)
        return out

    def beam_offsets_s(self) -> FloatArray:
        """Time of each beam after the scan's first turn starts."""
        return _tables(self).offsets_s.copy()

    @property
    def completion_offset_s(self) -> float:
        """When the scan's last beam fires, after the scan starts."""
        return _tables(self).last_offset_s


@dataclass(frozen=True, slots=True, eq=False)
class _Tables:
    """Everything about a variant's beams that is the same on every scan (computed once).

    The pose is sampled at _POSE_SAMPLES evenly spaced instants from the first to the last beam;
    ``segment``/``weight`` place each beam between two samples (its origin is interpolated
    linearly between them).
    """

    offsets_s: FloatArray  # beam time after the scan starts
    directions_s: FloatArray  # (N, 3) beam directions in S at zero tilt
    first_offset_s: float
    last_offset_s: float
    segment: NDArray[np.intp]  # (N,) sample index j: the beam lies between samples j and j + 1
    weight: FloatArray  # (N, 1) its position between them, 0..1
    rows: NDArray[np.intp]  # (N,) 0..N-1


@lru_cache(maxsize=16)
def _tables(v: Variant) -> _Tables:
    i = np.arange(v.n_values)
    angle_deg = v.start_deg + i * (v.resolution_cdeg / 100.0)
    offsets: FloatArray = ((i % v.turns) + angle_deg / 360.0) * MIRROR_PERIOD_S
    d_s = beam_directions_scanner(np.radians(angle_deg))
    lo, hi = float(offsets.min()), float(offsets.max())
    span = max(hi - lo, 1e-12)
    u = (offsets - lo) / span * (_POSE_SAMPLES - 1)  # 0 .. samples-1
    segment = np.clip(np.floor(u), 0, _POSE_SAMPLES - 2).astype(np.intp)
    weight = (u - segment)[:, None]
    for a in (offsets, d_s, segment, weight):
        a.flags.writeable = False
    rows = np.arange(v.n_values)
    rows.flags.writeable = False
    return _Tables(offsets, d_s, lo, hi, segment, weight, rows)


def _tilts_rad(tilt_at: TiltFn, times: FloatArray) -> FloatArray:
    """The tilt at each beam time: one vectorised call when ``tilt_at`` takes arrays (as
    SweepProfile.tilt_rad does), else samples across the scan, interpolated."""
    fn: Any = tilt_at
    try:
        out = np.asarray(fn(times), dtype=np.float64)
    except (TypeError, ValueError):
        out = np.empty(0)
    if out.shape == times.shape:
        return out
    t_lo, t_hi = float(times.min()), float(times.max())
    tilt_t = np.linspace(t_lo, t_hi, _TILT_SAMPLES)
    samples = np.array([float(tilt_at(float(t))) for t in tilt_t])
    interp: FloatArray = np.interp(times, tilt_t, samples)
    return interp


def cast_scan(
    world: World,
    variant: Variant,
    scan_start_s: float,
    pose_at: PoseFn,
    tilt_at: TiltFn | None = None,
) -> tuple[RayHits, FloatArray]:
    """Cast one scan's beams at their own instants; returns the hits and the beam times.

    Convention (drivers/lms2xx/scan.py): d_NED = R_ned_from_scanner @ R_y(tilt) @ d_S(a).
    """
    tab = _tables(variant)
    d_s = tab.directions_s
    times = scan_start_s + tab.offsets_s
    # the same instants as np.linspace(first beam, last beam, _POSE_SAMPLES)
    t_lo = scan_start_s + tab.first_offset_s
    t_hi = scan_start_s + tab.last_offset_s
    step = (t_hi - t_lo) / (_POSE_SAMPLES - 1)
    sample_t = [t_lo + j * step for j in range(_POSE_SAMPLES - 1)] + [t_hi]
    poses = [pose_at(t) for t in sample_t]
    origins = np.array([p.origin_ned_m for p in poses])  # (S, 3)
    seg = tab.segment
    # per segment first (S - 1 rows), then per beam: the same values as indexing both ends
    beam_origin = origins[seg] + tab.weight * (origins[1:] - origins[:-1])[seg]
    rotations = np.array([p.rotation_ned_from_scanner for p in poses])  # (S, 3, 3)
    if tilt_at is not None:
        # R_y(t) @ [x, y, 0] = [x cos t, y, -x sin t]
        tilt = _tilts_rad(tilt_at, times)
        x = d_s[:, 0]
        d_s = np.stack([x * np.cos(tilt), d_s[:, 1], -x * np.sin(tilt)], axis=1)
    # The nearest sample, from this scan's own times (as always: a beam midway between two
    # samples goes the way its rounded time says). Every beam through every sampled
    # orientation ((S, N, 3), a few microseconds), then each beam's own: cheaper than one 3x3
    # product per beam.
    u = (times - t_lo) / max(t_hi - t_lo, 1e-12) * (_POSE_SAMPLES - 1)
    # np.clip's wrapper costs more than the two ufuncs it stands for
    nearest = np.minimum(np.maximum(np.rint(u), 0.0), _POSE_SAMPLES - 1.0).astype(np.intp)
    d_ned = (d_s @ rotations.transpose(0, 2, 1))[nearest, tab.rows]
    # every beam origin lies between two samples: the samples' box bounds them all
    bounds = (t_lo, t_hi, origins.min(axis=0), origins.max(axis=0))
    return world.raycast_hits(beam_origin, d_ned, times, bounds=bounds), times
