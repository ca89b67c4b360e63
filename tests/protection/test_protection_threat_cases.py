"""Closest approach, collision area and time to contact."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import example, given
from hypothesis import strategies as st

from companion.protection import assess
from companion.protection.config import ProtectionConfig
from companion.protection.solver import ObstacleEstimate
from companion.protection.threat import (
    closest_approach,
    in_collision_area,
    miss_distance,
    time_to_contact,
)

f = st.floats(-50, 50, allow_nan=False)


def test_head_on_numbers() -> None:
    p = np.array([20.0, 1.0, 0.0])
    w = np.array([-4.0, 0.0, 0.0])
    t, d = closest_approach(p, w)
    assert float(t) == 5.0 and math.isclose(float(d), 1.0)
    # inside a 2 m radius only if the horizon reaches 5 s
    assert bool(in_collision_area(p, w, 2.0, 6.0))
    assert not bool(in_collision_area(p, w, 2.0, 4.0))
    has, tc = time_to_contact(p, w, 2.0)
    assert bool(has) and math.isclose(float(tc), (20.0 - math.sqrt(3.0)) / 4.0)


def test_receding_still_and_inside() -> None:
    t, d = closest_approach(np.array([10.0, 0, 0]), np.array([1.0, 0, 0]))
    assert float(t) == 0.0 and float(d) == 10.0
    t, d = closest_approach(np.array([10.0, 0, 0]), np.zeros(3))
    assert float(t) == 0.0 and float(d) == 10.0
    has, tc = time_to_contact(np.array([0.5, 0, 0]), np.zeros(3), 1.0)
    assert bool(has) and float(tc) == 0.0
    assert bool(in_collision_area(np.zeros(3), np.zeros(3), 1.0, 1.0))
    assert float(miss_distance(np.zeros(3), np.zeros(3))) == 0.0


def test_arrays_broadcast() -> None:
    p = np.array([[20.0, 1.0, 0.0], [10.0, 0.0, 0.0]])
    w = np.array([[-4.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    t, d = closest_approach(p, w, 10.0)
    assert t.shape == (2,) and np.allclose(d, [1.0, 10.0])


@given(st.tuples(f, f, f), st.tuples(f, f, f), st.floats(0.1, 10), st.floats(0.1, 10))
@example((4.8042499867750445e-08, 4.8042499867750445e-08, 6.0), (0.0, 0.0, 0.0), 6.0, 1.0)
def test_assess_kernel_matches_arrays(
    p: tuple[float, float, float], w: tuple[float, float, float], r: float, h: float
) -> None:
    # the solver's compiled assessment against the numpy formulas of this module: the robot
    # at rest, so w is the obstacle's velocity; the safety radius r is all obstacle radius
    cfg = ProtectionConfig(robot_radius_m=0.0, margin_m=0.0, horizon_s=h)
    got = assess.assess([ObstacleEstimate(np.array(p), np.array(w), r)], (0.0, 0.0, 0.0), cfg)
    row = got.table[0].tolist()
    t, d = closest_approach(np.array(p), np.array(w))
    _, dh = closest_approach(np.array(p), np.array(w), h)
    has, tc = time_to_contact(np.array(p), np.array(w), r)
    assert math.isclose(row[assess.T_CPA], float(t), rel_tol=1e-9, abs_tol=1e-9)
    assert math.isclose(row[assess.D_CPA], float(d), rel_tol=1e-7, abs_tol=1e-6)
    # On the safety sphere now, or grazing it, to rounding: inside or not, contact or not, is
    # the sign of |p|² - r² or of the discriminant, the last bit of sums the two paths add in
    # another order (p = (4.8e-8, 4.8e-8, 6), r = 6: each 2.3e-15 added to 36 alone is below
    # half its ulp and lost, the two summed first are not). The 1e-6 m of the threat's below.
    if min(abs(float(np.linalg.norm(p)) - r), abs(float(d) - r)) > 1e-6:
        assert bool(row[assess.HAS_CONTACT]) == bool(has)
        assert math.isclose(row[assess.T_CONTACT], float(tc), rel_tol=1e-9, abs_tol=1e-9)
    assert row[assess.SAFETY_RADIUS] == r
    assert math.isclose(row[assess.P_NORM], float(np.linalg.norm(p)), rel_tol=1e-12)
    assert math.isclose(row[assess.V_NORM], float(np.linalg.norm(w)), rel_tol=1e-12)
    if abs(float(dh) - r) > 1e-6:
        assert bool(row[assess.THREAT]) == bool(float(dh) < r)
        assert got.hot == ([0] if float(dh) < r else [])
    assert got.d_min_m == row[assess.D_CPA] and got.least_clearance == 0
