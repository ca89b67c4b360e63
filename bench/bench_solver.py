"""Solver benchmark: one solve, batch throughput, and the Monte Carlo table against baselines.

Targets (issue 3): one solve <= 20 us median; batch >= 1,000,000 encounters/s on one core;
a seeded Monte Carlo over >= 100,000 encounters by family. Issue 6: the solver's share of the
scan -> setpoint p99 (<= 3 ms) should be <= ~0.5 ms: the "sequence" figure, decide() over 75 Hz
scan sequences with and without the last scan's hint (warm start).
"""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Sequence

import numpy as np

from companion.protection import montecarlo
from companion.protection.batch import solve_batch
from companion.protection.cone import min_rotation_fast
from companion.protection.config import ProtectionConfig
from companion.protection.scenarios import (
    SINGLE_FAMILIES,
    generate,
    ten_obstacle_encounters,
    ten_obstacle_sequences,
)
from companion.protection.solver import Hint, ObstacleEstimate, decide

SEED = 20261213
MC_PER_FAMILY = 19_600  # x 5 single-obstacle families + 2,000 'several' = 100,000
MC_SEVERAL = 2_000
BATCH_ROWS = 1_000_000


def _median_us(calls: Sequence[tuple[object, ...]], fn: object, block: int = 50) -> float:
    """Median per-call CPU time (us) over blocks of calls: robust on a shared machine."""
    per = []
    f = fn  # a callable taking the tuple's items
    for i in range(0, len(calls) - block + 1, block):
        chunk = calls[i : i + block]
        t0 = time.process_time()
        for args in chunk:
            f(*args)  # type: ignore[operator]
        per.append((time.process_time() - t0) / block * 1e6)
    return statistics.median(per)


def _single_solve_us() -> tuple[float, float, float, float, float]:
    enc = generate("head-on", 3000, SEED)
    cfg = ProtectionConfig()
    core_calls, decide_calls = [], []
    hot = 0
    for i in range(enc.n):
        p = tuple(float(x) for x in enc.p_rel_m[i, 0])
        vo = tuple(float(x) for x in enc.v_obstacle_m_s[i, 0])
        vr = tuple(float(x) for x in enc.v_robot_m_s[i])
        r = float(enc.safety_radius_m[i, 0])
        core_calls.append((p, vr, vo, r, math.sqrt(sum(x * x for x in vr))))
        ob = [ObstacleEstimate(p, vo, r - 1.5)]  # type: ignore[arg-type]
        decide_calls.append((vr, ob, None, cfg))
        hot += decide(vr, ob, None, cfg).threat
    core = _median_us(core_calls, min_rotation_fast)
    full = _median_us(decide_calls, decide)
    several = generate("several", 300, SEED + 1)
    multi_calls = []
    for i in range(several.n):
        ob3 = [
            ObstacleEstimate(several.p_rel_m[i, j], several.v_obstacle_m_s[i, j],
                             float(several.safety_radius_m[i, j]) - 1.5)
            for j in range(several.p_rel_m.shape[1])
        ]  # fmt: skip
        multi_calls.append((several.v_robot_m_s[i], ob3, 20.0, cfg))
    multi = _median_us(multi_calls, decide, block=10)
    ten_calls = ten_obstacle_calls(300, SEED + 2, cfg)
    ten = _median_us(ten_calls, decide, block=10)
    return core, full, hot / enc.n, multi, ten


def ten_obstacle_calls(n: int, seed: int, cfg: ProtectionConfig) -> list[tuple[object, ...]]:
    """decide() arguments with 10 obstacles each, 1-3 of them threats, and a floor (6-30 m)."""
    cases = ten_obstacle_encounters(
        n, seed, cfg, radius_offset_m=-1.5, filler_range_m=(6.0, 30.0), filler_radius_m=(0.2, 1.0)
    )
    return [(v_r, obs, 20.0, cfg) for v_r, obs in cases]


def _throughput() -> list[tuple[str, float, float]]:
    out = []
    cfg = ProtectionConfig(robot_radius_m=0.0, margin_m=0.0)
    per = BATCH_ROWS // len(SINGLE_FAMILIES)
    encs = [generate(f, per, SEED + 10 + i) for i, f in enumerate(SINGLE_FAMILIES)]
    p = np.concatenate([e.p_rel_m[:, 0] for e in encs])
    vr = np.concatenate([e.v_robot_m_s for e in encs])
    vo = np.concatenate([e.v_obstacle_m_s[:, 0] for e in encs])
    r = np.concatenate([e.safety_radius_m[:, 0] for e in encs])
    for mode in ("paper", "speed"):
        c = cfg.with_changes(mode=mode)
        solve_batch(p[:10_000], vr[:10_000], vo[:10_000], r[:10_000], c)  # warm up
        t0 = time.process_time()
        b = solve_batch(p, vr, vo, r, c)
        dt = time.process_time() - t0
        out.append((f"{mode}: all five single-obstacle families mixed", p.shape[0] / dt,
                    float(b.threat.mean())))  # fmt: skip
    # threats only, from the slower-obstacle families (the fast path)
    slow = np.concatenate(
        [np.full(per, i < 4) for i in range(len(SINGLE_FAMILIES))]
    )  # head-on, crossing, overtaking, above/below
    b = solve_batch(p, vr, vo, r, cfg)
    sel = slow & b.threat
    ps, vrs, vos, rs = p[sel], vr[sel], vo[sel], r[sel]
    t0 = time.process_time()
    solve_batch(ps, vrs, vos, rs, cfg)
    dt = time.process_time() - t0
    out.append(("paper: threats only, slower obstacles", int(sel.sum()) / dt, 1.0))
    fast_sel = ~slow & b.threat
    pf, vrf, vof, rf = p[fast_sel], vr[fast_sel], vo[fast_sel], r[fast_sel]
    t0 = time.process_time()
    solve_batch(pf, vrf, vof, rf, cfg)
    dt = time.process_time() - t0
    out.append(("paper: threats only, faster obstacles", int(fast_sel.sum()) / dt, 1.0))
    return out


