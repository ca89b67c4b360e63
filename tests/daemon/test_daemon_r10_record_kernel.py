"""The record's one bytes kernel (pipeline._record_msgpack_kernel) on its own: the layout is the
record's key order; the floats it is given rounded already (``rounded``: the path after a
declined stamp) give the bytes their rounding gives; and every input it must refuse (shapes,
the items' count, the ids not one per row, bytes left over, an item it cannot walk) gives none,
never bytes."""

from __future__ import annotations

import math
from typing import Any

import msgpack
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.daemon.pipeline import (
    _HEAD,
    _ITEMS,
    _LAYOUT,
    _POSE_LAYOUT,
    Decision,
    ScanPipeline,
    _record_bytes,
    _record_kernel,
    _record_msgpack,
    _record_msgpack_kernel,
)
from companion.daemon.policy import Verdict
from companion.perception.snapshot import PerceptionSnapshot, PerceptionStatus, StackedTracks
from companion.types import PoseSample

PACK = msgpack.Packer().pack
_HEAD_SCALE = np.array([1e9] * 3 + [1e6] * 7)
VALUE = st.one_of(
    st.floats(-1e6, 1e6), st.floats(allow_nan=True, allow_infinity=True), st.floats(-1e-3, 1e-3)
)


def _decision(pose: PoseSample | None, k: int) -> Decision:
    rel, state = np.zeros((k, 6)), np.ones((k, 6))
    tracks = StackedTracks(
        list(range(k)), state, rel, np.zeros((k, 6, 6)), np.ones((k, 2), dtype=np.bool_),
        [0.5] * k, 5.0, [(0.0, 5.0, 9)] * k,
    )  # fmt: skip
    verdict = Verdict(True, False, (1.0, 2.0, 3.0), "r", 1.0, 2.0, 3.0, 4.0, None)
    snap = PerceptionSnapshot(2.0, PerceptionStatus.OK, "", tracks, np.zeros(3), np.zeros(3))
    return Decision(
        7, "front", 1.0, 2.0, True, (), True, 12, snap, verdict, [], "none", False, None, "m",
        pose, 4,
    )  # fmt: skip


def _items(k: int, pose: bool = True) -> bytes:
    fields = [1, "front", "ok", [], True, 12, list(range(k)), False, True, "", "none", False]
    data: bytes = PACK((*fields, None, "m", 4 if pose else 0))
    return data


def _kernel(
    head: np.ndarray, pos: np.ndarray, vel: np.ndarray, rel: np.ndarray, state: np.ndarray,
    r: np.ndarray, items: bytes, with_pose: bool, rounded: bool,
) -> np.ndarray:  # fmt: skip
    """The kernel's bytes as an array (none: empty), in a buffer with room to spare; a buffer
    one byte short of the room it asks for gets nothing written and the same request."""

    def call(out: np.ndarray) -> int:
        n: int = _record_msgpack_kernel(
            head, pos, vel, rel, state, r, items, with_pose, rounded, out
        )
        return n

    out = np.full(1 << 16, 0xEE, np.uint8)
    n = call(out)
    assert n >= 0  # (room enough)
    if n:
        room = -call(np.empty(0, np.uint8))
        assert n <= room
        short = np.full(room - 1, 0xEE, np.uint8)
        assert call(short) == -room
        assert (short == 0xEE).all()
        exact = np.empty(room, np.uint8)
        assert call(exact) == n
        assert exact[:n].tobytes() == out[:n].tobytes()
    return out[:n].copy()


def _args(k: int, pose: bool = True) -> tuple[np.ndarray, ...]:
    head = np.linspace(0.5, 9.5, _HEAD)
    vec = np.array([1.0, 2.0, 3.0]) if pose else np.empty(0)
    rows = np.arange(7.0 * k).reshape(k, 7) / 7.0
    return head, vec, vec * 2, rows, rows, rows[:, 6]


def test_layout_is_the_records_key_order() -> None:
    """The template's keys in the order ScanPipeline.record writes them, with and without a
    pose; the items are the non-float values in that order."""
    assert list(ScanPipeline.record(_decision(None, 2))) == [key for key, _, _ in _LAYOUT]
    pose = PoseSample(0.5, np.zeros(3), np.ones(3), 0.0, 0.0, 0.0)
    with_pose = _decision(pose, 0)
    assert list(ScanPipeline.record(with_pose)) == [k for k, _, _ in _LAYOUT + _POSE_LAYOUT]
    floats = {"scan_s", "time_s", "pose_s", "accel_ned_m_s2", "t_cpa_s", "d_cpa_m"}
    floats |= {"d_cpa_new_m", "rotation_deg", "vehicle_ned_m", "vehicle_v_ned_m_s"}
    assert [k for k in ScanPipeline.record(with_pose) if k not in floats] == list(_ITEMS)


