"""Rotations and pose interpolation (pure numpy, radians, NED/FRD frames as drivers/lms2xx/scan.py).

Stacks of rotation matrices have shape (N, 3, 3); ``R_a_from_b @ v_b = v_a``.
"""

from __future__ import annotations

import bisect
import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.types import PoseSample

F64 = NDArray[np.float64]


def rot_ned_from_body(roll_rad: F64, pitch_rad: F64, yaw_rad: F64) -> F64:
    """Aerospace ZYX: R = Rz(yaw) @ Ry(pitch) @ Rx(roll), stacked (N, 3, 3)."""
    r = np.atleast_1d(np.asarray(roll_rad, dtype=np.float64))
    p = np.atleast_1d(np.asarray(pitch_rad, dtype=np.float64))
    y = np.atleast_1d(np.asarray(yaw_rad, dtype=np.float64))
    if not r.shape == p.shape == y.shape:
        r, p, y = np.broadcast_arrays(r, p, y)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    cy_sp, sy_sp = cy * sp, sy * sp
    # The nine entries as rows of one array, then one transposing copy: cheaper than np.stack
    # or nine strided assignments.
    rows = np.array(
        (
            cy * cp, cy_sp * sr - sy * cr, cy_sp * cr + sy * sr,
            sy * cp, sy_sp * sr + cy * cr, sy_sp * cr - cy * sr,
            -sp, cp * sr, cp * cr,
        )
    )  # fmt: skip
    out: F64 = rows.reshape(9, -1).T.reshape(*r.shape, 3, 3)
    return out


def rot_ned_from_body_one(roll_rad: float, pitch_rad: float, yaw_rad: float) -> F64:
    """:func:`rot_ned_from_body` for one attitude (3, 3), in Python floats (no array calls)."""
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    cy_sp, sy_sp = cy * sp, sy * sp
    return np.array(
        (
            (cy * cp, cy_sp * sr - sy * cr, cy_sp * cr + sy * sr),
            (sy * cp, sy_sp * sr + cy * cr, sy_sp * cr - cy * sr),
            (-sp, cp * sr, cp * cr),
        )
    )


def rot_y(angle_rad: F64) -> F64:
    """Rotation about y, stacked (N, 3, 3): the nodding mount's tilt (scan.py convention)."""
    a = np.atleast_1d(np.asarray(angle_rad, dtype=np.float64))
    c, s = np.cos(a), np.sin(a)
    out = np.zeros((*a.shape, 3, 3))
    out[..., 0, 0] = c
    out[..., 0, 2] = s
    out[..., 1, 1] = 1.0
    out[..., 2, 0] = -s
    out[..., 2, 2] = c
    return out


@dataclass(frozen=True, slots=True)
class PosesAt:
    """The vehicle's pose interpolated at N times."""

    position_ned_m: F64  # (N, 3)
    velocity_ned_m_s: F64  # (N, 3)
    R_ned_from_body: F64  # (N, 3, 3)
    ok: NDArray[np.bool_]  # (N,) False where the history does not cover the time


def _time(sample: PoseSample) -> float:
    return sample.time_s


def interpolate_poses(
    samples: Sequence[PoseSample], times_s: F64, max_extrapolation_s: float = 0.05
) -> PosesAt:
    """Pose at each time from a time-sorted history.

    Between two samples: linear in position and velocity, and linear in each (unwrapped) Euler
    angle, i.e. small-angle interpolation, accurate for the 10-50 ms between attitude messages.
    After the newest sample, up to ``max_extrapolation_s``: position extrapolated with the
    velocity, attitude held. Times before the oldest or beyond the extrapolation limit: ok=False.
    """
    q = np.asarray(times_s, dtype=np.float64)
    p, v, angles, R_const, ok = interpolate_pose_parts(samples, q, max_extrapolation_s)
    if R_const is not None:
        R = np.broadcast_to(R_const, (q.shape[0], 3, 3)).copy()
    else:
        R = rot_ned_from_body(angles[:, 0], angles[:, 1], angles[:, 2])
    return PosesAt(p, v, R, ok)


