"""The warm start's one-call kernels against the Python they replaced, bit for bit.

warm._candidate_rows_kernel (near cones, the nearest MAX_CURVES of them, the near altitude
limits, the candidates) must give what the Python glue around _near_cones_kernel and
_candidates_kernel gave; warm.warm_answer (the candidates, then the first that fits and clears)
what candidate_rows_of followed by assess.first_fit_clear picks. Seeded random scenes, with
many cones at the hint (more than MAX_CURVES), a robot at rest, hints not finite, altitude
limits near and far, and an output array too small.
"""

from __future__ import annotations

import math

import numpy as np

from companion.protection import assess, warm
from companion.protection.config import ProtectionConfig
from companion.protection.scenarios import ten_obstacle_sequences
from companion.protection.solver import ObstacleEstimate

CFG = ProtectionConfig()
Vec = tuple[float, float, float]
F64 = np.ndarray


def _norm(v: Vec) -> float:
    return math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])


def _plain_candidate_rows(
    v_robot: Vec, s: float, p: F64, vo: F64, r: F64, idx: F64, lo: float, hi: float, h: Vec
) -> F64 | None:
    """candidate_rows_of as it was: Python around the near-cone and candidate kernels."""
    if s <= 1e-12 or not all(math.isfinite(x) for x in h):
        return None
    d = (v_robot[0] / s, v_robot[1] / s, v_robot[2] / s)
    m = idx.shape[0]
    rows = np.empty((m, 15))
    off = np.empty(m)
    k = warm._near_cones_kernel(p, vo, r, idx, d, s, h, rows, off)
    if k < 0:
        return None
    rows = rows[:k]
    if k > warm.MAX_CURVES:
        offs = off[:k].tolist()
        rows = rows[sorted(range(k), key=offs.__getitem__)[: warm.MAX_CURVES]]
        k = warm.MAX_CURVES
    limits = [
        vd for vd in (lo, hi)
        if math.isfinite(vd) and abs(vd) < s and abs(h[2] - vd) <= warm.NEAR_LIMIT * s
    ]  # fmt: skip
    nl = len(limits)
    out = np.empty((k + k * (k - 1) // 2 + k * nl + nl, 4))
    lim = np.array(limits, dtype=np.float64) if nl else np.empty(0)
    n = warm._candidates_kernel(rows, lim, d, s, h, out)
    return out[:n, 1:]


def _scenes() -> list[tuple[Vec, list[ObstacleEstimate]]]:
    seqs = ten_obstacle_sequences(
        10, 25, 909, CFG, radius_offset_m=-1.5, filler_range_m=(6.0, 30.0),
        filler_radius_m=(0.2, 1.0),
    )  # fmt: skip
    out = []
    for seq in seqs:
        for v_r, obs in seq:
            a, b, c = v_r.tolist()
            out.append(((a, b, c), obs))
    return out


def _crowd(rng: np.random.Generator, v_r: Vec, n: int) -> list[ObstacleEstimate]:
    """n slow obstacles whose safety cones all pass within a few hundredths of a radian of
    the robot's relative velocity (one object seen as many tracks): more cones near the hint
    v_r than MAX_CURVES."""
    obs = []
    for _ in range(n):
        vo = rng.normal(size=3) * 0.1
        w = vo - np.asarray(v_r)
        w /= np.linalg.norm(w)
        dist, radius = rng.uniform(8.0, 14.0), rng.uniform(0.5, 2.0)
        # the cone's axis a at the cone's half-angle (+- 0.03 rad) from w: p = -dist a
        alpha = math.asin((radius + CFG.robot_radius_m + CFG.margin_m) / dist)
        alpha += rng.uniform(-0.03, 0.03)
        e = np.cross(w, rng.normal(size=3))
        e /= np.linalg.norm(e)
        a = math.cos(alpha) * w + math.sin(alpha) * e
        obs.append(ObstacleEstimate(-dist * a, vo, float(radius)))
    return obs


def _near_cones(found: assess.Assessment, v_r: Vec, idx: F64) -> int:
    s = _norm(v_r)
    rows, off = np.empty((idx.shape[0], 15)), np.empty(idx.shape[0])
    d = (v_r[0] / s, v_r[1] / s, v_r[2] / s)
    p, vo, r = found.pv[:, 0], found.pv[:, 1], found.table[:, assess.SAFETY_RADIUS]
    return int(warm._near_cones_kernel(p, vo, r, idx, d, s, v_r, rows, off))


def test_candidate_rows_kernel_is_the_python_it_replaced() -> None:
    rng = np.random.default_rng(3)
    compared = crowded = limited = 0
    scenes = _scenes()
    extra = [(v, _crowd(rng, v, int(rng.integers(7, 14)))) for v, _ in scenes[::7]]
    for n, (v_r, obs) in enumerate(scenes + extra):
        found = assess.assess(obs, v_r, CFG)
        p, vo = found.pv[:, 0], found.pv[:, 1]
        r = found.table[:, assess.SAFETY_RADIUS]
        idx = np.arange(p.shape[0], dtype=np.int64) if n % 2 else found.reach_rows
        speed = _norm(v_r)
        hints: list[Vec] = [v_r, (v_r[0] + 0.3, v_r[1] - 0.5, v_r[2] + 0.2)]
        for hint in hints:
            for lo, hi in ((-2.0, 2.0), (-math.inf, math.inf), (hint[2] - 0.1, hint[2] + 0.1)):
                want = _plain_candidate_rows(v_r, speed, p, vo, r, idx, lo, hi, hint)
                got = warm.candidate_rows_of(v_r, speed, p, vo, r, idx, lo, hi, hint)
                assert (got is None) == (want is None)
                if got is not None and want is not None:
                    assert got.tobytes() == want.tobytes()
                    compared += 1
                    crowded += hint == v_r and _near_cones(found, v_r, idx) > warm.MAX_CURVES
                    limited += math.isfinite(lo)
    assert compared > 100 and crowded > 10 and limited > 50, (compared, crowded, limited)
    v_r, obs = scenes[0]
    found = assess.assess(obs, v_r, CFG)
    p, vo, r = found.pv[:, 0], found.pv[:, 1], found.table[:, assess.SAFETY_RADIUS]
    idx = np.arange(p.shape[0], dtype=np.int64)
    # a robot at rest, a hint not finite: not applied, as before
    assert warm.candidate_rows_of((0.0, 0.0, 0.0), 0.0, p, vo, r, idx, -2.0, 2.0, v_r) is None
    for bad in ((math.nan, 0.0, 0.0), (0.0, math.inf, 0.0)):
        assert warm.candidate_rows_of(v_r, _norm(v_r), p, vo, r, idx, -2.0, 2.0, bad) is None
    # an output array too small is refused, not written beyond
    small = np.full((warm._MAX_CANDIDATES - 1, 4), 7.0)
    n = warm._candidate_rows_kernel(p, vo, r, idx, v_r, _norm(v_r), -2.0, 2.0, v_r, small)
    assert n == -2 and (small == 7.0).all()


def test_warm_answer_is_candidates_then_first_fit_clear() -> None:
    rng = np.random.default_rng(5)
    compared = taken = refused = 0
    for n, (v_r, obs) in enumerate(_scenes()):
        found = assess.assess(obs, v_r, CFG)
        if not found.hot:
            continue
        speed = _norm(v_r)
        hints: list[Vec] = [v_r]
        hx, hy, hz = (np.asarray(v_r) * rng.uniform(0.9, 1.1, 3)).tolist()
        hints.append((hx, hy, hz))
        for hint in hints:
            near = 0.1 * max(_norm(hint), 1.0) * (1.0, 0.01)[n % 2]
            lo, hi = ((-math.inf, math.inf), (-0.5, 0.5), (0.2, 0.1))[n % 3]
            rows = warm.candidate_rows_of(
                v_r, speed, found.pv[:, 0], found.pv[:, 1],
                found.table[:, assess.SAFETY_RADIUS], found.reach_rows, lo, hi, hint,
            )  # fmt: skip
            got, applies = warm.warm_answer(
                v_r, speed, found.pv, found.table, found.reach_rows, lo, hi, hint, near
            )
            assert applies == (rows is not None)
            want = None
            if rows is not None:
                first = assess.first_fit_clear(found, found.reach, rows, lo, hi, speed, hint, near)
                want = None if first < 0 else tuple(rows[first].tolist())
            assert got == want
            compared += 1
            taken += want is not None
            refused += rows is not None and rows.shape[0] > 0 and want is None
    assert compared > 100 and taken > 20 and refused > 5, (compared, taken, refused)
