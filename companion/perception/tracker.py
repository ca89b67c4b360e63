"""Multi-obstacle tracking: constant-velocity Kalman filters, gating, optimal association, M-of-N.

State x = [n, e, d, vn, ve, vd] in local NED (over ground), covariance P (6x6). Prediction with
white-acceleration process noise of spectral density q (m^2/s^3) per axis:
    F = [[I, dt I], [0, I]],  Q = q [[dt^3/3 I, dt^2/2 I], [dt^2/2 I, dt I]].
Measurements are obstacle centres in the horizontal (segmentation.Measurement: north, east with
their 2x2 covariance), refined per track by a least-squares circle fit of the radius in which the
scan plane cuts the track's sphere (``fit_circles``, ``cut_radius``). The height, two ways:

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
coast with growing covariance and are deleted only after ``delete_after_s`` unseen.

Association: Mahalanobis distance of the horizontal innovation (chi-square gate, 2 dof), heights
that must overlap the track's band, then the optimal assignment (assignment.py), so crossing
obstacles keep their identities. Birth: an unmatched segment away from every track starts a
tentative track; M of the last N opportunities, spanning ``confirm_min_span_s``, confirm it.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from enum import Enum

import numpy as np
from numpy.typing import NDArray

from companion.errors import ConfigError

from .assignment import assign
from .points import ScanPoints
from .segmentation import Measurement, MeasurementArrays, measurement_arcs, measurement_arrays

F64 = NDArray[np.float64]
_H = np.hstack([np.eye(3), np.zeros((3, 3))])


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
    stale_after_s: float = 0.6  # not updated for longer: not presented as fresh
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
        for name in ("accel_noise_m2_s3", "gate_chi2", "delete_after_s", "stale_after_s"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"tracker.{name} must be > 0, got {getattr(self, name)}")


class TrackStatus(Enum):
    TENTATIVE = "tentative"
    CONFIRMED = "confirmed"


_I6 = np.eye(6)
_Q_PP = np.zeros((6, 6))
_Q_PP[0:3, 0:3] = np.eye(3)
_Q_PV = np.zeros((6, 6))
_Q_PV[0:3, 3:6] = _Q_PV[3:6, 0:3] = np.eye(3)
_Q_VV = np.zeros((6, 6))
_Q_VV[3:6, 3:6] = np.eye(3)


def predict(x: F64, P: F64, dt_s: float, q: float) -> tuple[F64, F64]:
    """Constant-velocity prediction over dt_s (negative dt predicts backwards, Q uses |dt|)."""
    F = _I6.copy()
    F[0, 3] = F[1, 4] = F[2, 5] = dt_s
    a = abs(dt_s)
    Q = (a**3 / 3.0) * _Q_PP + (a**2 / 2.0) * _Q_PV + a * _Q_VV
    return F @ x, F @ P @ F.T + q * Q


_EYE3 = np.eye(3)
_EYE2 = np.eye(2)


_QS = np.stack([_Q_PP, _Q_PV, _Q_VV]).reshape(3, 36)
_F_ROWS, _F_COLS = np.array([0, 1, 2]), np.array([3, 4, 5])


def predict_many(X: F64, P: F64, dt_s: F64, q: float) -> tuple[F64, F64]:
    """:func:`predict` for K tracks at once: X (K, 6), P (K, 6, 6), dt_s (K,).

    F P F^T as two stacked products (cheaper than the 3x3 blocks written out: each numpy call
    costs more than its arithmetic here), plus q Q (see the module docstring) as one product of
    each track's three coefficients with the three fixed patterns of Q.
    """
    k = X.shape[0]
    F = np.repeat(_I6[None], k, axis=0)
    F[:, _F_ROWS, _F_COLS] = dt_s[:, None]
    a = np.abs(dt_s)
    coef = np.empty((k, 3))  # q |dt|^3 / 3, q dt^2 / 2, q |dt|
    coef[:, 2] = q * a
    coef[:, 1] = coef[:, 2] * a * 0.5
    coef[:, 0] = coef[:, 1] * a * (2.0 / 3.0)
    Pp: F64 = F @ P @ F.transpose(0, 2, 1) + (coef @ _QS).reshape(k, 6, 6)
    Xp = X.copy()
    Xp[:, 0:3] += dt_s[:, None] * X[:, 3:6]
    return Xp, Pp


def inv_sym3(S: F64) -> F64:
    """Inverses of a stack of symmetric 3x3 matrices (K, 3, 3) by cofactors: a handful of
    elementwise calls on all six cofactors at once instead of a batched LAPACK solve (which
    costs tens of microseconds for a few small matrices)."""
    Sf = S.reshape(-1, 9)
    # c00, c01, c02, c11, c12, c22, e.g. c00 = s11 s22 - s12 s12
    cof = Sf[:, _COF_A] * Sf[:, _COF_B] - Sf[:, _COF_C] * Sf[:, _COF_D]
    det = (Sf[:, 0:3] * cof[:, 0:3]).sum(axis=1)  # s00 c00 + s01 c01 + s02 c02
    out: F64 = (cof[:, _COF_FULL] * (1.0 / det)[:, None]).reshape(-1, 3, 3)
    return out


# Flattened 3x3 indices: cofactor k = S[A] S[B] - S[C] S[D]; _COF_FULL spreads the six over 3x3.
_COF_A = np.array([4, 2, 1, 0, 1, 0])
_COF_B = np.array([8, 5, 5, 8, 2, 4])
_COF_C = np.array([5, 1, 2, 2, 0, 1])
_COF_D = np.array([5, 8, 4, 2, 5, 1])
_COF_FULL = np.array([0, 1, 2, 1, 3, 4, 2, 4, 5])


def update(x: F64, P: F64, z: F64, R: F64, H: F64 = _H) -> tuple[F64, F64]:
    """Kalman update with a linear measurement z = H x + noise(R) (Joseph form, so P stays
    symmetric positive semi-definite)."""
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    x_new = x + K @ (z - H @ x)
    IKH = np.eye(6) - K @ H
    P_new = IKH @ P @ IKH.T + K @ R @ K.T
    return x_new, 0.5 * (P_new + P_new.T)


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
    r2 = cut_radius_m * cut_radius_m
    big2 = radius_m * radius_m
    h2 = np.maximum(big2 - r2, 0.0)
    sd_h2 = np.sqrt(4.0 * r2 * cut_radius_var_m2 + 4.0 * big2 * radius_var_m2)
    h = np.sqrt(h2)
    known = np.isfinite(sd_h2)  # an infinite radius variance: h unknown, anywhere in [-R, R]
    sd = np.where(known, sd_h2, 0.0)
    var_h = np.where(
        known, np.minimum(sd**2 / (4.0 * np.maximum(h2, sd) + 1e-12), big2 / 3.0), big2 / 3.0
    )
    var_h = np.maximum(var_h, 1e-4)
    nn = np.einsum("ki,kj->kij", normal_ned, normal_ned)
    # In the plane: the cut centre's own (isotropic) uncertainty; along n: that of h.
    cov = inplane_var_m2[:, None, None] * (np.eye(3) - nn) + var_h[:, None, None] * nn
    S = predicted_cov_m2 + cov
    y0 = cut_centre_ned_m - predicted_ned_m
    Sy = np.linalg.solve(S, np.stack((y0, normal_ned), axis=2))  # S^-1 [y0 n]
    a = np.einsum("ki,ki->k", normal_ned, Sy[:, :, 0])
    maha0 = np.einsum("ki,ki->k", y0, Sy[:, :, 0])
    b = np.einsum("ki,ki->k", normal_ned, Sy[:, :, 1])
    maha_min: F64 = maha0 - 2.0 * h * np.abs(a) + h2 * b  # m+- = y0' S^-1 y0 +- 2 h a + h^2 b
    # m+ - m- = 4 h n^T S^-1 y0 = 4 h a, so w+ = sigmoid(-2 h a) and w+ - w- = tanh(-h a).
    e = np.tanh(-h * a)
    centre: F64 = cut_centre_ned_m + (e * h)[:, None] * normal_ned
    cov_out: F64 = cov + ((1.0 - e * e) * h2)[:, None, None] * nn
    weight_plus: F64 = 0.5 * (1.0 + e)
    return centre, cov_out, weight_plus, maha_min


def sphere_centre_unknown_height(
    cut_centre_ned_m: F64, normal_ned: F64, radius_m: F64, inplane_var_m2: F64
) -> tuple[F64, F64]:
    """:func:`sphere_centre_from_cut` of cuts whose height is unknown (cut radius R, infinite
    variance: h = 0, so neither side is chosen), written out: the cut's centre, with the
    in-plane variance across n and R^2 / 3 (h anywhere in [-R, R]) along it. (centre (K, 3),
    covariance (K, 3, 3)); the general function's numbers without its prediction terms."""
    nn = normal_ned[:, :, None] * normal_ned[:, None, :]
    var_h = np.maximum(radius_m * radius_m / 3.0, 1e-4)
    cov: F64 = inplane_var_m2[:, None, None] * (_EYE3 - nn) + var_h[:, None, None] * nn
    return cut_centre_ned_m.copy(), cov


