"""Ray casting and truth queries of the simulated world against known geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest
from geometry_reference import point_box_signed_distance
from hypothesis import given
from hypothesis import strategies as st

from sitl_mock.world import Box, Motion, Sphere, World, box, sphere
from sitl_mock.world.geometry import rotation_zyx

EPS = 1e-12


def test_sphere_ahead_exact() -> None:
    w = World((sphere("s", 1.5, [20.0, 0.0, 0.0]),), ground_down_m=None)
    r = w.raycast([0.0, 0.0, 0.0], [[1.0, 0.0, 0.0]], 0.0)
    assert r[0] == pytest.approx(18.5, abs=EPS)


def test_sphere_off_axis_chord_exact() -> None:
    # A ray passing at lateral offset b from the center hits at sqrt(d^2) - sqrt(r^2 - b^2).
    w = World((sphere("s", 2.0, [30.0, 1.2, 0.0]),), ground_down_m=None)
    r = w.raycast(np.zeros(3), np.array([[1.0, 0.0, 0.0]]), 0.0)
    assert r[0] == pytest.approx(30.0 - math.sqrt(4.0 - 1.44), abs=1e-12)


def test_small_far_sphere_float_precision() -> None:
    # Cancellation-prone case: radius 1 cm at 70 m.
    w = World((sphere("s", 0.01, [70.0, 0.0, 0.0]),), ground_down_m=None)
    assert w.raycast(np.zeros(3), [[1.0, 0.0, 0.0]], 0.0)[0] == pytest.approx(69.99, abs=1e-12)


def test_ray_from_inside_sphere_reports_exit() -> None:
    w = World((sphere("s", 3.0, [1.0, 0.0, 0.0]),), ground_down_m=None)
    assert w.raycast(np.zeros(3), [[1.0, 0.0, 0.0]], 0.0)[0] == pytest.approx(4.0, abs=EPS)
    assert w.raycast(np.zeros(3), [[-1.0, 0.0, 0.0]], 0.0)[0] == pytest.approx(2.0, abs=EPS)


def test_miss_is_inf_and_behind_is_ignored() -> None:
    w = World((sphere("s", 1.0, [-10.0, 0.0, 0.0]),), ground_down_m=None)
    r = w.raycast(np.zeros(3), [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]], 0.0)
    assert np.isinf(r[0]) and np.isinf(r[1])
    assert r[2] == pytest.approx(9.0, abs=EPS)


def test_box_faces_exact() -> None:
    w = World((box("b", [2.0, 4.0, 6.0], [10.0, 0.0, 0.0]),), ground_down_m=None)
    dirs = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]
    r = w.raycast([10.0, -10.0, 0.0], dirs, 0.0)
    assert np.isinf(r[0])  # passes beside the box
    assert r[1] == pytest.approx(8.0, abs=EPS)  # east face at e = -2
    r2 = w.raycast([0.0, 0.0, 0.0], [[1.0, 0.0, 0.0]], 0.0)
    assert r2[0] == pytest.approx(9.0, abs=EPS)
    r3 = w.raycast([10.0, 0.0, -20.0], [[0.0, 0.0, 1.0]], 0.0)  # from above: top at d = -3
    assert r3[0] == pytest.approx(17.0, abs=EPS)


def test_box_diagonal_ray_exact() -> None:
    w = World((box("b", [2.0, 2.0, 2.0], [10.0, 10.0, 0.0]),), ground_down_m=None)
    d = np.array([[1.0, 1.0, 0.0]]) / math.sqrt(2.0)
    assert w.raycast(np.zeros(3), d, 0.0)[0] == pytest.approx(9.0 * math.sqrt(2.0), abs=1e-12)


def test_yawed_box_exact() -> None:
    # A 2 m cube yawed by 45 degrees presents an edge: the nearest point is sqrt(2) from center.
    ob = Box("b", np.array([1.0, 1.0, 1.0]), Motion.constant([10.0, 0.0, 0.0]), math.pi / 4)
    w = World((ob,), ground_down_m=None)
    assert w.raycast(np.zeros(3), [[1.0, 0.0, 0.0]], 0.0)[0] == pytest.approx(
        10.0 - math.sqrt(2.0), abs=1e-12
    )


def test_ground_plane_exact() -> None:
    w = World((), ground_down_m=0.0)
    # From 10 m up, 30 degrees below the horizon: range = 10 / sin 30.
    a = math.radians(30.0)
    r = w.raycast([0.0, 0.0, -10.0], [[math.cos(a), 0.0, math.sin(a)], [1.0, 0.0, 0.0]], 0.0)
    assert r[0] == pytest.approx(20.0, abs=1e-12)
    assert np.isinf(r[1])


def test_nearest_surface_wins_and_hits_say_which() -> None:
    w = World(
        (sphere("far", 1.0, [30.0, 0.0, 0.0]), box("near", [1.0, 1.0, 1.0], [10.0, 0.0, 0.0])),
        ground_down_m=5.0,
    )
    hits = w.raycast_hits(np.zeros(3), [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]], 0.0)
    assert hits.ranges_m[0] == pytest.approx(9.5, abs=EPS)
    assert list(hits.object_index) == [1, 2, -1]  # box, ground (= len(obstacles)), nothing


def test_max_range_caps() -> None:
    w = World((sphere("s", 1.0, [100.0, 0.0, 0.0]),), ground_down_m=None, max_range_m=80.0)
    assert np.isinf(w.raycast(np.zeros(3), [[1.0, 0.0, 0.0]], 0.0)[0])


def test_directions_are_normalised() -> None:
    w = World((sphere("s", 1.0, [10.0, 0.0, 0.0]),), ground_down_m=None)
    assert w.raycast(np.zeros(3), [[5.0, 0.0, 0.0]], 0.0)[0] == pytest.approx(9.0, abs=EPS)


def test_per_ray_times_see_a_moving_sphere_where_it_is() -> None:
    w = World((sphere("s", 0.5, [20.0, 0.0, 0.0], [-10.0, 0.0, 0.0]),), ground_down_m=None)
    d = np.array([[1.0, 0.0, 0.0]] * 3)
    r = w.raycast(np.zeros(3), d, np.array([0.0, 0.5, 1.0]))
    np.testing.assert_allclose(r, [19.5, 14.5, 9.5], atol=1e-12)


def test_waypoint_motion_interpolates_and_holds() -> None:
    m = Motion.waypoints([[1.0, 0.0, 0.0, 0.0], [3.0, 10.0, 0.0, -4.0]])
    np.testing.assert_allclose(m.position_ned_m(0.0), [0.0, 0.0, 0.0])
    np.testing.assert_allclose(m.position_ned_m(2.0), [5.0, 0.0, -2.0])
    np.testing.assert_allclose(m.position_ned_m(9.0), [10.0, 0.0, -4.0])
    np.testing.assert_allclose(m.velocity_at_ned_m_s(2.0), [5.0, 0.0, -2.0])
    np.testing.assert_allclose(m.velocity_at_ned_m_s(5.0), [0.0, 0.0, 0.0])
    w = World((Sphere("wp", 1.0, m),), ground_down_m=None)
    # From (0, 0, 10) looking up: at t = 0 the sphere sits at the origin, at t = 9 it is gone.
    up = [[0.0, 0.0, -1.0], [0.0, 0.0, -1.0]]
    r = w.raycast([0.0, 0.0, 10.0], up, [0.0, 9.0])
    assert r[0] == pytest.approx(9.0, abs=1e-12)
    assert np.isinf(r[1])


def test_obstacle_states_truth() -> None:
    w = World(
        (
            sphere("ball", 0.6, [60.0, 0.0, -10.0], [-5.0, 0.0, 0.0]),
            box("block", [2.0, 4.0, 4.0], [35.0, 0.0, -10.0]),
        )
    )
    s = w.obstacle_states(2.0)
    assert [o.name for o in s] == ["ball", "block"]
    np.testing.assert_allclose(s[0].center_ned_m, [50.0, 0.0, -10.0])
    np.testing.assert_allclose(s[0].velocity_ned_m_s, [-5.0, 0.0, 0.0])
    assert s[0].shape == "sphere" and s[0].radius_m == 0.6
    assert s[1].shape == "box" and s[1].half_extents_m is not None
    np.testing.assert_allclose(s[1].half_extents_m, [1.0, 2.0, 2.0])


def test_min_separation_surface_to_surface() -> None:
    w = World(
        (sphere("s", 1.0, [10.0, 0.0, 0.0]), box("b", [2.0, 2.0, 2.0], [0.0, 20.0, 0.0])),
        ground_down_m=3.0,
    )
    assert w.min_separation([0.0, 0.0, 0.0], 0.5, 0.0) == pytest.approx(8.5)
    assert w.separations([0.0, 0.0, 0.0], 0.5, 0.0)[1] == pytest.approx(18.5)
    assert w.min_separation([0.0, 0.0, 0.0], 0.5, 0.0, include_ground=True) == pytest.approx(2.5)
    assert w.min_separation([9.5, 0.0, 0.0], 0.5, 0.0) == pytest.approx(-1.0)  # overlap
    # Inside the box: negative by the depth to the nearest face.
    assert w.separations([0.0, 20.5, 0.0], 0.0, 0.0)[1] == pytest.approx(-0.5)
    assert w.nearest_obstacle([0.0, 0.0, 0.0], 0.5, 0.0) == ("s", pytest.approx(8.5))
    assert World(()).min_separation([0.0, 0.0, 0.0], 1.0, 0.0) == math.inf


@given(
    center=st.tuples(*[st.floats(-50, 50)] * 3),
    radius=st.floats(0.05, 5.0),
    origin=st.tuples(*[st.floats(-50, 50)] * 3),
)
def test_property_ray_to_sphere_center(
    center: tuple[float, float, float], radius: float, origin: tuple[float, float, float]
) -> None:
    c, o = np.array(center), np.array(origin)
    dist = float(np.linalg.norm(c - o))
    if dist <= radius + 1e-3 or dist - radius > 79.0:
        return
    w = World((sphere("s", radius, c),), ground_down_m=None)
    r = w.raycast(o, (c - o)[None, :], 0.0)[0]
    assert r == pytest.approx(dist - radius, rel=1e-12, abs=1e-9)


@given(
    half=st.tuples(*[st.floats(0.1, 5.0)] * 3),
    yaw=st.floats(-math.pi, math.pi),
    direction=st.tuples(*[st.floats(-1, 1)] * 3),
)
def test_property_box_hit_lies_on_the_surface(
    half: tuple[float, float, float], yaw: float, direction: tuple[float, float, float]
) -> None:
    d = np.array(direction)
    if np.linalg.norm(d) < 1e-3:
        return
    d = d / np.linalg.norm(d)
    center = np.array([0.0, 0.0, 0.0])
    origin = -20.0 * d  # outside, looking through the center: must hit
    ob = Box("b", np.array(half), Motion.constant(center), yaw)
    r = World((ob,), ground_down_m=None).raycast(origin, d[None, :], 0.0)[0]
    assert np.isfinite(r)
    p = origin + r * d
    sd = point_box_signed_distance(p, center, np.array(half), np.asarray(yaw))
    assert abs(float(sd)) < 1e-9
    before = origin + (r - 1e-3) * d
    assert float(point_box_signed_distance(before, center, np.array(half), np.asarray(yaw))) > 0


def test_rotation_zyx_is_aerospace_convention() -> None:
    # Yaw 90 deg: body x (forward) points east.
    np.testing.assert_allclose(
        rotation_zyx(0.0, 0.0, math.pi / 2) @ [1, 0, 0], [0, 1, 0], atol=1e-15
    )
    # Pitch up 90 deg: body x points up (-down).
    np.testing.assert_allclose(
        rotation_zyx(0.0, math.pi / 2, 0.0) @ [1, 0, 0], [0, 0, -1], atol=1e-15
    )
