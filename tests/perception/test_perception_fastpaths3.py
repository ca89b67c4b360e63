"""Third-pass shortcuts give the general computations' answers: the assignment without the
solver (clear row minima), the solver in Python floats, the points of a vehicle whose attitude
changes within the scan, scans without returns, the pose at one time."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from perception_simscan import SimScanner

from companion.perception import BeamTimingModel, FixedTilt, ScannerMount
from companion.perception.assignment import (
    _assign_dense,
    _hungarian_rows_le_cols,
    _hungarian_small,
    assign,
    shortcut_pairs,
)
from companion.perception.geometry import (
    interpolate_pose_parts,
    interpolate_poses,
    rot_ned_from_body,
)
from companion.perception.points import scan_to_points
from companion.perception.tracker import sphere_centre_from_cut
from companion.types import PoseSample
from drivers.lms2xx.scan import Scan, SpecialValue
from sitl_mock.world import World, sphere

GATE = 13.82


def _clear_costs(n: int, m: int, seed: int) -> np.ndarray:
    """Gated rows each with one clear best column of their own, plus gated rivals."""
    rng = np.random.default_rng(seed)
    cost = np.full((n, m), np.inf)
    cols = rng.permutation(m)[:n]
    for i in range(n):
        best = rng.uniform(0.0, 6.0)
        cost[i, cols[i]] = best
        rivals = rng.random(m) < 0.5
        rivals[cols[i]] = False
        cost[i, rivals] = best + rng.uniform(0.01, 20.0, int(rivals.sum()))
    if n > 1:
        cost[rng.integers(n)] = np.inf  # a track seeing nothing
    return cost


def _shortcut(cost: np.ndarray) -> list[tuple[int, int]] | None:
    return shortcut_pairs(cost, GATE)


@settings(max_examples=150, deadline=None)
@given(st.integers(1, 8), st.integers(0, 4), st.integers(0, 2**32 - 1))
def test_clear_row_minima_are_the_solvers_pairs(n: int, extra: int, seed: int) -> None:
    cost = _clear_costs(n, n + extra, seed)
    solver = sorted(_assign_dense(cost, GATE))
    assert _shortcut(cost) == solver  # (built so that the shortcut applies)
    assert assign(cost, GATE) == solver


@settings(max_examples=150, deadline=None)
@given(st.integers(1, 9), st.integers(1, 9), st.integers(0, 2**32 - 1))
def test_assign_with_or_without_the_shortcut_is_the_solver(n: int, m: int, seed: int) -> None:
    """Random gated costs, crowded (many rivals): whichever path assign takes, its pairs are
    the whole-matrix solver's."""
    rng = np.random.default_rng(seed)
    cost = rng.uniform(0.0, 18.0, (n, m))
    cost[rng.random((n, m)) < 0.3] = np.inf
    assert assign(cost, GATE) == sorted(_assign_dense(cost, GATE))


def test_clear_row_minima_are_taken_and_refused_when_they_should() -> None:
    # neighbours, each nearest its own segment: the shortcut applies
    near = np.array([[1.0, 6.0, np.inf], [7.0, 0.5, 9.0], [np.inf, 12.0, 2.0]])
    assert _shortcut(near) == [(0, 0), (1, 1), (2, 2)]
    # crossing: both tracks nearest the same segment, the solver must choose
    crossing = np.array([[1.0, 2.0], [1.5, 9.0]])
    assert _shortcut(crossing) is None
    assert assign(crossing, GATE) == [(0, 1), (1, 0)]
    # a tie (two equally good columns): refused, not guessed
    tie = np.array([[3.0, 3.0], [np.inf, 1.0]])
    assert _shortcut(tie) is None
    assert assign(tie, GATE) == sorted(_assign_dense(tie, GATE))