def in_plane_down_m(ne_m: F64, point_ned_m: F64, normal_ned: F64) -> F64:
    """The down of the point at (north, east) ``ne_m`` (K, 2) in each plane through
    ``point_ned_m`` (K, 3) with unit normal ``normal_ned`` (K, 3) (its down part not ~0)."""
    dn = ne_m - point_ned_m[:, 0:2]
    n_d = np.where(np.abs(normal_ned[:, 2]) > 1e-9, normal_ned[:, 2], 1e-9)
    out: F64 = point_ned_m[:, 2] - np.einsum("ki,ki->k", normal_ned[:, 0:2], dn) / n_d
    return out


def height_band(tr: Track, m: Measurement, window_s: float) -> tuple[float, float]:
    """Add the measurement's heights to the track's band and return (middle, variance).

    The band is the lowest and highest NED down over the window, kept as two monotonic
    deques (sliding-window minimum and maximum, O(1) per measurement).
    """
    lows, highs = tr.band_lows, tr.band_highs
    while lows and lows[-1][1] >= m.down_min_m:
        lows.pop()
    lows.append((m.time_s, m.down_min_m))
    while highs and highs[-1][1] <= m.down_max_m:
        highs.pop()
    highs.append((m.time_s, m.down_max_m))
    cutoff = m.time_s - window_s
    while len(lows) > 1 and lows[0][0] < cutoff:
        lows.popleft()
    while len(highs) > 1 and highs[0][0] < cutoff:
        highs.popleft()
    lo, hi = lows[0][1], highs[0][1]
    tr.band_lo_m, tr.band_hi_m = lo, hi
    half = 0.5 * (hi - lo)
    return 0.5 * (lo + hi), half**2 / 3.0 + 0.03**2 + 0.05**2


