"""Rotations and pose interpolation (pure numpy, radians, NED/FRD frames as drivers/lms2xx/scan.py).

Stacks of rotation matrices have shape (N, 3, 3); ``R_a_from_b @ v_b = v_a``.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from dataclasses import dataclass
from operator import attrgetter
from typing import TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.jit import kernel
from companion.types import PoseSample

F64 = NDArray[np.float64]

# Kernel argument types: any layout, writable (read-only array types take numba three times
# as long to compile; read-only inputs are copied first, :func:`writable`).
_F1 = "float64[:]"
_F2 = "float64[:, :]"

DT = TypeVar("DT", bound=np.generic)


def writable(a: ArrayLike, dtype: type[DT]) -> NDArray[DT]:
    """``a`` as an array of ``dtype`` a kernel can take: itself when it already is one, else a
    copy (a read-only view, say of a decoded recording's buffer)."""
    out: NDArray[DT] = np.asarray(a, dtype=dtype)
    if not out.flags.writeable:
        out = out.copy()
    return out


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


# (a C-level key for bisect: a Python function call per probe costs more than the probe)
_time = attrgetter("time_s")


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
    None and the caller rotates by the angles. The three (N, 3) arrays are views of one
    (N, 9) buffer."""
    q = writable(q, np.float64)
    m = q.shape[0]
    if m == 1:
        q_lo = q_hi = float(q[0])
    else:
        q_lo = float(q.min()) if m else 0.0
        q_hi = float(q.max()) if m else 0.0
    rows = pose_rows(samples, q_lo, q_hi) if m else pose_rows(samples, math.inf, -math.inf)
    if rows is None:
        z = np.zeros((m, 3))
        return z, z.copy(), z.copy(), _EYE3.copy(), np.zeros(m, dtype=bool)
    vals = np.empty((m, 9))
    ok = np.empty(m, dtype=np.bool_)
    same_att = _interp_pose_kernel(rows, q, q_lo, q_hi, max_extrapolation_s, vals, ok)
    R_const = None
    if same_att:
        a0 = rows[0, 7:10].tolist()
        R_const = rot_ned_from_body_one(a0[0], a0[1], a0[2])
    return vals[:, 0:3], vals[:, 3:6], vals[:, 6:9], R_const, ok


def pose_rows(samples: Sequence[PoseSample], q_lo: float, q_hi: float) -> F64 | None:
    """The history's samples that times in ``q_lo`` .. ``q_hi`` fall between (and one beyond
    each end) as rows for :func:`_interp_pose_kernel`: (n, 10) of time, position, velocity,
    roll/pitch/yaw; None without samples. ``q_lo > q_hi``: the whole history."""
    n_all = len(samples)
    i0, i1 = 0, n_all
    if n_all > 4 and not q_lo > q_hi:  # (NaN: bracketed, as np.min and bisect make it)
        # Only the samples bracketing the asked span matter: convert those, not the history.
        i0 = max(bisect.bisect_right(samples, q_lo, key=_time) - 1, 0)
        i1 = min(bisect.bisect_left(samples, q_hi, key=_time) + 1, n_all)
    if i1 <= i0:
        return None
    rows: F64 = np.array([_sample_row(samples[i]) for i in range(i0, i1)], dtype=np.float64)
    return rows


# Each sample's row, converted once: a scan's poses are mostly the previous scan's (the history
# keeps its PoseSample objects), and the conversion is most of the cost of a few samples. Keyed
# by id with the sample kept in the value, so an id is not reused while its entry lives.
_ROWS: dict[int, tuple[PoseSample, tuple[float, ...]]] = {}
_ROWS_MAX = 512


def _sample_row(s: PoseSample) -> tuple[float, ...]:
    hit = _ROWS.get(id(s))
    if hit is not None and hit[0] is s:
        return hit[1]
    row = (
        float(s.time_s),
        *_floats(s.position_ned_m),
        *_floats(s.velocity_ned_m_s),
        float(s.roll_rad),
        float(s.pitch_rad),
        float(s.yaw_rad),
    )
    if len(_ROWS) >= _ROWS_MAX:
        _ROWS.clear()
    _ROWS[id(s)] = (s, row)
    return row


@kernel(f"boolean({_F2}, {_F1}, float64, float64, float64, float64[:, :], boolean[:])")
def _interp_pose_kernel(
    rows: F64,
    q_s: F64,
    q_lo: float,
    q_hi: float,
    max_extrapolation_s: float,
    out: F64,
    ok: NDArray[np.bool_],
) -> bool:
    """Pose rows (position NED m, velocity NED m/s, roll/pitch/yaw rad) at each time ``q_s``
    into ``out`` (N, 9) from the history's ``rows`` (n >= 1, :func:`pose_rows`, sorted by time,
    repeats allowed: the first of a repeat). Each angle is unwrapped from the first sample's
    (the short way to the next), then everything is linear between samples and held at the
    ends; after the newest sample (or with NaN times, or a negative limit) the position
    continues with the newest velocity. ``ok``: the time is not before the oldest sample (1 ns
    slack) and, extrapolating, at most ``max_extrapolation_s`` after the newest. NaN times
    give NaN rows (one sample: NaN position only) and ok False. ``q_lo``, ``q_hi``: the least
    and greatest of ``q_s`` (NaN if one is). Returns whether every sample has the same
    attitude (one rotation then serves every time)."""
    n = rows.shape[0]
    t_s = rows[:, 0]
    pve = np.empty((n, 9))
    same_att = True
    turn_r = turn_p = turn_y = 0.0  # whole turns removed so far, per angle
    two_pi = 2.0 * np.pi
    strict = True
    for i in range(n):
        for c in range(6):
            pve[i, c] = rows[i, 1 + c]
        if i > 0:
            strict = strict and rows[i - 1, 0] < rows[i, 0]
            d_r = rows[i, 7] - rows[i - 1, 7]
            d_p = rows[i, 8] - rows[i - 1, 8]
            d_y = rows[i, 9] - rows[i - 1, 9]
            if d_r != 0.0 or d_p != 0.0 or d_y != 0.0 or d_r != d_r or d_p != d_p or d_y != d_y:
                same_att = False
                # whole turns, np.round(d / 2 pi) * 2 pi (half to even; NaN, inf pass)
                turn_r += np.rint(d_r / two_pi) * two_pi
                turn_p += np.rint(d_p / two_pi) * two_pi
                turn_y += np.rint(d_y / two_pi) * two_pi
        pve[i, 6] = rows[i, 7] - turn_r
        pve[i, 7] = rows[i, 8] - turn_p
        pve[i, 8] = rows[i, 9] - turn_y
    t_first = t_s[0]
    t_last = t_s[n - 1]
    extrapolate = q_hi > t_last or not (np.isfinite(q_lo + q_hi) and max_extrapolation_s >= 0)
    for i in range(q_s.shape[0]):
        q = q_s[i]
        if n == 1:
            for c in range(9):
                out[i, c] = pve[0, c]
        else:
            # searchsorted(t, q, "right") clipped to 1 .. n - 1 (NaN sorts last); with two
            # samples (a scan's poses mostly fall between two) that is 1 whatever q is
            hi = 1
            if n > 2:
                lo_i = 0
                hi_i = n
                while lo_i < hi_i:
                    mid = (lo_i + hi_i) // 2
                    if q < t_s[mid]:
                        hi_i = mid
                    else:
                        lo_i = mid + 1
                hi = min(max(lo_i, 1), n - 1)
            lo = hi - 1
            dt = t_s[hi] - t_s[lo]
            if strict:
                # Hat-function weights of the fractional sample index, as np.interp gives it
                # (held at the ends): the same rounding as a weights-times-rows product.
                if q <= t_first:
                    f = 0.0
                elif q >= t_last:
                    f = n - 1.0
                else:
                    f = (1.0 / dt) * (q - t_s[lo]) + lo
                w_lo = max(1.0 - abs(f - lo), 0.0)
                w_hi = max(1.0 - abs(f - hi), 0.0)
                if q != q:
                    w_lo = w_hi = q
                for c in range(9):
                    out[i, c] = w_lo * pve[lo, c] + w_hi * pve[hi, c]
            else:
                w = (q - t_s[lo]) / dt if dt > 0 else 0.0
                w = min(max(w, 0.0), 1.0) if w == w else w
                for c in range(9):
                    out[i, c] = pve[lo, c] + w * (pve[hi, c] - pve[lo, c])
        if extrapolate:
            beyond = q - t_last
            if beyond < 0.0:
                beyond = 0.0
            for c in range(3):
                out[i, c] += beyond * pve[n - 1, 3 + c]
            ok[i] = q >= t_first - 1e-9 and beyond <= max_extrapolation_s
        else:
            ok[i] = q >= t_first - 1e-9
    return same_att


def _floats(v: Sequence[float] | F64) -> Sequence[float]:
    """A 3-vector's items as Python floats (unpacking an array makes numpy scalars, slowly)."""
    out: Sequence[float] = v.tolist() if isinstance(v, np.ndarray) else v
    return out


