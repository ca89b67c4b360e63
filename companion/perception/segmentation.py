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
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import NDArray

from companion.errors import ConfigError

from .points import ScanPoints
from .slots import slot_setters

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


@dataclass(frozen=True, slots=True)
class MeasurementArrays:
    """One scan's measurements stacked, as the tracker computes with them (M measurements)."""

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

    @staticmethod
    def of(measurements: Sequence[Measurement]) -> MeasurementArrays:
        """Stacked from Measurement objects (segment_scan's result carries them ready)."""
        ms = measurements
        has = [m.near_point_ned_m is not None and m.los_ned is not None for m in ms]
        near3 = [
            m.near_point_ned_m if h and m.near_point_ned_m is not None else m.center_ned_m
            for m, h in zip(ms, has, strict=True)
        ]
        near = [q[0:2] for q in near3]
        los = [
            m.los_ned[0:2] if h and m.los_ned is not None else np.zeros(2)
            for m, h in zip(ms, has, strict=True)
        ]
        k = len(ms)
        normal = [m.plane_normal_ned if m.plane_normal_ned is not None else np.zeros(3) for m in ms]
        return MeasurementArrays(
            time_s=np.array([m.time_s for m in ms], dtype=np.float64),
            center_ned_m=np.array([m.center_ned_m for m in ms], dtype=np.float64).reshape(k, 3),
            near_ne_m=np.array(near, dtype=np.float64).reshape(k, 2),
            los_ne=np.array(los, dtype=np.float64).reshape(k, 2),
            radius_m=np.array([m.radius_m for m in ms], dtype=np.float64),
            horizontal_cov_m2=np.array([m.horizontal_cov_m2 for m in ms], dtype=np.float64).reshape(
                k, 2, 2
            ),
            down_min_m=np.array([m.down_min_m for m in ms], dtype=np.float64),
            down_max_m=np.array([m.down_max_m for m in ms], dtype=np.float64),
            near_down_m=np.array([q[2] for q in near3], dtype=np.float64),
            normal_ned=np.array(normal, dtype=np.float64).reshape(k, 3),
            inplane_var_m2=np.array([m.inplane_var_m2 for m in ms], dtype=np.float64),
            occluded=np.array([m.occluded for m in ms], dtype=bool),
        )


class Measurements(list[Measurement]):
    """What segment_scan returns: the Measurement objects, and ``arrays``, the same stacked."""

    arrays: MeasurementArrays


def measurement_arrays(measurements: Sequence[Measurement]) -> MeasurementArrays:
    """The stacked form: segment_scan's ready one, else built from the objects."""
    if isinstance(measurements, Measurements):
        return measurements.arrays
    return MeasurementArrays.of(measurements)


def remove_ground(points: ScanPoints, cfg: SegmentationConfig) -> NDArray[np.bool_]:
    """Mask of points that are not ground (NED down below the ground band) and not below it."""
    keep: NDArray[np.bool_] = points.points_ned_m[:, 2] < cfg.ground_down_m - cfg.ground_band_m
    return keep


def _segment_bounds(p: F64, r: F64, step_rad: float, cfg: SegmentationConfig) -> NDArray[np.intp]:
    """Start indices of the segments (and pieces of long ones), plus the end: shape (K + 1,)."""
    return _bounds_and_chords(p, r, step_rad, cfg)[0]


