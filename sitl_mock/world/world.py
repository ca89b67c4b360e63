"""The simulated world: a ground plane, static and moving spheres and boxes, in local NED.

No I/O, no clock: every query takes the scenario time explicitly. The ray cast and the
separations are compiled kernels (companion.jit) over the obstacles stacked once per world: one
scan is every beam against every object at the beam's own time, a few microseconds, where the
numpy form spent its time in per-call overhead on small arrays. The mock autopilot
moves the vehicle through it and asks :meth:`World.min_separation` for collisions, the mock
LMS291 ray-casts it with :meth:`World.raycast`, and perception tests read
:meth:`World.obstacle_states` as the ground truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.jit import kernel
from sitl_mock.world.motion import Motion

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
Shape = Literal["sphere", "box"]

DEFAULT_MAX_RANGE_M = 80.0
"""The LMS291's reach in cm mode; beyond it a ray reports ``inf`` (no echo)."""


@dataclass(frozen=True, slots=True, eq=False)
class Sphere:
    """A sphere of ``radius_m`` whose center follows ``motion``."""

    name: str
    radius_m: float
    motion: Motion
    reflectivity: float = 1.0


@dataclass(frozen=True, slots=True, eq=False)
class Box:
    """A box of half sizes ``half_extents_m`` (n, e, d before yaw), yawed about down by yaw_rad."""

    name: str
    half_extents_m: FloatArray
    motion: Motion
    yaw_rad: float = 0.0
    reflectivity: float = 1.0


Obstacle = Sphere | Box


@dataclass(frozen=True, slots=True, eq=False)
class ObstacleState:
    """Truth about one obstacle at one instant (for perception tests and recordings)."""

    name: str
    shape: Shape
    center_ned_m: FloatArray
    velocity_ned_m_s: FloatArray
    radius_m: float | None = None  # spheres
    half_extents_m: FloatArray | None = None  # boxes
    yaw_rad: float = 0.0


@dataclass(frozen=True, slots=True, eq=False)
class RayHits:
    """What each ray hit: its range (inf = nothing) and the index of the object.

    ``object_index`` is -1 for no hit, ``len(world.obstacles)`` for the ground, otherwise the
    index into ``world.obstacles``; ``reflectivity`` is that surface's (0 where nothing was hit).
    """

    ranges_m: FloatArray
    object_index: NDArray[np.int64]
    reflectivity: FloatArray


