"""obstacle_bins_from_bearings against a plain per-return loop (the docstring's rules)."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.autopilot.obstacles import BIN_COUNT, UNKNOWN_CM, obstacle_bins_from_bearings


def _reference(
    b: list[float], r: list[float], fmin: float, fmax: float, rmin: float, rmax: float, inc: float
) -> list[int]:
    max_cm = int(min(math.ceil(rmax * 100.0), UNKNOWN_CM - 2))
    out = []
    for i in range(BIN_COUNT):
        rel = (math.radians(inc * i) - fmin + math.pi) % (2 * math.pi) - math.pi
        if rel < -1e-9:
            rel += 2 * math.pi
        width = fmax - fmin
        in_view = rel <= width + 1e-9 if width < 2 * math.pi - 1e-9 else True
        out.append(max_cm + 1 if in_view else UNKNOWN_CM)
    for bearing, rng in zip(b, r, strict=True):
        if not (math.isfinite(bearing) and math.isfinite(rng) and rmin <= rng <= rmax):
            continue
        k = round(math.degrees(bearing) / inc) % round(360.0 / inc)  # ties to even, as rint
        if k < BIN_COUNT:
            out[k] = min(out[k], min(math.floor(rng * 100.0), max_cm))
    return out


_value = st.floats(-10.0, 200.0) | st.sampled_from([math.nan, math.inf, -math.inf])


@settings(max_examples=300, deadline=None)
@given(
    st.lists(st.tuples(_value, _value), max_size=60),
    st.floats(-4.0, 4.0),
    st.floats(0.0, 7.0),
    st.sampled_from([0.0, 0.2]),
    st.sampled_from([5.0, 30.0, 81.9]),
    st.sampled_from([5.0, 4.0, 1.0]),
)
def test_bins_equal_the_per_return_loop(
    pairs: list[tuple[float, float]],
    fmin: float,
    width: float,
    rmin: float,
    rmax: float,
    inc: float,
) -> None:
    b = [p[0] for p in pairs]
    r = [p[1] for p in pairs]
    got = obstacle_bins_from_bearings(
        np.array(b, dtype=np.float64),
        np.array(r, dtype=np.float64),
        fov_min_rad=fmin,
        fov_max_rad=fmin + width,
        min_range_m=rmin,
        max_range_m=rmax,
        increment_deg=inc,
    )
    assert got.distances_cm.dtype == np.uint16
    assert got.distances_cm.tolist() == _reference(b, r, fmin, fmin + width, rmin, rmax, inc)
    # the cached empty bins are never changed by a call
    again = obstacle_bins_from_bearings(
        np.zeros(0),
        np.zeros(0),
        fov_min_rad=fmin,
        fov_max_rad=fmin + width,
        min_range_m=rmin,
        max_range_m=rmax,
        increment_deg=inc,
    )
    assert set(again.distances_cm.tolist()) <= {got.max_distance_cm + 1, UNKNOWN_CM}
