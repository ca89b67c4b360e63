"""The paper's chain (1)-(14) on an encounter whose numbers can be followed by hand.

Geometry (NED, metres, m/s), all in the horizontal plane so the paper's coplanarity holds:

    robot     ^R V = (5, 0, 0)             V_R = 5, flying north
    obstacle  ^o V = (0, 3, 0)             V_o = 3, flying east
    relative  ΔV_{O→R} = ^o V - ^R V = (-5, 3, 0),  V_Δv = sqrt(34) = 5.830952
    position  p = (10 cos 30°, -10 sin 30°, 0) = (8.660254, -5, 0),  |p| = 10
    safety radius R = 5, so the cone half-angle is alpha = asin(5/10) = 30°.

Closest approach now: t* = -p·w/|w|² = (43.30127 + 15)/34 = 1.714743 s, and
p + w t* = (8.660254 - 8.573716, -5 + 5.144230, 0) = (0.086538, 0.144230, 0): d* = 0.168199 m,
well inside R: a threat.

Wanted relative velocity along the tangent u = (-1, 0, 0) (30° from the axis a = -p/|p| =
(-0.866025, 0.5, 0), the in-plane tangent on the robot's heading side).
z = angle(^o V, u) = 90°, so cos z = 0, sin z = 1:
    (2) corrected: V_Δ = V_o cos z + sqrt(V_R² - V_o² sin² z) = 0 + sqrt(25 - 9) = 4
    (2) as printed: sqrt(V_o² (cos 2z - 1) + V_R²) = sqrt(9 (-1 - 1) + 25) = sqrt(7) = 2.645751
    (3): ^R V_want = ^o V - V_Δ u = (0, 3, 0) + (4, 0, 0) = (4, 3, 0), |.| = 5 (speed kept)
Robot frame = NED here (x north, y east, z down).
    (4)-(5): x = V_R - V_Δ cos θ_Δ cos φ_Δ + V_Δv cos θ_Δv cos φ_Δv = 5 + 4 - 5 = 4,
             y = 3 - 0 = 3, so θ_v = atan2(3, 4) = 36.869898°, φ_v = 0.
    (8): k = (0, -sin φ_Δv, sin θ_Δv cos φ_Δv) = (0, 0, 3/5.830952) = (0, 0, 0.514496):
         not a unit vector; normalised (0, 0, 1).
    (10): dφ = acos(4/5) = 36.869898°.
    (11)-(12): J = [[0.8, -0.6, 0], [0.6, 0.8, 0], [0, 0, 1]], J (5, 0, 0) = (4, 3, 0).
    (13): Δv = (4, 3, 0) - (5, 0, 0) = (-1, 3, 0); over tau = 0.5 s that is (-2, 6, 0), 6.324555
          m/s², bounded to 5 m/s²: (-1.581139, 4.743416, 0).
    (14): F = m a with m = 1.5 kg: (-2.371708, 7.115125, 0) N.
New relative velocity (-4, 0, 0) = 4 u passes at |p| sin 30° = 5 = R, at t = 8.660254·4/16 =
2.165064 s.
"""

from __future__ import annotations

import math

import numpy as np

from companion.protection import paper
from companion.protection.config import ProtectionConfig
from companion.protection.solver import ObstacleEstimate, decide
from companion.protection.threat import closest_approach

P = np.array([10 * math.cos(math.radians(30)), -5.0, 0.0])
V_R = np.array([5.0, 0.0, 0.0])
V_O = np.array([0.0, 3.0, 0.0])
U = np.array([-1.0, 0.0, 0.0])


def test_threat_numbers() -> None:
    t, d = closest_approach(P, V_O - V_R)
    assert math.isclose(float(t), 1.714743, abs_tol=1e-6)
    assert math.isclose(float(d), 0.168199, abs_tol=1e-6)


def test_eq2_corrected_and_as_printed() -> None:
    vd, ok = paper.v_delta_eq2(V_O, U, 5.0)
    assert ok and math.isclose(vd, 4.0, abs_tol=1e-12)
    printed = paper.v_delta_as_printed(V_O, U, 5.0)
    assert math.isclose(printed, math.sqrt(7.0), abs_tol=1e-12)
    # only the corrected root satisfies (1): V_o² + V_Δ² - 2 V_o V_Δ cos z = V_R²
    for value, satisfies in ((vd, True), (printed, False)):
        lhs = 9.0 + value**2 - 2 * 3.0 * value * 0.0
        assert math.isclose(lhs, 25.0, abs_tol=1e-9) is satisfies


def test_chain_equation_by_equation() -> None:
    s = paper.paper_chain(P, V_R, V_O, 5.0, u=U)
    assert np.allclose(s.v_want_ned_m_s, [4.0, 3.0, 0.0], atol=1e-12)
    assert math.isclose(math.degrees(s.theta_v_rad), 36.869898, abs_tol=1e-6)
    assert math.isclose(s.phi_v_rad, 0.0, abs_tol=1e-12)
    assert np.allclose(s.axis_robot, [0.0, 0.0, 1.0], atol=1e-12)
    assert math.isclose(math.degrees(s.dphi_rad), 36.869898, abs_tol=1e-6)
    assert np.allclose(
        s.j_robot, np.array([[0.8, -0.6, 0.0], [0.6, 0.8, 0.0], [0.0, 0.0, 1.0]]), atol=1e-12
    )
    assert np.allclose(s.v_want_eq12_ned_m_s, [4.0, 3.0, 0.0], atol=1e-12)
    assert s.discrepancy_deg < 1e-6
    # (8) as printed is not a unit vector
    printed_k = np.array([0.0, 0.0, 3.0 / math.sqrt(34.0)])
    assert math.isclose(float(np.linalg.norm(printed_k)), 0.514496, abs_tol=1e-6)


def test_eq13_eq14_and_the_new_miss_distance() -> None:
    dv = paper.velocity_change_eq13(np.array([4.0, 3.0, 0.0]), V_R)
    assert np.allclose(dv, [-1.0, 3.0, 0.0])
    a = paper.command_accel_m_s2(dv, 0.5, 5.0)
    assert np.allclose(a, [-1.581139, 4.743416, 0.0], atol=1e-6)
    assert np.allclose(paper.force_eq14(1.5, a), [-2.371708, 7.115125, 0.0], atol=1e-6)
    t, d = closest_approach(P, V_O - np.array([4.0, 3.0, 0.0]))
    assert math.isclose(float(d), 5.0, abs_tol=1e-12)
    assert math.isclose(float(t), 2.165064, abs_tol=1e-6)


def test_the_fast_way_beats_the_plane_here() -> None:
    """Out of the plane a smaller turn exists: 34.15° against the in-plane 36.87°."""
    cfg = ProtectionConfig(robot_radius_m=0.0, margin_m=0.0)
    d = decide(V_R, [ObstacleEstimate(P, V_O, 5.0)], None, cfg)
    assert d.threat and d.feasible
    assert math.isclose(d.d_cpa_new_m, 5.0, rel_tol=1e-9)
    assert d.rotation_deg < 36.869898 - 2.0
    assert math.isclose(float(np.linalg.norm(d.v_new_ned_m_s)), 5.0, rel_tol=1e-12)
    print(f"least rotation {d.rotation_deg:.3f} deg, in-plane tangent 36.870 deg")