def _bounds_and_chords(
    p: F64, r: F64, step_rad: float, cfg: SegmentationConfig
) -> tuple[NDArray[np.intp], F64]:
    """:func:`_segment_bounds` and each segment's chord (first to last return), (K,)."""
    n = p.shape[0]
    if n == 0:
        return np.zeros(1, dtype=np.intp), np.zeros(0)
    d = p[1:] - p[:-1]
    gaps = np.sqrt(np.einsum("ij,ij->i", d, d))
    limit = cfg.gap_m + cfg.gap_beams * np.minimum(r[1:], r[:-1]) * step_rad
    bounds: NDArray[np.intp] = np.concatenate(([0], np.nonzero(gaps > limit)[0] + 1, [n]))
    chord = _norm_rows(p[bounds[1:] - 1] - p[bounds[:-1]])
    long = np.nonzero(chord > cfg.max_segment_m)[0]
    if long.size:
        extra: list[int] = []
        for k in long.tolist():  # rare (walls): cut into equal pieces
            pieces = math.ceil(float(chord[k]) / cfg.max_segment_m)
            a, b = int(bounds[k]), int(bounds[k + 1])
            extra.extend(a + (b - a) * j // pieces for j in range(1, pieces))
        bounds = np.unique(np.concatenate([bounds, np.asarray(extra, dtype=np.intp)]))
        chord = _norm_rows(p[bounds[1:] - 1] - p[bounds[:-1]])
    return bounds, chord


# Rolled component orders: (a x b)_i = a[i+1] b[i+2] - a[i+2] b[i+1]
_ROT1 = np.array([1, 2, 0])
_ROT2 = np.array([2, 0, 1])


def _norm_rows(a: F64) -> F64:
    out: F64 = np.sqrt(np.einsum("ij,ij->i", a, a))
    return out


def segment_scan(points: ScanPoints, cfg: SegmentationConfig) -> Measurements:
    """All obstacle measurements of one scan (vectorised over the segments; few numpy calls,
    since a scan has tens of returns and each call costs more than its arithmetic)."""
    if points.points_ned_m.shape[0] == 0:
        return _no_measurements()
    keep = remove_ground(points, cfg)
    # One array for every per-return quantity: a single gather, a single segment sum.
    # columns: 0:3 point, 3 range, 4:7 plane normal, 7:10 scanner origin, 10 time, 11 beam
    cols = points.columns
    if cols is None:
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
    if not keep.all():
        cols = cols[keep]
    p = cols[:, 0:3]
    r = cols[:, 3]
    step = points.angle_step_rad
    bounds, chord = _bounds_and_chords(p, r, step, cfg)
    all_starts = bounds[:-1]
    all_count = bounds[1:] - all_starts
    ok = all_count >= cfg.min_points
    if not ok.any():
        return _no_measurements()
    n_seg = all_starts.shape[0]
    # Partly hidden: the return just beyond an edge (within two beams) is nearer by > 0.3 m.
    # Segments are contiguous, so each inner boundary b (between returns b - 1 and b) can hide
    # the end of the segment before it or the start of the one after it.
    occluded = [False] * n_seg
    if n_seg > 1:
        # in Python floats: a few comparisons per boundary, cheaper than a dozen array calls
        r_l = r.tolist()
        beam_l = cols[:, 11].tolist()
        for k, b in enumerate(all_starts[1:].tolist()):
            if abs(beam_l[b] - beam_l[b - 1]) <= 2:
                r_after, r_before = r_l[b], r_l[b - 1]
                if r_before < r_after - 0.3:
                    occluded[k + 1] = True
                if r_after < r_before - 0.3:
                    occluded[k] = True
    all_ok = bool(ok.all())
    if not all_ok:
        # Drop the short segments' returns; the rest keep their order and boundaries.
        occluded = [o for o, keep_k in zip(occluded, ok.tolist(), strict=True) if keep_k]
        chord, count = chord[ok], all_count[ok]
        cols = cols[np.repeat(ok, all_count)]
        p = cols[:, 0:3]
        starts = np.zeros(count.shape[0], dtype=np.intp)
        np.cumsum(count[:-1], out=starts[1:])
    else:
        count, starts = all_count, all_starts
    ends = starts + count
    means = np.add.reduceat(cols[:, 0:11], starts, axis=0) / count[:, None]
    centroid = means[:, 0:3]
    mean_range = means[:, 3]
    n = means[:, 4:7]
    o_mean = means[:, 7:10]
    t_mean = means[:, 10]
    rho = 0.5 * (chord + mean_range * step)
    n /= np.maximum(_norm_rows(n), 1e-9)[:, None]
    los = centroid - o_mean
    # Keep the offset in the scan plane (the line of sight is in it up to noise).
    los -= n * np.einsum("ij,ij->i", los, n)[:, None]
    los /= np.maximum(_norm_rows(los), 1e-9)[:, None]
    center = centroid + los * ((math.pi / 4.0) * rho)[:, None]
    # Depth of the nearest return along the line of sight: for a sphere the centre lies one
    # radius behind it, whichever beams happened to hit (the tracker uses its steadier radius).
    # Per return, against its own segment's origin and sight line.
    seg_of_point = np.repeat(np.arange(count.shape[0]), count)
    depth = np.einsum("ij,ij->i", p - o_mean[seg_of_point], los[seg_of_point])
    d_all = np.column_stack((depth, p[:, 2], -p[:, 2]))
    mins = np.minimum.reduceat(d_all, starts, axis=0)
    near_depth, d_min, d_max = mins[:, 0], mins[:, 1], -mins[:, 2]
    centroid_depth = np.einsum("ij,ij->i", centroid - o_mean, los)
    near_point = centroid + los * (near_depth - centroid_depth)[:, None]
    # In-plane: range noise + beam quantisation + the circle-shape assumption (~10% of rho);
    # a tilted plane also shifts a sphere cut off-centre horizontally.
    sig_in2 = cfg.range_sigma_m**2 + (0.5 * mean_range * step) ** 2 / 3.0 + (0.1 * rho) ** 2
    var = sig_in2 + rho**2 * (n[:, 0] ** 2 + n[:, 1] ** 2) / 3.0
    k_n = starts.shape[0]
    # The returns in the plane (for the cut circle's own radius, measurement_arcs).
    d_pts = p - centroid[seg_of_point]
    # n x los from rolled columns (np.cross is ~50 us of generic checks); the two axes side by
    # side, so one gather and one product give both coordinates of every return.
    axes = np.empty((k_n, 2, 3))
    axes[:, 0] = los
    axes[:, 1] = n[:, _ROT1] * los[:, _ROT2] - n[:, _ROT2] * los[:, _ROT1]
    uv = np.einsum("ij,ikj->ik", d_pts, axes[seg_of_point])
    cov = np.zeros((k_n, 2, 2))
    cov[:, 0, 0] = cov[:, 1, 1] = var
    occ_l = occluded
    if any(occ_l):
        for k in [k for k, o in enumerate(occ_l) if o]:
            # The centroid and the chord are off by up to the hidden part, mostly across the
            # line of sight, and the depth offset (from the chord) with it.
            ln, le = los[k, 0:2].tolist()
            norm = max(math.sqrt(ln * ln + le * le), 1e-9)
            an, ae = ln / norm, le / norm  # along the sight line; across it: (-ae, an)
            big = max(float(rho[k]), 0.5)
            b2, h2 = big**2, (0.5 * big) ** 2
            cross = b2 * (-ae * an) + h2 * (an * ae)
            cov[k] += (
                (b2 * (ae * ae) + h2 * (an * an), cross),
                (cross, b2 * (an * an) + h2 * (ae * ae)),
            )
    out = Measurements()
    # Python scalars once, not numpy scalars per field; rows as views by iteration.
    p_ne = p[:, 0:2]
    scanner = points.scanner
    for s_k, e_k, c_k, occ_k, t_k, rho_k, near_k, rng_k, dmin_k, dmax_k, vin_k, *rows_k in zip(
        starts.tolist(),
        ends.tolist(),
        count.tolist(),
        occ_l,
        t_mean.tolist(),
        rho.tolist(),
        near_depth.tolist(),
        mean_range.tolist(),
        d_min.tolist(),
        d_max.tolist(),
        sig_in2.tolist(),
        center,
        centroid,
        o_mean,
        los,
        near_point,
        cov,
        n,
        strict=True,
    ):
        center_k, centroid_k, origin_k, los_k, near_point_k, cov_k, normal_k = rows_k
        # Positional, in the field order (keywords cost a third more per measurement).
        out.append(
            _new_measurement(
                t_k,  # time_s
                center_k,  # center_ned_m
                cov_k,  # horizontal_cov_m2
                rho_k,  # radius_m
                c_k,  # n_points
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
    out.arrays = MeasurementArrays(
        time_s=t_mean,
        center_ned_m=center,
        near_ne_m=near_point[:, 0:2],
        los_ne=los[:, 0:2],
        radius_m=rho,
        horizontal_cov_m2=cov,
        down_min_m=d_min,
        down_max_m=d_max,
        near_down_m=near_point[:, 2],
        normal_ned=n,
        inplane_var_m2=sig_in2,
        occluded=np.array(occluded, dtype=bool),
    )
    return out


def _solve_sym3(
    a00: float,
    a01: float,
    a02: float,
    a11: float,
    a12: float,
    a22: float,
    b0: float,
    b1: float,
    b2: float,
) -> tuple[float, float, float, float, float]:
    """A symmetric 3x3 system by cofactors, in Python floats (a few segments per scan: cheaper
    than any batched array call): (x0, x1, x2, det, c22), c22 / det the (2, 2) entry of the
    inverse; x = 0 when det is 0."""  # fmt: skip
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    det = a00 * c00 + a01 * c01 + a02 * c02
    if det == 0.0 or not math.isfinite(det):
        return 0.0, 0.0, 0.0, det, c22
    inv = 1.0 / det
    x0 = (c00 * b0 + c01 * b1 + c02 * b2) * inv
    x1 = (c01 * b0 + c11 * b1 + c12 * b2) * inv
    x2 = (c02 * b0 + c12 * b1 + c22 * b2) * inv
    return x0, x1, x2, det, c22


# fit_arcs: a fit with a standard deviation above this fraction of its radius gets an infinite
# variance (beyond it the linearised variance is overconfident: see fit_arcs).
ARC_MAX_REL_SIGMA = 0.4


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

    All segments at once: per pass one segment sum (``reduceat``) of the normal equations'
    distinct products; the 3x3 solves (symmetric, by cofactors) in Python floats.
    """
    k = int(np.count_nonzero(ok))
    n_all = u_m.shape[0]
    if k == 0 or n_all == 0:
        return np.full(k, np.nan), np.full(k, np.nan)
    sizes = np.diff(np.append(all_starts, n_all))
    if k == all_starts.shape[0]:
        u, v, starts, count = u_m, v_m, all_starts, sizes
    else:  # only the selected segments' returns
        pick = np.repeat(ok, sizes)
        u, v, count = u_m[pick], v_m[pick], sizes[ok]
        starts = np.zeros(k, dtype=np.intp)
        np.cumsum(count[:-1], out=starts[1:])
        if u.shape[0] == 0:
            return np.full(k, np.nan), np.full(k, np.nan)
    n = u.shape[0]
    cnt_l = count.tolist()
    need = max(min_points, 4)
    good = [c >= need for c in cnt_l]
    # Kasa: rows (u, v, 1, -w2); the normal equations A [D E F] = b from the distinct sums
    # (plain 1-D products: cheaper than a broadcast outer product at these sizes).
    w2 = u * u + v * v
    q = np.empty((n, 8))
    np.multiply(u, u, out=q[:, 0])
    np.multiply(u, v, out=q[:, 1])
    q[:, 2] = u
    np.multiply(v, v, out=q[:, 3])
    q[:, 4] = v
    np.multiply(u, w2, out=q[:, 5])
    np.multiply(v, w2, out=q[:, 6])
    q[:, 7] = w2
    a_l, b_l, r_l = [0.0] * k, [0.0] * k, [0.0] * k
    for i, (suu, suv, su, svv, sv, suw, svw, sw) in enumerate(
        np.add.reduceat(q, starts, axis=0).tolist()
    ):
        c = float(cnt_l[i])
        d_k, e_k, f_k, det, _ = _solve_sym3(suu, suv, su, svv, sv, c, -suw, -svw, -sw)
        good[i] = good[i] and abs(det) > 1e-12
        if good[i]:  # else start at 0 (the result is NaN)
            a_c, b_c = -0.5 * d_k, -0.5 * e_k
            a_l[i], b_l[i] = a_c, b_c
            r_l[i] = math.sqrt(max(a_c * a_c + b_c * b_c - f_k, 0.0))
    # One Gauss-Newton step on the geometric distances, then the covariance at the result.
    # Jacobian rows [j0, j1, -1] and residual res, with (du, dv) / dist = -(j0, j1): the sums
    # of the distinct products of (du / dist, dv / dist, -1, res) give J^T J and J^T res.
    jq = np.empty((n, 9))
    var_l = [math.nan] * k
    seg = np.repeat(np.arange(k), count)
    for final in (False, True):
        centre = np.array([a_l, b_l, r_l])[:, seg]  # (3, n): a, b, r of each return's segment
        du = u - centre[0]
        dv = v - centre[1]
        dist = np.maximum(np.hypot(du, dv), 1e-9)
        j0 = np.divide(du, dist, out=jq[:, 2])  # -j0
        j1 = np.divide(dv, dist, out=jq[:, 4])  # -j1
        res = np.subtract(dist, centre[2], out=jq[:, 7])  # -(j2 res)
        np.multiply(j0, j0, out=jq[:, 0])
        np.multiply(j0, j1, out=jq[:, 1])
        np.multiply(j1, j1, out=jq[:, 3])
        np.multiply(j0, res, out=jq[:, 5])  # -(j0 res)
        np.multiply(j1, res, out=jq[:, 6])  # -(j1 res)
        np.multiply(res, res, out=jq[:, 8])
        for i, (g00, g01, g02, g11, g12, g0r, g1r, g2r, grr) in enumerate(
            np.add.reduceat(jq, starts, axis=0).tolist()
        ):
            if not good[i]:
                continue
            c = float(cnt_l[i])
            x0, x1, x2, det, c22 = _solve_sym3(g00, g01, g02, g11, g12, c, -g0r, -g1r, -g2r)
            if not abs(det) > 1e-12:
                good[i] = False
            elif final:
                s2 = max(grr / max(c - 3.0, 1.0), sigma_m * sigma_m)
                var_l[i] = s2 * (c22 / det)
            else:
                a_l[i] -= x0
                b_l[i] -= x1
                r_l[i] -= x2
    r_out = [
        r if g and math.isfinite(r) and r > 0 and math.isfinite(var) else math.nan
        for r, var, g in zip(r_l, var_l, good, strict=True)
    ]
    lim = ARC_MAX_REL_SIGMA * ARC_MAX_REL_SIGMA
    var_out = [
        math.nan if math.isnan(r) else (math.inf if var > lim * r * r else var)
        for r, var in zip(r_out, var_l, strict=True)
    ]
    return np.array(r_out), np.array(var_out)


def measurement_arcs(
    measurements: Sequence[Measurement], min_points: int = 4, sigma_m: float = 0.03
) -> tuple[F64, F64]:
    """:func:`fit_arcs` of these measurements' returns (``points_uv_m``): the cut circles'
    radii and their variances (NaN without enough returns; infinite for an arc too shallow to
    give the radius, see fit_arcs)."""
    k = len(measurements)
    uvs = [q for q in (m.points_uv_m for m in measurements) if q is not None and q.shape[0]]
    if not uvs:
        return np.full(k, np.nan), np.full(k, np.nan)
    sizes = [q.shape[0] for q in uvs]
    uv = np.concatenate(uvs)
    starts = np.array(list(itertools.accumulate(sizes[:-1], initial=0)), dtype=np.intp)
    r_has, var_has = fit_arcs(uv[:, 0], uv[:, 1], starts, np.ones(len(uvs), bool),
                              min_points, sigma_m)  # fmt: skip
    if len(uvs) == k:
        return r_has, var_has
    has = np.array([m.points_uv_m is not None and m.points_uv_m.shape[0] > 0 for m in measurements])
    r, var = np.full(k, np.nan), np.full(k, np.nan)
    r[has], var[has] = r_has, var_has
    return r, var


def _no_measurements() -> Measurements:
    out = Measurements()
    out.arrays = _NO_ARRAYS
    return out


# One scan's worth of nothing, stacked (read-only, shared: a scan of sky is common in flight
# and twelve empty arrays cost more than the rest of its segmentation).
_NO_ARRAYS = MeasurementArrays.of(())
for _a in (getattr(_NO_ARRAYS, f.name) for f in fields(MeasurementArrays)):
    _a.setflags(write=False)