_EYE3 = np.eye(3)


def window_rows(samples: Sequence[PoseSample]) -> F64 | None:
    """The samples' rows when ``samples`` carries them ready (autopilot.state.PoseWindow, the
    daemon's pose window: an attribute ``rows``, (n, 10) float64 in :func:`pose_rows`' layout,
    row i sample i's), else None (the caller converts the samples it needs)."""
    rows = getattr(samples, "rows", None)
    if (
        type(rows) is np.ndarray  # (exactly an array, as PoseWindow's; a subclass: converted)
        and rows.flags.writeable  # (the kernels take writable arrays)
        and (rows.dtype is _F64_DTYPE or rows.dtype == np.float64)
        and rows.shape == (len(samples), 10)
    ):
        return rows
    return None


_F64_DTYPE = np.dtype(np.float64)


@kernel(f"boolean({_F2}, float64, float64, float64[:, :])")
def _position_velocity_kernel(
    rows: F64, time_s: float, max_extrapolation_s: float, out: F64
) -> bool:
    """:func:`position_velocity_at` from the samples' ``rows`` (:func:`pose_rows`' layout, all
    of them, time-sorted): position NED (m) into ``out[0]``, velocity NED (m/s) into ``out[1]``;
    returns ok. Python's float arithmetic, in its order: bisect_right of the times clipped to
    1 .. n - 1, the weight max/min-clamped as the builtins do (NaN passes), linear between the
    two samples, then the newest velocity times the time beyond the newest sample."""
    n = rows.shape[0]
    if n == 0:
        for c in range(3):
            out[0, c] = 0.0
            out[1, c] = 0.0
        return False
    hi = 0
    if n > 1:
        lo_i = 0
        hi_i = n
        while lo_i < hi_i:  # bisect.bisect_right
            mid = (lo_i + hi_i) // 2
            if time_s < rows[mid, 0]:
                hi_i = mid
            else:
                lo_i = mid + 1
        hi = min(max(lo_i, 1), n - 1)
    lo = max(hi - 1, 0)
    t_lo = rows[lo, 0]
    dt = rows[hi, 0] - t_lo
    w = 0.0
    if dt > 0:
        w = (time_s - t_lo) / dt
        if w < 0.0:  # max(w, 0.0), then min(w, 1.0), as the builtins compare
            w = 0.0
        if w > 1.0:
            w = 1.0
    for c in range(3):
        out[0, c] = rows[lo, 1 + c] + w * (rows[hi, 1 + c] - rows[lo, 1 + c])
        out[1, c] = rows[lo, 4 + c] + w * (rows[hi, 4 + c] - rows[lo, 4 + c])
    beyond = time_s - rows[n - 1, 0]
    if beyond < 0.0:
        beyond = 0.0
    if beyond > 0:
        for c in range(3):
            out[0, c] = out[0, c] + beyond * rows[n - 1, 4 + c]
    ok: bool = time_s >= rows[0, 0] - 1e-9 and beyond <= max_extrapolation_s
    return ok