SEQ_N = 40  # sequences of
SEQ_STEPS = 75  # scans, 1/75 s apart: one second of a closing ten-obstacle scene each


def _percentiles(us: list[float]) -> str:
    a = np.asarray(us)
    p50, p99 = np.percentile(a, [50, 99])
    return f"p50 {p50:6.0f}  p99 {p99:6.0f}  max {a.max():6.0f} us"


def _sequence() -> list[str]:
    """decide() per scan over 75 Hz sequences, CPU time per call, without and with hints."""
    cfg = ProtectionConfig()
    seqs = ten_obstacle_sequences(
        SEQ_N, SEQ_STEPS, SEED + 3, cfg, radius_offset_m=-1.5, filler_range_m=(6.0, 30.0),
        filler_radius_m=(0.2, 1.0),
    )  # fmt: skip
    cold: list[float] = []
    warm: list[float] = []
    searched_cold: list[float] = []
    searched_warm: list[float] = []
    warm_ok: list[float] = []
    warm_escape: list[float] = []
    deferred_path: list[float] = []  # the daemon's way: decide(defer_global=True) ...
    deferred_after: list[float] = []  # ... and the search it defers, run after acting
    kinds: dict[str, int] = {}
    gap_deg = 0.0
    clock = time.process_time
    for seq in seqs:
        hint: Hint | None = None
        daemon_hint: Hint | None = None
        for v_r, obs in seq:
            t0 = clock()
            g = decide(v_r, obs, 20.0, cfg)
            t1 = clock()
            d = decide(v_r, obs, 20.0, cfg, hint=hint)
            t2 = clock()
            hint = d.hint
            t3 = clock()
            dd = decide(v_r, obs, 20.0, cfg, hint=daemon_hint, defer_global=True)
            t4 = clock()
            daemon_hint = dd.hint
            if g.search:
                deferred_path.append((t4 - t3) * 1e6)
            if dd.global_due:
                t5 = clock()
                daemon_hint = decide(v_r, obs, 20.0, cfg).hint
                deferred_after.append((clock() - t5) * 1e6)
            cold.append((t1 - t0) * 1e6)
            warm.append((t2 - t1) * 1e6)
            kinds[d.search or "none"] = kinds.get(d.search or "none", 0) + 1
            if g.search:
                searched_cold.append((t1 - t0) * 1e6)
                searched_warm.append((t2 - t1) * 1e6)
            if d.search == "warm":
                (warm_ok if d.feasible else warm_escape).append((t2 - t1) * 1e6)
            if d.search == "warm" and d.feasible:
                gap_deg = max(gap_deg, abs(d.rotation_deg - g.rotation_deg))
    share = ", ".join(f"{k} {v}" for k, v in sorted(kinds.items()))
    return [
        f"sequence: {SEQ_N} x {SEQ_STEPS} scans at 75 Hz, 10 obstacles (1-3 threats) closing, "
        f"floor; CPU time per decide() call; with hints: {share}",
        f"  every scan, no hint (global)        {_percentiles(cold)}",
        f"  every scan, last scan's hint        {_percentiles(warm)}",
        f"  search scans ({len(searched_cold)}), no hint       {_percentiles(searched_cold)}",
        f"  search scans ({len(searched_warm)}), with hint     {_percentiles(searched_warm)}"
        "   target p99 <= ~500 us",
        f"  warm answers only ({len(warm_ok)})            {_percentiles(warm_ok or [0.0])}",
        f"  warm escapes only ({len(warm_escape)})            {_percentiles(warm_escape or [0.0])}",
        f"  warm vs global rotation: at most {gap_deg:.4f} deg apart",
        f"  search scans, the daemon's way      {_percentiles(deferred_path)}   (defer_global: "
        f"{len(deferred_after)} searches deferred until after acting, "
        f"{_percentiles(deferred_after or [0.0])})",
    ]


def main() -> None:
    for line in _sequence():
        print(line)
    core, full, hot, multi, ten = _single_solve_us()
    print("one solve (single obstacle, head-on family, 3000 calls, median CPU time per call):")
    print(f"  least-rotation core (fast path)  {core:7.1f} us   target <= 20 us")
    print(f"  decide() end to end              {full:7.1f} us   ({hot * 100:.0f}% threats)")
    print(f"  decide(), 3 obstacles + floor    {multi:7.1f} us   (general solver, no target)")
    print(f"  decide(), 10 obstacles (1-3 threats) + floor {ten:7.1f} us   target <= 500 us")
    print(
        f"batch throughput ({BATCH_ROWS:,} rows, process CPU time so a shared machine does not "
        "count, target >= 1,000,000/s):"
    )
    for name, rate, share in _throughput():
        print(f"  {name:<45} {rate:>12,.0f} /s  (threats {share * 100:.0f}%)")
    t0 = time.perf_counter()
    res = montecarlo.run(MC_PER_FAMILY, SEED + 100, ProtectionConfig(), several_n=MC_SEVERAL)
    total = sum(r.n for r in res)
    c = ProtectionConfig()
    print(
        f"Monte Carlo: {total:,} encounters (seed {SEED + 100}), accel <= {c.accel_max_m_s2:g} "
        f"m/s2, tau {c.time_constant_s:g} s, margin {c.margin_m:g} m, horizon {c.horizon_s:g} s, "
        f"{time.perf_counter() - t0:.1f} s"
    )
    print(montecarlo.format_table(res))
