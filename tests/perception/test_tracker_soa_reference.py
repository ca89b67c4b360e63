"""The tracker's stacked state (tracker._Rows, one _scan_kernel call a scan) decides exactly as
the per-track objects did: a plain tracker written here the way Tracker.process was before the
state was stacked (one Python object per track: deques of opportunities and radii, Python
floats, the M-of-N test over a list), using the same compiled maths for the gate, the bands,
the pair updates and the visibility/spawn tests, is fed the same scans. After every scan both
must hold the same tracks in the same order with bit-identical state and bookkeeping.

Scenes: spheres crossing each other (the assignment's solver), leaving the field of view
(misses, deletion), a wall (tall bands), level and nodding mounts, configurations that confirm
at birth, expire radii within a few scans, and trackers whose rings start tiny (growth inside
process)."""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
import pytest
from numpy.typing import NDArray
from perception_synth import SineNod, random_balls, world_scans

from companion.perception.assignment import assign
from companion.perception.points import ScanPoints
from companion.perception.segmentation import (
    MeasurementArrays,
    Measurements,
)
from companion.perception.tracker import (
    Tracker,
    TrackerConfig,
    TrackStatus,
    _bands_kernel,
    _bookkeeping_kernel,
    _gated_costs_kernel,
    _pair_indices,
    _pairs_kernel,
    _pairs_work,
    _Rows,
)
from companion.types import PoseSample
from sitl_mock.world import World, box, sphere

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]
NOD_RAD = math.radians(4.0)
_CAP = 1024  # the plain tracks' band deques: never full in these scenes


@dataclass
class _PlainTrack:
    track_id: int
    x: F64
    P: F64
    time_s: float
    born_s: float
    last_update_s: float
    status: TrackStatus = TrackStatus.TENTATIVE
    confirmed_s: float | None = None
    updates: int = 1
    opportunities: deque[bool] = field(default_factory=lambda: deque(maxlen=32))
    radii: deque[tuple[float, float]] = field(default_factory=deque)
    band: F64 = field(default_factory=lambda: np.zeros((2, _CAP, 2)))
    band_idx: NDArray[np.int64] = field(default_factory=lambda: np.zeros(4, dtype=np.int64))
    band_lo_m: float = 0.0
    band_hi_m: float = 0.0
    radius_m: float = 0.0

    def add_radius(self, time_s: float, radius_m: float, window_s: float) -> None:
        self.radii.append((time_s, radius_m))
        self.radius_m = radius_m if len(self.radii) == 1 else max(self.radius_m, radius_m)
        self.expire_radii(time_s - window_s)

    def expire_radii(self, before_s: float) -> float:
        dropped_max = False
        while len(self.radii) > 1 and self.radii[0][0] < before_s:
            _, r = self.radii.popleft()
            dropped_max = dropped_max or r >= self.radius_m
        if dropped_max:
            self.radius_m = max(r for _, r in self.radii)
        return self.radius_m