@dataclass(frozen=True, slots=True, eq=False)
class World:
    """Ground plane (``ground_down_m``, None = no ground) and obstacles, in local NED metres.

    ``max_range_m`` caps every ray: anything farther reports ``inf``.
    """

    obstacles: tuple[Obstacle, ...] = ()
    ground_down_m: float | None = 0.0
    ground_reflectivity: float = 0.3
    max_range_m: float = DEFAULT_MAX_RANGE_M
    _stack: _Stack = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_stack", _Stack.of(self.obstacles, self.ground_reflectivity))

    # -- queries --------------------------------------------------------------------------------
    def raycast(
        self,
        origins_ned_m: ArrayLike,
        directions_ned: ArrayLike,
        time_s: float | ArrayLike,
    ) -> FloatArray:
        """Range along each ray to the first surface, ``inf`` where nothing is within range.

        ``origins_ned_m`` is (3,) or (N, 3), ``directions_ned`` (N, 3) (normalised here),
        ``time_s`` a scalar or one time per ray (each beam sees the obstacles where they are at
        its own instant). Returns shape (N,).
        """
        return self.raycast_hits(origins_ned_m, directions_ned, time_s).ranges_m

    def raycast_hits(
        self,
        origins_ned_m: ArrayLike,
        directions_ned: ArrayLike,
        time_s: float | ArrayLike,
    ) -> RayHits:
        """Like :meth:`raycast`, also saying which object each ray hit and its reflectivity."""
        d = _writable(np.atleast_2d(np.asarray(directions_ned, dtype=np.float64)))
        n_rays = d.shape[0]
        o = np.asarray(origins_ned_m, dtype=np.float64)
        if o.shape != (n_rays, 3):
            o = np.broadcast_to(o, (n_rays, 3))
        t = np.asarray(time_s, dtype=np.float64)
        if t.shape != (n_rays,):
            t = np.broadcast_to(t, (n_rays,))
        o, t = _writable(o), _writable(t)
        st = self._stack
        if st.moving_motions:
            paths = np.stack([m.position_ned_m(t) for m in st.moving_motions])
        else:
            paths = _NO_PATHS
        ranges = np.empty(n_rays)
        index = np.empty(n_rays, dtype=np.int64)
        refl = np.empty(n_rays)
        ground = math.nan if self.ground_down_m is None else float(self.ground_down_m)
        _raycast_kernel(
            o,
            d,
            t,
            *st.shapes,
            st.bound_m,
            paths,
            st.reflectivity,
            ground,
            float(self.max_range_m),
            ranges,
            index,
            refl,
        )
        return RayHits(ranges_m=ranges, object_index=index, reflectivity=refl)

    def obstacle_states(self, time_s: float) -> list[ObstacleState]:
        """Every obstacle's center, velocity and size at ``time_s`` (truth)."""
        out: list[ObstacleState] = []
        for ob in self.obstacles:
            center = ob.motion.position_ned_m(time_s)
            vel = ob.motion.velocity_at_ned_m_s(time_s)
            if isinstance(ob, Sphere):
                out.append(ObstacleState(ob.name, "sphere", center, vel, radius_m=ob.radius_m))
            else:
                out.append(
                    ObstacleState(
                        ob.name,
                        "box",
                        center,
                        vel,
                        half_extents_m=ob.half_extents_m.copy(),
                        yaw_rad=ob.yaw_rad,
                    )
                )
        return out

    def separations(self, point_ned_m: ArrayLike, radius_m: float, time_s: float) -> FloatArray:
        """Surface-to-surface distance from a sphere (point, radius) to each obstacle (m)."""
        p = np.asarray(point_ned_m, dtype=np.float64)
        if p.shape != (3,):
            p = p.reshape(3)
        p = _writable(p)
        st = self._stack
        t = float(time_s)
        if st.moving_motions:
            centers = np.stack([m.position_ned_m(t) for m in st.moving_motions])
        else:
            centers = _NO_CENTERS
        out = np.empty(len(self.obstacles))
        _separations_kernel(
            p,
            t,
            *st.shapes,
            centers,
            float(radius_m),
            out,
        )
        return out

    def min_separation(
        self,
        point_ned_m: ArrayLike,
        radius_m: float,
        time_s: float,
        include_ground: bool = False,
    ) -> float:
        """Smallest surface-to-surface distance from the sphere to any obstacle; < 0 = contact.

        ``inf`` when there are no obstacles (and the ground is not included).
        """
        seps = self.separations(point_ned_m, radius_m, time_s)
        best = float(np.min(seps)) if seps.size else float("inf")
        if include_ground and self.ground_down_m is not None:
            p = np.asarray(point_ned_m, dtype=np.float64).reshape(3)
            best = min(best, float(self.ground_down_m - p[2]) - radius_m)
        return best

    def nearest_obstacle(
        self, point_ned_m: ArrayLike, radius_m: float, time_s: float
    ) -> tuple[str, float] | None:
        """(name, separation) of the closest obstacle, None when there are none."""
        seps = self.separations(point_ned_m, radius_m, time_s)
        if not seps.size:
            return None
        i = int(np.argmin(seps))
        return self.obstacles[i].name, float(seps[i])


_NO_PATHS = np.zeros((0, 0, 3))  # no waypoint motions (empty: the kernel never reads it)
_NO_CENTERS = np.zeros((0, 3))


def _writable(a: FloatArray) -> FloatArray:
    """``a``, or a copy when it is read-only (a broadcast, a frozen table): the kernel's
    signature takes writable arrays, and a read-only one is another type to numba."""
    return a if a.flags.writeable else a.copy()


