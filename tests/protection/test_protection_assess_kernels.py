"""The solver's per-obstacle kernels against the plain numpy maths, and input validation.

assess.assess (validation, threat test, reach) for all obstacles in one call; first_clear and
blocking (the cone test of general.safe_mask); warm's near-cone rows; cone.min_rotation_fast
(compiled) against the vectorised cone.min_rotation_batch.
"""

from __future__ import annotations

import math
from decimal import Decimal
from typing import Any

import numpy as np
import pytest

from companion.errors import LocalUsageError
from companion.protection import assess, general, warm
from companion.protection.cone import (
    cone_frame,
    cone_frames,
    min_rotation_batch,
    min_rotation_fast,
)
from companion.protection.config import ProtectionConfig
from companion.protection.solver import ObstacleEstimate, decide, threatened
from companion.protection.threat import closest_approach, time_to_contact

F64 = np.ndarray
CFG = ProtectionConfig()


def _scene(rng: np.random.Generator, m: int) -> tuple[list[ObstacleEstimate], tuple[float, ...]]:
    p = rng.normal(size=(m, 3)) * rng.choice([2.0, 10.0, 30.0], size=(m, 1))
    vo = rng.normal(size=(m, 3)) * rng.uniform(0.0, 4.0, size=(m, 1))
    vo[rng.random(m) < 0.2] = 0.0
    radius = rng.uniform(0.0, 3.0, size=m)
    obs = [ObstacleEstimate(p[i], vo[i], float(radius[i]), i) for i in range(m)]
    v_r = tuple((rng.normal(size=3) * rng.uniform(0.0, 6.0)).tolist())
    return obs, v_r


@pytest.mark.parametrize("mode", ["paper", "speed"])
def test_assess_matches_numpy(mode: str) -> None:
    cfg = CFG.with_changes(mode=mode)
    rng = np.random.default_rng(61)
    seen_hot = seen_inside = 0
    for trial in range(300):
        m = int(rng.integers(0, 12)) if trial else 0
        obs, v_r = _scene(rng, m)
        got = assess.assess(obs, v_r, cfg)  # type: ignore[arg-type]
        assert got.table.shape == (m, assess.COLUMNS)
        if m == 0:
            assert got.hot == [] and got.d_min_m == math.inf
            continue
        p = np.array([ob.p_rel_ned_m for ob in obs])
        vo = np.array([ob.v_obstacle_ned_m_s for ob in obs])
        r = np.array([ob.radius_m for ob in obs]) + cfg.robot_radius_m + cfg.margin_m
        w = vo - np.array(v_r)
        t, d = closest_approach(p, w)
        _, dh = closest_approach(p, w, cfg.horizon_s)
        has, tc = time_to_contact(p, w, r)
        tab = got.table
        assert np.allclose(tab[:, assess.T_CPA], t, rtol=1e-9, atol=1e-9)
        assert np.allclose(tab[:, assess.D_CPA], d, rtol=1e-9, atol=1e-9)
        assert np.array_equal(tab[:, assess.HAS_CONTACT] == 1.0, has)
        assert np.allclose(tab[:, assess.T_CONTACT], tc, rtol=1e-9, atol=1e-9)
        assert np.array_equal(tab[:, assess.SAFETY_RADIUS], r)
        pn, vn = np.linalg.norm(p, axis=1), np.linalg.norm(vo, axis=1)
        assert np.allclose(tab[:, assess.P_NORM], pn, rtol=1e-12)
        assert np.allclose(tab[:, assess.V_NORM], vn, rtol=1e-12)
        clear_of_edge = np.abs(dh - r) > 1e-9
        threat = dh < r
        assert np.array_equal((tab[:, assess.THREAT] == 1.0)[clear_of_edge], threat[clear_of_edge])
        # the threats most urgent first: Python's stable sort on (t_contact, d_cpa)
        hot = sorted(
            [i for i in range(m) if tab[i, assess.THREAT] == 1.0],
            key=lambda i: (tab[i, assess.T_CONTACT], tab[i, assess.D_CPA]),
        )
        assert got.hot == hot and got.hot_rows.tolist() == hot
        vmax = float(np.linalg.norm(v_r)) if mode == "paper" else cfg.speed_max_m_s
        if hot:
            seen_hot += 1
            reach = [
                i for i in range(m)
                if i in hot or pn[i] - r[i] <= (vn[i] + vmax) * cfg.horizon_s
            ]  # fmt: skip
            inside = [i for i in range(m) if pn[i] <= r[i]]
            assert got.reach == reach and got.inside == inside
            seen_inside += bool(inside)
        else:
            assert got.reach == [] and got.inside == []
        assert got.least_clearance == int(np.argmin(tab[:, assess.D_CPA] - r))
        assert got.d_min_m == float(tab[:, assess.D_CPA].min())
    assert seen_hot >= 50 and seen_inside >= 5, (seen_hot, seen_inside)