class _PlainTracker:
    """Tracker.process as it was with a Python object per track."""

    def __init__(self, cfg: TrackerConfig) -> None:
        self.cfg = cfg
        self.tracks: list[_PlainTrack] = []
        self.next_id = 1
        self.deleted = 0
        self.last_scan_s = -math.inf

    def _bands(
        self, trs: list[_PlainTrack], ti: I64, mj: I64, arr: MeasurementArrays, born: F64
    ) -> F64:
        B = np.array([t.band for t in self.tracks]).reshape(len(self.tracks), 2, _CAP, 2)
        BI = np.array([t.band_idx for t in self.tracks], dtype=np.int64).reshape(-1, 4)
        out = np.empty((ti.shape[0], 6))
        done = _bands_kernel(
            B, BI, ti, mj, arr.time_s, arr.down_min_m, arr.down_max_m, born,
            self.cfg.height_window_s, 2.0, 0, out,
        )  # fmt: skip
        assert done == ti.shape[0]
        for n, t in enumerate(self.tracks):
            t.band, t.band_idx = B[n].copy(), BI[n].copy()
        for t, (lo, hi) in zip(trs, out[:, 4:6].tolist(), strict=True):
            t.band_lo_m, t.band_hi_m = lo, hi
        return out

    def process(self, ms: Measurements, scan: ScanPoints) -> list[tuple[int, int]]:
        cfg, arr, tracks = self.cfg, ms.arrays, self.tracks
        t_mid = scan.scan_mid_s
        n_t, n_m = len(tracks), arr.time_s.shape[0]
        if n_t == 0 and n_m == 0:
            return []
        self.last_scan_s = t_mid
        X = np.array([t.x for t in tracks]).reshape(n_t, 6)
        P = np.array([t.P for t in tracks]).reshape(n_t, 6, 6)
        time_s = np.array([t.time_s for t in tracks])
        radius = np.array([t.radius_m for t in tracks])
        lo = np.array([t.band_lo_m for t in tracks])
        hi = np.array([t.band_hi_m for t in tracks])
        born = np.array([t.born_s for t in tracks])
        status = np.array([1.0 if t.status is TrackStatus.TENTATIVE else 0.0 for t in tracks])
        pred_pos, cost = np.zeros((n_t, 3)), np.zeros((n_t, n_m))
        if n_t:
            _gated_costs_kernel(
                X, P, time_s, radius, lo, hi, t_mid, cfg.accel_noise_m2_s3, cfg.height_gate_m,
                arr.near_ne_m, arr.los_ne, arr.radius_m, arr.horizontal_cov_m2, arr.down_min_m,
                arr.down_max_m, pred_pos, cost,
            )  # fmt: skip
        pairs = assign(cost, cfg.gate_chi2)
        result = [(tracks[i].track_id, j) for i, j in pairs]
        ti, mj = (a.copy() for a in _pair_indices(pairs))
        if pairs:
            pair_f = self._bands([tracks[i] for i, _ in pairs], ti, mj, arr, born)[:, 0:4]
            _pairs_kernel(
                X, P, time_s, radius, ti, mj, arr.time_s, arr.radius_m, arr.down_min_m,
                arr.down_max_m, arr.normal_ned, arr.inplane_var_m2, pair_f, arr.near_ne_m,
                arr.los_ne, arr.horizontal_cov_m2, arr.near_down_m, arr.occluded,
                arr.points_ne_m, arr.ne_offsets, arr.points_uv_m, arr.uv_offsets,
                cfg.sphere_min_span_fraction, cfg.accel_noise_m2_s3, cfg.height_window_s,
                cfg.band_fit_fraction, cfg.tall_margin_m, cfg.tall_speed_allowance_m_s,
                cfg.sphere_gate_chi2, *_pairs_work(len(pairs)),
            )  # fmt: skip
            for n, t in enumerate(tracks):
                t.x, t.P = X[n].copy(), P[n].copy()
        m_time, m_radius, m_occ = arr.time_s.tolist(), arr.radius_m.tolist(), arr.occluded.tolist()
        for i, j in pairs:
            t, t_j = tracks[i], m_time[j]
            t.time_s = t_j
            t.last_update_s = max(t.last_update_s, t_j)
            t.updates += 1
            t.opportunities.append(True)
            if not m_occ[j]:
                t.add_radius(t_j, m_radius[j], cfg.radius_window_s)
        cutoff = t_mid - cfg.radius_window_s
        radius_now = np.array([t.expire_radii(cutoff) for t in tracks], dtype=np.float64)
        visible = np.empty(n_t, dtype=np.bool_)
        spawn = np.empty(n_m, dtype=np.int64)
        n_spawn = _bookkeeping_kernel(
            X, pred_pos, status, ti, mj, radius, radius_now, scan.R_ned_from_scanner_mid,
            scan.origin_mid_ned_m, scan.angle_min_rad, scan.angle_max_rad, cfg.max_range_m,
            arr.center_ned_m, arr.radius_m, cfg.spawn_separation_m, 2.0, visible, spawn,
        )  # fmt: skip
        for i in np.flatnonzero(visible).tolist():
            tracks[i].opportunities.append(False)
        for j in spawn[:n_spawn].tolist():
            self._spawn(arr, j)
        self.prune(t_mid)
        return result

    def _spawn(self, arr: MeasurementArrays, j: int) -> None:
        cfg = self.cfg
        a = arr
        t_s, r_m = float(a.time_s[j]), float(a.radius_m[j])
        P = np.zeros((6, 6))
        P[0:2, 0:2] = a.horizontal_cov_m2[j]
        P[3:6, 3:6] = cfg.init_velocity_sigma_m_s**2 * np.eye(3)
        x = np.concatenate([a.center_ned_m[j], np.zeros(3)])
        t = _PlainTrack(self.next_id, x, P, t_s, t_s, t_s)
        t.opportunities.append(True)
        t.add_radius(t_s, r_m, cfg.radius_window_s)
        band = np.empty((1, 6))
        _bands_kernel(
            t.band[None], t.band_idx[None], np.zeros(1, dtype=np.int64),
            np.array([j], dtype=np.int64), a.time_s, a.down_min_m, a.down_max_m,
            np.array([t_s]), cfg.height_window_s, 2.0, 0, band,
        )  # fmt: skip
        t.x[2], t.P[2, 2], _, _, t.band_lo_m, t.band_hi_m = band[0].tolist()
        self.next_id += 1
        self.tracks.append(t)
        self._keep(t, t_s)

    def _keep(self, t: _PlainTrack, now_s: float) -> bool:
        cfg = self.cfg
        if t.status is TrackStatus.CONFIRMED:
            age_s = now_s - t.last_update_s
            misses = 0
            for seen in reversed(list(t.opportunities)):
                if seen:
                    break
                misses += 1
            blind = now_s - self.last_scan_s > cfg.stale_after_s  # no scan looked away from it
            out_of_view = age_s <= cfg.out_of_view_keep_s and misses <= cfg.out_of_view_max_misses
            if out_of_view and not blind:
                return age_s <= max(cfg.delete_after_s, cfg.out_of_view_keep_s)  # out of view
            return age_s <= cfg.delete_after_s
        window = list(t.opportunities)[-cfg.confirm_window :]
        span = t.last_update_s - t.born_s
        if sum(window) >= cfg.confirm_hits and span >= cfg.confirm_min_span_s:
            t.status = TrackStatus.CONFIRMED
            t.confirmed_s = now_s
            return True
        if len(window) - sum(window) > cfg.confirm_window - cfg.confirm_hits:
            return False
        return now_s - t.last_update_s <= cfg.tentative_delete_after_s

    def prune(self, now_s: float) -> None:
        keep = [t for t in self.tracks if self._keep(t, now_s)]
        self.deleted += len(self.tracks) - len(keep)
        self.tracks = keep


