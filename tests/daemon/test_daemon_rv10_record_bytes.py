"""Adversarial review of the record's bytes (round 10, pipeline._record_msgpack and its kernel):
on generated decisions (NaN, inf, huge, tiny and near-tie values everywhere a float goes; no
pose; no tracks, 0-40 stacked tracks or TrackEstimate lists; big and negative sequence numbers;
long and non-ASCII strings) the bytes are msgpack.packb(ScanPipeline.record(d)), byte for byte,
or None (declined: the record is built as a dict then)."""

from __future__ import annotations

import math
from typing import Any

import msgpack
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from companion.daemon.pipeline import Decision, ScanPipeline, _record_msgpack
from companion.daemon.policy import Verdict
from companion.perception.snapshot import (
    PerceptionSnapshot,
    PerceptionStatus,
    StackedTracks,
    TrackEstimate,
)
from companion.types import PoseSample

PACK = msgpack.Packer().pack

# (values a record rounds: to 4 decimals or to a stamp's; ties of those roundings too)
# (a decision's floats are tame, all of them, in most examples: one wild value, huge or a tie,
# may make the whole record declined, which is allowed)
TAME = st.one_of(
    st.floats(-1e4, 1e4),
    st.integers(-(10**8), 10**8).map(lambda i: i / 10**4),
    st.sampled_from([0.0, -0.0, math.nan, math.inf, -math.inf, 5e-324, 1e-5, 12345.6789]),
)
WILD = st.one_of(
    TAME,
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(10**8), 10**8).map(lambda i: i / 10**4 + 0.00005),  # (a 4-decimal tie)
    st.sampled_from([1.7976931348623157e308, 2.0**53, 1e16, 5e-5, 1e300]),
)
FLOAT = TAME
TEXT = st.one_of(st.text(max_size=5), st.text(max_size=300), st.just("é" * 70000))
SEQ = st.one_of(st.integers(0, 2**64 - 1), st.integers(-(2**63), 2**63), st.integers(0, 1000))


def _vec(draw: st.DrawFn, f: st.SearchStrategy[float]) -> np.ndarray:
    return np.array([draw(f) for _ in range(3)], dtype=np.float64)


@st.composite
def _tracks(draw: st.DrawFn, FLOAT: st.SearchStrategy[float]) -> Any:
    k = draw(st.sampled_from([0, 1, 2, 7, 10, 40]))
    kind = draw(st.sampled_from(["stacked", "objects", "empty_tuple"]))
    if k == 0 and kind == "empty_tuple":
        return ()
    ids = draw(st.lists(st.integers(0, 2**40), min_size=k, max_size=k))
    rel = np.array([[draw(FLOAT) for _ in range(6)] for _ in range(k)]).reshape(k, 6)
    state = np.array([[draw(FLOAT) for _ in range(6)] for _ in range(k)]).reshape(k, 6)
    radius = [draw(FLOAT) for _ in range(k)]
    if kind != "objects":
        return StackedTracks(
            ids, state, rel, np.zeros((k, 6, 6)), np.ones((k, 2), dtype=np.bool_), radius,
            5.0, [(0.0, 5.0, 9)] * k,
        )  # fmt: skip
    z3 = np.zeros((3, 3))
    return [
        TrackEstimate(
            ids[i],
            state[i, 0:3],
            rel[i, 0:3],
            state[i, 3:6],
            rel[i, 3:6],
            radius[i],
            z3,
            z3,
            np.zeros((6, 6)),
            1.0,
            0.1,
            3,
            True,
            False,
        )
        for i in range(k)
    ]


