"""The per-scan shortcuts give what the general computations give (to float rounding), and the
same input gives bit-identical output twice (replay relies on it)."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from perception_simscan import ANGLES_361, SimScanner

from companion.perception import (
    BeamTimingModel,
    FixedTilt,
    Perception,
    PerceptionConfig,
    ScannerMount,
)
from companion.perception.assignment import _assign_dense, assign
from companion.perception.geometry import (
    interpolate_pose_parts,
    interpolate_poses,
    rot_ned_from_body,
    rot_ned_from_body_one,
)
from companion.perception.points import scan_to_points
from companion.perception.tracker import inv_sym3, predict, predict_many
from companion.types import PoseSample
from sitl_mock.world import World, box, sphere

F64 = np.ndarray


class _ConstantTilt:
    """A tilt source that is not FixedTilt (so scan_to_points takes its general path)."""

    def __init__(self, tilt_deg: float) -> None:
        self.tilt_rad = math.radians(tilt_deg)

    def tilt_rad_at(self, times_s: F64) -> tuple[F64, F64]:
        n = np.asarray(times_s).shape[0]
        return np.full(n, self.tilt_rad), np.ones(n, dtype=bool)

    def problem(self, now_s: float) -> str:
        return ""


def _vehicle(turning: bool) -> object:
    def at(t: float) -> PoseSample:
        p = np.array([1.5 * t, 0.3 * t, -10.0])
        v = np.array([1.5, 0.3, 0.0])
        if not turning:
            return PoseSample(t, p, v, 0.02, -0.03, 0.4)
        return PoseSample(t, p, v, 0.1 * math.sin(3 * t), 0.05 * math.cos(2 * t), 0.2 * t)

    return at


def _world() -> World:
    return World(
        (
            sphere("a", 0.5, [12.0, 4.0, -10.0], [0.0, -1.0, 0.0]),
            sphere("b", 0.6, [9.0, -3.0, -10.2], [0.5, 0.5, 0.0]),
            box("wall", [0.5, 9.0, 4.0], [20.0, 0.0, -10.0], yaw_rad=0.2),
        ),
        ground_down_m=0.0,
    )


@pytest.mark.parametrize("turning", [False, True])
def test_fixed_tilt_shortcut_matches_the_general_path(turning: bool) -> None:
    """FixedTilt uses cached body directions (and, with one attitude over the scan, one
    rotation); a tilt source that is not FixedTilt computes every beam afresh."""
    vehicle = _vehicle(turning)
    sim = SimScanner(
        _world(),
        vehicle,  # type: ignore[arg-type]
        tilt_at=lambda t: math.radians(3.0),
        position_body_m=(0.2, 0.0, 0.1),
        orientation_rpy_deg=(0.5, -1.0, 2.0),
    )
    timing = BeamTimingModel(baud=500_000)
    fixed = ScannerMount("front", (0.2, 0.0, 0.1), (0.5, -1.0, 2.0), FixedTilt(3.0))
    general = ScannerMount("front", (0.2, 0.0, 0.1), (0.5, -1.0, 2.0), _ConstantTilt(3.0))
    for k in range(3):
        t = 0.5 + k / 37.5
        scan = sim.scan(t)
        poses = sim.poses(t - 1.0, t)
        a = scan_to_points(scan, fixed, poses, timing)
        b = scan_to_points(scan, general, poses, timing)
        assert a.points_ned_m.shape[0] > 30
        np.testing.assert_array_equal(a.beam_index, b.beam_index)
        for name in ("points_ned_m", "origin_ned_m", "plane_normal_ned", "time_s", "range_m"):
            np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(
            a.R_ned_from_scanner_mid, b.R_ned_from_scanner_mid, rtol=0, atol=1e-14
        )
        np.testing.assert_allclose(a.origin_mid_ned_m, b.origin_mid_ned_m, rtol=0, atol=1e-12)
        # the columns buffer that segmentation reads holds the same values as the fields
        assert a.columns is not None
        np.testing.assert_array_equal(a.columns[:, 0:3], a.points_ned_m)
        np.testing.assert_array_equal(a.columns[:, 11], a.beam_index)


def _history(n: int, same_attitude: bool) -> list[PoseSample]:
    out = []
    for k in range(n):
        t = 0.02 * k
        att = (0.1, -0.2, 3.1) if same_attitude else (0.1 * k, -0.2, 3.1 + 0.05 * k)
        out.append(PoseSample(t, np.array([t, 2 * t, -5.0]), np.array([1.0, 2.0, 0.0]), *att))
    return out


@settings(max_examples=60, deadline=None)
@given(st.booleans(), st.floats(-0.05, 0.3), st.floats(0.0, 0.2))
def test_pose_parts_match_the_rotation_stack(same: bool, t0: float, span: float) -> None:
    samples = _history(8, same)
    q = np.linspace(t0, t0 + span, 7)
    full = interpolate_poses(samples, q, 0.05)
    p, v, att, R_const, ok = interpolate_pose_parts(samples, q, 0.05)
    np.testing.assert_array_equal(full.ok, ok)
    np.testing.assert_allclose(full.position_ned_m, p, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(full.velocity_ned_m_s, v, rtol=1e-12, atol=1e-12)
    R = rot_ned_from_body(att[:, 0], att[:, 1], att[:, 2])
    np.testing.assert_allclose(full.R_ned_from_body, R, atol=1e-12)
    if same:
        assert R_const is not None  # one attitude: one rotation
    if R_const is not None:
        np.testing.assert_allclose(R, np.broadcast_to(R_const, R.shape), atol=1e-12)
    # extrapolation: beyond the newest sample the position follows its velocity
    last = samples[-1]
    after = np.array([last.time_s + 0.01, last.time_s + 0.2])
    p2, _, _, _, ok2 = interpolate_pose_parts(samples, after, 0.05)
    np.testing.assert_allclose(p2[0], last.position_ned_m + 0.01 * last.velocity_ned_m_s)
    assert ok2.tolist() == [True, False]


@given(st.floats(-math.pi, math.pi), st.floats(-1.5, 1.5), st.floats(-math.pi, math.pi))
def test_one_rotation_equals_the_stacked_one(r: float, p: float, y: float) -> None:
    stacked = rot_ned_from_body(np.array([r]), np.array([p]), np.array([y]))[0]
    np.testing.assert_allclose(rot_ned_from_body_one(r, p, y), stacked, atol=1e-15)


def test_stacked_rotations_broadcast_like_numpy() -> None:
    R = rot_ned_from_body(np.array([0.1, 0.2]), np.array(0.3), np.array([0.0, 1.0]))
    assert R.shape == (2, 3, 3)
    np.testing.assert_allclose(R[1], rot_ned_from_body_one(0.2, 0.3, 1.0), atol=1e-15)


def test_predict_many_and_the_cofactor_inverse() -> None:
    rng = np.random.default_rng(5)
    A = rng.normal(size=(7, 6, 6))
    P = A @ A.transpose(0, 2, 1) + np.eye(6)
    X = rng.normal(size=(7, 6))
    dt = rng.uniform(-0.2, 0.3, 7)
    Xp, Pp = predict_many(X, P, dt, 0.7)
    for k in range(7):
        x1, P1 = predict(X[k], P[k], float(dt[k]), 0.7)
        np.testing.assert_allclose(Xp[k], x1, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(Pp[k], P1, rtol=1e-12, atol=1e-12)
    S = Pp[:, 0:3, 0:3]
    np.testing.assert_allclose(inv_sym3(S) @ S, np.broadcast_to(np.eye(3), S.shape), atol=1e-9)


@settings(max_examples=100)
@given(st.integers(1, 5), st.integers(1, 5), st.integers(0, 2**32 - 1))
def test_assignment_shortcut_equals_the_solver(n: int, m: int, seed: int) -> None:
    """With no conflicts, the pairs found without grouping are those the solver finds."""
    rng = np.random.default_rng(seed)
    cost = rng.uniform(0.0, 30.0, (n, m))
    cost[rng.random((n, m)) < 0.3] = np.inf
    pairs = assign(cost, 16.0)
    assert pairs == sorted(_assign_dense(cost, 16.0))


def _run(seed: int) -> bytes:
    sim = SimScanner(
        _world(),
        _vehicle(True),  # type: ignore[arg-type]
        dropout_rate=0.02,
        rng=np.random.default_rng(seed),
        angles_rad=ANGLES_361.copy(),
    )
    per = Perception([ScannerMount()], PerceptionConfig(timing=BeamTimingModel(baud=500_000)))
    out = []
    for k in range(40):
        t = 0.5 + k / 37.5
        poses = sim.poses(t - 1.0, t)
        res = per.process_scan(sim.scan(t), poses)
        snap = per.snapshot(t, poses)
        out.append(
            (
                res.accepted,
                res.associations,
                [(m.center_ned_m, m.horizontal_cov_m2, m.radius_m) for m in res.measurements],
                [(tr.track_id, tr.position_ned_m, tr.covariance) for tr in snap.tracks],
            )
        )
    assert any(o[3] for o in out)  # tracks were confirmed, so the run exercised the tracker
    return pickle.dumps(out)


def test_same_input_gives_bit_identical_output() -> None:
    assert _run(3) == _run(3)
    assert _run(3) != _run(4)  # the comparison can fail: different noise, different bytes


def test_positional_constructors_are_guarded_by_the_field_order() -> None:
    """segmentation and snapshot build Measurement and TrackEstimate positionally through
    slot_setters, which refuses a field order other than the class's (the module would not
    import), and whose setters fill the right fields."""
    import dataclasses

    from companion.perception.slots import slot_setters

    @dataclasses.dataclass(frozen=True, slots=True)
    class Pair:
        a: int
        b: str

    with pytest.raises(ImportError, match="Pair"):
        slot_setters(Pair, ("b", "a"))
    with pytest.raises(ImportError):
        slot_setters(Pair, ("a",))
    set_a, set_b = slot_setters(Pair, ("a", "b"))
    p = object.__new__(Pair)
    set_a(p, 1)
    set_b(p, "x")
    assert p == Pair(1, "x")
