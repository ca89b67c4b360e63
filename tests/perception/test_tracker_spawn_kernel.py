"""Spawns inside the scan's kernel (tracker._spawn_rows_kernel) against the plain Python spawn it
replaced: each new row's state written out with numpy, the rows before them untouched, the
first M-of-N test at the measurement's time; and Tracker.process starting tracks (rows
reserved, views added, ids in order)."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest

from companion.perception.segmentation import Measurement, MeasurementArrays
from companion.perception.tracker import (
    _BORN,
    _CONF,
    _ID,
    _LAST,
    _NOPP,
    _OPP,
    _RAD,
    _T,
    _TENT,
    _UPD,
    Tracker,
    TrackerConfig,
    TrackStatus,
    _config_arrays,
    _Rows,
    _spawn_rows_kernel,
)


def _measurement(rng: np.random.Generator, t: float) -> Measurement:
    c = rng.normal(size=3) * 10.0
    a = rng.normal(size=(2, 2)) * 0.1
    lo = float(c[2] - rng.uniform(0.0, 1.0))
    return Measurement(
        time_s=t, center_ned_m=c, horizontal_cov_m2=a @ a.T + 0.01 * np.eye(2),
        radius_m=float(rng.uniform(0.1, 1.0)), n_points=5, scanner="s", range_m=10.0,
        down_min_m=lo, down_max_m=lo + float(rng.uniform(0.0, 2.0)),
    )  # fmt: skip


def _plain_row(arr: MeasurementArrays, j: int, cfg: TrackerConfig, track_id: int) -> dict[str, Any]:
    """The row the Python spawn wrote: x, P and the scalars."""
    t_s = float(arr.time_s[j])
    lo, hi = float(arr.down_min_m[j]), float(arr.down_max_m[j])
    half = 0.5 * (hi - lo)
    x = np.zeros(6)
    x[0:3] = arr.center_ned_m[j]
    x[2] = 0.5 * (lo + hi)
    P = np.zeros((6, 6))
    P[0:2, 0:2] = arr.horizontal_cov_m2[j]
    P[3:6, 3:6] = cfg.init_velocity_sigma_m_s**2 * np.eye(3)
    P[2, 2] = half**2 / 3.0 + 0.03**2 + 0.05**2
    confirmed = cfg.confirm_hits == 1 and cfg.confirm_min_span_s <= 0.0
    return {
        "x": x, "P": P, "t": t_s, "radius": float(arr.radius_m[j]), "lo": lo, "hi": hi,
        "id": track_id, "tentative": 0.0 if confirmed else 1.0,
        "confirmed_s": t_s if confirmed else math.nan,
    }  # fmt: skip


@pytest.mark.parametrize(("hits", "span"), [(3, 0.15), (1, 0.0)])
def test_spawned_rows_are_the_plain_spawns(hits: int, span: float) -> None:
    rng = np.random.default_rng(hits)
    cfg = TrackerConfig(confirm_hits=hits, confirm_min_span_s=span, init_velocity_sigma_m_s=7.3)
    cf, ci = _config_arrays(cfg)
    ms = [_measurement(rng, 5.0 + 0.01 * i) for i in range(5)]
    arr = MeasurementArrays.of(ms)
    rows = _Rows(8, 4, 4)
    rows.XF[:] = rng.normal(size=rows.XF.shape)  # garbage everywhere: the kernel zeroes
    rows.P[:] = rng.normal(size=rows.P.shape)
    rows.IX[:] = 7
    rows.B[:] = 3.0
    rows.RR[:] = 2.0
    rows.IX[:, 4:] = 0  # (the ring and deque indices of the two live rows: empty)
    before = [a[:2].copy() for a in rows.arrays]
    spawn = np.array([3, 0, 4], dtype=np.int64)
    _spawn_rows_kernel(
        rows.XF, rows.P, rows.IX, rows.B, rows.RR, 2, spawn, 40, arr.time_s, arr.center_ned_m,
        arr.radius_m, arr.horizontal_cov_m2, arr.down_min_m, arr.down_max_m, cf, ci,
    )  # fmt: skip
    for a, b in zip(rows.arrays, before, strict=True):
        np.testing.assert_array_equal(a[:2], b)  # the live rows untouched
    for s, j in enumerate(spawn.tolist()):
        r = 2 + s
        want = _plain_row(arr, j, cfg, 40 + s)
        np.testing.assert_array_equal(rows.X[r], want["x"])
        np.testing.assert_array_equal(rows.P[r], want["P"])
        assert rows.F[r, _T] == rows.F[r, _BORN] == rows.F[r, _LAST] == want["t"]
        assert rows.F[r, _RAD] == want["radius"]
        assert (rows.F[r, 4], rows.F[r, 5]) == (want["lo"], want["hi"])
        assert rows.F[r, _TENT] == want["tentative"]
        assert (math.isnan(want["confirmed_s"]) and math.isnan(rows.F[r, _CONF])) or rows.F[
            r, _CONF
        ] == want["confirmed_s"]
        assert rows.IC[r, _ID] == 40 + s and rows.IC[r, _UPD] == 1
        assert rows.IC[r, _OPP] == 1 and rows.IC[r, _NOPP] == 1
        assert rows.RI[r].tolist() == [0, 1]
        np.testing.assert_array_equal(rows.RR[r, 0], [want["t"], want["radius"]])
        np.testing.assert_array_equal(rows.RR[r, 1:], 0.0)
        assert rows.BI[r].tolist() == [0, 1, 0, 1]


def test_process_starts_tracks_in_measurement_order_with_room_made() -> None:
    rng = np.random.default_rng(3)
    tr = Tracker(TrackerConfig())
    tr._rows = _Rows(1, 2, 2)  # no room: the rows are reserved before the call
    ms = [_measurement(rng, 1.0) for _ in range(6)]
    for i, m in enumerate(ms):  # far apart: every one starts a track
        m.center_ned_m[:] = (30.0 * i, 0.0, 0.0)
    scan = _points(1.0)
    assert tr.process(ms, scan) == []
    assert [t.track_id for t in tr.tracks] == [1, 2, 3, 4, 5, 6]
    assert tr.rows().n == 6 and tr.rows().XF.shape[0] >= 7
    for t, m in zip(tr.tracks, ms, strict=True):
        assert t.status is TrackStatus.TENTATIVE
        np.testing.assert_array_equal(t.x[0:2], m.center_ned_m[0:2])
        assert t.radius_m() == m.radius_m and t.opportunities == (True,)
    X, _ = tr.stacked_state()
    np.testing.assert_array_equal(X, np.array([t.x for t in tr.tracks]))
    # the next scan sees the same measurements: each pairs with its own track, none spawned
    ms2 = [dataclasses.replace(m, time_s=1.1) for m in ms]
    pairs = tr.process(ms2, _points(1.1))
    assert pairs == [(i + 1, i) for i in range(6)] and len(tr.tracks) == 6


def _points(t: float) -> Any:
    """The scan fields Tracker.process reads (a level scanner at the origin, looking north)."""

    class _Scan:
        scan_mid_s = t
        R_ned_from_scanner_mid = np.eye(3)
        origin_mid_ned_m = np.zeros(3)

    return _Scan()
