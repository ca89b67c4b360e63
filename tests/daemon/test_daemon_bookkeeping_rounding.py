"""The per-scan bookkeeping's faster forms give exactly what the plain forms give.

The /decisions record's tracks rounded from one stacked array, /poses payloads parsed by a
pattern, the OBSTACLE_DISTANCE bearings kept between scans, the recorder's kept JSON encoder.
"""

from __future__ import annotations

import io
import json
import math
from typing import Any

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.daemon.pipeline import (
    BodyBearings,
    _rounded,
    _track_record,
    _tracks_record,
    scan_bearings_body,
)
from companion.perception.snapshot import TrackEstimate, new_track_estimate
from companion.recording.reader import read_recording
from companion.recording.recorder import Recorder, pose_from_json, pose_from_record, pose_json
from companion.types import PoseSample
from drivers.lms2xx.scan import Scan

FINITE = st.floats(allow_nan=False, allow_infinity=False, min_value=-1e7, max_value=1e7)
ANY_FLOAT = st.floats(allow_nan=True, allow_infinity=True)


def _json(obj: Any) -> str:
    return json.dumps(obj)  # "-0.0" and "0.0" differ here, unlike under ==


def _near_tie(k: int, nd: int, nudge: int) -> float:
    """A value next to the tie (k + 0.5) / 10**nd, ``nudge`` ulps off."""
    x = (k + 0.5) / 10.0**nd
    for _ in range(abs(nudge)):
        x = math.nextafter(x, math.inf if nudge > 0 else -math.inf)
    return x


def _scale(n: int, nd: int) -> np.ndarray:
    return np.full(n, 10.0**nd)


@settings(max_examples=300, deadline=None)
@given(st.lists(FINITE, min_size=1, max_size=30), st.sampled_from([4, 6, 9]))
def test_rounded_is_round_or_declines(values: list[float], nd: int) -> None:
    got = _rounded(np.array(values, dtype=np.float64), _scale(len(values), nd))
    if got is not None:
        assert _json(got) == _json([round(v, nd) for v in values])


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(0.0, 2e6), min_size=1, max_size=10))
def test_rounded_timestamps_at_nine_decimals(values: list[float]) -> None:
    # stamps of a long flight (beyond 2**30 once scaled): the margin grows with the value
    got = _rounded(np.array(values), _scale(len(values), 9))
    if got is not None:
        assert _json(got) == _json([round(v, 9) for v in values])
    assert _rounded(np.array([123456.789012345]), _scale(1, 9)) == [round(123456.789012345, 9)]


@settings(max_examples=300, deadline=None)
@given(
    st.lists(st.integers(-(10**8), 10**8), min_size=1, max_size=10),
    st.integers(-3, 3),
    st.sampled_from([4, 6, 9]),
)
def test_rounded_near_ties(ks: list[int], nudge: int, nd: int) -> None:
    values = [_near_tie(k, nd, nudge) for k in ks]
    got = _rounded(np.array(values), _scale(len(values), nd))
    if got is not None:  # it must decline rather than round a near tie the other way
        assert _json(got) == _json([round(v, nd) for v in values])


def test_rounded_none_where_not_finite_and_declines_huge_and_ties() -> None:
    assert _rounded(np.array([1.0, math.nan, -math.inf]), _scale(3, 4)) == [1.0, None, None]
    assert _rounded(np.array([1e11]), _scale(1, 4)) == [1e11]  # 1e15 scaled: below 2**52
    assert _rounded(np.array([1e12]), _scale(1, 4)) is None  # 1e16: not
    assert _rounded(np.array([1e50]), _scale(1, 4)) is None
    assert _rounded(np.array([1e300]), _scale(1, 9)) is None  # the scaled value overflows
    assert _rounded(np.array([_near_tie(12, 4, 0)]), _scale(1, 4)) is None
    assert _rounded(np.array([1.23456, -0.00004]), _scale(2, 4)) == [1.2346, -0.0]
    mixed = _rounded(np.array([1.23456789, 1.23456789]), np.array([1e4, 1e6]))
    assert mixed == [1.2346, 1.234568]


