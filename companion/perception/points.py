"""Spherical to Cartesian: a whole scan's returns as points in body FRD and local NED at once.

For beam i (range r_i, angle a_i, time t_i, tilt t(t_i)), drivers/lms2xx/scan.py's convention:
    p_body_i = p_mount + R_mount @ R_y(tilt_i) @ (r_i d_S(a_i))
    p_ned_i  = p_vehicle(t_i) + R_ned_from_body(t_i) @ p_body_i
Special values (NaN ranges) never become points.

What depends only on the angle grid and the timing model (beam lags, sin/cos of the angles) and,
for a FixedTilt mount, each beam's direction in body FRD is computed once and cached by value;
when the vehicle's attitude is the same over the whole scan, one rotation serves every return.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.types import PoseSample
from drivers.lms2xx.scan import Scan, SpecialValue

from .geometry import interpolate_pose_parts, rot_ned_from_body, rot_ned_from_body_one, rot_y
from .mount import FixedTilt, ScannerMount
from .timing import BeamTimingModel

F64 = NDArray[np.float64]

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


@dataclass(frozen=True, slots=True)
class _FixedDirections:
    """For a fixed tilt: each beam's unit direction and the scan plane's normal in body FRD, and
    R_mount @ R_y(tilt)."""

    dir_body: F64  # (n, 3)
    normal_body: F64  # (3,)
    R_body_from_scanner: F64  # (3, 3)


# Small caches keyed by value (angle grid bytes, timing model, tilt, mount rotation): a scanner
# keeps its grid and mount, so after the first scan these are lookups. Bounded: cleared when full.
_CACHE_SIZE = 16
_GRIDS: dict[tuple[bytes, BeamTimingModel], _Grid] = {}
_FIXED: dict[tuple[bytes, float, bytes], _FixedDirections] = {}


def _grid(angles: F64, timing: BeamTimingModel, key: bytes) -> _Grid:
    g = _GRIDS.get((key, timing))
    if g is not None:
        return g
    n = angles.shape[0]
    lag = timing.beam_lags_s(angles)  # beam times = scan end - lag, as beam_times_s
    # Scans are evenly spaced in angle (PROTOCOL.md): the step from the ends.
    step = float(angles[-1] - angles[0]) / (n - 1) if n > 1 else math.radians(0.5)
    g = _Grid(lag, np.sin(angles), np.cos(angles), step, n // 2)
    for a in (g.lag_s, g.sin_a, g.cos_a):
        a.setflags(write=False)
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

    @property
    def empty(self) -> bool:
        return bool(self.points_ned_m.shape[0] == 0)


def _fixed_directions(key: bytes, g: _Grid, tilt_deg: float, R_m: F64) -> _FixedDirections:
    k = (key, tilt_deg, R_m.tobytes())
    fd = _FIXED.get(k)
    if fd is not None:
        return fd
    t = math.radians(tilt_deg)
    ct, st = math.cos(t), math.sin(t)
    # In the tilted frame, R_y(t) @ d_S(a) = [cos t sin a, cos a, -sin t sin a] and the scan
    # plane's normal R_y(t) e_z = [sin t, 0, cos t]; then the mount's fixed rotation.
    u = np.column_stack((ct * g.sin_a, g.cos_a, -st * g.sin_a))
    fd = _FixedDirections(u @ R_m.T, R_m @ np.array([st, 0.0, ct]), R_m @ rot_y(np.array([t]))[0])
    for a in (fd.dir_body, fd.normal_body, fd.R_body_from_scanner):
        a.setflags(write=False)
    if len(_FIXED) >= _CACHE_SIZE:
        _FIXED.clear()
    _FIXED[k] = fd
    return fd


def _fill_returns(
    buf: F64,
    r: F64,
    idx: NDArray[np.intp],
    times: F64,
    g: _Grid,
    fd: _FixedDirections | None,
    tilt: F64 | None,
    sel: slice | NDArray[np.intp],
    R_m: F64,
    p_m: F64,
    pos_g: F64,
    att: F64,
    R_const: F64 | None,
) -> None:
    """scan_to_points' per-return columns (see ScanPoints.columns) for m > 0 returns."""
    m = idx.shape[0]
    pts, normal, origin = buf[:, 0:3], buf[:, 4:7], buf[:, 7:10]
    # Each return and the scan plane's normal in body FRD: p_body = p_m + r R_m R_y(t) d_S(a).
    normal_body: F64
    if fd is not None:
        body = r[:, None] * fd.dir_body[idx] + p_m
        normal_body = fd.normal_body
    else:
        assert tilt is not None
        tilt_g = tilt[:-1][sel]
        ct, st = np.cos(tilt_g), np.sin(tilt_g)
        sa = g.sin_a[idx]
        u = np.column_stack((ct * sa, g.cos_a[idx], -st * sa))
        body = r[:, None] * (u @ R_m.T) + p_m
        normal_body = np.column_stack((st, np.zeros(m), ct)) @ R_m.T
    if R_const is not None:
        # One attitude over the whole scan: one rotation for every return.
        np.add(pos_g, body @ R_const.T, out=pts)
        np.add(pos_g, R_const @ p_m, out=origin)
        normal[:] = normal_body @ R_const.T
    else:
        # A rotation per return: one stacked product for the return, the plane normal and the
        # mount offset. (Measured: entry-by-entry sums or (m, 9) x (9, 6) products cost about
        # the same here and round differently, so the stacked product stays.)
        att_g = att[sel]
        R_nb = rot_ned_from_body(att_g[:, 0], att_g[:, 1], att_g[:, 2])
        W = np.empty((m, 3, 3))  # columns: the return, the plane normal, the mount offset (body)
        W[:, :, 0] = body
        W[:, :, 1] = normal_body
        W[:, :, 2] = p_m
        V = R_nb @ W  # (m, 3, 3) in NED
        np.add(pos_g, V[:, :, 0], out=pts)
        normal[:] = V[:, :, 1]
        np.add(pos_g, V[:, :, 2], out=origin)
    buf[:, 3] = r
    buf[:, 10] = times[idx]
    buf[:, 11] = idx


