"""The horizontal least rotation's certified walk and the escape's pruned scoring: the same
answers, bit for bit, as the walks that test every sample and score every obstacle."""

from __future__ import annotations

import math

import numba
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.protection import assess, general, horizontal
from companion.protection.assess import P_NORM, SAFETY_RADIUS, cone_cos_limit

_BISECTIONS = horizontal._BISECTIONS
YAW_SAMPLES = horizontal.YAW_SAMPLES
EDGE_NUDGE_RAD = horizontal.EDGE_NUDGE_RAD
_blocks = horizontal._blocks


@numba.njit(cache=False)
def _all_clear(axis, cos_limit, vo, rho, vd, t, m):  # type: ignore[no-untyped-def]
    vx, vy = math.cos(t) * rho, math.sin(t) * rho
    for j in range(m):  # noqa: SIM110 (a generator in all() does not compile)
        if _blocks(axis, cos_limit, vo, vx, vy, vd, j):
            return False
    return True


@numba.njit(cache=False)
def _full_walk(pv, table, idx, rho, vd, t0, out):  # type: ignore[no-untyped-def]
    """The walk that tests every obstacle at every sample, both sides in step (the compiled
    kernel before its certificates), returning as _least_rotation_kernel does."""
    m = idx.shape[0]
    axis = np.empty(3 * m)
    vo = np.empty(3 * m)
    cos_limit = np.empty(m)
    for j in range(m):
        i = idx[j]
        pn, r = table[i, P_NORM], table[i, SAFETY_RADIUS]
        if pn <= r:
            return 0
        cos_limit[j] = cone_cos_limit(pn, r)
        pd = pn if pn > 1e-12 else 1.0
        for c in range(3):
            axis[3 * j + c] = -pv[i, 0, c] / pd
            vo[3 * j + c] = pv[i, 1, c]
    prev = np.empty((2, m), dtype=np.bool_)
    cur = np.empty(m, dtype=np.bool_)
    edges = np.empty(m + 2)
    clear = True
    vx, vy = math.cos(t0) * rho, math.sin(t0) * rho
    for j in range(m):
        prev[0, j] = prev[1, j] = _blocks(axis, cos_limit, vo, vx, vy, vd, j)
        clear = clear and not prev[0, j]
    best_off, best_t = math.inf, t0
    if clear:
        best_off = 0.0
    step = math.pi / YAW_SAMPLES
    k = 1
    while best_off == math.inf and k <= YAW_SAMPLES:
        a_off, b_off = (k - 1) * step, k * step
        for s in range(2):
            side = 1.0 if s == 0 else -1.0
            changed = 0
            t = t0 + side * b_off
            vx, vy = math.cos(t) * rho, math.sin(t) * rho
            for j in range(m):
                cur[j] = _blocks(axis, cos_limit, vo, vx, vy, vd, j)
                if cur[j] != prev[s, j]:
                    changed += 1
            if changed:
                n = 1
                edges[0] = a_off
                for j in range(m):
                    if cur[j] == prev[s, j]:
                        continue
                    lo, hi = a_off, b_off
                    for _ in range(_BISECTIONS):
                        mid = 0.5 * (lo + hi)
                        if mid <= lo or mid >= hi:
                            break
                        t = t0 + side * mid
                        vx, vy = math.cos(t) * rho, math.sin(t) * rho
                        inside = _blocks(axis, cos_limit, vo, vx, vy, vd, j)
                        if inside == prev[s, j]:
                            lo = mid
                        else:
                            hi = mid
                    edges[n] = hi
                    n += 1
                edges[n] = b_off
                n += 1
                edges[1 : n - 1].sort()
                for q in range(n - 1):
                    lo, hi = edges[q], edges[q + 1]
                    probe = hi if q == n - 2 else 0.5 * (lo + hi)
                    if _all_clear(axis, cos_limit, vo, rho, vd, t0 + side * probe, m):
                        for _ in range(_BISECTIONS):
                            mid = 0.5 * (lo + probe)
                            if mid <= lo or mid >= probe:
                                break
                            if _all_clear(axis, cos_limit, vo, rho, vd, t0 + side * mid, m):
                                probe = mid
                            else:
                                lo = mid
                        nudged = probe + EDGE_NUDGE_RAD
                        if _all_clear(axis, cos_limit, vo, rho, vd, t0 + side * nudged, m):
                            probe = nudged
                        if probe < best_off:
                            best_off, best_t = probe, t0 + side * probe
                        break
            for j in range(m):
                prev[s, j] = cur[j]
        k += 1
    if best_off == math.inf:
        return -1
    out[0], out[1], out[2] = math.cos(best_t) * rho, math.sin(best_t) * rho, vd
    return 1


