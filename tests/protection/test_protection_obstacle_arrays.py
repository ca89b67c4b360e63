"""ObstacleArrays (one scan's obstacles as stacked rows) and decide_fields.

decide() on the rows must answer exactly as on ObstacleEstimate objects made from the same
rows, field by field and bit for bit, hint chain and deferred searches included; bad rows must
be refused with the same message; rows that are not numeric arrays of the right shapes are not
stacked at all (the caller then builds estimates). decide_fields() is decide() in plain values.
"""

from __future__ import annotations

import dataclasses
import json
import math
from typing import Any

import numpy as np
import pytest

from companion.errors import LocalUsageError
from companion.protection import assess
from companion.protection.config import ProtectionConfig
from companion.protection.obstacles import ObstacleArrays, ObstacleEstimate
from companion.protection.scenarios import ten_obstacle_sequences
from companion.protection.solver import Decision, Hint, decide, decide_fields, threatened

CFG = ProtectionConfig()


def _rows(obs: list[ObstacleEstimate], first_id: int) -> ObstacleArrays:
    got = ObstacleArrays.from_rows(
        np.array([ob.p_rel_ned_m for ob in obs]),
        np.array([ob.v_obstacle_ned_m_s for ob in obs]),
        [ob.radius_m for ob in obs],
        [first_id + i for i in range(len(obs))],
    )
    assert got is not None
    return got


def _same(a: Any, b: Any) -> bool:
    """Equal, bit for bit where floats (json keeps -0.0 apart from 0.0, NaN as NaN)."""

    def plain(x: Any) -> Any:
        if isinstance(x, np.ndarray):
            return ["array", x.dtype.str, x.tolist()]
        if isinstance(x, Hint):
            return ["hint", *map(plain, dataclasses.astuple(x))]
        if isinstance(x, tuple | list):
            return [plain(y) for y in x]
        return x

    return json.dumps(plain(a)) == json.dumps(plain(b))


def _fields(d: Decision) -> list[Any]:
    return [getattr(d, f.name) for f in dataclasses.fields(d)]


