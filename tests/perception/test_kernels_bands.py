"""The tracks' height bands (_bands_kernel on the tracker's stacked deques) are exactly what the
plain two-deque form gives (written out here as the tracker had it): the band's low and high,
its middle and variance, measurement after measurement, for times that go back now and then,
equal and NaN heights, tracks added and deleted between scans, and deques that outgrow their
capacity (the stack is grown and the pair carried on)."""

from __future__ import annotations

import math
from collections import deque

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.perception.segmentation import MeasurementArrays
from companion.perception.tracker import _BAND_CAPACITY, Track, Tracker


class _PlainBand:
    """The sliding-window minimum of the lows and maximum of the highs, as two deques."""

    def __init__(self) -> None:
        self.lows: deque[tuple[float, float]] = deque()
        self.highs: deque[tuple[float, float]] = deque()

    def add(self, time_s: float, lo_m: float, hi_m: float, window_s: float) -> tuple[float, ...]:
        lows, highs = self.lows, self.highs
        while lows and lows[-1][1] >= lo_m:
            lows.pop()
        lows.append((time_s, lo_m))
        while highs and highs[-1][1] <= hi_m:
            highs.pop()
        highs.append((time_s, hi_m))
        cutoff = time_s - window_s
        while len(lows) > 1 and lows[0][0] < cutoff:
            lows.popleft()
        while len(highs) > 1 and highs[0][0] < cutoff:
            highs.popleft()
        lo, hi = lows[0][1], highs[0][1]
        half = 0.5 * (hi - lo)
        return 0.5 * (lo + hi), half**2 / 3.0 + 0.03**2 + 0.05**2, hi - lo, lo, hi


def _arrays(times: list[float], lows: list[float], highs: list[float]) -> MeasurementArrays:
    """Measurement arrays with the fields the band reads (the rest zeros of the right shape)."""
    k = len(times)
    a = MeasurementArrays.of(())
    fields = {name: getattr(a, name) for name in MeasurementArrays._fields}
    for name, value in fields.items():
        fields[name] = np.zeros((k, *value.shape[1:]), dtype=value.dtype)
    fields["time_s"] = np.array(times, dtype=np.float64)
    fields["down_min_m"] = np.array(lows, dtype=np.float64)
    fields["down_max_m"] = np.array(highs, dtype=np.float64)
    fields["ne_offsets"] = np.zeros(k + 1, dtype=np.int64)
    return MeasurementArrays(**fields)


_Row = tuple[int, float, float, float]  # (track id, time, low, high)


def _same(a: float, b: float) -> bool:
    return a == b or (math.isnan(a) and math.isnan(b))


def _check(tracker: Tracker, plain: dict[int, _PlainBand], scans: list[list[_Row]]) -> None:
    """Each scan: a list of (track id, time, low, high); the ids not present are deleted."""
    window = tracker.config.height_window_s
    by_id = {tr.track_id: tr for tr in tracker.tracks}
    for scan in scans:
        ids = {tid for tid, *_ in scan}
        tracker.tracks = [tr for tr in tracker.tracks if tr.track_id in ids]  # deleted
        by_id = {tr.track_id: tr for tr in tracker.tracks}
        for tid, *_ in scan:
            if tid not in by_id:  # (a deleted id coming back is a new track)
                by_id[tid] = Track(tid, np.zeros(6), np.eye(6), 0.0, float(tid), 0.0)
                tracker.tracks.append(by_id[tid])
                plain[tid] = _PlainBand()
        index = {tr.track_id: i for i, tr in enumerate(tracker.tracks)}
        ti = np.array([index[tid] for tid, *_ in scan], dtype=np.int64)
        mj = np.arange(len(scan), dtype=np.int64)[::-1].copy()  # measurements in reverse
        rows = scan[::-1]
        arr = _arrays([r[1] for r in rows], [r[2] for r in rows], [r[3] for r in rows])
        born = np.array([tr.born_s for tr in tracker.tracks])
        trs = [tracker.tracks[i] for i in ti.tolist()]
        got = tracker._add_to_bands(trs, ti, mj, arr, born)
        for u, (tid, t, lo, hi) in enumerate(scan):
            want = plain[tid].add(t, lo, hi, window)
            mid, var, span, low, high = want
            row, expected = got[u].tolist(), [mid, var, span, float(tid), low, high]
            assert all(_same(g, w) for g, w in zip(row, expected, strict=True)), (u, row, want)
            tr = by_id[tid]
            assert _same(tr.band_lo_m, low) and _same(tr.band_hi_m, high)