def interpolate_pose_parts(
    samples: Sequence[PoseSample], q: F64, max_extrapolation_s: float = 0.05
) -> tuple[F64, F64, F64, F64 | None, NDArray[np.bool_]]:
    """:func:`interpolate_poses` without building the rotations: (position (N, 3), velocity
    (N, 3), roll/pitch/yaw (N, 3), R, ok), R one (3, 3) rotation when the attitude is the same
    at every sample the times fall between (hover, level cruise: one rotation for all), else
    None and the caller rotates by the angles."""
    n_all = len(samples)
    m = q.shape[0]
    if m == 1:
        q_lo = q_hi = float(q[0])
    else:
        q_lo = float(q.min()) if m else 0.0
        q_hi = float(q.max()) if m else 0.0
    if n_all > 4 and m:
        # Only the samples bracketing the asked span matter: convert those, not the history.
        i0 = max(bisect.bisect_right(samples, q_lo, key=_time) - 1, 0)
        i1 = min(bisect.bisect_left(samples, q_hi, key=_time) + 1, n_all)
        samples = [samples[i] for i in range(i0, i1)]  # any Sequence (deque: no slicing)
    n = len(samples)
    if n == 0:
        z = np.zeros((m, 3))
        return z, z.copy(), z.copy(), _EYE3.copy(), np.zeros(m, dtype=bool)
    times_l = [s.time_s for s in samples]
    rows: list[tuple[float, ...]] = []
    angles_l: list[tuple[float, float, float]] = []
    s0 = samples[0]
    att0 = (float(s0.roll_rad), float(s0.pitch_rad), float(s0.yaw_rad))
    same_att = True
    prev = att0
    turn_r = turn_p = turn_y = 0.0  # whole turns removed so far, per angle
    for s in samples:
        a = (float(s.roll_rad), float(s.pitch_rad), float(s.yaw_rad))
        if a != prev:
            same_att = False
            # unwrap: each angle takes the short way to the next sample (a running sum of whole
            # turns, added in the order np.cumsum adds them)
            turn_r += _whole_turns_rad(a[0] - prev[0])
            turn_p += _whole_turns_rad(a[1] - prev[1])
            turn_y += _whole_turns_rad(a[2] - prev[2])
        prev = a
        rows.append((*_floats(s.position_ned_m), *_floats(s.velocity_ned_m_s)))
        angles_l.append((a[0] - turn_r, a[1] - turn_p, a[2] - turn_y))
    pve = np.array([r + a for r, a in zip(rows, angles_l, strict=True)], dtype=np.float64)
    if n == 1:
        vals = np.broadcast_to(pve[0], (m, 9))
    elif all(a < b for a, b in itertools.pairwise(times_l)):
        # Hat-function weights from the fractional sample index (np.interp holds it at the
        # ends): one small matrix product interpolates position, velocity and angles at once.
        f = np.interp(q, np.array(times_l, dtype=np.float64), _arange(n))
        weights = np.maximum(1.0 - np.abs(f[:, None] - _arange(n)), 0.0)
        vals = weights @ pve
    else:
        # Repeated times: the first sample of a repeat, as searchsorted picks it.
        t = np.array(times_l, dtype=np.float64)
        hi = np.clip(np.searchsorted(t, q, side="right"), 1, n - 1)
        lo = hi - 1
        dt = t[hi] - t[lo]
        w = np.clip(np.where(dt > 0, (q - t[lo]) / np.where(dt > 0, dt, 1.0), 0.0), 0.0, 1.0)
        p_lo = pve[lo]
        vals = p_lo + w[:, None] * (pve[hi] - p_lo)
    t_first, t_last = times_l[0], times_l[-1]
    # (NaN times or a negative limit take the general branch, which handles them)
    if q_hi > t_last or not (math.isfinite(q_lo + q_hi) and max_extrapolation_s >= 0):
        # after the newest sample: extrapolate the position with its velocity
        beyond = np.maximum(q - t_last, 0.0)
        p = vals[:, 0:3] + beyond[:, None] * pve[-1, 3:6]
        ok = (q >= t_first - 1e-9) & (beyond <= max_extrapolation_s)
    else:
        p = vals[:, 0:3] + 0.0  # a copy, as the extrapolating branch makes
        ok = q >= t_first - 1e-9 if q_lo < t_first - 1e-9 else np.ones(m, dtype=bool)
    R_const = None
    if same_att:
        R_const = rot_ned_from_body_one(*att0)
    return p, vals[:, 3:6], vals[:, 6:9], R_const, ok


