"""Seeded scans and pose histories for perception's bit-for-bit tests (the fused calls against
the calls they fuse, reused output arrays against fresh ones), and their exact comparisons.
(Importable as ``perception_synth``: tests/perception/conftest.py puts this folder on sys.path.)"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from companion.perception.points import ScanPoints
from companion.perception.segmentation import Measurements
from companion.types import PoseSample
from drivers.lms2xx.scan import Scan, SpecialValue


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
