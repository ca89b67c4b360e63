"""The compiled kernels behind scan_to_points and the pose interpolation give what the plain
numpy expressions of the same maths give (written out here per beam / per time), on seeded
random scans and histories: per-beam attitudes, nodding and fixed tilts, blind codes, NaN and
infinite ranges, untimed beams, repeated and unwrapping pose samples, empty and one-beam scans,
scans of sky, NaN times."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.typing import NDArray

from companion.jit import KERNELS
from companion.perception.geometry import (
    interpolate_pose_parts,
    rot_ned_from_body,
    rot_ned_from_body_one,
    rot_y,
)
from companion.perception.mount import FixedTilt, ScannerMount
from companion.perception.points import scan_to_points
from companion.perception.timing import BeamTimingModel
from companion.types import PoseSample
from drivers.lms2xx.scan import Scan, SpecialValue, beam_directions_scanner

F64 = NDArray[np.float64]


class _SineTilt:
    """Not FixedTilt (scan_to_points' general path): a sine, untrusted within a window."""

    def __init__(self, bad_lo: float, bad_hi: float) -> None:
        self.bad_lo, self.bad_hi = bad_lo, bad_hi

    def tilt_rad_at(self, times_s: F64) -> tuple[F64, NDArray[np.bool_]]:
        t = np.asarray(times_s, dtype=np.float64)
        return 0.2 * np.sin(9.0 * t), ~((t > self.bad_lo) & (t < self.bad_hi))

    def problem(self, now_s: float) -> str:
        return ""


def _history(
    rng: np.random.Generator, n: int, t0: float, *, turning: bool, repeat: bool
) -> list[PoseSample]:
    dt = rng.uniform(0.004, 0.03)
    times = t0 + dt * np.arange(n)
    if repeat and n > 3:
        times[2] = times[1]
    att = rng.uniform(-0.4, 0.4, 3)
    att[2] = rng.uniform(-math.pi, math.pi)
    rate = rng.normal(0.0, 3.0, 3) if turning else np.zeros(3)
    pos, vel = rng.normal(0.0, 20.0, 3), rng.normal(0.0, 4.0, 3)
    out = []
    for t in times:
        a = att + rate * (t - t0)
        yaw = (a[2] + math.pi) % (2 * math.pi) - math.pi  # wraps at +-pi
        out.append(PoseSample(float(t), pos + vel * (t - t0), vel.copy(), a[0], a[1], yaw))
    return out


def _reference_poses(
    samples: list[PoseSample], q: F64, max_ext: float
) -> tuple[F64, F64, F64, NDArray[np.bool_]]:
    """Linear interpolation between samples (the first of a repeat), held at the ends, angles
    unwrapped; the position extrapolated with the newest velocity; ok as documented."""
    t = np.array([s.time_s for s in samples])
    P = np.array([s.position_ned_m for s in samples])
    V = np.array([s.velocity_ned_m_s for s in samples])
    A = np.unwrap(np.array([[s.roll_rad, s.pitch_rad, s.yaw_rad] for s in samples]), axis=0)
    rows = np.hstack((P, V, A))
    n = t.shape[0]
    if n == 1:
        vals = np.repeat(rows, q.shape[0], axis=0)
    else:
        hi = np.clip(np.searchsorted(t, q, side="right"), 1, n - 1)
        lo = hi - 1
        dt = t[hi] - t[lo]
        with np.errstate(invalid="ignore", divide="ignore"):
            w = np.clip(np.where(dt > 0, (q - t[lo]) / dt, 0.0), 0.0, 1.0)
        vals = rows[lo] + w[:, None] * (rows[hi] - rows[lo])
    beyond = np.maximum(q - t[-1], 0.0)
    p = vals[:, 0:3] + beyond[:, None] * V[-1]
    ok = (q >= t[0] - 1e-9) & (beyond <= max_ext)
    return p, vals[:, 3:6], vals[:, 6:9], ok


def _same_angles(a: F64, b: F64) -> bool:
    """Angles equal modulo whole turns."""
    d = np.angle(np.exp(1j * (a - b)))
    return bool(np.allclose(d, 0.0, atol=1e-9))


@pytest.mark.parametrize("seed", range(40))
def test_pose_interpolation_matches_the_plain_formula(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 9))
    samples = _history(rng, n, 10.0, turning=seed % 2 == 0, repeat=seed % 3 == 0)
    t_end = samples[-1].time_s
    q = rng.uniform(9.95, t_end + 0.1, int(rng.integers(1, 30)))
    if seed % 4 == 0:
        q[0] = np.nan
    if seed % 5 == 0:
        q[-1] = samples[0].time_s  # exactly on a sample
    max_ext = float(rng.choice([0.0, 0.05, 0.2]))
    p, v, att, R_const, ok = interpolate_pose_parts(samples, q, max_ext)
    fin = np.isfinite(q)
    if n > 4 and not fin.all():
        # A NaN time brackets no samples of a longer history: nothing is trusted (as before
        # the kernels; scan_to_points' times are all NaN or none).
        assert not ok.any()
        return
    p_ref, v_ref, att_ref, ok_ref = _reference_poses(samples, q, max_ext)
    np.testing.assert_array_equal(ok, ok_ref)
    np.testing.assert_array_equal(np.isnan(p).any(axis=1), ~fin)
    np.testing.assert_allclose(p[fin], p_ref[fin], rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(v[fin], v_ref[fin], rtol=1e-12, atol=1e-9)
    assert _same_angles(att[fin], att_ref[fin])
    same = all(
        (s.roll_rad, s.pitch_rad, s.yaw_rad)
        == (samples[0].roll_rad, samples[0].pitch_rad, samples[0].yaw_rad)
        for s in samples
    )
    assert (R_const is not None) == same
    if R_const is not None:
        s0 = samples[0]
        np.testing.assert_allclose(
            R_const, rot_ned_from_body_one(s0.roll_rad, s0.pitch_rad, s0.yaw_rad)
        )


def test_pose_interpolation_without_samples_or_times() -> None:
    p, v, att, R_const, ok = interpolate_pose_parts([], np.array([1.0, 2.0]), 0.05)
    assert p.shape == (2, 3) and not ok.any() and R_const is not None
    samples = _history(np.random.default_rng(3), 6, 0.0, turning=True, repeat=False)
    p, v, att, R_const, ok = interpolate_pose_parts(samples, np.zeros(0), 0.05)
    assert p.shape == v.shape == att.shape == (0, 3) and ok.shape == (0,)


def _reference_points(
    scan: Scan,
    mount: ScannerMount,
    poses: list[PoseSample],
    timing: BeamTimingModel,
    max_ext: float,
) -> tuple[F64, F64, F64, NDArray[np.intp], int, int]:
    """Per beam, drivers/lms2xx/scan.py's convention written out: p_body = p_m + R_m R_y(tilt)
    (r d_S(a)), p_ned = p_vehicle + R_ned_from_body p_body (and the same for the plane's
    normal R_m R_y e_z and the scanner's centre p_m)."""
    angles = scan.angles_rad
    times = timing.beam_times_s(scan.received_s, angles)
    d_S = beam_directions_scanner(angles)
    valid = (scan.codes == SpecialValue.MEASURED) & np.isfinite(scan.ranges_m)
    blind = int(np.isin(scan.codes, [2, 3, 4, 5]).sum())
    pts, normals, origins, beams = [], [], [], []
    untimed = 0
    for i in np.nonzero(valid)[0]:
        q = np.array([times[i]])
        tilt, tilt_ok = mount.tilt.tilt_rad_at(q)
        if not poses:
            untimed += 1
            continue
        p, _, att, ok = _reference_poses(poses, q, max_ext)
        if not (ok[0] and tilt_ok[0]):
            untimed += 1
            continue
        R_nb = rot_ned_from_body(att[0, 0], att[0, 1], att[0, 2])[0]
        R_bs = mount.rotation_body_from_scanner @ rot_y(np.array([tilt[0]]))[0]
        body = mount.p_body_m + R_bs @ (scan.ranges_m[i] * d_S[i])
        pts.append(p[0] + R_nb @ body)
        normals.append(R_nb @ R_bs @ np.array([0.0, 0.0, 1.0]))
        origins.append(p[0] + R_nb @ mount.p_body_m)
        beams.append(i)
    shape = (len(beams), 3)
    return (
        np.array(pts).reshape(shape),
        np.array(normals).reshape(shape),
        np.array(origins).reshape(shape),
        np.array(beams, dtype=np.intp),
        blind,
        untimed,
    )


def _scan(rng: np.random.Generator, n: int, received_s: float, kind: str) -> Scan:
    angles = np.radians(np.arange(n) * (1.0 if n <= 181 else 0.5))
    ranges = np.round(rng.uniform(0.5, 60.0, n), 2)
    codes = np.zeros(n, dtype=np.uint8)
    if kind == "sky":
        codes[:] = SpecialValue.NO_ECHO
    elif kind == "odd":
        codes[rng.random(n) < 0.1] = SpecialValue.DAZZLED
        codes[rng.random(n) < 0.05] = SpecialValue.CHANNEL1_ERROR
        codes[rng.random(n) < 0.1] = SpecialValue.NO_ECHO
        ranges[rng.random(n) < 0.05] = np.nan  # MEASURED, but NaN
        ranges[rng.random(n) < 0.03] = np.inf
    return Scan(ranges, codes, angles, "cm", 0, received_s)


@pytest.mark.parametrize("seed", range(36))
def test_scan_to_points_matches_the_per_beam_formula(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    n = [0, 1, 2, 181, 361, 361][seed % 6]
    kind = ["plain", "odd", "sky"][seed % 3]
    received = 50.0
    scan = _scan(rng, n, received, kind)
    timing = BeamTimingModel(baud=None if seed % 4 == 0 else 500_000, fixed_latency_s=0.001)
    # Poses covering the scan, or starting within it (untimed beams), or none; turning or not.
    start = received - (0.5 if seed % 5 else 0.012)
    poses = [] if seed % 9 == 8 else _history(rng, 40, start, turning=seed % 2 == 0, repeat=False)
    tilt = FixedTilt(float(rng.choice([0.0, 4.0]))) if seed % 3 else _SineTilt(49.99, 49.995)
    mount = ScannerMount(
        name="front",
        position_body_m=tuple(rng.normal(0.0, 0.3, 3)),
        orientation_rpy_deg=tuple(rng.uniform(-15.0, 15.0, 3)),
        tilt=tilt,  # type: ignore[arg-type]
    )
    got = scan_to_points(scan, mount, poses, timing, 0.05)
    pts, normals, origins, beams, blind, untimed = _reference_points(
        scan, mount, poses, timing, 0.05
    )
    np.testing.assert_array_equal(got.beam_index, beams)
    assert got.beam_index.dtype == np.intp
    assert (got.n_blind, got.n_untimed, got.n_beams) == (blind, untimed, n)
    np.testing.assert_allclose(got.points_ned_m, pts, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(got.plane_normal_ned, normals, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(got.origin_ned_m, origins, rtol=1e-12, atol=1e-9)
    np.testing.assert_array_equal(got.range_m, scan.ranges_m[beams])
    times = timing.beam_times_s(received, scan.angles_rad)
    np.testing.assert_array_equal(got.time_s, times[beams])
    assert got.columns is not None
    np.testing.assert_array_equal(got.columns[:, 11], beams)
    if n:
        mid = times[n // 2]
        assert got.scan_mid_s == mid
        if poses:
            p, _, att, _ = _reference_poses(poses, np.array([mid]), 0.05)
            tilt_mid = mount.tilt.tilt_rad_at(np.array([mid]))[0]
            R_nb = rot_ned_from_body(att[0, 0], att[0, 1], att[0, 2])[0]
            R_bs = mount.rotation_body_from_scanner @ rot_y(tilt_mid)[0]
            np.testing.assert_allclose(got.R_ned_from_scanner_mid, R_nb @ R_bs, atol=1e-12)
            np.testing.assert_allclose(
                got.origin_mid_ned_m, p[0] + R_nb @ mount.p_body_m, rtol=1e-12, atol=1e-9
            )


def test_the_kernels_are_compiled_at_import() -> None:
    names = {k.rsplit(".", 1)[-1] for k in KERNELS if ".perception." in k}
    assert {
        "_interp_pose_kernel",
        "_select_kernel",
        "_fill_returns_kernel",
    } <= names


@pytest.mark.parametrize(
    ("n_angles", "n_ranges", "n_codes"), [(181, 2000, 2000), (10, 10, 100000), (181, 181, 180)]
)
def test_scan_whose_arrays_disagree_is_refused_not_read_past(
    n_angles: int, n_ranges: int, n_codes: int
) -> None:
    # the kernels do not check bounds: a Scan built by hand with mismatched arrays must be
    # refused with a clear error (the daemon counts it as a processing error), never crash
    from companion.errors import LocalUsageError
    from companion.perception.mount import ScannerMount
    from companion.perception.points import scan_to_points
    from companion.perception.timing import BeamTimingModel
    from drivers.lms2xx.scan import Scan

    scan = Scan(
        received_s=1.0,
        angles_rad=np.linspace(0.0, np.pi, n_angles),
        ranges_m=np.full(n_ranges, 5.0),
        codes=np.zeros(n_codes, dtype=np.uint8),
        unit="cm",
        status=0,
    )
    with pytest.raises(LocalUsageError, match="one value per beam"):
        scan_to_points(scan, ScannerMount(), [], BeamTimingModel())


@pytest.mark.parametrize("seed", range(12))
def test_scan_to_points_with_repeated_and_signed_zero_angles(seed: int) -> None:
    """Per-beam attitudes where some angles repeat from one beam to the next (a constant yaw,
    samples of equal roll) and others pass through 0.0 and -0.0: the kernel takes a repeated
    angle's cosine and sine again rather than recomputing them, so a stale pair would show
    here as points off the per-beam formula."""
    rng = np.random.default_rng(700 + seed)
    received = 30.0
    scan = _scan(rng, 361, received, "plain")
    timing = BeamTimingModel(baud=500_000)
    t0 = received - 0.3
    dt = 0.01
    yaw = float(rng.uniform(-math.pi, math.pi)) if seed % 3 else 0.0
    vel = rng.normal(0.0, 3.0, 3)
    samples = []
    for i in range(60):
        t = t0 + dt * i
        roll = [0.0, -0.0, 0.05, 0.05][i % 4] if seed % 2 else 0.1 * math.sin(3.0 * t)
        pitch = -0.0 if seed % 4 == 1 else 0.02 * (i // 3)  # steps: equal runs of samples
        samples.append(PoseSample(t, vel * (t - t0), vel.copy(), roll, pitch, yaw))
    mount = ScannerMount(name="front", orientation_rpy_deg=(0.0, 2.0, 0.0), tilt=FixedTilt(1.0))
    got = scan_to_points(scan, mount, samples, timing, 0.05)
    pts, normals, origins, beams, _, _ = _reference_points(scan, mount, samples, timing, 0.05)
    np.testing.assert_array_equal(got.beam_index, beams)
    np.testing.assert_allclose(got.points_ned_m, pts, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(got.plane_normal_ned, normals, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(got.origin_ned_m, origins, rtol=1e-12, atol=1e-9)
    # the zeros' signs as the formula gives them (the middle's rotation, from its attitude)
    mid = timing.beam_times_s(received, scan.angles_rad)[361 // 2]
    _, _, att, _ = _reference_poses(samples, np.array([mid]), 0.05)
    R_nb = rot_ned_from_body(att[0, 0], att[0, 1], att[0, 2])[0]
    want = R_nb @ (mount.rotation_body_from_scanner @ rot_y(np.array([math.radians(1.0)]))[0])
    np.testing.assert_allclose(got.R_ned_from_scanner_mid, want, atol=1e-12)