def _world(seed: int) -> World:
    balls = random_balls(np.random.default_rng(seed), 5, (6, 16), (-6, 6), (-10.5, -9.5), 2.0)
    crossing = (
        sphere("x1", 0.5, [10.0, -3.0, -10.0], [0.0, 2.0, 0.0]),
        sphere("x2", 0.5, [10.6, 3.0, -10.0], [0.0, -2.0, 0.0]),
    )
    return World(
        (*balls, *crossing, box("wall", [0.5, 6.0, 4.0], [19.0, 2.0, -10.0])), ground_down_m=0.0
    )


def _vehicle(t: float) -> PoseSample:
    return PoseSample(t, np.array([0.5 * t, 0.1 * t, -10.0]), np.array([0.5, 0.1, 0.0]),
                      0.0, 0.0, 0.2 * math.sin(t))  # fmt: skip


@functools.cache
def _made_scans(seed: int, nod: bool, n: int) -> tuple[list[tuple[Measurements, ScanPoints]], str]:
    scans = world_scans(_world(seed), _vehicle, SineNod() if nod else None, 0.05, seed, n)
    return scans, _digest(scans)


def _digest(scans: list[tuple[Measurements, ScanPoints]]) -> str:
    h = hashlib.sha256()
    for ms, points in scans:
        for a in (*ms.rows, *(getattr(points, f.name) for f in dataclasses.fields(points))):
            h.update(a.tobytes() if isinstance(a, np.ndarray) else repr(a).encode())
    return h.hexdigest()


