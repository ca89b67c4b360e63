"""Per-scan glue against the plain maths: position_velocity_at (its components written out)
equals the plain numpy expression of its interpolation bit for bit, on random histories and
times (before, between, after the samples; repeats; one sample; none; NaN); scan_to_points'
caches by value (angle grid, fixed directions) never serve a grid of other angles or another
timing model: an angles array changed in place, two scanners alternating, a new timing
model, each give the points of a lookup from scratch."""

from __future__ import annotations

import bisect
import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from companion.perception import points as points_mod
from companion.perception.geometry import position_velocity_at
from companion.perception.mount import FixedTilt, ScannerMount
from companion.perception.points import ScanPoints, scan_to_points
from companion.perception.timing import BeamTimingModel
from companion.types import PoseSample
from drivers.lms2xx.scan import Scan

F64 = NDArray[np.float64]


def _plain_position_velocity(
    samples: list[PoseSample], time_s: float, max_ext: float
) -> tuple[F64, F64, bool]:
    """The interpolation on 3-vectors: the sample pair around the time (clipped to the ends),
    the weight clipped to 0 .. 1 (0 for a zero-length pair), the position extrapolated with
    the newest velocity after the newest sample."""
    n = len(samples)
    if n == 0:
        return np.zeros(3), np.zeros(3), False
    times = [s.time_s for s in samples]
    hi = min(max(bisect.bisect_right(times, time_s), 1), n - 1) if n > 1 else 0
    lo = max(hi - 1, 0)
    a, b = samples[lo], samples[hi]
    dt = b.time_s - a.time_s
    w = min(max((time_s - a.time_s) / dt, 0.0), 1.0) if dt > 0 else 0.0
    p = np.asarray(a.position_ned_m) + w * (
        np.asarray(b.position_ned_m) - np.asarray(a.position_ned_m)
    )
    v = np.asarray(a.velocity_ned_m_s) + w * (
        np.asarray(b.velocity_ned_m_s) - np.asarray(a.velocity_ned_m_s)
    )
    beyond = max(time_s - samples[-1].time_s, 0.0)
    if beyond > 0:
        p = p + beyond * np.asarray(samples[-1].velocity_ned_m_s)
    ok = time_s >= samples[0].time_s - 1e-9 and beyond <= max_ext
    return p, v, ok


def _samples(seed: int, n: int, repeat: bool) -> list[PoseSample]:
    rng = np.random.default_rng(seed)
    times = np.cumsum(rng.uniform(0.005, 0.04, n)) + 10.0
    if repeat and n > 2:
        times[1] = times[0]  # a zero-length pair
    return [
        PoseSample(float(t), rng.normal(0.0, 30.0, 3), rng.normal(0.0, 5.0, 3), 0.1, -0.05, 1.0)
        for t in times
    ]


@settings(max_examples=300, deadline=None)
@given(
    seed=st.integers(0, 2**31),
    n=st.integers(0, 8),
    repeat=st.booleans(),
    where=st.floats(-0.5, 1.5),
    nan=st.booleans(),
)
def test_position_velocity_at_is_the_plain_interpolation(
    seed: int, n: int, repeat: bool, where: float, nan: bool
) -> None:
    samples = _samples(seed, n, repeat)
    t0 = samples[0].time_s if samples else 0.0
    t1 = samples[-1].time_s if samples else 1.0
    time_s = math.nan if nan else t0 + where * (t1 - t0 + 0.1)
    p, v, ok = position_velocity_at(samples, time_s, 0.05)
    p_ref, v_ref, ok_ref = _plain_position_velocity(samples, time_s, 0.05)
    assert ok == ok_ref
    assert p.shape == v.shape == (3,) and p.dtype == v.dtype == np.float64
    # bit for bit (NaN where the reference has NaN)
    assert np.array_equal(p, p_ref, equal_nan=True)
    assert np.array_equal(v, v_ref, equal_nan=True)


def _scan(angles: F64, seed: int, received_s: float) -> Scan:
    rng = np.random.default_rng(seed)
    n = angles.shape[0]
    ranges: F64 = np.asarray(rng.uniform(1.0, 20.0, n), dtype=np.float64)
    codes = np.zeros(n, dtype=np.uint8)
    return Scan(ranges, codes, angles, "mm", 0, received_s)


def _poses(t0: float) -> list[PoseSample]:
    return [
        PoseSample(t0 + 0.02 * i, np.array([1.0 * i, 2.0, -3.0]), np.array([50.0, 0, 0]),
                   0.05, 0.02, 0.3)
        for i in range(-10, 6)
    ]  # fmt: skip


def _same_points(a: ScanPoints, b: ScanPoints) -> bool:
    assert a.columns is not None and b.columns is not None
    return bool(
        np.array_equal(a.columns, b.columns)
        and np.array_equal(a.R_ned_from_scanner_mid, b.R_ned_from_scanner_mid)
        and (a.angle_step_rad, a.angle_min_rad, a.angle_max_rad, a.scan_mid_s)
        == (b.angle_step_rad, b.angle_min_rad, b.angle_max_rad, b.scan_mid_s)
    )


def _fresh(scan: Scan, mount: ScannerMount, timing: BeamTimingModel) -> ScanPoints:
    """scan_to_points with every grid cache emptied first: the lookup from scratch."""
    points_mod._GRIDS.clear()
    points_mod._FIXED.clear()
    return scan_to_points(scan, mount, _poses(scan.received_s), timing)


def test_an_angles_array_changed_in_place_gets_its_own_grid() -> None:
    mount = ScannerMount(tilt=FixedTilt(3.0))
    timing = BeamTimingModel()
    angles = np.deg2rad(np.arange(181, dtype=np.float64))
    scan = _scan(angles, 1, 5.0)
    first = scan_to_points(scan, mount, _poses(5.0), timing)
    assert _same_points(first, _fresh(scan, mount, timing))
    angles[:] = np.deg2rad(40.0 + 0.5 * np.arange(181))  # the same array, other angles
    changed = scan_to_points(scan, mount, _poses(5.0), timing)
    assert changed.columns is not None and first.columns is not None
    assert not np.array_equal(changed.columns, first.columns)
    assert changed.angle_min_rad == float(angles.min())
    assert _same_points(changed, _fresh(scan, mount, timing))


def test_alternating_grids_and_timing_models_each_get_their_own() -> None:
    mount = ScannerMount(tilt=FixedTilt(0.0))
    wide = np.deg2rad(np.arange(361) * 0.5)
    narrow = np.deg2rad(40.0 + np.arange(201) * 0.5)
    slow = BeamTimingModel(baud=9600)
    fast = BeamTimingModel(baud=500_000)
    cases = [(wide, fast), (narrow, fast), (wide, slow), (wide, fast), (narrow, slow)]
    for n, (angles, timing) in enumerate(cases * 2):
        scan = _scan(angles, n, 7.0 + 0.03 * n)
        warm = scan_to_points(scan, mount, _poses(scan.received_s), timing)
        assert _same_points(warm, _fresh(scan, mount, timing)), (n, timing)
        # and the next one looks up after this fresh state too
        again = scan_to_points(scan, mount, _poses(scan.received_s), timing)
        assert _same_points(again, warm)
