"""The per-scan link path's shortcuts give what the general paths give.

- PoseHistory.recent starts its bisection at the last window's start when that is a valid lower
  bound: the windows are recent_poses' of the held samples whatever the order of the calls
  (later, earlier, the same, NaN), the samples (duplicates, out of order, NaN) and the cuts.
- MavlinkSession bounds a command of three Python floats without accel_xyz, and keeps its capped
  limits while the settings' limits, the parameter store and its version are unchanged: the same
  bounded command as bound_acceleration_ned_m_s2 with the limits of the moment, for any input.
- PymavlinkLink.scan_inputs is its three properties.
"""

from __future__ import annotations

import math
import random
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.autopilot.link import AutopilotLink
from companion.autopilot.mavlink_link import PymavlinkLink
from companion.autopilot.parameters import ParameterStore
from companion.autopilot.session import MavlinkSession
from companion.autopilot.setpoints import AccelLimits, bound_acceleration_ned_m_s2
from companion.autopilot.settings import LinkSettings
from companion.autopilot.state import PoseHistory, pose_row, recent_poses
from companion.errors import LocalUsageError
from companion.recording.replay import _NullTransport
from companion.types import PoseSample


def _sample(t: float, rng: random.Random) -> PoseSample:
    v = [rng.uniform(-50.0, 50.0) for _ in range(9)]
    return PoseSample(t, np.array(v[0:3]), np.array(v[3:6]), v[6], v[7], v[8])


def _check_window(h: PoseHistory, since_s: float) -> None:
    w = h.recent(since_s)
    want = recent_poses(list(h._samples), since_s)
    assert len(w) == len(want) and all(x is y for x, y in zip(w, want, strict=True))
    rows = np.array([pose_row(s) for s in want]).reshape(len(want), 10)
    assert w.rows.tobytes() == rows.tobytes()


def test_windows_from_the_last_start_are_recent_poses() -> None:
    rng = random.Random(10)
    for _ in range(80):
        h = PoseHistory(rng.choice([2, 3, 8, 32]))
        t = 0.0
        since = -1.0
        for _ in range(rng.randrange(1, 300)):
            r = rng.random()
            # later (most), the same time (superseding), earlier (dropped), NaN
            t = t if r < 0.15 else t - 0.05 if r < 0.22 else math.nan if r < 0.23 else t + 0.01
            if t != t and rng.random() < 0.5:
                t = 1.0 + since if since == since else 1.0  # (and on again after a NaN)
            h.append(_sample(t, rng))
            if rng.random() < 0.5:
                q = rng.random()
                # mostly a little later than the last window's since (scans in order), now and
                # then the same, earlier, far later, before everything, NaN
                step = rng.uniform(0.0, 0.03)
                since = (
                    since + step
                    if q < 0.7
                    else since
                    if q < 0.75
                    else since - rng.uniform(0.0, 0.5)
                    if q < 0.85
                    else since + rng.uniform(0.0, 3.0)
                    if q < 0.93
                    else -math.inf
                    if q < 0.96
                    else math.nan
                )
                _check_window(h, since)
                if since != since or math.isinf(since):
                    since = t - 0.2 if t == t else 0.0


def test_a_window_at_each_step_of_a_steady_stream() -> None:
    # the usual case: one or two samples between scans, the window's start moving on by one
    rng = random.Random(3)
    h = PoseHistory(64)
    for i in range(400):
        h.append(_sample(0.01 * i, rng))
        if i % 2:
            _check_window(h, 0.01 * i - 0.25)


def _session() -> MavlinkSession:
    return MavlinkSession(LinkSettings(url="memory:x:0"), now_s=0.0)


def _expected(sess: MavlinkSession, a: object) -> list[float] | None:
    try:
        out: list[float] = bound_acceleration_ned_m_s2(a, sess.accel_limits()).tolist()  # type: ignore[arg-type]
        return out
    except LocalUsageError:
        return None


_INPUTS: list[object] = [
    (1.0, -2.0, 0.5),
    (30.0, -30.0, 30.0),
    (np.float64(9.0), 0.0, 0.0),  # not three Python floats: through accel_xyz
    (1, 2, 3),
    [7.0, 0.0, -7.0],
    np.array([0.5, 8.0, 0.0]),
    (math.nan, 0.0, 0.0),
    (0.0, math.inf, 0.0),
    (1.0, 2.0),
    (1.0, 2.0, 3.0, 4.0),
    "abc",
]


