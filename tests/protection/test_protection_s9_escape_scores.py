"""compiled._escape_kernel (one loop, the score written once in it, a score left unfinished once
it cannot beat the best so far) against a plain transcription of the kernel it replaced (a
score kernel called per candidate, every obstacle scored), bit for bit.

Python's floats and min/max are numba's (IEEE doubles, no fast-math; min and max keep the same
operand on NaN), so the transcription is the old kernel's arithmetic. Seeded random problems:
the robot inside safety spheres (the escape's case), candidates far and near, vertical limits
finite and not; and inputs beyond the pruning bounds or not finite (every score in full then),
where the answers must be the same too.
"""

from __future__ import annotations

import math

import numpy as np

from companion.protection import compiled, general

F64 = np.ndarray


def _old_score(
    x: float, y: float, z: float, p: list[list[float]], vo: list[list[float]], r: list[float],
    vd_min: float, vd_max: float,
) -> float:  # fmt: skip
    clear = math.inf
    for i in range(len(p)):
        wx, wy, wz = vo[i][0] - x, vo[i][1] - y, vo[i][2] - z
        w2 = wx * wx + wy * wy + wz * wz
        t = 0.0
        if w2 > 1e-12:
            t = max(-(wx * p[i][0] + wy * p[i][1] + wz * p[i][2]) / w2, 0.0)
        dx, dy, dz = p[i][0] + wx * t, p[i][1] + wy * t, p[i][2] + wz * t
        clear = min(clear, math.sqrt(dx * dx + dy * dy + dz * dz) - r[i])
    viol = max(vd_min - z, 0.0) + max(z - vd_max, 0.0)
    return clear - 1e6 * viol


def _old_escape(
    cands: F64, p: F64, vo: F64, r: F64, vd_min: float, vd_max: float, normals: F64,
    lo: float, hi: float,
) -> tuple[float, float, float]:  # fmt: skip
    """The kernel as it was, line by line."""
    pl, vl, rl, nl = p.tolist(), vo.tolist(), r.tolist(), normals.tolist()
    best_s = -math.inf
    bx = by = bz = 0.0
    for k, (cx, cy, cz) in enumerate(cands.tolist()):
        s = _old_score(cx, cy, cz, pl, vl, rl, vd_min, vd_max)
        if k == 0 or s > best_s:
            best_s, bx, by, bz = s, cx, cy, cz
    spread = 0.05
    for d in range(len(nl)):
        scale = max(math.sqrt(bx * bx + by * by + bz * bz), 1.0)
        tb_s = -math.inf
        tx = ty = tz = 0.0
        for j in range(len(nl[d])):
            x = bx + nl[d][j][0] * spread * scale
            y = by + nl[d][j][1] * spread * scale
            z = bz + nl[d][j][2] * spread * scale
            n = math.sqrt(x * x + y * y + z * z)
            f = min(max(n, lo), hi) / (n if n > 1e-12 else 1.0)
            x, y, z = x * f, y * f, z * f
            s = _old_score(x, y, z, pl, vl, rl, vd_min, vd_max)
            if j == 0 or s > tb_s:
                tb_s, tx, ty, tz = s, x, y, z
        if tb_s > best_s:
            best_s, bx, by, bz = tb_s, tx, ty, tz
        spread *= 0.5
    return bx, by, bz


def _new_escape(
    cands: F64, p: F64, vo: F64, r: F64, vd_min: float, vd_max: float, normals: F64,
    lo: float, hi: float,
) -> tuple[float, float, float]:  # fmt: skip
    out = np.empty(3)
    compiled._escape_kernel(cands, p, vo, r, vd_min, vd_max, normals, lo, hi, out)
    x, y, z = out.tolist()
    return x, y, z


def _bits(v: tuple[float, float, float]) -> bytes:
    return np.array(v, dtype=np.float64).tobytes()


