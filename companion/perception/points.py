"""Spherical to Cartesian: a whole scan's returns as points in body FRD and local NED at once.

For beam i (range r_i, angle a_i, time t_i, tilt t(t_i)), drivers/lms2xx/scan.py's convention:
    p_body_i = p_mount + R_mount @ R_y(tilt_i) @ (r_i d_S(a_i))
    p_ned_i  = p_vehicle(t_i) + R_ned_from_body(t_i) @ p_body_i
Special values (NaN ranges) never become points.

What depends only on the angle grid and the timing model (beam lags, sin/cos of the angles) and,
for a FixedTilt mount, each beam's direction in body FRD is computed once and cached by value;
when the vehicle's attitude is the same over the whole scan, one rotation serves every return.
Per scan, two compiled kernels (companion.jit): one picks the valid returns and their times,
the other interpolates the poses and fills every return's columns (ScanPoints.columns); for
a fixed tilt the fill kernel picks them itself, and Perception.process_scan calls it together
with segmentation's kernel (segmentation.points_and_measurements).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import NDArray

from companion.errors import LocalUsageError
from companion.jit import kernel
from companion.types import PoseSample
from drivers.lms2xx.scan import Scan, SpecialValue

from .geometry import _interp_pose_kernel, pose_rows, rot_y, window_rows, writable
from .mount import FixedTilt, ScannerMount
from .slots import slot_setters
from .timing import BeamTimingModel

F64 = NDArray[np.float64]

# Kernel argument types: any layout, writable (read-only array types take numba three times
# as long to compile; a caller's read-only array is copied first, geometry.writable).
_F1 = "float64[:]"
_F2 = "float64[:, :]"
_I1 = "int64[:]"
_B1 = "boolean[:]"
_U8 = "uint8[:]"

# Codes that mean "the sensor could not measure" (as opposed to "nothing there").
BLIND_CODES = (
    SpecialValue.DAZZLED,
    SpecialValue.OPERATION_OVERFLOW,
    SpecialValue.SNR_TOO_SMALL,
    SpecialValue.CHANNEL1_ERROR,
)
# Plain ints: comparing an array with an IntEnum member costs microseconds per call.
_BLIND_LO, _BLIND_HI = int(min(BLIND_CODES)), int(max(BLIND_CODES))
assert set(BLIND_CODES) == set(range(_BLIND_LO, _BLIND_HI + 1))  # a contiguous range of codes
_MEASURED = int(SpecialValue.MEASURED)


@dataclass(frozen=True, slots=True)
class _Grid:
    """What depends only on a scan's angles and the timing model, computed once per grid."""

    lag_s: F64  # (n,) how long before the scan's last beam each beam fired
    sin_a: F64  # (n,)
    cos_a: F64  # (n,)
    step_rad: float  # signed angle step
    mid: int  # the middle beam
    angle_min_rad: float  # the angles' extremes (the tracker's visibility tests)
    angle_max_rad: float
    # (6, n) as _fill_returns_kernel takes a grid: rows lag, sin, cos (the fields above are
    # views of them), then (no fixed directions) zeros; each row contiguous, as the kernel
    # reads them beam after beam
    beams: F64


@dataclass(frozen=True, slots=True)
class _FixedDirections:
    """For a fixed tilt: each beam's unit direction in body FRD, and R_mount @ R_y(tilt) (its
    third column the scan plane's normal in body FRD)."""

    dir_body: F64  # (n, 3)
    R_body_from_scanner: F64  # (3, 3)
    beams: F64  # (6, n): the grid's lag, sin, cos rows, then dir_body's three (transposed)


# Small caches keyed by value (angle grid bytes, timing model, tilt, mount rotation): a scanner
# keeps its grid and mount, so after the first scan these are lookups. Bounded: cleared when full.
_CACHE_SIZE = 16
_GRIDS: dict[tuple[bytes, BeamTimingModel], _Grid] = {}
_FIXED: dict[tuple[bytes, float, bytes], _FixedDirections] = {}
# The previous scan's angle bytes: the same value is looked up with that bytes object, whose
# hash is kept, and compared by identity in the dicts (equal bytes, the same key either way).
_last_key: list[bytes] = [b""]