def test_threats_most_urgent_first_ties_in_obstacle_order() -> None:
    """Equal contact times (0: inside) ordered by d_cpa; equal both in obstacle order."""
    rng = np.random.default_rng(67)
    v_r = (4.0, 0.0, 0.0)
    seen = 0
    for _ in range(200):
        m = int(rng.integers(2, 12))
        # a few distinct obstacles, repeated (equal keys), some inside (contact time 0)
        kinds = [
            ObstacleEstimate(
                np.array([rng.uniform(0.5, 30.0), rng.uniform(-3.0, 3.0), 0.0]),
                np.array([rng.uniform(-3.0, 1.0), rng.uniform(-1.0, 1.0), 0.0]),
                float(rng.uniform(0.2, 2.0)),
            )
            for _ in range(3)
        ]
        obs = [kinds[int(rng.integers(0, 3))] for _ in range(m)]
        got = assess.assess(obs, v_r, CFG)
        tab = got.table
        want = sorted(
            [i for i in range(m) if tab[i, assess.THREAT] == 1.0],
            key=lambda i: (tab[i, assess.T_CONTACT], tab[i, assess.D_CPA]),
        )
        assert got.hot == want
        seen += len(want) > 1 and len(set(tab[want, assess.T_CONTACT].tolist())) < len(want)
    assert seen > 20, seen


def _one(p: Any = (10.0, 0.0, 0.0), vo: Any = (0.0, 0.0, 0.0), r: Any = 0.5) -> ObstacleEstimate:
    return ObstacleEstimate(p, vo, r)


@pytest.mark.parametrize(
    ("obstacles", "message"),
    [
        ([_one(), _one(p=(1.0, math.nan, 0.0))], r"obstacles\[1\]\.p_rel_ned_m must be 3 finite"),
        ([_one(vo=np.array([0.0, 1.0]))], r"obstacles\[0\]\.v_obstacle_ned_m_s must be 3 finite"),
        ([_one(vo=(0.0, math.inf, 0.0))], r"obstacles\[0\]\.v_obstacle_ned_m_s must be 3 finite"),
        ([_one(p="abc")], r"obstacles\[0\]\.p_rel_ned_m must be 3 finite"),
        ([_one(), _one(r=-1.0)], r"obstacles\[1\]\.radius_m must be >= 0"),
        ([_one(r=math.nan)], r"obstacles\[0\]\.radius_m must be >= 0"),
        # the first bad field, obstacle by obstacle in order
        ([_one(r=-1.0), _one(p=(math.nan, 0.0, 0.0))], r"obstacles\[0\]\.radius_m"),
        ([_one(p=(math.nan, 0.0, 0.0), r=-1.0)], r"obstacles\[0\]\.p_rel_ned_m"),
    ],
)
def test_bad_obstacles_name_the_first_bad_field(obstacles: Any, message: str) -> None:
    with pytest.raises(LocalUsageError, match=message):
        decide((3.0, 0.0, 0.0), obstacles, None, CFG)
    with pytest.raises(LocalUsageError, match=message):
        threatened((3.0, 0.0, 0.0), obstacles, CFG)


def test_zero_safety_radius_is_refused() -> None:
    cfg = CFG.with_changes(robot_radius_m=0.0, margin_m=0.0)
    with pytest.raises(LocalUsageError, match=r"obstacles\[0\]: the safety radius must be > 0"):
        decide((3.0, 0.0, 0.0), [_one(r=0.0)], None, cfg)


def _same(a: Any, b: Any) -> bool:
    for f in a.__dataclass_fields__:
        x, y = getattr(a, f), getattr(b, f)
        if isinstance(x, np.ndarray):
            if not np.array_equal(x, y):
                return False
        elif x != y:
            return False
    return True


