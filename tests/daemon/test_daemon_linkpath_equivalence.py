"""The per-scan bookkeeping's fast paths give the general paths' answers on every input.

Each fast path (the health supervisor's steady state, the pose window taken from the history's
deque, three Python floats on the setpoint path, the link's flush skipped when nothing waits) is
compared with a plain statement of the same logic written here, on random inputs including the
edges (None and NaN times, unsorted and same-time samples, non-float and non-finite commands).
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.autopilot.codec import MavlinkCodec, SigningSetup
from companion.autopilot.setpoints import (
    AccelLimits,
    accel_xyz,
    bound_acceleration_ned_m_s2,
    bound_acceleration_xyz,
)
from companion.autopilot.state import PoseHistory, recent_poses
from companion.daemon.health import HealthEvent, HealthLimits, HealthSupervisor, _label
from companion.errors import LocalUsageError
from companion.types import PoseSample

# -- the health supervisor ---------------------------------------------------------------------


class _PlainSupervisor:
    """The supervisor's update as it reads without a steady-state shortcut."""

    def __init__(self, limits: HealthLimits, scanners: tuple[str, ...], encoder: bool) -> None:
        self.inputs = {f"scan:{n}": limits.scan_s for n in scanners}
        self.inputs["attitude"] = limits.attitude_s
        self.inputs["heartbeat"] = limits.heartbeat_s
        if encoder:
            self.inputs["encoder"] = limits.encoder_s
        self.start_s: float | None = None
        self.never: set[str] = set()
        self.lost: set[str] = set(self.inputs)
        self.ever: set[str] = set()

    def update(
        self,
        now_s: float,
        scans_s: dict[str, float | None],
        attitude_s: float | None,
        heartbeat_s: float | None,
        encoder_s: float | None,
    ) -> list[HealthEvent]:
        seen: dict[str, float | None] = {f"scan:{k}": v for k, v in scans_s.items()}
        seen.update(attitude=attitude_s, heartbeat=heartbeat_s, encoder=encoder_s)
        if self.start_s is None:
            self.start_s = now_s
        grace_over = now_s - self.start_s >= 5.0
        events = []
        for name, limit in self.inputs.items():
            t = seen.get(name)
            age = None if t is None else now_s - t
            fresh = age is not None and age <= limit
            if fresh and name in self.lost:
                self.lost.discard(name)
                if name in self.ever or name in self.never:
                    events.append(HealthEvent(now_s, name, False, f"SP: {_label(name)}: recovered"))
                self.ever.add(name)
            elif not fresh and grace_over and name not in self.ever and name not in self.never:
                self.never.add(name)
                text = f"SP: {_label(name)} (none since start)"[:50]
                events.append(HealthEvent(now_s, name, True, text))
            elif not fresh and name not in self.lost:
                self.lost.add(name)
                since = "never" if age is None else f"{age:.1f}s"
                events.append(HealthEvent(now_s, name, True, f"SP: {_label(name)} ({since})"))
        return events

    @property
    def problems(self) -> tuple[str, ...]:
        return tuple(_label(n) for n in sorted(self.lost))


# ages around the limits (0.1 encoder .. 2.0 heartbeat), never seen, and NaN
_age = st.one_of(
    st.none(),
    st.just(math.nan),
    st.sampled_from([0.0, 0.1, 0.25, 0.3, 2.0]),
    st.floats(-0.5, 3.0),
    st.sampled_from([0.1, 0.25, 0.3, 2.0]).map(lambda a: a + 1e-12),  # just over a limit
)
_random_step = st.tuples(
    st.floats(0.0, 0.3),  # time step
    st.dictionaries(st.sampled_from(["front", "down", "other"]), _age, max_size=3),
    _age,
    _age,
    _age,
)


@st.composite
def _perturbed_step(draw: st.DrawFn) -> tuple[float, dict[str, float | None], float | None,
                                              float | None, float | None]:  # fmt: skip
    """Everything just seen but at most one input (the steady state and its edges)."""
    dt = draw(st.floats(0.0, 0.3))
    ages: dict[str, float | None] = dict.fromkeys(["front", "down", "attitude", "heartbeat",
                                                   "encoder"], 0.0)  # fmt: skip
    which = draw(st.sampled_from([None, "front", "down", "attitude", "heartbeat", "encoder"]))
    if which is not None:
        ages[which] = draw(_age)
    scans = {k: ages[k] for k in ("front", "down")}
    return dt, scans, ages["attitude"], ages["heartbeat"], ages["encoder"]


_step = st.one_of(_perturbed_step(), _random_step)