def _grid(angles: F64, timing: BeamTimingModel, key: bytes) -> _Grid:
    g = _GRIDS.get((key, timing))
    if g is not None:
        return g
    n = angles.shape[0]
    lag = timing.beam_lags_s(angles)  # beam times = scan end - lag, as beam_times_s
    # Scans are evenly spaced in angle (PROTOCOL.md): the step from the ends.
    step = float(angles[-1] - angles[0]) / (n - 1) if n > 1 else math.radians(0.5)
    lo, hi = (float(angles.min()), float(angles.max())) if n else (math.nan, math.nan)
    beams = np.zeros((6, n))
    beams[0], beams[1], beams[2] = lag, np.sin(angles), np.cos(angles)
    g = _Grid(beams[0], beams[1], beams[2], step, n // 2, lo, hi, beams)
    if len(_GRIDS) >= _CACHE_SIZE:
        _GRIDS.clear()
    _GRIDS[(key, timing)] = g
    return g


@dataclass(frozen=True, slots=True)
class ScanPoints:
    """The usable returns of one scan, in beam order (right to left)."""

    scanner: str
    points_ned_m: F64  # (M, 3)
    origin_ned_m: F64  # (M, 3) the scanner's centre when beam i was measured
    plane_normal_ned: F64  # (M, 3) unit normal of the scan plane at beam i (S's z axis)
    time_s: F64  # (M,)
    range_m: F64  # (M,)
    beam_index: NDArray[np.intp]  # (M,)
    angle_step_rad: float
    n_beams: int
    n_blind: int  # dazzled / overflow / SNR / channel error
    n_untimed: int  # valid returns without a trustworthy tilt or pose at their time
    scan_mid_s: float
    R_ned_from_scanner_mid: F64  # (3, 3) for visibility tests at the scan's middle time
    origin_mid_ned_m: F64  # (3,)
    # (M, 12) the per-return arrays side by side, as segmentation gathers and sums them
    # (columns 0:3 point, 3 range, 4:7 plane normal, 7:10 origin, 10 time, 11 beam index);
    # scan_to_points fills this buffer and the fields above are views of it.
    columns: F64 | None = None
    # the scan's smallest and largest beam angle (scanner frame; NaN when not known)
    angle_min_rad: float = math.nan
    angle_max_rad: float = math.nan

    @property
    def empty(self) -> bool:
        return bool(self.points_ned_m.shape[0] == 0)


class _ColumnScanPoints(ScanPoints):
    """What scan_to_points returns: a ScanPoints whose per-return fields (points, origins,
    plane normals, times, ranges) are views of ``columns`` made when read, not five views
    made for every scan (in flight the tracker reads the middle's rotation and origin and the
    segments read the columns; the per-return fields are for tests and tools). Read-only as
    a ScanPoints is; a copy or a pickle is a plain ScanPoints of the same values."""

    # (4, 3): rows 0:3 R_ned_from_scanner_mid, row 3 origin_mid_ned_m (the tracker's kernel
    # takes the block: one argument, no views)
    __slots__ = ("mid_rows",)

    mid_rows: F64

    def _columns(self) -> F64:
        columns = self.columns
        assert columns is not None  # (always set by _scan_points)
        return columns

    @property  # type: ignore[misc]
    def points_ned_m(self) -> F64:
        return self._columns()[:, 0:3]

    @property  # type: ignore[misc]
    def origin_ned_m(self) -> F64:
        return self._columns()[:, 7:10]

    @property  # type: ignore[misc]
    def plane_normal_ned(self) -> F64:
        return self._columns()[:, 4:7]

    @property  # type: ignore[misc]
    def time_s(self) -> F64:
        return self._columns()[:, 10]

    @property  # type: ignore[misc]
    def range_m(self) -> F64:
        return self._columns()[:, 3]

    @property  # type: ignore[misc]
    def R_ned_from_scanner_mid(self) -> F64:  # noqa: N802 (the field's name)
        return self.mid_rows[0:3]

    @property  # type: ignore[misc]
    def origin_mid_ned_m(self) -> F64:
        origin: F64 = self.mid_rows[3]
        return origin

    def __reduce__(self) -> tuple[type[ScanPoints], tuple[object, ...]]:
        return ScanPoints, tuple(getattr(self, f.name) for f in fields(ScanPoints))


# One ScanPoints a scan, its fields set through the slots' own setters (a frozen __init__ sets
# each through object.__setattr__ at three times the cost; positional_constructor's loop at
# twice), unrolled: ImportError if the fields are not these.
(
    _set_scanner, _, _, _, _, _, _set_beam,  # (the per-return fields: _ColumnScanPoints')
    _set_step, _set_n_beams, _set_n_blind, _set_n_untimed, _set_mid_s, _, _,
    _set_columns, _set_angle_min, _set_angle_max,
) = slot_setters(
    ScanPoints,
    (
        "scanner", "points_ned_m", "origin_ned_m", "plane_normal_ned", "time_s", "range_m",
        "beam_index", "angle_step_rad", "n_beams", "n_blind", "n_untimed", "scan_mid_s",
        "R_ned_from_scanner_mid", "origin_mid_ned_m", "columns", "angle_min_rad",
        "angle_max_rad",
    ),
)  # fmt: skip
_new_object = object.__new__
# (the frozen class's own slot, set as the others are)
_set_mid_rows = _ColumnScanPoints.__dict__["mid_rows"].__set__


def _scan_points(
    scanner: str,
    buf: F64,
    idx: NDArray[np.intp],
    g: _Grid,
    n: int,
    n_blind: int,
    n_untimed: int,
    mid_s: float,
    mid_out: F64,
    step_rad: float | None = None,
) -> ScanPoints:
    """scan_to_points' result: the per-return fields views of ``buf`` (ScanPoints.columns'
    layout) when read (_ColumnScanPoints), the middle's rotation and origin views of
    ``mid_out`` (its mid_rows) when read. ``step_rad``: abs(g.step_rad) if the caller has it."""
    sp: ScanPoints = _new_object(_ColumnScanPoints)
    _set_scanner(sp, scanner)
    _set_beam(sp, idx)
    _set_step(sp, abs(g.step_rad) if step_rad is None else step_rad)
    _set_n_beams(sp, n)
    _set_n_blind(sp, n_blind)
    _set_n_untimed(sp, n_untimed)
    _set_mid_s(sp, mid_s)
    _set_mid_rows(sp, mid_out)  # (R_ned_from_scanner_mid, origin_mid_ned_m: views when read)
    _set_columns(sp, buf)
    _set_angle_min(sp, g.angle_min_rad)
    _set_angle_max(sp, g.angle_max_rad)
    return sp


def _fixed_directions(key: bytes, g: _Grid, tilt_deg: float, R_m: F64) -> _FixedDirections:
    k = (key, tilt_deg, R_m.tobytes())
    fd = _FIXED.get(k)
    if fd is not None:
        return fd
    t = math.radians(tilt_deg)
    ct, st = math.cos(t), math.sin(t)
    # In the tilted frame, R_y(t) @ d_S(a) = [cos t sin a, cos a, -sin t sin a]; then the
    # mount's fixed rotation.
    u = np.column_stack((ct * g.sin_a, g.cos_a, -st * g.sin_a))
    beams = g.beams.copy()
    beams[3:6] = (u @ R_m.T).T
    fd = _FixedDirections(beams[3:6].T, R_m @ rot_y(np.array([t]))[0], beams)
    if len(_FIXED) >= _CACHE_SIZE:
        _FIXED.clear()
    _FIXED[k] = fd
    return fd


@kernel(
    f"Tuple((int64, int64, float64, float64))({_U8}, {_F1}, {_F1}, float64, int64, float64[:], "
    "int64[:])"
)
def _select_kernel(
    codes: NDArray[np.uint8],
    ranges_m: F64,
    lag_s: F64,
    scan_end_s: float,
    mid: int,
    q_s: F64,
    vidx: NDArray[np.int64],
) -> tuple[int, int, float, float]:
    """The valid returns (code MEASURED, finite range) of a scan: their beam indices into
    ``vidx[:k]`` and their times (scan end - lag) into ``q_s[:k]``, the middle beam's time into
    ``q_s[k]``; returns (k, the number of blind codes, the least and the greatest of these k + 1
    times, NaN if one is)."""
    k = 0
    blind = 0
    # The extremes as the returns are picked (one pass, not a second over their times): from
    # the middle's time, each return's in beam order, until the first NaN (which both take).
    t_mid = scan_end_s - lag_s[mid]
    lo = hi = t_mid
    seen_nan = False
    for i in range(codes.shape[0]):
        c = codes[i]
        if c >= _BLIND_LO and c <= _BLIND_HI:
            blind += 1
        elif c == _MEASURED and np.isfinite(ranges_m[i]):
            t = scan_end_s - lag_s[i]
            vidx[k] = i
            q_s[k] = t
            k += 1
            if not seen_nan:
                if t != t:
                    lo = hi = t
                    seen_nan = True
                else:
                    lo = min(lo, t)
                    hi = max(hi, t)
    q_s[k] = t_mid
    return k, blind, lo, hi


@kernel(
    f"Tuple((int64, int64, int64, float64))(float64[:, :], int64[:], float64[:, :], {_U8}, "
    f"{_F1}, float64, {_F2}, int64, {_F2}, {_F2}, {_F1}, {_B1}, {_F1}, {_I1}, float64, "
    f"float64, boolean, {_F2}, boolean, float64)"
)
def _fill_returns_kernel(
    buf: F64,
    idx: NDArray[np.int64],
    mid_out: F64,
    codes: NDArray[np.uint8],
    ranges_m: F64,
    scan_end_s: float,
    beams: F64,
    mid: int,
    frame_body: F64,
    R_bs_fixed: F64,
    tilt_rad: F64,
    tilt_ok: NDArray[np.bool_],
    q_in: F64,
    vidx_in: NDArray[np.int64],
    q_lo: float,
    q_hi: float,
    select: bool,
    history_rows: F64,
    bracket: bool,
    max_extrapolation_s: float,
) -> tuple[int, int, int, float]:
    """scan_to_points' per-return columns (see ScanPoints.columns) into ``buf[:m]`` and their
    beam indices into ``idx[:m]`` for the m of the k valid returns whose pose and tilt are
    trusted; returns (m, k, the blind codes, the scan's middle time). ``mid_out``: rows 0-2
    the scan's middle R_ned_from_scanner, row 3 the scanner's centre in NED then.

    The valid returns: ``select``, _select_kernel of ``codes``/``ranges_m`` here (beam lags
    ``beams[0]``, middle beam ``mid``); else given, beams ``vidx_in``, times ``q_in[:k]``
    (``q_in[k]`` the middle's), their span ``q_lo``..``q_hi`` (the blind codes then not
    counted: 0). Poses at the times: geometry._interp_pose_kernel of the history's
    ``history_rows`` (geometry.pose_rows' layout; none: nothing trusted; ``bracket``: all the
    history's rows, of which pose_rows' choice is taken here); one attitude at every sample:
    one rotation for every return. Body FRD (drivers/lms2xx/scan.py): p_body = p_m + r R_m
    R_y(tilt) d_S(a), the scan plane's normal R_m R_y(tilt) e_z, R_m and p_m the rows of
    ``frame_body`` (ScannerMount.frame_body); a fixed tilt (``tilt_rad`` empty) takes each
    beam's direction R_m R_y(tilt) d_S(a) from ``beams[3:6]`` and R_m R_y(tilt) from
    ``R_bs_fixed``, else R_y(tilt) d_S(a) = (cos t sin a, cos a, -sin t sin a) from the sines
    and cosines ``beams[1:3]``. NED: p = p_vehicle + R_ned_from_body p_body, R = Rz(yaw)
    Ry(pitch) Rx(roll)."""
    blind = 0
    if select:
        n_beams = beams.shape[1]
        if codes.shape[0] != n_beams or ranges_m.shape[0] != n_beams:
            return -1, 0, 0, np.nan  # (not one value per beam: the caller refuses the scan)
        q_sel = np.empty(codes.shape[0] + 1)
        # (the valid beams' indices in idx itself: the fill below reads entry i before it
        # writes entry m <= i)
        v_sel = idx if idx.shape[0] >= n_beams else np.empty(n_beams, dtype=np.int64)
        k, blind, q_lo, q_hi = _select_kernel(
            codes, ranges_m, beams[0], scan_end_s, mid, q_sel, v_sel
        )
        q_s = q_sel[: k + 1]
        vidx = v_sel[:k]
    else:
        q_s = q_in
        vidx = vidx_in
    k = vidx.shape[0]
    fixed = tilt_rad.shape[0] == 0
    # (written whole by _interp_pose_kernel; zeroed only without a history, below)
    poses = np.empty((k + 1, 9))
    pose_ok = np.empty(k + 1, dtype=np.bool_)
    one_attitude = True
    n_rows = history_rows.shape[0]
    if bracket and n_rows > 4 and not q_lo > q_hi:
        # geometry.pose_rows' choice among all the rows: those the times fall between and
        # one beyond each end, as its bisections find them (NaN compares false).
        lo_i, hi_i = 0, n_rows
        while lo_i < hi_i:  # bisect.bisect_right(times, q_lo)
            m_i = (lo_i + hi_i) // 2
            if q_lo < history_rows[m_i, 0]:
                hi_i = m_i
            else:
                lo_i = m_i + 1
        i0 = max(lo_i - 1, 0)
        lo_i, hi_i = 0, n_rows
        while lo_i < hi_i:  # bisect.bisect_left(times, q_hi)
            m_i = (lo_i + hi_i) // 2
            if history_rows[m_i, 0] < q_hi:
                lo_i = m_i + 1
            else:
                hi_i = m_i
        i1 = min(lo_i + 1, n_rows)
        history_rows = history_rows[i0:i1] if i1 > i0 else history_rows[0:0]
    if history_rows.shape[0] > 0:
        one_attitude = _interp_pose_kernel(
            history_rows, q_s, q_lo, q_hi, max_extrapolation_s, poses, pose_ok
        )
    else:  # (no pose: nothing trusted, the middle at the origin)
        poses[:] = 0.0
        pose_ok[:] = False
    # The rotations: one, or one per time (the middle's last), ZYX as rot_ned_from_body.
    n_rot = 1 if one_attitude else k + 1
    Rs = np.empty((n_rot, 3, 3))
    # An angle equal to the previous time's (often the yaw, or all three between two pose
    # samples' equal values) has the same cosine and sine: taken again, not recomputed (the
    # trigonometry is most of a turning scan's cost). Zero is always recomputed: -0.0 == 0.0,
    # but their sines differ in sign. (NaN never equals: recomputed.)
    last_r = last_p = last_y = np.nan
    cr = sr = cp = sp = cy = sy = 0.0
    for i in range(n_rot):
        if history_rows.shape[0] == 0:
            Rs[i] = np.eye(3)
            continue
        if one_attitude:
            roll, pitch, yaw = history_rows[0, 7], history_rows[0, 8], history_rows[0, 9]
        else:
            roll, pitch, yaw = poses[i, 6], poses[i, 7], poses[i, 8]
        if not (roll == last_r and roll != 0.0):
            cr, sr = np.cos(roll), np.sin(roll)
            last_r = roll
        if not (pitch == last_p and pitch != 0.0):
            cp, sp = np.cos(pitch), np.sin(pitch)
            last_p = pitch
        if not (yaw == last_y and yaw != 0.0):
            cy, sy = np.cos(yaw), np.sin(yaw)
            last_y = yaw
        cy_sp, sy_sp = cy * sp, sy * sp
        Rs[i, 0, 0], Rs[i, 0, 1], Rs[i, 0, 2] = cy * cp, cy_sp * sr - sy * cr, cy_sp * cr + sy * sr
        Rs[i, 1, 0], Rs[i, 1, 1], Rs[i, 1, 2] = sy * cp, sy_sp * sr + cy * cr, sy_sp * cr - cy * sr
        Rs[i, 2, 0], Rs[i, 2, 1], Rs[i, 2, 2] = -sp, cp * sr, cp * cr
    R_m = frame_body[0:3]
    p_m = frame_body[3]
    # (the plane normal in body FRD and the return in body FRD as scalars: no arrays to make)
    nb0 = nb1 = nb2 = 0.0
    if fixed:
        nb0, nb1, nb2 = R_bs_fixed[0, 2], R_bs_fixed[1, 2], R_bs_fixed[2, 2]
    pm0, pm1, pm2 = p_m[0], p_m[1], p_m[2]
    m = 0
    for i in range(k):
        if not (pose_ok[i] and (fixed or tilt_ok[i])):
            continue
        b = vidx[i]
        r = ranges_m[b]
        if fixed:
            b0 = r * beams[3, b] + pm0
            b1 = r * beams[4, b] + pm1
            b2 = r * beams[5, b] + pm2
        else:
            ct = np.cos(tilt_rad[i])
            st = np.sin(tilt_rad[i])
            u0, u1, u2 = ct * beams[1, b], beams[2, b], -st * beams[1, b]
            b0 = r * (u0 * R_m[0, 0] + u1 * R_m[0, 1] + u2 * R_m[0, 2]) + pm0
            b1 = r * (u0 * R_m[1, 0] + u1 * R_m[1, 1] + u2 * R_m[1, 2]) + pm1
            b2 = r * (u0 * R_m[2, 0] + u1 * R_m[2, 1] + u2 * R_m[2, 2]) + pm2
            nb0 = st * R_m[0, 0] + ct * R_m[0, 2]
            nb1 = st * R_m[1, 0] + ct * R_m[1, 2]
            nb2 = st * R_m[2, 0] + ct * R_m[2, 2]
        ri = 0 if one_attitude else i  # (an index, not a view of Rs per return)
        for j in range(3):
            r0, r1, r2 = Rs[ri, j, 0], Rs[ri, j, 1], Rs[ri, j, 2]
            buf[m, j] = poses[i, j] + (b0 * r0 + b1 * r1 + b2 * r2)
            buf[m, 4 + j] = nb0 * r0 + nb1 * r1 + nb2 * r2
            buf[m, 7 + j] = poses[i, j] + (r0 * pm0 + r1 * pm1 + r2 * pm2)
        buf[m, 3] = r
        buf[m, 10] = q_s[i]
        buf[m, 11] = b
        idx[m] = b
        m += 1
    # The scan's middle, for visibility tests.
    R = Rs[0] if one_attitude else Rs[k]
    if fixed:
        R_bs = R_bs_fixed
    else:
        R_bs = np.empty((3, 3))
        ct = np.cos(tilt_rad[k])
        st = np.sin(tilt_rad[k])
        for j in range(3):  # R_m @ R_y(t): columns (c, 0, -s), (0, 1, 0), (s, 0, c)
            R_bs[j, 0] = R_m[j, 0] * ct + R_m[j, 2] * -st
            R_bs[j, 1] = R_m[j, 1]
            R_bs[j, 2] = R_m[j, 0] * st + R_m[j, 2] * ct
    for j in range(3):
        for c in range(3):
            mid_out[j, c] = R[j, 0] * R_bs[0, c] + R[j, 1] * R_bs[1, c] + R[j, 2] * R_bs[2, c]
        mid_out[3, j] = poses[k, j] + (R[j, 0] * p_m[0] + R[j, 1] * p_m[1] + R[j, 2] * p_m[2])
    t_mid = float(q_s[k])
    return m, k, blind, t_mid


def scan_to_points(
    scan: Scan,
    mount: ScannerMount,
    poses: Sequence[PoseSample],
    timing: BeamTimingModel,
    max_pose_extrapolation_s: float = 0.05,
) -> ScanPoints:
    """Every valid return of ``scan`` as a NED point (one compiled pass over the beams for a
    fixed tilt; otherwise one to pick the valid returns, whose times the tilt source is asked
    about, then the pass that fills the points)."""
    angles = np.asarray(scan.angles_rad, dtype=np.float64)
    if angles.ndim != 1:
        raise _not_per_beam(scan, mount, angles)
    n = angles.shape[0]
    key = angles.tobytes()
    if key == _last_key[0]:
        key = _last_key[0]  # (its hash computed already)
    else:
        _last_key[0] = key
    g = _grid(angles, timing, key)
    tilt_src = mount.tilt
    # The daemon's pose window carries its rows (all of them: the kernel picks the few the
    # times fall between); other sequences of samples are converted once the times are known.
    rows = window_rows(poses)
    end = timing.scan_end_s(scan.received_s, n)
    buf = np.empty((n, 12))
    idx = np.empty(n, dtype=np.intp)
    mid_out = np.empty((4, 3))
    # A fixed tilt (exactly FixedTilt, not a subclass that might vary): cached directions, and
    # the valid returns picked in the same compiled call.
    if type(tilt_src) is FixedTilt and n and rows is not None:
        fd = _fixed_directions(key, g, float(tilt_src.tilt_deg), mount.rotation_body_from_scanner)
        try:
            # (it refuses, m < 0, ranges or codes not one value per beam: the kernel
            # indexes them by beam without bounds checks)
            m, k, blind, mid = _fill_returns_kernel(
                buf, idx, mid_out, scan.codes, scan.ranges_m, end, fd.beams, g.mid,
                mount.frame_body, fd.R_body_from_scanner, _EMPTY_F, _EMPTY_B, _EMPTY_F,
                _EMPTY_I, 0.0, 0.0, True, rows, True, max_pose_extrapolation_s,
            )  # fmt: skip
        except TypeError:  # another dtype, or read-only (a decoded buffer): the general path
            m = -1
    else:
        m = -1
    if m < 0:
        ranges = writable(scan.ranges_m, np.float64)
        if ranges.shape != (n,) or np.shape(scan.codes) != (n,):
            raise _not_per_beam(scan, mount, angles)
        m, k, blind, mid = _general(
            scan, mount, poses, max_pose_extrapolation_s, g, key, ranges, end, rows, buf, idx,
            mid_out,
        )  # fmt: skip
    if m < n:
        buf, idx = buf[:m], idx[:m]
    return _scan_points(mount.name, buf, idx, g, n, blind, k - m, mid, mid_out)


def _not_per_beam(scan: Scan, mount: ScannerMount, angles: F64) -> LocalUsageError:
    # The kernels index all three by beam without bounds checks: refuse, never read past.
    return LocalUsageError(
        f"scan from {mount.name!r}: angles {angles.shape}, ranges {np.shape(scan.ranges_m)} "
        f"and codes {np.shape(scan.codes)} must be one value per beam"
    )


def _general(
    scan: Scan,
    mount: ScannerMount,
    poses: Sequence[PoseSample],
    max_pose_extrapolation_s: float,
    g: _Grid,
    key: bytes,
    ranges: F64,
    end: float,
    rows: F64 | None,
    buf: F64,
    idx: NDArray[np.intp],
    mid_out: F64,
) -> tuple[int, int, int, float]:
    """scan_to_points' other tilt sources, empty scans, plain pose sequences and arrays the
    one-call path does not take: the valid returns picked first (their times), then the tilt
    at those times, then the fill; the fill kernel's (m, k, blind, middle time)."""
    n = ranges.shape[0]
    q = np.empty(n + 1)
    vidx = np.empty(n, dtype=np.intp)
    if n:
        codes = writable(scan.codes, np.uint8)
        k, blind, q_lo, q_hi = _select_kernel(codes, ranges, g.lag_s, end, g.mid, q, vidx)
    else:
        k = blind = 0
        q_lo = q_hi = q[0] = scan.received_s
    q = q[: k + 1]
    vidx = vidx[:k]
    tilt_src = mount.tilt
    R_m = mount.rotation_body_from_scanner
    if type(tilt_src) is FixedTilt:
        fd = _fixed_directions(key, g, float(tilt_src.tilt_deg), R_m)
        tilt, tilt_ok = _EMPTY_F, _EMPTY_B
        beams, R_bs = fd.beams, fd.R_body_from_scanner
    else:
        tilt, tilt_ok = tilt_src.tilt_rad_at(q)
        tilt = writable(tilt, np.float64)
        tilt_ok = writable(tilt_ok, np.bool_)
        beams, R_bs = g.beams, _EYE
    bracket = rows is not None
    if rows is None:
        rows = pose_rows(poses, q_lo, q_hi)
    m, k, _, mid = _fill_returns_kernel(
        buf, idx, mid_out, _EMPTY_U8, ranges, end, beams, g.mid,
        mount.frame_body, R_bs, tilt, tilt_ok, q, vidx, q_lo, q_hi,
        False, _NO_POSES if rows is None else rows, bracket, max_pose_extrapolation_s,
    )  # fmt: skip
    return m, k, blind, mid


# (empty, so nothing in them to protect: writable, as the kernels take them)
_EMPTY_F = np.zeros(0)
_EMPTY_B = np.zeros(0, dtype=np.bool_)
_EMPTY_I = np.zeros(0, dtype=np.intp)
_EMPTY_U8 = np.zeros(0, dtype=np.uint8)
_NO_POSES = np.zeros((0, 10))
_EYE = np.eye(3)  # (unused by the kernel without a fixed tilt)