def _tables(p: np.ndarray, vo: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """An assessment's pv and table as the kernels read them (|p| and the safety radius)."""
    pv = np.stack([p, vo], axis=1).astype(np.float64)
    table = np.zeros((p.shape[0], assess.COLUMNS))
    table[:, P_NORM] = np.sqrt(np.einsum("mi,mi->m", p, p))
    table[:, SAFETY_RADIUS] = r
    return pv, table


def _both(
    p: np.ndarray, vo: np.ndarray, r: np.ndarray, rho: float, vd: float, t0: float
) -> tuple[tuple[int, np.ndarray], tuple[int, np.ndarray]]:
    pv, table = _tables(p, vo, r)
    idx = np.arange(p.shape[0], dtype=np.int64)
    got, want = np.full(3, np.nan), np.full(3, np.nan)
    a = horizontal._least_rotation_kernel(pv, table, idx, rho, vd, t0, got)
    b = _full_walk(pv, table, idx, rho, vd, t0, want)
    return (a, got), (b, want)


def _assert_same(p: np.ndarray, vo: np.ndarray, r: np.ndarray, rho: float, vd: float,
                 t0: float) -> int:  # fmt: skip
    (a, got), (b, want) = _both(p, vo, r, rho, vd, t0)
    assert a == b, (a, b)
    if a == 1:
        assert np.array_equal(got, want), (got, want)  # bit for bit
    return a


def _wall(n: int, dist: float, spread: float, radius: float, bearing: float) -> np.ndarray:
    """n balls on a line across the bearing, ``spread`` m apart, ``dist`` m away."""
    c = dist * np.array([math.cos(bearing), math.sin(bearing), 0.0])
    along = np.array([-math.sin(bearing), math.cos(bearing), 0.0])
    return np.array([c + (k - (n - 1) / 2.0) * spread * along for k in range(n)])


ball = st.tuples(
    st.floats(-40.0, 40.0), st.floats(-40.0, 40.0), st.floats(-3.0, 3.0),
    st.floats(-6.0, 6.0), st.floats(-6.0, 6.0), st.floats(-1.0, 1.0), st.floats(0.2, 6.0),
)  # fmt: skip


@settings(max_examples=300, deadline=None)
@given(
    st.lists(ball, min_size=1, max_size=12),
    st.floats(0.0, 9.0),
    st.floats(-2.0, 2.0),
    st.floats(-math.pi, math.pi),
)
def test_the_certified_walk_is_the_full_walk(
    obs: list[tuple[float, ...]], rho: float, vd: float, t0: float
) -> None:
    # any scene (obstacles anywhere around, moving): the answer and its bits, or the same -1/0
    p = np.array([o[:3] for o in obs])
    vo = np.array([o[3:6] for o in obs])
    r = np.array([o[6] for o in obs])
    _assert_same(p, vo, r, rho, vd, t0)


@settings(max_examples=150, deadline=None)
@given(
    st.integers(2, 12),
    st.floats(6.0, 30.0),
    st.floats(0.5, 4.0),
    st.floats(0.3, 2.5),
    st.floats(-1.0, 1.0),
    st.floats(1.0, 8.0),
    st.floats(-0.5, 0.5),
)
def test_a_wall_of_balls_is_walked_as_in_full(
    n: int, dist: float, spread: float, radius: float, bearing: float, rho: float, vd: float
) -> None:
    # the daemon's hard case: a wall across the heading (mostly no safe yaw: the walk's whole
    # circle), static or drifting towards the robot
    p = _wall(n, dist, spread, radius, bearing)
    r = np.full(n, radius)
    for vo in (np.zeros((n, 3)), np.tile([-1.5, 0.3, 0.0], (n, 1))):
        _assert_same(p, vo, r, rho, vd, 0.0)


def test_a_wall_with_no_safe_yaw_is_reported_as_none() -> None:
    # ten balls all around (the wall closed into a ring): nothing safe, -1 from both walks
    t = np.arange(10) * (2.0 * math.pi / 10)
    p = 8.0 * np.stack([np.cos(t), np.sin(t), np.zeros(10)], axis=1)
    r = np.full(10, 3.5)
    assert _assert_same(p, np.zeros((10, 3)), r, 5.0, 0.0, 0.3) == -1


def _gap_scene(gap_rad: float, at_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """Static cones (the robot at their apex: each along +p, half-angle alpha - tol) that
    cover the whole circle but a gap of ``gap_rad`` centred ``at_rad`` from the heading 0:
    two 20 deg cones whose edges leave the gap, and more overlapping ones all the way round."""
    tol = general.ANGLE_TOL_RAD
    half = math.radians(20.0)
    d = 15.0
    centres = [at_rad - 0.5 * gap_rad - half, at_rad + 0.5 * gap_rad + half]
    first, last = (
        at_rad + 0.5 * gap_rad + 2.0 * half + math.radians(5.0),
        (at_rad - 0.5 * gap_rad - 2.0 * half - math.radians(5.0) + 2.0 * math.pi),
    )
    n = math.ceil((last - first) / math.radians(30.0)) + 1
    centres += list(np.linspace(first, last, n))
    p = d * np.array([[math.cos(c), math.sin(c), 0.0] for c in centres])
    return p, np.full(len(centres), d * math.sin(half + tol))


def test_a_narrow_gap_far_from_the_heading_is_not_skipped() -> None:
    # a safe arc much narrower than the samples' spacing (0.18 deg), far out on the walk
    # where the certificates skip whole runs of samples: found, and where the full walk finds it
    for gap_deg, at_deg in ((0.01, 80.0), (0.002, -110.0), (0.05, 61.3)):
        p, r = _gap_scene(math.radians(gap_deg), math.radians(at_deg))
        got = _assert_same(p, np.zeros_like(p), r, 4.0, 0.0, 0.0)
        assert got == 1
        (_, v), _ = _both(p, np.zeros_like(p), r, 4.0, 0.0, 0.0)
        assert abs(math.atan2(v[1], v[0]) - math.radians(at_deg)) < math.radians(gap_deg)


def test_the_certificate_does_not_skip_a_boundary() -> None:
    # the walk's first skip from the heading, one cone: the sample just inside its boundary
    # is reached (the boundary's bisection is the full walk's), whichever side it is on
    for bearing in np.linspace(0.05, 3.0, 23):
        for sgn in (1.0, -1.0):
            p = 20.0 * np.array([[math.cos(sgn * bearing), math.sin(sgn * bearing), 0.0]])
            _assert_same(p, np.zeros((1, 3)), np.array([6.0]), 5.0, 0.0, 0.0)
            # and with the heading inside the cone
            _assert_same(p, np.zeros((1, 3)), np.array([6.0]), 5.0, 0.0, sgn * bearing)


escape_ball = st.tuples(
    st.floats(1.0, 40.0), st.floats(-math.pi, math.pi), st.floats(-2.0, 2.0),
    st.floats(-5.0, 5.0), st.floats(-5.0, 5.0), st.floats(-1.0, 1.0), st.floats(0.2, 8.0),
)  # fmt: skip


@settings(max_examples=200, deadline=None)
@given(
    st.lists(escape_ball, min_size=1, max_size=14),
    st.floats(-2.0, 2.0),
    st.lists(st.floats(0.0, 10.0), min_size=1, max_size=3),
)
def test_the_pruned_escape_is_the_numpy_one_on_crowds(
    obs: list[tuple[float, ...]], vd: float, speeds: list[float]
) -> None:
    # many obstacles (the pruning stops a sample's scoring at the first obstacle that rules it
    # out): the same velocity as escape_numpy, bit for bit
    p = np.array([[d * math.cos(s), d * math.sin(s), u] for d, s, u, *_ in obs])
    vo = np.array([o[3:6] for o in obs])
    r = np.array([o[6] for o in obs])
    pr = general.Problem(
        np.array([max(speeds), 0.0, vd]), p, vo, r, tuple(speeds), min(speeds), max(speeds),
        vd, vd, "angle",
    )  # fmt: skip
    assert np.array_equal(horizontal.escape(pr), horizontal.escape_numpy(pr))


def test_the_escape_with_a_nan_input_is_the_numpy_one() -> None:
    # a NaN velocity makes NaN clearances: no pruning, np.argmax's NaN kept as the maximum
    p = _wall(6, 9.0, 1.5, 1.0, 0.0)
    vo = np.zeros((6, 3))
    vo[3, 0] = math.nan
    pr = general.Problem(
        np.array([4.0, 0.0, 0.0]), p, vo, np.full(6, 1.0), (4.0,), 4.0, 4.0, 0.0, 0.0, "angle"
    )  # fmt: skip
    fast, ref = horizontal.escape(pr), horizontal.escape_numpy(pr)
    assert np.array_equal(fast, ref, equal_nan=True), (fast, ref)
