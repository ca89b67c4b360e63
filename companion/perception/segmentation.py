"""From one scan's points to obstacle measurements: ground removal, segments, centre and radius.

Segments: returns neighbouring in beam order (special values skipped, so a single dropout does not
split an object) whose spacing stays under ``gap_m + gap_beams * range * angle_step``; the range
term is because neighbouring beams at range r are r * angle_step apart. Long segments (walls) are
cut into pieces of at most ``max_segment_m`` so each piece is a sphere of sensible size.

A segment whose edge is next to a nearer return is partly hidden (``occluded``): its centre gets
a wide covariance (across the line of sight most) and its width does not count for the radius.

Centre and radius (the laser sees only the near surface): a segment is taken as the near half of
a circle in the scan plane. Its radius is half the chord between its end points plus half a beam
spacing (the true edges lie up to half a spacing beyond the outermost returns). Sampled at equal
lateral spacing, as beams are from afar, the near half of a circle of radius rho has its mean
depth rho * pi / 4 in front of the centre, so the centre is the centroid moved by rho * pi / 4
along the line of sight (``center_ned_m``, used to start a track). That depth jumps whenever a
beam enters or leaves the object's edge; the tracker therefore uses ``center_for_radius``: the
lateral position of the centroid, and the nearest return's depth plus the track's (steadier)
radius, since the nearest point of a sphere is one radius in front of its centre whichever
beams hit it, and then fits a circle of that radius to the returns (``points_ne_m``).

The cross-section lies in the scan plane, which may cut the object anywhere along its height (a
sphere off its centre, a tall box at any height of the sweep), so a measurement gives the
obstacle's horizontal position (north, east) only; its covariance adds, for a tilted plane, the
horizontal shift of a sphere cut off-centre (rho * |horizontal part of the plane normal|, uniform).
The height comes from the band of heights the returns covered (``down_min_m`` .. ``down_max_m``),
which the tracker accumulates over a sweep, or, for a sphere-like track, from the cut itself: the
plane (``plane_normal_ned``) and the cut circle's own radius, fitted to the returns' arc in the
plane (``measurement_arcs``, from ``points_uv_m``) give the centre's offset from the plane
(tracker.sphere_centre_from_cut).

segment_scan computes every segment in one compiled pass; what it returns (``Measurements``)
is those rows stacked (``MeasurementArrays``, what the tracker reads), and the Measurement
objects are built from the same rows only when someone asks for them (tests, tools).
``points_and_measurements`` (what Perception.process_scan calls) runs scan_to_points' kernel
and this one in one compiled call when it can (a fixed tilt, the pose window's rows): the
same numbers, one call and one set of Python objects fewer a scan.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import NamedTuple, overload

import numpy as np
from numpy.typing import NDArray

from companion.errors import ConfigError
from companion.jit import kernel
from companion.types import PoseSample
from drivers.lms2xx.scan import Scan

from .geometry import window_rows, writable
from .mount import FixedTilt, ScannerMount
from .points import (
    ScanPoints,
    _fill_returns_kernel,
    _fixed_directions,
    _FixedDirections,
    _Grid,
    _grid,
    _last_key,
    _scan_points,
    scan_to_points,
)
from .reuse import ArrayPool, carve
from .slots import slot_setters
from .timing import BeamTimingModel

F64 = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class SegmentationConfig:
    ground_down_m: float = 0.0  # local NED down of the ground plane
    ground_band_m: float = 0.3  # points within this of the ground plane are ground
    gap_m: float = 0.25
    gap_beams: float = 1.5
    min_points: int = 2
    max_segment_m: float = 4.0
    range_sigma_m: float = 0.03  # the sensor's range noise, 1 sigma (cm mode ~ 1-3 cm)

    def __post_init__(self) -> None:
        if self.ground_band_m < 0 or self.gap_m <= 0 or self.max_segment_m <= 0:
            raise ConfigError(
                "segmentation: ground_band_m must be >= 0, gap_m and max_segment_m > 0"
            )
        if self.min_points < 1:
            raise ConfigError(f"segmentation.min_points must be >= 1, got {self.min_points}")


@dataclass(frozen=True, slots=True)
class Measurement:
    """One obstacle cross-section seen in one scan."""

    time_s: float
    center_ned_m: F64  # (3,) the cross-section's centre (its height is the scan plane's)
    horizontal_cov_m2: F64  # (2, 2) of centre north, east
    radius_m: float
    n_points: int
    scanner: str
    range_m: float
    down_min_m: float  # the segment's highest point (NED down)
    down_max_m: float  # ... and lowest
    occluded: bool = False  # a nearer object hides one of its edges
    centroid_ned_m: F64 | None = None  # mean of the returns
    origin_ned_m: F64 | None = None  # the scanner's mean position over the returns
    los_ned: F64 | None = None  # unit line of sight (in the scan plane) to the centroid
    near_depth_m: float = math.nan  # nearest return's distance along ``los_ned``
    points_ne_m: F64 | None = None  # (k, 2) the returns' north, east (for the circle fit)

    near_point_ned_m: F64 | None = None  # the centroid moved along the sight line to the
    # nearest return's depth: center_for_radius(r) = near_point_ned_m + r * los_ned
    plane_normal_ned: F64 | None = None  # (3,) unit normal of the scan plane over the returns
    inplane_var_m2: float = math.nan  # variance of the cut's centre along each in-plane axis
    # The returns in the scan plane: along the line of sight and across it, from the centroid
    # (measurement_arcs fits the cut circle's own radius to them; only the tracker's
    # sphere-like tracks need it, so it is not computed for every segment).
    points_uv_m: F64 | None = None

    def center_for_radius(self, radius_m: float) -> F64:
        """The centre if the object is a sphere of ``radius_m``: lateral from the centroid,
        depth = nearest return + radius. Falls back to ``center_ned_m`` without the parts."""
        if self.near_point_ned_m is None or self.los_ned is None:
            return self.center_ned_m
        out: F64 = self.near_point_ned_m + radius_m * self.los_ned
        return out


# segment_scan makes every Measurement: a frozen dataclass's __init__ sets each field through
# object.__setattr__ (~4 us for 19 fields); the slots' own setters take a third of that. The
# instances are the same (frozen to their users).
_FIELDS = (
    "time_s",
    "center_ned_m",
    "horizontal_cov_m2",
    "radius_m",
    "n_points",
    "scanner",
    "range_m",
    "down_min_m",
    "down_max_m",
    "occluded",
    "centroid_ned_m",
    "origin_ned_m",
    "los_ned",
    "near_depth_m",
    "points_ne_m",
    "near_point_ned_m",
    "plane_normal_ned",
    "inplane_var_m2",
    "points_uv_m",
)
_SET = slot_setters(Measurement, _FIELDS)  # ImportError if the fields are not these
_NEW = object.__new__


def _new_measurement(
    time_s: float,
    center_ned_m: F64,
    horizontal_cov_m2: F64,
    radius_m: float,
    n_points: int,
    scanner: str,
    range_m: float,
    down_min_m: float,
    down_max_m: float,
    occluded: bool,
    centroid_ned_m: F64 | None,
    origin_ned_m: F64 | None,
    los_ned: F64 | None,
    near_depth_m: float,
    points_ne_m: F64 | None,
    near_point_ned_m: F64 | None,
    plane_normal_ned: F64 | None,
    inplane_var_m2: float,
    points_uv_m: F64 | None,
) -> Measurement:
    """``Measurement(*fields)`` (positional, in field order) without the frozen __init__."""
    m: Measurement = _NEW(Measurement)
    _SET[0](m, time_s)
    _SET[1](m, center_ned_m)
    _SET[2](m, horizontal_cov_m2)
    _SET[3](m, radius_m)
    _SET[4](m, n_points)
    _SET[5](m, scanner)
    _SET[6](m, range_m)
    _SET[7](m, down_min_m)
    _SET[8](m, down_max_m)
    _SET[9](m, occluded)
    _SET[10](m, centroid_ned_m)
    _SET[11](m, origin_ned_m)
    _SET[12](m, los_ned)
    _SET[13](m, near_depth_m)
    _SET[14](m, points_ne_m)
    _SET[15](m, near_point_ned_m)
    _SET[16](m, plane_normal_ned)
    _SET[17](m, inplane_var_m2)
    _SET[18](m, points_uv_m)
    return m


class MeasurementArrays(NamedTuple):
    """One scan's measurements stacked, as the tracker computes with them (M measurements).
    (A NamedTuple: made once per scan, at less than half a frozen dataclass's cost.)"""

    time_s: F64  # (M,)
    center_ned_m: F64  # (M, 3)
    near_ne_m: F64  # (M, 2) near_point_ned_m's north, east (center_ned_m's without one)
    los_ne: F64  # (M, 2) los_ned's north, east (zero without one)
    radius_m: F64  # (M,)
    horizontal_cov_m2: F64  # (M, 2, 2)
    down_min_m: F64  # (M,)
    down_max_m: F64  # (M,)
    # For the tracker's sphere-cut height (tracker.sphere_centre_from_cut); a measurement
    # without them (hand-made) has a zero normal, so its height comes from the band.
    near_down_m: F64  # (M,) near_point_ned_m's down (center_ned_m's without one)
    normal_ned: F64  # (M, 3) the scan plane's unit normal (zero when unknown)
    inplane_var_m2: F64  # (M,)
    occluded: NDArray[np.bool_]  # (M,)
    # The returns, measurement n's in rows offsets[n]:offsets[n + 1] (none without them):
    # points_ne_m's rows (the circle fits) and points_uv_m's (the arc fits).
    points_ne_m: F64  # (N, 2)
    ne_offsets: NDArray[np.int64]  # (M + 1,)
    points_uv_m: F64  # (N', 2)
    uv_offsets: NDArray[np.int64]  # (M + 1,)

    @staticmethod
    def of(measurements: Sequence[Measurement]) -> MeasurementArrays:
        """Stacked from Measurement objects (segment_scan's result carries them ready): views
        of their rows (measurement_rows), the returns exactly theirs."""
        seg, occ, per_return, ne_offsets, uv_offsets = measurement_rows(measurements)
        return Measurements((seg, occ, per_return, ne_offsets, uv_offsets)).arrays


# A scan's measurements as the tracker's kernel reads them (tracker._scan_kernel): the
# per-segment rows (M, _SEG_W) (see _SEG_W), occluded (at least M), the returns (2, N, 2):
# [0] points_ne_m's, [1] points_uv_m's rows, and their offsets (each at least M + 1: measurement
# n's returns are rows offsets[n]:offsets[n + 1]). Five arrays, made by the kernels that fill
# them: the sixteen MeasurementArrays views are built only if someone reads them.
MeasurementRows = tuple[F64, NDArray[np.bool_], F64, NDArray[np.int64], NDArray[np.int64]]


def measurement_rows(measurements: Sequence[Measurement]) -> MeasurementRows:
    """The measurements' MeasurementRows: segment_scan's own, else filled from the objects (a
    hand-made list: without a near point and line of sight the centre and a zero line of
    sight, without a plane normal a zero one, as MeasurementArrays' fields say)."""
    if type(measurements) is Measurements:
        return measurements.rows
    ms = measurements
    k = len(ms)
    seg = np.zeros((k, _SEG_W))
    for j, m in enumerate(ms):
        row = seg[j]
        row[0:3] = m.center_ned_m
        near, los = m.near_point_ned_m, m.los_ned
        if near is not None and los is not None:
            row[12:15] = near
            row[9:11] = los[0:2]
        else:
            row[12:15] = m.center_ned_m
        if m.plane_normal_ned is not None:
            row[15:18] = m.plane_normal_ned
        row[18:22] = np.asarray(m.horizontal_cov_m2, dtype=np.float64).reshape(4)
        row[22] = m.time_s
        row[23] = m.radius_m
        row[26] = m.down_min_m
        row[27] = m.down_max_m
        row[28] = m.inplane_var_m2
    occ = np.array([m.occluded for m in ms], dtype=np.bool_)
    pts_ne, ne_offsets = _stacked_returns([m.points_ne_m for m in ms])
    pts_uv, uv_offsets = _stacked_returns([m.points_uv_m for m in ms])
    per_return = np.zeros((2, max(pts_ne.shape[0], pts_uv.shape[0]), 2))
    per_return[0, : pts_ne.shape[0]] = pts_ne
    per_return[1, : pts_uv.shape[0]] = pts_uv
    return seg, occ, per_return, ne_offsets, uv_offsets


def _stacked_returns(per_measurement: list[F64 | None]) -> tuple[F64, NDArray[np.int64]]:
    """Measurements' returns (each (k, 2) or None) in one (N, 2) array, and their offsets."""
    rows = [np.asarray(q)[:, 0:2] for q in per_measurement if q is not None]
    sizes = [0 if q is None else q.shape[0] for q in per_measurement]
    offsets = np.zeros(len(sizes) + 1, dtype=np.int64)
    np.cumsum(sizes, out=offsets[1:])
    pts = np.concatenate(rows).astype(np.float64) if rows else np.zeros((0, 2))
    return pts, offsets


class Measurements(Sequence[Measurement]):
    """What segment_scan returns: ``arrays``, the measurements stacked (all the tracker reads),
    and the Measurement objects, built from the same rows when first asked for. In flight
    nobody reads the objects, and seven frozen objects of 19 fields a scan were a fifth of
    ``process_scan``; tests, tools and ``ScanResult.measurements`` get the same objects as
    before, on demand."""

    __slots__ = ("_arrays", "_items", "_scanner", "rows")

    def __init__(self, rows: MeasurementRows, scanner: str = ""):
        self.rows = rows  # (MeasurementRows: what the tracker reads)
        self._scanner = scanner
        self._arrays: MeasurementArrays | None = None
        self._items: list[Measurement] | None = None

    @property
    def arrays(self) -> MeasurementArrays:
        """The measurements stacked (views of ``rows``, the returns those of the
        measurements), made when first read."""
        if self._arrays is None:
            seg, occ, per_return, ne_offsets, uv_offsets = self.rows
            k_n = seg.shape[0]
            self._arrays = _arrays_of_rows(
                seg, occ, per_return[0, : int(ne_offsets[k_n])], ne_offsets,
                per_return[1, : int(uv_offsets[k_n])], uv_offsets,
            )  # fmt: skip
        return self._arrays

    def _objects(self) -> list[Measurement]:
        if self._items is None:
            seg = self.rows[0]
            made = _measurement_objects(self.arrays, seg, self._scanner) if seg.shape[0] else []
            self._items = made
        return self._items

    def __len__(self) -> int:
        return int(self.rows[0].shape[0])

    @overload
    def __getitem__(self, index: int) -> Measurement: ...

    @overload
    def __getitem__(self, index: slice) -> list[Measurement]: ...

    def __getitem__(self, index: int | slice) -> Measurement | list[Measurement]:
        return self._objects()[index]

    def __iter__(self) -> Iterator[Measurement]:
        return iter(self._objects())

    def __eq__(self, other: object) -> bool:
        """Equal to a list or tuple of the same measurements (as the list it used to be)."""
        if isinstance(other, Measurements | list | tuple):
            return self._objects() == list(other)
        return NotImplemented

    __hash__ = None  # type: ignore[assignment]  # (mutable-like: compared by contents)

    def __repr__(self) -> str:
        return f"Measurements({self._objects()!r})"


def _measurement_objects(arr: MeasurementArrays, seg: F64, scanner: str) -> list[Measurement]:
    """segment_scan's Measurement objects from its rows (fields as views of them)."""
    k_n = seg.shape[0]
    vecs = seg[:, 0:18].reshape(k_n, 6, 3)
    p_ne, uv = arr.points_ne_m, arr.points_uv_m
    offsets = arr.ne_offsets.tolist()
    out = []
    # Python scalars once, not numpy scalars per field; rows as views by iteration.
    for n, ((t_k, rho_k, near_k, rng_k, dmin_k, dmax_k, vin_k), occ_k, v_k, cov_k) in enumerate(
        zip(
            seg[:, 22:29].tolist(),
            arr.occluded.tolist(),
            vecs,
            arr.horizontal_cov_m2,
            strict=True,
        )
    ):
        center_k, centroid_k, origin_k, los_k, near_point_k, normal_k = v_k
        s_k, e_k = offsets[n], offsets[n + 1]
        # Positional, in the field order (keywords cost a third more per measurement).
        out.append(
            _new_measurement(
                t_k,  # time_s
                center_k,  # center_ned_m
                cov_k,  # horizontal_cov_m2
                rho_k,  # radius_m
                e_k - s_k,  # n_points
                scanner,
                rng_k,  # range_m
                dmin_k,  # down_min_m
                dmax_k,  # down_max_m
                occ_k,  # occluded
                centroid_k,  # centroid_ned_m
                origin_k,  # origin_ned_m
                los_k,  # los_ned
                near_k,  # near_depth_m
                p_ne[s_k:e_k],  # points_ne_m
                near_point_k,  # near_point_ned_m
                normal_k,  # plane_normal_ned
                vin_k,  # inplane_var_m2
                uv[s_k:e_k],  # points_uv_m
            )
        )
    return out


def measurement_arrays(measurements: Sequence[Measurement]) -> MeasurementArrays:
    """The stacked form: segment_scan's ready one, else built from the objects."""
    if isinstance(measurements, Measurements):
        return measurements.arrays
    return MeasurementArrays.of(measurements)


def remove_ground(points: ScanPoints, cfg: SegmentationConfig) -> NDArray[np.bool_]:
    """Mask of points that are not ground (NED down below the ground band) and not below it."""
    keep: NDArray[np.bool_] = points.points_ned_m[:, 2] < cfg.ground_down_m - cfg.ground_band_m
    return keep


# Kernel argument types: any layout, writable (read-only array types take numba three times
# as long to compile; read-only inputs are copied first, geometry.writable).
_F1 = "float64[:]"
_F2 = "float64[:, :]"
_I1 = "int64[:]"
_B1 = "boolean[:]"

# segment_scan's per-segment row (_segments_kernel fills it; Measurement fields and
# MeasurementArrays are views of it): 0:3 centre, 3:6 centroid, 6:9 scanner origin, 9:12 line
# of sight, 12:15 near point, 15:18 plane normal, 18:22 horizontal covariance (2 x 2),
# 22 time, 23 radius, 24 near depth, 25 mean range, 26 down min, 27 down max, 28 in-plane var.
_SEG_W = 29


@kernel(
    f"UniTuple(int64, 2)({_F2}, float64, float64, float64, float64, float64, int64, float64, "
    "float64[:, :], float64[:, :, :], int64[:], boolean[:])"
)
def _segments_kernel(
    cols: F64,
    ground_limit_down_m: float,
    gap_m: float,
    gap_beams: float,
    step_rad: float,
    max_segment_m: float,
    min_points: int,
    range_sigma_m: float,
    seg: F64,
    per_return: F64,
    starts: NDArray[np.int64],
    occluded: NDArray[np.bool_],
) -> tuple[int, int]:
    """segment_scan's arithmetic (see the module docstring) over one scan's returns ``cols``
    (ScanPoints.columns: point, range, plane normal, origin, time, beam; NED, m, s).

    Returns above the ground band (down < ``ground_limit_down_m``) split where neighbours are
    further apart than gap_m + gap_beams * min(range) * step; pieces of at most
    ``max_segment_m`` (equal splits of the returns); segments of at least ``min_points`` kept.
    For each kept segment k, ``seg[k]`` (columns: _SEG_W), its first return among the kept
    returns in ``starts`` (its returns are contiguous, in order), ``occluded[k]`` (a return
    within two beams of an edge is nearer by > 0.3 m); for each kept return, ``per_return[0]``
    its north, east and ``per_return[1]`` its in-plane (along, across the line of sight from
    the centroid) coordinates. Returns (kept segments, kept returns)."""
    n = cols.shape[0]
    # Above the ground band, in beam order.
    kidx = np.empty(n, dtype=np.int64)
    nk = 0
    for i in range(n):
        if cols[i, 2] < ground_limit_down_m:
            kidx[nk] = i
            nk += 1
    if nk == 0:
        return 0, 0
    # Segment bounds: gaps wider than the beam spacing allows, then long pieces cut.
    bounds = np.empty(nk + 1, dtype=np.int64)
    nb = 0
    a = 0
    for i in range(1, nk + 1):
        if i < nk:
            p0 = kidx[i - 1]
            p1 = kidx[i]
            dx = cols[p1, 0] - cols[p0, 0]
            dy = cols[p1, 1] - cols[p0, 1]
            dz = cols[p1, 2] - cols[p0, 2]
            gap = np.sqrt(dx * dx + dy * dy + dz * dz)
            limit = gap_m + gap_beams * min(cols[p1, 3], cols[p0, 3]) * step_rad
            if not gap > limit:
                continue
        # a segment [a, i)
        bounds[nb] = a
        nb += 1
        p0 = kidx[a]
        p1 = kidx[i - 1]
        dx = cols[p1, 0] - cols[p0, 0]
        dy = cols[p1, 1] - cols[p0, 1]
        dz = cols[p1, 2] - cols[p0, 2]
        chord = np.sqrt(dx * dx + dy * dy + dz * dz)  # first to last return
        if chord > max_segment_m:  # rare (walls): cut into equal pieces
            # (never more pieces than returns: more would add no boundary, every index being
            # one already, and a huge chord (1e10 m) would loop billions of times)
            pieces_f = np.ceil(chord / max_segment_m)
            pieces = int(pieces_f) if pieces_f < i - a else i - a
            for j in range(1, pieces):
                c = a + (i - a) * j // pieces
                if c != bounds[nb - 1]:
                    bounds[nb] = c
                    nb += 1
        a = i
    bounds[nb] = nk
    # Partly hidden: each inner boundary can hide the end of the segment before it or the
    # start of the one after it.
    occ_all = np.zeros(nb, dtype=np.bool_)
    for k in range(1, nb):
        b1 = kidx[bounds[k]]
        b0 = kidx[bounds[k] - 1]
        if abs(cols[b1, 11] - cols[b0, 11]) <= 2:
            r_after = cols[b1, 3]
            r_before = cols[b0, 3]
            if r_before < r_after - 0.3:
                occ_all[k] = True
            if r_after < r_before - 0.3:
                occ_all[k - 1] = True
    n_seg = 0
    n_ret = 0
    sig_r2 = range_sigma_m * range_sigma_m
    for s in range(nb):
        a = bounds[s]
        e = bounds[s + 1]
        c = e - a
        if c < min_points:
            continue
        row = seg[n_seg]
        p0 = kidx[a]
        p1 = kidx[e - 1]
        dx = cols[p1, 0] - cols[p0, 0]
        dy = cols[p1, 1] - cols[p0, 1]
        dz = cols[p1, 2] - cols[p0, 2]
        chord = np.sqrt(dx * dx + dy * dy + dz * dz)
        # Column means of point, range, normal, origin, time: each a running sum in return
        # order, then / c (scalars, not a small array: its loads and stores were a third of
        # this kernel's time; the same additions in the same order).
        s0 = s1 = s2 = s3 = s4 = s5 = s6 = s7 = s8 = s9 = s10 = 0.0
        for i in range(a, e):
            q = kidx[i]
            s0 += cols[q, 0]
            s1 += cols[q, 1]
            s2 += cols[q, 2]
            s3 += cols[q, 3]
            s4 += cols[q, 4]
            s5 += cols[q, 5]
            s6 += cols[q, 6]
            s7 += cols[q, 7]
            s8 += cols[q, 8]
            s9 += cols[q, 9]
            s10 += cols[q, 10]
        s0, s1, s2, s3, s4, s5 = s0 / c, s1 / c, s2 / c, s3 / c, s4 / c, s5 / c
        s6, s7, s8, s9, s10 = s6 / c, s7 / c, s8 / c, s9 / c, s10 / c
        # centroid, mean range, normal, origin, time
        row[3], row[4], row[5] = s0, s1, s2
        row[6], row[7], row[8] = s7, s8, s9
        mean_range = s3
        rho = 0.5 * (chord + mean_range * step_rad)
        n0, n1, n2 = s4, s5, s6
        nn = max(np.sqrt(n0 * n0 + n1 * n1 + n2 * n2), 1e-9)
        n0, n1, n2 = n0 / nn, n1 / nn, n2 / nn
        # The line of sight, kept in the scan plane (it is in it up to noise).
        l0, l1, l2 = s0 - s7, s1 - s8, s2 - s9
        d = l0 * n0 + l1 * n1 + l2 * n2
        l0, l1, l2 = l0 - n0 * d, l1 - n1 * d, l2 - n2 * d
        ln = max(np.sqrt(l0 * l0 + l1 * l1 + l2 * l2), 1e-9)
        l0, l1, l2 = l0 / ln, l1 / ln, l2 / ln
        # The across axis n x los.
        x0, x1, x2 = n1 * l2 - n2 * l1, n2 * l0 - n0 * l2, n0 * l1 - n1 * l0
        off = (np.pi / 4.0) * rho
        row[0], row[1], row[2] = s0 + l0 * off, s1 + l1 * off, s2 + l2 * off
        row[9], row[10], row[11] = l0, l1, l2
        row[15], row[16], row[17] = n0, n1, n2
        # Nearest return's depth along the sight line (a sphere's centre is one radius behind
        # it, whichever beams hit), the band of heights, the returns in the plane.
        near = np.inf
        d_min = np.inf
        d_max = -np.inf
        for i in range(a, e):
            q = kidx[i]
            px, py, pz = cols[q, 0], cols[q, 1], cols[q, 2]
            depth = (px - s7) * l0 + (py - s8) * l1 + (pz - s9) * l2
            near = min(near, depth)
            d_min = min(d_min, pz)
            d_max = max(d_max, pz)
            o = n_ret + i - a
            per_return[0, o, 0] = px
            per_return[0, o, 1] = py
            ux, uy, uz = px - s0, py - s1, pz - s2
            per_return[1, o, 0] = ux * l0 + uy * l1 + uz * l2
            per_return[1, o, 1] = ux * x0 + uy * x1 + uz * x2
        cd = (s0 - s7) * l0 + (s1 - s8) * l1 + (s2 - s9) * l2
        row[12], row[13], row[14] = (
            s0 + l0 * (near - cd),
            s1 + l1 * (near - cd),
            s2 + l2 * (near - cd),
        )
        # In-plane: range noise + beam quantisation + the circle-shape assumption (~10% of
        # rho); a tilted plane also shifts a sphere cut off-centre horizontally.
        half = 0.5 * mean_range * step_rad
        sig_in2 = sig_r2 + half * half / 3.0 + (0.1 * rho) * (0.1 * rho)
        var = sig_in2 + rho * rho * (n0 * n0 + n1 * n1) / 3.0
        row[18], row[19], row[20], row[21] = var, 0.0, 0.0, var
        if occ_all[s]:
            # The centroid and the chord are off by up to the hidden part, mostly across the
            # line of sight, and the depth offset (from the chord) with it.
            hn = max(np.sqrt(l0 * l0 + l1 * l1), 1e-9)
            an, ae = l0 / hn, l1 / hn  # along the sight line; across it: (-ae, an)
            big = max(rho, 0.5)
            b2, h2 = big * big, (0.5 * big) * (0.5 * big)
            cross = b2 * (-ae * an) + h2 * (an * ae)
            row[18] += b2 * (ae * ae) + h2 * (an * an)
            row[19] += cross
            row[20] += cross
            row[21] += b2 * (an * an) + h2 * (ae * ae)
        row[22] = s10
        row[23] = rho
        row[24] = near
        row[25] = mean_range
        row[26] = d_min
        row[27] = d_max
        row[28] = sig_in2
        starts[n_seg] = n_ret
        occluded[n_seg] = occ_all[s]
        n_seg += 1
        n_ret += c
    return n_seg, n_ret


def segment_scan(points: ScanPoints, cfg: SegmentationConfig) -> Measurements:
    """All obstacle measurements of one scan (one compiled pass, _segments_kernel): their
    stacked arrays, views of its rows; the Measurement objects from the same rows on demand."""
    cols = points.columns
    if cols is None:
        if points.points_ned_m.shape[0] == 0:
            return _no_measurements()
        cols = np.column_stack(
            (
                points.points_ned_m,
                points.range_m,
                points.plane_normal_ned,
                points.origin_ned_m,
                points.time_s,
                points.beam_index,
            )
        )
    n = cols.shape[0]
    if n == 0:
        return _no_measurements()
    seg = np.empty((n, _SEG_W))
    per_return = np.empty((2, n, 2))
    starts = np.empty(n + 1, dtype=np.intp)  # (+ 1: the end of the last segment's returns)
    occ = np.empty(n, dtype=np.bool_)
    args = (
        cfg.ground_down_m - cfg.ground_band_m, cfg.gap_m, cfg.gap_beams, points.angle_step_rad,
        cfg.max_segment_m, cfg.min_points, cfg.range_sigma_m, seg, per_return, starts, occ,
    )  # fmt: skip
    try:
        k_n, n_ret = _segments_kernel(cols, *args)
    except TypeError:  # (read-only columns, another dtype: a copy the kernel takes)
        k_n, n_ret = _segments_kernel(writable(cols, np.float64), *args)
    return _measurements_of(seg, per_return, starts, occ, k_n, n_ret, points.scanner)


def _measurements_of(
    seg: F64,
    per_return: F64,
    starts: NDArray[np.intp],
    occ: NDArray[np.bool_],
    k_n: int,
    n_ret: int,
    scanner: str,
) -> Measurements:
    """segment_scan's result from _segments_kernel's outputs (k_n kept segments, n_ret kept
    returns): its rows (the arrays views of them when read)."""
    if k_n == 0:
        return _no_measurements()
    starts[k_n] = n_ret  # kept segments' returns are contiguous, in order
    # (occ and starts longer than k_n, k_n + 1: MeasurementRows reads only their first ones)
    return Measurements((seg[:k_n], occ, per_return, starts, starts), scanner)


def _arrays_of_rows(
    seg: F64,
    occ: NDArray[np.bool_],
    points_ne_m: F64,
    ne_offsets: NDArray[np.int64],
    points_uv_m: F64,
    uv_offsets: NDArray[np.int64],
) -> MeasurementArrays:
    """MeasurementArrays as views of MeasurementRows (the returns given as their 2-D rows)."""
    k_n = seg.shape[0]
    # (in the field order: MeasurementArrays(*fields) as its own __new__ makes it, a tuple of
    # the fields, without the generated __new__'s argument handling)
    arrays: MeasurementArrays = _new_tuple(
        MeasurementArrays,
        (
            seg[:, 22],  # time_s
            seg[:, 0:3],  # center_ned_m
            seg[:, 12:14],  # near_ne_m
            seg[:, 9:11],  # los_ne
            seg[:, 23],  # radius_m
            seg[:, 18:22].reshape(k_n, 2, 2),  # horizontal_cov_m2
            seg[:, 26],  # down_min_m
            seg[:, 27],  # down_max_m
            seg[:, 14],  # near_down_m
            seg[:, 15:18],  # normal_ned
            seg[:, 28],  # inplane_var_m2
            occ[:k_n],  # occluded
            points_ne_m,  # points_ne_m
            ne_offsets[: k_n + 1],  # ne_offsets
            points_uv_m,  # points_uv_m
            uv_offsets[: k_n + 1],  # uv_offsets
        ),
    )
    return arrays


_new_tuple = tuple.__new__
# _arrays_of_rows builds the tuple by position: it must be these fields, in this order.
if MeasurementArrays._fields != (
    "time_s", "center_ned_m", "near_ne_m", "los_ne", "radius_m", "horizontal_cov_m2",
    "down_min_m", "down_max_m", "near_down_m", "normal_ned", "inplane_var_m2", "occluded",
    "points_ne_m", "ne_offsets", "points_uv_m", "uv_offsets",
):  # fmt: skip
    raise ImportError(f"_arrays_of_rows expects other fields than {MeasurementArrays._fields}")


# _points_segments_kernel's plan (_new_plan): what stays the same from scan to scan (the grid's
# and the mount's numbers, the configs' scalars) in one float64 array, made when one of them
# changes: one argument instead of fourteen (numba unboxes each argument at every call). Its
# head holds the scalars (integers as floats: exact below 2^53), from _PLAN_FRAME the mount's
# frame_body (4, 3), from _PLAN_RBS R_body_from_scanner (3, 3), from _PLAN_BEAMS the
# directions' beams (6, n).
_PLAN_N, _PLAN_MID, _PLAN_EXTRAP, _PLAN_GAP, _PLAN_GAP_BEAMS, _PLAN_STEP = 0, 1, 2, 3, 4, 5
_PLAN_MAX_SEG, _PLAN_MIN_POINTS, _PLAN_SIGMA, _PLAN_N_SEG = 6, 7, 8, 9
_PLAN_FRAME, _PLAN_RBS, _PLAN_BEAMS = 16, 28, 40


@kernel(
    "Tuple((int64, int64, int64, float64, int64, int64))(uint8[:], float64[:], float64, "
    "float64, float64[::1], float64[:, :], float64[::1], int64[::1], boolean[:])"
)
def _points_segments_kernel(
    codes: NDArray[np.uint8],
    ranges_m: F64,
    scan_end_s: float,
    ground_limit_down_m: float,
    plan: F64,
    history_rows: F64,
    out_f: F64,
    out_i: NDArray[np.int64],
    occluded: NDArray[np.bool_],
) -> tuple[int, int, int, float, int, int]:
    """scan_to_points and segment_scan of a fixed-tilt scan in one call: points._fill_returns_kernel
    (valid returns picked here, the poses from all of ``history_rows``) into ``buf``/``idx``/
    ``mid_out``, then _segments_kernel of those m returns (above ``ground_limit_down_m``) into
    ``seg``/``per_return``/``starts``/``occluded`` (the kernels' own arithmetic, unchanged: the
    same numbers as the two calls). The grid's, mount's and configs' numbers come in ``plan``
    (_new_plan's layout: n beams, the middle beam, the pose extrapolation limit, gap_m,
    gap_beams, |angle step|, max_segment_m, min_points, range_sigma_m, n_seg segment rows,
    the mount's frame_body, R_body_from_scanner, the beams (6, n)). The outputs come as
    _new_scan_arrays' parts (few arguments: each costs a compiled call about as much as a
    small kernel's arithmetic): ``out_f`` buf (n, 12), mid_out (4, 3), seg (n_seg, _SEG_W),
    per_return (2, n, 2) one after the other, ``out_i`` idx (n,), then starts (n + 1,).
    Returns (m, k, blind codes, middle time, kept segments, kept returns); m < 0 (codes or
    ranges not one per beam): nothing done."""
    n = int(plan[_PLAN_N])
    n_seg = int(plan[_PLAN_N_SEG])
    beams = plan[_PLAN_BEAMS : _PLAN_BEAMS + 6 * n].reshape((6, n))
    frame_body = plan[_PLAN_FRAME : _PLAN_FRAME + 12].reshape((4, 3))
    R_bs_fixed = plan[_PLAN_RBS : _PLAN_RBS + 9].reshape((3, 3))
    a, b, c = 12 * n, 12 * n + 12, 12 * n + 12 + _SEG_W * n_seg
    buf = out_f[0:a].reshape((n, 12))
    mid_out = out_f[a:b].reshape((4, 3))
    seg = out_f[b:c].reshape((n_seg, _SEG_W))
    per_return = out_f[c : c + 4 * n].reshape((2, n, 2))
    idx = out_i[0:n]
    starts = out_i[n : 2 * n + 1]
    # (the fill's tilt and given-returns inputs, unused with a fixed tilt and select: empty
    # slices, not new arrays)
    m, k, blind, t_mid = _fill_returns_kernel(
        buf, idx, mid_out, codes, ranges_m, scan_end_s, beams, int(plan[_PLAN_MID]),
        frame_body, R_bs_fixed, out_f[0:0], occluded[0:0], out_f[0:0], out_i[0:0],
        0.0, 0.0, True, history_rows, True, plan[_PLAN_EXTRAP],
    )  # fmt: skip
    if m <= 0:
        return m, k, blind, t_mid, 0, 0
    k_n, n_ret = _segments_kernel(
        buf[:m], ground_limit_down_m, plan[_PLAN_GAP], plan[_PLAN_GAP_BEAMS], plan[_PLAN_STEP],
        plan[_PLAN_MAX_SEG], int(plan[_PLAN_MIN_POINTS]), plan[_PLAN_SIGMA], seg, per_return,
        starts, occluded,
    )  # fmt: skip
    return m, k, blind, t_mid, k_n, n_ret


def _new_plan(
    g: _Grid,
    fd: _FixedDirections,
    frame_body: F64,
    max_extrapolation_s: float,
    cfg: SegmentationConfig,
    n_seg: int,
) -> F64:
    """_points_segments_kernel's plan (its layout: see there) for a grid, its fixed
    directions, the mount's frame_body, the pose extrapolation limit, the segmentation config
    and its segment rows: the same values the kernel took as arguments, copied."""
    n = g.beams.shape[1]
    plan = np.zeros(_PLAN_BEAMS + 6 * n)
    plan[_PLAN_N] = n
    plan[_PLAN_MID] = g.mid
    plan[_PLAN_EXTRAP] = max_extrapolation_s
    plan[_PLAN_GAP] = cfg.gap_m
    plan[_PLAN_GAP_BEAMS] = cfg.gap_beams
    plan[_PLAN_STEP] = abs(g.step_rad)
    plan[_PLAN_MAX_SEG] = cfg.max_segment_m
    # (a segment has at most n returns: any min_points above n keeps none, as n + 1 does,
    # and n + 1 is exact as a float)
    plan[_PLAN_MIN_POINTS] = min(int(cfg.min_points), n + 1)
    plan[_PLAN_SIGMA] = cfg.range_sigma_m
    plan[_PLAN_N_SEG] = n_seg
    plan[_PLAN_FRAME : _PLAN_FRAME + 12] = frame_body.reshape(12)
    plan[_PLAN_RBS : _PLAN_RBS + 9] = fd.R_body_from_scanner.reshape(9)
    plan[_PLAN_BEAMS:] = fd.beams.reshape(6 * n)
    return plan


# points_and_measurements' arrays for a scan of n beams (_new_scan_arrays): a block, then its
# views (n, 12) columns, (n,) beam indices, (4, 3) the middle's rotation and origin,
# (n // min_points, _SEG_W) segment rows, (2, n, 2) per-return rows, (n + 1,) starts, (n,)
# occluded flags, then the float and int parts as _points_segments_kernel takes them
ScanArrays = tuple[
    NDArray[np.uint8], F64, NDArray[np.intp], F64, F64, F64, NDArray[np.intp],
    NDArray[np.bool_], F64, NDArray[np.intp],
]  # fmt: skip


def _new_scan_arrays(n: int, n_seg: int) -> ScanArrays:
    """points_and_measurements' arrays for n beams and up to n_seg segments (ScanArrays): a
    block carved into the floats (in _points_segments_kernel's layout: columns, middle,
    segment rows, per-return rows), the ints (beam indices, then starts) and the flags."""
    a, b, c = 12 * n, 12 * n + 12, 12 * n + 12 + _SEG_W * n_seg
    parts = carve(((c + 4 * n,), np.float64), ((2 * n + 1,), np.intp), ((n,), np.bool_))
    block, out_f, out_i, occ = parts
    return (  # type: ignore[return-value]  # (carve's specs)
        block, out_f[0:a].reshape(n, 12), out_i[0:n], out_f[a:b].reshape(4, 3),
        out_f[b:c].reshape(n_seg, _SEG_W), out_f[c:].reshape(2, n, 2), out_i[n:], occ, out_f,
        out_i,
    )  # fmt: skip


# points_and_measurements' previous plan, with what it was made from: (angle bytes, mount
# frame_body bytes, timing model, tilt source, segmentation config, pose extrapolation limit,
# _Grid, |angle step|, the pool's key (n beams, segment rows), the plan array, cfg's ground
# limit (ground_down_m - ground_band_m))
_Plan = tuple[
    bytes, bytes, BeamTimingModel, FixedTilt, SegmentationConfig, float, _Grid, float,
    tuple[int, int], F64, float,
]  # fmt: skip
_last_plan: list[_Plan | None] = [None]
_F64_DTYPE = np.dtype(np.float64)


def points_and_measurements(
    scan: Scan,
    mount: ScannerMount,
    poses: Sequence[PoseSample],
    timing: BeamTimingModel,
    max_pose_extrapolation_s: float,
    cfg: SegmentationConfig,
    ground_down_m: float | None = None,
    scan_end_s: float | None = None,
    pool: ArrayPool[ScanArrays] | None = None,
) -> tuple[ScanPoints, Measurements]:
    """``scan_to_points(scan, ...)`` and ``segment_scan(points, cfg)`` (with ``ground_down_m``
    for cfg's ground plane if given): one compiled call (_points_segments_kernel) for a
    fixed-tilt scan with the pose window's rows, else the two functions. ``scan_end_s``:
    ``timing.scan_end_s(scan.received_s, len(scan.ranges_m))`` when the caller has it (the
    one call uses it only for a scan of one range per beam, which it checks). ``pool``: the
    one call's arrays (which the results view) from there when an earlier result that viewed
    them is gone (reuse.ArrayPool), else new ones kept there (the caller's own pool)."""
    angles = scan.angles_rad
    tilt_src = mount.tilt
    rows = window_rows(poses)
    if (
        type(tilt_src) is FixedTilt
        and rows is not None
        and type(angles) is np.ndarray
        and angles.ndim == 1
        and angles.shape[0] > 0
        and (angles.dtype is _F64_DTYPE or angles.dtype == np.float64)
    ):
        key = angles.tobytes()
        frame = mount.frame_body
        frame_key = frame.tobytes()
        plan = _last_plan[0]
        # The previous scan's plan when made of the same values (the same timing model, tilt
        # and segmentation config objects: frozen, so the same values; the angles, the mount's
        # frame and the extrapolation limit compared by value), else a new one from the
        # caches' grid and directions.
        if (
            plan is None
            or plan[2] is not timing
            or plan[3] is not tilt_src
            or plan[4] is not cfg
            or plan[0] != key
            or plan[1] != frame_key
            or plan[5] != max_pose_extrapolation_s
        ):
            plan = _make_plan(angles, key, frame, frame_key, timing, tilt_src, cfg,
                              max_pose_extrapolation_s)  # fmt: skip
        _, _, _, _, _, _, g, step, pool_key, plan_f, cfg_limit = plan
        n = pool_key[0]
        arrays = pool.take(pool_key) if pool is not None else None
        if arrays is None:
            n_seg = pool_key[1]
            if pool is not None:
                arrays = pool.make(pool_key, lambda: _new_scan_arrays(n, n_seg))
            else:
                arrays = _new_scan_arrays(n, n_seg)
        _, buf, idx, mid_out, seg, per_return, starts, occ, out_f, out_i = arrays
        end_s = timing.scan_end_s(scan.received_s, n) if scan_end_s is None else scan_end_s
        limit = cfg_limit if ground_down_m is None else ground_down_m - cfg.ground_band_m
        try:
            m, k, blind, t_mid, k_n, n_ret = _points_segments_kernel(
                scan.codes, scan.ranges_m, end_s, limit, plan_f, rows, out_f, out_i, occ
            )
        except TypeError:  # another dtype, or read-only (a decoded buffer): the general path
            m = -1
        if m >= 0:
            # The results hold new views of the arrays (slices, view()), never the pool's own
            # view objects (a holder of one of those would not count on the block: see reuse).
            points = _scan_points(
                mount.name, buf[:m], idx[:m], g, n, blind, k - m, t_mid, mid_out.view(), step
            )
            if m == 0:
                return points, _no_measurements()
            # (per_return: rows past n_ret unused)
            return points, _measurements_of(
                seg, per_return.view(), starts.view(), occ.view(), k_n, n_ret, mount.name
            )
    points = scan_to_points(scan, mount, poses, timing, max_pose_extrapolation_s)
    if ground_down_m is not None:
        cfg = dataclasses.replace(cfg, ground_down_m=ground_down_m)
    return points, segment_scan(points, cfg)


def _make_plan(
    angles: F64,
    key: bytes,
    frame: F64,
    frame_key: bytes,
    timing: BeamTimingModel,
    tilt_src: FixedTilt,
    cfg: SegmentationConfig,
    max_pose_extrapolation_s: float,
) -> _Plan:
    """points_and_measurements' plan for these values (kept as the previous one): the grid
    and directions from points' caches, the plan array (_new_plan)."""
    if key == _last_key[0]:
        key = _last_key[0]  # (its hash computed already)
    else:
        _last_key[0] = key
    g = _grid(angles, timing, key)
    fd = _fixed_directions(key, g, float(tilt_src.tilt_deg), frame[0:3])
    n = angles.shape[0]
    # (kept segments are disjoint runs of at least min_points returns: at most
    # n // min_points of them; rows for every beam would be twice the memory a scan)
    n_seg = n // max(int(cfg.min_points), 1)
    plan_f = _new_plan(g, fd, frame, max_pose_extrapolation_s, cfg, n_seg)
    limit = cfg.ground_down_m - cfg.ground_band_m
    plan = (
        key, frame_key, timing, tilt_src, cfg, max_pose_extrapolation_s, g, abs(g.step_rad),
        (n, n_seg), plan_f, limit,
    )  # fmt: skip
    _last_plan[0] = plan
    return plan


# fit_arcs: a fit with a standard deviation above this fraction of its radius gets an infinite
# variance (beyond it the linearised variance is overconfident: see fit_arcs).
ARC_MAX_REL_SIGMA = 0.4
# The tracker's arc fits: returns needed, and the residuals' least standard deviation (m)
ARC_MIN_POINTS = 4
ARC_SIGMA_M = 0.03


def fit_arcs(
    u_m: F64,
    v_m: F64,
    all_starts: NDArray[np.intp],
    ok: NDArray[np.bool_],
    min_points: int,
    sigma_m: float,
) -> tuple[F64, F64]:
    """Radius and its variance of a circle fitted to each segment's returns in its scan plane.

    ``u_m``, ``v_m``: every kept return's in-plane coordinates (along the line of sight and
    across it, from its segment's centroid), segments contiguous from ``all_starts``; the result
    is for the segments selected by ``ok``. An algebraic (Kasa) fit, u^2 + v^2 + D u + E v + F
    = 0 by linear least squares, then one Gauss-Newton step on the distances; the variance is
    s^2 (J^T J)^-1 of the radius, s^2 the residuals' variance (at least sigma_m^2). Unlike half
    the chord, the arc's depth profile gives the radius even when beams at the edges miss (a
    grazing return, two interleaved mirror turns at different tilts). NaN for segments with
    fewer than ``min_points`` returns or a degenerate fit.

    A shallow arc (a small angular span of the returns about the centre: only the middle of
    the cut seen) fixes the radius through its sagitta alone, r ~ c^2 / (8 s), and once the
    linearised standard deviation is a sizeable part of r that linearisation fails: the error
    is skewed (the Kasa fit pulls short arcs' radii in) and s^2 (J^T J)^-1 is overconfident.
    A fit whose standard deviation exceeds ``ARC_MAX_REL_SIGMA`` of its radius therefore gets
    an infinite variance (the radius is returned, but it says nothing about the cut's height:
    the tracker's unknown-height model). Monte Carlo of LMS291 arcs (0.3-3 m at 5-40 m, cm
    rounding, partly hidden arcs) gave 2.1 % (rel. sd 0.5-1) and 3.7 % (> 1) of such fits
    beyond 3 sigma, 0.00-0.14 % below 0.5; with the cut at 0.4 every span bin that keeps fits
    stays under 1 % (tests/perception/test_perception_arc_coverage.py).

    All segments in one compiled pass (_fit_arcs_kernel).
    """
    n_all = u_m.shape[0]
    k = int(np.count_nonzero(ok))
    r_out, var_out = np.full(k, np.nan), np.full(k, np.nan)
    if k and n_all:
        _fit_arcs_kernel(
            writable(u_m, np.float64),
            writable(v_m, np.float64),
            writable(all_starts, np.intp),
            writable(ok, np.bool_),
            max(int(min_points), 4),
            float(sigma_m),
            r_out,
            var_out,
        )
    return r_out, var_out


@kernel(f"void({_F1}, {_F1}, {_I1}, {_B1}, int64, float64, float64[:], float64[:])")
def _fit_arcs_kernel(
    u_m: F64,
    v_m: F64,
    all_starts: NDArray[np.int64],
    ok: NDArray[np.bool_],
    need: int,
    sigma_m: float,
    r_out: F64,
    var_out: F64,
) -> None:
    """:func:`fit_arcs` (its docstring has the method) for the segments selected by ``ok``,
    results in order into ``r_out``/``var_out`` (NaN-filled by the caller): the Kasa fit
    u^2 + v^2 + D u + E v + F = 0 from its normal equations' sums, one Gauss-Newton step on
    the distances, the radius's variance s^2 (J^T J)^-1 at the result; ``need`` returns at
    least."""
    n_all = u_m.shape[0]
    n_seg = all_starts.shape[0]
    lim = ARC_MAX_REL_SIGMA * ARC_MAX_REL_SIGMA
    out_i = 0
    for s in range(n_seg):
        if not ok[s]:
            continue
        i = out_i
        out_i += 1
        a = all_starts[s]
        e = all_starts[s + 1] if s + 1 < n_seg else n_all
        c = float(e - a)
        if e - a < need:
            continue
        # Pass 0, Kasa: rows (u, v, 1, -w2), the normal equations A [D E F] = b from the sums.
        # Passes 1 and 2: one Gauss-Newton step on the geometric distances, then the covariance
        # at the result (Jacobian rows [-du/dist, -dv/dist, -1], residual dist - r).
        ac = bc = rc = 0.0
        good = True
        var = np.nan
        for it in range(3):
            a00 = a01 = a02 = a11 = a12 = b0 = b1 = b2 = rss = 0.0
            for j in range(a, e):
                if it == 0:
                    x = u_m[j]
                    y = v_m[j]
                    w = -(x * x + y * y)
                else:
                    du = u_m[j] - ac
                    dv = v_m[j] - bc
                    dist = np.hypot(du, dv)
                    if dist < 1e-9:
                        dist = 1e-9
                    x = du / dist  # -J[0]
                    y = dv / dist  # -J[1]
                    w = -(dist - rc)  # -J[2] * -res
                    rss += w * w
                a00 += x * x
                a01 += x * y
                a02 += x
                a11 += y * y
                a12 += y
                b0 += x * w
                b1 += y * w
                b2 += w
            # The symmetric 3x3 system (a.., c) x = b by cofactors.
            a22 = c
            c00 = a11 * a22 - a12 * a12
            c01 = a02 * a12 - a01 * a22
            c02 = a01 * a12 - a02 * a11
            c11 = a00 * a22 - a02 * a02
            c12 = a01 * a02 - a00 * a12
            c22 = a00 * a11 - a01 * a01
            det = a00 * c00 + a01 * c01 + a02 * c02
            if not abs(det) > 1e-12:
                good = False
                break
            inv = 1.0 / det
            x0 = (c00 * b0 + c01 * b1 + c02 * b2) * inv
            x1 = (c01 * b0 + c11 * b1 + c12 * b2) * inv
            x2 = (c02 * b0 + c12 * b1 + c22 * b2) * inv
            if it == 0:  # x = (D, E, F): centre (-D/2, -E/2), r^2 = a^2 + b^2 - F
                ac, bc = -0.5 * x0, -0.5 * x1
                rr = ac * ac + bc * bc - x2
                rc = np.sqrt(rr if rr > 0.0 else 0.0)  # (NaN stays NaN)
            elif it == 1:
                ac -= x0
                bc -= x1
                rc -= x2
            else:
                s2 = rss / max(c - 3.0, 1.0)
                if s2 < sigma_m * sigma_m:  # (NaN stays NaN)
                    s2 = sigma_m * sigma_m
                var = s2 * (c22 / det)
        if good and np.isfinite(rc) and rc > 0 and np.isfinite(var):
            r_out[i] = rc
            var_out[i] = np.inf if var > lim * rc * rc else var


def measurement_arcs(
    measurements: Sequence[Measurement],
    min_points: int = ARC_MIN_POINTS,
    sigma_m: float = ARC_SIGMA_M,
) -> tuple[F64, F64]:
    """:func:`fit_arcs` of these measurements' returns (``points_uv_m``): the cut circles'
    radii and their variances (NaN without enough returns; infinite for an arc too shallow to
    give the radius, see fit_arcs)."""
    arr = measurement_arrays(measurements)
    return arcs_of(arr, np.arange(len(measurements), dtype=np.int64), min_points, sigma_m)


def arcs_of(
    arr: MeasurementArrays,
    which: NDArray[np.int64],
    min_points: int = ARC_MIN_POINTS,
    sigma_m: float = ARC_SIGMA_M,
) -> tuple[F64, F64]:
    """:func:`measurement_arcs` of the measurements ``which`` (indices, any order) from their
    stacked returns: (radii, variances) in the order of ``which``. Every measurement is fitted
    (each fit reads only its own returns, and one compiled pass over a scan's few segments
    costs less than selecting them first), then the asked ones picked."""
    m = arr.uv_offsets.shape[0] - 1
    if which.shape[0] == 0 or m == 0:
        return np.full(which.shape[0], np.nan), np.full(which.shape[0], np.nan)
    uv = arr.points_uv_m[: int(arr.uv_offsets[m])]
    r, var = fit_arcs(uv[:, 0], uv[:, 1], arr.uv_offsets[:m], np.ones(m, dtype=np.bool_),
                      min_points, sigma_m)  # fmt: skip
    return r[which], var[which]


def _no_measurements() -> Measurements:
    return Measurements(_NO_ROWS)


# One scan's worth of nothing, stacked (shared: a scan of sky is common in flight and twelve
# empty arrays cost more than the rest of its segmentation). Not flagged read-only: they hold
# nothing to protect, and compiled kernels take writable arrays.
_NO_ROWS = measurement_rows(())
