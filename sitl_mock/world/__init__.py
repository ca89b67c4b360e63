"""The simulated world the mock scanner ray-casts and the mock autopilot flies through.

No I/O, no clock: every query takes the scenario time (seconds since the scenario's
start) explicitly.

- :class:`World` (``raycast``, ``raycast_hits``, ``obstacle_states``, ``min_separation``,
  ``separations``, ``nearest_obstacle``) with :class:`Sphere` / :class:`Box` obstacles that move
  by a :class:`Motion` (constant velocity or piecewise-linear waypoints), a ground plane and a
  maximum range.
- :mod:`sitl_mock.world.mount`: :class:`ScannerMount`, :class:`ScannerPose`
  and the ``pose_at`` / ``tilt_at`` callback types the mock scanner takes.
- :mod:`sitl_mock.world.geometry`: rotations. (The ray intersections are the world's compiled
  kernels; tests/sitl_scanner/geometry_reference.py has their plain numpy forms.)
"""

from sitl_mock.world.motion import Motion
from sitl_mock.world.mount import (
    MountedPoseFn,
    PoseFn,
    ScannerMount,
    ScannerPose,
    TiltFn,
    VehiclePoseFn,
    cruise_vehicle,
    fixed_tilt,
)
from sitl_mock.world.world import (
    DEFAULT_MAX_RANGE_M,
    Box,
    Obstacle,
    ObstacleState,
    RayHits,
    Sphere,
    World,
    box,
    sphere,
)

__all__ = [
    "DEFAULT_MAX_RANGE_M",
    "Box",
    "Motion",
    "MountedPoseFn",
    "Obstacle",
    "ObstacleState",
    "PoseFn",
    "RayHits",
    "ScannerMount",
    "ScannerPose",
    "Sphere",
    "TiltFn",
    "VehiclePoseFn",
    "World",
    "box",
    "cruise_vehicle",
    "fixed_tilt",
    "sphere",
]