def test_every_numeric_form_gives_the_same_decision() -> None:
    # numpy packs float64/float32/int arrays and number sequences in one call; other forms
    # (object arrays, Decimal, (1, 3) rows, ragged mixtures) go element by element: the
    # decision is the same as from float64 arrays of the same values
    p, vo = np.array([12.0, 1.0, -0.5]), np.array([-2.0, 0.0, 0.25])
    base = decide((4.0, 0.0, 0.0), [ObstacleEstimate(p, vo, 1.0, 7)], 20.0, CFG)
    assert base.threat
    forms: list[tuple[Any, Any, Any]] = [
        (p.tolist(), tuple(vo.tolist()), 1.0),
        (p.astype(np.float32).astype(np.float64), vo, 1),
        (np.array([12, 1, 0]) + np.array([0.0, 0.0, -0.5]), vo.astype(object), 1.0),
        ([Decimal("12"), 1, -0.5], vo[None, :], np.float64(1.0)),
        (p[None, :], [Decimal("-2"), 0.0, 0.25], 1.0),
    ]
    for pf, vf, rf in forms:
        got = decide((4.0, 0.0, 0.0), [ObstacleEstimate(pf, vf, rf, 7)], 20.0, CFG)
        assert _same(got, base), (pf, vf, rf)
    # int arrays: converted as float() converts
    zero_i: Any = (0, 0, 0)
    ints = decide((4, 0, 0), [ObstacleEstimate(np.array([12, 1, 0]), zero_i, 1, 7)], 20.0, CFG)
    p_f: Any = (12.0, 1.0, 0.0)
    zero_f: Any = (0.0, 0.0, 0.0)
    floats = decide((4.0, 0.0, 0.0), [ObstacleEstimate(p_f, zero_f, 1.0, 7)], 20.0, CFG)
    assert _same(ints, floats)


def _cone_clear_numpy(p: F64, vo: F64, r: F64, v: F64) -> F64:
    """general.safe_mask's cone test per obstacle, written plainly: True where v clears it."""
    pn = np.linalg.norm(p, axis=1)
    a = -p / pn[:, None]
    cos_limit = np.cos(np.maximum(np.arcsin(np.clip(r / pn, 0.0, 1.0)) - 1e-9, 0.0))
    w = vo - v
    wn = np.linalg.norm(w, axis=1)
    return np.asarray((pn > r) & ((wn <= 1e-12) | (np.einsum("ij,ij->i", a, w) <= cos_limit * wn)))


def test_first_clear_and_blocking_match_numpy() -> None:
    rng = np.random.default_rng(62)
    seen = {True: 0, False: 0}
    for _ in range(300):
        m = int(rng.integers(1, 10))
        obs, v_r = _scene(rng, m)
        found = assess.assess(obs, v_r, CFG)  # type: ignore[arg-type]
        p, vo = found.pv[:, 0], found.pv[:, 1]
        r = found.table[:, assess.SAFETY_RADIUS]
        vs = rng.normal(size=(4, 3)) * 5.0
        idx = [i for i in range(m) if rng.random() < 0.8]
        clears = np.array([_cone_clear_numpy(p, vo, r, v) for v in vs])  # (4, m)
        want = next((j for j in range(4) if clears[j, idx].all()), -1)
        assert assess.first_clear(found, idx, [tuple(v) for v in vs.tolist()]) == want
        seen[want >= 0] += 1
        v = tuple(vs[0].tolist())
        assert assess.blocking(found, idx, v) == [i for i in idx if not clears[0, i]]  # type: ignore[arg-type]
        # against general.safe_mask itself (no limits), one obstacle at a time
        for i in idx:
            pr = general.Problem(
                np.array(v_r), p[i : i + 1], vo[i : i + 1], r[i : i + 1], (1.0,), 0.0, math.inf,
                -math.inf, math.inf, "angle",
            )  # fmt: skip
            assert bool(general.safe_mask(pr, vs[:1])[0]) == (
                i not in assess.blocking(found, [i], v)
            )  # type: ignore[arg-type]
    assert seen[True] >= 30 and seen[False] >= 30, seen
    empty = assess.assess([], (1.0, 0.0, 0.0), CFG)
    assert assess.first_clear(empty, [], [(1.0, 0.0, 0.0)]) == 0


