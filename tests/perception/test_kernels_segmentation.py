"""The compiled kernels behind segment_scan and fit_arcs give what the plain expressions of the
same maths give (written out here segment by segment), on seeded random scans: objects, walls
cut into pieces, ground, occluding neighbours, blind and missing beams, one-return segments,
hand-made points without the column buffer, empty input; and arcs with too few returns,
degenerate and NaN returns, and a selection of segments."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from numpy.typing import NDArray

from companion.jit import KERNELS
from companion.perception.mount import FixedTilt, ScannerMount
from companion.perception.points import ScanPoints, scan_to_points
from companion.perception.segmentation import (
    ARC_MAX_REL_SIGMA,
    SegmentationConfig,
    fit_arcs,
    measurement_arcs,
    segment_scan,
)
from companion.perception.timing import BeamTimingModel
from companion.types import PoseSample
from drivers.lms2xx.scan import Scan, SpecialValue

# (every field, whichever ScanPoints class scan_to_points returns: it views some in columns)
_POINT_FIELDS = tuple(f.name for f in dataclasses.fields(ScanPoints))

F64 = NDArray[np.float64]


def _random_points(seed: int) -> ScanPoints:
    """A scan of random objects and walls (some below the ground band), seen from a vehicle at
    10 m with a small attitude."""
    rng = np.random.default_rng(seed)
    n = 361 if seed % 2 else 181
    angles = np.radians(np.arange(n) * (0.5 if n == 361 else 1.0))
    ranges = np.full(n, np.nan)
    codes = np.full(n, int(SpecialValue.NO_ECHO), dtype=np.uint8)
    i = 0
    while i < n:
        length = int(rng.integers(1, 30))
        if rng.random() < 0.6:
            j = min(i + length, n)
            base = rng.uniform(1.0, 50.0)
            if rng.random() < 0.3:
                ranges[i:j] = base + 0.05 * np.arange(j - i)  # a wall-like run
            else:
                ranges[i:j] = base + rng.normal(0.0, 0.02, j - i)
            codes[i:j] = SpecialValue.MEASURED
        i += length
    codes[rng.random(n) < 0.04] = SpecialValue.DAZZLED
    ranges = np.round(ranges, 2)
    scan = Scan(ranges, codes, angles, "cm", 0, 20.0)
    att = rng.uniform(-0.3, 0.3, 3)
    poses = [
        PoseSample(19.0 + 0.02 * k, np.array([0.0, 0.0, -10.0]), np.zeros(3), *att.tolist())
        for k in range(60)
    ]
    tilt = FixedTilt(float(rng.choice([0.0, 20.0, -30.0])))
    return scan_to_points(scan, ScannerMount(tilt=tilt), poses, BeamTimingModel())


def _reference(points: ScanPoints, cfg: SegmentationConfig) -> list[dict[str, object]]:
    """segment_scan's rules and formulas, segment by segment (module docstring)."""
    P = points.points_ned_m
    r_all = points.range_m
    keep = np.nonzero(P[:, 2] < cfg.ground_down_m - cfg.ground_band_m)[0]
    p, r = P[keep], r_all[keep]
    n_obs = points.plane_normal_ned[keep]
    o_all = points.origin_ned_m[keep]
    t_all = points.time_s[keep]
    beam = points.beam_index[keep]
    step = points.angle_step_rad
    segs: list[tuple[int, int]] = []
    start = 0
    for i in range(1, p.shape[0] + 1):
        if i < p.shape[0]:
            limit = cfg.gap_m + cfg.gap_beams * min(r[i], r[i - 1]) * step
            if not np.linalg.norm(p[i] - p[i - 1]) > limit:
                continue
        chord = np.linalg.norm(p[i - 1] - p[start])
        cuts = [start]
        if chord > cfg.max_segment_m:
            pieces = math.ceil(chord / cfg.max_segment_m)
            cuts = sorted({start + (i - start) * j // pieces for j in range(pieces)})
        segs.extend(zip(cuts, [*cuts[1:], i], strict=True))
        start = i
    occluded = [False] * len(segs)
    for k in range(1, len(segs)):
        b = segs[k][0]
        if abs(int(beam[b]) - int(beam[b - 1])) <= 2:
            occluded[k] = bool(r[b - 1] < r[b] - 0.3)
            occluded[k - 1] = occluded[k - 1] or bool(r[b] < r[b - 1] - 0.3)
    out: list[dict[str, object]] = []
    for (a, e), occ in zip(segs, occluded, strict=True):
        if e - a < cfg.min_points:
            continue
        pts = p[a:e]
        centroid = pts.mean(axis=0)
        origin = o_all[a:e].mean(axis=0)
        mean_range = r[a:e].mean()
        rho = 0.5 * (np.linalg.norm(pts[-1] - pts[0]) + mean_range * step)
        normal = n_obs[a:e].mean(axis=0)
        normal = normal / max(np.linalg.norm(normal), 1e-9)
        los = centroid - origin
        los = los - normal * (los @ normal)
        los = los / max(np.linalg.norm(los), 1e-9)
        near = ((pts - origin) @ los).min()
        near_point = centroid + los * (near - (centroid - origin) @ los)
        sig_in2 = cfg.range_sigma_m**2 + (0.5 * mean_range * step) ** 2 / 3 + (0.1 * rho) ** 2
        var = sig_in2 + rho**2 * (normal[0] ** 2 + normal[1] ** 2) / 3
        cov = np.diag([var, var])
        if occ:
            along = los[0:2] / max(np.linalg.norm(los[0:2]), 1e-9)
            across = np.array([-along[1], along[0]])
            big = max(rho, 0.5)
            cov = (
                cov + big**2 * np.outer(across, across) + (0.5 * big) ** 2 * np.outer(along, along)
            )
        axes = np.array([los, np.cross(normal, los)])
        out.append(
            {
                "time_s": t_all[a:e].mean(),
                "center_ned_m": centroid + los * (math.pi / 4 * rho),
                "horizontal_cov_m2": cov,
                "radius_m": rho,
                "n_points": e - a,
                "range_m": mean_range,
                "down_min_m": pts[:, 2].min(),
                "down_max_m": pts[:, 2].max(),
                "occluded": occ,
                "centroid_ned_m": centroid,
                "origin_ned_m": origin,
                "los_ned": los,
                "near_depth_m": near,
                "points_ne_m": pts[:, 0:2],
                "near_point_ned_m": near_point,
                "plane_normal_ned": normal,
                "inplane_var_m2": sig_in2,
                "points_uv_m": (pts - centroid) @ axes.T,
            }
        )
    return out


def _configs(seed: int) -> SegmentationConfig:
    rng = np.random.default_rng(seed)
    return SegmentationConfig(
        ground_down_m=float(rng.choice([0.0, 100.0, -8.0])),
        min_points=int(rng.choice([1, 2, 4])),
        max_segment_m=float(rng.choice([4.0, 1.0, 0.3])),
    )


@pytest.mark.parametrize("seed", range(30))
def test_segment_scan_matches_the_per_segment_formulas(seed: int) -> None:
    points = _random_points(seed)
    cfg = _configs(seed)
    if seed % 3 == 0:  # hand-made points: no column buffer
        points = ScanPoints(**{**{f: getattr(points, f) for f in _POINT_FIELDS}, "columns": None})
    got = segment_scan(points, cfg)
    ref = _reference(points, cfg)
    assert [m.n_points for m in got] == [m["n_points"] for m in ref]
    assert [m.occluded for m in got] == [m["occluded"] for m in ref]
    for m, want in zip(got, ref, strict=True):
        assert m.scanner == points.scanner
        for name, value in want.items():
            np.testing.assert_allclose(
                np.asarray(getattr(m, name), dtype=float),
                np.asarray(value, dtype=float),
                rtol=1e-9,
                atol=1e-9,
                err_msg=name,
            )
    arr = got.arrays
    k = len(got)
    assert arr.center_ned_m.shape == (k, 3) and arr.horizontal_cov_m2.shape == (k, 2, 2)
    for i, m in enumerate(got):
        np.testing.assert_array_equal(arr.center_ned_m[i], m.center_ned_m)
        np.testing.assert_array_equal(arr.horizontal_cov_m2[i], m.horizontal_cov_m2)
        assert m.near_point_ned_m is not None and m.los_ned is not None
        np.testing.assert_array_equal(arr.near_ne_m[i], m.near_point_ned_m[0:2])
        assert arr.near_down_m[i] == m.near_point_ned_m[2]
        np.testing.assert_array_equal(arr.los_ne[i], m.los_ned[0:2])
        assert (arr.radius_m[i], arr.time_s[i], arr.inplane_var_m2[i]) == (
            m.radius_m,
            m.time_s,
            m.inplane_var_m2,
        )
        assert (arr.down_min_m[i], arr.down_max_m[i], arr.occluded[i]) == (
            m.down_min_m,
            m.down_max_m,
            m.occluded,
        )


def test_segment_scan_of_nothing_and_of_ground_only() -> None:
    points = _random_points(1)
    assert points.columns is not None
    empty = ScanPoints(
        **{**{f: getattr(points, f) for f in _POINT_FIELDS}, "columns": points.columns[:0]}
    )
    empty = ScanPoints(
        **{
            **{f: getattr(empty, f) for f in _POINT_FIELDS},
            "points_ned_m": points.points_ned_m[:0],
        }
    )
    assert segment_scan(empty, SegmentationConfig()) == []
    assert segment_scan(points, SegmentationConfig(ground_down_m=-100.0)) == []
    assert segment_scan(points, SegmentationConfig(min_points=10_000)) == []


def _reference_arc(u: F64, v: F64, need: int, sigma_m: float) -> tuple[float, float]:
    """Kasa by least squares, one Gauss-Newton step, sigma^2 (J^T J)^-1 at the result."""
    if u.shape[0] < need or not np.isfinite(u).all():
        return math.nan, math.nan
    A = np.column_stack((u, v, np.ones_like(u)))
    AtA = A.T @ A
    if not abs(np.linalg.det(AtA)) > 1e-12:
        return math.nan, math.nan
    D, E, F = np.linalg.solve(AtA, A.T @ -(u * u + v * v))
    a, b = -D / 2, -E / 2
    r = math.sqrt(max(a * a + b * b - F, 0.0))
    var = math.nan
    for final in (False, True):
        du, dv = u - a, v - b
        dist = np.maximum(np.hypot(du, dv), 1e-9)
        J = np.column_stack((-du / dist, -dv / dist, -np.ones_like(u)))
        res = dist - r
        JtJ = J.T @ J
        if not abs(np.linalg.det(JtJ)) > 1e-12:
            return math.nan, math.nan
        if final:
            s2 = max(float(res @ res) / max(u.shape[0] - 3.0, 1.0), sigma_m**2)
            var = s2 * np.linalg.inv(JtJ)[2, 2]
        else:
            a, b, r = np.array([a, b, r]) - np.linalg.solve(JtJ, J.T @ res)
    if not (np.isfinite(r) and r > 0 and np.isfinite(var)):
        return math.nan, math.nan
    return r, (math.inf if var > (ARC_MAX_REL_SIGMA * r) ** 2 else var)


@pytest.mark.parametrize("seed", range(25))
def test_fit_arcs_matches_least_squares(seed: int) -> None:
    rng = np.random.default_rng(seed)
    k = int(rng.integers(1, 9))
    sizes = rng.integers(1, 25, k)
    us, vs = [], []
    for size in sizes:
        radius, span = rng.uniform(0.2, 3.0), rng.uniform(0.8, 3.0)
        th = math.pi + rng.uniform(-span / 2, span / 2, size)
        us.append(radius * np.cos(th) + 0.7 * radius + rng.normal(0, 0.005, size))
        vs.append(radius * np.sin(th) + rng.normal(0, 0.005, size))
    if seed % 5 == 0:
        us[0][:] = us[0][0]  # all one point: degenerate
        vs[0][:] = vs[0][0]
    if seed % 7 == 0:
        us[-1][0] = np.nan
    u, v = np.concatenate(us), np.concatenate(vs)
    starts = np.concatenate(([0], np.cumsum(sizes)[:-1])).astype(np.intp)
    ok = rng.random(k) < 0.8 if seed % 2 else np.ones(k, dtype=bool)
    min_points = int(rng.choice([2, 4, 6]))
    r, var = fit_arcs(u, v, starts, ok, min_points, 0.03)
    assert r.shape == var.shape == (int(ok.sum()),)
    want = [
        _reference_arc(us[i], vs[i], max(min_points, 4), 0.03) for i in np.nonzero(ok)[0].tolist()
    ]
    r_ref = np.array([w[0] for w in want])
    var_ref = np.array([w[1] for w in want])
    np.testing.assert_array_equal(np.isnan(r), np.isnan(r_ref))
    np.testing.assert_array_equal(np.isinf(var), np.isinf(var_ref))
    np.testing.assert_allclose(r, r_ref, rtol=1e-7)
    fin = np.isfinite(var)
    np.testing.assert_allclose(var[fin], var_ref[fin], rtol=1e-6)


def test_fit_arcs_of_nothing() -> None:
    r, var = fit_arcs(np.zeros(0), np.zeros(0), np.zeros(0, np.intp), np.zeros(0, bool), 4, 0.03)
    assert r.shape == var.shape == (0,)
    r, var = fit_arcs(
        np.zeros(3), np.zeros(3), np.array([0, 1], np.intp), np.ones(2, bool), 4, 0.03
    )
    assert np.isnan(r).all() and np.isnan(var).all()
    ms = segment_scan(_random_points(3), SegmentationConfig(ground_down_m=100.0))
    r, var = measurement_arcs(ms)
    assert r.shape == (len(ms),) and np.isfinite(r).any()


def test_the_kernels_are_compiled_at_import() -> None:
    names = {k.rsplit(".", 1)[-1] for k in KERNELS if ".perception.segmentation." in k}
    assert {"_segments_kernel", "_fit_arcs_kernel"} <= names
