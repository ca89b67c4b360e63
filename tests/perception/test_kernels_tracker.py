"""The tracker's and the snapshot's compiled kernels against the same maths written plainly in
numpy (random inputs, seeded; edge cases: no rows, one row, infinite variances)."""

from __future__ import annotations

import math
import types

import numpy as np
import pytest
from numpy.typing import NDArray

from companion.jit import KERNELS
from companion.perception.pipeline import Perception, PerceptionConfig
from companion.perception.reuse import ArrayPool
from companion.perception.segmentation import Measurement
from companion.perception.tracker import (
    Track,
    Tracker,
    TrackerConfig,
    fit_circles,
    inv_sym3,
    predict,
    predict_many,
    sphere_centre_from_cut,
    sphere_centre_unknown_height,
    update,
)

F64 = NDArray[np.float64]


def _spd(rng: np.random.Generator, k: int, n: int, scale: float = 1.0) -> F64:
    A = rng.normal(size=(k, n, n)) * scale
    out: F64 = A @ A.transpose(0, 2, 1) + 0.1 * np.eye(n)
    return out


def _predict_plain(X: F64, P: F64, dt: F64, q: float) -> tuple[F64, F64]:
    Xp, Pp = np.empty_like(X), np.empty_like(P)
    for n in range(X.shape[0]):
        F = np.eye(6)
        F[0:3, 3:6] = dt[n] * np.eye(3)
        a = abs(dt[n])
        Q = np.zeros((6, 6))
        Q[0:3, 0:3] = a**3 / 3.0 * np.eye(3)
        Q[0:3, 3:6] = Q[3:6, 0:3] = a**2 / 2.0 * np.eye(3)
        Q[3:6, 3:6] = a * np.eye(3)
        Xp[n] = F @ X[n]
        Pp[n] = F @ P[n] @ F.T + q * Q
    return Xp, Pp


def test_the_tracker_kernels_are_compiled_at_import() -> None:
    names = {name.rsplit(".", 1)[-1] for name in KERNELS if ".perception." in name}
    assert {
        "_predict_kernel",
        "_inv_sym3_kernel",
        "_sphere_cut_kernel",
        "_unknown_height_kernel",
        "_fit_circles_kernel",
        "_gated_costs_kernel",
        "_pairs_predict_kernel",
        "_pairs_update_kernel",
        "_estimates_kernel",
    } <= names


