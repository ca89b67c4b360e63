"""The mock scanner's fast paths against plain references: same ranges, same bytes, same seed.

The world's ray cast and the scan caster's beam geometry are compiled kernels (every ray against
every object at the ray's own time; each beam's origin and direction from the sampled poses). Here
each is checked against a straightforward version (every ray against every object at the ray's
own time; the scan caster as first written, with np.interp and one 3x3 product per beam), to
1e-9 m, and the emulator's telegrams for the shipped scenarios against the bytes they were before
the speed-up (same seed: same noise, same words).
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import numpy as np
import pytest
from geometry_reference import ray_box, ray_plane_down, ray_sphere

from drivers.lms2xx.scan import MIRROR_PERIOD_S, beam_directions_scanner
from sitl_mock.lms291.optics import Variant, cast_scan
from sitl_mock.scenario import load_scenario
from sitl_mock.simulator import Simulation
from sitl_mock.world import Box, Motion, PoseFn, Sphere, TiltFn, World
from sitl_mock.world.geometry import (
    rotation_x,
    rotation_y,
    rotation_z,
    rotation_zyx,
)

SCENARIOS = Path(__file__).resolve().parents[2] / "sitl_mock" / "scenarios"
TOL_M = 1e-9


def _brute_force(world: World, o: np.ndarray, d: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Every ray against every object, one at a time, each object where it is at the ray's time."""
    out = np.full(len(d), np.inf)
    for i in range(len(d)):
        di = d[i] / math.sqrt(float(d[i] @ d[i]))
        best = math.inf
        for ob in world.obstacles:
            c = ob.motion.position_ned_m(float(t[i]))
            if isinstance(ob, Sphere):
                r = float(ray_sphere(o[i], di, c, np.asarray(ob.radius_m)))
            else:
                yaw = None if ob.yaw_rad == 0.0 else np.asarray(ob.yaw_rad)
                r = float(ray_box(o[i], di, c, ob.half_extents_m, yaw))
            best = min(best, r)
        if world.ground_down_m is not None:
            best = min(best, float(ray_plane_down(o[i], di, world.ground_down_m)))
        out[i] = best if best <= world.max_range_m else math.inf
    return out


def _random_world(rng: np.random.Generator) -> World:
    obs: list[Sphere | Box] = []
    for i in range(int(rng.integers(1, 6))):
        obs.append(
            Sphere(
                f"s{i}",
                float(rng.uniform(0.2, 3.0)),
                Motion.constant(rng.uniform(-30, 30, 3), rng.uniform(-15, 15, 3)),
            )
        )
    for i in range(int(rng.integers(0, 3))):
        wp = np.column_stack([[0.0, 0.05, 0.1], rng.uniform(-25, 25, (3, 3))])
        obs.append(Sphere(f"w{i}", float(rng.uniform(0.3, 2.0)), Motion.waypoints(wp)))
    for i in range(int(rng.integers(0, 4))):
        yaw = float(rng.uniform(-3, 3)) if i % 2 else 0.0
        motion = Motion.constant(rng.uniform(-30, 30, 3), rng.uniform(-5, 5, 3))
        obs.append(Box(f"b{i}", rng.uniform(0.3, 4.0, 3), motion, yaw))
    ground = float(rng.uniform(0, 20)) if rng.random() < 0.7 else None
    return World(tuple(obs), ground_down_m=ground, max_range_m=float(rng.uniform(20, 80)))


@pytest.mark.parametrize("seed", range(12))
def test_raycast_matches_brute_force(seed: int) -> None:
    rng = np.random.default_rng(seed)
    world = _random_world(rng)
    n = 181
    # a bundle like a scan's: origins along a short path, times over ~13 ms, all directions
    o = rng.uniform(-2, 2, 3) + np.linspace(0, 1, n)[:, None] * rng.uniform(-0.2, 0.2, 3)
    d = rng.normal(size=(n, 3))
    t = float(rng.uniform(0, 0.1)) + np.linspace(0.0, 0.0133, n)
    hits = world.raycast_hits(o, d, t)
    ref = _brute_force(world, o, d, t)
    finite = np.isfinite(ref)
    assert np.array_equal(np.isfinite(hits.ranges_m), finite)
    assert np.max(np.abs(hits.ranges_m[finite] - ref[finite]), initial=0.0) <= TOL_M
    assert np.all((hits.object_index >= 0) == finite)