@settings(max_examples=300, deadline=None)
@given(
    st.lists(st.sampled_from(["front", "down"]), min_size=0, max_size=2, unique=True),
    st.booleans(),
    st.lists(_step, min_size=1, max_size=60),
)
def test_health_steady_state_shortcut_matches_the_plain_update(
    scanners: list[str], encoder: bool, steps: list[tuple[float, dict[str, float | None],
                                                          float | None, float | None, float | None]]
) -> None:  # fmt: skip
    limits = HealthLimits()
    fast = HealthSupervisor(limits, scanners=tuple(scanners), encoder=encoder)
    plain = _PlainSupervisor(limits, tuple(scanners), encoder)
    now_s = 100.0
    for dt, scan_ages, att_age, hb_age, enc_age in steps:
        now_s += dt

        def seen(age: float | None, now_s: float = now_s) -> float | None:
            return None if age is None else now_s - age

        scans = {k: seen(v) for k, v in scan_ages.items()}
        args = (seen(att_age), seen(hb_age), seen(enc_age))
        got = fast.update(now_s, scans_s=scans, attitude_s=args[0], heartbeat_s=args[1],
                          encoder_s=args[2])  # fmt: skip
        assert got == plain.update(now_s, scans, *args)
        assert fast.ok == (not plain.lost)
        assert fast.problems == plain.problems


def test_health_steady_state_still_sees_one_stale_input() -> None:
    """All fresh, then only the encoder goes quiet: the shortcut must not hide it."""
    sup = HealthSupervisor(HealthLimits(), scanners=("front",), encoder=True)
    fresh = {"scans_s": {"front": 10.0}, "attitude_s": 10.0, "heartbeat_s": 10.0}
    sup.update(10.0, encoder_s=10.0, **fresh)  # type: ignore[arg-type]
    assert sup.ok and sup.problems == ()
    assert sup.update(10.05, encoder_s=10.0, **fresh) == []  # type: ignore[arg-type]
    events = sup.update(10.2, encoder_s=10.0, **fresh)  # type: ignore[arg-type]
    assert [(e.input, e.lost) for e in events] == [("encoder", True)]
    assert not sup.ok and sup.problems == ("encoder silent",)


# -- the pose window ---------------------------------------------------------------------------


def _plain_recent(samples: list[PoseSample], since_s: float) -> list[PoseSample]:
    i = bisect.bisect_left(samples, since_s, key=lambda s: s.time_s)
    out: list[PoseSample] = []
    for s in samples[max(0, i - 1) :]:
        if out and s.time_s <= out[-1].time_s:
            out[-1] = s
        else:
            out.append(s)
    return out


def _pose(t: float, k: int) -> PoseSample:
    z = np.zeros(3)
    return PoseSample(t, np.array([float(k), 0.0, 0.0]), z, 0.0, 0.0, 0.0)


_times = st.lists(
    st.one_of(st.sampled_from([0.0, 0.01, 0.02, 0.5, math.nan]), st.floats(-1.0, 2.0)),
    max_size=40,
)


@settings(max_examples=300, deadline=None)
@given(_times, st.floats(-1.5, 2.5), st.booleans())
def test_pose_window_matches_the_plain_one(
    times: list[float], since_s: float, ordered: bool
) -> None:
    if ordered:
        times = sorted(t for t in times if not math.isnan(t))
    samples = [_pose(t, k) for k, t in enumerate(times)]
    want = _plain_recent(samples, since_s)
    assert recent_poses(samples, since_s) == want
    assert recent_poses(deque(samples), since_s) == want


@settings(max_examples=300, deadline=None)
@given(
    st.lists(
        st.one_of(st.just(0.0), st.just(math.nan), st.floats(0.0, 0.02), st.floats(-0.01, 0.0)),
        max_size=80,
    ),
    st.integers(2, 8),
    st.lists(st.floats(-0.5, 1.5), min_size=1, max_size=4),
)
def test_history_window_matches_the_plain_one_as_it_fills(
    steps: list[float], capacity: int, since: list[float]
) -> None:
    """Samples a step apart (repeats, NaN, a few out of order), a history that wraps many
    times over: after every append its window is the plain window of what it holds."""
    history = PoseHistory(capacity=capacity)
    t = 0.0
    for k, dt in enumerate(steps):
        t = dt if math.isnan(dt) else (0.0 if math.isnan(t) else t) + dt
        history.append(_pose(t, k))
        held = history.samples()
        assert len(held) <= capacity
        for since_s in since:
            assert history.recent(since_s) == _plain_recent(held, since_s)
        for p in held:  # at each held sample's own time too (ties with bisection)
            assert history.recent(p.time_s) == _plain_recent(held, p.time_s)


# -- the setpoint path -------------------------------------------------------------------------