@settings(max_examples=150, deadline=None)
@given(st.integers(1, 12), st.integers(0, 5), st.integers(0, 2**32 - 1))
def test_python_solver_is_the_numpy_solver(n: int, extra: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    m = n + extra
    c = rng.uniform(0.0, 14.0, (n, m))
    c[rng.random((n, m)) < 0.4] = GATE * (n + 1) + 1.0  # outside the gate, as _assign_dense
    if seed % 3 == 0:
        c = np.round(c)  # ties: both must break them the same way
    assert _hungarian_small(c.tolist(), m) == _hungarian_rows_le_cols(c).tolist()


def _turning(t: float) -> PoseSample:
    p = np.array([1.5 * t, 0.3 * t, -10.0])
    v = np.array([1.5, 0.3, 0.0])
    return PoseSample(t, p, v, 0.1 * math.sin(3 * t), 0.15 * math.cos(5 * t), 0.4 + 0.3 * t)


def _reference_points(
    scan: Scan, mount: ScannerMount, poses: list[PoseSample], timing: BeamTimingModel
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """scan.py's convention written out with (N, 3, 3) stacks: points, origins, normals, R mid."""
    n = scan.ranges_m.shape[0]
    times = timing.beam_times_s(scan.received_s, np.asarray(scan.angles_rad))
    ok = (scan.codes == int(SpecialValue.MEASURED)) & np.isfinite(scan.ranges_m)
    t_ok = times[ok]
    tilt = math.radians(mount.tilt.tilt_deg)  # type: ignore[attr-defined]
    c, s = math.cos(tilt), math.sin(tilt)
    R_y = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    R_bs = mount.rotation_body_from_scanner @ R_y
    a = np.asarray(scan.angles_rad)[ok]
    d_S = np.column_stack((np.sin(a), np.cos(a), np.zeros(a.shape[0])))
    body = mount.p_body_m + (scan.ranges_m[ok][:, None] * d_S) @ R_bs.T
    at = interpolate_poses(poses, np.append(t_ok, times[n // 2]))
    R = at.R_ned_from_body
    pts = at.position_ned_m[:-1] + np.einsum("kij,kj->ki", R[:-1], body)
    origin = at.position_ned_m[:-1] + R[:-1] @ mount.p_body_m
    normal = R[:-1] @ (R_bs @ np.array([0.0, 0.0, 1.0]))
    return pts, origin, normal, R[-1] @ R_bs


def test_per_return_rotations_match_the_rotation_stacks() -> None:
    world = World((sphere("a", 0.8, [9.0, 3.0, -10.0], [0.0, -1.0, 0.0]),), ground_down_m=0.0)
    sim = SimScanner(
        world,
        _turning,
        tilt_at=lambda t: math.radians(-2.0),
        position_body_m=(0.2, 0.1, 0.1),
        orientation_rpy_deg=(0.5, -1.0, 2.0),
    )
    timing = BeamTimingModel(baud=500_000)
    mount = ScannerMount("front", (0.2, 0.1, 0.1), (0.5, -1.0, 2.0), FixedTilt(-2.0))
    for k in range(4):
        t = 0.5 + k / 37.5
        scan, poses = sim.scan(t), sim.poses(t - 1.0, t)
        got = scan_to_points(scan, mount, poses, timing)
        pts, origin, normal, R_mid = _reference_points(scan, mount, poses, timing)
        assert got.points_ned_m.shape[0] > 20
        np.testing.assert_allclose(got.points_ned_m, pts, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(got.origin_ned_m, origin, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(got.plane_normal_ned, normal, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(got.R_ned_from_scanner_mid, R_mid, rtol=0, atol=1e-12)


def test_a_scan_of_sky_has_no_points_but_the_middle_pose() -> None:
    timing = BeamTimingModel(baud=500_000)
    angles = np.radians(np.arange(361) * 0.5)
    scan = Scan(
        np.full(361, np.nan),
        np.full(361, int(SpecialValue.NO_ECHO), dtype=np.uint8),
        angles,
        "cm",
        0x10,
        1.0,
    )
    poses = [_turning(1.0 - 0.02 * k) for k in range(30, -1, -1)]
    mount = ScannerMount("front", (0.2, 0.1, 0.1), (0.5, -1.0, 2.0), FixedTilt(4.0))
    got = scan_to_points(scan, mount, poses, timing)
    assert got.empty and got.points_ned_m.shape == (0, 3) and got.beam_index.shape == (0,)
    assert got.columns is not None and got.columns.shape == (0, 12)
    t_mid = float(timing.beam_times_s(1.0, angles)[180])
    at = interpolate_poses(poses, np.array([t_mid]))
    c, s = math.cos(math.radians(4.0)), math.sin(math.radians(4.0))
    R_bs = mount.rotation_body_from_scanner @ np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    np.testing.assert_allclose(
        got.R_ned_from_scanner_mid, at.R_ned_from_body[0] @ R_bs, rtol=0, atol=1e-12
    )
    np.testing.assert_allclose(
        got.origin_mid_ned_m,
        at.position_ned_m[0] + at.R_ned_from_body[0] @ mount.p_body_m,
        rtol=0,
        atol=1e-12,
    )
    assert rot_ned_from_body(np.zeros(0), np.zeros(0), np.zeros(0)).shape == (0, 3, 3)


def test_sphere_cut_weights_and_gate_from_both_hypotheses() -> None:
    """sphere_centre_from_cut's closed forms (m+- from one solve, w+ = sigmoid, the merged
    centre) against both hypotheses' Mahalanobis distances computed one by one."""
    rng = np.random.default_rng(4)
    k = 6
    nrm = rng.normal(size=(k, 3))
    nrm /= np.linalg.norm(nrm, axis=1)[:, None]
    A = rng.normal(size=(k, 3, 3))
    P = 0.05 * A @ A.transpose(0, 2, 1)
    cut = rng.normal(size=(k, 3))
    pred = cut + 0.3 * nrm + rng.normal(0.0, 0.05, (k, 3))
    r = rng.uniform(0.2, 0.5, k)
    var = rng.uniform(1e-4, 1e-3, k)
    big = np.full(k, 0.6)
    centre, cov, w, maha = sphere_centre_from_cut(cut, nrm, r, var, big, var, var, pred, P)
    # the same quantities with np.linalg.solve
    h = np.sqrt(np.maximum(big**2 - r**2, 0.0))
    plus = cut + h[:, None] * nrm
    minus = cut - h[:, None] * nrm
    S = (
        P
        + cov
        - ((1.0 - (2 * w - 1) ** 2) * h * h)[:, None, None] * np.einsum("ki,kj->kij", nrm, nrm)
    )
    m_plus = np.einsum(
        "ki,ki->k", plus - pred, np.linalg.solve(S, (plus - pred)[:, :, None])[..., 0]
    )
    m_minus = np.einsum(
        "ki,ki->k", minus - pred, np.linalg.solve(S, (minus - pred)[:, :, None])[..., 0]
    )
    np.testing.assert_allclose(maha, np.minimum(m_plus, m_minus), rtol=1e-9)
    np.testing.assert_allclose(w, 1.0 / (1.0 + np.exp((m_plus - m_minus) / 2.0)), rtol=1e-9)
    np.testing.assert_allclose(centre, cut + ((2 * w - 1) * h)[:, None] * nrm, rtol=1e-12)


@settings(max_examples=200, deadline=None)
@given(st.integers(2, 30), st.floats(-0.05, 1.1), st.booleans(), st.integers(0, 2**32 - 1))
def test_pose_at_one_time_is_the_arrays_answer(n: int, where: float, same: bool, seed: int) -> None:
    """interpolate_pose_parts at one time (its shortcut for the span of one time) gives what
    it gives for that time among others: before, between, at and after the samples, beyond
    the extrapolation limit."""
    rng = np.random.default_rng(seed)
    ts = np.cumsum(rng.uniform(0.005, 0.03, n))
    samples = [
        PoseSample(
            float(t),
            rng.normal(size=3) * 10,
            rng.normal(size=3),
            *((0.1, -0.2, 3.0) if same else tuple(rng.uniform(-3.1, 3.1, 3))),
        )
        for t in ts
    ]
    t = float(ts[0] + where * (ts[-1] - ts[0]))
    if seed % 5 == 0:
        t = float(ts[seed % n])  # exactly at a sample
    one = interpolate_pose_parts(samples, np.array([t]), 0.05)
    two = interpolate_pose_parts(samples, np.array([t, t]), 0.05)
    for a, b in zip(one[0:3], two[0:3], strict=True):
        assert a.shape == (1, 3)
        np.testing.assert_allclose(a[0], b[0], rtol=1e-12, atol=1e-12)
    assert (one[3] is None) == (two[3] is None)  # (None: the attitude changes in between)
    if one[3] is not None and two[3] is not None:
        np.testing.assert_array_equal(one[3], two[3])
    assert one[4].tolist() == two[4][:1].tolist()