def test_raycast_scalar_origin_and_time_broadcast() -> None:
    world = World((Sphere("s", 1.0, Motion.constant([10.0, 0.0, -5.0], [-1.0, 0.0, 0.0])),))
    d = np.array([[1.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # not unit: normalised
    r = world.raycast([0.0, 0.0, -5.0], d, 2.0)
    assert r[0] == pytest.approx(7.0, abs=1e-12) and r[1] == pytest.approx(7.0, abs=1e-12)
    assert r[2] == pytest.approx(5.0, abs=1e-12)  # the ground


def _cast_scan_reference(
    world: World, variant: Variant, start_s: float, pose_at: PoseFn, tilt_at: TiltFn | None
) -> tuple[np.ndarray, np.ndarray]:
    """The scan caster as first written: np.interp origins, one 3x3 product per beam."""
    i = np.arange(variant.n_values)
    angle_deg = variant.start_deg + i * (variant.resolution_cdeg / 100.0)
    times = start_s + ((i % variant.turns) + angle_deg / 360.0) * MIRROR_PERIOD_S
    d_s = beam_directions_scanner(np.radians(angle_deg))
    t_lo, t_hi = float(times.min()), float(times.max())
    sample_t = np.linspace(t_lo, t_hi, 3)
    poses = [pose_at(float(t)) for t in sample_t]
    origins = np.stack([p.origin_ned_m for p in poses])
    beam_o = np.stack([np.interp(times, sample_t, origins[:, k]) for k in range(3)], axis=1)
    nearest = np.clip(np.rint((times - t_lo) / max(t_hi - t_lo, 1e-12) * 2), 0, 2)
    rot = np.stack([p.rotation_ned_from_scanner for p in poses])[nearest.astype(int)]
    if tilt_at is not None:
        tilt = np.asarray(tilt_at(times), dtype=np.float64)  # type: ignore[arg-type]
        x = d_s[:, 0]
        d_s = np.stack([x * np.cos(tilt), d_s[:, 1], -x * np.sin(tilt)], axis=1)
    d_ned = np.einsum("nij,nj->ni", rot, d_s)
    return _brute_force(world, beam_o, d_ned, times), times


@pytest.mark.parametrize("name", ["head_on", "from_above", "static_box", "two_crossing"])
def test_cast_scan_matches_reference(name: str) -> None:
    sim = Simulation(load_scenario(str(SCENARIOS / f"{name}.toml")))
    emu = sim.emulators[sim.scenario.scanners[0].name]
    checked = 0
    for step in range(1, 551):
        sim.step(0.01)
        if step % 37:  # out of step with the nodding (1 s)
            continue
        start = sim.now_s - 0.03  # the vehicle's pose history covers the whole scan
        hits, times = cast_scan(emu.world, emu.variant, start, emu.pose_at, emu.tilt_at)
        ref, ref_times = _cast_scan_reference(
            emu.world, emu.variant, start, emu.pose_at, emu.tilt_at
        )
        assert np.allclose(times, ref_times, rtol=0.0, atol=1e-12)
        finite = np.isfinite(ref)
        assert np.array_equal(np.isfinite(hits.ranges_m), finite)
        assert np.max(np.abs(hits.ranges_m[finite] - ref[finite]), initial=0.0) <= TOL_M
        checked += int(finite.sum())
    assert checked > 0


# sha256 of the first 100 B0h telegrams the emulator built for each scenario (seeded noise), from
# the code before the fast paths: the same seed must still give the same bytes.
_GOLDEN = {
    "head_on": "6d765ddb18601332ee2340d3a1abf20a12e67d9eaf26566afc7ef4f49b436934",
    "from_above": "8188db72a9058b7f2f7835bf24e32cfe3359e32c15dc9346857e6cee38b78aa0",
    "static_box": "2f16450379b5cf647049cfd81ec671f1aa16ed50fe53d6246959dbc1af3ff0c4",
}


@pytest.mark.parametrize("name", sorted(_GOLDEN))
def test_same_seed_same_telegrams_as_before(name: str) -> None:
    sim = Simulation(load_scenario(str(SCENARIOS / f"{name}.toml")))
    emu = sim.emulators[sim.scenario.scanners[0].name]
    telegrams: list[bytes] = []
    k = 0
    while len(telegrams) < 100:
        sim.step(0.01)
        # each scan once its last turn is over, in order (as the stream sends them)
        while emu._scan_start_s(k) + emu.variant.scan_period_s <= sim.now_s:
            telegrams.append(emu._scan_telegram(k))
            k += 1
    assert hashlib.sha256(b"".join(telegrams[:100])).hexdigest() == _GOLDEN[name]


def test_variant_tables() -> None:
    for v in (Variant(180, 50), Variant(180, 100), Variant(100, 25), Variant(100, 50)):
        off = v.beam_offsets_s()
        assert v.completion_offset_s == float(off.max())
        off[0] = -1.0  # a copy: the cached table is untouched
        assert v.beam_offsets_s()[0] >= 0.0


def test_rotation_zyx_is_the_product() -> None:
    rng = np.random.default_rng(3)
    for _ in range(200):
        r, p, y = (float(a) for a in rng.uniform(-4, 4, 3))
        ref = rotation_z(y) @ rotation_y(p) @ rotation_x(r)
        assert np.max(np.abs(rotation_zyx(r, p, y) - ref)) <= 1e-15


def test_raycast_edge_cases_match_brute_force() -> None:
    """No rays, one ray, no obstacles, no ground, a ray lying in a box face's plane (0 * inf =
    NaN in the slabs, ignored as np.fmin/np.fmax do), rays from inside a sphere and a box."""
    shapes = (
        Box("axis", np.array([1.0, 1.0, 1.0]), Motion.constant([5.0, 0.0, -5.0])),
        Box("yawed", np.array([2.0, 0.5, 1.0]), Motion.constant([-6.0, 3.0, -4.0]), 0.7),
        Sphere("inside", 2.0, Motion.constant([0.0, -8.0, -5.0]), reflectivity=0.4),
    )
    o = np.array(
        [[0.0, 1.0, -5.0], [0.0, 0.0, -4.5], [0.0, -8.0, -5.0], [5.0, 0.0, -5.0], [0, 0, -5]]
    )
    d = np.array(
        [[1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-1, 0.5, 0.2]]
    )
    t = np.zeros(len(o))
    for world in (
        World(shapes, ground_down_m=0.0),
        World(shapes, ground_down_m=None),
        World((), ground_down_m=0.0),
        World((), ground_down_m=None),
    ):
        empty = world.raycast_hits(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))
        assert empty.ranges_m.shape == (0,) and empty.object_index.shape == (0,)
        hits = world.raycast_hits(o, d, t)
        ref = _brute_force(world, o, d, t)
        finite = np.isfinite(ref)
        assert np.array_equal(np.isfinite(hits.ranges_m), finite)
        assert np.max(np.abs(hits.ranges_m[finite] - ref[finite]), initial=0.0) <= TOL_M
        one = world.raycast_hits(o[1], d[1:2], 0.0)
        assert one.ranges_m.shape == (1,)
        assert one.ranges_m[0] == hits.ranges_m[1] or not finite[1]
        if world.obstacles:
            assert hits.object_index[1] == 0 and hits.ranges_m[1] == pytest.approx(4.0)
            assert hits.object_index[2] == 2 and hits.ranges_m[2] == pytest.approx(2.0)
            assert hits.reflectivity[2] == 0.4
            assert hits.object_index[3] == 0 and hits.ranges_m[3] == pytest.approx(1.0)
        else:
            ground = len(world.obstacles) if world.ground_down_m is not None else -1
            assert np.all(hits.object_index == np.where(finite, ground, -1))


@pytest.mark.parametrize("seed", range(6))
def test_raycast_cull_keeps_grazing_hits(seed: int) -> None:
    """Rays aimed at the rims of spheres and boxes (within ~1e-9 of tangent, near and far): the
    kernel's bounding-sphere cull must keep every pair the exact test would hit."""
    rng = np.random.default_rng(100 + seed)
    obs: list[Sphere | Box] = []
    for i in range(6):
        c = rng.normal(size=3)
        c *= float(rng.uniform(1.5, 79.0)) / float(np.linalg.norm(c))
        if i % 2:
            obs.append(Sphere(f"s{i}", float(rng.uniform(0.05, 1.0)), Motion.constant(c)))
        else:
            yaw = float(rng.uniform(-3, 3))
            obs.append(Box(f"b{i}", rng.uniform(0.05, 1.0, 3), Motion.constant(c), yaw))
    world = World(tuple(obs), ground_down_m=None)
    dirs = []
    for ob in obs:
        c = ob.motion.position_ned_m(0.0)
        r = ob.radius_m if isinstance(ob, Sphere) else float(np.linalg.norm(ob.half_extents_m))
        for _ in range(60):
            u = rng.normal(size=3)
            u -= u.dot(c) / c.dot(c) * c  # perpendicular to the line of sight
            u /= np.linalg.norm(u)
            target = c + u * r * (1.0 + float(rng.uniform(-1e-9, 1e-9)))
            dirs.append(target / np.linalg.norm(target))
    d = np.array(dirs)
    o = np.zeros_like(d)
    t = np.zeros(len(d))
    hits = world.raycast_hits(o, d, t)
    ref = _brute_force(world, o, d, t)
    finite = np.isfinite(ref)
    assert 20 < int(finite.sum()) < len(d) - 20  # grazing: some hit, some miss
    assert np.array_equal(np.isfinite(hits.ranges_m), finite)
    assert np.max(np.abs(hits.ranges_m[finite] - ref[finite]), initial=0.0) <= TOL_M


@pytest.mark.parametrize(
    "variant", [Variant(180, 50), Variant(180, 100), Variant(100, 25), Variant(100, 50)]
)
@pytest.mark.parametrize("nodding", [False, True])
def test_cast_scan_kernel_every_variant(variant: Variant, nodding: bool) -> None:
    """The beam-geometry kernel against the reference caster: a yawing, climbing vehicle (the
    three pose samples differ in origin and orientation), with and without a nodding tilt."""
    from sitl_mock.world import ScannerMount, ScannerPose

    mount = ScannerMount.from_rpy_deg([0.2, 0.0, 0.1], [0.0, -20.0, 0.0])  # looks down a little

    def pose_at(t: float) -> ScannerPose:
        yaw, pitch = 1.5 * t, 0.05 * math.sin(7.0 * t)
        return mount.pose_in_ned(
            [6.0 * t, -2.0 * t, -10.0 - 1.0 * t], rotation_zyx(0.1, pitch, yaw)
        )

    def tilt_at(t: np.ndarray) -> np.ndarray:
        return 0.3 * np.sin(2.0 * np.pi * np.asarray(t))

    rng = np.random.default_rng(5)
    lift = np.array([0.0, 0.0, -10.0])
    obstacles: list[Sphere | Box] = [
        Sphere(f"s{i}", 1.0, Motion.constant(rng.uniform(-25, 25, 3) + lift, [1.0, 0.0, 0.0]))
        for i in range(12)
    ]
    obstacles.append(Box("b", np.array([3.0, 1.0, 2.0]), Motion.constant([8.0, 3.0, -9.0]), 0.4))
    world = World(tuple(obstacles), ground_down_m=0.0)
    tilt: TiltFn | None = tilt_at if nodding else None  # type: ignore[assignment]
    for start in (0.0, 0.37, 1.91):
        hits, times = cast_scan(world, variant, start, pose_at, tilt)
        ref, ref_times = _cast_scan_reference(world, variant, start, pose_at, tilt)
        assert np.allclose(times, ref_times, rtol=0.0, atol=1e-12)
        finite = np.isfinite(ref)
        assert finite.sum() > 10
        assert np.array_equal(np.isfinite(hits.ranges_m), finite)
        assert np.max(np.abs(hits.ranges_m[finite] - ref[finite]), initial=0.0) <= TOL_M