def test_rows_decide_as_the_objects_bit_for_bit() -> None:
    seqs = ten_obstacle_sequences(
        10, 40, 77, CFG, radius_offset_m=-1.5, filler_range_m=(6.0, 30.0),
        filler_radius_m=(0.2, 1.0),
    )  # fmt: skip
    threats = warm = 0
    for seq in seqs:
        hint_a: Hint | None = None
        hint_b: Hint | None = None
        for k, (v_r, obs) in enumerate(seq):
            rows = _rows(obs, 1 + 100 * (k // 10))  # re-numbered now and then: new threat ids
            objects = list(rows)  # the ObstacleEstimates the rows stand for
            assert [o.track_id for o in objects] == list(rows.track_ids)
            for x, y in zip(objects, obs, strict=True):
                assert type(x.radius_m) is float and x.radius_m == y.radius_m
                np.testing.assert_array_equal(x.p_rel_ned_m, y.p_rel_ned_m)
            a = decide(v_r, rows, 20.0, CFG, hint=hint_a, defer_global=True)
            b = decide(v_r, objects, 20.0, CFG, hint=hint_b, defer_global=True)
            assert _same(_fields(a), _fields(b))
            threats += a.threat
            warm += a.search == "warm"
            if a.global_due:  # the deferred search, as the daemon runs it after acting
                g = decide(v_r, rows, 20.0, CFG)
                assert _same(_fields(g), _fields(decide(v_r, objects, 20.0, CFG)))
                hint_a = hint_b = g.hint
            else:
                hint_a, hint_b = a.hint, b.hint
            v = -0.5 * v_r
            assert threatened(v, rows, CFG) == threatened(v, objects, CFG)
    assert threats > 30 and warm > 5, (threats, warm)


def test_decide_fields_is_decide_in_plain_values() -> None:
    seq = ten_obstacle_sequences(
        4, 40, 77, CFG, radius_offset_m=-1.5, filler_range_m=(6.0, 30.0),
        filler_radius_m=(0.2, 1.0),
    )  # fmt: skip
    seen = set()
    for scans in seq:
        hint: Hint | None = None
        for v_r, obs in scans:
            # the scan, with the last hint; and the same scene flown away from (clear)
            for away, v, h in ((False, v_r, hint), (True, -v_r, None)):
                f = decide_fields(v, obs, 15.0, CFG, hint=h)
                d = decide(v, obs, 15.0, CFG, hint=h)
                assert type(f.accel_ned_m_s2) is tuple and type(f.v_new_ned_m_s) is tuple
                assert _same(list(f[4:]), _fields(d)[4:])
                assert _same(np.array(f.accel_ned_m_s2), d.accel_ned_m_s2)
                assert _same(np.array(f.v_new_ned_m_s), d.v_new_ned_m_s)
                assert (f.threat, f.feasible) == (d.threat, d.feasible)
                seen.add((f.threat, f.search))
                if not away:
                    hint = d.hint
    # clear scans and answers: every branch of decide_fields was compared
    assert {(False, ""), (True, ""), (True, "warm")} <= seen, seen
    none = decide_fields((3.0, 0.0, 0.0), [], None, CFG)
    assert none.reason == "no obstacles" and none.accel_ned_m_s2 == (0.0, 0.0, 0.0)
    assert _same(_fields(decide((3.0, 0.0, 0.0), [], None, CFG))[4:], list(none[4:]))


@pytest.mark.parametrize(
    ("row", "field", "value"),
    [
        (0, "p", math.nan),
        (2, "v", math.inf),
        (1, "p", 2e6),
        (1, "r", -0.5),
        (2, "r", math.nan),
    ],
)
def test_bad_rows_are_refused_as_the_objects_are(row: int, field: str, value: float) -> None:
    rng = np.random.default_rng(7)
    p = rng.normal(size=(3, 3)) * 10.0
    v = rng.normal(size=(3, 3))
    r = [0.5, 1.0, 1.5]
    if field == "p":
        p[row, 1] = value
    elif field == "v":
        v[row, 0] = value
    else:
        r[row] = value
    rows = ObstacleArrays.from_rows(p, v, r, [5, 6, 7])
    assert rows is not None
    objects = [ObstacleEstimate(p[i], v[i], r[i], 5 + i) for i in range(3)]
    with pytest.raises(LocalUsageError) as on_rows:
        decide((3.0, 0.0, 0.0), rows, 10.0, CFG)
    with pytest.raises(LocalUsageError) as on_objects:
        decide((3.0, 0.0, 0.0), objects, 10.0, CFG)
    assert str(on_rows.value) == str(on_objects.value)
    assert f"obstacles[{row}]" in str(on_rows.value)


def test_rows_that_are_not_numeric_arrays_of_the_right_shape_are_not_stacked() -> None:
    p, v = np.zeros((2, 3)), np.ones((2, 3))
    assert ObstacleArrays.from_rows(p, v, [1.0, 2.0], [1, 2]) is not None
    assert ObstacleArrays.from_rows(p, v, [1.0, 2.0], [1]) is None  # ids: one short
    assert ObstacleArrays.from_rows(p[:, :2], v[:, :2], [1.0, 2.0], [1, 2]) is None
    assert ObstacleArrays.from_rows(p, v, np.array([1.0, 2.0], np.float32), [1, 2]) is None
    assert ObstacleArrays.from_rows(p, v, [1, 2], [1, 2]) is None  # integer radii: general path
    assert ObstacleArrays.from_rows(p.astype(object), v, [1.0, 2.0], [1, 2]) is None
    assert ObstacleArrays.from_rows(p, v, ["a", 2.0], [1, 2]) is None  # type: ignore[list-item]
    # numeric rows of other dtypes are converted as the estimates' packing converts them
    got = ObstacleArrays.from_rows(p.astype(np.float32), v.astype(np.int64), [1.0, 2.0], [3, 4])
    assert got is not None and got.p_rel_ned_m.dtype == got.v_obstacle_ned_m_s.dtype == np.float64
    np.testing.assert_array_equal(got.v_obstacle_ned_m_s, v)
    one = ObstacleArrays.from_rows(p[:1], v[:1], [0.5], [None])
    assert one is not None and len(one) == 1 and one[0].track_id is None
    assert one[0:1] == (one[0],)


def test_float64_rows_are_kept_as_they_are_and_never_written() -> None:
    """Perception's snapshot arrays are used uncopied (views, any strides) and must never be
    written to: read-only rows decide exactly as estimates made from copies of them, the
    rows are unchanged, and the assessment's arrays are its own (not the rows' memory)."""
    seqs = ten_obstacle_sequences(
        2, 30, 78, CFG, radius_offset_m=-1.5, filler_range_m=(6.0, 30.0),
        filler_radius_m=(0.2, 1.0),
    )  # fmt: skip
    threats = 0
    for seq in seqs:
        hint_a: Hint | None = None
        hint_b: Hint | None = None
        for v_r, obs in seq:
            m = len(obs)
            # as perception stacks them: column slices of wider rows, the radius a column too
            rel, state, history = np.zeros((m, 6)), np.zeros((m, 6)), np.zeros((m, 4))
            rel[:, 0:3] = [ob.p_rel_ned_m for ob in obs]
            state[:, 3:6] = [ob.v_obstacle_ned_m_s for ob in obs]
            history[:, 0] = [ob.radius_m for ob in obs]
            for a in (rel, state, history):
                a.setflags(write=False)
            before = [a.copy() for a in (rel, state, history)]
            p, v, r = rel[:, 0:3], state[:, 3:6], history[:, 0]
            rows = ObstacleArrays.from_rows(p, v, r, list(range(m)))
            assert rows is not None
            assert rows.p_rel_ned_m is p and rows.v_obstacle_ned_m_s is v and rows.radius_m is r
            copies = [ObstacleEstimate(p[i].copy(), v[i].copy(), float(r[i]), i) for i in range(m)]
            got = decide(v_r, rows, 20.0, CFG, hint=hint_a, defer_global=True)
            want = decide(v_r, copies, 20.0, CFG, hint=hint_b, defer_global=True)
            assert _same(_fields(got), _fields(want))
            assert threatened(-v_r, rows, CFG) == threatened(-v_r, copies, CFG)
            for x, y in zip((rel, state, history), before, strict=True):
                np.testing.assert_array_equal(x, y)
            found = assess.assess(rows, tuple(v_r.tolist()), CFG)
            assert not np.shares_memory(found.pv, rel) and not np.shares_memory(found.pv, state)
            np.testing.assert_array_equal(found.pv[:, 0], p)
            np.testing.assert_array_equal(found.pv[:, 1], v)
            threats += got.threat
            hint_a, hint_b = got.hint, want.hint
    assert threats > 5, threats


def test_the_rows_are_views_of_what_was_given() -> None:
    """float64 rows are not copied (a later change to them shows; the caller keeps them
    unchanged: perception's snapshot never writes them again); others are converted once."""
    p, v = np.zeros((1, 3)), np.ones((1, 3))
    got = ObstacleArrays.from_rows(p, v, [1.0], [1])
    assert got is not None
    p[0, 0] = 9.0
    assert got.p_rel_ned_m[0, 0] == 9.0 and got[0].p_rel_ned_m[0] == 9.0
    q = np.zeros((1, 3), dtype=np.float32)
    conv = ObstacleArrays.from_rows(q, v, [1.0], [1])
    assert conv is not None
    q[0, 0] = 9.0
    assert conv.p_rel_ned_m[0, 0] == 0.0