@dataclass(slots=True)
class Track:
    track_id: int
    x: F64
    P: F64
    time_s: float  # time of x and P
    born_s: float
    last_update_s: float
    status: TrackStatus = TrackStatus.TENTATIVE
    confirmed_s: float | None = None
    updates: int = 1
    opportunities: deque[bool] = field(default_factory=lambda: deque(maxlen=32))
    radii: deque[tuple[float, float]] = field(default_factory=deque)
    band_lows: deque[tuple[float, float]] = field(default_factory=deque)  # (t, down) rising
    band_highs: deque[tuple[float, float]] = field(default_factory=deque)  # (t, down) falling
    band_lo_m: float = 0.0  # the band of heights over the window (set by height_band)
    band_hi_m: float = 0.0
    _radius_m: float = 0.0

    def add_radius(self, time_s: float, radius_m: float, window_s: float) -> None:
        self.radii.append((time_s, radius_m))
        self._radius_m = radius_m if len(self.radii) == 1 else max(self._radius_m, radius_m)
        self.expire_radii(time_s - window_s)

    def expire_radii(self, before_s: float) -> None:
        dropped_max = False
        while len(self.radii) > 1 and self.radii[0][0] < before_s:
            _, r = self.radii.popleft()
            dropped_max = dropped_max or r >= self._radius_m
        if dropped_max:
            self._radius_m = max(r for _, r in self.radii)

    def radius_m(self) -> float:
        """The largest cross-section seen over the radius window (the last one if none since)."""
        return self._radius_m

    def at(self, time_s: float, q: float) -> tuple[F64, F64]:
        return predict(self.x, self.P, time_s - self.time_s, q)


def cut_radius(tr: Track, m: Measurement) -> float:
    """The radius of the circle in which this scan plane cuts the track's sphere.

    A plane h off the centre of a sphere of radius R cuts a circle of radius sqrt(R^2 - h^2);
    h is the height of the returns against the track's centre (a level scanner cuts through
    the centre's height, so h = 0 and the cut radius is R).
    """
    R = max(tr.radius_m(), m.radius_m)
    h = 0.5 * (m.down_min_m + m.down_max_m) - float(tr.x[2])
    return math.sqrt(max(R * R - h * h, m.radius_m * m.radius_m))


