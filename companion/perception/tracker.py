"""Multi-obstacle tracking: constant-velocity Kalman filters, gating, optimal association, M-of-N.

State x = [n, e, d, vn, ve, vd] in local NED (over ground), covariance P (6x6). Prediction with
white-acceleration process noise of spectral density q (m^2/s^3) per axis:
    F = [[I, dt I], [0, I]],  Q = q [[dt^3/3 I, dt^2/2 I], [dt^2/2 I, dt I]]
(kalman.py). Measurements are obstacle centres in the horizontal (segmentation.Measurement:
north, east with their 2x2 covariance), refined per track by a least-squares circle fit of the
radius in which the scan plane cuts the track's sphere (``fit_circles``, ``cut_radius``). The
height, two ways:

- Sphere-cut (``sphere_centre_from_cut``), for a sphere-like track cut by planes at different
  heights (a nodding or tilted scanner, a pitching vehicle): a plane at signed distance h from
  the centre of a sphere of radius R cuts a circle of radius r = sqrt(R^2 - h^2) centred at the
  centre's projection onto the plane, so centre = cut centre + s h n (n the plane's normal; r
  fitted to the cut's arc, segmentation.fit_arcs; R the track's radius; the side s weighed by
  the track's prediction). The update then uses the full 3D centre (north, east, down).
- The band: the middle of the band of heights (NED down) the track's returns covered over the
  last ``height_window_s`` (a nod period). A nodding scanner cuts a tall object at every height
  of its sweep, and those cuts would otherwise look like vertical motion; the band's middle does
  not move. Used when the band says the track is not sphere-like: it spans much more than 2 R
  (plus its vertical motion over the window: a wall, a pole), or less than half R (the cutting
  planes pass at one height, a level scanner: the centre's height is not observable and is
  the plane's, h ~ 0), and for tracks younger than the window (the band is not known yet).

A track is an "opportunity" in a scan when its predicted centre lies in that scan's field of view
(within its radius of the scan plane, inside the angle span and range): only then does a miss
count. So a nodding mount that looks away for a second neither confirms nor kills tracks; they
coast with growing covariance and are deleted only after ``delete_after_s`` unseen, or
``out_of_view_keep_s`` while they are out of view (missed at most ``out_of_view_max_misses``
times since their last update): a level scanner's plane leaves an obstacle whenever the vehicle
banks, pitches or climbs, and the obstacle is still there (the snapshot presents such tracks,
predicted, for as long; see pipeline).

Association: Mahalanobis distance of the horizontal innovation (chi-square gate, 2 dof), heights
that must overlap the track's band, then the optimal assignment (assignment.py), so crossing
obstacles keep their identities. Birth: an unmatched segment away from every track starts a
tentative track; M of the last N opportunities, spanning ``confirm_min_span_s``, confirm it.

State (track_rows.py): the tracks are rows of stacked arrays (_Rows), the tracker's primary
state: x and P, the per-track scalars (times, radius, band, status, update count, the M-of-N
opportunities as a bit ring), each track's radius window as a ring of (time, radius) entries
and its height band's two deques. ``Track`` objects are views of their rows
(``Tracker.tracks``), for readers; the tracker's kernels never read them. This module
re-exports the names its users import from it (``__all__``).

Compiled (companion.jit): one scan is one call (_scan_kernel): the gate of every track against
every segment (_gated_costs_kernel) and the assignment
(assignment._assign_kernel: the shortcuts, else the groups and their solver), the pairs'
height bands (_bands_kernel), the prediction of the matched pairs and the choice of their
height model (_pairs_predict_kernel) and their arc and circle fits, sphere-cut centres and
Kalman updates (_pairs_update_kernel, both in _pairs_kernel), the matched tracks' bookkeeping
and every radius window's expiry (_radius_kernel), which unmatched tracks the scan should have
seen and which unmatched segments are far enough from every track to start one
(_bookkeeping_kernel), then M-of-N confirmation and deletion (_confirm_prune_kernel). Python
does the rare events: spawning a row, deleting rows (the rows compacted), growing a ring. The
tracker reads a scan's measurements stacked (segmentation's MeasurementArrays, never the
Measurement objects).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.errors import ConfigError
from companion.jit import kernel

from .assignment import _assign_kernel
from .kalman import _inv_sym3_kernel, _predict_kernel, inv_sym3, predict, predict_many, update
from .points import ScanPoints, _ColumnScanPoints
from .segmentation import (
    ARC_MIN_POINTS,
    ARC_SIGMA_M,
    Measurement,
    MeasurementArrays,
    Measurements,
    _fit_arcs_kernel,
    measurement_arrays,
    measurement_rows,
)
from .track_rows import (
    _BAND_CAPACITY,
    _BORN,
    _CONF,
    _HI,
    _I64,
    _ID,
    _LAST,
    _LO,
    _NI,
    _NOPP,
    _OPP,
    _OPP_MASK,
    _OPP_MAX,
    _RAD,
    _RADII_CAPACITY,
    _ROWS_CAPACITY,
    _T,
    _TENT,
    _UPD,
    Track,
    TrackStatus,
    _bands_kernel,
    _radius_kernel,
    _Rows,
    _TrackList,
)

# The names this module's users import from it, some defined in kalman.py and track_rows.py
# (split off this module, which re-exports them).
__all__ = [
    "_BAND_CAPACITY",
    "_BORN",
    "_CONF",
    "_ID",
    "_LAST",
    "_NOPP",
    "_OPP",
    "_RAD",
    "_T",
    "_TENT",
    "_UPD",
    "Track",
    "TrackStatus",
    "Tracker",
    "TrackerConfig",
    "_Rows",
    "_bands_kernel",
    "_bookkeeping_kernel",
    "_config_arrays",
    "_confirm_prune_kernel",
    "_gated_costs_kernel",
    "_pair_indices",
    "_pairs_kernel",
    "_predict_kernel",
    "_radius_kernel",
    "_scan_kernel",
    "_spawn_rows_kernel",
    "cut_radius",
    "fit_circles",
    "inv_sym3",
    "predict",
    "predict_many",
    "sphere_centre_from_cut",
    "sphere_centre_unknown_height",
    "update",
]

F64 = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class TrackerConfig:
    accel_noise_m2_s3: float = 1.0  # q: how hard obstacles may manoeuvre
    gate_chi2: float = 13.82  # 2 degrees of freedom (north, east), 99.9 %
    height_gate_m: float = 1.0  # a segment's heights must come this close to the track's band
    init_velocity_sigma_m_s: float = 8.0
    confirm_hits: int = 3  # M ...
    confirm_window: int = 5  # ... of the last N opportunities
    # ... and hits spanning at least this long: a nodding scanner that grazes a horizontal surface
    # sees its cut line race along it for a few scans; that apparent motion must not confirm.
    confirm_min_span_s: float = 0.15
    delete_after_s: float = 2.0  # a confirmed track unseen this long is deleted
    tentative_delete_after_s: float = 1.2  # unseen: longer than a nod period
    stale_after_s: float = 0.6  # not updated for longer: not presented as fresh ...
    # ... unless it left the field of view (out_of_view: at most out_of_view_max_misses missed
    # opportunities since its last update, so it was not looked at and missed): then it is
    # presented, predicted, and kept, for up to out_of_view_keep_s after its last update. An
    # obstacle the scan plane no longer cuts (the vehicle banked, climbed, or a nod looked
    # away) is still there; forgetting it would count its course as clear (0: off).
    out_of_view_keep_s: float = 4.0
    out_of_view_max_misses: int = 8
    spawn_separation_m: float = 0.5  # no new track this close to an existing track's surface
    radius_window_s: float = 2.0  # radius = largest cross-section seen over this window
    height_window_s: float = 1.0  # >= the nod period: the band of heights seen over it
    # The height of a sphere-like track from its cut (sphere_centre_from_cut) when the band of
    # heights over height_window_s spans at least this fraction of its radius (the cutting
    # planes pass at different heights: a tilted or nodding scanner) ...
    sphere_min_span_fraction: float = 0.5
    # ... and at most 2 R + this + its vertical speed (up to the allowance) times the window:
    # returns spread farther apart vertically are a tall object (wall, pole), cut at every height.
    tall_margin_m: float = 0.5
    tall_speed_allowance_m_s: float = 3.0
    band_fit_fraction: float = 0.25  # ... unless 2 R (1 - f .. 1 + f / 2) tall, still: band
    sphere_gate_chi2: float = 11.34  # 3 degrees of freedom, 99 %: the cut's centre vs the track
    max_range_m: float = 80.0
    confident_position_sigma_m: float = 0.5
    static_speed_m_s: float = 0.3

    def __post_init__(self) -> None:
        if not 1 <= self.confirm_hits <= self.confirm_window:
            raise ConfigError(
                "tracker: need 1 <= confirm_hits <= confirm_window, got "
                f"{self.confirm_hits} of {self.confirm_window}"
            )
        if self.confirm_hits > _OPP_MAX:
            # the opportunities are a ring of _OPP_MAX bits: more hits than that never confirm
            # anything (no track, no threat: protection off without a word). (A longer window
            # is counted over the last _OPP_MAX; a configuration file may not set one.)
            raise ConfigError(
                f"tracker.confirm_hits must be in 1..{_OPP_MAX} (the tracker remembers the "
                f"last {_OPP_MAX} scans), got {self.confirm_hits}"
            )
        for name in ("accel_noise_m2_s3", "gate_chi2", "delete_after_s", "stale_after_s"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"tracker.{name} must be > 0, got {getattr(self, name)}")
        if not (math.isfinite(self.out_of_view_keep_s) and self.out_of_view_keep_s >= 0):
            raise ConfigError(
                f"tracker.out_of_view_keep_s must be >= 0 (0: off), got {self.out_of_view_keep_s}"
            )
        if not 0 <= self.out_of_view_max_misses <= _OPP_MAX:
            # (the misses are counted in the opportunities' ring of _OPP_MAX bits)
            raise ConfigError(
                f"tracker.out_of_view_max_misses must be in 0..{_OPP_MAX}, "
                f"got {self.out_of_view_max_misses}"
            )


@kernel(
    "UniTuple(float64, 2)(float64[:], float64[:], float64, float64, float64, float64, float64, "
    "float64[:], float64[:, :], float64[:], float64[:, :])"
)
def _sphere_cut_kernel(
    cut_centre_ned_m: F64,
    normal_ned: F64,
    cut_radius_m: float,
    cut_radius_var_m2: float,
    radius_m: float,
    radius_var_m2: float,
    inplane_var_m2: float,
    predicted_ned_m: F64,
    predicted_cov_m2: F64,
    centre_out: F64,
    cov_out: F64,
) -> tuple[float, float]:
    """:func:`sphere_centre_from_cut` of one cut: the centre (3,) NED m and its covariance
    (3, 3) m^2 into the outputs; returns (weight_plus, the smaller Mahalanobis distance)."""
    r2 = cut_radius_m * cut_radius_m
    big2 = radius_m * radius_m
    h2 = np.maximum(big2 - r2, 0.0)
    sd_h2 = np.sqrt(4.0 * r2 * cut_radius_var_m2 + 4.0 * big2 * radius_var_m2)
    h = np.sqrt(h2)
    if np.isfinite(sd_h2):
        var_h = np.minimum(sd_h2 * sd_h2 / (4.0 * np.maximum(h2, sd_h2) + 1e-12), big2 / 3.0)
    else:  # an infinite radius variance: h unknown, anywhere in [-R, R]
        var_h = big2 / 3.0
    var_h = np.maximum(var_h, 1e-4)
    # In the plane: the cut centre's own (isotropic) uncertainty; along n: that of h.
    w = np.empty(21)  # (one allocation: S, its inverse, y0)
    S, Si, y0 = w[0:9].reshape((3, 3)), w[9:18].reshape((3, 3)), w[18:21]
    for i in range(3):
        for j in range(3):
            nn = normal_ned[i] * normal_ned[j]
            eye = 1.0 if i == j else 0.0
            cov_out[i, j] = inplane_var_m2 * (eye - nn) + var_h * nn
            S[i, j] = predicted_cov_m2[i, j] + cov_out[i, j]
    _inv_sym3_kernel(S, Si)
    for i in range(3):
        y0[i] = cut_centre_ned_m[i] - predicted_ned_m[i]
    a = 0.0
    maha0 = 0.0
    b = 0.0
    for i in range(3):
        sy0 = Si[i, 0] * y0[0] + Si[i, 1] * y0[1] + Si[i, 2] * y0[2]
        sn = Si[i, 0] * normal_ned[0] + Si[i, 1] * normal_ned[1] + Si[i, 2] * normal_ned[2]
        a += normal_ned[i] * sy0
        maha0 += y0[i] * sy0
        b += normal_ned[i] * sn
    maha_min = maha0 - 2.0 * h * abs(a) + h2 * b  # m+- = y0' S^-1 y0 +- 2 h a + h^2 b
    # m+ - m- = 4 h n^T S^-1 y0 = 4 h a, so w+ = sigmoid(-2 h a) and w+ - w- = tanh(-h a).
    e = np.tanh(-h * a)
    spread = (1.0 - e * e) * h2
    for i in range(3):
        centre_out[i] = cut_centre_ned_m[i] + (e * h) * normal_ned[i]
        for j in range(3):
            cov_out[i, j] += spread * (normal_ned[i] * normal_ned[j])
    return 0.5 * (1.0 + e), maha_min


def sphere_centre_from_cut(
    cut_centre_ned_m: F64,
    normal_ned: F64,
    cut_radius_m: F64,
    cut_radius_var_m2: F64,
    radius_m: F64,
    radius_var_m2: F64,
    inplane_var_m2: F64,
    predicted_ned_m: F64,
    predicted_cov_m2: F64,
) -> tuple[F64, F64, F64, F64]:
    """The centre of a sphere of radius R from its cut by a scan plane, for K cuts at once.

    A plane at signed distance h from the centre cuts a circle of radius r = sqrt(R^2 - h^2)
    centred at the centre's projection onto the plane, so the centre is
    cut_centre + s h n, h = sqrt(max(R^2 - r^2, 0)), n the plane's unit normal (NED), s = +-1.
    Shapes: cut_centre_ned_m, normal_ned, predicted_ned_m (K, 3); predicted_cov_m2 (K, 3, 3);
    the rest (K,). Returns (centre_ned_m (K, 3), covariance_m2 (K, 3, 3), weight_plus (K,),
    the smaller of the two hypotheses' Mahalanobis distances (K,): a validation gate for the cut).

    Variance of h: from h^2 = R^2 - r^2, var(h^2) = 4 r^2 var(r) + 4 R^2 var(R) and
    h dh = r dr - R dR; near h = 0 (a plane through the centre, where the linearisation fails)
    h is taken as |dh| <~ sqrt(sd(h^2)) with var sd(h^2) / 4; capped at R^2 / 3 (h anywhere).
    The sign: each hypothesis's Mahalanobis distance m+- to the track's predicted centre
    (innovation covariance S = predicted_cov + measurement cov) weighs it, w+ = 1 / (1 +
    exp((m+ - m-) / 2)); the two are merged by moments: centre cut_centre + (w+ - w-) h n,
    and (1 - (w+ - w-)^2) h^2 more variance along n. A clear choice (one hypothesis far less
    likely) gives that hypothesis; close ones (h small against the uncertainty, or a track
    whose height is not known yet) give the cut's centre with the variance of both.
    """
    k = cut_centre_ned_m.shape[0]
    centre, cov = np.empty((k, 3)), np.empty((k, 3, 3))
    weight_plus, maha_min = np.empty(k), np.empty(k)
    f = np.float64
    for n in range(k):
        weight_plus[n], maha_min[n] = _sphere_cut_kernel(
            np.asarray(cut_centre_ned_m[n], f), np.asarray(normal_ned[n], f),
            float(cut_radius_m[n]), float(cut_radius_var_m2[n]), float(radius_m[n]),
            float(radius_var_m2[n]), float(inplane_var_m2[n]), np.asarray(predicted_ned_m[n], f),
            np.asarray(predicted_cov_m2[n], f), centre[n], cov[n],
        )  # fmt: skip
    return centre, cov, weight_plus, maha_min


@kernel("void(float64[:], float64[:], float64, float64, float64[:], float64[:, :])")
def _unknown_height_kernel(
    cut_centre_ned_m: F64,
    normal_ned: F64,
    radius_m: float,
    inplane_var_m2: float,
    centre_out: F64,
    cov_out: F64,
) -> None:
    """:func:`sphere_centre_unknown_height` of one cut into the outputs ((3,), (3, 3))."""
    var_h = np.maximum(radius_m * radius_m / 3.0, 1e-4)
    for i in range(3):
        centre_out[i] = cut_centre_ned_m[i]
        for j in range(3):
            nn = normal_ned[i] * normal_ned[j]
            eye = 1.0 if i == j else 0.0
            cov_out[i, j] = inplane_var_m2 * (eye - nn) + var_h * nn


def sphere_centre_unknown_height(
    cut_centre_ned_m: F64, normal_ned: F64, radius_m: F64, inplane_var_m2: F64
) -> tuple[F64, F64]:
    """:func:`sphere_centre_from_cut` of cuts whose height is unknown (cut radius R, infinite
    variance: h = 0, so neither side is chosen), written out: the cut's centre, with the
    in-plane variance across n and R^2 / 3 (h anywhere in [-R, R]) along it. (centre (K, 3),
    covariance (K, 3, 3)); the general function's numbers without its prediction terms."""
    k = cut_centre_ned_m.shape[0]
    centre, cov = np.empty((k, 3)), np.empty((k, 3, 3))
    f = np.float64
    for n in range(k):
        _unknown_height_kernel(
            np.asarray(cut_centre_ned_m[n], f), np.asarray(normal_ned[n], f), float(radius_m[n]),
            float(inplane_var_m2[n]), centre[n], cov[n],
        )  # fmt: skip
    return centre, cov


# Tracker.process' work arrays (_scan_kernel's ib, fb and keep): the pairs' tracks and
# measurements, the pairs out (id, measurement), the spawns and the configuration's ints then
# int work (int rows); the configuration's floats, the prune horizon, predicted centres, costs
# and the float work (flat); kept tracks then bool work. The kernels allocate nothing a scan.
_Buffers = tuple[_I64, F64, NDArray[np.bool_], _I64]  # (ib, fb, keep, ib[2]: the pairs' row)


def cut_radius(tr: Track, m: Measurement) -> float:
    """The radius of the circle in which this scan plane cuts the track's sphere.

    A plane h off the centre of a sphere of radius R cuts a circle of radius sqrt(R^2 - h^2);
    h is the height of the returns against the track's centre (a level scanner cuts through
    the centre's height, so h = 0 and the cut radius is R).
    """
    R = max(tr.radius_m(), m.radius_m)
    h = 0.5 * (m.down_min_m + m.down_max_m) - float(tr.x[2])
    return math.sqrt(max(R * R - h * h, m.radius_m * m.radius_m))


@kernel("void(float64[:, :], int64[:], int64[:], int64[:], float64[:, :], float64[:], int64)")
def _fit_circles_kernel(
    pts_ne_m: F64,
    offsets: NDArray[np.int64],
    of_m: NDArray[np.int64],
    use: NDArray[np.int64],
    centre_ne_m: F64,
    radius_m: F64,
    iterations: int,
) -> None:
    """Gauss-Newton fits of circles of radius ``radius_m[use[u]]`` to the returns (north, east,
    m) of measurement j = of_m[u], ``pts_ne_m[offsets[j]:offsets[j + 1]]``, from and into
    ``centre_ne_m[use[u]]``; a fit that wanders more than half its radius from the start keeps
    the start."""
    for u in range(use.shape[0]):
        n = use[u]
        r = radius_m[n]
        s0, s1 = centre_ne_m[n, 0], centre_ne_m[n, 1]
        c0, c1 = s0, s1
        j = of_m[u]
        for _ in range(iterations):
            # the normal equations J^T J = [[a00, a01], [a01, a11]], J^T res = [b0, b1]
            a00 = a01 = a11 = b0 = b1 = 0.0
            for p in range(offsets[j], offsets[j + 1]):
                d0 = pts_ne_m[p, 0] - c0
                d1 = pts_ne_m[p, 1] - c1
                dist = np.maximum(np.hypot(d0, d1), 1e-9)
                j0 = d0 / -dist
                j1 = d1 / -dist
                res = dist - r
                a00 += j0 * j0
                a01 += j0 * j1
                a11 += j1 * j1
                b0 += j0 * res
                b1 += j1 * res
            det = a00 * a11 - a01 * a01
            if det > 1e-6:
                c0 -= (a11 * b0 - a01 * b1) / det
                c1 -= (a00 * b1 - a01 * b0) / det
        if np.hypot(c0 - s0, c1 - s1) <= 0.5 * r:
            centre_ne_m[n, 0], centre_ne_m[n, 1] = c0, c1


def _fit_inputs(arr: MeasurementArrays) -> NDArray[np.int64]:
    """The measurements a circle fit can use: 3 returns or more, not partly hidden."""
    counts = arr.ne_offsets[1:] - arr.ne_offsets[:-1]
    return np.flatnonzero((counts >= 3) & ~arr.occluded).astype(np.int64)


def fit_circles(
    start_ne_m: F64,
    tracks: list[Track],
    measurements: list[Measurement],
    iterations: int = 2,
    cut_radius_m: F64 | None = None,
) -> F64:
    """Refine each measurement's horizontal centre by a least-squares fit of a circle of the
    track's radius to its returns (Gauss-Newton).

    Unlike a centroid, a fit does not move when a beam enters or leaves the object's edge: the
    new return lies on the same circle. Needs 3 returns; partly hidden segments and fits that
    wander more than half a radius from the start keep the start. ``cut_radius_m``: the pairs'
    cut_radius values when already computed.
    """
    arr = measurement_arrays(measurements)
    use = _fit_inputs(arr)
    out = np.array(start_ne_m, dtype=np.float64)
    if use.shape[0] == 0:
        return out
    if cut_radius_m is None:
        radius = np.array([cut_radius(tr, m) for tr, m in zip(tracks, measurements, strict=True)])
    else:
        radius = np.asarray(cut_radius_m, dtype=np.float64)
    _fit_circles_kernel(arr.points_ne_m, arr.ne_offsets, use, use, out, radius, iterations)
    return out


@kernel(
    "int64(float64[:, :], float64[:, :], float64[:], int64[:], int64[:], float64[:], float64[:], "
    "float64[:, :], float64[:], float64, float64, float64, float64[:, :], float64[:], "
    "float64, float64, boolean[:], int64[:])"
)
def _bookkeeping_kernel(
    X: F64,
    pred_pos: F64,
    status: F64,
    ti: NDArray[np.int64],
    mj: NDArray[np.int64],
    radius_seen_m: F64,
    radius_now_m: F64,
    R_ned_from_scanner_mid: F64,
    origin_mid_ned_m: F64,
    angle_min_rad: float,
    angle_max_rad: float,
    max_range_m: float,
    m_center_ned_m: F64,
    m_radius_m: F64,
    spawn_separation_m: float,
    two: float,
    visible: NDArray[np.bool_],
    spawn: NDArray[np.int64],
) -> int:
    """A scan's per-track tests, in one pass, given its pairs (track ti[u], measurement mj[u]).
    ``visible[i]`` for each track not matched (False for the matched ones):
    whether a sphere (radius ``radius_seen_m[i]``) at its centre should have been seen by the
    scan: within ``max_range_m`` (and not at the scanner) of the scanner's centre at the
    scan's middle, within max(0.7 R, 0.1 m) of the scan plane, and inside the beam angles
    (d_S(a) = [sin a, cos a, 0] in the scanner frame, s = R^T (c - origin)). The centre: a
    tentative track's (``status`` 1) last seen one, X[i, 0:3] (its velocity is a guess), else
    its prediction ``pred_pos[i]``. ``spawn[:n]`` (n returned): the measurements not
    matched, in order, whose centre is not within R + r + ``spawn_separation_m`` of any
    track's predicted centre (radius ``radius_now_m``) or of a track spawned before it here.
    In the operations and order of the Python floats they replace (``two`` is 2.0: squares as
    Python's ``d**2``, libm's pow, see _bands_kernel)."""
    n_t = X.shape[0]
    both = np.zeros(n_t + m_center_ned_m.shape[0], dtype=np.bool_)  # (one allocation)
    matched, m_matched = both[0:n_t], both[n_t:]
    for u in range(ti.shape[0]):
        matched[ti[u]] = True
        m_matched[mj[u]] = True
    o0, o1, o2 = origin_mid_ned_m[0], origin_mid_ned_m[1], origin_mid_ned_m[2]
    R = R_ned_from_scanner_mid
    for i in range(n_t):
        visible[i] = False
        if matched[i]:
            continue
        if status[i] != 0.0:  # (scalars: a row view costs a reference count each way)
            d0, d1, d2 = X[i, 0] - o0, X[i, 1] - o1, X[i, 2] - o2
        else:
            d0, d1, d2 = pred_pos[i, 0] - o0, pred_pos[i, 1] - o1, pred_pos[i, 2] - o2
        s0 = R[0, 0] * d0 + R[1, 0] * d1 + R[2, 0] * d2
        s1 = R[0, 1] * d0 + R[1, 1] * d1 + R[2, 1] * d2
        s2 = R[0, 2] * d0 + R[1, 2] * d1 + R[2, 2] * d2
        rng = math.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
        if rng > max_range_m or rng < 1e-6:
            continue
        lim = 0.7 * radius_seen_m[i]
        if lim < 0.1:  # (Python's max(0.7 R, 0.1): the first unless the second is greater)
            lim = 0.1
        if abs(s2) > lim:
            continue
        angle = math.atan2(s0, s1)
        visible[i] = angle_min_rad <= angle <= angle_max_rad
    n = 0
    for j in range(m_matched.shape[0]):
        if m_matched[j]:
            continue
        cn, ce, cd = m_center_ned_m[j, 0], m_center_ned_m[j, 1], m_center_ned_m[j, 2]
        r_m = m_radius_m[j]
        near = False
        for u in range(n_t + n):
            if u < n_t:
                c0, c1, c2, r = pred_pos[u, 0], pred_pos[u, 1], pred_pos[u, 2], radius_now_m[u]
            else:
                k = spawn[u - n_t]
                c0, c1, c2 = m_center_ned_m[k, 0], m_center_ned_m[k, 1], m_center_ned_m[k, 2]
                r = m_radius_m[k]
            dist = math.sqrt(
                math.pow(cn - c0, two) + math.pow(ce - c1, two) + math.pow(cd - c2, two)
            )
            if dist < r + r_m + spawn_separation_m:
                near = True
                break
        if not near:
            spawn[n] = j
            n += 1
    return n


@kernel(
    "void(float64[:, :], float64[:, :, :], float64[:], float64[:], float64[:], float64[:], "
    "float64, float64, float64, float64[:, :], float64[:, :], float64[:], float64[:, :, :], "
    "float64[:], float64[:], float64[:, :], float64[:, :])"
)
def _gated_costs_kernel(
    X: F64,
    P: F64,
    time_s: F64,
    radius_m: F64,
    band_lo_m: F64,
    band_hi_m: F64,
    t_s: float,
    q: float,
    height_gate_m: float,
    near_ne_m: F64,
    los_ne: F64,
    m_radius_m: F64,
    horizontal_cov_m2: F64,
    down_min_m: F64,
    down_max_m: F64,
    pos_out: F64,
    cost_out: F64,
) -> None:
    """Tracks' (T) centres predicted to t_s into ``pos_out`` (T, 3) NED m, and the cost matrix
    (T, M) of the measurements (M): the squared Mahalanobis distance y^T S^-1 y of the
    horizontal innovation y (the segment's centre for the track's radius, near + r los, minus
    the prediction), S = the horizontal block of F P F^T + Q plus the measurement's covariance;
    inf where the segment's heights (NED down) miss the track's band by more than
    ``height_gate_m`` + 3 sigma of the predicted down."""
    n_t, n_m = X.shape[0], near_ne_m.shape[0]
    for i in range(n_t):
        dt = t_s - time_s[i]
        a3q = q * abs(dt) ** 3 / 3.0
        for d in range(3):
            pos_out[i, d] = X[i, d] + dt * X[i, d + 3]
        # F P F^T: P_ij + dt (P_i,j+3 + P_i+3,j) + dt^2 P_i+3,j+3, for n-n, n-e, e-e and d-d
        dt2 = dt * dt
        p00 = P[i, 0, 0] + dt * (P[i, 0, 3] + P[i, 3, 0]) + dt2 * P[i, 3, 3] + a3q
        p01 = P[i, 0, 1] + dt * (P[i, 0, 4] + P[i, 3, 1]) + dt2 * P[i, 3, 4]
        p11 = P[i, 1, 1] + dt * (P[i, 1, 4] + P[i, 4, 1]) + dt2 * P[i, 4, 4] + a3q
        p22 = P[i, 2, 2] + dt * (P[i, 2, 5] + P[i, 5, 2]) + dt2 * P[i, 5, 5] + a3q
        margin = height_gate_m + 3.0 * np.sqrt(np.maximum(p22, 0.0))
        lo = band_lo_m[i] - margin
        hi = band_hi_m[i] + margin
        r_t = radius_m[i]
        for j in range(n_m):
            if down_max_m[j] < lo or down_min_m[j] > hi:
                cost_out[i, j] = np.inf
                continue
            r = r_t if r_t > 0 else m_radius_m[j]
            y0 = near_ne_m[j, 0] + r * los_ne[j, 0] - pos_out[i, 0]
            y1 = near_ne_m[j, 1] + r * los_ne[j, 1] - pos_out[i, 1]
            s00 = p00 + horizontal_cov_m2[j, 0, 0]
            s01 = p01 + horizontal_cov_m2[j, 0, 1]
            s11 = p11 + horizontal_cov_m2[j, 1, 1]
            det = s00 * s11 - s01 * s01
            cost_out[i, j] = (y0 * y0 * s11 - y0 * y1 * (s01 + s01) + y1 * y1 * s00) / det


@kernel(
    "int64(float64[:, :], float64[:, :, :], float64[:], float64[:], int64[:], int64[:], "
    "float64[:], float64[:], float64[:], float64[:], float64[:, :], float64[:], float64[:, :], "
    "float64, float64, float64, float64, float64, float64, "
    "float64[:, :], float64[:, :, :], float64[:], float64[:], boolean[:], float64[::1])"
)
def _pairs_predict_kernel(
    X: F64,
    P: F64,
    time_s: F64,
    radius_m: F64,
    ti: NDArray[np.int64],
    mj: NDArray[np.int64],
    m_time_s: F64,
    m_radius_m: F64,
    down_min_m: F64,
    down_max_m: F64,
    normal_ned: F64,
    inplane_var_m2: F64,
    pair_f: F64,
    sphere_min_span_fraction: float,
    q: float,
    height_window_s: float,
    band_fit_fraction: float,
    tall_margin_m: float,
    tall_speed_allowance_m_s: float,
    Xp: F64,
    Pp: F64,
    r_big_m: F64,
    cut_m: F64,
    sphere: NDArray[np.bool_],
    w: F64,
) -> int:
    """For each matched pair (track ti[n], measurement mj[n]): the track predicted to the
    measurement's time (Xp, Pp), the sphere's radius r_big = max(track's, segment's), the cut
    radius sqrt(max(R^2 - h^2, r^2)) (:func:`cut_radius`), and whether the sphere-cut height
    model applies (see TrackerConfig and :meth:`Tracker._update_pairs`). ``pair_f`` (k, 4):
    band middle, band variance, band span (m), the track's birth time. ``w``: work room, 43 k
    floats or more (the caller's: an allocation costs as much as a pair's arithmetic). Returns
    the number of sphere-like pairs."""
    k = ti.shape[0]
    # (the tracks' rows read in place by the prediction: no copy of them)
    dt = w[42 * k : 43 * k]
    for n in range(k):
        dt[n] = m_time_s[mj[n]] - time_s[ti[n]]
    _predict_kernel(X, P, ti, dt, q, Xp, Pp)
    smf = sphere_min_span_fraction
    n_sphere = 0
    for n in range(k):
        i, j = ti[n], mj[n]
        r_m = m_radius_m[j]
        rb = np.maximum(radius_m[i], r_m)
        h = 0.5 * (down_min_m[j] + down_max_m[j]) - X[i, 2]
        r_big_m[n] = rb
        cut_m[n] = np.sqrt(np.maximum(rb * rb - h * h, r_m * r_m))
        span = pair_f[n, 2]
        age = m_time_s[j] - pair_f[n, 3]
        vz = abs(Xp[n, 5])
        allowance = tall_margin_m + height_window_s * np.minimum(vz, tall_speed_allowance_m_s)
        whole = (
            span >= 2.0 * (1.0 - band_fit_fraction) * rb
            and span <= 2.0 * (1.0 + 0.5 * band_fit_fraction) * rb
            and vz * height_window_s <= 0.5 * rb
        )
        sphere[n] = (
            age >= height_window_s
            and span >= smf * rb
            and span <= 2.0 * rb + allowance
            and not whole
            and abs(normal_ned[j, 2]) >= 0.5
            and np.isfinite(inplane_var_m2[j])
        )
        n_sphere += sphere[n]
    return n_sphere


@kernel(
    "void(float64[:, :], float64[:, :, :], float64[:], float64[:], boolean[:], float64[:, :], "
    "int64[:], int64[:], float64[:, :], float64[:, :], float64[:, :, :], float64[:], "
    "float64[:, :], float64[:], boolean[:], float64[:, :], float64[:, :], int64[:], "
    "float64, float64[:, :], float64[:, :, :], float64[::1], int64[:], boolean[:])"
)
def _pairs_update_kernel(
    Xp: F64,
    Pp: F64,
    cut_m: F64,
    r_big_m: F64,
    sphere: NDArray[np.bool_],
    pts_uv_m: F64,
    uv_offsets: NDArray[np.int64],
    mj: NDArray[np.int64],
    near_ne_m: F64,
    los_ne: F64,
    horizontal_cov_m2: F64,
    near_down_m: F64,
    normal_ned: F64,
    inplane_var_m2: F64,
    occluded: NDArray[np.bool_],
    pair_f: F64,
    pts_ne_m: F64,
    ne_offsets: NDArray[np.int64],
    sphere_gate_chi2: float,
    Xn: F64,
    Pn: F64,
    fw: F64,
    iw: NDArray[np.int64],
    bw: NDArray[np.bool_],
) -> None:
    """The Kalman update (H = [I3 0]) of each predicted pair (Xp, Pp) with its centre z (NED m)
    and covariance R, into Xn, Pn. z: the cross-section's (north, east), near + cut los refined
    by the circle fit (_fit_circles_kernel, measurement j's returns pts_ne_m[ne_offsets[j]:
    ne_offsets[j + 1]], 3 or more and not partly hidden), with the band's middle as down
    (variance from ``pair_f``); for sphere-like pairs the cut's 3D centre instead
    (_sphere_cut_kernel, or _unknown_height_kernel without a radius that fits either side),
    plus the fitted radius's variance along the line of sight; the cut's own radius and its
    variance fitted to its arc (segmentation.fit_arcs of measurement j's returns in its plane,
    pts_uv_m[uv_offsets[j]:uv_offsets[j + 1]]: each fit reads only its own returns). K = Pp H^T
    S^-1, x += K (z - H x), P -= K H Pp, made symmetric (K S K^T = K H Pp as K S = Pp H^T).
    ``fw``, ``iw``, ``bw``: work room of the caller's, at least 15 k + 48 floats, 2 k + 1 ints
    and k + 1 bools."""
    k = Xp.shape[0]
    # The work arrays carved out of the caller's float, int and bool arrays (an allocation
    # costs as much as a pair's arithmetic): per pair arc_r_m, arc_var_m2, cut (k), z (k, 3),
    # R (k, 3, 3), then cut_centre, normal, los3, y (3), S, Si (3, 3), K (6, 3).
    # The arcs of the sphere-like pairs (the only ones read), one segment per fit
    arc_r_m = fw[0:k]
    arc_var_m2 = fw[k : 2 * k]
    arc_r_m[:] = np.nan
    arc_var_m2[:] = np.nan
    first = iw[2 * k : 2 * k + 1]
    first[0] = 0
    one = bw[k : k + 1]
    one[0] = True
    for n in range(k):
        if sphere[n]:
            a, e = uv_offsets[mj[n]], uv_offsets[mj[n] + 1]
            _fit_arcs_kernel(
                pts_uv_m[a:e, 0], pts_uv_m[a:e, 1], first, one, ARC_MIN_POINTS, ARC_SIGMA_M,
                arc_r_m[n : n + 1], arc_var_m2[n : n + 1],
            )  # fmt: skip
    cut = fw[2 * k : 3 * k]
    z = fw[3 * k : 6 * k].reshape((k, 3))
    R = fw[6 * k : 15 * k].reshape((k, 3, 3))
    R[:] = 0.0
    arc_ok = bw[0:k]
    arc_ok[:] = False
    for n in range(k):
        j = mj[n]
        c = cut_m[n]
        # The cut's own radius, fitted to its arc, where there is one (partly hidden: none):
        # the cut's centre is that far behind its nearest return.
        if sphere[n] and np.isfinite(arc_var_m2[n]) and not occluded[j]:
            arc_ok[n] = True
            c = np.minimum(arc_r_m[n], r_big_m[n])
        cut[n] = c
        z[n, 0] = near_ne_m[j, 0] + c * los_ne[j, 0]
        z[n, 1] = near_ne_m[j, 1] + c * los_ne[j, 1]
        z[n, 2] = pair_f[n, 0]
        R[n, 0, 0] = horizontal_cov_m2[j, 0, 0]
        R[n, 0, 1] = horizontal_cov_m2[j, 0, 1]
        R[n, 1, 0] = horizontal_cov_m2[j, 1, 0]
        R[n, 1, 1] = horizontal_cov_m2[j, 1, 1]
        R[n, 2, 2] = pair_f[n, 1]
    # circle fits where the measurement has 3 returns or more and is not partly hidden
    use = iw[0:k]
    of_m = iw[k : 2 * k]
    n_use = 0
    for n in range(k):
        j = mj[n]
        if ne_offsets[j + 1] - ne_offsets[j] >= 3 and not occluded[j]:
            use[n_use] = n
            of_m[n_use] = j
            n_use += 1
    _fit_circles_kernel(pts_ne_m, ne_offsets, of_m[:n_use], use[:n_use], z[:, 0:2], cut, 2)
    o = 15 * k
    cut_centre = fw[o : o + 3]
    normal = fw[o + 3 : o + 6]
    los3 = fw[o + 6 : o + 9]
    for n in range(k):
        if not sphere[n]:
            continue
        j = mj[n]
        for d in range(3):
            normal[d] = normal_ned[j, d]
        # the cut's centre: the fitted (north, east) in the scan plane through the near return
        n_d = normal[2] if abs(normal[2]) > 1e-9 else 1e-9
        cut_centre[0], cut_centre[1] = z[n, 0], z[n, 1]
        cut_centre[2] = (
            near_down_m[j]
            - (normal[0] * (z[n, 0] - near_ne_m[j, 0]) + normal[1] * (z[n, 1] - near_ne_m[j, 1]))
            / n_d
        )
        # The radius's variance adds the in-plane one (beam spacing, range noise, shape) to
        # the fit's; without a fit, infinite (h unknown).
        inplane = inplane_var_m2[j]
        ok = arc_ok[n]
        r_var = arc_var_m2[n] + inplane if ok else np.inf
        _, maha = _sphere_cut_kernel(
            cut_centre, normal, cut[n], r_var, r_big_m[n], inplane, inplane,
            Xp[n, 0:3], Pp[n, 0:3, 0:3], z[n], R[n],
        )  # fmt: skip
        # No radius, or one that fits neither side (a fragment, an arc of two interleaved
        # cuts): the plane still cuts the sphere, so its centre is within R of the cut's
        # centre (h unknown: variance R^2 / 3 along n).
        if not (ok and maha <= sphere_gate_chi2):
            _unknown_height_kernel(cut_centre, normal, r_big_m[n], inplane, z[n], R[n])
        # The fitted radius's error moves the cut's centre along the line of sight too.
        if ok:
            los3[0], los3[1] = los_ne[j, 0], los_ne[j, 1]
            los3[2] = -(normal[0] * los3[0] + normal[1] * los3[1]) / normal[2]
            norm = np.maximum(np.sqrt(los3[0] ** 2 + los3[1] ** 2 + los3[2] ** 2), 1e-9)
            for d in range(3):
                los3[d] /= norm
            v = arc_var_m2[n]
            for a in range(3):
                for b in range(3):
                    R[n, a, b] += (v * los3[a]) * los3[b]
    y = fw[o + 9 : o + 12]
    S = fw[o + 12 : o + 21].reshape((3, 3))
    Si = fw[o + 21 : o + 30].reshape((3, 3))
    K = fw[o + 30 : o + 48].reshape((6, 3))
    for n in range(k):
        for a in range(3):
            y[a] = z[n, a] - Xp[n, a]
            for b in range(3):
                S[a, b] = Pp[n, a, b] + R[n, a, b]
        _inv_sym3_kernel(S, Si)
        for a in range(6):
            for b in range(3):
                K[a, b] = Pp[n, a, 0] * Si[0, b] + Pp[n, a, 1] * Si[1, b] + Pp[n, a, 2] * Si[2, b]
            Xn[n, a] = Xp[n, a] + (K[a, 0] * y[0] + K[a, 1] * y[1] + K[a, 2] * y[2])
        for a in range(6):
            for b in range(6):
                Pn[n, a, b] = Pp[n, a, b] - (
                    K[a, 0] * Pp[n, 0, b] + K[a, 1] * Pp[n, 1, b] + K[a, 2] * Pp[n, 2, b]
                )
        for a in range(6):
            for b in range(a + 1, 6):
                m = 0.5 * (Pn[n, a, b] + Pn[n, b, a])
                Pn[n, a, b] = Pn[n, b, a] = m


@kernel(
    "void(float64[:, :], float64[:, :, :], float64[:], float64[:], int64[:], int64[:], "
    "float64[:], float64[:], float64[:], float64[:], float64[:, :], float64[:], float64[:, :], "
    "float64[:, :], float64[:, :], float64[:, :, :], float64[:], boolean[:], float64[:, :], "
    "int64[:], float64[:, :], int64[:], "
    "float64, float64, float64, float64, float64, float64, float64, "
    "float64[::1], int64[:], boolean[:])"
)
def _pairs_kernel(
    X: F64,
    P: F64,
    time_s: F64,
    radius_m: F64,
    ti: NDArray[np.int64],
    mj: NDArray[np.int64],
    m_time_s: F64,
    m_radius_m: F64,
    down_min_m: F64,
    down_max_m: F64,
    normal_ned: F64,
    inplane_var_m2: F64,
    pair_f: F64,
    near_ne_m: F64,
    los_ne: F64,
    horizontal_cov_m2: F64,
    near_down_m: F64,
    occluded: NDArray[np.bool_],
    pts_ne_m: F64,
    ne_offsets: NDArray[np.int64],
    pts_uv_m: F64,
    uv_offsets: NDArray[np.int64],
    sphere_min_span_fraction: float,
    q: float,
    height_window_s: float,
    band_fit_fraction: float,
    tall_margin_m: float,
    tall_speed_allowance_m_s: float,
    sphere_gate_chi2: float,
    fw: F64,
    iw: NDArray[np.int64],
    bw: NDArray[np.bool_],
) -> None:
    """The matched pairs (track ti[n], measurement mj[n]) predicted (_pairs_predict_kernel)
    and updated (_pairs_update_kernel), the results written into the tracks' rows X[ti[n]]
    (K, 6) and P[ti[n]] (K, 6, 6) once every pair is done (the prediction reads the rows
    before). One call per scan instead of two, their intermediate arrays and the scatter.
    ``fw``, ``iw``, ``bw``: work room of the caller's (kernels allocate nothing a scan), at
    least _pairs_work(k)'s sizes: 144 k + 48 floats, 2 k + 1 ints, 2 k + 1 bools."""
    k = ti.shape[0]
    w = fw  # (the float work arrays: 86 k here, 43 k the prediction's, 15 k + 48 the update's)
    Xp, Pp = w[0 : 6 * k].reshape((k, 6)), w[6 * k : 42 * k].reshape((k, 6, 6))
    r_big, cut, sphere = w[42 * k : 43 * k], w[43 * k : 44 * k], bw[0:k]
    _pairs_predict_kernel(
        X, P, time_s, radius_m, ti, mj, m_time_s, m_radius_m, down_min_m, down_max_m,
        normal_ned, inplane_var_m2, pair_f, sphere_min_span_fraction, q, height_window_s,
        band_fit_fraction, tall_margin_m, tall_speed_allowance_m_s, Xp, Pp, r_big, cut, sphere,
        w[86 * k : 129 * k],
    )  # fmt: skip
    Xn, Pn = w[44 * k : 50 * k].reshape((k, 6)), w[50 * k : 86 * k].reshape((k, 6, 6))
    _pairs_update_kernel(
        Xp, Pp, cut, r_big, sphere, pts_uv_m, uv_offsets, mj, near_ne_m, los_ne,
        horizontal_cov_m2, near_down_m, normal_ned, inplane_var_m2, occluded, pair_f, pts_ne_m,
        ne_offsets, sphere_gate_chi2, Xn, Pn, w[129 * k :], iw, bw[k:],
    )  # fmt: skip
    # (element by element: a row view a pair costs a reference count each way)
    for n in range(k):
        i = ti[n]
        for a in range(6):
            X[i, a] = Xn[n, a]
            for b in range(6):
                P[i, a, b] = Pn[n, a, b]


def _pairs_work(k: int) -> tuple[F64, NDArray[np.int64], NDArray[np.bool_]]:
    """_pairs_kernel's work arrays for k pairs (float, int, bool)."""
    return (
        np.empty(144 * k + 48),
        np.empty(2 * k + 1, dtype=np.int64),
        np.empty(2 * k + 1, np.bool_),
    )


_NO_MEASUREMENTS = MeasurementArrays.of(())
_NO_MEASUREMENT_ROWS = measurement_rows(())
# Pairs (i, i) up to this many, and their index array
_DIAG_N = 64
_DIAG_PAIRS = [(i, i) for i in range(_DIAG_N)]
_DIAG_IDX = np.arange(_DIAG_N, dtype=np.int64)


def _pair_indices(pairs: list[tuple[int, int]]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """The pairs' track and measurement indices as two arrays (k,)."""
    k = len(pairs)
    if k <= _DIAG_N and pairs == _DIAG_PAIRS[:k]:  # track i with measurement i: usual
        return _DIAG_IDX[:k], _DIAG_IDX[:k]
    # (fromiter over the flattened pairs: half the cost of np.array of tuples)
    ij = np.fromiter(itertools.chain.from_iterable(pairs), np.int64, 2 * k).reshape(k, 2)
    return ij[:, 0], ij[:, 1]


# The configuration's numbers as the kernels read them (Tracker._cfg_f, ._cfg_i)
_C_Q, _C_HEIGHT_WINDOW, _C_BAND_FIT, _C_TALL_MARGIN, _C_TALL_SPEED = 0, 1, 2, 3, 4
_C_SPHERE_SPAN, _C_SPHERE_GATE, _C_RADIUS_WINDOW, _C_MAX_RANGE, _C_SPAWN_SEP = 5, 6, 7, 8, 9
_C_CONFIRM_SPAN, _C_DELETE, _C_TENTATIVE_DELETE, _C_HEIGHT_GATE, _C_GATE = 10, 11, 12, 13, 14
_C_INIT_VEL_VAR = 15  # init_velocity_sigma_m_s ** 2 (as Python squares it)
_C_OUT_OF_VIEW_KEEP = 16
_C_HITS, _C_WINDOW, _C_OUT_OF_VIEW_MISSES = 0, 1, 2
_C_NF, _C_NI = 17, 3  # (how many of each)
# _scan_kernel's float work ``fb`` starts with the configuration's floats, then the horizon;
# its int work row ib[4] with the configuration's ints (one array argument fewer each: an
# argument costs a compiled call ~0.1 us)
_FB_HORIZON = _C_NF
_FB_WORK = _C_NF + 1


def _config_arrays(cfg: TrackerConfig) -> tuple[F64, NDArray[np.int64]]:
    f = np.array(
        [
            cfg.accel_noise_m2_s3, cfg.height_window_s, cfg.band_fit_fraction, cfg.tall_margin_m,
            cfg.tall_speed_allowance_m_s, cfg.sphere_min_span_fraction, cfg.sphere_gate_chi2,
            cfg.radius_window_s, cfg.max_range_m, cfg.spawn_separation_m,
            cfg.confirm_min_span_s, cfg.delete_after_s, cfg.tentative_delete_after_s,
            cfg.height_gate_m, cfg.gate_chi2, cfg.init_velocity_sigma_m_s**2,
            cfg.out_of_view_keep_s,
        ],
        dtype=np.float64,
    )  # fmt: skip
    return f, np.array(
        [cfg.confirm_hits, cfg.confirm_window, cfg.out_of_view_max_misses], dtype=np.int64
    )


@kernel("int64(int64, int64)")
def misses_since_hit(bits: int, n_opp: int) -> int:
    """The missed opportunities since the last hit: the zero bits below the lowest set one of
    a track's opportunity ring (``bits``, newest in bit 0, ``n_opp`` of them held)."""
    n = 0
    while n < n_opp and (bits >> n) & 1 == 0:
        n += 1
    return n


@kernel("boolean(float64, float64, int64, int64, int64)")
def out_of_view_kept(age_s: float, keep_s: float, bits: int, n_opp: int, max_misses: int) -> bool:
    """A confirmed track unseen for ``age_s`` is still presented and kept as out of view:
    within ``keep_s`` of its last update and missed at most ``max_misses`` times since (it left
    the field of view rather than being looked at and not found)."""
    return age_s <= keep_s and misses_since_hit(bits, n_opp) <= max_misses


@kernel("float64(float64, int64, int64, float64, float64, int64)")
def _confirmed_delay(
    age_s: float, bits: int, n_opp: int, delete_s: float, keep_s: float, max_misses: int
) -> float:
    """How long a confirmed track may go unseen (since its last update) and be kept:
    ``delete_s`` (delete_after_s), or ``keep_s`` (out_of_view_keep_s) while it is out of view
    (out_of_view_kept, with ``max_misses``). (Scalars only: an array argument costs a compiled
    call two atomic reference counts, and this is called per track.)"""
    delay = delete_s
    if keep_s > delay and out_of_view_kept(age_s, keep_s, bits, n_opp, max_misses):
        delay = keep_s
    return delay


@kernel(
    "int64(float64[:, :], int64[:, :], int64, int64, float64, float64[:], int64[:], boolean[:], "
    "float64[:])"
)
def _confirm_prune_kernel(
    F: F64,
    IC: NDArray[np.int64],
    first: int,
    n: int,
    now_s: float,
    cf: F64,
    ci: NDArray[np.int64],
    keep: NDArray[np.bool_],
    horizon: F64,
) -> int:
    """M-of-N confirmation and deletion of the tracks first..n-1 at ``now_s``: keep[i] (the
    number kept returned). A confirmed track is kept while updated within delete_after_s, or
    out of view within out_of_view_keep_s (out_of_view_kept: the misses since its last update
    change only in a scan, so the horizon below holds between scans); a
    tentative one is confirmed (F[i, _TENT] = 0, F[i, _CONF] = now_s) when the last
    confirm_window opportunities hold confirm_hits hits and its updates span
    confirm_min_span_s, deleted when they hold more misses than the window allows, else kept
    while updated within tentative_delete_after_s. ``horizon[0]`` is lowered to a time up to
    which each kept track still passes its time test (updated within _confirmed_delay, or
    tentative_delete_after_s for a tentative one; last update + delay, to the last bit): up to
    then, this test at a later time keeps and confirms no other tracks while nothing else
    changes (Tracker.prune)."""
    hits_needed, window = ci[_C_HITS], ci[_C_WINDOW]
    # (_confirmed_delay's configuration, read once)
    delete_s, keep_s, max_misses = cf[_C_DELETE], cf[_C_OUT_OF_VIEW_KEEP], ci[_C_OUT_OF_VIEW_MISSES]
    tentative_s, span_s = cf[_C_TENTATIVE_DELETE], cf[_C_CONFIRM_SPAN]
    kept = 0
    for i in range(first, n):
        last = F[i, _LAST]
        if F[i, _TENT] == 0.0:
            delay = _confirmed_delay(
                now_s - last, IC[i, _OPP], IC[i, _NOPP], delete_s, keep_s, max_misses
            )
            keep[i] = now_s - last <= delay
        else:
            delay = tentative_s
            w = min(IC[i, _NOPP], window)
            bits = IC[i, _OPP]
            hits = 0
            for b in range(w):
                hits += (bits >> b) & 1
            span = last - F[i, _BORN]
            if hits >= hits_needed and span >= span_s:
                F[i, _TENT] = 0.0
                F[i, _CONF] = now_s
                keep[i] = True
                delay = _confirmed_delay(
                    now_s - last, IC[i, _OPP], IC[i, _NOPP], delete_s, keep_s, max_misses
                )
            elif w - hits > window - hits_needed:
                keep[i] = False
            else:
                keep[i] = now_s - last <= tentative_s
        if keep[i]:
            kept += 1
            # A time t (the rounded last + delay, stepped down while it fails) at which
            # t - last <= delay holds as the test computes it: the rounded subtraction is
            # monotonic, so every earlier time passes too. None found (NaN, infinities): NaN.
            until = last + delay
            for _ in range(4):
                if until - last <= delay:
                    break
                until = np.nextafter(until, -np.inf)
            if not until - last <= delay:
                until = np.nan
            if not until >= horizon[0]:  # (a NaN lowers it to NaN: no later test skipped)
                horizon[0] = until
    return kept


@kernel(
    "void(float64[:, :], float64[:, :, :], int64[:, :], float64[:, :, :, :], float64[:, :, :], "
    "int64, int64[:], int64, float64[:], float64[:, :], float64[:], float64[:, :, :], "
    "float64[:], float64[:], float64[:], int64[:])"
)
def _spawn_rows_kernel(
    XF: F64,
    P: F64,
    IX: NDArray[np.int64],
    B: F64,
    RR: F64,
    n: int,
    spawn: NDArray[np.int64],
    next_id: int,
    m_time_s: F64,
    m_center_ned_m: F64,
    m_radius_m: F64,
    horizontal_cov_m2: F64,
    down_min_m: F64,
    down_max_m: F64,
    cf: F64,
    ci: NDArray[np.int64],
) -> None:
    """A tentative track at each measurement j = spawn[s]: row n + s (zeroed first; the arrays
    have room), id next_id + s, born, seen and updated at the measurement's time, x its centre
    (NED m) and P its horizontal covariance with init_velocity_sigma_m_s^2 on the velocities;
    its radius window and height band started with the measurement, the band's middle and
    variance as its down and down variance; then M-of-N confirmed at that time (a track
    confirmed by its first hit: confirm_hits 1, confirm_min_span_s 0). In order, as the
    Python spawn it replaces did it."""
    X, F = XF[:, 0:6], XF[:, 6:]  # (_Rows' views)
    IC, BI, RI = IX[:, 0:_NI], IX[:, _NI : _NI + 4], IX[:, _NI + 4 :]
    v2 = cf[_C_INIT_VEL_VAR]
    iw = np.empty(2, dtype=np.int64)  # (the row and the measurement, for _bands_kernel)
    band = np.empty((1, 6))
    until = np.empty(1)
    one = np.empty(n + spawn.shape[0], dtype=np.bool_)
    for s in range(spawn.shape[0]):
        r, j = n + s, spawn[s]
        XF[r] = 0.0
        P[r] = 0.0
        IX[r] = 0
        B[r] = 0.0
        RR[r] = 0.0
        t_s = m_time_s[j]
        for a in range(3):
            X[r, a] = m_center_ned_m[j, a]
        for a in range(2):
            for b in range(2):
                P[r, a, b] = horizontal_cov_m2[j, a, b]
        for a in range(3):
            for b in range(3):
                P[r, 3 + a, 3 + b] = v2 * (1.0 if a == b else 0.0)  # (v2 times the identity)
        F[r, _T] = F[r, _BORN] = F[r, _LAST] = t_s
        F[r, _TENT] = 1.0
        F[r, _CONF] = np.nan
        IC[r, _ID] = next_id + s
        IC[r, _UPD] = IC[r, _OPP] = IC[r, _NOPP] = 1
        _radius_kernel(RR, RI, F, r, True, t_s, m_radius_m[j], t_s - cf[_C_RADIUS_WINDOW])
        iw[0], iw[1] = r, j
        _bands_kernel(
            B, BI, iw[0:1], iw[1:2], m_time_s, down_min_m, down_max_m, F[:, _BORN],
            cf[_C_HEIGHT_WINDOW], 2.0, 0, band,
        )  # fmt: skip
        X[r, 2] = band[0, 0]
        P[r, 2, 2] = band[0, 1]
        F[r, _LO] = band[0, 4]
        F[r, _HI] = band[0, 5]
        until[0] = np.inf
        _confirm_prune_kernel(F, IC, r, r + 1, t_s, cf, ci, one, until)


# _scan_kernel's answers instead of a spawn count: what the caller must do before calling again
_NEED_BAND_ROOM = -1  # a pair's height deque is full: grow the bands
_NEED_RADII_ROOM = -2  # a pair's radius ring is full: grow the rings


@kernel(
    "UniTuple(int64, 3)(float64[:, :], float64[:, :, :], int64[:, :], float64[:, :, :, :], "
    "float64[:, :, :], int64, int64, int64[:, :], "
    "float64[:, :], boolean[:], float64[:, :, :], int64[:], int64[:], "
    "float64[::1], float64, float64[:, :], float64, float64, boolean[:], int64)"
)
def _scan_kernel(
    XF: F64,
    P: F64,
    IX: NDArray[np.int64],
    B: F64,
    RR: F64,
    n: int,
    k: int,
    ib: NDArray[np.int64],
    seg: F64,
    occluded: NDArray[np.bool_],
    per_return: F64,
    ne_offsets: NDArray[np.int64],
    uv_offsets: NDArray[np.int64],
    fb: F64,
    t_mid_s: float,
    mid_rows: F64,
    angle_min_rad: float,
    angle_max_rad: float,
    keep: NDArray[np.bool_],
    next_id: int,
) -> tuple[int, int, int]:
    """One scan's update of the first n tracks (the stacked rows, _Rows), in Tracker.process'
    order. The pairs: with k < 0, the tracks' predicted centres at t_mid_s into ``pred_pos``
    and the gated costs into ``cost`` (_gated_costs_kernel), then the assignment's pairs
    (track ti_buf[u], measurement mj_buf[u]; assignment._assign_kernel); with k >= 0 (a call
    again after a _NEED_* answer), the k pairs already in ti_buf, mj_buf and pred_pos as the
    first call left it. Then each pair's height band (_bands_kernel), prediction and update
    (_pairs_kernel); the matched tracks' time, last update, update count, opportunity (seen)
    and radius window (not partly hidden); every track's radius window expired to t_mid_s -
    radius_window_s; the unmatched tracks the scan should have seen (a missed opportunity) and
    the measurements to spawn tracks at (_bookkeeping_kernel, into ``spawn``); then
    confirmation and deletion at t_mid_s (_confirm_prune_kernel, into ``keep`` and
    ``horizon``); then the spawns (_spawn_rows_kernel: rows n .. n + spawns - 1, ids from
    ``next_id``; the caller made room for M more rows and keep entries), confirmed and
    deleted at t_mid_s in turn (into ``keep[n:]`` and ``horizon``).
    ``pairs_out[2 u], pairs_out[2 u + 1]``: pair u's track id and measurement (interleaved:
    the caller's list of pairs is made from one array). Returns (the number of spawns, the
    number of tracks kept, the number of pairs k), or (_NEED_BAND_ROOM, 0, k) when a pair's
    height deque and (_NEED_RADII_ROOM, 0, k) when its radius ring is full, before any track
    is changed (grow, call again with k): the _NEED_* codes. The rows come as _Rows' base
    arrays (XF, P, IX, B, RR), the work arrays packed (each argument of a compiled call costs
    about as much as a small kernel's arithmetic, an allocation more): ``ib`` (5, 2 W + 1)
    int rows ti_buf, mj_buf, pairs_out, spawn, then the configuration's ints (ci) and work
    room; ``fb`` the float work, flat: the configuration's floats (cf), ``horizon`` (one),
    pred_pos (n, 3), cost (n, m), then the measurements' horizontal covariances, the radii and bands
    below and _pairs_kernel's work (their sizes from n and m only, so a call again finds
    pred_pos where the first left it; Tracker._new_buffers' room); ``keep`` the first n + m
    entries, then the bool work. The M measurements come as their
    segmentation.MeasurementRows (seg, occluded, per_return, ne_offsets, uv_offsets: five
    arguments, not MeasurementArrays' sixteen views), read here as those fields; the scan's
    middle as ``mid_rows`` (4, 3): R_ned_from_scanner_mid, then origin_mid_ned_m (_mid_rows)."""
    m = seg.shape[0]
    R_ned_from_scanner_mid, origin_mid_ned_m = mid_rows[0:3], mid_rows[3]
    # (MeasurementArrays' fields: segmentation._arrays_of_rows' columns of the rows)
    m_time_s, m_center_ned_m, m_radius_m = seg[:, 22], seg[:, 0:3], seg[:, 23]
    near_ne_m, los_ne, near_down_m = seg[:, 12:14], seg[:, 9:11], seg[:, 14]
    down_min_m, down_max_m = seg[:, 26], seg[:, 27]
    normal_ned, inplane_var_m2 = seg[:, 15:18], seg[:, 28]
    points_ne_m, points_uv_m = per_return[0], per_return[1]
    cf, horizon = fb[0:_C_NF], fb[_FB_HORIZON : _FB_HORIZON + 1]
    ci, iw = ib[4, 0:_C_NI], ib[4, _C_NI:]
    horizon[0] = np.inf  # (lowered by the confirmation below)
    # The float work carved from fb (an allocation in a kernel costs ~0.1 us): the offsets
    # from n and m alone (the same in a call again after a _NEED_* answer).
    o = _FB_WORK + 3 * n
    pred_pos, cost = fb[_FB_WORK:o].reshape((n, 3)), fb[o : o + n * m].reshape((n, m))
    o += n * m
    # (a copy: numba reshapes only contiguous arrays; the same values)
    horizontal_cov_m2 = fb[o : o + 4 * m].reshape((m, 2, 2))
    o += 4 * m
    for j in range(m):
        horizontal_cov_m2[j, 0, 0] = seg[j, 18]
        horizontal_cov_m2[j, 0, 1] = seg[j, 19]
        horizontal_cov_m2[j, 1, 0] = seg[j, 20]
        horizontal_cov_m2[j, 1, 1] = seg[j, 21]
    ti_buf, mj_buf, pairs_out, spawn = ib[0], ib[1], ib[2], ib[3]
    X, F = XF[:, 0:6], XF[:, 6:]  # (_Rows' views)
    IC, BI, RI = IX[:, 0:_NI], IX[:, _NI : _NI + 4], IX[:, _NI + 4 :]
    if k < 0:
        _gated_costs_kernel(
            X[:n], P[:n], F[:n, _T], F[:n, _RAD], F[:n, _LO], F[:n, _HI], t_mid_s, cf[_C_Q],
            cf[_C_HEIGHT_GATE], near_ne_m, los_ne, m_radius_m, horizontal_cov_m2, down_min_m,
            down_max_m, pred_pos, cost,
        )  # fmt: skip
        k = 0
        if n > 0 and m > 0:
            k = _assign_kernel(cost, cf[_C_GATE], ti_buf, mj_buf)
    ti, mj = ti_buf[:k], mj_buf[:k]
    for u in range(k):
        t = ti[u]
        if BI[t, 1] - BI[t, 0] >= B.shape[2] or BI[t, 3] - BI[t, 2] >= B.shape[2]:
            return _NEED_BAND_ROOM, 0, k
        if not occluded[mj[u]] and RI[t, 1] - RI[t, 0] >= RR.shape[1]:
            return _NEED_RADII_ROOM, 0, k
    # the radii and statuses the scan's tests use are the ones before this scan's updates
    # (from fb: radius_seen, radius_now (n), the pairs' bands (k, 6), _pairs_kernel's work)
    radius_seen, radius_now = fb[o : o + n], fb[o + n : o + 2 * n]
    o += 2 * n
    radius_seen[:] = F[:n, _RAD]
    if k > 0:
        bands = fb[o : o + 6 * k].reshape((k, 6))
        _bands_kernel(
            B, BI, ti, mj, m_time_s, down_min_m, down_max_m, F[:, _BORN],
            cf[_C_HEIGHT_WINDOW], 2.0, 0, bands,
        )  # fmt: skip
        for u in range(k):
            F[ti[u], _LO] = bands[u, 4]
            F[ti[u], _HI] = bands[u, 5]
        _pairs_kernel(
            X, P, F[:, _T], F[:, _RAD], ti, mj, m_time_s, m_radius_m, down_min_m, down_max_m,
            normal_ned, inplane_var_m2, bands[:, 0:4], near_ne_m, los_ne, horizontal_cov_m2,
            near_down_m, occluded, points_ne_m, ne_offsets, points_uv_m, uv_offsets,
            cf[_C_SPHERE_SPAN], cf[_C_Q], cf[_C_HEIGHT_WINDOW], cf[_C_BAND_FIT],
            cf[_C_TALL_MARGIN], cf[_C_TALL_SPEED], cf[_C_SPHERE_GATE],
            fb[o + 6 * k : o + 150 * k + 48], iw, keep[2 * n + m :],
        )  # fmt: skip
    window = cf[_C_RADIUS_WINDOW]
    for u in range(k):
        i, j = ti[u], mj[u]
        t_j = m_time_s[j]
        F[i, _T] = t_j
        if t_j > F[i, _LAST]:  # (Python's max(last, t_j))
            F[i, _LAST] = t_j
        IC[i, _UPD] += 1
        IC[i, _OPP] = ((IC[i, _OPP] << 1) | 1) & _OPP_MASK
        IC[i, _NOPP] = min(IC[i, _NOPP] + 1, _OPP_MAX)
        if not occluded[j]:
            _radius_kernel(RR, RI, F, i, True, t_j, m_radius_m[j], t_j - window)
        pairs_out[2 * u] = IC[i, _ID]
        pairs_out[2 * u + 1] = j
    cutoff = t_mid_s - window
    for i in range(n):
        # (_radius_kernel's expiry, called only when its loop drops an entry: else it changes
        # nothing and returns F[i, _RAD]; most tracks, and a call costs its arguments'
        # reference counts)
        s0 = RI[i, 0]
        if RI[i, 1] - s0 > 1 and RR[i, s0, 0] < cutoff:
            radius_now[i] = _radius_kernel(RR, RI, F, i, False, 0.0, 0.0, cutoff)
        else:
            radius_now[i] = F[i, _RAD]
    visible = keep[n + m : 2 * n + m]  # (keep's first n + m entries are written below)
    n_spawn = _bookkeeping_kernel(
        X[:n], pred_pos[:n], F[:n, _TENT], ti, mj, radius_seen, radius_now, R_ned_from_scanner_mid,
        origin_mid_ned_m, angle_min_rad, angle_max_rad, cf[_C_MAX_RANGE], m_center_ned_m,
        m_radius_m, cf[_C_SPAWN_SEP], 2.0, visible, spawn,
    )  # fmt: skip
    for i in range(n):
        if visible[i]:  # (unmatched ones only): a missed opportunity
            IC[i, _OPP] = (IC[i, _OPP] << 1) & _OPP_MASK
            IC[i, _NOPP] = min(IC[i, _NOPP] + 1, _OPP_MAX)
    n_keep = _confirm_prune_kernel(F, IC, 0, n, t_mid_s, cf, ci, keep, horizon)
    if n_spawn > 0:
        _spawn_rows_kernel(
            XF, P, IX, B, RR, n, spawn[:n_spawn], next_id, m_time_s, m_center_ned_m,
            m_radius_m, horizontal_cov_m2, down_min_m, down_max_m, cf, ci,
        )  # fmt: skip
        n_keep += _confirm_prune_kernel(F, IC, n, n + n_spawn, t_mid_s, cf, ci, keep, horizon)
    return int(n_spawn), int(n_keep), k


class Tracker:
    """All tracks; feed it one scan's measurements at a time, in time order.

    The tracks' state is stacked (_Rows: row i is ``tracks[i]``) and one scan is one kernel
    call (_scan_kernel, the assignment's solver included) plus Python for the rare events
    (spawns, deletions, a full ring grown). ``tracks`` is a list of views of the rows; a list
    changed by its users (tracks put in, taken out, reordered) is taken into the rows again
    before the tracker next reads them."""

    def __init__(self, config: TrackerConfig | None = None) -> None:
        self.config = config or TrackerConfig()
        self._tracks = _TrackList()
        self._rows = _Rows(_ROWS_CAPACITY, _BAND_CAPACITY, _RADII_CAPACITY)
        self._next_id = 1
        self.deleted = 0
        self._cfg_f, self._cfg_i = _config_arrays(self.config)
        # prune's configuration while the scans have stopped (blind): no track is out of view
        # then, only unseen (out_of_view_keep_s off)
        self._cfg_f_blind = self._cfg_f.copy()
        self._cfg_f_blind[_C_OUT_OF_VIEW_KEEP] = 0.0
        self._last_scan_s = -math.inf  # the newest scan's middle
        # stacked_state's views, for the rows' version they were made of
        self._views: tuple[_Rows, int, F64, F64] | None = None
        self._buf = self._new_buffers(_ROWS_CAPACITY, 32)
        self._buf_t, self._buf_m = _ROWS_CAPACITY, 32  # (the buffers' capacity)
        # _confirm_prune_kernel's horizon, and when prune may skip its call (_tested)
        self._horizon = np.full(1, math.inf)
        self._prune_skip: tuple[_Rows | None, int, float, bool] = (None, 0, -math.inf, False)

    def _new_buffers(self, tracks: int, measurements: int) -> _Buffers:
        """process' work arrays (_Buffers), for up to that many tracks and measurements, the
        configuration's numbers in them (_scan_kernel's layout)."""
        t, m = tracks, measurements
        ib = np.empty((5, 2 * max(t, m) + 1 + _C_NI), dtype=np.int64)
        ib[4, 0:_C_NI] = self._cfg_i
        # _scan_kernel's float work for up to t tracks (n + m <= t) and m measurements (its
        # docstring's layout: 3 n + n m + 4 m + 2 n + 6 k + 144 k + 48, k <= m), its keep and
        # bool work (n + m, n, 2 k + 1)
        fb = np.empty(_FB_WORK + t * (3 + m) + 4 * m + 2 * t + 150 * m + 48)
        fb[0:_C_NF] = self._cfg_f
        keep = np.empty(2 * t + 2 * m + 1, dtype=np.bool_)
        # (ib's pairs row as a view of its own: the kernel writes the pairs there and the
        # caller reads them back every scan)
        return ib, fb, keep, ib[2]

    def _grow_buffers(self, n_t: int, n_m: int) -> None:
        """Buffers for at least n_t tracks and n_m measurements (kept between scans: grown,
        never shrunk, so the common scan allocates none)."""
        t, m = max(n_t, 2 * self._buf_t), max(n_m, 2 * self._buf_m)
        self._buf = self._new_buffers(t, m)
        self._buf_t, self._buf_m = t, m

    @property
    def tracks(self) -> list[Track]:
        """The tracks, in the rows' order (a list: users may change it, see the class)."""
        return self._tracks

    @tracks.setter
    def tracks(self, tracks: Iterable[Track]) -> None:
        self._tracks = _TrackList(tracks, dirty=True)

    @property
    def _band_capacity(self) -> int:
        return int(self._rows.B.shape[2])

    def _sync(self) -> _Rows:
        """The rows, taking ``tracks`` into them first when its users changed it."""
        if self._tracks.dirty:
            self._adopt()
        return self._rows

    def _adopt(self) -> None:
        """New rows holding ``tracks``' states, in its order (from the rows each track views:
        this tracker's or its own); the tracks made views of them."""
        tracks = list(self._tracks)
        old = self._rows
        bc = max([old.B.shape[2], *(tr._s.B.shape[2] for tr in tracks)])
        rc = max([old.RR.shape[1], *(tr._s.RR.shape[1] for tr in tracks)])
        rows = _Rows(max(_ROWS_CAPACITY, len(tracks)), bc, rc)
        for n, tr in enumerate(tracks):
            s, i = tr._s, tr._i
            rows.X[n], rows.P[n], rows.F[n], rows.IC[n] = s.X[i], s.P[i], s.F[i], s.IC[i]
            rows.BI[n], rows.RI[n] = s.BI[i], s.RI[i]
            rows.B[n, :, : s.B.shape[2]] = s.B[i]  # (the live entries keep their places)
            rows.RR[n, : s.RR.shape[1]] = s.RR[i]
        rows.n = len(tracks)
        for n, tr in enumerate(tracks):
            tr._s, tr._i = rows, n
        rows.version = old.version + 1
        self._rows = rows
        self._tracks.dirty = False

    def rows(self) -> _Rows:
        """The stacked rows (read-only to callers), up to date with ``tracks``."""
        if self._tracks.dirty:  # (_sync, inline: read at every snapshot)
            self._adopt()
        return self._rows

    def stacked_state(self) -> tuple[F64, F64]:
        """Every track's x and P stacked, (T, 6) and (T, 6, 6), in ``tracks`` order: views of
        the rows, which each track's ``x`` and ``P`` also view (the same objects again while
        the rows are the same). Read-only to callers."""
        rows = self._sync()
        v = self._views
        if v is not None and v[0] is rows and v[1] == rows.version:
            return v[2], v[3]
        X, P = rows.X[: rows.n], rows.P[: rows.n]
        self._views = (rows, rows.version, X, P)
        return X, P

    def _add_to_bands(
        self,
        trs: list[Track],
        ti: NDArray[np.int64],
        mj: NDArray[np.int64],
        arr: MeasurementArrays,
        born_s: F64,
    ) -> F64:
        """Measurement mj[u] into the height band of track ti[u] (``trs[u]``; born_s by track
        index), for every pair u, in order (_bands_kernel, as _scan_kernel does): its (k, 6)
        rows (middle, variance, span, birth, low, high); the tracks' band_lo_m and
        band_hi_m set."""
        rows = self._sync()
        k = ti.shape[0]
        bands, done = np.empty((k, 6)), 0
        while True:
            done = _bands_kernel(
                rows.B, rows.BI, ti, mj, arr.time_s, arr.down_min_m, arr.down_max_m, born_s,
                self.config.height_window_s, 2.0, done, bands,
            )  # fmt: skip
            if done == k:
                break
            rows.grow_bands()  # a deque is full: room, and on
        rows.F[ti, _LO], rows.F[ti, _HI] = bands[:, 4], bands[:, 5]
        return bands

    def process(
        self,
        measurements: Sequence[Measurement],
        scan: ScanPoints,
        angle_min_rad: float = 0.0,
        angle_max_rad: float = math.pi,
    ) -> list[tuple[int, int]]:
        """Associate, update, spawn, confirm and delete; returns (track_id, measurement index).

        Reads the measurements' rows only (segment_scan's ``Measurements.rows``; a list of
        Measurement objects is stacked first: segmentation.measurement_rows)."""
        pairs = iter(self.process_flat(measurements, scan, angle_min_rad, angle_max_rad))
        return list(zip(pairs, pairs))  # noqa: B905 (zip's strict= would cost more than the rest)

    def process_flat(
        self,
        measurements: Sequence[Measurement],
        scan: ScanPoints,
        angle_min_rad: float = 0.0,
        angle_max_rad: float = math.pi,
    ) -> list[int]:
        """:meth:`process`, its pairs flat: [track_id, measurement index, track_id, ...] (the
        pipeline keeps them so; the tuples are made if someone reads them)."""
        # One kernel call a scan, the solver and the spawns included; Python grows a full ring
        # (and calls again: rare), adds the new tracks' views and compacts the rows after a
        # deletion, then notes the prune horizon.
        # (segment_scan's own result: its rows, without the isinstance test of an ABC)
        mrows = (
            measurements.rows
            if type(measurements) is Measurements
            else measurement_rows(measurements)
        )
        if self._tracks.dirty:  # (_sync, inline)
            self._adopt()
        rows = self._rows
        n_t, n_m = rows.n, mrows[0].shape[0]
        if n_t == 0 and n_m == 0:  # nothing to associate, update, spawn or delete (sky)
            return []
        if n_m == 0:  # (empty rows of our own: a shared empty stack may be read-only)
            mrows = _NO_MEASUREMENT_ROWS
        # Room for a spawn at every measurement (rows and keep), so spawns are in the call
        if n_t + n_m > rows.XF.shape[0]:
            rows.reserve(n_t + n_m)
        if n_t + n_m > self._buf_t or n_m > self._buf_m:
            self._grow_buffers(n_t + n_m, n_m)
        ib, fb, keep, pairs_row = self._buf
        t_mid = scan.scan_mid_s
        self._last_scan_s = t_mid
        # (scan_to_points' own block, else the two stacked)
        mid = (
            scan.mid_rows
            if type(scan) is _ColumnScanPoints
            else np.vstack((scan.R_ned_from_scanner_mid, scan.origin_mid_ned_m)).astype(np.float64)
        )
        k = -1  # (the kernel gates and pairs)
        while True:
            # (the measurements' rows by position, MeasurementRows' order; mypy types a tuple's
            # * as the join of its items; the angles as given: the kernel's float64 takes ints
            # and numpy floats too)
            n_spawn, n_keep, k = _scan_kernel(
                *rows.arrays, n_t, k, ib, *mrows, fb, t_mid,  # type: ignore[arg-type]
                mid, angle_min_rad, angle_max_rad, keep, self._next_id,
            )  # fmt: skip
            if n_spawn >= 0:
                break
            if n_spawn == _NEED_BAND_ROOM:  # a height deque is full: room, and again
                rows.grow_bands()
            else:
                rows.grow_radii()
        # (pair id and measurement index interleaved: one list)
        result: list[int] = pairs_row[: 2 * k].tolist()
        if n_spawn:  # (the kernel filled rows n_t .. n_t + n_spawn - 1): their views
            add = self._tracks._add
            for r in range(n_t, n_t + n_spawn):
                add(Track._view(rows, r))
            rows.n = n_t + n_spawn
            rows.version += 1
            self._next_id += n_spawn
        if n_keep < rows.n:
            self._delete(keep)
        # (_tested, inline)
        self._prune_skip = (
            rows, rows.version, float(fb[_FB_HORIZON]) if rows.n else math.inf, False
        )  # fmt: skip
        return result

    def _update_pairs(
        self,
        pairs: list[tuple[int, int]],
        measurements: Sequence[Measurement],
        arrays: MeasurementArrays | None = None,
    ) -> None:
        """Predict each matched track to its measurement's time and update it with its centre:
        from the cut (sphere_centre_from_cut: north, east and down) when the track is
        sphere-like and its cuts are at different heights, else the cross-section's (north,
        east) and the middle of the height band. The arithmetic of predict() and update() with
        H = [I3 0], over the pairs (_pairs_kernel, as _scan_kernel runs it). Only the state
        and the height bands: no bookkeeping."""
        if not pairs:
            return
        cfg = self.config
        arr = arrays if arrays is not None else measurement_arrays(measurements)
        rows = self._sync()
        ti, mj = _pair_indices(pairs)
        pair_f = self._add_to_bands([], ti, mj, arr, rows.F[:, _BORN])[:, 0:4]
        _pairs_kernel(
            rows.X, rows.P, rows.F[:, _T], rows.F[:, _RAD], ti, mj, arr.time_s, arr.radius_m,
            arr.down_min_m, arr.down_max_m, arr.normal_ned, arr.inplane_var_m2, pair_f,
            arr.near_ne_m, arr.los_ne, arr.horizontal_cov_m2, arr.near_down_m, arr.occluded,
            arr.points_ne_m, arr.ne_offsets, arr.points_uv_m, arr.uv_offsets,
            cfg.sphere_min_span_fraction, cfg.accel_noise_m2_s3, cfg.height_window_s,
            cfg.band_fit_fraction, cfg.tall_margin_m, cfg.tall_speed_allowance_m_s,
            cfg.sphere_gate_chi2, *_pairs_work(ti.shape[0]),
        )  # fmt: skip

    def _gated_costs(self, measurements: Sequence[Measurement], t_s: float) -> tuple[F64, F64]:
        """Tracks' predicted centres at t_s (T, 3) and the Mahalanobis cost matrix (T, M) of the
        horizontal innovations, inf where the heights do not overlap (_gated_costs_kernel, as
        _scan_kernel runs it)."""
        cfg = self.config
        rows = self._sync()
        n_t, n_m = rows.n, len(measurements)
        arr = _NO_MEASUREMENTS if n_m == 0 else measurement_arrays(measurements)
        pos, cost = np.empty((n_t, 3)), np.empty((n_t, n_m))
        F = rows.F[: rows.n]
        _gated_costs_kernel(
            rows.X[: rows.n], rows.P[: rows.n], F[:, _T], F[:, _RAD], F[:, _LO], F[:, _HI],
            float(t_s), cfg.accel_noise_m2_s3, cfg.height_gate_m, arr.near_ne_m, arr.los_ne,
            arr.radius_m, arr.horizontal_cov_m2, arr.down_min_m, arr.down_max_m, pos, cost,
        )  # fmt: skip
        return pos, cost

    def _delete(self, keep: NDArray[np.bool_]) -> None:
        """Only the tracks ``keep`` (the live rows' mask) stay; the others keep a copy of
        their state (for readers still holding them)."""
        rows, tracks = self._rows, self._tracks
        mask = keep[: rows.n]
        for i in np.flatnonzero(~mask).tolist():
            tracks[i]._detach()
        idx = np.flatnonzero(mask)
        kept = [tracks[i] for i in idx.tolist()]
        rows.keep(idx)
        for n, tr in enumerate(kept):
            tr._i = n
        self.deleted += len(tracks) - len(kept)
        tracks._set(kept)

    def _tested(self, rows: _Rows, horizon_s: float, blind: bool = False) -> None:
        """The rows as they are now were just confirmed and pruned (horizon_s: see
        _confirm_prune_kernel): prune needs no kernel call up to horizon_s while they stay so
        (the version) and the scans have not stopped or resumed (``blind``). No tracks: nothing
        to do at any time; a NaN horizon: never skipped."""
        until = math.inf if rows.n == 0 else horizon_s
        self._prune_skip = (rows, rows.version, until, blind)

    def prune(self, now_s: float) -> None:
        """Confirm and delete tracks at now_s (call when time passes without scans).

        Skipped while it can change nothing: the rows unchanged since they were last tested
        and now_s no later than the last time every kept track passes its time test (no
        tentative track meets the M-of-N test then either: it does not depend on the time).

        Blind (no scan for longer than stale_after_s): no unseen track counts as out of view,
        since no scan looked away from it; it is deleted after delete_after_s."""
        skip_rows, version, until, skip_blind = self._prune_skip
        blind = now_s - self._last_scan_s > self.config.stale_after_s
        # (the time first: it decides most calls; dirty tracks are taken in below, and tested)
        if (
            now_s <= until
            and blind is skip_blind
            and skip_rows is self._rows
            and version == skip_rows.version
            and not self._tracks.dirty
        ):
            return
        rows = self._sync()
        keep = np.empty(rows.n, dtype=np.bool_)
        horizon = self._horizon
        horizon[0] = math.inf
        cf = self._cfg_f_blind if blind else self._cfg_f
        n_keep = _confirm_prune_kernel(
            rows.F, rows.IC, 0, rows.n, float(now_s), cf, self._cfg_i, keep, horizon
        )
        if n_keep < rows.n:
            self._delete(keep)
        self._tested(rows, float(horizon[0]), blind)