def _scans(seed: int, nod: bool, n: int) -> list[tuple[Measurements, ScanPoints]]:
    """The scans of a seed's world, ray cast once for its six cases (three quarters of a
    case's time): each case gets new Measurements of the same rows (its lazily made arrays
    and objects its own), and checks at its end that the rows and points it was fed are as
    they were made (:func:`_unchanged`), so no case sees what another left."""
    scans, _ = _made_scans(seed, nod, n)
    return [(Measurements(ms.rows, ms._scanner), points) for ms, points in scans]


def _unchanged(seed: int, nod: bool, n: int) -> bool:
    scans, digest = _made_scans(seed, nod, n)
    return _digest(scans) == digest


def _same(a: float, b: float) -> bool:
    return a == b or (math.isnan(a) and math.isnan(b))


def _compare(soa: Tracker, plain: _PlainTracker) -> None:
    assert [t.track_id for t in soa.tracks] == [t.track_id for t in plain.tracks]
    assert soa.deleted == plain.deleted
    X, P = soa.stacked_state()
    for n, (a, b) in enumerate(zip(soa.tracks, plain.tracks, strict=True)):
        np.testing.assert_array_equal(a.x, b.x)
        np.testing.assert_array_equal(a.P, b.P)
        np.testing.assert_array_equal(X[n], b.x)
        np.testing.assert_array_equal(P[n], b.P)
        assert (a.time_s, a.born_s, a.last_update_s) == (b.time_s, b.born_s, b.last_update_s)
        assert a.status is b.status and a.confirmed_s == b.confirmed_s
        assert a.updates == b.updates
        assert list(a.opportunities) == list(b.opportunities)
        assert list(a.radii) == list(b.radii) and _same(a.radius_m(), b.radius_m)
        assert _same(a.band_lo_m, b.band_lo_m) and _same(a.band_hi_m, b.band_hi_m)


CONFIGS = {
    "default": TrackerConfig(),
    "confirm_at_birth": TrackerConfig(confirm_hits=1, confirm_window=1, confirm_min_span_s=0.0),
    "short_windows": TrackerConfig(
        radius_window_s=0.08,
        height_window_s=0.1,
        delete_after_s=0.3,
        stale_after_s=0.1,
        tentative_delete_after_s=0.15,
        confirm_hits=4,
        confirm_window=6,
    ),
}


@pytest.mark.parametrize("tiny_rings", [False, True])
@pytest.mark.parametrize("config", list(CONFIGS))
@pytest.mark.parametrize(("seed", "nod"), [(1, False), (2, True), (3, True)])
def test_stacked_tracker_decides_as_the_per_track_objects(
    seed: int, nod: bool, config: str, tiny_rings: bool
) -> None:
    cfg = CONFIGS[config]
    soa, plain = Tracker(cfg), _PlainTracker(cfg)
    if tiny_rings:  # the deques and rings grow inside process (_scan_kernel's -1 and -2)
        soa._rows = _Rows(1, 1, 1)
    pairs = tracked = 0
    rng = np.random.default_rng(seed)
    for k, (ms, points) in enumerate(_scans(seed, nod, 75)):
        got = soa.process(ms, points, points.angle_min_rad, points.angle_max_rad)
        want = plain.process(ms, points)
        assert got == want
        _compare(soa, plain)
        pairs += len(got)
        tracked += len(soa.tracks)
        # the snapshot's prune at a later time, now and then (deletes coasting tracks)
        if k % 5 == 4:
            later = points.scan_mid_s + float(rng.uniform(0.0, 2.2))
            soa.prune(later)
            plain.prune(later)
            _compare(soa, plain)
    assert pairs > 100 and tracked > 100
    assert soa.deleted > 0
    assert _unchanged(seed, nod, 75), "the trackers wrote into the scans they were fed"
    if tiny_rings:
        assert soa._rows.RR.shape[1] > 1 and soa._rows.B.shape[2] > 1