def fit_circles(
    start_ne_m: F64,
    tracks: list[Track],
    measurements: list[Measurement],
    iterations: int = 2,
    cut_radius_m: F64 | None = None,
) -> F64:
    """Refine each measurement's horizontal centre by a least-squares fit of a circle of the
    track's radius to its returns (Gauss-Newton, all pairs at once).

    Unlike a centroid, a fit does not move when a beam enters or leaves the object's edge: the
    new return lies on the same circle. Needs 3 returns; partly hidden segments and fits that
    wander more than half a radius from the start keep the start. ``cut_radius_m``: the pairs'
    cut_radius values when already computed.
    """
    use = [
        n
        for n, m in enumerate(measurements)
        if m.points_ne_m is not None and m.points_ne_m.shape[0] >= 3 and not m.occluded
    ]
    if not use:
        return start_ne_m.copy()
    pts_list = [q for q in (measurements[n].points_ne_m for n in use) if q is not None]
    pts = np.concatenate(pts_list)
    sizes = [q.shape[0] for q in pts_list]
    # Which pair each return belongs to, as a (pairs, returns) 0/1 matrix: one product sums
    # per pair, its transpose copies each pair's centre to its returns (exactly: 1 x c + 0s).
    member = np.repeat(np.eye(len(use)), sizes, axis=1)
    every = len(use) == len(measurements)  # the usual case: no index arrays needed
    if cut_radius_m is None:
        radius = np.array([cut_radius(tracks[n], measurements[n]) for n in use])
    else:
        radius = cut_radius_m if every else cut_radius_m[use]
    c0 = start_ne_m if every else start_ne_m[use]
    c = c0
    c_l: list[list[float]] = c0.tolist()
    r_pts = np.repeat(radius, sizes)
    jr = np.empty((pts.shape[0], 3))
    for _ in range(iterations):
        d = pts - member.T @ c
        dist = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)
        # rows [j0, j1, res]: the Jacobian -d/dist and the residual; the per-pair sums of their
        # products give the normal equations (J^T J, J^T r)
        np.divide(d, -dist[:, None], out=jr[:, 0:2])
        np.subtract(dist, r_pts, out=jr[:, 2])
        sums = member @ (jr[:, _NE_I] * jr[:, _NE_J])
        # The 2x2 solves in Python floats: a few per pair, cheaper than a dozen array calls.
        for cn, (a00, a01, a11, b0, b1) in zip(c_l, sums.tolist(), strict=True):
            det = a00 * a11 - a01 * a01
            if det > 1e-6:
                cn[0] -= (a11 * b0 - a01 * b1) / det
                cn[1] -= (a00 * b1 - a01 * b0) / det
        c = np.array(c_l)
    keep = [
        math.hypot(cn[0] - sn[0], cn[1] - sn[1]) <= 0.5 * r
        for cn, sn, r in zip(c_l, c0.tolist(), radius.tolist(), strict=True)
    ]
    fitted: F64 = np.where(np.array(keep)[:, None], c, c0)
    if every:
        return fitted
    out = start_ne_m.copy()
    out[use] = fitted
    return out


# a00, a01, a11, b0, b1 of the normal equations: products of the columns [j0, j1, res]
_NE_I = np.array([0, 0, 1, 0, 1])
_NE_J = np.array([0, 1, 1, 2, 2])


def visible_in_scan(
    center_ned_m: F64,
    radius_m: float,
    scan: ScanPoints,
    angle_min_rad: float,
    angle_max_rad: float,
    max_range_m: float,
) -> bool:
    """Whether a sphere at ``center_ned_m`` should have been seen by ``scan``."""
    # In Python floats: a 3-vector through a 3x3 rotation costs less than one array call.
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = scan.R_ned_from_scanner_mid.tolist()
    c0, c1, c2 = center_ned_m.tolist()
    o0, o1, o2 = scan.origin_mid_ned_m.tolist()
    d0, d1, d2 = c0 - o0, c1 - o1, c2 - o2
    s0 = r00 * d0 + r10 * d1 + r20 * d2  # s = R^T d (scanner frame)
    s1 = r01 * d0 + r11 * d1 + r21 * d2
    s2 = r02 * d0 + r12 * d1 + r22 * d2
    rng = math.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
    if rng > max_range_m or rng < 1e-6:
        return False
    if abs(s2) > max(0.7 * radius_m, 0.1):
        return False
    angle = math.atan2(s0, s1)  # d_S(a) = [sin a, cos a, 0]
    return angle_min_rad <= angle <= angle_max_rad


