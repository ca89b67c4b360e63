"""escapes = "horizontal": every answer keeps the vehicle's vertical velocity (a level, fixed
scanner cannot observe heights; a climb or descent takes the obstacle out of its plane)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given
from hypothesis import strategies as st

from companion.errors import ConfigError, LocalUsageError
from companion.protection import assess, general, horizontal
from companion.protection.batch import solve_batch
from companion.protection.config import ProtectionConfig
from companion.protection.solver import (
    ObstacleEstimate,
    decide,
    decide_assessed,
    vertical_limits,
)

H = ProtectionConfig(escapes="horizontal")
D3 = ProtectionConfig()
BRUTE_YAWS = 400_000  # the brute-force scan's yaw samples around the circle

hspeed = st.floats(-8.0, 8.0, allow_nan=False)
vspeed = st.floats(-2.0, 2.0, allow_nan=False)
offset = st.floats(-4.0, 4.0, allow_nan=False)
ahead = st.floats(6.0, 35.0, allow_nan=False)
ovel = st.floats(-4.0, 4.0, allow_nan=False)
obstacle = st.tuples(ahead, offset, offset, ovel, ovel, ovel, st.floats(0.1, 1.5))


def _scene(
    v: tuple[float, float, float], obs: list[tuple[float, ...]]
) -> tuple[np.ndarray, list[ObstacleEstimate]]:
    """Obstacles placed ahead of the robot's course (so that most scenes are threats)."""
    v_r = np.array(v, dtype=np.float64)
    d = v_r / max(float(np.linalg.norm(v_r)), 1e-9)
    side = np.cross(d, [0.0, 0.0, 1.0])
    side = side / n if (n := float(np.linalg.norm(side))) > 1e-9 else np.array([0.0, 1.0, 0.0])
    up = np.cross(d, side)
    out = []
    for i, (dist, s, u, vx, vy, vz, r) in enumerate(obs):
        p = dist * d + s * side + 0.3 * u * up
        out.append(ObstacleEstimate(p, np.array([vx, vy, vz]), r, i))
    return v_r, out


def _problem(v_r: np.ndarray, found: assess.Assessment, vd: float) -> general.Problem:
    rows = found.reach_rows
    speed = float(np.linalg.norm(v_r))
    return general.Problem(
        v_r, found.pv[rows, 0].copy(), found.pv[rows, 1].copy(),
        found.table[rows, assess.SAFETY_RADIUS].copy(), (speed,), speed, speed, vd, vd, "angle",
    )  # fmt: skip


def _yaw_offset(v_r: np.ndarray, v: np.ndarray) -> float:
    a = math.atan2(v[1], v[0]) - math.atan2(v_r[1], v_r[0])
    return abs((a + math.pi) % (2.0 * math.pi) - math.pi)


def _brute(pr: general.Problem, v_r: np.ndarray) -> float | None:
    """The smallest yaw offset from the heading of a safe velocity of speed |v_r| and vertical
    speed v_r,d, by scanning BRUTE_YAWS yaws (general.safe_mask); None when none is safe."""
    speed, vd = float(np.linalg.norm(v_r)), float(pr.vd_min_m_s)
    rho = math.sqrt(max(speed * speed - vd * vd, 0.0))
    t = np.linspace(-math.pi, math.pi, BRUTE_YAWS, endpoint=False)
    t0 = math.atan2(v_r[1], v_r[0])
    cand = np.stack([rho * np.cos(t0 + t), rho * np.sin(t0 + t), np.full(t.shape, vd)], axis=1)
    ok = general.safe_mask(pr, cand)
    return float(np.abs(t[ok]).min()) if ok.any() else None