def scan_to_points(
    scan: Scan,
    mount: ScannerMount,
    poses: Sequence[PoseSample],
    timing: BeamTimingModel,
    max_pose_extrapolation_s: float = 0.05,
) -> ScanPoints:
    """Every valid return of ``scan`` as a NED point, vectorised over the beams."""
    angles = np.asarray(scan.angles_rad, dtype=np.float64)
    n = angles.shape[0]
    key = angles.tobytes()
    g = _grid(angles, timing, key)
    times = timing.scan_end_s(scan.received_s, n) - g.lag_s if n else np.zeros(0)
    codes = scan.codes
    blind = int(np.count_nonzero((codes >= _BLIND_LO) & (codes <= _BLIND_HI)))
    ranges = scan.ranges_m
    valid = (codes == _MEASURED) & np.isfinite(ranges)
    mid = float(times[g.mid]) if n else scan.received_s
    # Only the valid returns (and the scan's middle, for visibility tests) need a pose.
    vidx = np.nonzero(valid)[0]
    k = vidx.shape[0]
    q = np.empty(k + 1)
    q[:k] = times[vidx]
    q[k] = mid
    tilt_src = mount.tilt
    # A fixed tilt (exactly FixedTilt, not a subclass that might vary): cached directions.
    fixed = tilt_src if isinstance(tilt_src, FixedTilt) and type(tilt_src) is FixedTilt else None
    tilt: F64 | None = None
    good: NDArray[np.bool_] | None = None
    if fixed is None:
        tilt, tilt_ok = tilt_src.tilt_rad_at(q)
        good = tilt_ok[:-1]
    pos, _, att, R_const, pose_ok = interpolate_pose_parts(poses, q, max_pose_extrapolation_s)
    good = pose_ok[:-1] if good is None else good & pose_ok[:-1]
    sel: slice | NDArray[np.intp]
    if bool(good.all()):
        idx, sel = vidx, slice(0, k)
    else:
        sel = np.nonzero(good)[0]
        idx = vidx[sel]
    R_m = mount.rotation_body_from_scanner
    p_m = mount.p_body_m
    r = ranges[idx]
    m = idx.shape[0]
    buf = np.empty((m, 12))
    pts, normal, origin = buf[:, 0:3], buf[:, 4:7], buf[:, 7:10]
    fd = None if fixed is None else _fixed_directions(key, g, float(fixed.tilt_deg), R_m)
    if fd is not None:
        R_bs_mid = fd.R_body_from_scanner
    else:
        assert tilt is not None
        R_bs_mid = R_m @ rot_y(tilt[-1:])[0]
    if m:  # (a scan of nothing but sky, common in flight, needs only the middle's pose)
        _fill_returns(buf, r, idx, times, g, fd, tilt, sel, R_m, p_m, pos[sel], att, R_const)
    if R_const is not None:
        R_nb_mid = R_const
    else:
        a_mid = att[k].tolist()
        R_nb_mid = rot_ned_from_body_one(a_mid[0], a_mid[1], a_mid[2])
    return ScanPoints(
        scanner=mount.name,
        points_ned_m=pts,
        origin_ned_m=origin,
        plane_normal_ned=normal,
        time_s=buf[:, 10],
        range_m=r,
        beam_index=idx,
        angle_step_rad=abs(g.step_rad),
        n_beams=n,
        n_blind=blind,
        n_untimed=int(k - m),
        scan_mid_s=mid,
        # The scan's middle, for visibility tests.
        R_ned_from_scanner_mid=R_nb_mid @ R_bs_mid,
        origin_mid_ned_m=pos[k] + R_nb_mid @ p_m,
        columns=buf,
    )
