"""Review (round 11) of the encoder's rate-limited extrapolation (7cd29b6) on odd sample streams:
repeated stamps, huge jumps, NaN tilt, and queries far outside the samples."""

from __future__ import annotations

import math

import numpy as np

from drivers.encoder.frame import TiltSample
from drivers.encoder.history import TiltHistory, TiltHistoryConfig


def _history(
    samples: list[tuple[float, float]], cfg: TiltHistoryConfig | None = None
) -> TiltHistory:
    h = TiltHistory(cfg)
    for t, v in samples:
        h.add(TiltSample(t, v))
    return h


def test_every_finite_query_is_finite_on_odd_streams() -> None:
    rng = np.random.default_rng(1111)
    cfg = TiltHistoryConfig(capacity=16)
    for trial in range(300):
        n = int(rng.integers(2, 40))
        t = np.cumsum(rng.choice([0.0, 1e-300, 1e-9, 0.005, 0.01, 1.0, 1e6], n))
        v = rng.normal(0.0, 0.5, n)
        v[rng.random(n) < 0.2] += rng.choice([-100.0, 100.0, 1e6])  # huge jumps
        h = _history(list(zip(t.tolist(), v.tolist(), strict=True)), cfg)
        q = np.concatenate((t, t + 1e-3, t - 1e-3, [t[0] - 1e3, t[-1] + 1e3]))
        tilt, ok = h.tilt_rad_at(q)
        assert np.isfinite(tilt).all(), trial
        # trusted answers lie between the samples' extremes widened by the rate limit
        rate = math.radians(cfg.max_rate_deg_s)
        lo = v.min() - rate * cfg.max_extrapolation_s
        hi = v.max() + rate * cfg.max_extrapolation_s
        assert ((tilt[ok] >= lo - 1e-9) & (tilt[ok] <= hi + 1e-9)).all(), trial


def test_inside_the_span_nothing_changed() -> None:
    """Between two samples (and at them) the tilt is the plain linear interpolation."""
    rng = np.random.default_rng(1112)
    t = np.cumsum(rng.uniform(0.001, 0.01, 50))
    v = np.cumsum(rng.normal(0.0, 0.002, 50))
    h = _history(list(zip(t.tolist(), v.tolist(), strict=True)))
    q = np.sort(rng.uniform(t[0], t[-1], 500))
    tilt, _ = h.tilt_rad_at(q)
    np.testing.assert_allclose(tilt, np.interp(q, t, v), rtol=0, atol=1e-15)


def test_repeated_stamps_at_the_end_do_not_ramp_at_the_rate_limit() -> None:
    """Frames read in one poll share one receive stamp (EncoderReader.poll stamps each with
    the same clock() on a simulated clock). A still mount whose last two frames share a stamp
    and differ by one count of jitter (within the jump tolerance): extrapolating 20 ms past
    them (max_extrapolation_s, still trusted) at the mount's rate limit moves the tilt by
    400 deg/s * 20 ms = 8 degrees, though the mount has not moved at all (as 7cd29b6 did; the
    nearer sample is held now, off by the jitter only)."""
    one_count = math.radians(0.1)
    samples = [(0.01 * i, 0.0) for i in range(10)]
    samples.append((0.09, one_count))  # the same stamp as the last sample: one poll
    h = _history(samples)
    assert h.jumps == 0
    q = np.array([0.09 + 0.005, 0.09 + 0.01, 0.09 + 0.02])
    tilt, ok = h.tilt_rad_at(q)
    assert ok.all()
    # the mount is still: the answer should stay within the jitter of the samples
    assert np.abs(tilt).max() <= 2 * one_count, np.degrees(tilt)


def test_a_nan_tilt_sample_is_not_made_finite_and_trusted() -> None:
    """A NaN tilt (not a jump: NaN compares false) followed by a finite one: before 7cd29b6 a
    query just past the last sample gave NaN; 7cd29b6's rate-limited branch (NaN is never within
    the rate) extrapolated from the finite sample at +-the rate limit, the sign taken from the
    NaN's sign bit, and reported it trusted. The finite sample is held now."""
    h = _history([(0.0, 0.0), (0.01, math.nan), (0.02, 0.1)])
    tilt, ok = h.tilt_rad_at(np.array([0.025]))
    # either not trusted, or not an invented ramp: the old answer was NaN (ok True)
    assert not (ok[0] and math.isfinite(tilt[0]) and abs(tilt[0] - 0.1) > 1e-6), (
        tilt[0],
        ok[0],
    )


def test_a_pumped_stream_with_shared_stamps_extrapolates_no_worse_than_holding() -> None:
    """sim_fast's encoder_pump drains the virtual bus every 5 ms and stamps every frame it
    drains with one clock(): with the mock encoder's 200 Hz frames, now and then two frames
    share a stamp. For the beams of the next 5 ms (past the newest sample, trusted), a 10 deg,
    0.8 s nod (~80 deg/s) extrapolated at the 400 deg/s rate limit (7cd29b6) was ~2 deg off at
    worst (before it, holding a sample: under 0.9 deg). Holding the newer sample, as now, is off
    by the true motion only."""
    from drivers.encoder.profile import SweepProfile

    prof = SweepProfile(amplitude_deg=10.0, period_s=0.8)
    h = TiltHistory()
    frames = np.arange(0.0, 2.0, 0.005)
    pump, i, worst, shared = 0.0012, 0, 0.0, 0
    while pump < 2.0:
        batch = []
        while i < len(frames) and frames[i] <= pump:
            batch.append(frames[i])
            i += 1
        for f in batch:
            h.add(TiltSample(pump, float(prof.tilt_rad(np.array([f]))[0])))
        if len(batch) == 2:
            shared += 1
            q = pump + np.linspace(0.0005, 0.005, 10)
            tilt, ok = h.tilt_rad_at(q)
            worst = max(worst, float(np.degrees(np.abs(tilt - prof.tilt_rad(q))[ok]).max()))
        pump += 0.005 + (0.0051 if i % 37 == 0 else 0.0)
    assert shared >= 5 and h.jumps == 0
    assert worst <= 1.0, f"{worst:.2f} deg"


def test_a_nan_tilt_inside_the_span_is_not_trusted() -> None:
    """Interpolating with a NaN sample gives NaN: reported untrusted, not handed on as a tilt."""
    h = _history([(0.0, 0.0), (0.01, math.nan), (0.02, 0.1)])
    tilt, ok = h.tilt_rad_at(np.array([0.005, 0.015]))
    assert np.isnan(tilt).all() and not ok.any()