def _check(v: tuple[float, float, float], obs: list[tuple[float, ...]]) -> None:
    v_r, scene = _scene(v, obs)
    if math.hypot(v_r[0], v_r[1]) < 0.5:
        return  # (turning about the vertical needs a horizontal speed to turn)
    got, found = decide_assessed(v_r, scene, None, H)
    d3 = decide(v_r, scene, None, D3)
    if not got.threat:
        return
    v_new = np.array(got.v_new_ned_m_s)
    assert abs(v_new[2] - v_r[2]) <= 1e-9, got.reason  # the vertical velocity is kept
    assert math.isclose(float(np.linalg.norm(v_new)), float(np.linalg.norm(v_r)), rel_tol=1e-9)
    pr = _problem(v_r, found, float(v_r[2]))
    brute = _brute(pr, v_r)
    if got.feasible:
        # safe by the solver's own check and by the general solver's
        assert assess.first_clear(found, found.reach, [got.v_new_ned_m_s]) == 0
        assert general.safe_mask(pr, v_new[None, :])[0]
        # the least rotation about the vertical: as good as the brute-force scan's best, and
        # no scanned yaw closer to the heading is safe
        off = _yaw_offset(v_r, v_new)
        assert brute is not None
        step = 2.0 * math.pi / BRUTE_YAWS
        assert off <= brute + 1e-9
        assert off >= brute - step - 1e-9
        # a subset of the 3D safe set: never less rotation than the 3D answer (its general
        # search samples, so a hair's tolerance)
        if d3.feasible:
            assert got.rotation_deg >= d3.rotation_deg - 0.05
    else:
        assert brute is None  # nothing safe was missed
        assert "horizontal escape" in got.reason


@given(st.tuples(hspeed, hspeed, vspeed), st.lists(obstacle, min_size=1, max_size=3))
@example((5.0, 0.0, 0.0), [(20.0, 0.3, 0.1, -3.0, 0.0, 0.0, 0.6)])  # head-on, near level
@example((5.0, 0.0, 0.0), [(20.0, 0.0, 0.0, -3.0, 0.0, 0.0, 0.6)])  # dead ahead
@example((5.0, 0.0, 0.0), [(10.0, 0.0, 0.0, -9.0, 0.0, 0.0, 1.5)])  # faster than the robot
@example((1.0, -1.75, 0.0), [(6.0, 0.0, 3.0, 0.0, 3.0, 1.0, 1.0)])  # an answer on the edge
@example((4.0, 3.0, 1.5), [(12.0, 2.0, 0.0, 0.0, 0.0, 0.0, 1.0), (12.0, -2.0, 0.0, 0, 0, 0, 1.0)])
def test_horizontal_answers_keep_vd_are_safe_and_least(
    v: tuple[float, float, float], obs: list[tuple[float, ...]]
) -> None:
    _check(v, obs)


def test_narrow_gap_between_two_cones_is_found() -> None:
    # two static obstacles whose cones leave a gap of ~0.005 deg on one side: far
    # narrower than the uniform samples (0.18 deg); the cone boundaries bound it
    v_r = np.array([5.0, 0.0, 0.0])
    pr0 = general.Problem(
        v_r, np.array([[20.0, 0.0, 0.0]]), np.zeros((1, 3)), np.array([3.0]), (5.0,), 5.0, 5.0,
        0.0, 0.0, "angle",
    )  # fmt: skip
    edge = horizontal.least_rotation(pr0)
    assert edge is not None
    t_edge = math.atan2(edge[1], edge[0])
    # a second sphere whose cone starts 0.05 deg past that edge and blocks the rest of the side
    gap = math.radians(0.005)
    t1 = t_edge + gap + math.radians(20.0)
    p1 = 15.0 * np.array([math.cos(t1), math.sin(t1), 0.0])
    r1 = 15.0 * math.sin(math.radians(20.0) - general.ANGLE_TOL_RAD)
    pr = general.Problem(
        v_r, np.array([[20.0, 0.0, 0.0], p1]), np.zeros((2, 3)), np.array([3.0, r1]),
        (5.0,), 5.0, 5.0, 0.0, 0.0, "angle",
    )  # fmt: skip
    got = horizontal.least_rotation(pr)
    assert got is not None
    assert general.safe_mask(pr, got[None, :])[0]
    assert abs(math.atan2(got[1], got[0]) - t_edge) < 1e-9  # the gap's near edge, not beyond


def _compiled_and_reference(
    v_r: np.ndarray, scene: list[ObstacleEstimate]
) -> tuple[np.ndarray | None, np.ndarray | None, general.Problem] | None:
    """(the compiled least rotation, the numpy reference's, the problem) of a threat scene."""
    got, found = decide_assessed(v_r, scene, None, H)
    if not got.threat or found.inside:
        return None
    pr = _problem(v_r, found, float(v_r[2]))
    fast = horizontal.least_rotation_rows(found.pv, found.table, found.reach_rows, pr)
    return fast, horizontal.least_rotation(pr), pr


