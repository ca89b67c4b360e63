"""Perception as one plain object: scans (+ pose history) in, snapshots out.

No I/O and no clock: ``process_scan`` uses the scan's ``received_s`` and ``snapshot(now_s, ...)``
an explicit time, so the daemon, ``sim --fast`` and replay drive it the same way.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from companion.errors import ConfigError
from companion.jit import kernel
from companion.types import PoseSample
from drivers.lms2xx.scan import Scan, SpecialValue

from .geometry import _position_velocity_kernel, plain_pose_rows, window_rows
from .mount import FixedTilt, ScannerMount
from .points import ScanPoints
from .reuse import ArrayPool, carve
from .segmentation import Measurement, ScanArrays, SegmentationConfig, points_and_measurements
from .slots import slot_setters
from .snapshot import PerceptionSnapshot, PerceptionStatus, StackedTracks, new_snapshot
from .timing import BeamTimingModel
from .track_rows import _NI, _NOPP, _OPP
from .tracker import (
    _BORN,
    _ID,
    _LAST,
    _RAD,
    _T,
    _TENT,
    _UPD,
    Tracker,
    TrackerConfig,
    _predict_kernel,
    out_of_view_kept,
)

F64 = NDArray[np.float64]
_MEASURED = int(SpecialValue.MEASURED)


@dataclass(frozen=True, slots=True)
class PerceptionConfig:
    timing: BeamTimingModel = field(default_factory=BeamTimingModel)
    segmentation: SegmentationConfig = field(default_factory=SegmentationConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    scan_timeout_s: float = 0.5  # no accepted scan for this long: UNKNOWN
    max_pose_extrapolation_s: float = 0.05  # newest pose may be this much older than a beam
    pose_timeout_s: float = 0.3  # no pose this recent at snapshot time: UNKNOWN
    max_blind_fraction: float = 0.5  # more dazzled/overflow/SNR/error codes: scan rejected

    def __post_init__(self) -> None:
        if not self.scan_timeout_s > 0:
            raise ConfigError(f"perception.scan_timeout_s must be > 0, got {self.scan_timeout_s}")
        if not 0 < self.max_blind_fraction <= 1:
            raise ConfigError(
                f"perception.max_blind_fraction must be in (0, 1], got {self.max_blind_fraction}"
            )


@dataclass(frozen=True, slots=True)
class ScanResult:
    """What became of one scan."""

    accepted: bool
    reason: str  # why it was rejected ("" when accepted)
    n_points: int
    # segmentation.Measurements (the objects built when first read) or ()
    measurements: Sequence[Measurement]
    # the associations flat: [track_id, measurement index, track_id, ...] (Tracker.process_flat)
    pairs: Sequence[int]
    points: ScanPoints | None = None

    @property
    def associations(self) -> tuple[tuple[int, int], ...]:
        """(track_id, measurement index) of each association (made when read: in flight
        nobody reads them)."""
        it = iter(self.pairs)
        return tuple(zip(it, it))  # noqa: B905 (pairs of a flat list)


@dataclass(slots=True)
class _ScannerState:
    mount: ScannerMount
    last_received_s: float = -math.inf  # newest scan seen (accepted or not)
    last_accepted_s: float = -math.inf
    problem: str = "no scan received yet"
    rejected: int = 0
    out_of_order: int = 0
    same_stamp: int = 0  # scans stamped with the previous scan's time (one read held both)


@kernel(
    "void(float64[:, :], float64[:, :, :], int64[:], float64[:], float64, float64, float64[:], "
    "float64[:], float64, float64, float64[:, :], float64[:, :, :], float64[:, :], "
    "boolean[:, :], int64[:])"
)
def _estimates_kernel(
    X_all: F64,
    P_all: F64,
    idx: NDArray[np.int64],
    time_s: F64,
    now_s: float,
    q: float,
    p_veh_ned_m: F64,
    v_veh_ned_m_s: F64,
    confident_sigma_m: float,
    static_speed_m_s: float,
    Xp: F64,
    Pp: F64,
    rel: F64,
    flags: NDArray[np.bool_],
    order: NDArray[np.int64],
) -> None:
    """Tracks' states X = X_all[idx] (K, 6) NED [m, m/s], P = P_all[idx] (K, 6, 6) at time_s
    (K,) predicted to now_s (Xp, Pp, tracker._predict_kernel), each relative to the vehicle
    (rel: [p - p_veh, v - v_veh]),
    flags [confident, static]: sqrt(trace of the position covariance) (which bounds its
    largest axis from above) within ``confident_sigma_m``, speed over ground below
    ``static_speed_m_s``; ``order``: by range, nearest first (stable: ties keep their order),
    and Xp, Pp, rel, flags are written in that order (row n is track order[n])."""
    k = idx.shape[0]
    # The range of each predicted centre (Xp's position: X + dt v, as _predict_kernel makes
    # it), to sort first; then the tracks predicted straight into their rows of the outputs,
    # in one call (the rows and times in the sorted order: no row view per track).
    w = np.empty(3 * k)  # (one allocation: dt, range_m, then the sorted times)
    dt, range_m, dt_sorted = w[0:k], w[k : 2 * k], w[2 * k : 3 * k]
    rows_sorted = np.empty(k, dtype=np.int64)
    for n in range(k):
        i = idx[n]
        dt[n] = now_s - time_s[n]
        r2 = 0.0
        for d in range(3):
            rel_d = (X_all[i, d] + dt[n] * X_all[i, d + 3]) - p_veh_ned_m[d]
            r2 += rel_d * rel_d
        range_m[n] = np.sqrt(r2)
    # insertion sort of the indices by range (stable; a few tracks, and np.argsort's stable
    # sort takes numba a second to compile); a NaN range sorts last, as in np.argsort
    for n in range(k):
        order[n] = n
        m = n
        r = range_m[n]
        while m > 0:
            before = range_m[order[m - 1]]
            if not (before > r or (np.isnan(before) and not np.isnan(r))):
                break
            order[m] = order[m - 1]
            m -= 1
        order[m] = n
    # the outputs nearest first, so the caller walks them in step with the sorted tracks
    for n in range(k):
        o = order[n]
        rows_sorted[n] = idx[o]
        dt_sorted[n] = dt[o]
    _predict_kernel(X_all, P_all, rows_sorted, dt_sorted, q, Xp, Pp)
    for n in range(k):
        s2 = 0.0
        for d in range(3):
            rel[n, d] = Xp[n, d] - p_veh_ned_m[d]
            rel[n, d + 3] = Xp[n, d + 3] - v_veh_ned_m_s[d]
            s2 += Xp[n, d + 3] * Xp[n, d + 3]
        trace = Pp[n, 0, 0] + Pp[n, 1, 1] + Pp[n, 2, 2]
        flags[n, 0] = np.sqrt(np.maximum(trace, 0.0)) <= confident_sigma_m
        flags[n, 1] = np.sqrt(s2) < static_speed_m_s


_CHOOSE_FRESH = -1  # _snapshot_rows_kernel's k: the kernel chooses the fresh tracks itself


@kernel(
    "UniTuple(int64, 3)(float64[:, :], float64[:, :, :], float64[:, :], int64[:, :], int64, "
    "int64[:], int64, float64, float64, float64, int64, float64, float64[:], float64[:], "
    "float64, float64, "
    "float64[:, :], float64[:, :, :], float64[:, :], boolean[:, :], float64[:, :], int64[:])"
)
def _snapshot_rows_kernel(
    X_all: F64,
    P_all: F64,
    F: F64,
    IC: NDArray[np.int64],
    n_tracks: int,
    idx: NDArray[np.int64],
    k: int,
    now_s: float,
    stale_after_s: float,
    out_of_view_keep_s: float,
    out_of_view_max_misses: int,
    q: float,
    p_veh_ned_m: F64,
    v_veh_ned_m_s: F64,
    confident_sigma_m: float,
    static_speed_m_s: float,
    Xp: F64,
    Pp: F64,
    rel: F64,
    flags: NDArray[np.bool_],
    history: F64,
    track_ids: NDArray[np.int64],
) -> tuple[int, int, int]:
    """_estimates_kernel of the tracker's rows idx[:k] (tracker._Rows: their times from the
    rows), and their scalars in the same order, nearest first: ``history`` (k, 4) [radius m,
    born_s, last_update_s, updates], ``track_ids``. With k = _CHOOSE_FRESH, the rows are the
    fresh ones of the first n_tracks, written into ``idx``: confirmed and updated within
    stale_after_s of now_s, or out of view within out_of_view_keep_s (tracker.out_of_view_kept:
    an obstacle the scan plane left is still there). Returns (tentative tracks, coasting ones
    (confirmed, not presented), k); with k given, the first two are 0."""
    tentative = coasting = 0
    if k == _CHOOSE_FRESH:
        k = 0
        for i in range(n_tracks):
            age_s = now_s - F[i, _LAST]
            if F[i, _TENT] != 0.0:
                tentative += 1
            elif age_s > stale_after_s and not out_of_view_kept(
                age_s, out_of_view_keep_s, IC[i, _OPP], IC[i, _NOPP], out_of_view_max_misses
            ):
                coasting += 1
            else:
                idx[k] = i
                k += 1
    chosen = idx[:k]
    time_s = np.empty(k)
    for n in range(k):
        time_s[n] = F[chosen[n], _T]
    order = np.empty(k, dtype=np.int64)
    _estimates_kernel(
        X_all, P_all, chosen, time_s, now_s, q, p_veh_ned_m, v_veh_ned_m_s, confident_sigma_m,
        static_speed_m_s, Xp[:k], Pp[:k], rel[:k], flags[:k], order,
    )  # fmt: skip
    for n in range(k):
        i = chosen[order[n]]
        history[n, 0] = F[i, _RAD]
        history[n, 1] = F[i, _BORN]
        history[n, 2] = F[i, _LAST]
        history[n, 3] = IC[i, _UPD]
        track_ids[n] = IC[i, _ID]
    return tentative, coasting, k


# _snapshot_kernel's configuration scalars (_snapshot_params), in one array: one argument
# instead of five (numba unboxes each argument at every call)
_SP_POSE_TIMEOUT, _SP_STALE, _SP_Q, _SP_CONFIDENT, _SP_STATIC = 0, 1, 2, 3, 4
_SP_OUT_OF_VIEW_KEEP, _SP_OUT_OF_VIEW_MISSES = 5, 6  # (the misses as a float: exact)
_SP_SCAN_TIMEOUT = 7


def out_of_view_keep_s_at(cfg: PerceptionConfig, now_s: float, last_scan_s: float) -> float:
    """The tracker's out_of_view_keep_s while scans arrive (the newest accepted at
    ``last_scan_s``, within scan_timeout_s of now_s), else 0: out of view is a claim about
    scans that did not look at a track, and a silent scanner saw nothing (_snapshot_kernel's
    rule)."""
    return cfg.tracker.out_of_view_keep_s if now_s - last_scan_s <= cfg.scan_timeout_s else 0.0


def _snapshot_params(cfg: PerceptionConfig) -> F64:
    """_snapshot_kernel's ``params`` for ``cfg``: pose_timeout_s, the tracker's stale_after_s,
    accel_noise_m2_s3, confident_position_sigma_m, static_speed_m_s, out_of_view_keep_s,
    out_of_view_max_misses, scan_timeout_s."""
    t = cfg.tracker
    return np.array(
        (
            cfg.pose_timeout_s, t.stale_after_s, t.accel_noise_m2_s3,
            t.confident_position_sigma_m, t.static_speed_m_s, t.out_of_view_keep_s,
            t.out_of_view_max_misses, cfg.scan_timeout_s,
        ),
        dtype=np.float64,
    )  # fmt: skip


@kernel(
    "UniTuple(int64, 4)(float64[:, :], float64, float64, float64[::1], float64[:, :], "
    "float64[:, :, :], int64[:, :], int64, float64[::1], boolean[:, :], int64[::1])"
)
def _snapshot_kernel(
    pose_rows: F64,
    now_s: float,
    last_scan_s: float,
    params: F64,
    XF: F64,
    P_all: F64,
    IX: NDArray[np.int64],
    n_tracks: int,
    out_f: F64,
    flags: NDArray[np.bool_],
    out_i: NDArray[np.int64],
) -> tuple[int, int, int, int]:
    """Perception.snapshot's arithmetic in one call: the vehicle's position and velocity at
    now_s into ``pv`` rows 0, 1 (geometry._position_velocity_kernel of the pose window's
    ``pose_rows``, the pose timeout its extrapolation limit), then _snapshot_rows_kernel of
    the fresh tracks (k = _CHOOSE_FRESH) relative to them; the configuration's scalars in
    ``params`` (_snapshot_params: pose timeout, stale_after_s, q, confident sigma, static
    speed). The rows come as _Rows' base arrays
    (XF: X then F, P, IX: IC first), the outputs for s = flags.shape[0] tracks as _outputs'
    parts (few arguments: each costs a compiled call about as much as a small kernel's
    arithmetic): ``out_f`` Xp (s, 6), Pp (s, 6, 6), rel (s, 6), history (s, 4), pv (2, 3) one
    after the other (_new_outputs' layout), ``out_i`` the track ids (s,), then room for the
    fresh tracks' indices (s,). Returns (pose ok, tentative, coasting, k)."""
    s = flags.shape[0]
    Xp = out_f[0 : 6 * s].reshape((s, 6))
    Pp = out_f[6 * s : 42 * s].reshape((s, 6, 6))
    rel = out_f[42 * s : 48 * s].reshape((s, 6))
    history = out_f[48 * s : 52 * s].reshape((s, 4))
    pv = out_f[52 * s : 52 * s + 6].reshape((2, 3))
    ok = _position_velocity_kernel(pose_rows, now_s, params[_SP_POSE_TIMEOUT], pv)
    # (out_of_view_keep_s_at: only while scans arrive is an unseen track out of view)
    keep_s = 0.0
    if now_s - last_scan_s <= params[_SP_SCAN_TIMEOUT]:
        keep_s = params[_SP_OUT_OF_VIEW_KEEP]
    tentative, coasting, k = _snapshot_rows_kernel(
        XF[:, 0:6], P_all, XF[:, 6:], IX[:, 0:_NI], n_tracks, out_i[s : 2 * s], _CHOOSE_FRESH,
        now_s, params[_SP_STALE], keep_s,
        int(params[_SP_OUT_OF_VIEW_MISSES]), params[_SP_Q], pv[0], pv[1], params[_SP_CONFIDENT],
        params[_SP_STATIC], Xp, Pp, rel, flags, history, out_i[0:s],
    )  # fmt: skip
    return int(ok), tentative, coasting, k


# _snapshot_rows_kernel's outputs (_outputs): a block, then its views flags, Xp, Pp, rel,
# history, pv, the work arrays track_ids, idx, and the float and int parts as
# _snapshot_kernel takes them
_Outputs = tuple[
    NDArray[np.uint8], NDArray[np.bool_], F64, F64, F64, F64, F64, NDArray[np.int64],
    NDArray[np.int64], F64, NDArray[np.int64],
]  # fmt: skip


def _outputs(size: int, pool: ArrayPool[_Outputs]) -> _Outputs:
    """_snapshot_rows_kernel's output arrays for ``size`` tracks and the vehicle's position
    and velocity rows: a set of ``pool``'s that nothing refers to any more (no reader of an
    earlier snapshot sees it change), else a new one kept there. The set (reuse.carve: views
    of one block, made with it): flags (size, 2), Xp (size, 6), Pp (size, 6, 6), rel (size,
    6), history (size, 4), pv (2, 3), then room for the track ids and the fresh tracks'
    indices (size,) (never handed out: the snapshot takes the ids as a list). The snapshot
    hands out new views of them only (reuse: the block then counts every holder)."""
    # (room for a few tracks more, so that the same arrays serve while the count varies)
    size = _MIN_ROWS if size <= _MIN_ROWS else 1 << (size - 1).bit_length()  # (a power of 2)
    out = pool.take(size)
    if out is not None:
        return out
    return pool.make(size, lambda: _new_outputs(size))


def _new_outputs(s: int) -> _Outputs:
    """A new _outputs set for s tracks: a block carved into the float rows (_snapshot_kernel's
    out_f, in its layout: Xp, Pp, rel, history, pv), the flags and the ints (track ids, then
    the indices), then views of those."""
    parts = carve(((52 * s + 6,), np.float64), ((s, 2), np.bool_), ((2 * s,), np.int64))
    block, out_f, flags, out_i = parts
    return (  # type: ignore[return-value]  # (carve's specs)
        block, flags, out_f[0 : 6 * s].reshape(s, 6), out_f[6 * s : 42 * s].reshape(s, 6, 6),
        out_f[42 * s : 48 * s].reshape(s, 6), out_f[48 * s : 52 * s].reshape(s, 4),
        out_f[52 * s :].reshape(2, 3), out_i[0:s], out_i[s:], out_f, out_i,
    )  # fmt: skip


_MIN_ROWS = 16  # (a power of 2)
# Snapshots the daemon holds at once: the newest decision's, and a record's being written
# (more held: new arrays, as before)
_SNAPSHOT_SETS = 3


def _stacked_estimates(
    tracker: Tracker,
    tcfg: TrackerConfig,
    now_s: float,
    p_veh: F64,
    v_veh: F64,
    chosen: Sequence[int] | NDArray[np.int64] | None,
    pool: ArrayPool[_Outputs],
    out_of_view_keep_s: float | None = None,
) -> tuple[int, int, StackedTracks | tuple[()]]:
    """(tentative tracks, coasting ones (confirmed, not updated within stale_after_s), the
    fresh ones predicted to ``now_s``, nearest first, stacked) at now_s (_snapshot_rows_kernel
    on the tracker's stacked rows; their TrackEstimate objects are built only if a reader
    asks: the daemon's per-scan readers use the rows). ``chosen``: these tracks (indices into
    tracker.tracks) instead of the fresh ones (and no counts). ``pool``: see _outputs (the
    caller's own). ``out_of_view_keep_s``: the one in force (out_of_view_keep_s_at), the
    tracker's by default."""
    rows = tracker.rows()  # (read, not written)
    if chosen is None:
        size, k_in = rows.n, _CHOOSE_FRESH
    else:
        given = np.asarray(chosen, dtype=np.int64)
        size = k_in = given.shape[0]
        if size and not (given.min() >= 0 and given.max() < rows.n):  # (the kernel reads rows)
            raise IndexError(f"track indices {given.tolist()} outside 0..{rows.n - 1}")
    if size == 0:
        return 0, 0, ()
    _, flags, Xp, Pp, rel, history, _, track_ids, idx, _, _ = _outputs(size, pool)
    if chosen is not None:
        idx = given
    # (p_veh, v_veh: position_velocity_at's own float64 3-vectors)
    tentative, coasting, k = _snapshot_rows_kernel(
        rows.X, rows.P, rows.F, rows.IC, rows.n, idx, k_in, float(now_s),
        tcfg.stale_after_s,
        tcfg.out_of_view_keep_s if out_of_view_keep_s is None else out_of_view_keep_s,
        tcfg.out_of_view_max_misses,
        tcfg.accel_noise_m2_s3, p_veh, v_veh,
        tcfg.confident_position_sigma_m, tcfg.static_speed_m_s, Xp, Pp, rel, flags, history,
        track_ids,
    )  # fmt: skip
    if k == 0:  # (nothing written, nothing handed out)
        return tentative, coasting, ()
    # (the rows written, as new views: see _outputs)
    Xp, Pp, rel, flags, history = Xp[:k], Pp[:k], rel[:k], flags[:k], history[:k]
    track_ids = track_ids[:k]
    # The rows are nearest first, the tracks' scalars with them, captured now (the tracks
    # move on, the snapshot must not).
    fresh = StackedTracks.of_pool_rows(track_ids.tolist(), Xp, rel, Pp, flags, history, k, now_s)
    return tentative, coasting, fresh


_OK, _UNKNOWN = PerceptionStatus.OK, PerceptionStatus.UNKNOWN
# One accepted ScanResult a scan, through its slots' setters unrolled (positional_constructor's
# loop costs twice as much): ImportError if the fields are not these.
(
    _set_accepted, _set_reason, _set_n_points, _set_measurements, _set_pairs, _set_points,
) = slot_setters(
    ScanResult, ("accepted", "reason", "n_points", "measurements", "pairs", "points")
)  # fmt: skip
_new_object = object.__new__


class Perception:
    """Scanners' mounts + one tracker. See the package docstring for the data flow."""

    def __init__(self, mounts: Sequence[ScannerMount], config: PerceptionConfig | None = None):
        if not mounts:
            raise ConfigError("perception needs at least one scanner mount")
        names = [m.name for m in mounts]
        if len(set(names)) != len(names):
            raise ConfigError(f"scanner names must be unique, got {names}")
        self.config = config or PerceptionConfig()
        self.tracker = Tracker(self.config.tracker)
        self._snapshot_arrays: ArrayPool[_Outputs] = ArrayPool(_SNAPSHOT_SETS)  # (_outputs)
        # (snapshot's _snapshot_params, with the config they were made of)
        self._snapshot_params: tuple[PerceptionConfig | None, F64] = (None, np.zeros(0))
        # (points_and_measurements' arrays: a ScanResult is seldom kept past its scan)
        self._scan_arrays: ArrayPool[ScanArrays] = ArrayPool(2)
        # (process_scan's scan_end_s terms: timing model, values, wire time, fixed latency)
        self._end_lags: tuple[BeamTimingModel | None, int, float, float] = (None, -1, 0.0, 0.0)
        self._scanners = {m.name: _ScannerState(m) for m in mounts}

    def _reject(
        self, st: _ScannerState, reason: str, points: ScanPoints | None = None
    ) -> ScanResult:
        st.problem = reason
        st.rejected += 1
        return ScanResult(False, reason, 0, (), (), points)

    def process_scan(
        self,
        scan: Scan,
        poses: Sequence[PoseSample],
        scanner: str | None = None,
        ground_down_m: float | None = None,
    ) -> ScanResult:
        """Turn one scan into points and measurements and update the tracks.

        ``poses``: the vehicle's pose history (time-sorted, companion clock) covering the scan.
        ``ground_down_m`` overrides the configured ground plane (e.g. from a range finder).
        """
        name = scanner if scanner is not None else next(iter(self._scanners))
        st = self._scanners.get(name)
        if st is None:
            raise ConfigError(f"unknown scanner {name!r}; configured: {sorted(self._scanners)}")
        cfg = self.config
        # Equal stamps are not out of order: two telegrams whose last bytes came in one read
        # (a busy host) carry that read's time; the second is the newer scan and is used.
        if scan.received_s < st.last_received_s:
            st.out_of_order += 1
            return self._reject(
                st,
                f"scan from {name!r} out of order ({scan.received_s:.3f} s after "
                f"{st.last_received_s:.3f} s): skipped",
            )
        if scan.received_s == st.last_received_s:
            st.same_stamp += 1
        st.last_received_s = scan.received_s
        n = int(scan.ranges_m.shape[0])
        if n == 0:
            return self._reject(st, f"scan from {name!r} has no values")
        # (the last beam's time, timing.scan_end_s: received - wire time - latency, the two
        # taken once per scan length)
        timing = cfg.timing
        lags = self._end_lags
        if lags[0] is not timing or lags[1] != n:
            lags = self._end_lags = (timing, n, timing.wire_time_s(n), timing.fixed_latency_s)
        end_s = scan.received_s - lags[2] - lags[3]
        # (the points and their segments in one compiled call: a rejected scan's segments
        # are computed and dropped, which changes nothing the tracker sees)
        points, measurements = points_and_measurements(
            scan, st.mount, poses, timing, cfg.max_pose_extrapolation_s, cfg.segmentation,
            ground_down_m, end_s, self._scan_arrays,
        )  # fmt: skip
        if points.n_blind > cfg.max_blind_fraction * n:
            return self._reject(
                st, f"{points.n_blind} of {n} returns dazzled or unusable (sensor blinded)", points
            )
        newest_pose = poses[-1].time_s if poses else -math.inf
        if newest_pose < end_s - cfg.max_pose_extrapolation_s:
            return self._reject(
                st,
                f"attitude older than the scan: newest pose {end_s - newest_pose:.3f} s before "
                "the scan's last beam",
                points,
            )
        tilt = st.mount.tilt
        if type(tilt) is not FixedTilt:  # (a fixed tilt has no problem: "")
            tilt_problem = tilt.problem(scan.received_s)
            if tilt_problem:
                return self._reject(st, tilt_problem, points)
        if points.n_untimed:  # (none untimed: no need to count the valid returns)
            n_valid = int(np.count_nonzero(scan.codes == _MEASURED))  # scan.valid, minus the enum
            if points.n_untimed > 0.5 * max(n_valid, 1):
                return self._reject(
                    st,
                    f"{points.n_untimed} of {n_valid} returns without tilt or pose at their time",
                    points,
                )
        # (the angles' extremes come with the points, computed once per angle grid)
        pairs = self.tracker.process_flat(
            measurements, points, points.angle_min_rad, points.angle_max_rad
        )
        st.last_accepted_s = scan.received_s
        st.problem = ""
        # (ScanResult(True, "", ...) without the frozen __init__: one per scan)
        result: ScanResult = _new_object(ScanResult)
        _set_accepted(result, True)
        _set_reason(result, "")
        _set_n_points(result, points.beam_index.shape[0])  # (one a return, as its points)
        _set_measurements(result, measurements)
        _set_pairs(result, pairs)
        _set_points(result, points)
        return result

    def _estimates(
        self, chosen: Sequence[int] | NDArray[np.int64], now_s: float, p_veh: F64, v_veh: F64
    ) -> StackedTracks | tuple[()]:
        """The tracks ``chosen`` (indices into tracker.tracks) predicted to ``now_s``, nearest
        first, stacked (_stacked_estimates of those tracks)."""
        return _stacked_estimates(
            self.tracker, self.config.tracker, now_s, p_veh, v_veh, chosen, self._snapshot_arrays
        )[2]

    def snapshot(self, now_s: float, poses: Sequence[PoseSample]) -> PerceptionSnapshot:
        """Confirmed fresh tracks predicted to ``now_s``, and whether perception can be trusted."""
        cfg = self.config
        tracker = self.tracker
        tracker.prune(now_s)
        reasons = []
        last_scan_s = -math.inf
        for name, st in self._scanners.items():
            if st.last_accepted_s > last_scan_s:
                last_scan_s = st.last_accepted_s
            if st.problem:
                reasons.append(f"{name}: {st.problem}")
            elif now_s - st.last_accepted_s > cfg.scan_timeout_s:
                reasons.append(f"{name}: no scan for {now_s - st.last_accepted_s:.2f} s")
            tilt = st.mount.tilt
            if type(tilt) is not FixedTilt:  # (a fixed tilt has no problem: "")
                tilt_problem = tilt.problem(now_s)
                if tilt_problem and tilt_problem not in st.problem:
                    reasons.append(f"{name}: {tilt_problem}")
        pose_rows = window_rows(poses)
        if pose_rows is None:
            pose_rows = plain_pose_rows(poses)
        # The vehicle's position and velocity (position_velocity_at), then the tentative,
        # coasting and fresh tracks sorted on the tracker's stacked rows, in one kernel call
        # (_stacked_estimates' arithmetic).
        # (the configuration's scalars as one array, made again when the config object is
        # another: a frozen one, so the same object has the same values)
        params = self._snapshot_params
        if params[0] is not cfg:
            params = self._snapshot_params = (cfg, _snapshot_params(cfg))
        rows = tracker.rows()  # (read, not written)
        n_tracks = rows.n
        _, flags, Xp, Pp, rel, history, pv, track_ids, _, out_f, out_i = _outputs(
            n_tracks, self._snapshot_arrays
        )
        pose_ok, tentative, coasting, k = _snapshot_kernel(
            pose_rows, float(now_s), last_scan_s, params[1], rows.XF, rows.P, rows.IX, n_tracks,
            out_f, flags, out_i,
        )  # fmt: skip
        if not pose_ok:
            reasons.append("no vehicle pose at the snapshot time")
        fresh: StackedTracks | tuple[()]
        if k == 0:  # (no track written, none handed out)
            fresh = ()
        else:
            # The rows written, the first k, as new views (never the pool's own view objects,
            # which a holder could keep without the block counting it: see reuse; of_pool_rows
            # makes them). The rows are nearest first, the tracks' scalars with them, captured
            # now (the tracks move on, the snapshot must not).
            ids = track_ids.tolist()[:k]
            fresh = StackedTracks.of_pool_rows(ids, Xp, rel, Pp, flags, history, k, now_s)
        # (the vehicle's position and velocity as new views, as the tracks')
        return new_snapshot(
            now_s, _UNKNOWN if reasons else _OK, "; ".join(reasons) if reasons else "", fresh,
            pv[0], pv[1], coasting, tentative,
        )  # fmt: skip
