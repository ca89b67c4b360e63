"""Adversarial review of reuse.ArrayPool in Perception (round 10): a reader keeps every kind of
thing one can take from a ScanResult or a PerceptionSnapshot (the arrays, views, slices, .T,
reshape, np.asarray, memoryviews, np.frombuffer of them, a compiled function's view of them,
elements, rows, the Measurement and TrackEstimate objects, the points object, a dataclass
holding some, a list of snapshots) across scans of varying lengths, tilts, empty, broken and
rejected scans; whatever is kept must keep its values while later scans reuse the pools."""

from __future__ import annotations

import dataclasses
import enum
import gc
from collections.abc import Callable
from typing import Any, cast

import numba
import numpy as np
import pytest
from numpy.typing import NDArray

from companion.autopilot.state import pose_window
from companion.errors import LocalUsageError
from companion.perception.mount import FixedTilt, ProfileTilt, ScannerMount
from companion.perception.pipeline import Perception
from companion.perception.segmentation import Measurements
from companion.perception.snapshot import StackedTracks
from companion.types import PoseSample
from drivers.encoder.profile import SweepProfile
from drivers.lms2xx.scan import Scan, SpecialValue

F64 = NDArray[np.float64]

# (a compiled function returning a view of its argument: numba's result refers to the argument
# through its own MemInfo object, not through numpy's base chain)
_kernel_view = cast(Callable[[Any], Any], numba.njit(lambda a: a[::-1]))


@dataclasses.dataclass
class _Holder:
    a: object
    b: object


def _freeze(x: object, depth: int = 0) -> object:
    """x's values as plain Python, deep (what a reader holding x sees)."""
    if depth > 6:
        return "..."
    if isinstance(x, np.ndarray):
        return ("a", x.dtype.str, x.shape, np.ascontiguousarray(x).tobytes())
    if isinstance(x, memoryview):
        return ("m", x.format, x.shape, x.tobytes())
    if isinstance(x, np.generic):
        return ("g", x.tobytes())
    if isinstance(x, float):
        return ("f", x.hex())
    if isinstance(x, (int, str, bool, type(None))):
        return x
    if isinstance(x, enum.Enum):
        return x.name
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return tuple(_freeze(getattr(x, f.name), depth + 1) for f in dataclasses.fields(x))
    if isinstance(x, (list, tuple, StackedTracks, Measurements)):
        return [_freeze(e, depth + 1) for e in x]
    raise AssertionError(f"cannot freeze {type(x)}")


def _derived(a: Any) -> list[object]:
    """Things a reader may keep of one array."""
    out: list[object] = [a, a[:], a.T, a.reshape(-1), np.asarray(a), a.view(), memoryview(a)]
    if a.size:
        out += [a[0], a.flat[0], a[..., :1], np.lib.stride_tricks.as_strided(a)]
        if a.flags.c_contiguous:
            out.append(np.frombuffer(memoryview(a).cast("B"), dtype=a.dtype))
            out.append(memoryview(a).cast("B"))
        if a.dtype == np.float64 and a.ndim <= 2:
            out.append(_kernel_view(a))
    return out


def _arrays_of(r: Any, snap: Any) -> list[NDArray[Any]]:
    arrays: list[Any] = []
    if r.points is not None:
        for f in dataclasses.fields(r.points):
            v = getattr(r.points, f.name)
            if isinstance(v, np.ndarray):
                arrays.append(v)
        arrays.append(r.points.mid_rows) if hasattr(r.points, "mid_rows") else None
    if isinstance(r.measurements, Measurements):
        arrays += [v for v in r.measurements.arrays if isinstance(v, np.ndarray)]
        arrays += list(r.measurements.rows)
        for m in r.measurements:
            arrays += [getattr(m, f.name) for f in dataclasses.fields(m)]
    arrays += [snap.vehicle_position_ned_m, snap.vehicle_velocity_ned_m_s]
    if isinstance(snap.tracks, StackedTracks):
        tr = snap.tracks
        arrays += [tr.state_ned, tr.rel_ned, tr.covariance, tr.flags, tr.radius_m]
        arrays += [tr.p_rel_ned_m, tr.v_obstacle_ned_m_s]
        for t in tr:
            arrays += [getattr(t, f.name) for f in dataclasses.fields(t)]
    return [a for a in arrays if isinstance(a, np.ndarray)]


def _fail(*args: object, **kwargs: object) -> object:
    raise RuntimeError("mid-scan")


def _history(rng: np.random.Generator, n: int, t0: float) -> list[PoseSample]:
    vel = rng.normal(0.0, 1.0, 3)
    pos = np.array([0.0, 0.0, -10.0])
    return [
        PoseSample(t0 + 0.01 * i, pos + vel * 0.01 * i, vel.copy(), 0.02, -0.01, 0.3)
        for i in range(n)
    ]