@given(st.tuples(hspeed, hspeed, vspeed), st.lists(obstacle, min_size=1, max_size=6))
@example((4.0, 3.0, 1.5), [(12.0, 2.0, 0.0, 0.0, 0.0, 0.0, 1.0), (12.0, -2.0, 0.0, 0, 0, 0, 1.0)])
# (CI found it: the nearer side's cone boundary is unsafe by rounding, its safe neighbour lies
# past the other side's answer; the reference once cut that neighbour off and answered 0.06 deg
# too far)
@example((3.75, 0.0, 0.0), [(9.0, 0.0, 0.0, 0.0, 0.001953125, 0.0, 1.25)])
def test_the_compiled_least_rotation_is_the_numpy_one(
    v: tuple[float, float, float], obs: list[tuple[float, ...]]
) -> None:
    v_r, scene = _scene(v, obs)
    if math.hypot(v_r[0], v_r[1]) < 0.5:
        return
    both = _compiled_and_reference(v_r, scene)
    if both is None:
        return
    fast, ref, pr = both
    assert (fast is None) == (ref is None)
    if fast is not None and ref is not None:
        assert general.safe_mask(pr, fast[None, :])[0]
        assert fast[2] == v_r[2]  # the vertical velocity kept, exactly
        # the same yaw, to far below the solver's angle tolerance
        assert abs(_yaw_offset(v_r, fast) - _yaw_offset(v_r, ref)) <= 1e-9


def test_the_compiled_least_rotation_finds_the_narrow_gap() -> None:
    # the narrow-gap scene above, through the solver (its compiled path): the gap's near edge
    v_r = np.array([5.0, 0.0, 0.0])
    one = [ObstacleEstimate(np.array([20.0, 0.0, 0.0]), np.zeros(3), 3.0 - 1.5, 0)]
    first, _ = decide_assessed(v_r, one, None, H)
    t_edge = math.atan2(first.v_new_ned_m_s[1], first.v_new_ned_m_s[0])
    gap = math.radians(0.005)
    t1 = t_edge + gap + math.radians(20.0)
    p1 = 15.0 * np.array([math.cos(t1), math.sin(t1), 0.0])
    r1 = 15.0 * math.sin(math.radians(20.0) - general.ANGLE_TOL_RAD) - 1.5
    two = [*one, ObstacleEstimate(p1, np.zeros(3), r1, 1)]
    got, _ = decide_assessed(v_r, two, None, H)
    assert got.feasible
    assert abs(math.atan2(got.v_new_ned_m_s[1], got.v_new_ned_m_s[0]) - t_edge) < 1e-9
    both = _compiled_and_reference(v_r, two)
    assert both is not None and both[0] is not None and both[1] is not None
    assert abs(_yaw_offset(v_r, both[0]) - _yaw_offset(v_r, both[1])) <= 1e-9


def test_the_compiled_circle_clearance_is_general_clearance() -> None:
    rng = np.random.default_rng(5)
    for _ in range(40):
        m = int(rng.integers(1, 8))
        vd, rho = float(rng.normal() * 0.5), float(rng.uniform(0.5, 8.0))
        speed = math.hypot(rho, vd)
        pr = general.Problem(
            np.array([rho, 0.0, vd]), rng.normal(size=(m, 3)) * 15.0, rng.normal(size=(m, 3)) * 3,
            rng.uniform(0.2, 3.0, m), (speed,), speed, speed, vd, vd, "angle",
        )  # fmt: skip
        t = rng.uniform(-math.pi, math.pi, 300)
        want = general.clearance(pr, horizontal._circle(rho, vd, t))
        np.testing.assert_allclose(horizontal.clearance_on_circle(pr, rho, vd, t), want, atol=1e-9)


@given(
    st.lists(st.tuples(ahead, offset, offset, ovel, ovel, ovel, st.floats(0.5, 12.0)),
             min_size=1, max_size=8),
    st.floats(-2.0, 2.0, allow_nan=False),
    st.lists(st.floats(0.0, 10.0, allow_nan=False), min_size=1, max_size=3),
)  # fmt: skip
@example([(8.0, 0.0, 0.0, -3.0, 0.0, 0.0, 12.0)], 0.5, [0.4])  # |v_d| above every speed
def test_the_compiled_escape_is_the_numpy_one(
    obs: list[tuple[float, ...]], vd: float, speeds: list[float]
) -> None:
    # any scene (obstacles all around, large radii: mostly no safe yaw, the robot often
    # inside), paper and speed modes' speed sets: the same velocity, bit for bit
    p = np.array([[d * math.cos(s), d * math.sin(s), u] for d, s, u, *_ in obs])
    vo = np.array([o[3:6] for o in obs], dtype=np.float64)
    r = np.array([o[6] for o in obs], dtype=np.float64)
    v = np.array([max(speeds), 0.0, vd])
    pr = general.Problem(
        v, p, vo, r, tuple(speeds), min(speeds), max(speeds), vd, vd, "angle"
    )  # fmt: skip
    fast, ref = horizontal.escape(pr), horizontal.escape_numpy(pr)
    assert np.array_equal(fast, ref), (fast, ref)
    assert fast[2] == vd or not any(vd * vd <= s * s for s in speeds)


