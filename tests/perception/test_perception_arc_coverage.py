"""Coverage of segmentation.fit_arcs' radius variance on a seeded Monte Carlo set of LMS291 arcs.

Circles of radius 0.3-3 m at 5-40 m, beams 0.5 or 1 deg apart, datasheet range noise (10 mm)
plus a per-arc bias of up to +-50 mm, rounded to the centimetre; a random contiguous part of the
visible near side is kept (partly hidden arcs: spans from a few degrees to a half circle). The
returns go through the same u/v construction as segment_scan (centroid, line of sight from the
scanner, across it). Before ARC_MAX_REL_SIGMA, arcs spanning under 20 deg about the centre had
~12 % of their radii beyond 3 sigma (6 % at 10-20 deg, 44 % under 10 deg).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from companion.perception.segmentation import ARC_MAX_REL_SIGMA, fit_arcs

F64 = NDArray[np.float64]


def _arc(rng: np.random.Generator) -> tuple[float, float, F64, F64]:
    """(true radius, span about the true centre (rad), u, v) of one partly hidden arc."""
    r = math.exp(rng.uniform(math.log(0.3), math.log(3.0)))
    dist = rng.uniform(5.0, 40.0)
    step = math.radians(float(rng.choice([0.5, 1.0])))
    bearing = rng.uniform(-0.7, 0.7)
    cx, cy = dist * math.cos(bearing), dist * math.sin(bearing)
    half = math.asin(r / dist)
    a0 = math.floor((bearing - half) / step) * step + rng.uniform(0.0, step)
    ang = np.arange(a0, bearing + half + step, step)
    dx, dy = np.cos(ang), np.sin(ang)
    b = dx * cx + dy * cy
    disc = b * b - (cx * cx + cy * cy - r * r)
    hit = disc > 0
    dx, dy = dx[hit], dy[hit]
    true_m = b[hit] - np.sqrt(disc[hit])
    meas = true_m + rng.uniform(-0.05, 0.05) + rng.normal(0.0, 0.01, true_m.shape)
    meas = np.rint(meas / 0.01) * 0.01
    n = meas.shape[0]
    if n < 4:  # too few returns for a fit: not part of the set
        return r, 0.0, np.zeros(0), np.zeros(0)
    k = int(rng.integers(4, n + 1))
    s = int(rng.integers(0, n - k + 1))
    meas, dx, dy = meas[s : s + k], dx[s : s + k], dy[s : s + k]
    px, py = meas * dx, meas * dy
    theta = np.unwrap(np.arctan2(py - cy, px - cx))
    span = float(theta.max() - theta.min())
    c = np.array([px.mean(), py.mean()])
    los = c / np.linalg.norm(c)
    d = np.column_stack((px, py)) - c
    return r, span, d @ los, d @ np.array([-los[1], los[0]])


def _monte_carlo(n_arcs: int, seed: int) -> tuple[F64, F64, F64, F64]:
    rng = np.random.default_rng(seed)
    us: list[F64] = []
    vs: list[F64] = []
    starts: list[int] = []
    r_true: list[float] = []
    spans: list[float] = []
    at = 0
    while len(r_true) < n_arcs:
        r, span, u, v = _arc(rng)
        if u.shape[0] < 4:
            continue
        us.append(u)
        vs.append(v)
        starts.append(at)
        at += u.shape[0]
        r_true.append(r)
        spans.append(span)
    st = np.array(starts, dtype=np.intp)
    r_fit, var = fit_arcs(np.concatenate(us), np.concatenate(vs), st, np.ones(st.shape[0], bool),
                          4, 0.03)  # fmt: skip
    return np.array(r_true), np.degrees(np.array(spans)), r_fit, var


def test_radius_variance_covers_the_error_in_every_span_bin() -> None:
    r_true, span_deg, r_fit, var = _monte_carlo(12000, seed=20261214)
    assert np.isfinite(r_fit).all()  # shallow arcs keep their radius, with an infinite variance
    kept = np.isfinite(var)
    z = np.abs(r_fit - r_true) / np.sqrt(np.where(kept, var, 1.0))
    for lo, hi in ((0, 20), (20, 45), (45, 90), (90, 181)):
        b = kept & (span_deg >= lo) & (span_deg < hi)
        if np.count_nonzero(b) >= 50:  # a bin the rule keeps (not one it rejects almost whole)
            beyond = float(np.mean(z[b] > 3.0))
            assert beyond <= 0.01, f"span {lo}-{hi} deg: {100 * beyond:.2f} % beyond 3 sigma"
    # the shallow arcs are there (and were the overconfident ones) ...
    shallow = span_deg < 20.0
    assert np.count_nonzero(shallow) >= 150
    assert np.mean(kept[shallow]) < 0.05
    # ... and arcs that are good are not thrown away
    assert np.mean(kept[span_deg >= 90.0]) >= 0.99
    assert np.mean(kept[(span_deg >= 60.0) & (span_deg < 90.0)]) >= 0.9
    assert float(np.mean(z[kept] > 3.0)) <= 0.005


def test_rejected_fits_are_exactly_those_past_the_relative_sigma_limit() -> None:
    # A 15-degree arc of a 2 m circle (10 returns, 1 cm noise): its linearised sd exceeds
    # ARC_MAX_REL_SIGMA of the radius, so the variance is infinite; a 120-degree arc keeps it.
    rng = np.random.default_rng(3)
    us, vs = [], []
    for span_deg in (15.0, 120.0):
        th = np.radians(np.linspace(-span_deg / 2, span_deg / 2, 10)) + math.pi
        rad = 2.0 + rng.normal(0.0, 0.01, th.shape)
        u, v = 5.0 + rad * np.cos(th), rad * np.sin(th)
        us.append(u - u.mean())
        vs.append(v - v.mean())
    r, var = fit_arcs(np.concatenate(us), np.concatenate(vs), np.array([0, 10], dtype=np.intp),
                      np.ones(2, bool), 4, 0.03)  # fmt: skip
    assert math.isfinite(r[0]) and math.isinf(var[0])
    assert math.isfinite(var[1]) and math.sqrt(var[1]) <= ARC_MAX_REL_SIGMA * r[1]
    assert abs(r[1] - 2.0) < 0.05
