"""The stacked tracker state's pieces against plain Python: the radius window's ring
(_radius_kernel) against the deque of (time, radius) tuples it replaced, the M-of-N bit ring
and deletion (_confirm_prune_kernel) against the list of booleans, the snapshot's rows
(_snapshot_rows_kernel) against numpy, and Track as a view of its row: tracks made by hand,
put into, taken out of and reordered in ``Tracker.tracks``, deleted tracks keeping their state."""

from __future__ import annotations

import math
from collections import deque

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.perception.pipeline import _snapshot_rows_kernel
from companion.perception.reuse import ArrayPool
from companion.perception.snapshot import StackedTracks
from companion.perception.tracker import (
    _CONF,
    _LAST,
    _NOPP,
    _OPP,
    _TENT,
    Track,
    Tracker,
    TrackerConfig,
    TrackStatus,
    _config_arrays,
    _confirm_prune_kernel,
    _radius_kernel,
    _Rows,
    predict,
)


class _PlainRadii:
    """Track.add_radius / expire_radii as they were (a deque of tuples, Python's max)."""

    def __init__(self) -> None:
        self.radii: deque[tuple[float, float]] = deque()
        self.radius = 0.0

    def add(self, t: float, r: float, window: float) -> None:
        self.radii.append((t, r))
        self.radius = r if len(self.radii) == 1 else max(self.radius, r)
        self.expire(t - window)

    def expire(self, before: float) -> float:
        dropped = False
        while len(self.radii) > 1 and self.radii[0][0] < before:
            _, r = self.radii.popleft()
            dropped = dropped or r >= self.radius
        if dropped:
            self.radius = max(r for _, r in self.radii)
        return self.radius


def _same(a: float, b: float) -> bool:
    return a == b or (math.isnan(a) and math.isnan(b))


RADIUS = st.one_of(
    st.floats(0.0, 2.0, allow_nan=False), st.sampled_from([0.5, 1.0]), st.just(math.nan)
)
STEP = st.tuples(st.booleans(), st.floats(-0.05, 0.3), RADIUS, st.floats(0.0, 0.5))


@settings(max_examples=200, deadline=None)
@given(st.lists(STEP, min_size=1, max_size=60))
def test_radius_ring_is_the_plain_deque(steps: list[tuple[bool, float, float, float]]) -> None:
    tr = Track(1, np.zeros(6), np.eye(6), 0.0, 0.0, 0.0)
    tr._s = _Rows(1, 2, 2)  # a tiny ring: it wraps and grows
    tr._s.n = 1
    plain = _PlainRadii()
    clock = 0.0
    for push, dt, r, window in steps:
        clock += dt  # mostly forward, sometimes back
        if push:
            tr.add_radius(clock, r, window)
            plain.add(clock, r, window)
        else:
            assert _same(tr.expire_radii(clock - window), plain.expire(clock - window))
        assert _same(tr.radius_m(), plain.radius)
        got, want = list(tr.radii), list(plain.radii)
        assert len(got) == len(want)
        assert all(a[0] == b[0] and _same(a[1], b[1]) for a, b in zip(got, want, strict=True))


def test_radius_kernel_returns_the_largest_and_keeps_the_newest() -> None:
    rows = _Rows(2, 2, 4)
    for t, r in ((0.0, 1.0), (0.1, 0.5), (0.2, 0.7)):
        _radius_kernel(rows.RR, rows.RI, rows.F, 1, True, t, r, -1.0)
    assert rows.F[1, 3] == 1.0 and rows.RI[1].tolist() == [0, 3]
    assert _radius_kernel(rows.RR, rows.RI, rows.F, 1, False, 0.0, 0.0, 0.05) == 0.7
    assert _radius_kernel(rows.RR, rows.RI, rows.F, 1, False, 0.0, 0.0, 9.0) == 0.7  # newest
    assert rows.RI[1, 1] - rows.RI[1, 0] == 1 and rows.RI[0].tolist() == [0, 0]  # row 0 alone


def _plain_misses(opp: list[bool]) -> int:
    """The missed opportunities since the last hit (the newest last)."""
    n = 0
    for seen in reversed(opp[-32:]):
        if seen:
            break
        n += 1
    return n


