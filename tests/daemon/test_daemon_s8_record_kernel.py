"""The decision record's one-pass kernel (pipeline._record_kernel) against Python's round() on
each value, written plainly: the head at its own decimals, the stamps (the first ``soft``
values) declined one by one (+inf) rather than the whole record, the vehicle's vectors and the
track rows at 4 decimals, NaN for what is not finite, -1 for shapes that do not fit and for a
near tie outside the stamps; and the record from it equals the per-value form."""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.daemon.pipeline import (
    _HEAD_SCALE,
    _STAMPS,
    Decision,
    ScanPipeline,
    _record_kernel,
    _record_values,
    _record_values_per_value,
    _track_dicts,
)
from companion.daemon.policy import Verdict
from companion.perception.snapshot import PerceptionSnapshot, PerceptionStatus, StackedTracks
from companion.types import PoseSample

FINITE = st.floats(allow_nan=False, allow_infinity=False, min_value=-1e6, max_value=1e6)
ANY = st.one_of(FINITE, st.floats(allow_nan=True, allow_infinity=True), st.floats(-1e-3, 1e-3))


def _json(obj: Any) -> str:
    return json.dumps(obj)


def _plain(x: float, nd: int) -> float | None:
    return round(x, nd) if math.isfinite(x) else None


def _run(
    head: list[float], pos: list[float], vel: list[float], rows: list[list[float]]
) -> tuple[int, np.ndarray]:
    k = len(rows)
    a = np.array(rows, dtype=np.float64).reshape(k, 7)
    out = np.empty(len(head) + len(pos) + len(vel) + 7 * k)
    bad = _record_kernel(
        np.array(head, dtype=np.float64), _HEAD_SCALE[: len(head)].copy(), _STAMPS,
        np.array(pos, dtype=np.float64), np.array(vel, dtype=np.float64), a[:, 0:3], a[:, 3:6],
        a[:, 6], out,
    )  # fmt: skip
    return bad, out


@settings(max_examples=400, deadline=None)
@given(
    st.lists(st.one_of(st.floats(0.0, 1e7), st.floats(allow_nan=True)), min_size=3, max_size=3),
    st.lists(ANY, min_size=7, max_size=7),
    st.booleans(),
    st.lists(ANY, min_size=6, max_size=6),
    st.lists(st.lists(ANY, min_size=7, max_size=7), max_size=5),
)
def test_record_kernel_is_round_per_value(
    stamps: list[float], verdict: list[float], with_pose: bool, pv: list[float],
    rows: list[list[float]],
) -> None:  # fmt: skip
    pos, vel = (pv[0:3], pv[3:6]) if with_pose else ([], [])
    head = stamps + verdict
    bad, out = _run(head, pos, vel, rows)
    if bad < 0:
        return  # declined (a near tie beyond the stamps): the per-value form rounds instead
    got = out.tolist()
    nd = [9] * 3 + [6] * 7
    want: list[Any] = [_plain(x, n) for x, n in zip(head, nd, strict=True)]
    want += [_plain(x, 4) for x in [*pos, *vel, *[v for r in rows for v in r]]]
    flat = [v for r in rows for v in r]
    assert bad == sum(not math.isfinite(x) for x in [*head, *pos, *vel, *flat])
    for i, (g, w) in enumerate(zip(got, want, strict=True)):
        if i < _STAMPS and g == math.inf:  # a stamp declined alone: round() itself then
            assert math.isfinite(head[i])
            continue
        assert _json(None if g != g else g) == _json(w), (i, head, pos, vel, rows)


def test_record_kernel_declines_and_shapes() -> None:
    tie = (12 + 0.5) / 1e4  # a tie at 4 decimals in a track row: the whole record declines
    assert _run([1.0] * 10, [], [], [[tie, 0, 0, 0, 0, 0, 0]])[0] == -1
    # a stamp far beyond the margin (~52 days scaled by 1e9 exceeds 2**52): declined alone
    bad, out = _run([5e6, 1.0, math.nan] + [0.5] * 7, [1.0, 2.0, 3.0], [0.0, 0.0, 0.0], [])
    assert bad == 1 and out[0] == math.inf and out[1] == 1.0 and math.isnan(out[2])
    # not 3 values each, rows not (k, 3), out not the total: -1
    e = np.empty(0)
    head, scale = np.zeros(2), np.full(2, 1e6)
    assert _record_kernel(head, scale, 0, np.zeros(3), np.zeros(2), np.empty((0, 3)),
                          np.empty((0, 3)), e, np.empty(8)) == -1  # fmt: skip
    assert _record_kernel(head, scale, 0, e, e, np.zeros((1, 2)), np.zeros((1, 2)), np.zeros(1),
                          np.empty(2 + 7)) == -1  # fmt: skip
    assert _record_kernel(head, scale, 0, e, e, np.zeros((2, 3)), np.zeros((1, 3)),
                          np.zeros(2), np.empty(2 + 14)) == -1  # fmt: skip
    assert _record_kernel(head, scale, 0, e, e, np.empty((0, 3)), np.empty((0, 3)), e,
                          np.empty(3)) == -1  # fmt: skip
    assert _record_kernel(head, np.zeros(1), 0, e, e, np.empty((0, 3)), np.empty((0, 3)), e,
                          np.empty(2)) == -1  # fmt: skip
    assert _record_kernel(e, e, 0, e, e, np.empty((0, 3)), np.empty((0, 3)), e, e) == 0