@dataclass(frozen=True, slots=True)
class _TrackStack:
    """The tracks' state stacked once per scan (gating and update both use it)."""

    x: F64  # (T, 6)
    P: F64  # (T, 6, 6)
    time_s: F64  # (T,)
    radius_m: F64  # (T,)
    band_lo_m: F64  # (T,)
    band_hi_m: F64  # (T,)

    @staticmethod
    def of(tracks: list[Track]) -> _TrackStack:
        n = len(tracks)
        if n == 0:
            z = np.zeros(0)
            return _TrackStack(np.zeros((0, 6)), np.zeros((0, 6, 6)), z, z, z, z)
        scalars = np.array(
            [(tr.time_s, tr._radius_m, tr.band_lo_m, tr.band_hi_m) for tr in tracks],
            dtype=np.float64,
        )
        return _TrackStack(
            np.array([tr.x for tr in tracks], dtype=np.float64),
            np.array([tr.P for tr in tracks], dtype=np.float64),
            scalars[:, 0],
            scalars[:, 1],
            scalars[:, 2],
            scalars[:, 3],
        )


# Entries of a flattened 6x6 covariance: n-n, n-e, e-e (horizontal block) and d-d, with the
# matching position-velocity, velocity-position and velocity-velocity entries.
_G_POS = np.array([0, 1, 7, 14])
_G_POS_VEL = np.array([3, 4, 10, 17])
_G_VEL_POS = np.array([18, 19, 25, 32])
_G_VEL = np.array([21, 22, 28, 35])
_G_DIAG = np.array([0, 2, 3])
_G_ALL = np.concatenate((_G_POS, _G_POS_VEL, _G_VEL_POS, _G_VEL))


