"""Review (round 11): a snapshot's tracks (StackedTracks of a pool's rows, covariance and flags
as lazy views) and anything taken from them stay as they were while later scans and snapshots
run: the pool never writes a block a live object still shows."""

from __future__ import annotations

import gc
from typing import Any

import numpy as np
from perception_synth import history as _history
from perception_synth import scan as _scan

from companion.autopilot.state import pose_window
from companion.perception.mount import ScannerMount
from companion.perception.pipeline import Perception, PerceptionConfig
from companion.perception.reuse import ArrayPool
from companion.perception.snapshot import StackedTracks
from companion.perception.tracker import TrackerConfig


def _frozen(t: StackedTracks) -> tuple[np.ndarray, ...]:
    return (
        t.state_ned.copy(), t.rel_ned.copy(), t.covariance.copy(), t.flags.copy(),
        np.array(t.radius_m, dtype=np.float64),
    )  # fmt: skip


class _CountingPool(ArrayPool[Any]):
    """Counts the takes that found a set made for the key but in use (a live view of it)."""

    def __init__(self, size: int) -> None:
        super().__init__(size)
        self.refused = 0

    def take(self, key: object) -> Any:
        got = super().take(key)
        if got is None and key in self.keys:
            self.refused += 1
        return got


def _run(keep_what: str) -> int:
    cfg = PerceptionConfig(tracker=TrackerConfig(stale_after_s=1.0))
    per = Perception([ScannerMount()], cfg)
    samples = _history(np.random.default_rng(5), 600, 0.0)
    kept: list[tuple[object, tuple[np.ndarray, ...] | np.ndarray]] = []
    checked = 0
    # the case this test is about must arise: the snapshot pool held a set made for the key
    # asked for, and handed it out not because a kept object still showed its block
    pool = _CountingPool(per._snapshot_arrays._size)
    per._snapshot_arrays = pool  # (still empty: no scan yet)
    for i in range(60):
        received = 0.2 + i * 0.0133
        window = pose_window([s for s in samples if s.time_s <= received + 0.001])
        # the same objects every scan (a seeded scan), so tracks confirm and stay fresh
        per.process_scan(_scan(np.random.default_rng(1234), 361, received, "plain"), window)
        snap = per.snapshot(received + 0.001, window)
        tracks = snap.tracks
        if not isinstance(tracks, StackedTracks) or len(tracks) == 0:
            continue
        if keep_what == "tracks":
            kept.append((tracks, _frozen(tracks)))
        elif keep_what == "covariance":
            kept.append((tracks.covariance, tracks.covariance.copy()))
        elif keep_what == "flags":
            kept.append((tracks.flags, tracks.flags.copy()))
        elif keep_what == "estimate":
            e = tracks[0]
            kept.append((e, np.concatenate((e.covariance.ravel(), e.p_rel_ned_m, [e.confident]))))
        del snap, tracks
        # The young generations only: a full gc.collect() walks the whole test process's heap
        # (~0.3 s a scan late in a suite run, 20 s a test). A snapshot makes no reference
        # cycle: reference counting alone frees what is dropped (measured: the pools reuse the
        # same 59 scan and 11 snapshot sets with gc disabled as with a full collection), so a
        # young-generation pass still frees a cycle a later change would make in this scan.
        gc.collect(1)
        for obj, want in kept:
            checked += 1
            if isinstance(obj, StackedTracks):
                assert isinstance(want, tuple)
                for got, w in zip(_frozen(obj), want, strict=True):
                    np.testing.assert_array_equal(got, w)
            elif isinstance(obj, np.ndarray):
                np.testing.assert_array_equal(obj, want)
            else:
                got = np.concatenate(
                    (obj.covariance.ravel(), obj.p_rel_ned_m, [obj.confident])  # type: ignore[attr-defined]
                )
                np.testing.assert_array_equal(got, want)
    assert pool.refused > 0, "no kept object ever held a block the pool could have reused"
    return checked


def test_kept_stacked_tracks_do_not_change() -> None:
    assert _run("tracks") > 20


def test_a_kept_covariance_view_does_not_change() -> None:
    assert _run("covariance") > 20


def test_a_kept_flags_view_does_not_change() -> None:
    assert _run("flags") > 20


def test_a_kept_track_estimate_does_not_change() -> None:
    assert _run("estimate") > 20