HEIGHT = st.one_of(
    st.floats(-3.0, 3.0, allow_nan=False),
    st.sampled_from([0.0, 0.5, -0.5, 1.0]),  # equal heights: the deques' ties
    st.just(math.nan),
)


@settings(max_examples=150, deadline=None)
@given(
    st.lists(
        st.lists(
            st.tuples(st.integers(1, 5), st.floats(-0.05, 0.2), HEIGHT, HEIGHT),
            min_size=0,
            max_size=5,
            unique_by=lambda r: r[0],
        ),
        min_size=1,
        max_size=40,
    )
)
def test_bands_kernel_is_the_plain_deques(scans: list[list[_Row]]) -> None:
    tracker = Tracker()
    plain: dict[int, _PlainBand] = {}
    clock = 0.0
    timed = []
    for scan in scans:
        rows = []
        for tid, dt, lo, hi in scan:
            clock += dt  # mostly forward, sometimes back
            rows.append((tid, clock, lo, hi))
        timed.append(rows)
    _check(tracker, plain, timed)


def test_deques_outgrow_their_capacity() -> None:
    # rising lows and falling highs inside one window: every entry stays, the deques fill
    tracker = Tracker()
    plain: dict[int, _PlainBand] = {}
    n = 3 * _BAND_CAPACITY
    scans = [
        [(1, 0.001 * k, 0.01 * k, -0.01 * k), (2, 0.001 * k, 1.0 - 0.01 * k, 2.0 + 0.01 * k)]
        for k in range(n)
    ]
    _check(tracker, plain, scans)
    assert len(plain[1].lows) == n and len(plain[1].highs) == n
    assert tracker._band_capacity >= n and tracker.tracks[0].band.shape[1] >= n
    # a new track after the growth gets the grown capacity, and the window still expires
    later = [[(1, 10.0 + 0.5 * k, 0.3, 0.4), (3, 10.0 + 0.5 * k, 0.1 * k, 0.2)] for k in range(9)]
    _check(tracker, plain, later)
    assert len(plain[1].lows) == 1


def test_empty_pairs() -> None:
    tracker = Tracker()
    got = tracker._add_to_bands(
        [], np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), _arrays([], [], []),
        np.zeros(0),
    )  # fmt: skip
    assert got.shape == (0, 6)


def test_bands_kernel_on_seeded_random_heights() -> None:
    # arbitrary doubles (hypothesis favours round ones): the variance's square is Python's
    # half**2 (libm's pow), which differs from half * half in about one case in a thousand
    rng = np.random.default_rng(71)
    tracker = Tracker()
    plain: dict[int, _PlainBand] = {}
    scans, t = [], 0.0
    for _ in range(5000):
        t += float(rng.uniform(-0.005, 0.03))
        ids = rng.permutation(8)[: int(rng.integers(0, 9))] + 1
        lows = np.asarray(rng.normal(0.0, 2.0, ids.shape[0]), dtype=np.float64)
        highs = lows + rng.uniform(0.0, 3.0, ids.shape[0])
        scans.append(
            [
                (int(i), t, lo, hi)
                for i, lo, hi in zip(ids.tolist(), lows.tolist(), highs.tolist(), strict=True)
            ]
        )
    _check(tracker, plain, scans)
    # the inputs had bands whose variance the multiplication would have got wrong
    told = 0
    for scan in scans:
        for _, _, lo, hi in scan:
            half = 0.5 * (hi - lo)
            told += half**2 / 3.0 + 0.03**2 + 0.05**2 != half * half / 3.0 + 0.03**2 + 0.05**2
    assert told > 0
