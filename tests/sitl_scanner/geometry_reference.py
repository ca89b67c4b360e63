"""Plain numpy ray intersections and distances: the references the world's kernels are tested
against (sitl_mock.world.world's _raycast_kernel and _separations_kernel follow these formulas).

All functions take numpy arrays that broadcast against each other; directions must be unit
vectors. A ray that misses gets ``inf``. Only hits strictly in front of the origin count
(``t > 0``); a ray starting inside a shape reports the distance to the surface where it leaves,
as a range finder inside a hollow object would.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def ray_plane_down(
    origins_ned_m: FloatArray, directions_ned: FloatArray, plane_down_m: float
) -> FloatArray:
    """Distance along unit rays to the horizontal plane ``d = plane_down_m`` (the ground).

    Hits from either side count, so a ray from below the ground that points up also sees it.
    """
    dz = directions_ned[..., 2]
    gap = plane_down_m - origins_ned_m[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = gap / dz
    hit = (dz != 0.0) & (t > 0.0)
    out: FloatArray = np.where(hit, t, np.inf)
    return out


def ray_sphere(
    origins_m: FloatArray, directions: FloatArray, centers_m: FloatArray, radius_m: FloatArray
) -> FloatArray:
    """Distance along unit rays to spheres; arrays broadcast, last axis of vectors is 3.

    Solves |o + t d - c|^2 = r^2, i.e. t^2 + 2 b t + k = 0 with b = d.(o - c) and
    k = |o - c|^2 - r^2, with the cancellation-free root pair q = -(b + sign(b) sqrt(b^2 - k)),
    k / q, and the discriminant taken as r^2 - |oc - b d|^2 (the squared miss distance: "Precision
    Improvements for Ray/Sphere Intersection", Ray Tracing Gems ch. 7) so that a small, far
    sphere is exact to float precision.
    """
    oc = origins_m - centers_m
    b = np.einsum("...i,...i->...", directions, oc)
    r2 = np.asarray(radius_m) ** 2
    k = np.einsum("...i,...i->...", oc, oc) - r2
    perp = oc - b[..., None] * directions
    disc = r2 - np.einsum("...i,...i->...", perp, perp)
    hit = disc >= 0.0
    root = np.sqrt(np.where(hit, disc, 0.0))
    q = -(b + np.where(b >= 0.0, root, -root))
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = q
        t2 = np.where(q != 0.0, k / q, 0.0)
    near = np.minimum(t1, t2)
    far = np.maximum(t1, t2)
    t = np.where(near > 0.0, near, far)
    out: FloatArray = np.where(hit & (t > 0.0), t, np.inf)
    return out


def ray_box(
    origins_m: FloatArray,
    directions: FloatArray,
    centers_m: FloatArray,
    half_extents_m: FloatArray,
    yaw_rad: FloatArray | None = None,
) -> FloatArray:
    """Distance along unit rays to boxes yawed about the NED down axis (slab method).

    The ray is taken into the box's own frame (rotated by -yaw about its center), where the box
    is axis-aligned; ``yaw_rad=None`` means every box is axis-aligned (the fast path). NaN from
    0/0 (a ray in a face's plane) is ignored by fmin/fmax, so grazing rays neither hit nor
    poison the result.
    """
    o = origins_m - centers_m
    d = np.broadcast_to(directions, o.shape)
    if yaw_rad is not None:
        c = np.cos(yaw_rad)[..., None]
        s = np.sin(yaw_rad)[..., None]

        def to_local(v: FloatArray) -> FloatArray:
            n, e = v[..., 0:1], v[..., 1:2]
            return np.concatenate([c * n + s * e, -s * n + c * e, v[..., 2:3]], axis=-1)

        o = to_local(o)
        d = to_local(d)
    h = np.asarray(half_extents_m)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        inv_d = 1.0 / d
        ta = (-h - o) * inv_d
        tb = (h - o) * inv_d
    t_lo = np.fmin(ta, tb)
    t_hi = np.fmax(ta, tb)
    # A zero direction component outside the slab gives +-inf on both sides: a miss, as wanted.
    t_enter = np.fmax(np.fmax(t_lo[..., 0], t_lo[..., 1]), t_lo[..., 2])
    t_exit = np.fmin(np.fmin(t_hi[..., 0], t_hi[..., 1]), t_hi[..., 2])
    hit = (t_exit >= t_enter) & (t_exit > 0.0)
    t = np.where(t_enter > 0.0, t_enter, t_exit)
    out: FloatArray = np.where(hit, t, np.inf)
    return out


def point_box_signed_distance(
    points_m: FloatArray, centers_m: FloatArray, half_extents_m: FloatArray, yaw_rad: FloatArray
) -> FloatArray:
    """Signed distance from points to yawed boxes: > 0 outside, < 0 inside (depth)."""
    c = np.cos(yaw_rad)
    s = np.sin(yaw_rad)
    rel = points_m - centers_m
    n, e = rel[..., 0], rel[..., 1]
    local = np.stack([c * n + s * e, -s * n + c * e, rel[..., 2]], axis=-1)
    q = np.abs(local) - np.asarray(half_extents_m)
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
    inside = np.minimum(np.max(q, axis=-1), 0.0)
    out: FloatArray = outside + inside
    return out