def _plain_confirmed_delay(cfg: TrackerConfig, opp: list[bool], age_s: float) -> float:
    """delete_after_s, or out_of_view_keep_s for a track that left the field of view: missed
    at most out_of_view_max_misses times since its last update, and within the keep."""
    out_of_view = age_s <= cfg.out_of_view_keep_s and (
        _plain_misses(opp) <= cfg.out_of_view_max_misses
    )
    return max(cfg.delete_after_s, cfg.out_of_view_keep_s) if out_of_view else cfg.delete_after_s


def _plain_keep(
    cfg: TrackerConfig, opp: list[bool], tentative: bool, born: float, last: float, now: float
) -> tuple[bool, bool]:
    """(kept, tentative after) as Tracker._confirm_and_prune_one was, with the out-of-view
    keep."""
    if not tentative:
        return now - last <= _plain_confirmed_delay(cfg, opp, now - last), False
    window = opp[-cfg.confirm_window :]
    if sum(window) >= cfg.confirm_hits and last - born >= cfg.confirm_min_span_s:
        return True, False
    if len(window) - sum(window) > cfg.confirm_window - cfg.confirm_hits:
        return False, True
    return now - last <= cfg.tentative_delete_after_s, True


@pytest.mark.parametrize("seed", range(8))
def test_confirm_prune_kernel_is_the_plain_m_of_n(seed: int) -> None:
    rng = np.random.default_rng(seed)
    hits = int(rng.integers(1, 6))
    cfg = TrackerConfig(
        confirm_hits=hits, confirm_window=int(rng.integers(hits, 40)),
        confirm_min_span_s=float(rng.choice([0.0, 0.15])),
        delete_after_s=float(rng.uniform(0.5, 3.0)),
        tentative_delete_after_s=float(rng.uniform(0.3, 2.0)),
        out_of_view_keep_s=float(rng.choice([0.0, rng.uniform(0.5, 4.0)])),
        out_of_view_max_misses=int(rng.integers(0, 12)),
    )  # fmt: skip
    cf, ci = _config_arrays(cfg)
    n = 60
    rows = _Rows(n, 2, 2)
    rows.n = n
    opps = []
    for i in range(n):
        opp = [bool(b) for b in rng.random(int(rng.integers(0, 45))) < rng.uniform()]
        if rng.random() < 0.4:  # then unseen a while (left the field of view, or missed)
            opp += [False] * int(rng.integers(0, 15))
        opps.append(opp)
        status = TrackStatus.TENTATIVE if rng.random() < 0.7 else TrackStatus.CONFIRMED
        tr = Track(i + 1, np.zeros(6), np.eye(6), 0.0, float(rng.uniform(0, 1)),
                   float(rng.uniform(0, 2)), opportunities=opp, status=status)  # fmt: skip
        rows.F[i], rows.IC[i] = tr._s.F[0], tr._s.IC[0]
        assert list(tr.opportunities) == opp[-32:]
    before = rows.F.copy()
    now = 2.5
    keep = np.zeros(n, dtype=np.bool_)
    horizon = np.full(1, math.inf)
    kept = _confirm_prune_kernel(rows.F, rows.IC, 0, n, now, cf, ci, keep, horizon)
    assert kept == int(keep.sum())
    lasts = rows.F[:, _LAST].tolist()
    delays = [
        cfg.tentative_delete_after_s
        if rows.F[i, _TENT] != 0.0
        else _plain_confirmed_delay(cfg, opps[i], now - lasts[i])
        for i in range(n)
    ]
    deadlines = [lasts[i] + delays[i] for i in range(n) if keep[i]]
    assert math.isinf(horizon[0]) if not deadlines else abs(horizon[0] - min(deadlines)) < 1e-12
    # a time every kept track passes the time test at, as the kernel computes it
    for i in range(n):
        if keep[i]:
            assert horizon[0] - lasts[i] <= delays[i]
    for i in range(n):
        # (the deque held the last 32 opportunities)
        tentative = before[i, _TENT] != 0.0
        want_keep, want_tent = _plain_keep(
            cfg, opps[i][-32:], tentative, before[i, 1], before[i, _LAST], now
        )
        assert bool(keep[i]) == want_keep, i
        assert (rows.F[i, _TENT] != 0.0) == want_tent
        confirmed_now = tentative and not want_tent
        assert rows.F[i, _CONF] == now if confirmed_now else math.isnan(rows.F[i, _CONF])
    # a range: only first..n-1 are looked at
    keep[:] = False
    assert _confirm_prune_kernel(rows.F, rows.IC, n, n, now, cf, ci, keep, horizon) == 0
    assert not keep.any()


