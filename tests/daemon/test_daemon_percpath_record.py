"""The /decisions record from one rounding pass (ScanPipeline.record's fast form) is exactly the
per-value form (each float rounded on its own), for any decision: None and non-finite verdict
values, no pose, vectors that are not 3 numbers, stacked and plain tracks, near ties."""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.daemon.pipeline import (
    Decision,
    ScanPipeline,
    _record_values,
    _record_values_per_value,
)
from companion.daemon.policy import Verdict
from companion.perception.snapshot import PerceptionSnapshot, PerceptionStatus, StackedTracks
from companion.types import PoseSample

FINITE = st.floats(allow_nan=False, allow_infinity=False, min_value=-1e7, max_value=1e7)
ANY = st.one_of(FINITE, st.floats(allow_nan=True, allow_infinity=True), st.floats(-1e-3, 1e-3))
STAMP = st.one_of(st.floats(0.0, 1e6), st.floats(allow_nan=True, allow_infinity=True))


def _json(obj: Any) -> str:
    return json.dumps(obj)  # "-0.0" and "0.0" differ here, unlike under ==


def _stacked(rows: list[list[float]]) -> StackedTracks:
    k = len(rows)
    a = np.array(rows, dtype=np.float64).reshape(k, 7)
    state = np.zeros((k, 6))
    state[:, 3:6] = a[:, 3:6]
    rel = np.zeros((k, 6))
    rel[:, 0:3] = a[:, 0:3]
    return StackedTracks(
        list(range(3, 3 + k)), state, rel, np.zeros((k, 6, 6)), np.ones((k, 2), dtype=np.bool_),
        a[:, 6].tolist(), 5.0, [(0.0, 5.0, 9)] * k,
    )  # fmt: skip


def _decision(
    stamps: list[float], accel: Any, verdict_values: list[float | None], pose: PoseSample | None,
    tracks: Any,
) -> Decision:  # fmt: skip
    t_cpa, d_cpa, d_new, rot = verdict_values
    verdict = Verdict(
        True, False, accel, "r", t_cpa, d_cpa, d_new, 0.0 if rot is None else rot, None
    )
    snap = PerceptionSnapshot(stamps[1], PerceptionStatus.OK, "", tracks, np.zeros(3), np.zeros(3))
    return Decision(
        7, "front", stamps[0], stamps[1], True, ("p",), True, 12, snap, verdict, [], "hold",
        True, None, "m", pose, 4,
    )  # fmt: skip


def _pose(t: float, p: Any, v: Any) -> PoseSample:
    return PoseSample(t, p, v, 0.0, 0.0, 0.0)


@settings(max_examples=300, deadline=None)
@given(
    st.lists(STAMP, min_size=3, max_size=3),
    st.lists(ANY, min_size=3, max_size=3),
    st.lists(st.one_of(st.none(), ANY), min_size=4, max_size=4),
    st.booleans(),
    st.lists(ANY, min_size=6, max_size=6),
    st.lists(st.lists(ANY, min_size=7, max_size=7), max_size=6),
)
def test_record_equals_the_per_value_form(
    stamps: list[float], accel: list[float], verdict_values: list[float | None], with_pose: bool,
    pv: list[float], rows: list[list[float]],
) -> None:  # fmt: skip
    pose = _pose(stamps[2], np.array(pv[0:3]), np.array(pv[3:6])) if with_pose else None
    d = _decision(stamps, tuple(accel), verdict_values, pose, _stacked(rows) if rows else ())
    want = _record_values_per_value(d)
    got = _record_values(d)
    if got is not None:
        assert _json(got) == _json(want)
    assert _json(ScanPipeline.record(d)) == _json(_per_value_record(d))


def _per_value_record(d: Decision) -> dict[str, Any]:
    """The record built from the per-value form only (the reference)."""
    scan_s, time_s, pose_s, accel, t_cpa, d_cpa, d_new, rot, p, v, tracks = (
        _record_values_per_value(d)
    )
    rec = ScanPipeline.record(d)
    rec.update(scan_s=scan_s, time_s=time_s, accel_ned_m_s2=accel, t_cpa_s=t_cpa, d_cpa_m=d_cpa,
               d_cpa_new_m=d_new, rotation_deg=rot, tracks=tracks)  # fmt: skip
    if d.pose is not None:
        rec.update(pose_s=pose_s, vehicle_ned_m=p, vehicle_v_ned_m_s=v)
    return rec


def test_record_values_and_their_fallbacks() -> None:
    pose = _pose(2.0000000004, np.array([1.23456, 2.0, -3.0]), np.array([0.1, 0.2, math.nan]))
    rows = [[1.0, 2.0, 3.0, 0.5, 0.25, 0.125, 0.333333]]
    d = _decision([1.0000000001, 1.5, 0.0], (0.1234567, -1.0, 0.0), [None, 2.5, math.inf, 3.0],
                  pose, _stacked(rows))  # fmt: skip
    rec = ScanPipeline.record(d)
    assert rec["scan_s"] == 1.0 and rec["time_s"] == 1.5 and rec["pose_s"] == 2.0
    assert rec["accel_ned_m_s2"] == [0.123457, -1.0, 0.0]
    assert rec["t_cpa_s"] is None and rec["d_cpa_m"] == 2.5 and rec["d_cpa_new_m"] is None
    assert rec["vehicle_ned_m"] == [1.2346, 2.0, -3.0] and rec["vehicle_v_ned_m_s"][2] is None
    want = {"id": 3, "p_rel_ned_m": [1.0, 2.0, 3.0], "v_obstacle_ned_m_s": [0.5, 0.25, 0.125]}
    assert rec["tracks"] == [{**want, "radius_m": 0.3333}]
    # not 3 numbers: the per-value form, which rounds whatever length it is given
    short = _decision([1.0, 1.5, 0.0], (0.1, 0.2), [None] * 4, None, ())
    assert _record_values(short) is None
    assert ScanPipeline.record(short)["accel_ned_m_s2"] == [0.1, 0.2]
    odd = _decision([1.0, 1.5, 0.0], (0.1, 0.2, 0.3, 0.4), [None] * 4,
                    _pose(1.0, [1.0, 2.0], [3.0, 4.0]), ())  # fmt: skip
    assert _record_values(odd) is None
    assert ScanPipeline.record(odd)["vehicle_ned_m"] == [1.0, 2.0]
    # a near tie: declined by the kernel, rounded on its own
    tie = _decision([1.00000000050, 1.5, 0.0], (0.0, 0.0, 0.0), [None] * 4, None, ())
    assert ScanPipeline.record(tie)["scan_s"] == round(1.00000000050, 9)


def test_a_month_of_uptime_keeps_the_one_pass_form() -> None:
    # The stamps are rounded by round() itself: scaled by 1e9, a stamp past ~26 days of the
    # monotonic clock is beyond the kernel's exactness margin, and the whole record used to take
    # the per-value form from then on (correct, at the old cost).
    month_s = 30 * 86400.0 + 0.123456789012
    pose = _pose(month_s - 0.01, np.array([1.0, 2.0, -3.0]), np.array([0.1, 0.2, 0.3]))
    d = _decision([month_s, month_s + 0.001, 0.0], (0.5, -0.25, 0.0), [1.0, 2.0, 3.0, 4.0],
                  pose, _stacked([[1.0, 2.0, 3.0, 0.5, 0.25, 0.125, 0.3]]))  # fmt: skip
    got = _record_values(d)
    assert got is not None
    assert _json(got) == _json(_record_values_per_value(d))
    assert got[0] == round(month_s, 9) and got[2] == round(month_s - 0.01, 9)