def position_velocity_at(
    samples: Sequence[PoseSample], time_s: float, max_extrapolation_s: float = 0.05
) -> tuple[F64, F64, bool]:
    """:func:`interpolate_poses` at one time, position and velocity only (no arrays of times,
    no rotations): (position_ned_m, velocity_ned_m_s, ok), linear between the two samples
    around ``time_s`` (held at the ends), the position continued with the newest velocity
    after the newest sample; ok: not before the oldest sample (1 ns slack) nor more than
    ``max_extrapolation_s`` after the newest. One compiled call on the samples' rows
    (:func:`window_rows`; other sequences converted first, :func:`pose_rows`); the two
    vectors are rows of one (2, 3) array."""
    rows = window_rows(samples)
    if rows is None:
        rows = plain_pose_rows(samples)
    out = np.empty((2, 3))
    ok = _position_velocity_kernel(rows, float(time_s), float(max_extrapolation_s), out)
    return out[0], out[1], ok


def plain_pose_rows(samples: Sequence[PoseSample]) -> F64:
    """All the samples' rows (:func:`pose_rows`' layout) for a sequence without ready ones
    (:func:`window_rows` None): an empty (0, 10) array for no samples."""
    rows = pose_rows(samples, math.inf, -math.inf)  # (all of them: the kernels bisect)
    return _NO_ROWS if rows is None else rows


_NO_ROWS = np.zeros((0, 10))  # (empty: nothing in it to protect)
