"""The pose history's rows (autopilot.state.PoseWindow) against the objects they stand for.

As a history fills (repeated stamps, NaN, late samples, wrapping many times) every window's
samples are recent_poses' and its rows are geometry.pose_rows' of those samples, bit for bit;
position_velocity_at and scan_to_points give the same bits from a window as from the plain
list of its samples (the list converted on the spot), on random histories, times and scans
(fixed and varying tilt, attitude changing or held, yaw across +-pi, times before, inside and
after the samples)."""

from __future__ import annotations

import copy
import math
from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from companion.autopilot.state import (
    POSE_ROW_WIDTH,
    PoseHistory,
    PoseWindow,
    pose_window,
    recent_poses,
)
from companion.errors import LocalUsageError
from companion.perception.geometry import pose_rows, position_velocity_at, window_rows
from companion.perception.mount import FixedTilt, ProfileTilt, ScannerMount
from companion.perception.points import ScanPoints, scan_to_points
from companion.perception.timing import BeamTimingModel
from companion.types import PoseSample
from drivers.encoder.profile import SweepProfile
from drivers.lms2xx.scan import Scan

F64 = NDArray[np.float64]


def _pose(t: float, k: int, yaw: float = 0.3) -> PoseSample:
    return PoseSample(
        t,
        np.array([float(k), 0.5 * k, -2.0]),
        np.array([1.0, -0.25 * k, 0.0]),
        0.01 * k,
        -0.02,
        yaw,
    )


def _bits(a: NDArray[np.generic] | None) -> bytes:
    assert a is not None
    return np.ascontiguousarray(a).tobytes()


@settings(max_examples=300, deadline=None)
@given(
    st.lists(
        st.one_of(st.just(0.0), st.just(math.nan), st.floats(0.0, 0.02), st.floats(-0.01, 0.0)),
        max_size=80,
    ),
    st.integers(2, 8),
    st.lists(st.floats(-0.5, 1.5), min_size=1, max_size=4),
)
def test_window_rows_are_the_rows_of_its_samples_as_the_history_fills(
    steps: list[float], capacity: int, since: list[float]
) -> None:
    history = PoseHistory(capacity=capacity)
    t = 0.0
    for k, dt in enumerate(steps):
        t = dt if math.isnan(dt) else (0.0 if math.isnan(t) else t) + dt
        history.append(_pose(t, k))
        held = history.samples()
        for since_s in [*since, *(p.time_s for p in held)]:
            w = history.recent(since_s)
            want = recent_poses(held, since_s)
            assert isinstance(w, PoseWindow)
            assert w == want and list(w) == want and len(w) == len(want)
            assert w.rows.shape == (len(want), POSE_ROW_WIDTH)
            if want:
                assert _bits(w.rows) == _bits(pose_rows(want, math.inf, -math.inf))
            assert window_rows(w) is w.rows


def test_window_is_its_own_copy_and_plain_sequences_have_no_rows() -> None:
    history = PoseHistory(capacity=4)
    history.append(_pose(1.0, 1))
    history.append(_pose(2.0, 2))
    w = history.recent(0.0)
    before = w.rows.copy()
    history.append(_pose(2.0, 7))  # the same stamp: supersedes the last sample
    assert _bits(w.rows) == _bits(before)  # the window handed out before is unchanged
    w2 = history.recent(0.0)
    assert w2[-1].position_ned_m[0] == 7.0 and w2.rows[-1, 1] == 7.0
    assert _bits(w.rows) == _bits(before)  # (and after the row was made again)
    assert window_rows(list(w2)) is None and window_rows(tuple(w2)) is None
    assert history.recent(0.0) != [w2[0]] and w2 == list(w2)
    changes: list[Callable[[], object]] = [
        lambda: w2.append(w2[0]),
        lambda: w2.__setitem__(0, w2[0]),
        lambda: w2.pop(),
        lambda: w2.sort(),
        lambda: w2.extend([]),
    ]
    for change in changes:
        with pytest.raises(TypeError, match="read-only"):
            change()
    assert len(w2) == 2 and copy.copy(w2) == list(w2) and type(copy.deepcopy(w2)) is list
    empty = PoseHistory().recent(0.0)
    assert empty == [] and len(empty) == 0 and empty.rows.shape == (0, POSE_ROW_WIDTH)
    # a window with rows that do not fit its samples is not trusted (converted instead)
    bad = pose_window([_pose(1.0, 1), _pose(2.0, 2)])
    bad.rows = bad.rows[:1]
    assert window_rows(bad) is None