class Tracker:
    """All tracks; feed it one scan's measurements at a time, in time order."""

    def __init__(self, config: TrackerConfig | None = None) -> None:
        self.config = config or TrackerConfig()
        self.tracks: list[Track] = []
        self._next_id = 1
        self.deleted = 0

    def process(
        self,
        measurements: list[Measurement],
        scan: ScanPoints,
        angle_min_rad: float = 0.0,
        angle_max_rad: float = math.pi,
    ) -> list[tuple[int, int]]:
        """Associate, update, spawn, confirm and delete; returns (track_id, measurement index)."""
        cfg = self.config
        t_mid = scan.scan_mid_s
        arrays = measurement_arrays(measurements)
        stack = _TrackStack.of(self.tracks)
        pred_pos, cost = self._gated_costs(measurements, t_mid, arrays, stack)
        pairs = assign(cost, cfg.gate_chi2)
        result = [(self.tracks[i].track_id, j) for i, j in pairs]
        matched_tracks = {i for i, _ in pairs}
        matched_meas = {j for _, j in pairs}
        self._update_pairs(pairs, measurements, arrays, stack)
        for i, j in pairs:
            tr, m = self.tracks[i], measurements[j]
            tr.time_s = m.time_s
            tr.last_update_s = max(tr.last_update_s, m.time_s)
            tr.updates += 1
            if not m.occluded:
                tr.add_radius(m.time_s, m.radius_m, cfg.radius_window_s)
        for i, tr in enumerate(self.tracks):
            if i in matched_tracks:
                tr.opportunities.append(True)
            elif visible_in_scan(
                # A tentative track's velocity is a guess: look for it where it was last seen.
                tr.x[0:3] if tr.status is TrackStatus.TENTATIVE else pred_pos[i],
                tr.radius_m(),
                scan,
                angle_min_rad,
                angle_max_rad,
                cfg.max_range_m,
            ):
                tr.opportunities.append(False)
            tr.expire_radii(t_mid - cfg.radius_window_s)
        unmatched = [j for j in range(len(measurements)) if j not in matched_meas]
        if unmatched:
            # (centre, radius) of every track and new track, in Python floats
            existing = [
                (c, tr.radius_m()) for c, tr in zip(pred_pos.tolist(), self.tracks, strict=True)
            ]
            for j in unmatched:
                m = measurements[j]
                cn, ce, cd = m.center_ned_m.tolist()
                r_m, sep = m.radius_m, cfg.spawn_separation_m
                if any(
                    math.sqrt((cn - c[0]) ** 2 + (ce - c[1]) ** 2 + (cd - c[2]) ** 2)
                    < r + r_m + sep
                    for c, r in existing
                ):
                    continue
                self._spawn(m)
                existing.append(((cn, ce, cd), m.radius_m))
        self._confirm_and_prune(t_mid)
        return result

    def _update_pairs(
        self,
        pairs: list[tuple[int, int]],
        measurements: list[Measurement],
        arrays: MeasurementArrays | None = None,
        stack: _TrackStack | None = None,
    ) -> None:
        """Predict each matched track to its measurement's time and update it with its centre:
        from the cut (sphere_centre_from_cut: north, east and down) when the track is
        sphere-like and its cuts are at different heights, else the cross-section's (north,
        east) and the middle of the height band. The arithmetic of predict() and update() with
        H = [I3 0], stacked over the pairs."""
        if not pairs:
            return
        cfg = self.config
        q = cfg.accel_noise_m2_s3
        arr = arrays if arrays is not None else measurement_arrays(measurements)
        st = stack if stack is not None else _TrackStack.of(self.tracks)
        ti_l = [i for i, _ in pairs]
        mj_l = [j for _, j in pairs]
        # Every track with the measurement of the same index (tracks are born in scan order, so
        # this is the usual steady state): views instead of gathers.
        ti: slice | NDArray[np.intp] = (
            slice(None) if ti_l == list(range(len(self.tracks))) else np.array(ti_l, dtype=np.intp)
        )
        mj: slice | NDArray[np.intp] = (
            slice(None) if mj_l == list(range(len(measurements))) else np.array(mj_l, dtype=np.intp)
        )
        trs = [self.tracks[i] for i in ti_l]
        ms = [measurements[j] for j in mj_l]
        k = len(pairs)
        X = st.x[ti]
        dt = arr.time_s[mj] - st.time_s[ti]
        Xp, Pp = predict_many(X, st.P[ti], dt, q)
        # cut_radius and center_for_radius of every pair at once
        r_m = arr.radius_m[mj]
        r_big = np.maximum(st.radius_m[ti], r_m)
        h = 0.5 * (arr.down_min_m[mj] + arr.down_max_m[mj]) - X[:, 2]
        cut = np.sqrt(np.maximum(r_big * r_big - h * h, r_m * r_m))
        bands = [height_band(tr, m, cfg.height_window_s) for tr, m in zip(trs, ms, strict=True)]
        # Sphere-like (see TrackerConfig): the band spans more than the cutting planes' own
        # spread and not much more than the sphere, and the plane is not steep.
        span = np.array([tr.band_hi_m - tr.band_lo_m for tr in trs])
        normal = arr.normal_ned[mj]
        allowance = cfg.tall_margin_m + cfg.height_window_s * np.minimum(
            np.abs(Xp[:, 5]), cfg.tall_speed_allowance_m_s
        )
        # The band tells a sphere from a tall object only once the sweep has had a whole
        # window to cross the track; younger tracks keep the band's height.
        age = arr.time_s[mj] - np.array([tr.born_s for tr in trs])
        # A band about as tall as the sphere (the returns near its poles graze and go missing)
        # of a track not moving vertically is a sphere the sweep covered whole: the band's
        # middle is its centre, steadier than any one cut.
        whole = (
            (span >= 2.0 * (1.0 - cfg.band_fit_fraction) * r_big)
            & (span <= 2.0 * (1.0 + 0.5 * cfg.band_fit_fraction) * r_big)
            & (np.abs(Xp[:, 5]) * cfg.height_window_s <= 0.5 * r_big)
        )
        sphere = (
            (age >= cfg.height_window_s)
            & (span >= cfg.sphere_min_span_fraction * r_big)
            & (span <= 2.0 * r_big + allowance)
            & ~whole
            & (np.abs(normal[:, 2]) >= 0.5)
            & np.isfinite(arr.inplane_var_m2[mj])
        )
        # The cut's own radius, fitted to its arc, where there is one (partly hidden: none):
        # the cut's centre is that far behind its nearest return.
        sj = np.flatnonzero(sphere)
        n_s = sj.shape[0]
        if n_s:
            arc_r = np.full(k, np.nan)
            arc_var = np.full(k, np.nan)
            arc_r[sj], arc_var[sj] = measurement_arcs([ms[n] for n in sj.tolist()])
            arc_ok = sphere & np.isfinite(arc_var) & ~arr.occluded[mj]
            # (a finite variance comes with a finite radius)
            cut = np.where(arc_ok, np.minimum(arc_r, r_big), cut)
        z = np.empty((k, 3))
        z[:, 0:2] = arr.near_ne_m[mj] + cut[:, None] * arr.los_ne[mj]
        z[:, 2] = [b[0] for b in bands]
        R = np.zeros((k, 3, 3))
        R[:, 0:2, 0:2] = arr.horizontal_cov_m2[mj]
        R[:, 2, 2] = [b[1] for b in bands]
        z[:, 0:2] = fit_circles(z[:, 0:2], trs, ms, cut_radius_m=cut)
        if n_s:
            ms_j = np.array(mj_l, dtype=np.intp)[sj]
            n_j = normal[sj]
            ne_j = z[sj, 0:2]
            cut_centre = np.empty((n_s, 3))
            cut_centre[:, 0:2] = ne_j
            near3 = np.empty((n_s, 3))
            near3[:, 0:2] = arr.near_ne_m[ms_j]
            near3[:, 2] = arr.near_down_m[ms_j]
            cut_centre[:, 2] = in_plane_down_m(ne_j, near3, n_j)
            # The radius's variance adds the in-plane one (beam spacing, range noise, shape) to
            # the fit's; without a fit, infinite (h unknown).
            inplane = arr.inplane_var_m2[ms_j]
            ok_j = arc_ok[sj]
            r_big_j = r_big[sj]
            arc_var_j = arc_var[sj]
            r_var = np.where(ok_j, arc_var_j + inplane, np.inf)
            args = (cut_centre, n_j, cut[sj], r_var, r_big_j, inplane, inplane)
            zs, Rs, _, maha = sphere_centre_from_cut(*args, Xp[sj, 0:3], Pp[sj, 0:3, 0:3])
            # No radius, or one that fits neither side (a fragment, an arc of two interleaved
            # cuts): the plane still cuts the sphere, so its centre is within R of the cut's
            # centre (h unknown: variance R^2 / 3 along n).
            bad = ~(ok_j & (maha <= cfg.sphere_gate_chi2))
            if bad.any():
                zs[bad], Rs[bad] = sphere_centre_unknown_height(
                    cut_centre[bad], n_j[bad], r_big_j[bad], inplane[bad]
                )
            # The fitted radius's error moves the cut's centre along the line of sight too.
            los3 = np.empty((n_s, 3))
            los3[:, 0:2] = arr.los_ne[ms_j]
            los3[:, 2] = -(n_j[:, 0] * los3[:, 0] + n_j[:, 1] * los3[:, 1]) / n_j[:, 2]
            los3 /= np.maximum(np.sqrt(np.einsum("ki,ki->k", los3, los3)), 1e-9)[:, None]
            var_los = np.where(ok_j, arc_var_j, 0.0)
            Rs += (var_los[:, None] * los3)[:, :, None] * los3[:, None, :]
            z[sj], R[sj] = zs, Rs
        S = Pp[:, 0:3, 0:3] + R
        K = Pp[:, :, 0:3] @ inv_sym3(S)  # (k, 6, 3) = P H^T S^-1 (S symmetric)
        Xn = Xp + (K @ (z - Xp[:, 0:3])[:, :, None])[:, :, 0]
        Pn = Pp - K @ Pp[:, 0:3, :]  # K S K^T = K (H Pp), as K S = Pp H^T
        Pn = 0.5 * (Pn + Pn.transpose(0, 2, 1))
        for tr, x_n, P_n in zip(trs, Xn, Pn, strict=True):
            tr.x, tr.P = x_n, P_n

    def _gated_costs(
        self,
        measurements: list[Measurement],
        t_s: float,
        arrays: MeasurementArrays | None = None,
        stack: _TrackStack | None = None,
    ) -> tuple[F64, F64]:
        """Tracks' predicted centres at t_s (T, 3) and the Mahalanobis cost matrix (T, M) of the
        horizontal innovations, inf where the heights do not overlap (vectorised)."""
        cfg = self.config
        q = cfg.accel_noise_m2_s3
        n_t, n_m = len(self.tracks), len(measurements)
        if n_t == 0:
            return np.zeros((0, 3)), np.zeros((0, n_m))
        st = stack if stack is not None else _TrackStack.of(self.tracks)
        X, P = st.x, st.P
        dt = t_s - st.time_s
        a = np.abs(dt)
        pos = X[:, 0:3] + dt[:, None] * X[:, 3:6]
        if n_m == 0:
            return pos, np.zeros((n_t, 0))
        arr = arrays if arrays is not None else measurement_arrays(measurements)
        # Horizontal block of F P F^T + Q for each track (P is symmetric: three entries) and the
        # vertical variance, as four columns: P_ij + dt (P_i,j+3 + P_i+3,j) + dt^2 P_i+3,j+3.
        G = P.reshape(n_t, 36)[:, _G_ALL].reshape(n_t, 4, 4)  # one gather for the four sets
        pp = G[:, 0] + dt[:, None] * (G[:, 1] + G[:, 2]) + (dt * dt)[:, None] * G[:, 3]
        pp[:, _G_DIAG] += (q * a**3 / 3.0)[:, None]
        # Each track's radius gives its own reading of each segment's centre.
        # center_for_radius(r) = base + los * r, vectorised over tracks x measurements.
        r_t = st.radius_m[:, None]
        r_tm = np.where(r_t > 0, r_t, arr.radius_m[None, :])
        y = arr.near_ne_m[None, :, :] + r_tm[:, :, None] * arr.los_ne[None, :, :]
        y -= pos[:, None, 0:2]
        y0, y1 = y[:, :, 0], y[:, :, 1]
        # S = Pp + R (symmetric 2x2 per track and measurement) and y^T S^-1 y by cofactors
        Rf = arr.horizontal_cov_m2.reshape(n_m, 4)
        s00 = pp[:, 0:1] + Rf[None, :, 0]
        s01 = pp[:, 1:2] + Rf[None, :, 1]
        s11 = pp[:, 2:3] + Rf[None, :, 3]
        det = s00 * s11 - s01 * s01
        maha = (y0**2 * s11 - y0 * y1 * (s01 + s01) + y1**2 * s00) / det
        margin = cfg.height_gate_m + 3.0 * np.sqrt(np.maximum(pp[:, 3], 0.0))
        lo = st.band_lo_m - margin
        hi = st.band_hi_m + margin
        apart = (arr.down_max_m[None, :] < lo[:, None]) | (arr.down_min_m[None, :] > hi[:, None])
        cost: F64 = np.where(apart, np.inf, maha)
        return pos, cost

    def _spawn(self, m: Measurement) -> None:
        P = np.zeros((6, 6))
        P[0:2, 0:2] = m.horizontal_cov_m2
        P[3:6, 3:6] = self.config.init_velocity_sigma_m_s**2 * np.eye(3)
        tr = Track(
            track_id=self._next_id,
            x=np.concatenate([m.center_ned_m, np.zeros(3)]),
            P=P,
            time_s=m.time_s,
            born_s=m.time_s,
            last_update_s=m.time_s,
        )
        tr.opportunities.append(True)
        tr.add_radius(m.time_s, m.radius_m, self.config.radius_window_s)
        tr.x[2], tr.P[2, 2] = height_band(tr, m, self.config.height_window_s)
        self._next_id += 1
        self.tracks.append(tr)
        self._confirm_and_prune_one(tr, m.time_s)

    def _confirm_and_prune_one(self, tr: Track, now_s: float) -> bool:
        cfg = self.config
        if tr.status is TrackStatus.CONFIRMED:
            return now_s - tr.last_update_s <= cfg.delete_after_s
        window = list(tr.opportunities)[-cfg.confirm_window :]
        if tr.status is TrackStatus.TENTATIVE:
            span = tr.last_update_s - tr.born_s
            if sum(window) >= cfg.confirm_hits and span >= cfg.confirm_min_span_s:
                tr.status = TrackStatus.CONFIRMED
                tr.confirmed_s = now_s
                return True
            misses = len(window) - sum(window)
            if misses > cfg.confirm_window - cfg.confirm_hits:
                return False
            return now_s - tr.last_update_s <= cfg.tentative_delete_after_s
        return now_s - tr.last_update_s <= cfg.delete_after_s

    def _confirm_and_prune(self, now_s: float) -> None:
        keep = [tr for tr in self.tracks if self._confirm_and_prune_one(tr, now_s)]
        self.deleted += len(self.tracks) - len(keep)
        self.tracks = keep

    def prune(self, now_s: float) -> None:
        """Delete tracks unseen for too long (call when time passes without scans)."""
        self._confirm_and_prune(now_s)