@st.composite
def _decisions(draw: st.DrawFn) -> Decision:
    FLOAT = draw(st.sampled_from([TAME, TAME, WILD]))
    STAMP = st.one_of(FLOAT, st.floats(0.0, 2e9), st.integers(0, 2 * 10**15).map(lambda i: i / 1e6))
    pose = None
    if draw(st.booleans()):
        pose = PoseSample(draw(STAMP), _vec(draw, FLOAT), _vec(draw, FLOAT), 0.1, 0.2, 0.3)
    accel = (draw(FLOAT), draw(FLOAT), draw(FLOAT))
    opt = st.one_of(st.none(), FLOAT)
    verdict = Verdict(
        draw(st.booleans()), draw(st.booleans()), accel, draw(TEXT), draw(opt), draw(opt),
        draw(opt), draw(FLOAT), draw(st.one_of(st.none(), st.integers(0, 40))),
    )  # fmt: skip
    snap = PerceptionSnapshot(
        2.0, PerceptionStatus.OK, "", draw(_tracks(FLOAT)), np.zeros(3), np.zeros(3)
    )
    problems = tuple(draw(st.lists(TEXT, max_size=3)))
    return Decision(
        draw(SEQ), draw(TEXT), draw(STAMP), draw(STAMP), draw(st.booleans()), problems,
        draw(st.booleans()), draw(st.integers(0, 2**31)), snap, verdict, [], draw(TEXT),
        draw(st.booleans()), draw(st.one_of(st.none(), st.booleans())), draw(TEXT), pose,
        draw(st.integers(0, 2**20)),
    )  # fmt: skip


def _dict_bytes(d: Decision) -> bytes | None:
    try:
        data: bytes = msgpack.packb(ScanPipeline.record(d))
    except (OverflowError, TypeError, ValueError):  # (msgpack cannot pack the record either)
        return None
    return data


_SEEN = {"bytes": 0, "declined": 0}


# 100 examples (not 300: drawing the decisions is nearly all of the time), each a whole
# record of ~40 floats, 0-40 tracks, strings and stamps (checked: a kernel wrong only for
# 16+ tracks, or only for a sequence number below -2**31, fails it at 100).
@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_decisions())
def _bytes_are_the_records_packb(d: Decision) -> None:
    got = _record_msgpack(d, PACK)
    want = _dict_bytes(d)
    if got is None:
        _SEEN["declined"] += 1
        return
    _SEEN["bytes"] += 1
    assert want is not None, "bytes for a record msgpack cannot pack"
    assert got == want, (msgpack.unpackb(got), msgpack.unpackb(want))


def test_bytes_are_the_records_packb() -> None:
    # the property, then that it was not vacuous: in one test (a second test reading the
    # counts depended on running after it, in the same process: not so under xdist)
    _SEEN.update(bytes=0, declined=0)
    _bytes_are_the_records_packb()
    assert _SEEN["bytes"] > 33, _SEEN  # (most generated decisions gave bytes)


def test_nan_and_inf_are_none_in_both_forms() -> None:
    nan, inf = math.nan, math.inf
    pose = PoseSample(nan, np.array([inf, -inf, nan]), np.array([1e-300, -0.0, 5e-324]), 0, 0, 0)
    verdict = Verdict(True, False, (nan, inf, -inf), "r", nan, inf, None, -inf, None)
    tracks = StackedTracks(
        [1, 2**62], np.full((2, 6), nan), np.full((2, 6), inf), np.zeros((2, 6, 6)),
        np.ones((2, 2), dtype=np.bool_), [nan, inf], 5.0, [(0.0, 5.0, 9)] * 2,
    )  # fmt: skip
    snap = PerceptionSnapshot(2.0, PerceptionStatus.OK, "", tracks, np.zeros(3), np.zeros(3))
    d = Decision(
        2**64 - 1, "front", inf, nan, True, ("a" * 70000,), True, 0, snap, verdict, [], "none",
        False, None, "m", pose, 4,
    )  # fmt: skip
    got = _record_msgpack(d, PACK)
    assert got is not None and got == msgpack.packb(ScanPipeline.record(d))
    record = msgpack.unpackb(got)
    assert record["scan_s"] is None and record["tracks"][0]["radius_m"] is None
