"""Tracking accuracy and cost of companion.perception on seeded mock runs.

Scans come from the mock LMS291's own optics and sensor model (sitl_mock.lms291: beams cast at
their interleaved times, datasheet noise 10 mm 1-sigma plus a per-sensor bias of up to +-50 mm
in cm mode, rounded to the centimetre), then go through perception exactly as in the daemon.
A sphere (radius 0.5 m) crosses the field of view at 2 m/s at 5, 15 and 30 m range; errors are
3D, against World.obstacle_states, from 0.5 s after the track is confirmed.
Targets (issue 5): velocity RMS <= 0.25 m/s, position RMS <= 0.10 m, <= 1 ms median per
361-value scan with 10 tracks on one core.

Per-scan cost (issue 6): ``stream_run`` feeds a 75 scans/s stream of 361-value scans of ten
balls (each scan cast at its own beam times) and reports the median CPU time of
``Perception.process_scan`` and of its stages; target <= 0.35 ms per scan. (Issue-6 work on
perception: ``timing_run``'s median went from 0.83 to ~0.5 ms CPU on the shared 2-core dev VM;
then kernels, and the Python around them (no Measurement objects per scan, the tracks' state
kept stacked): ``stream_run``'s median from 0.175 to ~0.10 ms, segmentation 44 -> 11 us,
tracking 106 -> 65 us, snapshot 52 -> 27 us with the stacked snapshot rows.)
The p99 of the same stream is printed for information, and ``nodding_run`` times the ten balls
seen by a nodding mount (+-4 deg at 1 Hz), where tilted scan planes make most tracks
sphere-like: the cost of the sphere-cut height model (arc fits, sphere_centre_from_cut).
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from companion.perception import (
    BeamTimingModel,
    FixedTilt,
    Perception,
    PerceptionConfig,
    ProfileTilt,
    TiltSource,
)
from companion.perception import ScannerMount as PerceptionMount
from companion.perception.points import scan_to_points
from companion.perception.segmentation import segment_scan
from companion.types import PoseSample
from drivers.encoder.profile import SweepProfile
from drivers.lms2xx.scan import Scan
from sitl_mock.lms291.optics import Variant, cast_scan
from sitl_mock.lms291.sensor_model import SensorModel
from sitl_mock.world import ScannerMount, World, sphere

BAUD = 500_000
VARIANT = Variant(180, 50)
WIRE_S = (2 * VARIANT.n_values + 10) * 10.0 / BAUD
VEHICLE = np.array([0.0, 0.0, -10.0])


def _vehicle_at(t: float) -> PoseSample:
    return PoseSample(t, VEHICLE.copy(), np.zeros(3), 0.0, 0.0, 0.0)


def _scans(
    world: World, seed: int, duration_s: float, nod: SweepProfile | None = None
) -> list[Scan]:
    model = SensorModel(rng=np.random.default_rng(seed))
    pose_at = ScannerMount().pose_fn(_vehicle_at)
    tilt_at = None if nod is None else nod.tilt_rad
    out: list[Scan] = []
    k = 0
    while True:
        start = 0.01 + k * VARIANT.scan_period_s
        received = start + VARIANT.completion_offset_s + WIRE_S
        if received > duration_s:
            return out
        hits, _ = cast_scan(world, VARIANT, start, pose_at, tilt_at)
        r, codes = model.measure_m(hits, "cm")
        r = np.round(r, 2)  # cm mode
        out.append(Scan(r, codes, VARIANT.angles_rad(), "cm", 0x10, received))
        k += 1


def _poses_until(t: float) -> list[PoseSample]:
    return [_vehicle_at(t - 0.02 * k) for k in range(25, -1, -1)]


def accuracy_run(
    range_m: float, seed: int, duration_s: float = 4.0, nod: SweepProfile | None = None
) -> dict[str, float]:
    v = np.array([0.0, 2.0, 0.0])
    ball = sphere("ball", 0.5, [range_m, -3.0, -10.0], v)
    world = World((ball,), ground_down_m=0.0)
    tilt: TiltSource = FixedTilt() if nod is None else ProfileTilt(nod)
    per = Perception(
        [PerceptionMount(tilt=tilt)], PerceptionConfig(timing=BeamTimingModel(baud=BAUD))
    )
    first_return_s = confirmed_s = None
    v_err, p_err = [], []
    for scan in _scans(world, seed, duration_s, nod):
        t = scan.received_s
        if first_return_s is None and np.isfinite(scan.ranges_m).any():
            first_return_s = t
        per.process_scan(scan, _poses_until(t))
        snap = per.snapshot(t, _poses_until(t))
        if not snap.tracks:
            continue
        if confirmed_s is None:
            confirmed_s = t
        if t < confirmed_s + 0.5:
            continue
        truth = world.obstacle_states(t)[0]
        tr = min(
            snap.tracks, key=lambda x: float(np.linalg.norm(x.position_ned_m - truth.center_ned_m))
        )
        v_err.append(float(np.sum((tr.v_obstacle_ned_m_s - truth.velocity_ned_m_s) ** 2)))
        p_err.append(float(np.sum((tr.position_ned_m - truth.center_ned_m) ** 2)))
    assert first_return_s is not None and confirmed_s is not None
    return {
        "v_rms": float(np.sqrt(np.mean(v_err))),
        "p_rms": float(np.sqrt(np.mean(p_err))),
        "confirm_s": confirmed_s - first_return_s,
    }


def timing_run(n_obstacles: int = 10, n_scans: int = 300) -> tuple[float, float, float, int]:
    rng = np.random.default_rng(7)
    obstacles = []
    for i in range(n_obstacles):
        bearing = np.radians(10 + 160 * i / (n_obstacles - 1))  # spread across the field
        r = rng.uniform(6.0, 30.0)
        pos = [r * np.sin(bearing), -r * np.cos(bearing), -10.0]
        obstacles.append(sphere(f"s{i}", 0.5, pos, rng.normal(0.0, 0.5, 3) * [1, 1, 0]))
    world = World(tuple(obstacles), ground_down_m=0.0)
    per = Perception([PerceptionMount()], PerceptionConfig(timing=BeamTimingModel(baud=BAUD)))
    scans = _scans(world, 3, 0.5 + n_scans * VARIANT.scan_period_s)
    poses = [_poses_until(s.received_s) for s in scans]
    per_scan, with_snap, wall = [], [], []
    # CPU time of this process: the figure for "one core", independent of other load on the
    # machine; wall time is printed too.
    cpu: Callable[[], float] = time.process_time
    for i, (scan, pz) in enumerate(zip(scans, poses, strict=True)):
        w0 = time.perf_counter()
        t0 = cpu()
        per.process_scan(scan, pz)
        t1 = cpu()
        w1 = time.perf_counter()
        per.snapshot(scan.received_s, pz)
        t2 = cpu()
        if i >= 20:  # once the tracks are confirmed
            per_scan.append(t1 - t0)
            with_snap.append(t2 - t0)
            wall.append(w1 - w0)
    n_tracks = len(per.snapshot(scans[-1].received_s, poses[-1]).tracks)
    return (
        float(np.median(per_scan)) * 1e3,
        float(np.median(with_snap)) * 1e3,
        float(np.median(wall)) * 1e3,
        n_tracks,
    )


def _ten_balls(seed: int = 7) -> World:
    rng = np.random.default_rng(seed)
    obstacles = []
    for i in range(10):
        bearing = np.radians(10 + 160 * i / 9)  # spread across the field
        r = rng.uniform(6.0, 30.0)
        pos = [r * np.sin(bearing), -r * np.cos(bearing), -10.0]
        obstacles.append(sphere(f"s{i}", 0.5, pos, rng.normal(0.0, 0.5, 3) * [1, 1, 0]))
    return World(tuple(obstacles), ground_down_m=0.0)


def stream_run(n_scans: int = 400, rate_hz: float = 75.0, seed: int = 3) -> dict[str, float]:
    """Median CPU microseconds per scan: process_scan, snapshot, and the stages on their own
    (points, segmentation; tracking = the rest of process_scan)."""
    world = _ten_balls()
    model = SensorModel(rng=np.random.default_rng(seed))
    pose_at = ScannerMount().pose_fn(_vehicle_at)
    scans: list[Scan] = []
    for k in range(n_scans):
        start = 0.01 + k / rate_hz  # a new 361-value scan every 1/75 s, cast at its beam times
        hits, _ = cast_scan(world, VARIANT, start, pose_at, None)
        r, codes = model.measure_m(hits, "cm")
        received = start + VARIANT.completion_offset_s + WIRE_S
        scans.append(Scan(np.round(r, 2), codes, VARIANT.angles_rad(), "cm", 0x10, received))
    poses = [_poses_until(s.received_s) for s in scans]
    cfg = PerceptionConfig(timing=BeamTimingModel(baud=BAUD))
    mount = PerceptionMount()
    per = Perception([mount], cfg)
    cpu = time.process_time
    rows = []
    for i, (scan, pz) in enumerate(zip(scans, poses, strict=True)):
        t0 = cpu()
        per.process_scan(scan, pz)
        t1 = cpu()
        per.snapshot(scan.received_s, pz)
        t2 = cpu()
        pts = scan_to_points(scan, mount, pz, cfg.timing, cfg.max_pose_extrapolation_s)
        t3 = cpu()
        segment_scan(pts, cfg.segmentation)
        t4 = cpu()
        if i >= 20:  # once the tracks are confirmed
            rows.append((t1 - t0, t2 - t1, t3 - t2, t4 - t3))
    med = np.median(np.array(rows), axis=0) * 1e6
    n_tracks = len(per.snapshot(scans[-1].received_s, poses[-1]).tracks)
    return {
        "process_us": float(med[0]),
        "process_p99_us": float(np.percentile([r[0] for r in rows], 99) * 1e6),
        "snapshot_us": float(med[1]),
        "points_us": float(med[2]),
        "segment_us": float(med[3]),
        "tracking_us": float(med[0] - med[2] - med[3]),
        "tracks": float(n_tracks),
    }


def nodding_run(duration_s: float = 6.0, seed: int = 5) -> dict[str, float]:
    """CPU microseconds of ``Perception.process_scan`` per scan (median, p99) on the ten balls
    seen by a nodding mount (+-4 deg at 1 Hz): tilted scan planes make most tracks sphere-like,
    so this is the cost of the sphere-cut height model (arc fits, sphere_centre_from_cut)."""
    nod = SweepProfile(amplitude_deg=4.0, period_s=1.0)
    scans = _scans(_ten_balls(), seed, duration_s, nod)
    poses = [_poses_until(s.received_s) for s in scans]
    per = Perception(
        [PerceptionMount(tilt=ProfileTilt(nod))],
        PerceptionConfig(timing=BeamTimingModel(baud=BAUD)),
    )
    cpu = time.process_time
    times = []
    for i, (scan, pz) in enumerate(zip(scans, poses, strict=True)):
        t0 = cpu()
        per.process_scan(scan, pz)
        t1 = cpu()
        if i >= 20:  # once the tracks are confirmed
            times.append(t1 - t0)
    us = np.array(times) * 1e6
    n_tracks = len(per.snapshot(scans[-1].received_s, poses[-1]).tracks)
    return {
        "process_us": float(np.median(us)),
        "process_p99_us": float(np.percentile(us, 99)),
        "tracks": float(n_tracks),
    }


def main() -> None:
    print("sphere r=0.5 m crossing at 2 m/s, LMS291 0.5 deg cm mode (mock optics + sensor model)")
    print(f"{'range':>6} {'seeds':>5} {'v RMS m/s':>10} {'p RMS m':>8} {'confirm s':>10}")
    worst_v = worst_p = 0.0
    for rng_m in (5.0, 15.0, 30.0):
        runs = [accuracy_run(rng_m, seed) for seed in (1, 2, 3)]
        v = float(np.sqrt(np.mean([r["v_rms"] ** 2 for r in runs])))
        p = float(np.sqrt(np.mean([r["p_rms"] ** 2 for r in runs])))
        c = max(r["confirm_s"] for r in runs)
        worst_v, worst_p = max(worst_v, v), max(worst_p, p)
        print(f"{rng_m:>5.0f}m {len(runs):>5} {v:>10.3f} {p:>8.3f} {c:>10.3f}")
    nod = SweepProfile(amplitude_deg=4.0, period_s=1.0)
    runs = [accuracy_run(15.0, seed, 5.0, nod) for seed in (1, 2, 3)]
    v = float(np.sqrt(np.mean([r["v_rms"] ** 2 for r in runs])))
    p = float(np.sqrt(np.mean([r["p_rms"] ** 2 for r in runs])))
    c = max(r["confirm_s"] for r in runs)
    print(
        f"{'15m':>6} {len(runs):>5} {v:>10.3f} {p:>8.3f} {c:>10.3f}   nodding +-4 deg at 1 Hz "
        "(information only: 3D error, height from the sweep)"
    )
    print(
        f"velocity RMS worst {worst_v:.3f} m/s (target <= 0.25): "
        f"{'PASS' if worst_v <= 0.25 else 'FAIL'}"
    )
    print(
        f"position RMS worst {worst_p:.3f} m (target <= 0.10): "
        f"{'PASS' if worst_p <= 0.10 else 'FAIL'}"
    )
    med, med_snap, med_wall, n = timing_run()
    print(
        f"processing per 361-value scan with {n} tracks: median {med:.3f} ms CPU "
        f"(wall {med_wall:.3f} ms; with snapshot {med_snap:.3f} ms CPU) (target <= 1 ms): "
        f"{'PASS' if med <= 1.0 else 'FAIL'}"
    )
    st = stream_run()
    print(
        f"process_scan on a 75 scans/s stream of 361-value scans, {st['tracks']:.0f} tracks: "
        f"median {st['process_us'] / 1e3:.3f} ms CPU (target <= 0.35 ms): "
        f"{'PASS' if st['process_us'] <= 350.0 else 'FAIL'}"
    )
    print(f"  p99 {st['process_p99_us'] / 1e3:.3f} ms CPU (information)")
    print(
        f"  stages: points {st['points_us']:.0f} us, segmentation {st['segment_us']:.0f} us, "
        f"tracking {st['tracking_us']:.0f} us; snapshot {st['snapshot_us']:.0f} us"
    )
    nd = nodding_run()
    print(
        f"nodding 10 balls (+-4 deg at 1 Hz, sphere-cut heights), {nd['tracks']:.0f} tracks: "
        f"process_scan median {nd['process_us'] / 1e3:.3f} ms, p99 "
        f"{nd['process_p99_us'] / 1e3:.3f} ms CPU (information)"
    )