def _history(seed: int, n: int, attitude: str, repeat: bool) -> list[PoseSample]:
    rng = np.random.default_rng(seed)
    times = np.cumsum(rng.uniform(0.005, 0.04, n)) + 10.0
    if repeat and n > 3:
        times[2] = times[1]
    out = []
    for i, t in enumerate(times.tolist()):
        if attitude == "held":
            rpy = (0.02, -0.01, 3.1)
        elif attitude == "wrap":  # yaw across +-pi
            rpy = (0.0, 0.0, math.pi - 0.05 + 0.04 * i)
            rpy = (0.0, 0.0, math.remainder(rpy[2], 2 * math.pi))
        else:
            rpy = tuple(rng.normal(0.0, 0.2, 3).tolist())
        out.append(PoseSample(t, rng.normal(0.0, 30.0, 3), rng.normal(0.0, 5.0, 3), *rpy))
    return out


@settings(max_examples=300, deadline=None)
@given(
    seed=st.integers(0, 2**31),
    n=st.integers(0, 30),
    repeat=st.booleans(),
    where=st.floats(-0.5, 1.5),
    nan=st.booleans(),
)
def test_position_velocity_at_from_a_window_is_the_list_result(
    seed: int, n: int, repeat: bool, where: float, nan: bool
) -> None:
    samples = _history(seed, n, "varying", repeat)
    t0 = samples[0].time_s if samples else 0.0
    t1 = samples[-1].time_s if samples else 1.0
    time_s = math.nan if nan else t0 + where * (t1 - t0 + 0.1)
    a = position_velocity_at(samples, time_s, 0.05)
    b = position_velocity_at(pose_window(samples), time_s, 0.05)
    assert a[2] == b[2]
    assert _bits(a[0]) == _bits(b[0]) and _bits(a[1]) == _bits(b[1])


def _scan(seed: int, received_s: float) -> Scan:
    rng = np.random.default_rng(seed)
    angles = np.radians(np.arange(361) * 0.5)
    ranges = rng.uniform(0.5, 30.0, 361)
    codes = np.zeros(361, dtype=np.uint8)
    drop = rng.random(361) < 0.2
    ranges[drop] = np.nan
    codes[drop] = rng.choice([0, 1, 7], int(drop.sum())).astype(np.uint8)
    return Scan(ranges, codes, angles, "cm", 0, received_s)


def _same(a: ScanPoints, b: ScanPoints) -> bool:
    return (
        _bits(a.columns) == _bits(b.columns)
        and _bits(a.beam_index) == _bits(b.beam_index)
        and _bits(a.R_ned_from_scanner_mid) == _bits(b.R_ned_from_scanner_mid)
        and _bits(a.origin_mid_ned_m) == _bits(b.origin_mid_ned_m)
        and (a.n_untimed, a.n_blind, a.scan_mid_s) == (b.n_untimed, b.n_blind, b.scan_mid_s)
    )


@settings(max_examples=200, deadline=None)
@given(
    seed=st.integers(0, 2**31),
    n=st.integers(0, 30),
    attitude=st.sampled_from(["held", "wrap", "varying"]),
    repeat=st.booleans(),
    where=st.floats(-0.3, 1.3),
    nod=st.booleans(),
)
def test_scan_to_points_from_a_window_is_the_list_result(
    seed: int, n: int, attitude: str, repeat: bool, where: float, nod: bool
) -> None:
    samples = _history(seed, n, attitude, repeat)
    t0 = samples[0].time_s if samples else 10.0
    t1 = samples[-1].time_s if samples else 11.0
    scan = _scan(seed, t0 + where * (t1 - t0 + 0.05))
    tilt = ProfileTilt(SweepProfile(10.0, 1.0)) if nod else FixedTilt(3.0)
    mount = ScannerMount(position_body_m=(0.2, 0.0, 0.1), orientation_rpy_deg=(0, -5, 2), tilt=tilt)
    timing = BeamTimingModel()
    a = scan_to_points(scan, mount, samples, timing, 0.05)
    b = scan_to_points(scan, mount, pose_window(samples), timing, 0.05)
    assert _same(a, b)


