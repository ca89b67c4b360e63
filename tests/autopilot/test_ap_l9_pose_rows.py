"""The rows replay hands the pose history with each recorded sample (PoseHistory.made_row, from
poses_from_json's PoseBatch.rows) are the rows the history would make itself: the same windows,
rows bit for bit, whatever the samples' order, duplicates and NaN times."""

from __future__ import annotations

import math
import random
from collections.abc import Iterator

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.autopilot.state import PoseHistory, pose_row
from companion.recording.recorder import PoseBatch, pose_json, poses_from_json
from companion.types import PoseSample

_FLOAT = st.floats(allow_nan=False, allow_infinity=False, width=64)  # (what pose_json takes)


def _sample(t: float, rng: random.Random) -> PoseSample:
    v = [rng.uniform(-50.0, 50.0) for _ in range(9)]
    return PoseSample(t, np.array(v[0:3]), np.array(v[3:6]), v[6], v[7], v[8])


def _same_window(a: PoseHistory, b: PoseHistory, since_s: float) -> None:
    wa, wb = a.recent(since_s), b.recent(since_s)
    assert list(wa) == list(wb) or all(x is y for x, y in zip(wa, wb, strict=True))
    assert wa.rows.shape == wb.rows.shape
    assert wa.rows.tobytes() == wb.rows.tobytes()  # bit for bit (NaN times included)


def _stamps(rng: random.Random) -> Iterator[float]:
    """Sample times as a link meets them: the same time (superseding), later, earlier
    (dropped), NaN, and on again after a NaN."""
    t = 0.0
    for _ in range(rng.randrange(1, 200)):
        r = rng.random()
        t = t if r < 0.2 else t - 0.05 if r < 0.3 else math.nan if r < 0.32 else t + 0.01
        if t != t and rng.random() < 0.5:
            t = 1.0
        yield t


def test_rows_given_give_the_rows_made() -> None:
    rng = random.Random(5)
    for _ in range(60):
        capacity = rng.choice([2, 3, 8, 32])
        made, given_rows = PoseHistory(capacity), PoseHistory(capacity)
        for t in _stamps(rng):
            sample = _sample(t, rng)
            made.append(sample)
            given_rows.append(sample)
            if rng.random() < 0.8:  # (some without: made when asked for)
                given_rows.made_row(sample, np.array(pose_row(sample)))
            if rng.random() < 0.3:
                since = t - rng.uniform(0.0, 0.3) if t == t else 0.0
                _same_window(made, given_rows, since)
        _same_window(made, given_rows, -math.inf)


def test_a_row_is_kept_only_for_the_last_sample_appended() -> None:
    h = PoseHistory(8)
    rng = random.Random(1)
    a, b = _sample(1.0, rng), _sample(2.0, rng)
    h.append(a)
    h.append(b)
    h.made_row(a, np.full(10, 7.0))  # not the last: ignored
    h.made_row(b, np.full(10, 8.0))  # the rows before are not made: ignored
    w = h.recent(0.0)
    assert w.rows.tolist() == [list(pose_row(a)), list(pose_row(b))]
    late = _sample(0.5, rng)
    h.append(late)  # out of order: dropped
    h.made_row(late, np.full(10, 9.0))
    assert h.recent(0.0).rows.tolist() == [list(pose_row(a)), list(pose_row(b))]


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(*[_FLOAT] * 10), min_size=0, max_size=6))
def test_batch_rows_are_pose_rows(values: list[tuple[float, ...]]) -> None:
    payloads = [
        pose_json(PoseSample(v[0], np.array(v[1:4]), np.array(v[4:7]), v[7], v[8], v[9]))
        for v in values
    ]
    got = poses_from_json(payloads)
    assert isinstance(got, PoseBatch) and len(got.rows) == len(got) == len(payloads)
    for sample, row in zip(got, got.rows, strict=True):
        if sample is None:
            assert row is None
            continue
        assert row is not None and row.dtype == np.float64 and row.shape == (10,)
        assert row.tobytes() == np.array(pose_row(sample)).tobytes()


def test_declined_payloads_have_no_row() -> None:
    got = poses_from_json([b"", b"{}", b"x"])
    assert got == [None, None, None] and got.rows == [None, None, None]
    empty = poses_from_json([])
    assert empty == [] and empty.rows == []


def test_windows_without_rows_have_the_windows_samples() -> None:
    """recent_without_rows (replay's parent when perception runs in another process) gives the
    samples recent gives, the same objects, whatever the order, duplicates and NaN times, and
    whichever of the two was asked before (both note where the window starts)."""
    rng = random.Random(11)
    for _ in range(60):
        capacity = rng.choice([2, 3, 8, 32])
        rows, bare = PoseHistory(capacity), PoseHistory(capacity)
        for t in _stamps(rng):
            sample = _sample(t, rng)
            rows.append(sample)
            bare.append(sample)
            if rng.random() < 0.4:
                since = t - rng.uniform(0.0, 0.3) if t == t else 0.0
                with_rows = rows.recent(since)
                without = bare.recent_without_rows(since)
                assert len(without) == len(with_rows)
                assert all(x is y for x, y in zip(without, with_rows, strict=True))
                assert getattr(without, "rows", None) is None
        everything = rows.recent(-math.inf)
        assert [id(x) for x in bare.recent_without_rows(-math.inf)] == [id(x) for x in everything]