_TWO_PI = 2.0 * np.pi


def _floats(v: Sequence[float] | F64) -> Sequence[float]:
    """A 3-vector's items as Python floats (unpacking an array makes numpy scalars, slowly)."""
    out: Sequence[float] = v.tolist() if isinstance(v, np.ndarray) else v
    return out


def _whole_turns_rad(step_rad: float) -> float:
    """np.round(step / 2 pi) * 2 pi for one float (NaN and inf pass through, as in numpy)."""
    k = step_rad / _TWO_PI
    if not math.isfinite(k):
        return k * _TWO_PI
    return round(k) * _TWO_PI


_EYE3 = np.eye(3)
_ARANGE: dict[int, F64] = {}


def _arange(n: int) -> F64:
    a = _ARANGE.get(n)
    if a is None:
        a = np.arange(n, dtype=np.float64)
        a.setflags(write=False)
        if len(_ARANGE) < 64:
            _ARANGE[n] = a
    return a


def position_velocity_at(
    samples: Sequence[PoseSample], time_s: float, max_extrapolation_s: float = 0.05
) -> tuple[F64, F64, bool]:
    """:func:`interpolate_poses` at one time, position and velocity only (no arrays of times,
    no rotations): (position_ned_m, velocity_ned_m_s, ok). In Python floats (the same
    operations, in the same order, as on 3-vectors: each array call costs more than these)."""
    n = len(samples)
    if n == 0:
        return np.zeros(3), np.zeros(3), False
    hi = min(max(bisect.bisect_right(samples, time_s, key=_time), 1), n - 1) if n > 1 else 0
    lo = max(hi - 1, 0)
    s_lo, s_hi, s_last = samples[lo], samples[hi], samples[-1]
    p_lo, v_lo = _vec3(s_lo.position_ned_m), _vec3(s_lo.velocity_ned_m_s)
    dt = s_hi.time_s - s_lo.time_s
    w = min(max((time_s - s_lo.time_s) / dt, 0.0), 1.0) if dt > 0 else 0.0
    p_hi, v_hi = _vec3(s_hi.position_ned_m), _vec3(s_hi.velocity_ned_m_s)
    p = [a + w * (b - a) for a, b in zip(p_lo, p_hi, strict=True)]
    v = [a + w * (b - a) for a, b in zip(v_lo, v_hi, strict=True)]
    beyond = max(time_s - s_last.time_s, 0.0)
    if beyond > 0:
        p = [a + beyond * b for a, b in zip(p, _vec3(s_last.velocity_ned_m_s), strict=True)]
    ok = time_s >= samples[0].time_s - 1e-9 and beyond <= max_extrapolation_s
    return np.array(p), np.array(v), ok


def _vec3(v: Sequence[float] | F64) -> list[float]:
    """A 3-vector (array of any shape holding three, or a sequence) as three Python floats."""
    if isinstance(v, np.ndarray):
        out: list[float] = v.astype(np.float64, copy=False).reshape(3).tolist()
        return out
    return [float(x) for x in v]
