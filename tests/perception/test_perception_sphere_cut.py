"""The height of a sphere from its cut by a tilted scan plane (tracker.sphere_centre_from_cut,
segmentation.fit_arcs), on exact geometry and on scans of a simulated sphere."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
from perception_simscan import SimScanner, level_vehicle

from companion.perception import (
    FixedTilt,
    Perception,
    PerceptionConfig,
    ProfileTilt,
    ScannerMount,
    SegmentationConfig,
)
from companion.perception.points import scan_to_points
from companion.perception.segmentation import measurement_arcs, segment_scan
from companion.perception.timing import BeamTimingModel
from companion.perception.tracker import sphere_centre_from_cut
from drivers.encoder import SweepProfile
from sitl_mock.world import World, box, sphere

F = np.float64


def _one(a: list[float] | float) -> np.ndarray:  # type: ignore[type-arg]
    return np.atleast_1d(np.asarray(a, dtype=F))


def _centre(
    cut: list[float],
    normal: list[float],
    r: float,
    big_r: float,
    pred: list[float],
    pred_sigma_m: float = 0.1,
    r_var: float = 0.02**2,
) -> tuple[np.ndarray, np.ndarray, float]:  # type: ignore[type-arg]
    z, cov, w, _ = sphere_centre_from_cut(
        _one(cut).reshape(1, 3),
        _one(normal).reshape(1, 3),
        _one(r),
        _one(r_var),
        _one(big_r),
        _one(r_var),
        _one(0.02**2),
        _one(pred).reshape(1, 3),
        (pred_sigma_m**2 * np.eye(3))[None],
    )
    return z[0], cov[0], float(w[0])


@pytest.mark.parametrize("tilt_deg", [-20.0, -10.0, 0.0, 5.0, 15.0, 25.0])
@pytest.mark.parametrize("h_m", [-0.45, -0.25, 0.3, 0.5])
def test_exact_cut_gives_the_centre_and_the_prediction_picks_the_side(
    tilt_deg: float, h_m: float
) -> None:
    R = 0.6
    t = math.radians(tilt_deg)
    n = np.array([math.sin(t), 0.0, math.cos(t)])
    centre = np.array([20.0, 3.0, -12.0])
    cut = centre - h_m * n  # the plane h from the centre
    r = math.sqrt(R * R - h_m * h_m)
    # The prediction 0.15 m off towards the wrong side still picks the right one.
    pred = centre - 0.15 * np.sign(h_m) * n
    z, cov, w = _centre(cut.tolist(), n.tolist(), r, R, pred.tolist())
    assert np.linalg.norm(z - centre) < 0.02
    assert (w > 0.95) if h_m > 0 else (w < 0.05)
    # The variance along the normal (that of h, h dh = r dr, and a little of the other side)
    # is well under that of a centre anywhere within R of the plane.
    var_n = float(n @ cov @ n)
    assert 0.0 < var_n < 0.5 * R * R / 3.0


def test_ambiguous_side_gives_the_cut_with_both_sides_variance() -> None:
    # The prediction sits on the plane: both sides are equally likely.
    n = [0.0, 0.0, 1.0]
    z, cov, w = _centre([10.0, 0.0, -5.0], n, 0.4, 0.6, [10.0, 0.0, -5.0])
    assert w == pytest.approx(0.5)
    assert z == pytest.approx([10.0, 0.0, -5.0])
    h = math.sqrt(0.6**2 - 0.4**2)
    assert cov[2, 2] >= h * h


def test_unknown_radius_keeps_the_centre_within_the_sphere_of_the_cut() -> None:
    z, cov, _ = _centre([10.0, 0.0, -5.0], [0.0, 0.0, 1.0], 0.6, 0.6, [10, 0, -5.3], r_var=np.inf)
    assert z == pytest.approx([10.0, 0.0, -5.0])
    assert cov[2, 2] == pytest.approx(0.6**2 / 3.0)


def test_level_plane_through_the_centre_is_not_pushed_off() -> None:
    # r == R: h = 0 whatever the prediction, with a variance of a few cm (not R^2 / 3).
    z, cov, _ = _centre([10.0, 0.0, -5.0], [0.0, 0.0, 1.0], 0.6, 0.6, [10, 0, -5.2])
    assert z[2] == pytest.approx(-5.0)
    assert 0.0 < cov[2, 2] < 0.2**2


@pytest.mark.parametrize("tilt_deg", [-2.5, -1.5, -0.5, 1.0, 2.0, 3.0])
def test_scanned_sphere_cut_by_tilted_planes_gives_its_height(tilt_deg: float) -> None:
    """A 0.5 m sphere 8 m ahead, scanned (range noise, cm resolution) by a fixed tilted plane:
    the arc's radius and the plane give the centre's height within a few cm."""
    centre = np.array([8.0, 0.3, -10.0])
    ball = sphere("ball", 0.5, centre.tolist(), [0.0, 0.0, 0.0])
    sim = SimScanner(
        World((ball,), ground_down_m=None),
        level_vehicle(np.array([0.0, 0.0, -10.0]), np.zeros(3)),
        tilt_at=lambda t: math.radians(tilt_deg),
        baud=None,
        rng=np.random.default_rng(4),
    )
    mount = ScannerMount(tilt=FixedTilt(tilt_deg))
    points = scan_to_points(sim.scan(1.0), mount, sim.poses(0.0, 1.05), BeamTimingModel(baud=None))
    ms = segment_scan(points, SegmentationConfig(ground_down_m=100.0))
    assert len(ms) == 1
    m = ms[0]
    assert m.plane_normal_ned is not None and m.near_point_ned_m is not None
    assert m.los_ned is not None
    n = m.plane_normal_ned
    h_true = float(n @ (centre - m.near_point_ned_m))
    arc_r, arc_var = (float(a[0]) for a in measurement_arcs([m]))
    assert arc_r == pytest.approx(math.sqrt(0.25 - h_true**2), abs=0.04)
    # The cut's centre: one (arc) radius behind the nearest return, in the plane.
    cut = m.near_point_ned_m + arc_r * m.los_ned
    # A settled track (5 cm sigma) predicted 5 cm off towards the wrong side, and a young
    # one (15 cm sigma) 15 cm off.
    for off_m, sigma_m in ((0.05, 0.05), (0.15, 0.15)):
        pred = centre - off_m * np.sign(h_true) * n
        z, cov, w = _centre(
            cut.tolist(),
            n.tolist(),
            arc_r,
            0.5,
            pred.tolist(),
            sigma_m,
            arc_var,
        )
        err = abs(z[2] - centre[2])
        # Within the height's own standard deviation (x2), plus the scan's noise.
        assert err < 2.0 * math.sqrt(cov[2, 2]) + 0.02, (h_true, z - centre)
        if sigma_m < 0.1:
            assert err < 0.08, (h_true, z - centre)
        if abs(h_true) > 0.25:  # the sides 0.5 m or more apart: the right one, clearly
            assert err < 0.08, (h_true, z - centre)
            assert (w > 0.9) if h_true > 0 else (w < 0.1)


def _track_height_error(
    world: World, truth_down_m: Callable[[float], float], seconds: float
) -> tuple[float, float, int]:
    """A nodding scanner (+-8 degrees, 1 Hz) watching ``world`` from 12 m: the confirmed
    track's (height error, vertical speed) at the end, and the number of tracks."""
    prof = SweepProfile(amplitude_deg=8.0, period_s=1.0)
    sim = SimScanner(
        world,
        level_vehicle(np.array([0.0, 0.0, -10.0]), np.zeros(3)),
        tilt_at=lambda t: float(prof.tilt_rad(t)),
        rng=np.random.default_rng(11),
    )
    per = Perception([ScannerMount(tilt=ProfileTilt(prof))], PerceptionConfig())
    t = 0.0
    for k in range(int(seconds * 37.5)):
        t = 0.05 + k / 37.5
        per.process_scan(sim.scan(t), sim.poses(max(0.0, t - 1.0), t))
    snap = per.snapshot(t, sim.poses(max(0.0, t - 1.0), t))
    assert snap.tracks
    tr = snap.tracks[0]
    return (
        float(tr.position_ned_m[2] - truth_down_m(t)),
        float(tr.v_obstacle_ned_m_s[2]),
        len(snap.tracks),
    )


def test_nodding_scanner_follows_a_sphere_moving_vertically() -> None:
    # Diving through the sweep at 0.8 m/s: the band of cut heights lags (its middle is 0.4 m
    # behind here); the sphere-cut height follows the centre.
    ball = sphere("ball", 0.6, [12.0, 0.0, -11.4], [0.0, 0.0, 0.8])
    world = World((ball,), ground_down_m=None)
    err, vd, n = _track_height_error(world, lambda t: -11.4 + 0.8 * t, 2.95)
    assert n == 1
    assert abs(err) < 0.15 and abs(vd - 0.8) < 0.35, (err, vd)


def test_nodding_scanner_keeps_a_tall_pole_at_its_band_middle() -> None:
    # 0.4 m wide, 6 m tall: cut at every height of the sweep (+-1.7 m at 12 m); not a sphere,
    # so no vertical motion is read into the moving cuts.
    pole = box("pole", [0.4, 0.4, 6.0], [12.0, 0.0, -10.0])
    err, vd, n = _track_height_error(World((pole,), ground_down_m=None), lambda t: -10.0, 4.0)
    assert n == 1
    assert abs(err) < 0.5 and abs(vd) < 0.3, (err, vd)