@pytest.mark.parametrize("k", [0, 1, 7])
def test_predict_many_is_f_p_ft_plus_q(k: int) -> None:
    rng = np.random.default_rng(k)
    X = rng.normal(size=(k, 6)) * 10
    P = _spd(rng, k, 6)
    dt = rng.uniform(-0.5, 2.0, size=k)  # negative: backwards, Q with |dt|
    Xp, Pp = predict_many(X, P, dt, 0.7)
    Xe, Pe = _predict_plain(X, P, dt, 0.7)
    np.testing.assert_allclose(Xp, Xe, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(Pp, Pe, rtol=1e-12, atol=1e-12)
    if k:
        x1, P1 = predict(X[0], P[0], float(dt[0]), 0.7)
        np.testing.assert_allclose(x1, Xe[0], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(P1, Pe[0], rtol=1e-12, atol=1e-12)


def test_predict_kernel_reads_the_given_rows_in_place() -> None:
    # rows[k] of the stacked states into output row k, repeats and any order: the same bits
    # as predicting copies of those rows one by one
    from companion.perception.kalman import _predict_kernel

    rng = np.random.default_rng(11)
    X = rng.normal(size=(9, 6)) * 10
    P = _spd(rng, 9, 6)
    rows = np.array([7, 2, 2, 0, 8], dtype=np.int64)
    dt = rng.uniform(-0.5, 2.0, size=rows.shape[0])
    Xp, Pp = np.empty((5, 6)), np.empty((5, 6, 6))
    _predict_kernel(X, P, rows, dt, 0.7, Xp, Pp)
    for k, r in enumerate(rows.tolist()):
        x1, P1 = predict_many(X[r : r + 1].copy(), P[r : r + 1].copy(), dt[k : k + 1], 0.7)
        assert Xp[k].tobytes() == x1[0].tobytes()
        assert Pp[k].tobytes() == P1[0].tobytes()


def test_predict_many_takes_views_of_other_layouts() -> None:
    rng = np.random.default_rng(5)
    X = rng.normal(size=(6, 12))[:, ::2]  # (6, 6), a strided view
    P = _spd(rng, 6, 6).transpose(0, 2, 1)  # symmetric anyway, a non-C layout
    dt = np.linspace(0, 1, 12)[::2]
    Xp, Pp = predict_many(X, P, dt, 1.0)
    Xe, Pe = _predict_plain(np.ascontiguousarray(X), np.ascontiguousarray(P), dt, 1.0)
    np.testing.assert_allclose(Pp, Pe, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(Xp, Xe, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("k", [0, 1, 9])
def test_inv_sym3_is_the_inverse(k: int) -> None:
    rng = np.random.default_rng(10 + k)
    S = _spd(rng, k, 3, scale=3.0)
    np.testing.assert_allclose(inv_sym3(S), np.linalg.inv(S).reshape(k, 3, 3), rtol=1e-9)


def _sphere_plain(
    cut: F64, n: F64, r: F64, rvar: F64, big: F64, bvar: F64, inplane: F64, pred: F64, pcov: F64
) -> tuple[F64, F64, F64, F64]:
    """The sphere-cut centre (tracker.sphere_centre_from_cut's docstring), one cut at a time."""
    k = cut.shape[0]
    c_out, cov_out, w_out, m_out = np.empty((k, 3)), np.empty((k, 3, 3)), np.empty(k), np.empty(k)
    for i in range(k):
        h2 = max(big[i] ** 2 - r[i] ** 2, 0.0)
        h = math.sqrt(h2)
        sd = math.sqrt(4 * r[i] ** 2 * rvar[i] + 4 * big[i] ** 2 * bvar[i])
        var_h = (
            min(sd**2 / (4 * max(h2, sd) + 1e-12), big[i] ** 2 / 3)
            if math.isfinite(sd)
            else (big[i] ** 2 / 3)
        )
        var_h = max(var_h, 1e-4)
        nn = np.outer(n[i], n[i])
        cov = inplane[i] * (np.eye(3) - nn) + var_h * nn
        S = pcov[i] + cov
        maha = []
        for s in (+1.0, -1.0):
            y = cut[i] + s * h * n[i] - pred[i]
            maha.append(float(y @ np.linalg.solve(S, y)))
        w = 1.0 / (1.0 + math.exp((maha[0] - maha[1]) / 2.0))
        e = w - (1.0 - w)
        c_out[i] = cut[i] + e * h * n[i]
        cov_out[i] = cov + (1.0 - e * e) * h2 * nn
        w_out[i], m_out[i] = w, min(maha)
    return c_out, cov_out, w_out, m_out


@pytest.mark.parametrize("k", [0, 1, 40])
def test_sphere_centre_from_cut_matches_the_two_hypotheses_written_out(k: int) -> None:
    rng = np.random.default_rng(20 + k)
    n = rng.normal(size=(k, 3))
    n /= np.linalg.norm(n, axis=1)[:, None]
    big = rng.uniform(0.3, 3.0, size=k)
    r = big * rng.uniform(0.0, 1.2, size=k)  # some cuts wider than the sphere: h = 0
    rvar = rng.uniform(1e-4, 0.05, size=k)
    if k:
        rvar[0] = np.inf  # unknown cut radius
    bvar = rng.uniform(1e-4, 0.01, size=k)
    inplane = rng.uniform(1e-3, 0.02, size=k)
    pred = rng.normal(size=(k, 3)) * 5
    cut = pred + rng.normal(size=(k, 3))
    pcov = _spd(rng, k, 3, scale=0.3)
    args = (cut, n, r, rvar, big, bvar, inplane, pred, pcov)
    got = sphere_centre_from_cut(*args)
    want = _sphere_plain(*args)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_allclose(g, w, rtol=1e-7, atol=1e-9)


@pytest.mark.parametrize("k", [0, 1, 6])
def test_sphere_centre_unknown_height_written_out(k: int) -> None:
    rng = np.random.default_rng(30 + k)
    n = rng.normal(size=(k, 3))
    n /= np.linalg.norm(n, axis=1)[:, None]
    cut = rng.normal(size=(k, 3))
    big = rng.uniform(0.001, 2.0, size=k)  # the smallest: the 1e-4 floor of the variance
    inplane = rng.uniform(1e-3, 0.02, size=k)
    c, cov = sphere_centre_unknown_height(cut, n, big, inplane)
    np.testing.assert_array_equal(c, cut)
    for i in range(k):
        nn = np.outer(n[i], n[i])
        want = inplane[i] * (np.eye(3) - nn) + max(big[i] ** 2 / 3, 1e-4) * nn
        np.testing.assert_allclose(cov[i], want, rtol=1e-12, atol=1e-15)


def _meas(rng: np.random.Generator, t: float, pts: F64 | None = None, **kw: object) -> Measurement:
    c = rng.normal(size=3) * 8
    A = rng.normal(size=(2, 2)) * 0.1
    fields: dict[str, object] = dict(
        time_s=t,
        center_ned_m=c,
        horizontal_cov_m2=A @ A.T + 0.01 * np.eye(2),
        radius_m=float(rng.uniform(0.2, 1.5)),
        n_points=5,
        scanner="front",
        range_m=10.0,
        down_min_m=float(c[2] - 0.4),
        down_max_m=float(c[2] + 0.3),
        points_ne_m=pts,
    )
    fields.update(kw)
    return Measurement(**fields)  # type: ignore[arg-type]


def _circle_fit_plain(pts: F64, c0: F64, r: float) -> F64:
    c = c0.copy()
    for _ in range(2):
        d = pts - c
        dist = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)
        J = -d / dist[:, None]
        res = dist - r
        A, b = J.T @ J, J.T @ res
        if np.linalg.det(A) > 1e-6:
            c = c - np.linalg.solve(A, b)
    return c if math.hypot(*(c - c0)) <= 0.5 * r else c0


def test_fit_circles_is_gauss_newton_per_segment() -> None:
    rng = np.random.default_rng(40)
    ms, starts, radii = [], [], []
    for n in range(8):
        r = float(rng.uniform(0.3, 2.0))
        centre = rng.normal(size=2) * 10
        a = rng.uniform(-1.0, 1.0, size=int(rng.integers(1, 9)))  # 1..8 returns: some < 3
        pts = (
            centre
            + r * np.stack((np.cos(a), np.sin(a)), axis=1)
            + rng.normal(size=(a.size, 2)) * 0.02
        )
        ms.append(_meas(rng, 1.0, pts, occluded=bool(n == 3)))
        starts.append(centre + rng.normal(size=2) * (0.1 if n != 5 else 3.0))  # 5: wanders off
        radii.append(r)
    start = np.array(starts)
    got = fit_circles(start, [], ms, cut_radius_m=np.array(radii))
    for n, m in enumerate(ms):
        assert m.points_ne_m is not None
        if m.points_ne_m.shape[0] < 3 or m.occluded:
            np.testing.assert_array_equal(got[n], start[n])
        else:
            want = _circle_fit_plain(m.points_ne_m, start[n], radii[n])
            np.testing.assert_allclose(got[n], want, rtol=1e-10, atol=1e-12)
    np.testing.assert_array_equal(
        fit_circles(start[:0], [], [], cut_radius_m=np.zeros(0)), start[:0]
    )


def _tracker_with(rng: np.random.Generator, k: int) -> Tracker:
    tr = Tracker(TrackerConfig())
    for i in range(k):
        x = np.concatenate((rng.normal(size=3) * 8, rng.normal(size=3)))
        t = Track(i + 1, x, _spd(rng, 1, 6, 0.3)[0], time_s=1.0 - 0.01 * i, born_s=0.0,
                  last_update_s=1.0)  # fmt: skip
        t.add_radius(1.0, float(rng.uniform(0.0, 1.0)) if i else 0.0, 2.0)  # 0: no radius yet
        t.band_lo_m, t.band_hi_m = float(x[2] - 0.5), float(x[2] + 0.5)
        tr.tracks.append(t)
    return tr


@pytest.mark.parametrize(("n_t", "n_m"), [(0, 3), (1, 0), (1, 1), (6, 5)])
def test_gated_costs_written_out(n_t: int, n_m: int) -> None:
    rng = np.random.default_rng(50 + n_t * 10 + n_m)
    tr = _tracker_with(rng, n_t)
    ms = [_meas(rng, 1.05) for _ in range(n_m)]
    pos, cost = tr._gated_costs(ms, 1.05)
    assert pos.shape == (n_t, 3) and cost.shape == (n_t, n_m)
    cfg = tr.config
    for i, t in enumerate(tr.tracks):
        xp, Pp = predict(t.x, t.P, 1.05 - t.time_s, cfg.accel_noise_m2_s3)
        np.testing.assert_allclose(pos[i], xp[0:3], rtol=1e-12, atol=1e-12)
        margin = cfg.height_gate_m + 3 * math.sqrt(max(Pp[2, 2], 0.0))
        for j, m in enumerate(ms):
            if m.down_max_m < t.band_lo_m - margin or m.down_min_m > t.band_hi_m + margin:
                assert cost[i, j] == math.inf
                continue
            r = t.radius_m() if t.radius_m() > 0 else m.radius_m
            y = m.center_for_radius(r)[0:2] - xp[0:2]
            S = Pp[0:2, 0:2] + m.horizontal_cov_m2
            assert cost[i, j] == pytest.approx(float(y @ np.linalg.solve(S, y)), rel=1e-9)


def test_update_pairs_is_predict_then_update_for_every_pair() -> None:
    """Several pairs in another order than the tracks', the band's height (no scan plane
    normal: not sphere-like), no returns to fit: each pair as predict() + update()."""
    rng = np.random.default_rng(60)
    tr = _tracker_with(rng, 5)
    before = [(t.x.copy(), t.P.copy(), t.time_s) for t in tr.tracks]
    ms = [_meas(rng, 1.05 + 0.001 * j) for j in range(4)]
    pairs = [(0, 2), (2, 0), (3, 3), (4, 1)]
    tr._update_pairs(pairs, ms)
    cfg = tr.config
    for i, j in pairs:
        x0, P0, t0 = before[i]
        m = ms[j]
        x, P = predict(x0, P0, m.time_s - t0, cfg.accel_noise_m2_s3)
        lo, hi = m.down_min_m, m.down_max_m  # a fresh band (the track's deques were empty)
        R = np.zeros((3, 3))
        R[0:2, 0:2] = m.horizontal_cov_m2
        R[2, 2] = (0.5 * (hi - lo)) ** 2 / 3.0 + 0.03**2 + 0.05**2
        r_big = max(tr.tracks[i].radius_m(), m.radius_m)
        h = 0.5 * (lo + hi) - x0[2]
        cut = math.sqrt(max(r_big**2 - h**2, m.radius_m**2))
        z = np.array([*m.center_for_radius(cut)[0:2], 0.5 * (lo + hi)])
        xe, Pe = update(x, P, z, R)
        np.testing.assert_allclose(tr.tracks[i].x, xe, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(tr.tracks[i].P, Pe, rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(tr.tracks[1].x, before[1][0])  # unmatched: untouched


@pytest.mark.parametrize("k", [0, 1, 6])
def test_estimates_written_out(k: int) -> None:
    rng = np.random.default_rng(70 + k)
    tr = _tracker_with(rng, k)
    cfg = PerceptionConfig(tracker=TrackerConfig(confident_position_sigma_m=1.0))
    per = types.SimpleNamespace(config=cfg, tracker=tr, _snapshot_arrays=ArrayPool(3))
    p_veh, v_veh = rng.normal(size=3), rng.normal(size=3)
    now = 1.2
    est = Perception._estimates(per, list(range(k)), now, p_veh, v_veh)  # type: ignore[arg-type]
    assert len(est) == k
    q = cfg.tracker.accel_noise_m2_s3
    want = []
    for t in tr.tracks:
        x, P = predict(t.x, t.P, now - t.time_s, q)
        want.append((float(np.linalg.norm(x[0:3] - p_veh)), t, x, P))
    want.sort(key=lambda w: w[0])
    for e, (rng_m, t, x, P) in zip(est, want, strict=True):
        assert e.track_id == t.track_id
        assert e.range_m == pytest.approx(rng_m, rel=1e-12)
        np.testing.assert_allclose(e.position_ned_m, x[0:3], rtol=1e-12)
        np.testing.assert_allclose(e.p_rel_ned_m, x[0:3] - p_veh, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(e.v_obstacle_ned_m_s, x[3:6], rtol=1e-12)
        np.testing.assert_allclose(e.v_rel_ned_m_s, x[3:6] - v_veh, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(e.covariance, P, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(e.position_cov_m2, P[0:3, 0:3], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(e.velocity_cov_m2_s2, P[3:6, 3:6], rtol=1e-12, atol=1e-12)
        assert e.radius_m == t.radius_m()
        assert e.age_s == now - t.born_s and e.since_update_s == now - t.last_update_s
        assert e.confident == (math.sqrt(max(np.trace(P[0:3, 0:3]), 0)) <= 1.0)
        assert e.static == (float(np.linalg.norm(x[3:6])) < cfg.tracker.static_speed_m_s)


def _shortcut_plain(cost: F64, gate: float) -> list[tuple[int, int]] | None:
    """assignment.shortcut_pairs's two rules, written out on the gated entries."""
    fin = math.isfinite(gate)
    gated = [
        (i, j, float(c))
        for (i, j), c in np.ndenumerate(cost)
        if c <= gate and (fin or math.isfinite(c))
    ]
    rows = [i for i, _, _ in gated]
    cols = [j for _, j, _ in gated]
    if len(set(rows)) == len(rows) and len(set(cols)) == len(cols):
        return [(i, j) for i, j, _ in gated]
    best: dict[int, list[float]] = {}
    for i, j, c in gated:
        b = best.setdefault(i, [math.inf, math.inf, -1.0])
        if b[2] < 0 or c < b[0]:
            b[1], b[0], b[2] = b[0], c, float(j)
        elif c < b[1]:
            b[1] = c
    chosen = [int(b[2]) for b in best.values()]
    if len(set(chosen)) != len(chosen):
        return None
    margin = 1e-9 * (1.0 + max(b[0] for b in best.values()))
    if not all(b[1] - b[0] > margin for b in best.values()):
        return None
    return sorted(zip(best.keys(), chosen, strict=True))


@pytest.mark.parametrize("seed", range(60))
def test_shortcut_pairs_written_out(seed: int) -> None:
    from companion.perception.assignment import shortcut_pairs

    rng = np.random.default_rng(seed)
    n, m = int(rng.integers(1, 7)), int(rng.integers(1, 7))
    cost = rng.uniform(0.0, 20.0, (n, m))
    cost[rng.random((n, m)) < 0.5] = np.inf
    cost[rng.random((n, m)) < 0.1] = np.nan
    if seed % 4 == 0:
        cost = np.round(cost)  # ties
    gate = math.inf if seed % 5 == 0 else 13.82
    assert shortcut_pairs(cost, gate) == _shortcut_plain(cost, gate)


def test_estimates_of_some_tracks_are_those_tracks_alone() -> None:
    # the chosen rows gathered in the kernel: the same estimates as of a tracker holding only
    # those tracks
    rng = np.random.default_rng(77)
    tr = _tracker_with(rng, 6)
    cfg = PerceptionConfig(tracker=TrackerConfig(confident_position_sigma_m=1.0))
    per = types.SimpleNamespace(config=cfg, tracker=tr, _snapshot_arrays=ArrayPool(3))
    p_veh, v_veh = rng.normal(size=3), rng.normal(size=3)
    some = Perception._estimates(per, [4, 1, 2], 1.2, p_veh, v_veh)  # type: ignore[arg-type]
    assert not isinstance(some, tuple)
    alone = _tracker_with(np.random.default_rng(77), 6)
    alone.tracks = [alone.tracks[i] for i in (4, 1, 2)]
    per_alone = types.SimpleNamespace(config=cfg, tracker=alone, _snapshot_arrays=ArrayPool(3))
    want = Perception._estimates(per_alone, [0, 1, 2], 1.2, p_veh, v_veh)  # type: ignore[arg-type]
    assert not isinstance(want, tuple)
    assert some.track_ids == want.track_ids and len(some.track_ids) == 3
    np.testing.assert_array_equal(some.state_ned, want.state_ned)
    np.testing.assert_array_equal(some.covariance, want.covariance)
    np.testing.assert_array_equal(some.rel_ned, want.rel_ned)


def test_estimates_order_puts_nan_ranges_last_as_argsort_does() -> None:
    from companion.perception.pipeline import _estimates_kernel

    X = np.zeros((4, 6))
    X[:, 0] = [np.nan, 5.0, 3.0, 5.0]  # one track's state gone NaN; a tie at 5 m
    P = np.tile(np.eye(6), (4, 1, 1))
    out = (np.empty((4, 6)), np.empty((4, 6, 6)), np.empty((4, 6)), np.empty((4, 2), bool))
    order = np.empty(4, dtype=np.int64)
    idx = np.arange(4, dtype=np.int64)
    _estimates_kernel(
        X, P, idx, np.zeros(4), 0.0, 1.0, np.zeros(3), np.zeros(3), 1.0, 0.5, *out, order
    )
    ranges = np.hypot(X[:, 0], np.hypot(X[:, 1], X[:, 2]))  # (zero velocity: X at now)
    assert order.tolist() == np.argsort(ranges, kind="stable").tolist() == [2, 1, 3, 0]
    # the outputs are in that order: row n is track order[n]
    np.testing.assert_array_equal(out[0], X[order])
    np.testing.assert_array_equal(out[2], X[order])