def test_boundary_yaws_are_where_the_cone_test_flips() -> None:
    rng = np.random.default_rng(3)
    for _ in range(50):
        p = rng.normal(size=(1, 3)) * [10.0, 10.0, 1.0]
        vo = rng.normal(size=(1, 3)) * 3.0
        r = np.array([0.5 + 0.4 * float(np.linalg.norm(p))])  # wide cones: arcs to find
        vd, rho = float(rng.normal() * 0.5), 5.0
        speed = math.hypot(rho, vd)
        pr = general.Problem(
            np.array([rho, 0.0, vd]), p, vo, r, (speed,), speed, speed, vd, vd, "angle"
        )
        t = np.linspace(-math.pi, math.pi, 20001)
        ok = general.safe_mask(pr, horizontal._circle(rho, vd, t))
        flips = t[np.flatnonzero(ok[1:] != ok[:-1])]
        yaws = horizontal.boundary_yaws(pr, rho, vd)
        for f in flips:  # every flip of the test lies at a computed boundary
            dist = np.abs((yaws - f + math.pi) % (2.0 * math.pi) - math.pi)
            assert dist.min() <= 2.0 * (t[1] - t[0])


def _head_on_scene() -> tuple[np.ndarray, list[ObstacleEstimate]]:
    return np.array([5.0, 0.0, 0.0]), [
        ObstacleEstimate(np.array([20.0, 0.3, 0.1]), np.array([-3.0, 0.0, 0.0]), 0.6, 1)
    ]


def test_head_on_turns_about_the_vertical_where_3d_descends() -> None:
    v_r, scene = _head_on_scene()
    d3 = decide(v_r, scene, 10.0, D3)
    dh = decide(v_r, scene, 10.0, H)
    assert d3.feasible and dh.feasible
    assert abs(d3.v_new_ned_m_s[2]) > 0.1  # the 3D least rotation leaves the plane
    assert dh.v_new_ned_m_s[2] == 0.0
    assert dh.rotation_deg >= d3.rotation_deg
    assert "vertical speed kept" in dh.reason


def test_floor_limit_wins_over_keeping_the_descent() -> None:
    # descending at 1 m/s, 2 m above a 1 m floor with a 5 s horizon: at most 0.2 m/s down
    v_r = np.array([5.0, 0.0, 1.0])
    scene = [ObstacleEstimate(np.array([15.0, 0.2, 3.0]), np.array([-3.0, 0.0, 0.0]), 0.6, 1)]
    d = decide(v_r, scene, 2.0, H)
    assert d.threat
    _, vd_max = vertical_limits(2.0, H)
    assert vd_max == pytest.approx(0.2)
    assert d.v_new_ned_m_s[2] == pytest.approx(vd_max, abs=1e-12)
    assert "floor limit wins" in d.reason and "1.000 -> 0.200" in d.reason
    assert math.isclose(float(np.linalg.norm(d.v_new_ned_m_s)), float(np.linalg.norm(v_r)))


def test_ceiling_limit_wins_over_keeping_the_climb() -> None:
    cfg = ProtectionConfig(escapes="horizontal", ceiling_m=20.0)
    v_r = np.array([5.0, 0.0, -1.0])  # climbing at 1 m/s, 19 m up: at most 0.2 m/s up
    scene = [ObstacleEstimate(np.array([15.0, 0.2, -3.0]), np.array([-3.0, 0.0, 0.0]), 0.6, 1)]
    d = decide(v_r, scene, 19.0, cfg)
    assert d.threat
    assert d.v_new_ned_m_s[2] == pytest.approx(-0.2, abs=1e-12)
    assert "ceiling limit wins" in d.reason