@dataclass(frozen=True, slots=True, eq=False)
class _Stack:
    """The obstacles as the ray-cast kernel takes them: one row per obstacle (computed once)."""

    kind: IntArray  # 0 sphere, 1 box
    moving: IntArray  # k into moving_motions for a waypoint motion, else -1
    starts: FloatArray  # (M, 3) constant-velocity start (zeros for waypoint motions)
    vels: FloatArray  # (M, 3)
    radius: FloatArray  # (M,) spheres (0 for boxes)
    half: FloatArray  # (M, 3) boxes (0 for spheres)
    cos_sin_yaw: FloatArray  # (M, 2) boxes: cos and sin of the yaw (1, 0 for spheres)
    bound_m: FloatArray  # (M,) bounding-sphere radius (the radius; a box's half diagonal)
    reflectivity: FloatArray  # (M + 1,) the ground last
    moving_motions: tuple[Motion, ...]

    @property
    def shapes(
        self,
    ) -> tuple[IntArray, IntArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
        """What both kernels take of every obstacle, in their argument order: kind, moving,
        starts, vels, radius, half, cos_sin_yaw."""
        return (
            self.kind, self.moving, self.starts, self.vels, self.radius, self.half,
            self.cos_sin_yaw,
        )  # fmt: skip

    @staticmethod
    def of(obstacles: tuple[Obstacle, ...], ground_reflectivity: float) -> _Stack:
        m = len(obstacles)
        kind = np.zeros(m, dtype=np.int64)
        moving = np.full(m, -1, dtype=np.int64)
        starts, vels = np.zeros((m, 3)), np.zeros((m, 3))
        radius, half, yaw = np.zeros(m), np.zeros((m, 3)), np.zeros(m)
        bound = np.zeros(m)
        motions: list[Motion] = []
        for j, ob in enumerate(obstacles):
            if ob.motion.is_constant_velocity:
                starts[j] = ob.motion.start_ned_m
                vels[j] = ob.motion.velocity_ned_m_s
            else:
                moving[j] = len(motions)
                motions.append(ob.motion)
            if isinstance(ob, Sphere):
                radius[j] = ob.radius_m
            else:
                kind[j] = 1
                half[j] = ob.half_extents_m
                yaw[j] = ob.yaw_rad
            bound[j] = radius[j] if kind[j] == 0 else float(np.linalg.norm(half[j]))
        refl = np.array([ob.reflectivity for ob in obstacles] + [ground_reflectivity])
        # np.cos / np.sin as ray_box and point_box_signed_distance take them
        cos_sin = np.ascontiguousarray(np.column_stack([np.cos(yaw), np.sin(yaw)]))
        return _Stack(
            kind, moving, starts, vels, radius, half, cos_sin, bound, refl, tuple(motions)
        )


@kernel(
    "void(float64[:, :], float64[:, :], float64[:], int64[:], int64[:], float64[:, :], "
    "float64[:, :], float64[:], float64[:, :], float64[:, :], float64[:], float64[:, :, :], "
    "float64[:], float64, float64, float64[:], int64[:], float64[:])"
)
def _raycast_kernel(
    origins_ned_m: FloatArray,
    directions_ned: FloatArray,
    time_s: FloatArray,
    kind: IntArray,
    moving: IntArray,
    starts_ned_m: FloatArray,
    vels_ned_m_s: FloatArray,
    radius_m: FloatArray,
    half_m: FloatArray,
    cos_sin_yaw: FloatArray,
    bound_m: FloatArray,
    paths_ned_m: NDArray[np.float64],
    reflectivity: FloatArray,
    ground_down_m: float,
    max_range_m: float,
    out_range_m: FloatArray,
    out_index: IntArray,
    out_reflectivity: FloatArray,
) -> None:
    """First surface along each ray (NED metres), every ray against every object at its own time.

    Object j is a sphere (``kind`` 0: ``radius_m[j]``) or a box (1: ``half_m[j]``, yawed about
    down by the angle whose cos and sin are ``cos_sin_yaw[j]``); its center at ray i's time is
    ``starts + t_i * vels`` or, for a waypoint motion (``moving[j] = k >= 0``),
    ``paths_ned_m[k, i]``. ``ground_down_m`` NaN: no ground. Directions are normalised here.
    Writes the range (inf: nothing within ``max_range_m``), the object's index (-1 none, n_obj
    the ground) and its reflectivity.
    The formulas of ray_sphere (Ray Tracing Gems ch. 7 form: "Precision Improvements for
    Ray/Sphere Intersection"), ray_box (slabs, NaN-ignoring min/max) and ray_plane_down in
    tests/sitl_scanner/geometry_reference.py, in the same order of operations.
    A pair is skipped when the ray misses the object's bounding sphere (``bound_m``) by more than
    rounding (|oc|^2 - b^2 can lose ~1e-15 |oc|^2 to cancellation: the margin is 1e-9 |oc|^2),
    lies behind it, or the object is beyond range: cheaper, and never a different answer.
    """

    def _fmin(a: float, b: float) -> float:
        return b if a != a else (a if b != b else min(a, b))

    def _fmax(a: float, b: float) -> float:
        return b if a != a else (a if b != b else max(a, b))

    n_obj = kind.shape[0]
    for i in range(origins_ned_m.shape[0]):
        ox, oy, oz = origins_ned_m[i, 0], origins_ned_m[i, 1], origins_ned_m[i, 2]
        dx, dy, dz = directions_ned[i, 0], directions_ned[i, 1], directions_ned[i, 2]
        norm = np.sqrt(dx * dx + dy * dy + dz * dz)
        dx, dy, dz = dx / norm, dy / norm, dz / norm
        t = time_s[i]
        best = np.inf
        best_j = 0
        for j in range(n_obj):
            k = moving[j]
            if k >= 0:
                cx, cy, cz = paths_ned_m[k, i, 0], paths_ned_m[k, i, 1], paths_ned_m[k, i, 2]
            else:
                cx = starts_ned_m[j, 0] + t * vels_ned_m_s[j, 0]
                cy = starts_ned_m[j, 1] + t * vels_ned_m_s[j, 1]
                cz = starts_ned_m[j, 2] + t * vels_ned_m_s[j, 2]
            px, py, pz = ox - cx, oy - cy, oz - cz
            # the cull: (px, py, pz) = -oc, so b_c = d.oc = -(d.p)
            bound = bound_m[j]
            pp = px * px + py * py + pz * pz
            b_c = -(dx * px + dy * py + dz * pz)
            outside = pp > bound * bound * (1.0 + 1e-9) + 1e-12
            if outside and (
                b_c <= 0.0
                or pp - b_c * b_c > bound * bound + 1e-9 * pp + 1e-12
                or np.sqrt(pp) - bound > max_range_m
            ):
                continue
            r = np.inf
            if kind[j] == 0:
                b = dx * px + dy * py + dz * pz
                r2 = radius_m[j] * radius_m[j]
                kk = (px * px + py * py + pz * pz) - r2
                qx, qy, qz = px - b * dx, py - b * dy, pz - b * dz
                disc = r2 - (qx * qx + qy * qy + qz * qz)
                if disc >= 0.0:
                    root = np.sqrt(disc)
                    q = -(b + (root if b >= 0.0 else -root))
                    t2 = kk / q if q != 0.0 else 0.0
                    near = min(q, t2)
                    far = max(q, t2)
                    tt = near if near > 0.0 else far
                    if tt > 0.0:
                        r = tt
            else:
                ex, ey, ez = dx, dy, dz
                c, s = cos_sin_yaw[j, 0], cos_sin_yaw[j, 1]
                if s != 0.0:  # (yaw 0: axis-aligned, ray_box's fast path)
                    px, py = c * px + s * py, -s * px + c * py
                    ex, ey = c * dx + s * dy, -s * dx + c * dy
                # ray_box's slabs: np.fmin / np.fmax ignore a NaN (0 * inf, a ray lying in a
                # face's plane), so a grazing ray neither hits nor poisons the result
                t_enter, t_exit = -np.inf, np.inf
                for ax in range(3):
                    h = half_m[j, ax]
                    pa = px if ax == 0 else (py if ax == 1 else pz)
                    inv = 1.0 / (ex if ax == 0 else (ey if ax == 1 else ez))
                    ta = (-h - pa) * inv
                    tb = (h - pa) * inv
                    lo, hi = _fmin(ta, tb), _fmax(ta, tb)
                    t_enter = lo if ax == 0 else _fmax(t_enter, lo)
                    t_exit = hi if ax == 0 else _fmin(t_exit, hi)
                if t_exit >= t_enter and t_exit > 0.0:
                    r = t_enter if t_enter > 0.0 else t_exit
            if r < best:
                best, best_j = r, j
        if ground_down_m == ground_down_m and dz != 0.0:
            tg = (ground_down_m - oz) / dz
            if tg > 0.0 and tg < best:
                best, best_j = tg, n_obj
        if best <= max_range_m:
            out_range_m[i] = best
            out_index[i] = best_j
            out_reflectivity[i] = reflectivity[best_j]
        else:
            out_range_m[i] = np.inf
            out_index[i] = -1
            out_reflectivity[i] = 0.0


@kernel(
    "void(float64[:], float64, int64[:], int64[:], float64[:, :], float64[:, :], float64[:], "
    "float64[:, :], float64[:, :], float64[:, :], float64, float64[:])"
)
def _separations_kernel(
    point_ned_m: FloatArray,
    time_s: float,
    kind: IntArray,
    moving: IntArray,
    starts_ned_m: FloatArray,
    vels_ned_m_s: FloatArray,
    radius_m: FloatArray,
    half_m: FloatArray,
    cos_sin_yaw: FloatArray,
    centers_ned_m: FloatArray,
    sphere_radius_m: float,
    out_m: FloatArray,
) -> None:
    """Surface-to-surface distance (m) from a sphere of ``sphere_radius_m`` at ``point_ned_m``
    to each obstacle at ``time_s`` (objects as in :func:`_raycast_kernel`; a waypoint motion's
    center is ``centers_ned_m[moving[j]]``): |p - c| - r for a sphere, the signed distance to
    the yawed box (outside: the length of the positive excess over the half sizes; inside: minus
    the depth) for a box."""
    px, py, pz = point_ned_m[0], point_ned_m[1], point_ned_m[2]
    for j in range(kind.shape[0]):
        k = moving[j]
        if k >= 0:
            cx, cy, cz = centers_ned_m[k, 0], centers_ned_m[k, 1], centers_ned_m[k, 2]
        else:
            cx = starts_ned_m[j, 0] + time_s * vels_ned_m_s[j, 0]
            cy = starts_ned_m[j, 1] + time_s * vels_ned_m_s[j, 1]
            cz = starts_ned_m[j, 2] + time_s * vels_ned_m_s[j, 2]
        gx, gy, gz = px - cx, py - cy, pz - cz
        if kind[j] == 0:
            out_m[j] = np.sqrt(gx * gx + gy * gy + gz * gz) - radius_m[j] - sphere_radius_m
            continue
        c, s = cos_sin_yaw[j, 0], cos_sin_yaw[j, 1]
        lx, ly = c * gx + s * gy, -s * gx + c * gy
        qx = abs(lx) - half_m[j, 0]
        qy = abs(ly) - half_m[j, 1]
        qz = abs(gz) - half_m[j, 2]
        ox, oy, oz = max(qx, 0.0), max(qy, 0.0), max(qz, 0.0)
        outside = np.sqrt(ox * ox + oy * oy + oz * oz)
        inside = min(max(qx, max(qy, qz)), 0.0)
        out_m[j] = outside + inside - sphere_radius_m


def sphere(
    name: str,
    radius_m: float,
    start_ned_m: ArrayLike,
    velocity_ned_m_s: ArrayLike = (0.0, 0.0, 0.0),
    reflectivity: float = 1.0,
) -> Sphere:
    """A sphere moving at constant velocity (a convenience for tests and scripts)."""
    return Sphere(
        name, float(radius_m), Motion.constant(start_ned_m, velocity_ned_m_s), reflectivity
    )


def box(
    name: str,
    size_m: ArrayLike,
    center_ned_m: ArrayLike,
    velocity_ned_m_s: ArrayLike = (0.0, 0.0, 0.0),
    yaw_rad: float = 0.0,
    reflectivity: float = 1.0,
) -> Box:
    """A box of full sizes ``size_m`` (n, e, d) at constant velocity."""
    half = np.asarray(size_m, dtype=np.float64).reshape(3) / 2.0
    motion = Motion.constant(center_ned_m, velocity_ned_m_s)
    return Box(name, half, motion, float(yaw_rad), reflectivity)
