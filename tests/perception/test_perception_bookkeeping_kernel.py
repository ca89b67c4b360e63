"""Tracker.process' per-track tests in one kernel (_bookkeeping_kernel): visibility of the
unmatched tracks and the spawn separation checks give what the Python floats gave (the former
visible_in_scan and the spawn loop, written out here), bit for bit, on seeded random scenes
(tracks in and out of range, of the plane and of the angle span; NaN; none at all)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pytest

from companion.perception.tracker import _bookkeeping_kernel


def _visible(c: list[float], radius: float, R: list[list[float]], o: list[float],
             a_min: float, a_max: float, max_range: float) -> bool:  # fmt: skip
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R
    d0, d1, d2 = c[0] - o[0], c[1] - o[1], c[2] - o[2]
    s0 = r00 * d0 + r10 * d1 + r20 * d2
    s1 = r01 * d0 + r11 * d1 + r21 * d2
    s2 = r02 * d0 + r12 * d1 + r22 * d2
    rng = math.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
    if rng > max_range or rng < 1e-6:
        return False
    if abs(s2) > max(0.7 * radius, 0.1):
        return False
    return a_min <= math.atan2(s0, s1) <= a_max


def _spawns(pred: list[list[float]], radius_now: list[float], centres: list[list[float]],
            m_radius: list[float], m_matched: list[bool], sep: float) -> list[int]:  # fmt: skip
    existing: list[tuple[Sequence[float], float]] = list(zip(pred, radius_now, strict=True))
    out = []
    for j, matched in enumerate(m_matched):
        if matched:
            continue
        cn, ce, cd = centres[j]
        r_m = m_radius[j]
        if any(
            math.sqrt((cn - c[0]) ** 2 + (ce - c[1]) ** 2 + (cd - c[2]) ** 2) < r + r_m + sep
            for c, r in existing
        ):
            continue
        out.append(j)
        existing.append(((cn, ce, cd), r_m))
    return out


def _rotation(rng: np.random.Generator) -> np.ndarray:
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return q


@pytest.mark.parametrize("seed", range(40))
def test_bookkeeping_kernel_is_the_python_form(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n_t, n_m = int(rng.integers(0, 12)), int(rng.integers(0, 12))
    X = rng.normal(0.0, 20.0, (n_t, 6))
    pred = X[:, 0:3] + rng.normal(0.0, 0.5, (n_t, 3))
    status = (rng.random(n_t) < 0.4).astype(np.float64)
    matched = rng.random(n_t) < 0.3
    r_seen = rng.uniform(0.0, 3.0, n_t)
    r_now = rng.uniform(0.0, 3.0, n_t)
    if n_t and seed % 5 == 0:
        pred[0, 1] = math.nan
        r_seen[-1] = math.nan
    R = _rotation(rng)
    if seed % 3 == 0:  # a level scanner: the plane test passes for tracks near its height
        R = np.eye(3)[:, [1, 0, 2]]
        X[:, 2] = pred[:, 2] = rng.normal(0.0, 0.5, n_t)
    origin = rng.normal(0.0, 1.0, 3) * (0.0 if seed % 3 == 0 else 1.0)
    a_min, a_max = -math.radians(float(rng.uniform(45, 100))), math.radians(95.0)
    centres = rng.normal(0.0, 20.0, (n_m, 3))
    if n_m > 1 and n_t:
        centres[1] = pred[0] + 0.1  # one next to a track
    if n_m > 3:
        centres[3] = centres[2] + 0.2  # two next to each other: the second is not spawned
    m_radius = rng.uniform(0.05, 2.0, n_m)
    m_matched = rng.random(n_m) < 0.3
    # pairs: the matched tracks with distinct matched measurements (as many of each)
    ti = np.flatnonzero(matched).astype(np.int64)
    mj = np.flatnonzero(m_matched).astype(np.int64)
    u = min(ti.shape[0], mj.shape[0])
    ti, mj = ti[:u], rng.permutation(mj[:u])
    matched[:] = False
    matched[ti] = True
    m_matched[:] = False
    m_matched[mj] = True
    visible = np.empty(n_t, dtype=np.bool_)
    spawn = np.empty(n_m, dtype=np.int64)
    n = _bookkeeping_kernel(
        X, pred, status, ti, mj, r_seen, r_now, R, origin, a_min, a_max, 80.0, centres,
        m_radius, 0.5, 2.0, visible, spawn,
    )  # fmt: skip
    assert not visible[matched].any()
    Rl, ol = R.tolist(), origin.tolist()
    for i in range(n_t):
        if matched[i]:
            continue
        c = (X[i, 0:3] if status[i] else pred[i]).tolist()
        assert visible[i] == _visible(c, float(r_seen[i]), Rl, ol, a_min, a_max, 80.0), i
    want = _spawns(pred.tolist(), r_now.tolist(), centres.tolist(), m_radius.tolist(),
                   m_matched.tolist(), 0.5)  # fmt: skip
    assert spawn[:n].tolist() == want


def test_bookkeeping_kernel_edge_cases() -> None:
    z3, z = np.zeros((0, 3)), np.zeros(0)
    none_b, none_i = np.zeros(0, dtype=np.bool_), np.zeros(0, dtype=np.int64)
    eye = np.eye(3)
    n = _bookkeeping_kernel(np.zeros((0, 6)), z3, z, none_i, none_i, z, z, eye, np.zeros(3),
                            -1.0, 1.0, 80.0, z3, z, 0.5, 2.0, none_b, none_i.copy())  # fmt: skip
    assert n == 0
    # one track at the scanner (not visible: no range), one measurement on it (not spawned),
    # one far from everything (spawned)
    X = np.zeros((1, 6))
    vis, sp = np.empty(1, dtype=np.bool_), np.empty(2, dtype=np.int64)
    n = _bookkeeping_kernel(
        X, X[:, 0:3].copy(), np.zeros(1), none_i, none_i, np.ones(1), np.ones(1), eye,
        np.zeros(3), -1.0, 1.0, 80.0, np.array([[0.5, 0.0, 0.0], [30.0, 0.0, 0.0]]),
        np.array([0.5, 0.5]), 0.5, 2.0, vis, sp,
    )  # fmt: skip
    assert not vis[0] and sp[:n].tolist() == [1]
