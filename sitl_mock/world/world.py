"""The simulated world: a ground plane, static and moving spheres and boxes, in local NED.

Pure numpy, no I/O, no clock: every query takes the scenario time explicitly. The mock autopilot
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

from sitl_mock.world.geometry import (
    point_box_signed_distance,
    ray_box,
    ray_plane_down,
    ray_sphere,
)
from sitl_mock.world.motion import Motion

FloatArray = NDArray[np.float64]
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
    _groups: tuple[_Group, ...] = field(init=False, repr=False)
    _reflectivity: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        # Precomputed stacks, so that a scan is a handful of numpy calls, not one per object.
        spheres = [i for i, o in enumerate(self.obstacles) if isinstance(o, Sphere)]
        boxes = [i for i, o in enumerate(self.obstacles) if isinstance(o, Box)]
        groups = [_Group.of(self.obstacles, rows) for rows in (spheres, boxes) if rows]
        refl = [ob.reflectivity for ob in self.obstacles] + [self.ground_reflectivity]
        object.__setattr__(self, "_groups", tuple(groups))
        object.__setattr__(self, "_reflectivity", np.array(refl))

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
        *,
        bounds: tuple[float, float, FloatArray, FloatArray] | None = None,
    ) -> RayHits:
        """Like :meth:`raycast`, also saying which object each ray hit and its reflectivity.

        ``bounds``: (earliest ray time, latest, per-axis lower and upper corners of a box
        holding every origin), when the caller knows them cheaply (the mock scanner: its beam
        origins lie between three sampled poses). They only make the cull cheaper: it stays
        conservative (its margins dwarf the rounding of an interpolated origin), so the ranges
        are the same with or without them.
        """
        d = np.atleast_2d(np.asarray(directions_ned, dtype=np.float64))
        n_rays = d.shape[0]
        d = d / np.sqrt(np.add.reduce(d * d, axis=1))[:, None]  # = np.linalg.norm, cheaper
        o = np.asarray(origins_ned_m, dtype=np.float64)
        if o.shape != (n_rays, 3):
            o = np.broadcast_to(o, (n_rays, 3))
        t = np.asarray(time_s, dtype=np.float64)
        if t.shape != (n_rays,):
            t = np.broadcast_to(t, (n_rays,))
        n_obj = len(self.obstacles)
        # Row j of `cand` is the range to object j for every ray; the ground is the last row.
        cand = np.full((n_obj + 1, n_rays), np.inf)
        if self._groups and n_rays:
            bundle = _Bundle.of(o, t) if bounds is None else _Bundle.of_bounds(*bounds)
            for group in self._groups:
                group.cast(o, d, t, bundle, self.max_range_m, cand)
        if self.ground_down_m is not None:
            cand[n_obj] = ray_plane_down(o, d, self.ground_down_m)
        idx = np.argmin(cand, axis=0)
        # the value at each argmin, without a fancy index: the same number
        ranges = np.minimum.reduce(cand, axis=0)
        hit = ranges <= self.max_range_m
        refl = self._reflectivity
        return RayHits(
            ranges_m=np.where(hit, ranges, np.inf),
            object_index=np.where(hit, idx, -1).astype(np.int64, copy=False),
            reflectivity=np.where(hit, refl[idx], 0.0),
        )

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
        p = np.asarray(point_ned_m, dtype=np.float64).reshape(3)
        out = np.empty(len(self.obstacles))
        for i, ob in enumerate(self.obstacles):
            c = ob.motion.position_ned_m(time_s)
            if isinstance(ob, Sphere):
                gap = p - c  # |gap| as np.linalg.norm computes it (sqrt of the dot), cheaper
                out[i] = math.sqrt(float(gap.dot(gap))) - ob.radius_m - radius_m
            else:
                sd = point_box_signed_distance(p, c, ob.half_extents_m, np.asarray(ob.yaw_rad))
                out[i] = float(sd) - radius_m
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


_FLOAT_CULL_MAX = 6  # objects in a group up to which the cull's set-up runs in plain floats


@dataclass(frozen=True, slots=True, eq=False)
class _Bundle:
    """A ray bundle's time span and origin spread, for the conservative cull."""

    t_mid: float
    half_span_s: float
    o_bar: FloatArray
    o_spread_m: float

    @staticmethod
    def of(o: FloatArray, t: FloatArray) -> _Bundle:
        t_lo, t_hi = float(t.min()), float(t.max())
        # every origin lies within half the diagonal of their bounding box from its center
        # column by column: a strided reduction over axis 0 of an (N, 3) array is slower
        cols = o.T
        o_lo = np.array([cols[0].min(), cols[1].min(), cols[2].min()])
        o_hi = np.array([cols[0].max(), cols[1].max(), cols[2].max()])
        o_bar = 0.5 * (o_lo + o_hi)
        half = 0.5 * (o_hi - o_lo)
        spread = math.sqrt(float(half @ half))
        return _Bundle(0.5 * (t_lo + t_hi), 0.5 * (t_hi - t_lo), o_bar, spread)

    @staticmethod
    def of_bounds(t_lo: float, t_hi: float, o_lo: FloatArray, o_hi: FloatArray) -> _Bundle:
        """The same from a known time span and origin box (see ``World.raycast_hits``)."""
        lo, hi = o_lo.tolist(), o_hi.tolist()
        bar = [0.5 * (a + b) for a, b in zip(lo, hi, strict=True)]
        half = [0.5 * (b - a) for a, b in zip(lo, hi, strict=True)]
        spread = math.sqrt(half[0] * half[0] + half[1] * half[1] + half[2] * half[2])
        return _Bundle(0.5 * (t_lo + t_hi), 0.5 * (t_hi - t_lo), np.array(bar), spread)