@pytest.mark.parametrize("a", _INPUTS, ids=repr)
def test_bounded_as_the_general_path(a: object) -> None:
    sess = _session()
    for cap in (None, 0.5, 9.0):
        if cap is not None:
            sess.parameters.set("SP_ACC_MAX", cap)
        try:
            want = _expected(sess, a)
        except Exception as exc:  # (not numbers at all: the same error out of both)
            with pytest.raises(type(exc)):
                sess.bound_command(a)  # type: ignore[arg-type]
            continue
        got = sess.bound_command(a)  # type: ignore[arg-type]
        assert (None if got is None else got.tolist()) == want


@settings(max_examples=200, deadline=None)
@given(st.tuples(*[st.floats(width=64)] * 3), st.floats(0.1, 20.0))
def test_three_floats_bounded_as_the_general_path(
    a: tuple[float, float, float], cap: float
) -> None:
    sess = _session()
    sess.parameters.set("SP_ACC_MAX", cap)
    got = sess.bound_command(a)
    want = _expected(sess, a)
    assert (None if got is None else got.tolist()) == want


def test_kept_limits_follow_the_parameters_the_store_and_the_settings() -> None:
    sess = _session()
    first = sess.accel_limits()
    assert sess.accel_limits() is first  # (kept)
    sess.parameters.set("SP_ACC_MAX", 1.0)
    b = sess.bound_command((5.0, 0.0, 0.0))
    assert b is not None and b.tolist() == [1.0, 0.0, 0.0]
    sess.parameters.set("SP_ACC_MAX", 2.0)
    b = sess.bound_command((5.0, 0.0, 0.0))
    assert b is not None and b.tolist() == [2.0, 0.0, 0.0]
    # a refused set changes nothing (and the kept limits stay)
    kept = sess.accel_limits()
    assert sess.parameters.set("SP_ACC_MAX", -1.0) is not None
    assert sess.accel_limits() is kept
    # another store: its own value counts, whatever its version
    other = ParameterStore()
    other.set("SP_ACC_MAX", 0.25)
    other.set("SP_ACC_MAX", 0.25)
    sess.parameters = other
    b = sess.bound_command((5.0, 0.0, 0.0))
    assert b is not None and b.tolist() == [0.25, 0.0, 0.0]
    # other settings: their limits count at once
    sess.parameters.set("SP_ACC_MAX", 20.0)
    sess.settings = replace(sess.settings, accel_limits=AccelLimits(3.0, 3.0, 3.0, 3.0))
    b = sess.bound_command((5.0, 0.0, 0.0))
    assert b is not None and b.tolist() == [3.0, 0.0, 0.0]


def test_parameter_version_counts_changes_only() -> None:
    p = ParameterStore()
    v0 = p.version
    value = p.get("SP_ACC_MAX")
    assert value is not None
    p.set("SP_ACC_MAX", value)  # the same value: no change
    assert p.version == v0
    p.set("SP_ACC_MAX", value / 2)
    assert p.version == v0 + 1
    p.set("NO_SUCH", 1.0)
    assert p.version == v0 + 1


def test_scan_inputs_are_the_properties() -> None:
    link = PymavlinkLink(
        LinkSettings(), transport=_NullTransport(), clock=lambda: 0.0, run_timer=False
    )
    st_, poses, phase = link.scan_inputs()
    assert st_ is link.state and poses is link.poses and phase is link.takeover_phase
    # the base class's (for any backend): the same three
    st2, poses2, phase2 = AutopilotLink.scan_inputs(link)
    assert (st2, poses2, phase2) == (st_, poses, phase) and poses2 is poses


# The review's adversarial cases (session 15): Adversarial review of the link's per-scan shortcuts
# (round 10): PoseHistory.recent's bisection from the last window's start, on generated streams
# with special stamps (-0.0, 0.0, +-inf, NaN, repeats, late ones) and windows starting exactly at
# stamps and next to them; and the session's kept command limits against the limits of the moment
# through any sequence of parameter sets (the same value, refused, NaN, another), stores swapped
# (and the old one changed meanwhile, then swapped back) and settings replaced.


_STAMP = st.one_of(
    st.sampled_from([0.0, -0.0, 1.0, math.inf, -math.inf, math.nan]),
    st.integers(0, 40).map(lambda i: i * 0.25),
    st.floats(-1.0, 12.0),
)


def _stream_sample(t: float, i: int) -> PoseSample:
    return PoseSample(t, np.full(3, float(i)), np.full(3, -float(i)), 0.1, 0.2, float(i))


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
            h.append(_stream_sample(t, i))
            stamps.append(t)
        else:  # a window from a stamp seen (exactly, or a float next to it) or the drawn one
            s = stamps[(i * 7919) % len(stamps)] if k != 2 else t
            if k == -1:
                s = math.nextafter(s, -math.inf)
            elif k == 1:
                s = math.nextafter(s, math.inf)
            _check_window(h, s)
    _check_window(h, stamps[-1])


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