def _case(rng: np.random.Generator) -> tuple[F64, F64, F64, F64, float, float, float, float]:
    m = int(rng.integers(0, 10))
    speed = float(rng.uniform(1.0, 10.0))
    p = rng.normal(size=(m, 3)) * rng.uniform(1.0, 15.0)
    vo = rng.normal(size=(m, 3)) * rng.choice([0.3, 3.0, 12.0], size=(m, 1))
    r = rng.uniform(0.5, 9.0, m)  # often inside a sphere
    cands = rng.normal(size=(int(rng.integers(1, 40)), 3)) * speed
    vd = sorted((rng.normal(size=2) * 3.0).tolist())
    vd_min, vd_max = (vd[0], vd[1]) if rng.random() < 0.7 else (-math.inf, math.inf)
    lo, hi = (speed, speed) if rng.random() < 0.5 else (0.5, speed)
    return cands, p, vo, r, vd_min, vd_max, lo, hi


def test_escape_kernel_is_the_old_kernel_bit_for_bit() -> None:
    rng = np.random.default_rng(4242)
    normals = general._ESCAPE_NORMALS
    moved = 0
    for _ in range(60):
        cands, p, vo, r, vd_min, vd_max, lo, hi = _case(rng)
        want = _old_escape(cands, p, vo, r, vd_min, vd_max, normals, lo, hi)
        got = _new_escape(cands, p, vo, r, vd_min, vd_max, normals, lo, hi)
        assert _bits(got) == _bits(want)
        moved += not any((cands == np.array(want)).all(axis=1))  # a jittered trial won
    assert moved > 10, moved


def test_escape_kernel_beyond_the_bounds_or_not_finite_is_the_old_kernel() -> None:
    rng = np.random.default_rng(4243)
    normals = general._ESCAPE_NORMALS[:2, :16]  # (short: the transcription is slow)
    for n in range(60):
        cands, p, vo, r, vd_min, vd_max, lo, hi = _case(rng)
        kind = n % 6
        if kind == 0 and p.shape[0]:
            p[0, 1] = 5e7  # beyond the pruning bound
        elif kind == 1 and p.shape[0]:
            vo[-1, 2] = 3e4
        elif kind == 2:
            cands[cands.shape[0] // 2] = (math.nan, 0.0, 1.0)  # a NaN candidate
        elif kind == 3 and p.shape[0]:
            r[0] = math.nan
        elif kind == 4:
            cands[0] = (2e4, 0.0, 0.0)  # a candidate beyond the speed bound
            hi = 3e4
        elif kind == 5:
            vd_min, vd_max = math.inf, -math.inf  # every limit violated infinitely
        want = _old_escape(cands, p, vo, r, vd_min, vd_max, normals, lo, hi)
        got = _new_escape(cands, p, vo, r, vd_min, vd_max, normals, lo, hi)
        assert _bits(got) == _bits(want), (n, got, want)


def test_escape_kernel_edge_cases() -> None:
    normals = general._ESCAPE_NORMALS
    one = np.array([[1.0, 2.0, 0.0]])
    none = np.zeros((0, 3))
    # no obstacles: every score is inf, the first candidate stays (no trial is higher)
    got = _new_escape(one, none, none, np.zeros(0), -1.0, 1.0, normals, 1.0, 3.0)
    assert got == (1.0, 2.0, 0.0)
    # no rounds: the best candidate
    p, vo, r = np.array([[3.0, 0.0, 0.0]]), np.zeros((1, 3)), np.array([1.0])
    cands = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    empty_rounds = np.zeros((0, 64, 3))
    assert _new_escape(cands, p, vo, r, -1.0, 1.0, empty_rounds, 1.0, 1.0) == (-1.0, 0.0, 0.0)
    # rounds without trials change nothing
    assert _new_escape(cands, p, vo, r, -1.0, 1.0, np.zeros((3, 0, 3)), 1.0, 1.0) == (
        -1.0, 0.0, 0.0,
    )  # fmt: skip