@dataclass(frozen=True, slots=True, eq=False)
class _Group:
    """All spheres or all boxes of a world, stacked (row k is obstacle ``rows[k]``)."""

    rows: NDArray[np.intp]
    motions: tuple[Motion, ...]
    starts: FloatArray  # (M, 3); zeros for waypoint motions (their centers are interpolated)
    vels: FloatArray  # (M, 3)
    speeds: FloatArray  # (M,) |vels|
    moving: tuple[int, ...]  # k of the waypoint motions
    bound_m: FloatArray  # (M,) bounding-sphere radius
    radii: FloatArray | None  # spheres
    half: FloatArray | None  # boxes, (M, 3)
    yaw: FloatArray | None  # boxes, None when all are axis-aligned

    @staticmethod
    def of(obstacles: tuple[Obstacle, ...], rows: list[int]) -> _Group:
        obs = [obstacles[i] for i in rows]
        motions = tuple(ob.motion for ob in obs)
        const = [m.is_constant_velocity for m in motions]
        starts = np.array(
            [m.start_ned_m if c else np.zeros(3) for m, c in zip(motions, const, strict=True)]
        )
        vels = np.array(
            [m.velocity_ned_m_s if c else np.zeros(3) for m, c in zip(motions, const, strict=True)]
        )
        moving = tuple(k for k, c in enumerate(const) if not c)
        speeds = np.linalg.norm(vels, axis=1)
        if isinstance(obs[0], Sphere):
            radii = np.array([ob.radius_m for ob in obs if isinstance(ob, Sphere)])
            bound = radii.copy()
            return _Group(
                np.array(rows), motions, starts, vels, speeds, moving, bound, radii, None, None
            )
        half = np.array([ob.half_extents_m for ob in obs if isinstance(ob, Box)])
        yaw = np.array([ob.yaw_rad for ob in obs if isinstance(ob, Box)])
        bound = np.linalg.norm(half, axis=1)
        yaw_or_none = yaw if np.any(yaw != 0.0) else None
        return _Group(
            np.array(rows), motions, starts, vels, speeds, moving, bound, None, half, yaw_or_none
        )

    def _cull_floats(
        self, bundle: _Bundle, max_range_m: float
    ) -> tuple[FloatArray, FloatArray, NDArray[np.bool_], NDArray[np.bool_]]:
        """The cull's per-object cone (unit axis, cos of the half-angle, origin inside, within
        range) in plain floats, for a few constant-velocity objects: the numpy form's ~20 calls
        on M-element arrays cost more than the arithmetic. The same formulas; the cull is
        conservative by margins far above rounding, so which rays it keeps cannot change a
        range."""
        tm, hs, spread = bundle.t_mid, bundle.half_span_s, bundle.o_spread_m
        bx, by, bz = bundle.o_bar.tolist()
        axes: list[tuple[float, float, float]] = []
        lims: list[float] = []
        inside: list[bool] = []
        reach: list[bool] = []
        for (sx, sy, sz), (vx, vy, vz), speed, bound in zip(
            self.starts.tolist(),
            self.vels.tolist(),
            self.speeds.tolist(),
            self.bound_m.tolist(),
            strict=True,
        ):
            r_eff = (bound + speed * hs + spread) * (1.0 + 1e-9) + 1e-9
            rx, ry, rz = sx + tm * vx - bx, sy + tm * vy - by, sz + tm * vz - bz
            dist = math.sqrt(rx * rx + ry * ry + rz * rz)
            within = dist <= r_eff
            inside.append(within)
            reach.append(dist - r_eff <= max_range_m)
            if within:
                axes.append((0.0, 0.0, 0.0))
                lims.append(0.0)
            else:
                axes.append((rx / dist, ry / dist, rz / dist))
                lims.append(math.sqrt(min(1.0, max(0.0, 1.0 - (r_eff / dist) ** 2))))
        return np.array(axes), np.array(lims), np.array(inside), np.array(reach)

    def cast(
        self,
        o: FloatArray,
        d: FloatArray,
        t: FloatArray,
        bundle: _Bundle,
        max_range_m: float,
        cand: FloatArray,
    ) -> None:
        """Write the exact ranges of every (object, ray) pair that can hit into ``cand``.

        Cull first: a ray from the bundle's mean origin must pass within r_eff of the object's
        mid-scan center (its bounding radius, plus how far the center moves during the bundle,
        plus the spread of the origins), i.e. lie inside the cone of half-angle asin(r_eff/dist).
        That is conservative, so the exact intersection runs only on the few pairs that matter.
        """
        traj = {k: self.motions[k].position_ned_m(t) for k in self.moving}
        if not self.moving and len(self.rows) <= _FLOAT_CULL_MAX:
            u, cos_lim, inside, reach = self._cull_floats(bundle, max_range_m)
        else:
            c_mid = self.starts + bundle.t_mid * self.vels
            slack = self.speeds * bundle.half_span_s
            for k, path in traj.items():
                c_mid[k] = self.motions[k].position_ned_m(bundle.t_mid)
                slack[k] = float(np.max(np.linalg.norm(path - c_mid[k], axis=1)))
            r_eff = (self.bound_m + slack + bundle.o_spread_m) * (1.0 + 1e-9) + 1e-9
            rel = c_mid - bundle.o_bar
            dist = np.sqrt(np.add.reduce(rel * rel, axis=1))
            inside = dist <= r_eff
            with np.errstate(divide="ignore", invalid="ignore"):
                u = np.where(inside[:, None], 0.0, rel / dist[:, None])
                cos_lim = np.sqrt(np.clip(1.0 - (r_eff / dist) ** 2, 0.0, 1.0))
            reach = dist - r_eff <= max_range_m
        mask = (d @ u.T >= cos_lim - 1e-12) | inside  # (N, M)
        mask &= reach[None, :]
        n_idx, m_idx = np.nonzero(mask)
        if n_idx.size == 0:
            return
        centers = self.starts[m_idx] + t[n_idx, None] * self.vels[m_idx]
        for k, path in traj.items():
            sel = m_idx == k
            centers[sel] = path[n_idx[sel]]
        if self.radii is not None:
            r = ray_sphere(o[n_idx], d[n_idx], centers, self.radii[m_idx])
        else:
            assert self.half is not None
            yaw = None if self.yaw is None else self.yaw[m_idx]
            r = ray_box(o[n_idx], d[n_idx], centers, self.half[m_idx], yaw)
        cand[self.rows[m_idx], n_idx] = r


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
