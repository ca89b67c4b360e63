"""``json_as_msgpack`` writes each value as it reads it, a container's header room kept at its
open and the body moved at its close when the header needs other room: every size class of
header at every depth, batches mixing payloads it takes and refuses, and decision records
laid out as the pipeline lays them out, each against ``msgpack.packb(json.loads(payload))``."""

from __future__ import annotations

import json
from typing import Any

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.recording.packed import AllRead, json_as_msgpack
from companion.recording.recorder import decision_payload


def _encoded(obj: Any) -> bytes:
    return decision_payload(obj)


def _assert_packs(payloads: list[bytes]) -> None:
    got = json_as_msgpack(payloads)
    assert len(got) == len(payloads)
    for payload, packed in zip(payloads, got, strict=True):
        assert packed is not None, payload[:80]
        assert packed.data == msgpack.packb(json.loads(payload))


@pytest.mark.parametrize("n", [0, 1, 15, 16, 17, 65535, 65536])
def test_the_top_object_of_every_header_size(n: int) -> None:
    # kept room 3 at the top: a fixmap moves the body back, a map32 forward
    _assert_packs([_encoded({f"k{i}": i for i in range(n)})])


@pytest.mark.parametrize("n", [0, 1, 15, 16, 65535, 65536])
@pytest.mark.parametrize("depth", [1, 2, 5])
def test_inner_containers_of_every_header_size(n: int, depth: int) -> None:
    inner: Any = list(range(n)) if depth % 2 else {str(i): [i] for i in range(n)}
    for d in range(depth - 1):
        inner = [inner, {"after": d}] if d % 2 else {"x": inner, "y": [1.5] * 16}
    _assert_packs([_encoded({"a": 1, "v": inner, "z": "end"})])


def test_a_refused_payload_leaves_no_bytes_between_taken_ones() -> None:
    good = [_encoded({"a": list(range(20)), "b": {str(i): 0.5 for i in range(17)}}) for _ in "ab"]
    bad = _encoded({"a": list(range(20)), "b": "x" * 300})[:-3] + b"\\u0041"  # refused late
    payloads = [good[0], bad, good[1], b'{"a":[1,2,', good[0]]
    got = json_as_msgpack(payloads)
    assert got[1] is None and got[3] is None
    for i in (0, 2, 4):
        packed = got[i]
        assert packed is not None and packed.data == msgpack.packb(json.loads(payloads[i]))


_LEAF = (
    st.none()
    | st.booleans()
    | st.integers(-(10**18) + 1, 10**18 - 1)
    | st.text(
        st.characters(min_codepoint=32, max_codepoint=126, exclude_characters='"\\'), max_size=3
    )
    | st.builds(round, st.floats(-1e6, 1e6), st.integers(0, 6))
)
# cheap leaves (one draw each: hypothesis' data budget goes to the containers' sizes)
_CHEAP_LEAF = st.sampled_from(
    [None, True, False, 0, -1, 127, 128, -33, 70000, 0.5, -2.25, 1e22, "", "ab", "x" * 40]
)
_WIDE = st.recursive(
    _CHEAP_LEAF | _LEAF,
    lambda inner: (
        st.lists(inner, min_size=12, max_size=20)
        | st.dictionaries(st.sampled_from([f"k{i}" for i in range(30)]), inner, max_size=20)
    ),
    max_leaves=60,
)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.dictionaries(st.text("abcdefgh", max_size=3), _WIDE, max_size=20), max_size=3))
def test_wide_nested_records(objs: list[dict[str, Any]]) -> None:
    # containers around the fix/16 boundary at every depth, several to a batch
    if objs:
        _assert_packs([_encoded(o) for o in objs])


_R = st.builds(round, st.floats(-1e3, 1e3), st.integers(0, 6))
_TRACK = st.fixed_dictionaries(
    {
        "id": st.integers(0, 10**6),
        "p_rel_ned_m": st.lists(_R, min_size=3, max_size=3),
        "v_obstacle_ned_m_s": st.lists(_R, min_size=3, max_size=3),
        "radius_m": _R,
    }
)
_OPTIONAL_FLOAT = st.none() | _R
# a decision record as the pipeline lays it out (its keys in its order), the pose part optional
_DECISION = st.tuples(
    st.fixed_dictionaries(
        {
            "seq": st.integers(1, 10**9),
            "scanner": st.sampled_from(["front", "rear"]),
            "scan_s": _R,
            "time_s": _R,
            "status": st.sampled_from(["ok", "unknown"]),
            "problems": st.lists(
                st.sampled_from(["stale attitude", "lost heartbeat"]), max_size=20
            ),
            "accepted": st.booleans(),
            "n_points": st.integers(0, 400),
            "tracks": st.lists(_TRACK, max_size=20),
            "threat": st.booleans(),
            "feasible": st.booleans(),
            "accel_ned_m_s2": st.lists(_R, min_size=3, max_size=3),
            "t_cpa_s": _OPTIONAL_FLOAT,
            "d_cpa_m": _OPTIONAL_FLOAT,
            "d_cpa_new_m": _OPTIONAL_FLOAT,
            "rotation_deg": _R,
            "reason": st.sampled_from(["clear: no obstacle", "no safe velocity (already inside)"]),
            "command": st.sampled_from(["none", "hold", "accel"]),
            "engaged": st.booleans(),
            "resume_clear": st.none() | st.booleans(),
            "mode": st.just("protect"),
        }
    ),
    st.none()
    | st.fixed_dictionaries(
        {
            "pose_s": _R,
            "poses": st.integers(0, 100),
            "vehicle_ned_m": st.lists(_R, min_size=3, max_size=3),
            "vehicle_v_ned_m_s": st.lists(_R, min_size=3, max_size=3),
        }
    ),
).map(lambda parts: {**parts[0], **(parts[1] or {})})


@settings(max_examples=60, deadline=None)
@given(st.lists(_DECISION, min_size=1, max_size=5))
def test_decision_records_as_the_pipeline_writes_them(records: list[dict[str, Any]]) -> None:
    payloads = [_encoded(r) for r in records]
    got = json_as_msgpack(payloads)
    assert type(got) is AllRead  # every one taken, with its head
    for record, payload, packed in zip(records, payloads, got, strict=True):
        assert packed is not None and packed.data == msgpack.packb(json.loads(payload))
        assert packed.head == (record["scanner"], record["scan_s"], record["time_s"])