def test_first_clear_shortcut_passes_receding_relative_velocities() -> None:
    # w = vo - v pointing away from the robot's side of the obstacle: outside every cone
    obs = [ObstacleEstimate(np.array([10.0, 0.0, 0.0]), np.array([0.0, 0.0, 0.0]), 1.0)]
    found = assess.assess(obs, (3.0, 0.0, 0.0), CFG)
    assert assess.first_clear(found, [0], [(-3.0, 0.0, 0.0)], shortcut=True) == 0
    assert assess.first_clear(found, [0], [(3.0, 0.0, 0.0)], shortcut=True) == -1
    assert assess.first_clear(found, [0], [(3.0, 0.0, 0.0)], skip=0) == 0


def test_near_cones_rows_match_plain_maths() -> None:
    rng = np.random.default_rng(63)
    s = 5.0
    d = (1.0, 0.0, 0.0)
    near_seen = 0
    for _ in range(300):
        m = int(rng.integers(0, 6))
        p = rng.normal(size=(m, 3)) * 10.0 + np.array([12.0, 0.0, 0.0])
        r = np.linalg.norm(p, axis=1) * rng.uniform(0.05, 0.5, size=m)
        vo = rng.normal(size=(m, 3)) * rng.uniform(0.0, 0.7 * s, size=(m, 1)) / math.sqrt(3)
        hint = tuple((np.array(d) * s + rng.normal(size=3) * 0.5).tolist())
        rows, off = np.empty((m, 15)), np.empty(m)
        idx = np.arange(m, dtype=np.int64)
        n = warm._near_cones_kernel(p, vo, r, idx, d, s, hint, rows, off)  # type: ignore[arg-type]
        pn = np.linalg.norm(p, axis=1)
        a = -p / pn[:, None]
        alpha = np.arcsin(np.minimum(r / pn, 1.0))
        w = vo - np.array(hint)
        wn = np.linalg.norm(w, axis=1)
        ang = np.arccos(np.clip(np.einsum("ij,ij->i", a, w) / wn, -1.0, 1.0))
        near = [i for i in range(m) if wn[i] > 1e-12 and abs(ang[i] - alpha[i]) <= 0.05]
        fold = any(s * s - float(vo[i] @ vo[i]) <= 1e-9 * s * s for i in near)
        if (pn <= r).any() or fold:
            assert n == -1
            continue
        assert n == len(near)
        near_seen += n
        for k, i in enumerate(near):
            fa, e1, e2, ca, sa = cone_frame(tuple(p[i]), tuple(w[i]), d, float(r[i]))  # type: ignore[arg-type]
            want = [*vo[i], *fa, *e1, *e2, ca, sa, math.cos(alpha[i])]
            assert np.allclose(rows[k], want, rtol=1e-12, atol=1e-12)
            assert math.isclose(off[k], abs(ang[i] - alpha[i]), abs_tol=1e-9)
    assert near_seen >= 10, near_seen