def _rounded_numpy(a: np.ndarray, scale: np.ndarray) -> list[Any] | None:
    """The kernel's rule written plainly in numpy."""
    finite = np.isfinite(a)
    with np.errstate(over="ignore"):
        t = np.where(finite, a, 0.0) * scale
    if not (np.abs(t) < 2.0**52).all():
        return None
    r = np.rint(t)
    margin = np.maximum(2.0**-20, np.abs(t) * 2.0**-52)
    if (np.abs(np.abs(t - r) - 0.5) <= margin).any():
        return None
    return [v if f else None for v, f in zip((r / scale).tolist(), finite.tolist(), strict=True)]


@settings(max_examples=300, deadline=None)
@given(
    st.integers(0, 84),
    st.lists(st.one_of(FINITE, ANY_FLOAT, st.floats(-1e-3, 1e-3)), min_size=84, max_size=84),
    st.lists(st.sampled_from([4, 6, 9]), min_size=84, max_size=84),
)
def test_rounded_kernel_is_the_numpy_form(n: int, pool: list[float], nds: list[int]) -> None:
    # empty, one element, NaN/inf and huge values included; the sign of zero compared too
    a = np.array(pool[:n], dtype=np.float64)
    scale = np.array([10.0**nd for nd in nds[:n]])
    assert _json(_rounded(a, scale)) == _json(_rounded_numpy(a, scale))


def test_rounded_kernel_edge_cases() -> None:
    assert _rounded(np.empty(0), np.empty(0)) == []
    assert _json(_rounded(np.array([-0.00001]), _scale(1, 4))) == "[-0.0]"
    assert _rounded(np.array([math.nan]), _scale(1, 4)) == [None]
    view = (np.arange(14.0).reshape(7, 2).T / 3.0)[0]  # not contiguous
    assert _rounded(view, _scale(7, 4)) == _rounded_numpy(view, _scale(7, 4))


def _track(i: int, p: list[float], v: list[float], radius: float) -> TrackEstimate:
    z3, z6 = np.zeros((3, 3)), np.zeros((6, 6))
    return new_track_estimate(
        i, np.zeros(3), np.array(p), np.array(v), np.zeros(3), radius, z3, z3, z6,
        1.0, 0.0, 3, True, False,
    )  # fmt: skip


@settings(max_examples=200, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.lists(st.one_of(FINITE, ANY_FLOAT), min_size=3, max_size=3),
            st.lists(FINITE, min_size=3, max_size=3),
            st.one_of(FINITE, ANY_FLOAT),
        ),
        max_size=12,
    )
)
def test_tracks_record_equals_per_track_form(rows: list[Any]) -> None:
    tracks = [_track(i, p, v, r) for i, (p, v, r) in enumerate(rows)]
    assert _json(_tracks_record(tracks)) == _json([_track_record(t) for t in tracks])


def test_tracks_record_batched_values() -> None:
    tracks = [_track(i, [i + 0.123456, -2.0, 1e-5], [0.5, -0.00006, 3.0], 0.25) for i in range(4)]
    got = _tracks_record(tracks)
    assert got[3] == {
        "id": 3,
        "p_rel_ned_m": [3.1235, -2.0, 0.0],
        "v_obstacle_ned_m_s": [0.5, -0.0001, 3.0],
        "radius_m": 0.25,
    }
    assert _json(got) == _json([_track_record(t) for t in tracks])


