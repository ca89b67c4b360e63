"""Review (round 11) of the tracker's in-place compaction of radius rings and height deques on a
deletion (70fdd69) and its work buffers carved from its own (1b6fa76, 8309edd): with many
objects appearing and vanishing (spawns, deletions, grown rings and buffers), a track the scan
did not update keeps its state, ring and deques exactly (a deleted one in its copy, a kept one
in its moved row), whichever rows moved around it."""

from __future__ import annotations

import numpy as np

from companion.autopilot.state import pose_window
from companion.perception.mount import FixedTilt, ScannerMount
from companion.perception.pipeline import Perception, PerceptionConfig
from companion.perception.tracker import TrackerConfig
from companion.types import PoseSample
from drivers.lms2xx.scan import Scan, SpecialValue


def _state(t: object) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[tuple[float, float], ...]]:
    return (t.x.copy(), t.P.copy(), t.band.copy(), t.radii)  # type: ignore[attr-defined]


def test_untouched_tracks_survive_deletions_and_moves() -> None:
    rng = np.random.default_rng(1114)
    n = 361
    angles = np.radians(np.arange(n) * 0.5)
    k_obj = 45  # (more tracks than the first buffers' 16 rows and 32 measurements)
    start, width = rng.integers(0, n - 8, k_obj), rng.integers(2, 9, k_obj)
    range_m = rng.uniform(3.0, 35.0, k_obj)
    on = rng.random(k_obj) < 0.5
    samples = [
        PoseSample(i * 0.01, np.array([0.0, 0.0, -5.0]), np.zeros(3), 0.0, 0.0, 0.0)
        for i in range(800)
    ]
    # (windows long enough that the radius rings and height deques grow)
    cfg = PerceptionConfig(tracker=TrackerConfig(radius_window_s=3.0, height_window_s=3.0))
    per = Perception([ScannerMount(tilt=FixedTilt(1.0))], cfg)
    tracker = per.tracker
    deletions = checked = 0
    for s in range(450):
        received = 0.3 + s * 0.0133
        on ^= rng.random(k_obj) < 0.03
        ranges = np.full(n, np.nan)
        codes = np.full(n, SpecialValue.NO_ECHO, dtype=np.uint8)
        for k in np.flatnonzero(on):
            a, w = start[k], width[k]
            ranges[a : a + w] = np.round(range_m[k] + rng.normal(0.0, 0.01, w), 2)
            codes[a : a + w] = SpecialValue.MEASURED
        before = {t.track_id: (t, _state(t)) for t in tracker.tracks}
        deleted_before = tracker.deleted
        window = pose_window([p for p in samples if p.time_s <= received + 0.001][-40:])
        result = per.process_scan(Scan(ranges, codes, angles, "cm", 0, received), window)
        updated = set(list(result.pairs)[0::2])
        if tracker.deleted > deleted_before:
            deletions += 1
        for tid, (track, (x, P, band, radii)) in before.items():
            if tid in updated:
                continue
            gx, gP, gband, gradii = _state(track)
            assert track.track_id == tid
            np.testing.assert_array_equal(gx, x)
            np.testing.assert_array_equal(gP, P)
            # (the deques may have grown: the live entries keep their places)
            np.testing.assert_array_equal(gband[:, : band.shape[1]], band)
            # an unmatched track's window only drops its oldest entries
            assert gradii == radii[len(radii) - len(gradii) :]
            checked += 1
    assert deletions > 20 and checked > 1000
    assert max(len(t.radii) for t in tracker.tracks) > 128  # (rings grown)


def test_a_band_view_taken_before_a_deletion_now_shows_another_track() -> None:
    """Pins 70fdd69's documented sharp edge (Track.band: "a view of the row until the tracker
    next deletes a track"): before it, ``keep`` made new arrays, so a band (like x and P) taken
    from a track kept that track's deques; now a band view of a deleted track shows the deques
    of the track moved into its row, while x, P and band_idx taken alike keep the deleted
    track's (they are still copied on a deletion). Readers must copy ``band`` to keep it."""
    from companion.perception.tracker import Track, Tracker

    def band(fill: float) -> np.ndarray:
        b = np.zeros((2, 64, 2))
        b[:, :3] = fill
        return b

    tracker = Tracker(TrackerConfig())
    idx = np.array([0, 3, 0, 3])
    old = Track(1, np.zeros(6), np.eye(6), 0.0, 0.0, 0.0, band=band(1.0), band_idx=idx)
    young = Track(2, np.ones(6), np.eye(6), 9.0, 9.0, 9.0, band=band(2.0), band_idx=idx)
    tracker.tracks = [old, young]
    tracker.rows()  # (taken into the tracker's rows)
    held_band, held_x = old.band, old.x
    tracker.prune(9.5)  # the tentative track 1, unseen for 9.5 s, is deleted
    assert [t.track_id for t in tracker.tracks] == [2]
    np.testing.assert_array_equal(held_x, np.zeros(6))  # x taken before: the deleted track's
    np.testing.assert_array_equal(old.band, band(1.0))  # the deleted track's own copy: right
    # the view taken before the deletion: now track 2's deques (in place, compacted)
    np.testing.assert_array_equal(held_band, band(2.0))
