"""The daemon's per-scan readers of perception's stacked tracks (StackedTracks) give what the
TrackEstimate objects give: the solver stage's obstacles and verdicts, and the /decisions
record's tracks (rounded, None where not finite), for any number of tracks."""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.daemon.pipeline import _track_record, _tracks_record
from companion.daemon.stages import Solver
from companion.perception.snapshot import PerceptionSnapshot, PerceptionStatus, StackedTracks
from companion.protection.config import ProtectionConfig
from companion.protection.scenarios import ten_obstacle_sequences
from companion.protection.solver import ObstacleEstimate
from companion.types import PoseSample

CFG = ProtectionConfig()
POSITION = np.array([0.0, 0.0, -20.0])
FINITE = st.floats(allow_nan=False, allow_infinity=False, min_value=-1e7, max_value=1e7)
ANY_FLOAT = st.floats(allow_nan=True, allow_infinity=True)


def _stacked(p_rel: np.ndarray, v_obs: np.ndarray, radius: list[float], ids: list[int],
             v_r: np.ndarray) -> StackedTracks:  # fmt: skip
    k = len(ids)
    state = np.empty((k, 6))
    state[:, 0:3], state[:, 3:6] = POSITION + p_rel, v_obs
    rel = np.empty((k, 6))
    rel[:, 0:3], rel[:, 3:6] = p_rel, v_obs - v_r
    cov = np.broadcast_to(0.01 * np.eye(6), (k, 6, 6)).copy()
    flags = np.ones((k, 2), dtype=np.bool_)
    return StackedTracks(ids, state, rel, cov, flags, radius, 5.0, [(0.0, 5.0, 100)] * k)


def _snapshots(v_r: np.ndarray, obs: list[ObstacleEstimate], first_id: int
               ) -> tuple[PerceptionSnapshot, PerceptionSnapshot]:  # fmt: skip
    """The same tracks stacked and as a tuple of their TrackEstimate objects."""
    ids = list(range(first_id, first_id + len(obs)))
    p = np.array([o.p_rel_ned_m for o in obs], dtype=np.float64).reshape(-1, 3)
    v = np.array([o.v_obstacle_ned_m_s for o in obs], dtype=np.float64).reshape(-1, 3)
    stacked = _stacked(p, v, [float(o.radius_m) for o in obs], ids, v_r)
    objects = tuple(stacked.estimates())
    return (
        PerceptionSnapshot(0.0, PerceptionStatus.OK, "", stacked, POSITION, v_r),
        PerceptionSnapshot(0.0, PerceptionStatus.OK, "", objects, POSITION, v_r),
    )


def _pose(v_r: np.ndarray) -> PoseSample:
    return PoseSample(0.0, POSITION, v_r, 0.0, 0.0, 0.0)


def test_solver_stage_reads_the_rows_as_the_objects() -> None:
    seqs = ten_obstacle_sequences(
        6, 30, 91, CFG, radius_offset_m=-1.5, filler_range_m=(6.0, 30.0),
        filler_radius_m=(0.2, 1.0),
    )  # fmt: skip
    threats = 0
    for seq in seqs:
        on_rows, on_objects = Solver(CFG), Solver(CFG)
        for k, (v_r, obs) in enumerate(seq):
            rows, objects = _snapshots(v_r, obs, 1 + 100 * (k // 5))
            a, b = on_rows._obstacles(rows), on_objects._obstacles(objects)
            assert [o.track_id for o in a] == [o.track_id for o in b]
            for x, y in zip(a, b, strict=True):
                np.testing.assert_array_equal(x.p_rel_ned_m, y.p_rel_ned_m)
                np.testing.assert_array_equal(x.v_obstacle_ned_m_s, y.v_obstacle_ned_m_s)
                assert type(x.radius_m) is float and x.radius_m == y.radius_m
            va, vb = on_rows(rows, _pose(v_r)), on_objects(objects, _pose(v_r))
            assert va == vb
            threats += va.threat
            what_if = np.array([0.0, 2.0, 0.0])
            assert on_rows(rows, _pose(v_r), what_if) == on_objects(objects, _pose(v_r), what_if)
            on_rows.idle()
            on_objects.idle()
    assert threats > 20  # the solving path was compared, not only clear scans


def _json(obj: Any) -> str:
    return json.dumps(obj)  # "-0.0" and "0.0" differ here, unlike under ==


@settings(max_examples=200, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.lists(st.one_of(FINITE, ANY_FLOAT), min_size=3, max_size=3),
            st.lists(st.one_of(FINITE, st.floats(-1e-3, 1e-3)), min_size=3, max_size=3),
            st.one_of(FINITE, ANY_FLOAT),
        ),
        min_size=1,
        max_size=12,
    )
)
def test_record_from_rows_equals_per_track_form(rows: list[Any]) -> None:
    # one and two tracks (per value), three and more (one rounding kernel call), NaN/inf
    k = len(rows)
    p = np.array([r[0] for r in rows], dtype=np.float64)
    v = np.array([r[1] for r in rows], dtype=np.float64)
    stacked = _stacked(p, v, [r[2] for r in rows], list(range(7, 7 + k)), np.zeros(3))
    want = [_track_record(t) for t in stacked.estimates()]
    assert _json(_tracks_record(stacked)) == _json(want)


def test_record_from_rows_values() -> None:
    p = np.array([[1.23456, -0.00004, math.nan], [2.0, 3.0, 4.0], [0.5, 0.25, 0.125]])
    v = np.array([[0.1, 0.2, 0.3], [0.0, -1.0, 1e-5], [7.0, 8.0, 9.0]])
    got = _tracks_record(_stacked(p, v, [0.5, math.inf, 0.33333], [4, 5, 6], np.zeros(3)))
    assert got[0] == {"id": 4, "p_rel_ned_m": [1.2346, -0.0, None],
                      "v_obstacle_ned_m_s": [0.1, 0.2, 0.3], "radius_m": 0.5}  # fmt: skip
    assert got[1]["radius_m"] is None and got[1]["v_obstacle_ned_m_s"] == [0.0, -1.0, 0.0]
    assert got[2] == {"id": 6, "p_rel_ned_m": [0.5, 0.25, 0.125],
                      "v_obstacle_ned_m_s": [7.0, 8.0, 9.0], "radius_m": 0.3333}  # fmt: skip
    two = _tracks_record(_stacked(p[1:], v[1:], [1.0, 2.0], [1, 2], np.zeros(3)))
    assert [t["id"] for t in two] == [1, 2] and two[1]["p_rel_ned_m"] == [0.5, 0.25, 0.125]
