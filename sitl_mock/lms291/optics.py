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

from companion.jit import kernel
from drivers.lms2xx.scan import MIRROR_PERIOD_S, beam_directions_scanner
from sitl_mock.world import MountedPoseFn, PoseFn, RayHits, TiltFn, World

FloatArray = NDArray[np.float64]

_POSE_SAMPLES = 3
_NO_TILT = np.zeros(0)  # an untilted scan (the kernel does not read it)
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
    segment: NDArray[np.int64]  # (N,) sample index j: the beam lies between samples j and j + 1
    weight: FloatArray  # (N,) its position between them, 0..1


@lru_cache(maxsize=16)
def _tables(v: Variant) -> _Tables:
    i = np.arange(v.n_values)
    angle_deg = v.start_deg + i * (v.resolution_cdeg / 100.0)
    offsets: FloatArray = ((i % v.turns) + angle_deg / 360.0) * MIRROR_PERIOD_S
    d_s = beam_directions_scanner(np.radians(angle_deg))
    lo, hi = float(offsets.min()), float(offsets.max())
    span = max(hi - lo, 1e-12)
    u = (offsets - lo) / span * (_POSE_SAMPLES - 1)  # 0 .. samples-1
    segment = np.clip(np.floor(u), 0, _POSE_SAMPLES - 2).astype(np.int64)
    weight = u - segment
    # shared by every scan: writable only because the kernel's signature takes writable arrays
    return _Tables(offsets, np.ascontiguousarray(d_s, dtype=np.float64), lo, hi, segment, weight)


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


@kernel(
    "void(float64[:, :], float64[:], boolean, float64[:, :], float64[:, :, :], int64[:], "
    "float64[:], float64[:], float64, float64, float64[:, :], float64[:, :])"
)
def _beams_kernel(
    directions_s: FloatArray,
    tilt_rad: FloatArray,
    tilted: bool,
    origins_ned_m: FloatArray,
    rotations_ned_from_scanner: NDArray[np.float64],
    segment: NDArray[np.int64],
    weight: FloatArray,
    times_s: FloatArray,
    t_lo_s: float,
    t_hi_s: float,
    out_origin_ned_m: FloatArray,
    out_direction_ned: FloatArray,
) -> None:
    """Each beam's origin and direction in NED from the scan's sampled poses.

    Origin: linear between pose samples ``segment[i]`` and the next, at ``weight[i]``.
    Direction: d_NED = R_ned_from_scanner @ R_y(tilt) @ d_S(a) (drivers/lms2xx/scan.py), with
    R_y(t) @ [x, y, 0] = [x cos t, y, -x sin t] when ``tilted``, and R the orientation of the
    sample nearest the beam's time (its rounded position between the first and last beam).
    """
    span = max(t_hi_s - t_lo_s, 1e-12)
    last = origins_ned_m.shape[0] - 1
    for i in range(directions_s.shape[0]):
        j = segment[i]
        w = weight[i]
        for c in range(3):
            o0 = origins_ned_m[j, c]
            out_origin_ned_m[i, c] = o0 + w * (origins_ned_m[j + 1, c] - o0)
        x, y, z = directions_s[i, 0], directions_s[i, 1], directions_s[i, 2]
        if tilted:
            tl = tilt_rad[i]
            x, z = x * np.cos(tl), -x * np.sin(tl)
        u = (times_s[i] - t_lo_s) / span * last
        # (a NaN time takes the first sample: an index from NaN would read out of bounds)
        k = int(min(max(np.rint(u), 0.0), float(last))) if u == u else 0
        for c in range(3):
            rot = rotations_ned_from_scanner[k, c]
            out_direction_ned[i, c] = x * rot[0] + y * rot[1] + z * rot[2]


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
    times = scan_start_s + tab.offsets_s
    # the same instants as np.linspace(first beam, last beam, _POSE_SAMPLES)
    t_lo = scan_start_s + tab.first_offset_s
    t_hi = scan_start_s + tab.last_offset_s
    step = (t_hi - t_lo) / (_POSE_SAMPLES - 1)
    sample_t = [t_lo + j * step for j in range(_POSE_SAMPLES - 1)] + [t_hi]
    if isinstance(pose_at, MountedPoseFn):
        # a scanner on a mount (every emulator's): the samples stacked as they are computed
        origins, rotations = pose_at.poses_at(sample_t)
    else:
        poses = [pose_at(t) for t in sample_t]
        origins = np.array([p.origin_ned_m for p in poses], dtype=np.float64)  # (S, 3)
        rotations = np.array([p.rotation_ned_from_scanner for p in poses], dtype=np.float64)
    tilt = _NO_TILT if tilt_at is None else _tilts_rad(tilt_at, times)
    n = variant.n_values
    beam_origin = np.empty((n, 3))
    d_ned = np.empty((n, 3))
    _beams_kernel(
        tab.directions_s,
        tilt,
        tilt_at is not None,
        origins,
        rotations,
        tab.segment,
        tab.weight,
        times,
        t_lo,
        t_hi,
        beam_origin,
        d_ned,
    )
    return world.raycast_hits(beam_origin, d_ned, times), times