def test_min_rotation_fast_matches_batch() -> None:
    rng = np.random.default_rng(64)
    n = 2000
    p = rng.normal(size=(n, 3)) * 10.0
    s = rng.uniform(1.0, 8.0, size=n)
    v_r = rng.normal(size=(n, 3))
    v_r *= (s / np.linalg.norm(v_r, axis=1))[:, None]
    vo = rng.normal(size=(n, 3))
    vo *= (rng.uniform(0.0, 0.9, size=n) * s / np.linalg.norm(vo, axis=1))[:, None]
    r = np.linalg.norm(p, axis=1) * rng.uniform(0.05, 0.9, size=n)
    vb, ok = min_rotation_batch(p, v_r, vo, r, s)
    agree = 0
    for i in range(n):
        got = min_rotation_fast(
            tuple(p[i].tolist()), tuple(v_r[i].tolist()), tuple(vo[i].tolist()),  # type: ignore[arg-type]
            float(r[i]), float(s[i]),
        )  # fmt: skip
        if got is None or not ok[i]:
            continue
        agree += 1
        assert np.allclose(got[0], vb[i], rtol=1e-7, atol=1e-7), i
        assert math.isclose(float(np.linalg.norm(got[0])), float(s[i]), rel_tol=1e-9)
    assert agree >= 0.9 * n, agree
    # where it does not apply: inside the sphere, an obstacle as fast as the robot, at rest
    assert min_rotation_fast((1.0, 0.0, 0.0), (3.0, 0.0, 0.0), (0.0, 0.0, 0.0), 2.0, 3.0) is None
    assert min_rotation_fast((9.0, 0.0, 0.0), (3.0, 0.0, 0.0), (-3.0, 0.0, 0.0), 2.0, 3.0) is None
    assert min_rotation_fast((9.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 2.0, 0.0) is None


def test_cone_frame_matches_numpy_frames_including_degenerate_hints() -> None:
    rng = np.random.default_rng(65)
    n = 500
    p = rng.normal(size=(n, 3)) * 10.0
    r = np.linalg.norm(p, axis=1) * rng.uniform(0.05, 0.95, size=n)
    w = rng.normal(size=(n, 3))
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    w[::5] = -p[::5] * 0.3  # w along the axis: e1 from d
    w[1::7] = 0.0
    d[2::5] = p[2::5] / np.linalg.norm(p[2::5], axis=1)[:, None]  # and d along it too
    w[2::5] = p[2::5]
    a, e1, e2, ca, sa = cone_frames(p, w, d, r)
    for i in range(n):
        got: tuple[Any, ...] = cone_frame(tuple(p[i]), tuple(w[i]), tuple(d[i]), float(r[i]))  # type: ignore[arg-type]
        want: tuple[Any, ...] = (a[i], e1[i], e2[i], ca[i], sa[i])
        for x, y in zip(got, want, strict=True):
            assert np.allclose(x, y, rtol=1e-12, atol=1e-12), i
        assert math.isclose(float(np.dot(got[0], got[1])), 0.0, abs_tol=1e-12)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("v_robot", [-7.88, 5.48, 1.7e308]),  # finite, but its square overflows to inf
        ("v_robot", [1001.0, 0.0, 0.0]),
        ("p_rel", [2e6, 0.0, 0.0]),
        ("v_obstacle", [0.0, -1e200, 0.0]),
        ("radius", 1e7),
    ],
)
def test_absurd_magnitudes_are_refused_not_turned_into_nan_commands(field: str, value: Any) -> None:
    """Before, decide() returned a NaN command for a finite 1.7e308 m/s robot velocity (the
    arithmetic overflowed); now anything beyond MAX_POSITION_M / MAX_SPEED_M_S is bad input."""
    v_r = np.array(value if field == "v_robot" else [10.0, 0.0, 0.0])
    ob = ObstacleEstimate(
        p_rel_ned_m=np.array(value if field == "p_rel" else [30.0, 0.5, 0.0]),
        v_obstacle_ned_m_s=np.array(value if field == "v_obstacle" else [-5.0, 0.0, 0.0]),
        radius_m=float(value) if field == "radius" else 0.5,
    )
    with pytest.raises(LocalUsageError, match="at most"):
        decide(v_r, [ob], 20.0, ProtectionConfig())
    with pytest.raises(LocalUsageError, match="at most"):
        threatened(v_r, [ob], ProtectionConfig())


def test_magnitudes_at_the_limits_give_finite_commands() -> None:
    rng = np.random.default_rng(5)
    for _ in range(300):
        speed = assess.MAX_SPEED_M_S * rng.uniform(0.5, 1.0)
        v_r = rng.normal(size=3)
        v_r *= speed / np.linalg.norm(v_r) / math.sqrt(3.0)  # every component within the limit
        obs = [
            ObstacleEstimate(
                p_rel_ned_m=rng.uniform(-1.0, 1.0, 3)
                * assess.MAX_POSITION_M
                * rng.choice([1e-6, 1.0]),
                v_obstacle_ned_m_s=rng.uniform(-1.0, 1.0, 3) * assess.MAX_SPEED_M_S,
                radius_m=float(rng.uniform(0.0, 1.0) * rng.choice([1.0, assess.MAX_POSITION_M])),
            )
            for _ in range(int(rng.integers(1, 4)))
        ]
        d = decide(v_r, obs, 20.0, ProtectionConfig())
        assert np.isfinite(d.accel_ned_m_s2).all() and np.isfinite(d.v_new_ned_m_s).all()