def test_opportunity_bits_keep_the_last_32() -> None:
    opp = [True, False, False] * 15
    tr = Track(1, np.zeros(6), np.eye(6), 0.0, 0.0, 0.0, opportunities=opp)
    assert list(tr.opportunities) == opp[-32:]
    assert int(tr._s.IC[0, _NOPP]) == 32 and int(tr._s.IC[0, _OPP]) < 2**32
    assert list(Track(2, np.zeros(6), np.eye(6), 0.0, 0.0, 0.0).opportunities) == []


def _random_rows(rng: np.random.Generator, n: int) -> tuple[Tracker, _Rows]:
    tr = Tracker()
    tracks = []
    for i in range(n):
        A = rng.normal(size=(6, 6))
        t = Track(
            10 + i, rng.normal(size=6) * 5, A @ A.T + np.eye(6), float(rng.uniform(0, 1)),
            float(rng.uniform(0, 1)), float(rng.uniform(0, 1)), updates=int(rng.integers(1, 9)),
            status=TrackStatus.TENTATIVE if rng.random() < 0.3 else TrackStatus.CONFIRMED,
            opportunities=[True] + [False] * int(rng.integers(0, 6)),
        )  # fmt: skip
        t.add_radius(0.5, float(rng.uniform(0.1, 1)), 2.0)
        tracks.append(t)
    tr.tracks = tracks
    return tr, tr.rows()


@pytest.mark.parametrize("seed", range(6))
def test_snapshot_rows_kernel_is_numpy(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(0, 9))
    tr, rows = _random_rows(rng, n)
    if n > 1 and seed % 2:
        rows.X[1, 0] = np.nan  # a state gone NaN sorts last
    now, stale, q = 1.3, 0.6, 0.7
    # out of view: presented up to keep_s when missed at most max_misses times (0: off)
    keep_s, max_misses = (0.0, 0) if seed % 3 == 0 else (1.0, 2)
    p_veh, v_veh = rng.normal(size=3), rng.normal(size=3)
    out = (np.empty((n, 6)), np.empty((n, 6, 6)), np.empty((n, 6)), np.empty((n, 2), bool),
           np.empty((n, 4)), np.empty(n, np.int64))  # fmt: skip
    idx = np.empty(n, dtype=np.int64)
    tent, coast, k = _snapshot_rows_kernel(
        rows.X, rows.P, rows.F, rows.IC, n, idx, -1, now, stale, keep_s, max_misses, q, p_veh,
        v_veh, 1.0, 0.5, *out,
    )  # fmt: skip
    tracks = tr.tracks
    want_tent = sum(t.status is TrackStatus.TENTATIVE for t in tracks)
    fresh = [
        i
        for i, t in enumerate(tracks)
        if t.status is TrackStatus.CONFIRMED
        and (
            now - t.last_update_s <= stale
            or (
                now - t.last_update_s <= keep_s
                and _plain_misses(list(t.opportunities)) <= max_misses
            )
        )
    ]
    assert (tent, coast, k) == (want_tent, n - want_tent - len(fresh), len(fresh))
    assert idx[:k].tolist() == fresh
    preds = [predict(tracks[i].x, tracks[i].P, now - tracks[i].time_s, q) for i in fresh]
    ranges = np.array([np.linalg.norm(x[0:3] - p_veh) for x, _ in preds])
    order = np.argsort(ranges, kind="stable") if k else np.zeros(0, dtype=np.int64)
    Xp, Pp, rel, flags, history, ids = out
    for n_out, o in enumerate(order.tolist()):
        x, P = preds[o]
        t = tracks[fresh[o]]
        np.testing.assert_array_equal(Xp[n_out], x)
        np.testing.assert_array_equal(Pp[n_out], P)
        np.testing.assert_array_equal(rel[n_out], np.concatenate((x[0:3] - p_veh, x[3:6] - v_veh)))
        trace = P[0, 0] + P[1, 1] + P[2, 2]
        assert flags[n_out, 0] == (math.sqrt(max(trace, 0.0)) <= 1.0)
        assert flags[n_out, 1] == (math.sqrt(float(x[3:6] @ x[3:6])) < 0.5)
        assert history[n_out].tolist() == [t.radius_m(), t.born_s, t.last_update_s, t.updates]
        assert ids[n_out] == t.track_id


