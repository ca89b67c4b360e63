"""World.separations (a compiled kernel) against the plain numpy formulas, obstacle by obstacle."""

from __future__ import annotations

import math

import numpy as np
import pytest
from geometry_reference import point_box_signed_distance

from sitl_mock.world import Box, Motion, Sphere, World


def _reference(world: World, p: np.ndarray, radius_m: float, t: float) -> np.ndarray:
    out = []
    for ob in world.obstacles:
        c = ob.motion.position_ned_m(t)
        if isinstance(ob, Sphere):
            out.append(float(np.linalg.norm(p - c)) - ob.radius_m - radius_m)
        else:
            sd = point_box_signed_distance(p, c, ob.half_extents_m, np.asarray(ob.yaw_rad))
            out.append(float(sd) - radius_m)
    return np.array(out)


def _world(rng: np.random.Generator) -> World:
    obs: list[Sphere | Box] = []
    for i in range(int(rng.integers(0, 5))):
        motion = Motion.constant(rng.uniform(-20, 20, 3), rng.uniform(-5, 5, 3))
        obs.append(Sphere(f"s{i}", float(rng.uniform(0.2, 3.0)), motion))
    for i in range(int(rng.integers(0, 3))):
        wp = np.column_stack([[0.0, 1.0, 2.0], rng.uniform(-20, 20, (3, 3))])
        obs.append(Sphere(f"w{i}", float(rng.uniform(0.3, 2.0)), Motion.waypoints(wp)))
    for i in range(int(rng.integers(0, 4))):
        yaw = float(rng.uniform(-3, 3)) if i % 2 else 0.0
        motion = Motion.constant(rng.uniform(-20, 20, 3), rng.uniform(-2, 2, 3))
        box_or_wp = Box(f"b{i}", rng.uniform(0.3, 4.0, 3), motion, yaw)
        obs.append(box_or_wp)
    return World(tuple(obs))


@pytest.mark.parametrize("seed", range(20))
def test_separations_match_the_numpy_formulas(seed: int) -> None:
    rng = np.random.default_rng(seed)
    world = _world(rng)
    for _ in range(20):
        t = float(rng.uniform(-0.5, 3.0))
        p = rng.uniform(-20, 20, 3)
        radius = float(rng.uniform(0.0, 1.0))
        got = world.separations(p, radius, t)
        ref = _reference(world, p, radius, t)
        assert got.shape == (len(world.obstacles),)
        assert np.allclose(got, ref, rtol=0.0, atol=1e-12)


def test_separations_edge_cases() -> None:
    assert World(()).separations([0.0, 0.0, 0.0], 0.5, 0.0).shape == (0,)
    assert World(()).min_separation([0.0, 0.0, 0.0], 0.5, 0.0) == math.inf
    inside = Box("b", np.array([2.0, 1.0, 1.0]), Motion.constant([0.0, 0.0, -5.0]), 0.0)
    ball = Sphere("s", 1.0, Motion.constant([10.0, 0.0, -5.0], [-1.0, 0.0, 0.0]))
    world = World((inside, ball))
    seps = world.separations(np.array([0.5, 0.0, -5.0]), 0.25, 2.0)
    assert seps[0] == pytest.approx(-1.0 - 0.25)  # 1 m deep (to the y faces), minus the radius
    assert seps[1] == pytest.approx(8.0 - 0.5 - 1.0 - 0.25)  # the ball's center at n = 8
    nearest = world.nearest_obstacle([0.5, 0.0, -5.0], 0.25, 2.0)
    assert nearest is not None and nearest[0] == "b" and nearest[1] == pytest.approx(-1.25)
    # NaN in the point propagates (no exception, as in numpy)
    assert np.all(np.isnan(world.separations([math.nan, 0.0, 0.0], 0.0, 0.0)))