def _scan(rng: np.random.Generator, n: int, received_s: float, kind: str) -> Scan:
    step = 1.0 if n <= 181 else 0.5
    angles = np.radians(np.arange(n) * step)
    ranges = np.full(n, 40.0) + rng.normal(0.0, 0.02, n)
    scene = np.random.default_rng(0 if rng.random() < 0.85 else 1)  # (repeated scenes: tracks form)
    for _ in range(int(scene.integers(2, 10))):  # (objects at angles, whatever the grid)
        a_deg, w_deg, r_m = (
            scene.uniform(0.0, 170.0),
            scene.uniform(3.0, 12.0),
            scene.uniform(3, 25),
        )
        ranges[(angles >= np.radians(a_deg)) & (angles <= np.radians(a_deg + w_deg))] = r_m
    ranges = np.round(ranges, 2)
    codes = np.zeros(n, dtype=np.uint8)
    codes[rng.random(n) < 0.1] = SpecialValue.NO_ECHO
    if kind == "sky":
        codes[:] = SpecialValue.NO_ECHO
    elif kind == "odd":
        codes[rng.random(n) < 0.1] = SpecialValue.DAZZLED
        ranges[rng.random(n) < 0.05] = np.nan
        ranges[rng.random(n) < 0.03] = np.inf
    ranges[codes != SpecialValue.MEASURED] = np.nan
    if kind == "readonly":
        ranges.setflags(write=False)
        codes.setflags(write=False)
    if kind == "short_codes":  # (codes not one per beam)
        codes = codes[: max(n - 3, 0)]
    return Scan(ranges, codes, angles, "cm", 0, received_s)


_KINDS = ["plain"] * 6 + ["sky", "odd", "readonly", "short_codes", "empty", "stale", "raise"]
_TILTS: dict[str, Callable[[], Any]] = {
    "fixed": lambda: FixedTilt(0.0),
    "fixed_tilted": lambda: FixedTilt(-7.5),
    "profile": lambda: ProfileTilt(SweepProfile(amplitude_deg=10.0, period_s=0.7)),
}


@pytest.mark.parametrize("seed", range(4))
def test_everything_a_reader_keeps_keeps_its_values(seed: int) -> None:
    rng = np.random.default_rng(1000 + seed)
    tilt = list(_TILTS)[seed % len(_TILTS)]
    per = Perception([ScannerMount(name="front", tilt=_TILTS[tilt]())])
    kept: list[tuple[str, object, object]] = []  # (what, thing, its values then)
    snapshots: list[object] = []  # (a list of snapshots, as a tool might keep)
    t = 10.0
    with_tracks = 0
    raised = 0
    for i in range(70):
        kind = _KINDS[int(rng.integers(0, len(_KINDS)))]
        n = int(rng.choice([181, 181, 181, 181, 361, 101, 17]))
        t += 0.0134
        poses = pose_window(_history(np.random.default_rng(seed), 80, t - 0.5))
        # (stale: older than the last scan, rejected)
        scan = _scan(rng, 0 if kind == "empty" else n, t - 0.5 if kind == "stale" else t, kind)
        if kind == "raise":  # (an error mid-scan: the tracker fails after the points are made)
            with pytest.MonkeyPatch.context() as mp:
                mp.setattr(per.tracker, "process_flat", _fail)
                try:  # (a scan rejected before the tracker returns)
                    per.process_scan(scan, poses)
                except RuntimeError as e:
                    assert str(e) == "mid-scan"
                    raised += 1
            continue
        try:
            r = per.process_scan(scan, poses)
        except LocalUsageError:  # (codes not one per beam: the caller's error, refused)
            assert kind == "short_codes"
            raised += 1
            continue
        snap = per.snapshot(t + float(rng.uniform(0.0, 0.02)), poses)
        if isinstance(snap.tracks, StackedTracks) and len(snap.tracks):
            with_tracks += 1
        things: list[tuple[str, object]] = [("result", r), ("snapshot", snap)]
        things += [("points", r.points), ("measurements", r.measurements)]
        things += [("tracks", snap.tracks), ("track objects", list(snap.tracks))]
        things += [("measurement objects", list(r.measurements))]
        for j, a in enumerate(_arrays_of(r, snap)):
            things += [(f"array {j} form {k}", d) for k, d in enumerate(_derived(a))]
        pick = rng.random(len(things)) < 0.03
        for (what, thing), p in zip(things, pick, strict=True):
            if p:
                kept.append((f"scan {i} {kind} n={n}: {what}", thing, _freeze(thing)))
        if rng.random() < 0.2:
            h = _Holder(things[int(rng.integers(0, len(things)))][1], snap.tracks)
            kept.append((f"scan {i}: holder", h, _freeze(h)))
        if rng.random() < 0.1:
            snapshots.append(snap)
        del r, snap, things, pick
        if i % 10 == 0:
            # (the young generations: a full collection walks the whole test process's heap,
            # ~0.3 s late in a suite run; the pools take the same sets again with gc disabled
            # as with full collections, reference counting alone frees what is dropped)
            gc.collect(1)
        for what, thing, values in kept[-40:]:  # (the newest, checked as the scans go on)
            assert _freeze(thing) == values, what
    assert with_tracks > 5
    assert len(kept) > 100
    assert raised > 0
    for what, thing, values in kept:
        assert _freeze(thing) == values, what
    # and the pools were used: sets taken again while things were kept
    assert per._snapshot_arrays.keys
    assert bool(per._scan_arrays.keys) == (tilt != "profile")