def test_tracks_made_by_hand_are_taken_into_the_rows() -> None:
    rng = np.random.default_rng(3)
    tr, _ = _random_rows(rng, 4)
    a, b, c, d = tr.tracks
    want = {t.track_id: (t.x.copy(), t.P.copy(), t.radius_m(), t.updates) for t in tr.tracks}
    tr.tracks.reverse()  # reordered in place
    tr.tracks.pop(1)  # c out
    e = Track(99, np.arange(6.0), np.eye(6), 0.0, 0.0, 0.0, updates=5)
    tr.tracks.insert(0, e)
    X, P = tr.stacked_state()
    assert [t.track_id for t in tr.tracks] == [99, d.track_id, b.track_id, a.track_id]
    assert X.shape == (4, 6) and X[0].tolist() == list(range(6))
    for n, t in enumerate(tr.tracks[1:], start=1):
        x, p, r, u = want[t.track_id]
        np.testing.assert_array_equal(X[n], x)
        np.testing.assert_array_equal(P[n], p)
        assert t.radius_m() == r and t.updates == u
        assert np.shares_memory(t.x, X)
    # a track taken out keeps its state (the rows it viewed are not written any more)
    np.testing.assert_array_equal(c.x, want[c.track_id][0])
    assert c.radius_m() == want[c.track_id][2]
    # written through the views; a track given a new array: the views are made again
    tr.tracks[2].time_s = 7.5
    assert tr.rows().F[2, 0] == 7.5
    tr.tracks[0].x = np.full(6, 3.0)
    X2, _ = tr.stacked_state()
    assert X2 is not X and X2[0].tolist() == [3.0] * 6
    tr.tracks[0].status = TrackStatus.CONFIRMED
    assert tr.tracks[0].status is TrackStatus.CONFIRMED and tr.tracks[0].confirmed_s is None
    tr.tracks.sort(key=lambda t: -t.track_id)  # (keywords too)
    assert [t.track_id for t in tr.tracks] == [99, d.track_id, b.track_id, a.track_id]
    del tr.tracks[1:3]
    tr.tracks += [c]  # taken in again, with the state it kept
    X3, _ = tr.stacked_state()
    assert X3.shape == (3, 6) and [t.track_id for t in tr.tracks][-1] == c.track_id
    np.testing.assert_array_equal(X3[2], want[c.track_id][0])
    tr.tracks = []
    assert tr.stacked_state()[0].shape == (0, 6) and tr.tracks == []


def test_deleted_tracks_keep_their_last_state() -> None:
    rng = np.random.default_rng(4)
    tr, _ = _random_rows(rng, 5)
    for t in tr.tracks:
        t.status = TrackStatus.CONFIRMED
        t.last_update_s = 0.0
    tr.tracks[1].last_update_s = tr.tracks[3].last_update_s = 5.0
    before = list(tr.tracks)
    kept_x = {t.track_id: t.x.copy() for t in before}
    tr.prune(6.0)  # the others unseen for 6 s: deleted
    assert [t.track_id for t in tr.tracks] == [before[1].track_id, before[3].track_id]
    assert tr.deleted == 3
    for t in before:
        np.testing.assert_array_equal(t.x, kept_x[t.track_id])
    assert before[0].last_update_s == 0.0 and before[1] is tr.tracks[0]
    assert "Track(track_id=" in repr(before[0])


def test_prune_skips_only_while_it_can_change_nothing() -> None:
    cfg = TrackerConfig(delete_after_s=1.0, tentative_delete_after_s=0.5)
    tr = Tracker(cfg)
    tr.tracks = [
        Track(1, np.zeros(6), np.eye(6), 0.0, 0.0, 10.0, status=TrackStatus.CONFIRMED),
        Track(2, np.zeros(6), np.eye(6), 0.0, 0.0, 10.2, opportunities=[True]),
    ]
    tr.prune(10.3)
    assert len(tr.tracks) == 2
    tr.prune(10.69)  # before either deadline (11.0, 10.7): nothing to do
    until = tr._prune_skip[2]
    assert len(tr.tracks) == 2 and until - 10.2 <= 0.5 and abs(until - 10.7) < 1e-12
    tr.prune(until)  # up to the tentative one's deadline: skipped, kept as the test keeps it
    assert len(tr.tracks) == 2
    tr.prune(10.7 + 1e-9)
    assert [t.track_id for t in tr.tracks] == [1]
    tr.tracks[0].last_update_s = 9.0  # set by hand: tested again, not skipped
    tr.prune(10.5)
    assert tr.tracks == [] and tr.deleted == 2
    assert tr._prune_skip[2] == math.inf  # no tracks: every later prune skipped
    # the M-of-N test confirms at prune too once a track set by hand meets it
    tr.tracks = [Track(3, np.zeros(6), np.eye(6), 0.0, 0.0, 0.3, opportunities=[True] * 3)]
    tr.prune(0.4)
    assert tr.tracks[0].status is TrackStatus.CONFIRMED and tr.tracks[0].confirmed_s == 0.4