def test_escape_when_nothing_is_safe_stays_horizontal() -> None:
    # an obstacle much faster than the robot, head-on and wide: no yaw clears it
    v_r = np.array([3.0, 0.0, 0.4])
    scene = [ObstacleEstimate(np.array([12.0, 0.0, 0.0]), np.array([-10.0, 0.0, 0.0]), 4.0, 1)]
    dh = decide(v_r, scene, None, H)
    assert dh.threat and not dh.feasible
    assert dh.v_new_ned_m_s[2] == 0.4
    assert "horizontal escape" in dh.reason
    assert math.isclose(float(np.linalg.norm(dh.v_new_ned_m_s)), float(np.linalg.norm(v_r)))
    # the escape maximises the clearance over the circle: no yaw does better by more than
    # the zoom's resolution
    pr = general.Problem(
        v_r, np.array([[12.0, 0.0, 0.0]]), np.array([[-10.0, 0.0, 0.0]]), np.array([5.5]),
        (3.0,), 3.0, 3.0, 0.4, 0.4, "angle",
    )  # fmt: skip
    rho = math.hypot(3.0, 0.0)
    ring = horizontal._circle(rho, 0.4, np.linspace(-math.pi, math.pi, 100001))
    best = float(general.clearance(pr, ring).max())
    assert float(general.clearance(pr, dh.v_new_ned_m_s[None, :])[0]) >= best - 1e-6


def test_inside_a_safety_sphere_escapes_horizontally() -> None:
    v_r = np.array([5.0, 0.0, 0.0])
    scene = [ObstacleEstimate(np.array([1.0, 0.5, 0.0]), np.array([0.0, 0.0, 0.0]), 0.6, 1)]
    d = decide(v_r, scene, None, H)
    assert d.threat and not d.feasible
    assert d.v_new_ned_m_s[2] == 0.0
    assert "already inside the safety radius of obstacle(s) 0" in d.reason
    assert d.v_new_ned_m_s[0] < 0.0  # away from the obstacle ahead


def test_warm_hint_and_several_obstacles_stay_horizontal() -> None:
    # the daemon passes each scan's hint on: the warm paths are 3D and must not be taken
    v_r = np.array([5.0, 0.0, 0.3])
    scene = [
        ObstacleEstimate(np.array([20.0, 0.3, 0.0]), np.array([-3.0, 0.0, 0.0]), 0.6, 1),
        ObstacleEstimate(np.array([18.0, -4.0, 0.5]), np.array([-2.0, 1.0, 0.0]), 0.6, 2),
    ]
    d = decide(v_r, scene, 30.0, H)
    for _ in range(5):
        d = decide(v_r, scene, 30.0, H, hint=d.hint, defer_global=True)
        assert d.v_new_ned_m_s[2] == 0.3
        assert not d.global_due


def test_speed_mode_horizontal_keeps_vd_and_is_safe() -> None:
    cfg = ProtectionConfig(escapes="horizontal", mode="speed")
    v_r = np.array([5.0, 0.0, 0.5])
    scene = [ObstacleEstimate(np.array([20.0, 0.3, 0.0]), np.array([-3.0, 0.0, 0.0]), 0.6, 1)]
    got, found = decide_assessed(v_r, scene, None, cfg)
    assert got.threat and got.feasible
    v = np.array(got.v_new_ned_m_s)
    assert v[2] == 0.5
    assert assess.first_clear(found, found.reach, [got.v_new_ned_m_s]) == 0
    d3 = decide(v_r, scene, None, ProtectionConfig(mode="speed"))
    # the smallest velocity change in the plane: no less than the 3D one
    assert float(np.linalg.norm(v - v_r)) >= float(np.linalg.norm(d3.v_new_ned_m_s - v_r)) - 1e-3


def test_setting_is_validated_with_its_key() -> None:
    with pytest.raises(ConfigError, match=r"escapes must be one of 3d, horizontal, got 'auto'"):
        ProtectionConfig(escapes="auto")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"escapes = 'horizontal' needs tangent"):
        ProtectionConfig(escapes="horizontal", tangent="plane")
    with pytest.raises(ConfigError, match=r"escapes must be a string"):
        ProtectionConfig.from_mapping({"escapes": 3})
    assert ProtectionConfig.from_mapping({"escapes": "horizontal"}).escapes == "horizontal"
    assert ProtectionConfig().escapes == "3d"


def test_batch_refuses_horizontal() -> None:
    with pytest.raises(LocalUsageError, match="escapes = 'horizontal'"):
        solve_batch(np.zeros((1, 3)) + 10.0, np.ones((1, 3)), np.zeros((1, 3)), 1.0, H)