@settings(max_examples=200, deadline=None)
@given(
    st.lists(VALUE, min_size=_HEAD + 6, max_size=_HEAD + 6),
    st.lists(st.lists(VALUE, min_size=7, max_size=7), max_size=18),
    st.booleans(),
)
def test_rounded_floats_give_the_bytes_of_their_rounding(
    values: list[float], rows: list[list[float]], pose: bool
) -> None:
    k = len(rows)
    head = np.array(values[:_HEAD])
    pos = np.array(values[_HEAD : _HEAD + 3]) if pose else np.empty(0)
    vel = np.array(values[_HEAD + 3 :]) if pose else np.empty(0)
    a = np.array(rows, dtype=np.float64).reshape(k, 7)
    rel, state = np.zeros((k, 6)), np.zeros((k, 6))
    rel[:, 0:3], state[:, 3:6] = a[:, 0:3], a[:, 3:6]
    r = a[:, 6].copy()
    items = _items(k, pose)
    got = _kernel(head, pos, vel, rel, state, r, items, pose, False)
    # the rounding kernel's values, then the bytes of those, as given
    out = np.empty(_HEAD + 2 * pos.shape[0] + 7 * k)
    bad = _record_kernel(head, _HEAD_SCALE, 0, pos, vel, a[:, 0:3], a[:, 3:6], a[:, 6], out)
    assert (bad < 0) == (got.shape[0] == 0)
    if bad < 0:
        return
    n = pos.shape[0]
    m = out[_HEAD + 2 * n :].reshape(k, 7)
    again = _kernel(
        out[:_HEAD], out[_HEAD : _HEAD + n], out[_HEAD + n : _HEAD + 2 * n], m, m, m[:, 6], items,
        pose, True,
    )  # fmt: skip
    assert again.tobytes() == got.tobytes()
    record = msgpack.unpackb(got.tobytes())
    assert [t["id"] for t in record["tracks"]] == list(range(k))
    assert ("poses" in record) == pose
    scan_s = out[0]
    assert record["scan_s"] == (None if math.isnan(scan_s) else scan_s)


def test_what_it_must_refuse_gives_no_bytes() -> None:
    head, pos, vel, rows, _, r = _args(3)
    items = _items(3)
    assert _kernel(head, pos, vel, rows, rows, r, items, True, False).shape[0] > 0
    ext = PACK((*msgpack.unpackb(items)[:-1], msgpack.ExtType(1, b"x")))  # the last an ext
    none = [
        (head[:-1], pos, vel, rows, rows, r, items),  # the head short
        (head, pos, vel[:2], rows, rows, r, items),  # vectors not of one length
        (head, pos[:2], vel[:2], rows, rows, r, items),  # 2-vectors
        (head, pos[:0], vel[:0], rows, rows, r, items),  # a pose without its vectors
        (head, pos, vel, rows[:2], rows, r, items),  # rows not one per radius
        (head, pos, vel, rows[:, :2], rows, r, items),  # p rows short
        (head, pos, vel, rows, rows[:, :5], r, items),  # v rows short
        (head, pos, vel, rows, rows, r, _items(2)),  # two ids for three rows
        (head, pos, vel, rows, rows, r, items + b"\xc0"),  # a byte left over
        (head, pos, vel, rows, rows, r, items[:-1]),  # an item cut
        (head, pos, vel, rows, rows, r, b""),  # nothing
        (head, pos, vel, rows, rows, r, PACK((1, 2, 3))),  # another count
        (head, pos, vel, rows, rows, r, PACK(1)),  # not an array
        (head, pos, vel, rows, rows, r, ext),  # an item it cannot walk
    ]  # fmt: skip
    for args in none:
        assert _kernel(*args, True, False).shape[0] == 0
        assert _kernel(*args, True, True).shape[0] == 0
    # the ids not an array: the tracks' item a map
    fields = list(msgpack.unpackb(items))
    fields[6] = {"a": 1}
    assert _kernel(head, pos, vel, rows, rows, r, PACK(fields), True, False).size == 0


def test_a_value_near_a_tie_is_declined_unless_rounded() -> None:
    head, pos, vel, rows, _, r = _args(1)
    head[3] = 0.0000005  # 0.5 at 6 decimals: a tie
    items = _items(1)
    assert _kernel(head, pos, vel, rows, rows, r, items, True, False).shape[0] == 0
    got = _kernel(head, pos, vel, rows, rows, r, items, True, True)
    assert msgpack.unpackb(got.tobytes())["accel_ned_m_s2"][0] == 0.0000005


def test_pose_vectors_of_other_kinds() -> None:
    """Lists, tuples, other dtypes, other shapes: the bytes are packb of the record whenever
    they are made (float64 arrays, lists and tuples of 3 numbers), none otherwise."""
    vectors: list[Any] = [
        np.array([1.0, 2.0, 3.5]), [1.0, 2, 3.5], (1.0, 2.0, None), np.array([1, 2, 3]),
        np.array([1.0, 2.0, 3.0], np.float32), np.zeros(4), np.zeros(0), np.zeros((3, 1)),
        np.arange(6.0)[::2],
    ]  # fmt: skip
    made = []
    for v in vectors:
        pose = PoseSample(0.5, v, np.array([0.25, 0.5, 0.75]), 0.0, 0.0, 0.0)
        d = _decision(pose, 2)
        got = _record_msgpack(d, PACK)
        made.append(got is not None)
        if got is not None:
            assert got == msgpack.packb(ScanPipeline.record(d))
    assert made == [True, True, True, False, False, False, False, False, True]


def test_many_tracks_take_a_larger_buffer() -> None:
    """A record with more tracks than the reused buffer has room for: the kernel asks for the
    room and _record_bytes gives the same bytes from a buffer that large."""
    head, pos, vel, rows, _, r = _args(60)
    items = _items(60)
    want = _kernel(head, pos, vel, rows, rows, r, items, True, False).tobytes()
    assert len(want) > 4096
    assert _record_bytes(head, pos, vel, rows, rows, r, items, True, False) == want
    assert _record_bytes(head, pos, vel, rows, rows, r, items + b"\xc0", True, False) is None
