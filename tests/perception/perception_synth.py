"""Seeded scans and pose histories for perception's bit-for-bit tests (the fused calls against
the calls they fuse, reused output arrays against fresh ones), and their exact comparisons.
(Importable as ``perception_synth``: tests/perception/conftest.py puts this folder on sys.path.)"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray
from perception_simscan import ANGLES_361, SimScanner

from companion.perception import BeamTimingModel, ScannerMount
from companion.perception.points import ScanPoints, scan_to_points
from companion.perception.segmentation import Measurements, SegmentationConfig, segment_scan
from companion.types import PoseSample
from drivers.lms2xx.scan import Scan, SpecialValue
from sitl_mock.world import Obstacle, World, sphere

F64 = NDArray[np.float64]


def history(rng: np.random.Generator, n: int, t0: float) -> list[PoseSample]:
    dt = rng.uniform(0.004, 0.03)
    att = rng.uniform(-0.2, 0.2, 3)
    rate = rng.normal(0.0, 1.0, 3) if rng.random() < 0.5 else np.zeros(3)
    pos, vel = rng.normal(0.0, 5.0, 3), rng.normal(0.0, 3.0, 3)
    pos[2] = -abs(pos[2]) - 5.0  # above the ground
    out = []
    for i in range(n):
        t = t0 + dt * i
        a = att + rate * (t - t0)
        out.append(PoseSample(float(t), pos + vel * (t - t0), vel.copy(), a[0], a[1], a[2]))
    return out


def scan(rng: np.random.Generator, n: int, received_s: float, kind: str) -> Scan:
    angles = np.radians(np.arange(n) * (1.0 if n <= 181 else 0.5))
    # objects: runs of near returns in a far background, some beams of sky
    ranges = np.full(n, 40.0) + rng.normal(0.0, 0.02, n)
    for _ in range(rng.integers(0, 8)):
        a = int(rng.integers(0, max(n, 1)))
        ranges[a : a + int(rng.integers(1, 12))] = rng.uniform(2.0, 30.0)
    ranges = np.round(ranges, 2)
    codes = np.zeros(n, dtype=np.uint8)
    codes[rng.random(n) < 0.2] = SpecialValue.NO_ECHO
    if kind == "sky":
        codes[:] = SpecialValue.NO_ECHO
    elif kind == "odd":
        codes[rng.random(n) < 0.1] = SpecialValue.DAZZLED
        codes[rng.random(n) < 0.05] = SpecialValue.CHANNEL1_ERROR
        ranges[rng.random(n) < 0.05] = np.nan  # MEASURED, but NaN
        ranges[rng.random(n) < 0.03] = np.inf
    ranges[codes != SpecialValue.MEASURED] = np.nan
    return Scan(ranges, codes, angles, "cm", 0, received_s)


def same_points(a: ScanPoints, b: ScanPoints) -> None:
    for f in dataclasses.fields(ScanPoints):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            assert isinstance(y, np.ndarray) and x.dtype == y.dtype, f.name
            np.testing.assert_array_equal(x, y, err_msg=f.name)
        elif isinstance(x, float) and math.isnan(x):
            assert isinstance(y, float) and math.isnan(y), f.name
        else:
            assert x == y, f.name


def same_measurements(a: Measurements, b: Measurements) -> None:
    assert type(a) is type(b) is Measurements
    for name, x, y in zip(a.arrays._fields, a.arrays, b.arrays, strict=True):
        assert x.dtype == y.dtype and x.shape == y.shape, name
        if name in ("points_ne_m", "points_uv_m"):  # (the kept returns' rows: the rest unused)
            end = int(a.arrays.ne_offsets[-1])
            assert end == int(b.arrays.ne_offsets[-1])
            x, y = x[:end], y[:end]
        np.testing.assert_array_equal(x, y, err_msg=name)
    assert len(a) == len(b)
    for m, n in zip(a, b, strict=True):
        assert (m.time_s, m.radius_m, m.n_points, m.scanner, m.occluded) == (
            n.time_s, n.radius_m, n.n_points, n.scanner, n.occluded,
        )  # fmt: skip
        np.testing.assert_array_equal(m.center_ned_m, n.center_ned_m)


# -- nodding-mount scans of a simulated world (the tracker's bit-for-bit tests) -----------------
NOD_RAD = math.radians(4.0)


class SineNod:
    """A tilt source nodding +-``amplitude_rad`` at 1 Hz: tilted scan planes, so tracks become
    sphere-like (arc fits run)."""

    def __init__(self, amplitude_rad: float = NOD_RAD) -> None:
        self.amplitude_rad = amplitude_rad

    def at(self, t: float) -> float:
        return self.amplitude_rad * math.sin(2 * math.pi * t)

    def tilt_rad_at(self, times_s: F64) -> tuple[F64, NDArray[np.bool_]]:
        t = np.asarray(times_s, dtype=np.float64)
        return self.amplitude_rad * np.sin(2 * np.pi * t), np.ones(t.shape[0], dtype=bool)

    def problem(self, now_s: float) -> str:
        return ""


def random_balls(
    rng: np.random.Generator,
    n: int,
    x_m: tuple[float, float],
    y_m: tuple[float, float],
    down_m: tuple[float, float],
    speed_m_s: float,
) -> tuple[Obstacle, ...]:
    """``n`` spheres s0.. of radius 0.3-0.9 m, uniform in the box, moving level at up to
    ``speed_m_s`` along each axis (drawn radius, x, y, down, vx, vy, ball after ball)."""
    balls = []
    for k in range(n):
        radius = float(rng.uniform(0.3, 0.9))
        x, y, down = (float(rng.uniform(*span)) for span in (x_m, y_m, down_m))
        vx, vy = (float(rng.uniform(-speed_m_s, speed_m_s)) for _ in range(2))
        balls.append(sphere(f"s{k}", radius, [x, y, down], [vx, vy, 0.0]))
    return tuple(balls)


def world_scans(
    world: World,
    vehicle: Callable[[float], PoseSample],
    nod: SineNod | None,
    dropout_rate: float,
    seed: int,
    n: int,
) -> list[tuple[Measurements, ScanPoints]]:
    """``n`` scans at 37.5 scans/s from 0.5 s of ``world`` seen from ``vehicle``: points and
    segments as perception makes them, on a level mount (``nod`` None: the fixed-tilt path) or
    a nodding one."""
    sim = SimScanner(
        world,
        vehicle,
        tilt_at=nod.at if nod is not None else (lambda t: 0.0),
        dropout_rate=dropout_rate,
        rng=np.random.default_rng(seed),
        angles_rad=ANGLES_361.copy(),
    )
    mount = ScannerMount(tilt=nod) if nod is not None else ScannerMount()
    timing = BeamTimingModel(baud=500_000)
    out = []
    for k in range(n):
        t = 0.5 + k / 37.5
        points = scan_to_points(sim.scan(t), mount, sim.poses(t - 1.0, t), timing)
        out.append((segment_scan(points, SegmentationConfig()), points))
    return out