def test_track_dicts_seven_at_a_time() -> None:
    values: list[float | None] = [9.0, 9.0, *[float(i) for i in range(14)]]
    got = _track_dicts([4, 7], values, 2)
    assert got == [
        {"id": 4, "p_rel_ned_m": [0.0, 1.0, 2.0], "v_obstacle_ned_m_s": [3.0, 4.0, 5.0],
         "radius_m": 6.0},
        {"id": 7, "p_rel_ned_m": [7.0, 8.0, 9.0], "v_obstacle_ned_m_s": [10.0, 11.0, 12.0],
         "radius_m": 13.0},
    ]  # fmt: skip
    assert list(got[0]) == ["id", "p_rel_ned_m", "v_obstacle_ned_m_s", "radius_m"]
    assert _track_dicts([], values, 16) == []


def _decision(stamps: list[Any], pose: PoseSample | None, tracks: Any, accel: Any) -> Decision:
    verdict = Verdict(True, True, accel, "r", 1.25, None, 3.5, 7.0, None)
    snap = PerceptionSnapshot(1.0, PerceptionStatus.OK, "", tracks, np.zeros(3), np.zeros(3))
    return Decision(
        3, "front", stamps[0], stamps[1], True, (), True, 5, snap, verdict, [], "accel", True,
        None, "protect", pose, 2,
    )  # fmt: skip


def _stacked(rows: list[list[float]], radii: Any) -> StackedTracks:
    k = len(rows)
    a = np.array(rows, dtype=np.float64).reshape(k, 6)
    state, rel = np.zeros((k, 6)), np.zeros((k, 6))
    state[:, 3:6], rel[:, 0:3] = a[:, 3:6], a[:, 0:3]
    return StackedTracks(
        list(range(k)), state, rel, np.zeros((k, 6, 6)), np.ones((k, 2), dtype=np.bool_),
        radii, 1.0, [(0.0, 1.0, 3)] * k,
    )  # fmt: skip


def test_record_fast_form_edge_inputs_equal_the_per_value_form() -> None:
    pose = PoseSample(0.9, np.array([1.0, 2.0, 3.0]), np.array([0.5, 0.25, -0.125]), 0, 0, 0)
    int_pose = PoseSample(0.9, np.array([1, 2, 3]), np.array([0, 1, 0]), 0.0, 0.0, 0.0)
    rows = [[1.23456, 2.0, 3.0, 0.1, 0.2, 0.3], [4.0, 5.0, 6.0, 0.0, -0.00004, 1.0]]
    cases = [
        _decision([1.0, 1.0000000001], pose, _stacked(rows, [0.5, 0.25]), (0.1, 0.2, 0.3)),
        _decision([1, 2], int_pose, _stacked(rows, [1, 2]), np.array([1.0, 2.0, 3.0])),
        _decision([1.0, 2.0], None, _stacked(rows, np.array([0.5, 0.25])), (0.0, -0.0, 0.0)),
        _decision([math.nan, math.inf], pose, (), (0.1, 0.2, 0.3)),
    ]
    for d in cases:
        got = _record_values(d)
        assert got is not None
        assert _json(got) == _json(_record_values_per_value(d))
        assert got[0] is None or type(got[0]) is float  # (an int stamp comes out a float)
        assert _json(ScanPipeline.record(d)["tracks"]) == _json(got[10])
    # a stamp that the kernel declines (huge) is rounded by round() alone, the rest stays
    far = _decision([9e6 + 0.123456789, 1.5], pose, _stacked(rows, [0.5, 0.25]), (1, 2, 3))
    got = _record_values(far)
    assert got is not None and got[0] == round(9e6 + 0.123456789, 9)
    assert _json(got) == _json(_record_values_per_value(far))
