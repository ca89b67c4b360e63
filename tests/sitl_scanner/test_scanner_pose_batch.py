"""A mounted scanner's batch of pose samples is what the per-instant callback gives, stacked."""

from __future__ import annotations

import numpy as np

from sitl_mock.lms291.optics import Variant, cast_scan
from sitl_mock.world import MountedPoseFn, ScannerMount, World, cruise_vehicle, sphere


def _mounted() -> MountedPoseFn:
    mount = ScannerMount.from_rpy_deg([0.2, -0.1, 0.05], [3.0, -8.0, 20.0])
    vehicle = cruise_vehicle([1.0, 2.0, -10.0], [4.0, 1.5, -0.3], yaw_rad=0.4)
    return mount.pose_fn(vehicle)


def test_poses_at_is_the_callback_stacked() -> None:
    pose_at = _mounted()
    times = [0.5, 0.50333, 0.50666]
    origins, rotations = pose_at.poses_at(times)
    assert origins.shape == (3, 3) and rotations.shape == (3, 3, 3)
    for j, t in enumerate(times):
        one = pose_at(t)
        assert origins[j].tobytes() == one.origin_ned_m.tobytes()
        assert rotations[j].tobytes() == one.rotation_ned_from_scanner.tobytes()
    # the vehicle moves: the samples differ
    assert not np.array_equal(origins[0], origins[2])


def test_cast_scan_takes_the_batch_for_a_mounted_scanner() -> None:
    world = World((sphere("ball", 1.0, [12.0, 4.0, -10.0]),))
    pose_at = _mounted()
    plain = lambda t: pose_at(t)  # noqa: E731 - any PoseFn: the per-instant path
    v = Variant(180, 50)
    fast, t_fast = cast_scan(world, v, 0.5, pose_at)
    slow, t_slow = cast_scan(world, v, 0.5, plain)
    assert t_fast.tobytes() == t_slow.tobytes()
    assert fast.ranges_m.tobytes() == slow.ranges_m.tobytes()
    assert np.array_equal(fast.object_index, slow.object_index)
    assert np.isfinite(fast.ranges_m[fast.object_index == 0]).any()  # the ball is seen
