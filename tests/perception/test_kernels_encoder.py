"""The encoder history's compiled interpolation equals the numpy form it replaced, and the
doubled ring gives the same samples oldest first as gathering the ring did."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from drivers.encoder.frame import TiltSample
from drivers.encoder.history import TiltHistory, TiltHistoryConfig

F64 = NDArray[np.float64]


def _numpy_reference(
    t: F64, v: F64, q: F64, cfg: TiltHistoryConfig
) -> tuple[F64, NDArray[np.bool_]]:
    hi = np.clip(np.searchsorted(t, q, side="right"), 1, t.shape[0] - 1)
    lo = hi - 1
    dt = t[hi] - t[lo]
    dv = v[hi] - v[lo]
    with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
        w = np.where(dt > 0, (q - t[lo]) / np.where(dt > 0, dt, 1.0), 0.0)
        tilt = v[lo] + w * dv
        # outside the pair, a slope beyond the rate limit holds the nearer sample, and a weight
        # that overflowed extrapolates from it at the pair's own slope
        rate = np.radians(cfg.max_rate_deg_s)
        within = np.abs(dv) <= rate * dt
        outside = (q < t[lo]) | (q > t[hi])
        edge = np.where(q < t[lo], lo, hi)
        slope = np.where(within, dv / np.where(within & (dt > 0), dt, 1.0), 0.0)
        special = outside & ~(within & (np.abs(w) < np.inf))
        tilt = np.where(special, v[edge] + slope * (q - t[edge]), tilt)
    ok = (q >= t[0]) & (q <= t[-1] + cfg.max_extrapolation_s) & (dt <= cfg.max_gap_s)
    ok &= ~np.isnan(tilt)
    return tilt, ok


def _ring_reference(times: list[float], tilts: list[float], capacity: int) -> tuple[F64, F64]:
    keep = min(len(times), capacity)
    return np.array(times[-keep:]), np.array(tilts[-keep:])


def test_the_kernel_matches_numpy_on_wrapped_rings_with_gaps_and_repeats() -> None:
    rng = np.random.default_rng(7)
    for trial in range(60):
        # no jumps: their hold is applied after the interpolation and is not compared here
        cfg = TiltHistoryConfig(capacity=int(rng.integers(4, 64)), jump_tolerance_deg=1e6)
        h = TiltHistory(cfg)
        times: list[float] = []
        tilts: list[float] = []
        t = 0.0
        for _ in range(int(rng.integers(0, 200))):
            # steps of 0 (a repeated stamp), ordinary, and gaps beyond max_gap_s
            t += float(rng.choice([0.0, 0.0025, 0.004, 0.08]))
            tilt = float(rng.normal(0.0, 0.05))
            h.add(TiltSample(t, tilt))
            times.append(t)
            tilts.append(tilt)
        ring_t, ring_v = _ring_reference(times, tilts, cfg.capacity)
        got_t, got_v = h._ordered()
        assert np.array_equal(got_t, ring_t) and np.array_equal(got_v, ring_v), trial
        q = np.concatenate([rng.uniform(-0.1, t + 0.1, 40), ring_t[:3], [t + 0.02, t + 0.0201]])
        tilt_k, ok_k = h.tilt_rad_at(q)
        if ring_t.shape[0] < 2:
            assert not ok_k.any()
            continue
        tilt_n, ok_n = _numpy_reference(ring_t, ring_v, q, cfg)
        assert np.array_equal(ok_k, ok_n), trial
        assert np.array_equal(tilt_k, tilt_n), trial  # the same operations in the same order


def test_samples_a_subnormal_apart_or_too_steep_extrapolate_finitely() -> None:
    # found by hypothesis: (x - t0) / 1e-308 overflowed to inf, and inf * 0 gave a NaN tilt
    cfg = TiltHistoryConfig()
    h = TiltHistory(cfg)
    h.add(TiltSample(0.0, 0.0))
    h.add(TiltSample(1.1125369292536007e-308, 0.0))
    tilt, _ = h.tilt_rad_at(np.linspace(-2.0, 1.0, 25))
    assert np.isfinite(tilt).all() and not tilt.any()
    # a step within the jump tolerance but 1 µs long: its slope (~8700 rad/s) is not the
    # mount's, it is jitter: outside the pair the nearer sample is held
    g = TiltHistory(cfg)
    g.add(TiltSample(0.0, 0.0))
    assert g.add(TiltSample(1e-6, np.radians(0.5)))  # no jump
    tilt, ok = g.tilt_rad_at(np.array([1e-6 + 0.01, -0.01]))
    assert ok.tolist() == [True, False]
    assert tilt.tolist() == [np.radians(0.5), 0.0]


def test_a_nan_query_time_is_never_trusted() -> None:
    h = TiltHistory()
    for i in range(10):
        h.add(TiltSample(i * 0.005, 0.01 * i))
    tilt, ok = h.tilt_rad_at(np.array([np.nan, 0.012]))
    assert ok.tolist() == [False, True] and np.isnan(tilt[0])


def test_the_answers_have_the_querys_shape() -> None:
    h = TiltHistory()
    assert [a.shape for a in h.tilt_rad_at(np.zeros((2, 3)))] == [(2, 3), (2, 3)]  # no samples
    for i in range(10):
        h.add(TiltSample(i * 0.005, 0.01 * i))
    tilt, ok = h.tilt_rad_at(np.array([[0.001, 0.012], [0.02, 0.5]]))
    assert tilt.shape == ok.shape == (2, 2)
    assert ok.tolist() == [[True, True], [True, False]]
    scalar_tilt, scalar_ok = h.tilt_rad_at(np.array(0.012))
    assert scalar_tilt.shape == scalar_ok.shape == () and bool(scalar_ok)
    assert float(scalar_tilt) == float(tilt[0, 1])
