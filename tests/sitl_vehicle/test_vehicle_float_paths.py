"""The simulator's plain-float paths are the same equations as their numpy 3-vector forms.

attitude_from_accel, ScannerMount.pose_from_sample and the constant-velocity Motion at one
instant are written out in floats (once per step / three times a scan); they agree with the
matrix forms to rounding, and Flight.pose_at's look at the newest steps brackets a time as the
bisection over the whole history does.
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.types import PoseSample
from sitl_mock.autopilot.dynamics import GRAVITY_M_S2, attitude_from_accel, rot_z
from sitl_mock.autopilot.flight import _RECENT_STEPS, Flight
from sitl_mock.autopilot.personality import PX4
from sitl_mock.autopilot.vehicle import MissionLeg, VehicleConfig
from sitl_mock.world.geometry import rotation_zyx
from sitl_mock.world.motion import Motion
from sitl_mock.world.mount import MountedPoseFn, ScannerMount

finite = st.floats(min_value=-20.0, max_value=20.0, allow_nan=False)
angle = st.floats(min_value=-3.2, max_value=3.2)


def _attitude_reference(accel: np.ndarray, yaw_rad: float) -> tuple[float, float]:
    thrust = accel - np.array([0.0, 0.0, GRAVITY_M_S2])
    norm = float(np.linalg.norm(thrust))
    if norm < 1e-6:
        return 0.0, 0.0
    z_yaw = rot_z(yaw_rad).T @ (-thrust / norm)
    roll = math.asin(max(-1.0, min(1.0, -float(z_yaw[1]))))
    return roll, math.atan2(float(z_yaw[0]), float(z_yaw[2]))


@settings(max_examples=300, deadline=None)
@given(ax=finite, ay=finite, az=finite, yaw=angle)
def test_attitude_from_accel_is_the_matrix_form(
    ax: float, ay: float, az: float, yaw: float
) -> None:
    accel = np.array([ax, ay, az])
    roll, pitch = attitude_from_accel(accel, yaw)
    want_roll, want_pitch = _attitude_reference(accel, yaw)
    assert math.isclose(roll, want_roll, abs_tol=1e-9)
    # pitch wraps at +-pi (thrust pointing down): compare on the circle
    assert abs(math.remainder(pitch - want_pitch, 2.0 * math.pi)) < 1e-9


def test_level_thrust_pitches_zero_not_pi() -> None:
    # thrust exactly horizontal (a_z = g): z_body's down component is -0.0; the level answer
    # (atan2 of +0) is what the matrix product gives
    for accel in ([0.0, 1.0, GRAVITY_M_S2], [0.0, -1.0, GRAVITY_M_S2], [-1.0, -1.0, GRAVITY_M_S2]):
        got = attitude_from_accel(np.array(accel), 0.0)
        want = _attitude_reference(np.array(accel), 0.0)
        assert math.copysign(1.0, got[1]) == math.copysign(1.0, want[1]), accel
        assert abs(got[1] - want[1]) < 1e-12, accel


def test_attitude_from_accel_tilts_towards_the_acceleration() -> None:
    # accelerating north: nose down (negative pitch), no roll; east: roll right (positive)
    roll, pitch = attitude_from_accel(np.array([3.0, 0.0, 0.0]), 0.0)
    assert roll == 0.0 and math.isclose(pitch, -math.atan2(3.0, GRAVITY_M_S2))
    roll, pitch = attitude_from_accel(np.array([0.0, 3.0, 0.0]), 0.0)
    assert math.isclose(roll, math.asin(3.0 / math.hypot(3.0, GRAVITY_M_S2)))
    assert abs(pitch) < 1e-15
    # the same east acceleration seen by a vehicle yawed to the east: nose down
    roll, pitch = attitude_from_accel(np.array([0.0, 3.0, 0.0]), math.pi / 2)
    assert abs(roll) < 1e-12 and math.isclose(pitch, -math.atan2(3.0, GRAVITY_M_S2))


@settings(max_examples=200, deadline=None)
@given(
    p=st.lists(finite, min_size=3, max_size=3),
    m=st.lists(finite, min_size=3, max_size=3),
    rpy=st.lists(angle, min_size=3, max_size=3),
    mount_rpy=st.lists(angle, min_size=3, max_size=3),
)
def test_pose_from_sample_is_pose_in_ned(
    p: list[float], m: list[float], rpy: list[float], mount_rpy: list[float]
) -> None:
    mount = ScannerMount.from_rpy_deg(m, np.degrees(mount_rpy))
    sample = PoseSample(0.0, np.array(p), np.zeros(3), rpy[0], rpy[1], rpy[2])
    got = mount.pose_from_sample(sample)
    want = mount.pose_in_ned(np.array(p), rotation_zyx(rpy[0], rpy[1], rpy[2]))
    assert got.origin_ned_m.shape == (3,) and got.rotation_ned_from_scanner.shape == (3, 3)
    np.testing.assert_allclose(got.origin_ned_m, want.origin_ned_m, rtol=0, atol=1e-12)
    np.testing.assert_allclose(
        got.rotation_ned_from_scanner, want.rotation_ned_from_scanner, rtol=0, atol=1e-14
    )


def test_motion_at_one_instant_is_the_vectorised_form() -> None:
    m = Motion.constant([60.0, -1.5, -10.0], [-5.0, 0.25, 0.1])
    for t in (0.0, 0.01, 3.37, 14.0):
        one, many = m.position_ned_m(t), m.position_ned_m(np.array([t]))[0]
        assert one.shape == (3,) and one.tobytes() == many.tobytes()
        v = m.velocity_at_ned_m_s(t)
        assert v.tobytes() == m.velocity_at_ned_m_s(np.array([t]))[0].tobytes()
        v[0] = 99.0  # a copy: the motion is not changed through it
    assert m.velocity_ned_m_s[0] == -5.0


def _bisect_pose_at(flight: Flight, t: float) -> PoseSample:
    """The bracket by bisection over the whole history (what pose_at did before)."""
    history = list(flight._pose_history)
    lo, hi = 0, len(history) - 1
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if history[mid].time_s <= t:
            lo = mid
        else:
            hi = mid
    a, b = history[lo], history[hi]
    w = (t - a.time_s) / (b.time_s - a.time_s)
    return PoseSample(t, a.position_ned_m + w * (b.position_ned_m - a.position_ned_m),
                      a.velocity_ned_m_s, 0.0, 0.0, 0.0)  # fmt: skip


def test_pose_at_near_and_far_back_brackets_as_bisection() -> None:
    config = VehicleConfig(
        personality=PX4,
        armed_in_mission=True,
        start_position_ned_m=(0.0, 0.0, -10.0),
        mission=(MissionLeg((5.0, 0.0, 0.0), 0.5), MissionLeg((0.0, 4.0, 0.0))),
    )
    flight = Flight(config)
    for _ in range(150):
        flight.step(0.01)
    assert flight.last_pose() is flight._pose_history[-1]
    assert flight.last_pose().time_s == flight.now_s
    now = flight.now_s
    # within the newest steps, just past them, and far back (bisection)
    backs = [0.0005, 0.003, 0.0101, 0.037, 0.01 * _RECENT_STEPS + 0.004, 0.2, 0.9, 1.4995]
    for back in backs:
        t = now - back
        got, want = flight.pose_at(t), _bisect_pose_at(flight, t)
        np.testing.assert_allclose(got.position_ned_m, want.position_ned_m, rtol=0, atol=1e-12)
    # a time on a step is that step's pose
    on_step = flight._pose_history[-20]
    got = flight.pose_at(on_step.time_s)
    assert got.position_ned_m.tobytes() == on_step.position_ned_m.tobytes()


def test_a_stream_switched_on_goes_out_at_the_next_step() -> None:
    # the vehicle skips a link whose streams are all not yet due; a new interval must be
    # seen at once, not after the earliest due time it had remembered
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    from sitl_mock.autopilot.vehicle import MockVehicle

    vehicle = MockVehicle(VehicleConfig(personality=PX4, armed_in_mission=True))
    vehicle.add_link("onboard")
    mav = mavlink.MAVLink(None, 255, 190)
    for _ in range(4):
        vehicle.step(0.01)
    vehicle.messages_to_send("onboard")
    # at 0.04 s: nothing else is due at 0.05 s (ATTITUDE next at 0.06 s)
    assert vehicle._links["onboard"].first_due_s > 0.05
    # HIGHRES_IMU (105) is off by default; on at 10 Hz, due now
    cmd = mav.command_long_encode(1, 1, 511, 0, 105, 100_000, 0, 0, 0, 0, 0)
    vehicle.receive("onboard", cmd.pack(mav))
    vehicle.step(0.01)
    ids = [m[7] | m[8] << 8 | m[9] << 16 for m in vehicle.messages_to_send("onboard")]
    assert 105 in ids
    # and the other streams keep their rates: ATTITUDE (30) at 50 Hz over one second
    seen = 0
    for _ in range(100):
        vehicle.step(0.01)
        ids = [m[7] | m[8] << 8 | m[9] << 16 for m in vehicle.messages_to_send("onboard")]
        seen += ids.count(30)
    assert seen in (50, 51)


def test_position_attitude_at_is_pose_at_in_floats_and_the_scanner_batch_uses_it() -> None:
    from sitl_mock.scenario import load_scenario
    from sitl_mock.simulator import Simulation

    sim = Simulation(load_scenario("head_on"))
    for _ in range(120):
        sim.step(0.01)
    v = sim.vehicle
    pose_at = sim.emulators["front"].pose_at
    assert isinstance(pose_at, MountedPoseFn) and pose_at.vehicle_floats_at is not None
    # interpolated, on a step, extrapolated past the newest step and before the oldest
    times = [v.now_s - 0.0047, v.now_s - 0.02, v.now_s + 0.003, v.now_s - 0.3333, -0.5]
    for t in times:
        pose, floats = v.pose_at(t), v.position_attitude_at(t)
        want = (*pose.position_ned_m.tolist(), pose.roll_rad, pose.pitch_rad, pose.yaw_rad)
        assert floats == want, t
    origins, rotations = pose_at.poses_at(times)
    for j, t in enumerate(times):
        one = pose_at(t)
        assert origins[j].tobytes() == one.origin_ned_m.tobytes(), t
        assert rotations[j].tobytes() == one.rotation_ned_from_scanner.tobytes(), t
