"""The decision record's msgpack bytes written straight from its rounded floats
(pipeline._record_msgpack, one kernel) against msgpack.packb of the record ScanPipeline.record
builds, on generated decisions: with and without a pose, NaN/inf (None), ints where floats are
expected, unicode strings, no tracks, 16+ tracks (array16), big ints, stamps the one-pass
rounding declines; the StepResult made from them reads as that record; and the msgpack item
walker against msgpack itself."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from companion.daemon import pipeline as pipeline_module
from companion.daemon.pipeline import (
    Decision,
    ScanPipeline,
    StepResult,
    _record_msgpack,
    _record_values,
)
from companion.daemon.policy import Verdict
from companion.perception.snapshot import PerceptionSnapshot, PerceptionStatus, StackedTracks
from companion.recording.packed import PackedRecords, _msgpack_item_end_kernel
from companion.types import PoseSample

FINITE = st.floats(allow_nan=False, allow_infinity=False, min_value=-1e7, max_value=1e7)
ANY = st.one_of(FINITE, st.floats(allow_nan=True, allow_infinity=True), st.floats(-1e-3, 1e-3))
STAMP = st.one_of(st.floats(0.0, 1e6), st.floats(allow_nan=True, allow_infinity=True))
TEXT = st.text(max_size=40)  # unicode, any length class of fixstr/str8
PACK = msgpack.Packer().pack


def _stacked(rows: list[list[float]], ids: list[int]) -> StackedTracks:
    k = len(rows)
    a = np.array(rows, dtype=np.float64).reshape(k, 7)
    state = np.zeros((k, 6))
    state[:, 3:6] = a[:, 3:6]
    rel = np.zeros((k, 6))
    rel[:, 0:3] = a[:, 0:3]
    return StackedTracks(
        ids, state, rel, np.zeros((k, 6, 6)), np.ones((k, 2), dtype=np.bool_),
        a[:, 6].tolist(), 5.0, [(0.0, 5.0, 9)] * k,
    )  # fmt: skip


def _decision(
    stamps: list[float], accel: Any, verdict_values: list[float | None], pose: PoseSample | None,
    tracks: Any, strings: list[str], seq: int = 7, resume: bool | None = None,
) -> Decision:  # fmt: skip
    t_cpa, d_cpa, d_new, rot = verdict_values
    verdict = Verdict(
        True, False, accel, strings[0], t_cpa, d_cpa, d_new, 0.0 if rot is None else rot, None
    )
    snap = PerceptionSnapshot(stamps[1], PerceptionStatus.OK, "", tracks, np.zeros(3), np.zeros(3))
    return Decision(
        seq, strings[1], stamps[0], stamps[1], bool(seq % 2), tuple(strings[2:]), True, 12, snap,
        verdict, [], strings[0][:3], True, resume, "m", pose, 4,
    )  # fmt: skip


def _check(d: Decision) -> bytes | None:
    """The bytes, when made, are packb(record); the StepResult reads as the record."""
    want = ScanPipeline.record(d)
    got = _record_msgpack(d, PACK)
    if got is not None:
        assert got == msgpack.packb(want)
    step = ScanPipeline(None, None, None).result(d)  # type: ignore[arg-type]
    assert step.packed == got
    assert step.record == want
    if got is not None:  # (bit for bit: -0.0 and 0.0, NaN's None)
        assert msgpack.packb(step.record) == got
    return got


@settings(max_examples=300, deadline=None)
@given(
    st.lists(STAMP, min_size=3, max_size=3),
    st.lists(ANY, min_size=3, max_size=3),
    st.lists(st.one_of(st.none(), ANY), min_size=4, max_size=4),
    st.booleans(),
    st.lists(ANY, min_size=6, max_size=6),
    st.lists(st.lists(ANY, min_size=7, max_size=7), max_size=20),
    st.lists(TEXT, min_size=2, max_size=5),
    st.integers(0, 2**40),
    st.sampled_from([None, True, False]),
)
def test_bytes_are_packb_of_the_record(
    stamps: list[float], accel: list[float], verdict_values: list[float | None], with_pose: bool,
    pose_values: list[float], rows: list[list[float]], strings: list[str], seq: int,
    resume: bool | None,
) -> None:  # fmt: skip
    pose = (
        PoseSample(stamps[2], np.array(pose_values[:3]), np.array(pose_values[3:]), 0, 0, 0)
        if with_pose else None
    )  # fmt: skip
    ids = [seq + 3 * i for i in range(len(rows))]
    d = _decision(stamps, accel, verdict_values, pose, _stacked(rows, ids), strings, seq, resume)
    got = _check(d)
    if _record_values(d) is not None:  # the one-pass rounding takes it: so do the bytes
        assert got is not None


def test_edge_decisions() -> None:
    pose = PoseSample(0.9, np.array([1.0, 2.0, 3.0]), np.array([0.5, 0.25, -0.125]), 0, 0, 0)
    rows = [[1.23456, 2.0, -0.0, 0.1, math.nan, 0.3, 0.5]]
    cases = [
        _decision([1.0, 2.0, 0.0], (0.1, 0.2, 0.3), [1.0, None, 2.0, 3.0], pose, (), ["r", "f"]),
        _decision([1.0, 2.0, 0.0], (0, 1, 2), [1, 2, 3, 4], None, _stacked(rows, [5]), ["é", "ü"]),
        _decision([math.nan, math.inf, 0.0], np.zeros(3), [None] * 4, pose, (), ["", "x" * 300]),
        # a stamp the kernel declines (huge): rounded by round(), the bytes written after it
        _decision([9e6 + 0.123456789, 1.5, 0.0], (1, 2, 3), [1, 2, 3, 4], pose, (), ["r", "f"]),
        # 2**70: msgpack cannot pack it, nor the record: the dict form
        _decision([1.0, 2.0, 0.0], (1, 2, 3), [1, 2, 3, 4], pose, (), ["r", "f"], seq=2**70),
        # twenty tracks (an array16 of them)
        _decision(
            [1.0, 2.0, 0.0],
            (1, 2, 3),
            [1, 2, 3, 4],
            pose,
            _stacked(rows * 20, list(range(20))),
            ["r", "f"],
        ),
    ]
    made = [_check(d) is not None for d in cases]
    assert made == [True, True, True, True, False, True]


def test_a_record_not_made_as_bytes_is_the_dict_itself() -> None:
    odd = _decision([1.0, 2.0, 0.0], (1, 2), [1, 2, 3, 4], None, (), ["r", "f"])  # 2 accel
    step = ScanPipeline(None, None, None).result(odd)  # type: ignore[arg-type]
    assert step.packed is None and step.record["accel_ned_m_s2"] == [1.0, 2.0]


def test_step_result_reads_its_record_once_and_stays_frozen() -> None:
    d = _decision([1.0, 2.0, 0.0], (1, 2, 3), [1, 2, 3, 4], None, (), ["r", "f"])
    step = ScanPipeline(None, None, None).result(d)  # type: ignore[arg-type]
    assert type(step) is StepResult and step.packed is not None
    first = step.record
    assert step.record is first and first == ScanPipeline.record(d)
    with pytest.raises(dataclasses.FrozenInstanceError):
        step.packed = b""  # type: ignore[misc]
    other = StepResult(dict(first), step.actions, step.snapshot, step.verdict)
    assert other == step and other.packed is None
    assert other != StepResult({}, step.actions, step.snapshot, step.verdict)


MSGPACK_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**63), 2**64 - 1) | st.floats() | st.text()
    | st.binary(max_size=300),
    lambda inner: st.lists(inner, max_size=20) | st.dictionaries(st.text(max_size=5), inner),
    max_leaves=60,
)  # fmt: skip


# 100 examples (not the 300 of before: generating these trees is nearly all of the time):
# each is up to five trees of up to 60 leaves, every prefix of the first one cut, so every
# header class (fix/8/16/32 str, bin, array, map; every int and float width) is walked and
# cut many times over (checked: a walker wrong only at map16 fails it). bin16 and bin32 are
# pinned: st.binary(max_size=300) all but never draws 256+ bytes (a walker wrong only at bin16
# passed the 300 examples of before too).
@settings(max_examples=100, deadline=None)
@given(st.lists(MSGPACK_VALUES, min_size=1, max_size=5))
@example([[1, b"b" * 256], {"k": b"c" * 65536}])
def test_item_walker_finds_each_item_end(values: list[Any]) -> None:
    parts = [msgpack.packb(v) for v in values]
    data = b"".join(parts)
    pos = 0
    for part in parts:
        end = _msgpack_item_end_kernel(data, pos)
        assert end == pos + len(part)
        pos = end
    for cut in range(1, len(parts[0])):  # a cut item runs past the end
        assert _msgpack_item_end_kernel(data[:cut], 0) == -1


def test_item_walker_refuses_ext_types() -> None:
    data = msgpack.packb(msgpack.ExtType(1, b"ab"))
    assert _msgpack_item_end_kernel(data, 0) == -1


def test_packed_records_read_as_the_list() -> None:
    recs: list[dict[str, Any]] = [{"a": 1, "b": [1.5, None, "x"]}, {"c": {"d": True}}, {"e": -0.0}]
    seq = PackedRecords()
    seq.append_packed(msgpack.packb(recs[0]))
    seq.append(recs[1])
    seq.append_packed(msgpack.packb(recs[2]))
    assert len(seq) == 3 and seq == recs and list(seq) == recs and seq[1:] == recs[1:]
    assert math.copysign(1.0, seq[2]["e"]) == -1.0
    assert seq[0] is seq[0]  # decoded once, kept
    assert seq != recs[:2] and seq != "no" and seq == PackedRecords(recs)


def test_step_result_copies_and_pickles() -> None:
    import copy
    import pickle

    d = _decision([1.0, 2.0, 0.0], (1, 2, 3), [1, 2, 3, 4], None, (), ["r", "f"])
    step = ScanPipeline(None, None, None).result(d)  # type: ignore[arg-type]
    for other in (copy.copy(step), pickle.loads(pickle.dumps(step))):
        assert type(other) is StepResult and other.packed == step.packed
        assert other.record == step.record


def test_step_result_makes_only_the_form_read() -> None:
    """Live reads the dict (built as ScanPipeline.record builds it, no bytes made), replay the
    bytes (no dict made): each equal to what the other form gives."""
    pose = PoseSample(0.9, np.array([1.0, 2.0, 3.0]), np.array([0.5, 0.25, -0.125]), 0, 0, 0)
    rows = [[1.23456, 2.0, -0.0, 0.1, math.nan, 0.3, 0.5]]
    d = _decision(
        [1.0, 2.0, 0.0], (0.1, 0.2, 0.3), [1, 2, 3, 4], pose, _stacked(rows, [5]), ["r", "f"]
    )
    pipe = ScanPipeline(None, None, None)  # type: ignore[arg-type]
    live = pipe.result(d)
    assert live.record == ScanPipeline.record(d)
    assert live._packed is pipeline_module._NOT_YET  # (no bytes made for it)
    assert live.packed == msgpack.packb(live.record)  # made when asked, after the dict
    replayed = pipe.result(d)
    assert replayed.packed == _record_msgpack(d, PACK)
    assert replayed._record is None  # (no dict made for it)
    assert replayed.record == live.record  # decoded from the bytes