def _plain_bound(accel: object, lim: AccelLimits) -> tuple[float, float, float]:
    a = np.asarray(accel, dtype=np.float64)
    if a.shape != (3,):
        raise LocalUsageError("shape")
    x, y, z = a.tolist()
    if not all(math.isfinite(v) for v in (x, y, z)):
        raise LocalUsageError("non-finite")
    x = min(max(x, -lim.north_max_m_s2), lim.north_max_m_s2)
    y = min(max(y, -lim.east_max_m_s2), lim.east_max_m_s2)
    z = min(max(z, -lim.down_max_m_s2), lim.down_max_m_s2)
    norm = math.sqrt(x * x + y * y + z * z)
    if norm > lim.norm_max_m_s2:
        s = lim.norm_max_m_s2 / norm
        x, y, z = x * s, y * s, z * s
    return (x, y, z)


class _MyFloat(float):
    pass


_component = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-10, 10),
    st.booleans(),
    st.floats(-20, 20).map(np.float32),
    st.floats(-20, 20).map(_MyFloat),
)


def _same(a: tuple[float, ...], b: tuple[float, ...]) -> bool:
    return all(type(x) is float and x == y and math.copysign(1, x) == math.copysign(1, y)
               for x, y in zip(a, b, strict=True))  # fmt: skip


@settings(max_examples=500, deadline=None)
@given(
    st.one_of(
        st.tuples(_component, _component, _component),
        st.lists(_component, min_size=0, max_size=4),
        st.lists(_component, min_size=0, max_size=4).map(tuple),
    ),
    st.sampled_from([AccelLimits(), AccelLimits(2.0, 3.0, 1.0, 2.5)]),
)
def test_setpoint_bound_matches_the_numpy_statement(accel: object, lim: AccelLimits) -> None:
    try:
        want = _plain_bound(accel, lim)
    except LocalUsageError:
        with pytest.raises(LocalUsageError):
            bound_acceleration_xyz(*accel_xyz(accel), lim)  # type: ignore[arg-type]
        with pytest.raises(LocalUsageError):
            bound_acceleration_ned_m_s2(accel, lim)  # type: ignore[arg-type]
        return
    got = bound_acceleration_xyz(*accel_xyz(accel), lim)  # type: ignore[arg-type]
    assert _same(got, want)
    arr = bound_acceleration_ned_m_s2(accel, lim)  # type: ignore[arg-type]
    assert arr.dtype == np.float64 and arr.shape == (3,) and _same(tuple(arr.tolist()), want)


def test_python_float_tuples_pass_as_they_are() -> None:
    a = (1.5, -0.0, 2.0)
    assert _same(accel_xyz(a), a)
    assert accel_xyz([1.5, -0.0, 2.0]) == a and accel_xyz(np.array(a)) == a
    with pytest.raises(LocalUsageError):
        accel_xyz((1.0, 2.0))
    with pytest.raises(LocalUsageError):
        bound_acceleration_xyz(math.nan, 0.0, 0.0, AccelLimits())


# -- the datagram filter on a signing link -------------------------------------------------------


@pytest.mark.parametrize("require_signed", [False, True])
def test_signing_codec_leaves_unsigned_telemetry_to_pymavlink(require_signed: bool) -> None:
    """With a signing key the fast decoder stands aside (pymavlink judges the signature): an
    unsigned ATTITUDE is accepted only when unsigned input is allowed, as pymavlink says."""
    sender: Any = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    data = b"".join(
        (
            sender.attitude_encode(10, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0).pack(sender),
            sender.heartbeat_encode(2, 12, 0, 0, 4).pack(sender),
        )
    )
    signing = SigningSetup(bytes(range(32)), 1.7e9, require_signed=require_signed)
    keep = frozenset((mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_HEARTBEAT))
    filtered = MavlinkCodec(245, 191, signing, keep_ids=keep).feed_datagram(data)
    plain = MavlinkCodec(245, 191, signing).feed(data)
    assert [bytes(m.get_msgbuf()) for m in filtered] == [bytes(m.get_msgbuf()) for m in plain]
    assert [m.get_type() for m in filtered] == ([] if require_signed else ["ATTITUDE", "HEARTBEAT"])
    # without a key the fast decoder takes the ATTITUDE: the same message pymavlink makes
    fast = MavlinkCodec(245, 191, keep_ids=keep).feed_datagram(data)
    assert [bytes(m.get_msgbuf()) for m in fast] == [
        bytes(m.get_msgbuf()) for m in MavlinkCodec(245, 191).feed(data)
    ]
    assert [m.get_type() for m in fast] == ["ATTITUDE", "HEARTBEAT"]