def test_read_only_or_other_dtype_arrays_and_empty_scans_give_the_same_points() -> None:
    """The one-call path takes the scan's own arrays; read-only ones (a decoded buffer) or
    another dtype go the general way (converted), with the same result."""
    samples = _history(3, 20, "varying", False)
    window = pose_window(samples)
    scan = _scan(4, samples[10].time_s)
    mount = ScannerMount(tilt=FixedTilt(2.0))
    timing = BeamTimingModel()
    want = scan_to_points(scan, mount, window, timing)
    ranges_ro = scan.ranges_m.copy()
    ranges_ro.flags.writeable = False
    codes_ro = scan.codes.copy()
    codes_ro.flags.writeable = False
    for ranges, codes in [(ranges_ro, scan.codes), (scan.ranges_m, codes_ro)]:
        other = Scan(ranges, codes, scan.angles_rad, "cm", 0, scan.received_s)
        assert _same(scan_to_points(other, mount, window, timing), want)
    f32 = Scan(scan.ranges_m.astype(np.float32), scan.codes, scan.angles_rad, "cm", 0,
               scan.received_s)  # fmt: skip
    assert _same(scan_to_points(f32, mount, window, timing),
                 scan_to_points(f32, mount, samples, timing))  # fmt: skip
    empty = Scan(np.zeros(0), np.zeros(0, dtype=np.uint8), np.zeros(0), "cm", 0, 10.2)
    a = scan_to_points(empty, mount, window, timing)
    b = scan_to_points(empty, mount, samples, timing)
    assert a.empty and b.empty and _same(a, b) and a.scan_mid_s == 10.2


@pytest.mark.parametrize(
    ("n_angles", "n_ranges", "n_codes"), [(181, 2000, 181), (181, 181, 100000), (181, 180, 181)]
)
def test_a_scan_whose_arrays_disagree_is_refused_on_the_one_call_path_too(
    n_angles: int, n_ranges: int, n_codes: int
) -> None:
    window = pose_window(_history(5, 10, "held", False))
    scan = Scan(np.full(n_ranges, 5.0), np.zeros(n_codes, dtype=np.uint8),
                np.linspace(0.0, np.pi, n_angles), "cm", 0, window[5].time_s)  # fmt: skip
    with pytest.raises(LocalUsageError, match="one value per beam"):
        scan_to_points(scan, ScannerMount(), window, BeamTimingModel())


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.sampled_from([0.0, 0.0, 0.01, 0.02]), min_size=1, max_size=60),
    st.integers(2, 6),
    st.lists(st.booleans(), min_size=60, max_size=60),
)
def test_windows_held_keep_their_rows_as_the_history_moves_on(
    steps: list[float], capacity: int, keep: list[bool]
) -> None:
    """Windows (and views of their rows) kept while samples arrive, same-time ones superseding
    the last, the history wrapping and cutting: each keeps the rows it was handed, and every
    new window's rows are its samples'."""
    history = PoseHistory(capacity=capacity)
    held: list[tuple[PoseWindow, bytes, F64, bytes]] = []
    t = 0.0
    for k, dt in enumerate(steps):
        t += dt
        history.append(_pose(t, k))
        w = history.recent(t - 0.015)
        assert _bits(w.rows) == _bits(pose_rows(list(w), math.inf, -math.inf))
        if keep[k]:
            part = w.rows[1:]
            held.append((w, _bits(w.rows), part, _bits(part)))
        for w_old, bits, part_old, part_bits in held:
            assert _bits(w_old.rows) == bits and _bits(part_old) == part_bits