def test_prune_horizon_of_odd_times_never_skips_wrongly() -> None:
    for last in (math.nan, -math.inf, math.inf, 1e300, -1e300, 5e15 + 0.5, 1e-300):
        tr = Tracker(TrackerConfig(delete_after_s=0.7))
        t = Track(1, np.zeros(6), np.eye(6), 0.0, 0.0, last, status=TrackStatus.CONFIRMED)
        tr.tracks = [t]
        for now in (last, 0.0, 1e16, -1e16, math.inf):
            kept_by_test = now - last <= 0.7
            tr.prune(now)
            assert (len(tr.tracks) == 1) == kept_by_test, (last, now)
            if not tr.tracks:
                break


def test_snapshot_rows_reuse_arrays_only_once_no_earlier_result_views_them() -> None:
    from companion.perception import pipeline

    rng = np.random.default_rng(9)
    tcfg = TrackerConfig()
    p_veh, v_veh = rng.normal(size=3), rng.normal(size=3)
    big, _ = _random_rows(rng, 8)
    for t in big.tracks:
        t.status = TrackStatus.TENTATIVE
    pool: ArrayPool[pipeline._Outputs] = ArrayPool(3)
    assert pipeline._stacked_estimates(big, tcfg, 1.0, p_veh, v_veh, None, pool) == (8, 0, ())
    ((_, made, _),) = pool._entries  # nothing handed out: free for the next snapshot
    small, _ = _random_rows(rng, 3)
    for t in small.tracks:
        t.status = TrackStatus.CONFIRMED
        t.last_update_s = 0.9
    tent, coast, got = pipeline._stacked_estimates(small, tcfg, 1.0, p_veh, v_veh, None, pool)
    assert (tent, coast) == (0, 0) and len(pool.keys) == 1
    assert isinstance(got, StackedTracks) and len(got) == 3
    assert np.shares_memory(got.state_ned, made[0]) and got.state_ned.shape == (3, 6)
    assert got.state_ned.base is made[0] and got.covariance.base is made[0]  # (the owner)
    assert got.flags.base is made[0] and got.rel_ned.base is made[0]
    # while ``got`` views them, the next snapshot gets arrays of its own
    kept = got.state_ned.copy()
    _, _, again = pipeline._stacked_estimates(small, tcfg, 1.0, p_veh, v_veh, None, pool)
    assert isinstance(again, StackedTracks) and len(pool.keys) == 2
    assert not np.shares_memory(again.state_ned, got.state_ned)
    np.testing.assert_array_equal(got.state_ned, kept)
    # one view of one array is enough to hold a set
    view = again.covariance[1:2, 0]
    del again
    _, _, third = pipeline._stacked_estimates(small, tcfg, 1.0, p_veh, v_veh, None, pool)
    assert isinstance(third, StackedTracks) and len(pool.keys) == 3
    assert not np.shares_memory(third.state_ned, view)
    del got  # now free: taken again (the oldest first)
    _, _, fourth = pipeline._stacked_estimates(small, tcfg, 1.0, p_veh, v_veh, None, pool)
    assert isinstance(fourth, StackedTracks) and len(pool.keys) == 3
    assert np.shares_memory(fourth.state_ned, made[0])
    _, _, want = pipeline._stacked_estimates(
        small, tcfg, 1.0, p_veh, v_veh, [0, 1, 2], ArrayPool(1)
    )
    assert isinstance(want, StackedTracks)
    got = fourth
    assert got.track_ids == want.track_ids
    np.testing.assert_array_equal(got.state_ned, want.state_ned)
    np.testing.assert_array_equal(got.covariance, want.covariance)
    np.testing.assert_array_equal(got.rel_ned, want.rel_ned)
    np.testing.assert_array_equal(got.flags, want.flags)
    assert [e.updates for e in got] == [e.updates for e in want]
    assert got.radius_m.tolist() == want.radius_m.tolist()  # type: ignore[union-attr]
