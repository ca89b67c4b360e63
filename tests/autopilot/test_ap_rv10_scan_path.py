"""Adversarial review of the link's per-scan shortcuts (round 10): PoseHistory.recent's
bisection from the last window's start, on generated streams with special stamps (-0.0, 0.0,
+-inf, NaN, repeats, late ones) and windows starting exactly at stamps and next to them; and
the session's kept command limits against the limits of the moment through any sequence of
parameter sets (the same value, refused, NaN, another), stores swapped (and the old one
changed meanwhile, then swapped back) and settings replaced."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.autopilot.parameters import ParameterStore
from companion.autopilot.session import MavlinkSession
from companion.autopilot.setpoints import AccelLimits
from companion.autopilot.settings import LinkSettings
from companion.autopilot.state import PoseHistory, pose_row, recent_poses
from companion.types import PoseSample

_STAMP = st.one_of(
    st.sampled_from([0.0, -0.0, 1.0, math.inf, -math.inf, math.nan]),
    st.integers(0, 40).map(lambda i: i * 0.25),
    st.floats(-1.0, 12.0),
)


def _sample(t: float, i: int) -> PoseSample:
    return PoseSample(t, np.full(3, float(i)), np.full(3, -float(i)), 0.1, 0.2, float(i))


def _check(h: PoseHistory, since_s: float) -> None:
    w = h.recent(since_s)
    want = recent_poses(list(h._samples), since_s)
    assert len(w) == len(want) and all(x is y for x, y in zip(w, want, strict=True))
    rows = np.array([pose_row(s) for s in want]).reshape(len(want), 10)
    assert w.rows.tobytes() == rows.tobytes()


@settings(max_examples=300, deadline=None)
@given(
    st.sampled_from([2, 3, 5, 16]),
    st.lists(st.tuples(st.booleans(), _STAMP, st.integers(-2, 2)), min_size=1, max_size=120),
)
def test_windows_are_recent_poses(capacity: int, ops: list[tuple[bool, float, int]]) -> None:
    h = PoseHistory(capacity)
    stamps: list[float] = []
    for i, (append, t, k) in enumerate(ops):
        if append or not stamps:
            # (mostly on from the last stamp: the history's real use; else the drawn stamp)
            t = t if k == 2 or not stamps else (stamps[-1] + abs(t) * 0.01 if k >= 0 else t)
            h.append(_sample(t, i))
            stamps.append(t)
        else:  # a window from a stamp seen (exactly, or a float next to it) or the drawn one
            s = stamps[(i * 7919) % len(stamps)] if k != 2 else t
            if k == -1:
                s = math.nextafter(s, -math.inf)
            elif k == 1:
                s = math.nextafter(s, math.inf)
            _check(h, s)
    _check(h, stamps[-1])


_LIMITS = st.builds(AccelLimits, *[st.sampled_from([0.5, 1.0, 3.0, 4.0, 8.0, 30.0])] * 4)


@settings(max_examples=200, deadline=None)
@given(
    st.lists(
        st.one_of(
            st.tuples(st.just("set"), st.sampled_from([0.25, 1.0, 2.0, 9.0, -1.0, math.nan, 0.0])),
            st.tuples(st.just("set_old"), st.sampled_from([0.25, 3.0, 5.0])),
            st.tuples(st.just("swap"), st.none()),
            st.tuples(st.just("settings"), _LIMITS),
        ),
        max_size=30,
    )
)
def test_kept_limits_are_the_limits_of_the_moment(ops: list[tuple[str, object]]) -> None:
    sess = MavlinkSession(LinkSettings(url="memory:x:0"), now_s=0.0)
    stores = [sess.parameters, ParameterStore()]
    for op, arg in ops:
        if op == "set":
            sess.parameters.set("SP_ACC_MAX", arg)  # type: ignore[arg-type]
        elif op == "set_old":  # (the store not in use changed: it counts once swapped back)
            other = stores[1] if sess.parameters is stores[0] else stores[0]
            other.set("SP_ACC_MAX", arg)  # type: ignore[arg-type]
        elif op == "swap":
            sess.parameters = stores[1] if sess.parameters is stores[0] else stores[0]
        else:
            sess.settings = replace(sess.settings, accel_limits=arg)  # type: ignore[arg-type]
        lim, cap = sess.settings.accel_limits, sess.parameters.get("SP_ACC_MAX")
        want = lim if cap is None else AccelLimits(
            min(lim.north_max_m_s2, cap), min(lim.east_max_m_s2, cap),
            min(lim.down_max_m_s2, cap), min(lim.norm_max_m_s2, cap),
        )  # fmt: skip
        got = sess.accel_limits()
        assert got == want, (op, arg)
        b = sess.bound_command((100.0, -100.0, 100.0))
        assert b is not None and abs(float(b[0])) <= want.north_max_m_s2