def _same_pose(a: PoseSample, b: PoseSample) -> bool:
    return (
        _json([a.time_s, a.roll_rad, a.pitch_rad, a.yaw_rad])
        == _json([b.time_s, b.roll_rad, b.pitch_rad, b.yaw_rad])
        and a.position_ned_m.tobytes() == b.position_ned_m.tobytes()
        and a.velocity_ned_m_s.tobytes() == b.velocity_ned_m_s.tobytes()
        and a.position_ned_m.shape == b.position_ned_m.shape == (3,)
    )


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(allow_nan=False, allow_infinity=False), min_size=10, max_size=10))
def test_pose_from_json_equals_the_json_path(v: list[float]) -> None:
    sample = PoseSample(v[0], np.array(v[1:4]), np.array(v[4:7]), v[7], v[8], v[9])
    data = pose_json(sample)
    got = pose_from_json(data)
    assert _same_pose(got, pose_from_record(json.loads(data)))
    assert _same_pose(got, sample)


def test_pose_from_json_other_layouts_take_the_json_path() -> None:
    # integers ("-0" is int 0 to json, so 0.0, not -0.0), spaces, another key order
    data = (
        b'{"time_s": 2, "position_ned_m": [1, -0, 3.5], "velocity_ned_m_s": [0.0, 0.0, 1e2],'
        b' "roll_rad": -0, "pitch_rad": 0.5, "yaw_rad": 1}'
    )
    got = pose_from_json(data)
    assert _same_pose(got, pose_from_record(json.loads(data)))
    assert math.copysign(1.0, got.roll_rad) == 1.0
    reordered = b'{"yaw_rad":1.0,"time_s":2.0,"position_ned_m":[1.0,2.0,3.0],' \
        b'"velocity_ned_m_s":[0.0,0.0,1.0],"roll_rad":0.0,"pitch_rad":0.5}'  # fmt: skip
    assert _same_pose(pose_from_json(reordered), pose_from_record(json.loads(reordered)))


def _scan(angles: np.ndarray, t: float) -> Scan:
    n = angles.shape[0]
    ranges = np.linspace(1.0, 30.0, n)
    ranges[::7] = np.nan
    return Scan(ranges, np.zeros(n, np.uint8), angles, "cm", 0x10, t)


def test_body_bearings_equal_and_follow_new_angles() -> None:
    c, s = math.cos(0.3), math.sin(0.3)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    cache = BodyBearings(rot)
    a181 = np.linspace(0.0, math.pi, 181)
    a361 = np.linspace(0.0, math.pi, 361)
    a181_copy = a181.copy()
    for i, angles in enumerate([a181, a181, a181_copy, a361, a181, np.linspace(0.1, 3.0, 181)]):
        scan = _scan(angles, float(i))
        want = scan_bearings_body(scan, rot)
        got = cache.of(scan)
        assert got[2:] == want[2:]
        assert got[0].tobytes() == want[0].tobytes()
        assert got[1].tobytes() == want[1].tobytes()
    empty = _scan(np.zeros(0), 9.0)
    assert cache.of(empty)[2:] == scan_bearings_body(empty, rot)[2:] == (-math.pi / 2, math.pi / 2)


def test_recorder_json_is_compact_dumps() -> None:
    buf = io.BytesIO()
    rec = Recorder(buf, clock=lambda: 1.0, compression="none")
    obj = {"seq": 1, "x": [1.5, -0.0, None], "text": "é", "f": np.float64(0.1)}
    rec.json("/decisions", obj, 1.0)
    rec.json("/events", obj, 1.0)
    rec.close()
    path_data = buf.getvalue()
    # read it back through the reader, from a file
    from pathlib import Path
    from tempfile import TemporaryDirectory

    with TemporaryDirectory() as d:
        p = Path(d) / "r.mcap"
        p.write_bytes(path_data)
        decision, event = read_recording(p, topics=["/decisions", "/events"]).messages
    # a decision by orjson (a non-ASCII character as itself), an event by the standard encoder
    assert decision.data == b'{"seq":1,"x":[1.5,-0.0,null],"text":"\xc3\xa9","f":0.1}'
    assert event.data == b'{"seq":1,"x":[1.5,-0.0,null],"text":"\\u00e9","f":0.1}'
