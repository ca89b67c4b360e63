"""``decide``: the daemon's entry point, one call per scan with the tracked obstacles.

The common case (one obstacle in reach, the paper's mode, the least-rotation tangent) runs in
plain floats (:func:`companion.protection.cone.min_rotation_fast`); everything else goes to the
general solver (:mod:`companion.protection.general`). Both give the same answer where both apply
(tested), and the vectorised :mod:`companion.protection.batch` follows the fast path's arithmetic.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from companion.errors import LocalUsageError
from companion.protection import general, paper, warm
from companion.protection.cone import min_rotation_fast
from companion.protection.config import ProtectionConfig

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
Vec = tuple[float, float, float]
_TINY = 1e-12
# a warm start is refreshed by a global search at least this often (scans; 75 scans/s): a
# better basin than the hint's is missed for at most this long
GLOBAL_EVERY_SCANS = 32


@dataclass(frozen=True, slots=True)
class Hint:
    """What one scan's decision hands to the next :func:`decide` (``Decision.hint``).

    ``threat_key`` names the threats (track ids, else ``-1 - index``): when the next scan's
    threats differ, the hint is ignored. ``scans_since_global`` counts the warm answers since
    the last global search.
    """

    v_new_ned_m_s: Vec
    feasible: bool
    threat_key: tuple[int, ...]
    scans_since_global: int = 0


@dataclass(frozen=True, slots=True)
class ObstacleEstimate:
    """One tracked obstacle as perception sees it (NED, relative to the robot where named).

    ``radius_m`` is the obstacle's estimated radius; the solver adds the robot's radius and the
    margin from the config to get the safety radius.
    """

    p_rel_ned_m: FloatArray  # obstacle position minus robot position
    v_obstacle_ned_m_s: FloatArray  # obstacle velocity over ground
    radius_m: float = 0.0
    track_id: int | None = None


@dataclass(frozen=True, slots=True)
class Decision:
    """What to do now. Every number is finite.

    ``t_cpa_s``/``d_cpa_m`` describe the most critical obstacle (the earliest contact among the
    threats, else the one with the least clearance) under the current velocity, looking forward
    without a horizon; ``d_cpa_new_m`` is the smallest closest approach over all obstacles if
    ``v_new_ned_m_s`` is flown. ``t_contact_s`` is None when that obstacle never reaches the
    safety sphere. ``drivers`` are the indices (into the obstacles given) of the threats.
    """

    threat: bool
    feasible: bool
    v_new_ned_m_s: FloatArray
    accel_ned_m_s2: FloatArray
    rotation_deg: float
    speed_change_m_s: float
    t_cpa_s: float
    d_cpa_m: float
    d_cpa_new_m: float
    t_contact_s: float | None
    drivers: tuple[int, ...]
    reason: str
    mode: str
    safety_radius_m: float = 0.0
    track_ids: tuple[int | None, ...] = field(default=())
    # "warm": the answer refined around the hint; "global": the full search (or escape) ran;
    # "": neither was needed (no threat, or a threat's own tangent cleared everything)
    search: str = ""
    hint: Hint | None = None  # pass to the next scan's decide()
    # decide(defer_global=True) answered warm where a global search was due: run it (the same
    # inputs, no hint) before the next scan and pass its hint instead of this one
    global_due: bool = False


class _Threat(NamedTuple):
    t_cpa_s: float
    d_cpa_m: float
    threat: bool
    has_contact: bool
    t_contact_s: float


def _threat(p: Vec, w: Vec, r: float, horizon_s: float) -> _Threat:
    """Plain-float twin of :mod:`companion.protection.threat` (same formulas, tested equal)."""
    w2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    pw = p[0] * w[0] + p[1] * w[1] + p[2] * w[2]
    p2 = p[0] * p[0] + p[1] * p[1] + p[2] * p[2]
    moving = w2 > 1e-18
    t = max(-pw / w2, 0.0) if moving else 0.0
    d = math.sqrt(max(p2 + 2.0 * pw * t + w2 * t * t, 0.0))
    th = min(t, horizon_s)
    dh = math.sqrt(max(p2 + 2.0 * pw * th + w2 * th * th, 0.0))
    c = p2 - r * r
    has, tc = False, 0.0
    if c <= 0.0:
        has = True
    elif moving:
        disc = pw * pw - w2 * c
        if disc >= 0.0:
            root = (-pw - math.sqrt(disc)) / w2
            if root >= 0.0:
                has, tc = True, root
    return _Threat(t, d, dh < r, has, tc)


def _vec(x: Any, name: str, index: int | None = None) -> Vec:
    """Three finite floats from x; ``name`` (of obstacle ``index``) only for the error message."""
    try:
        # an ndarray's tolist() gives Python numbers in one call: unpacking it element by element
        # makes a numpy scalar each (decide() reads two vectors per obstacle every scan)
        a, b, c = x.tolist() if type(x) is np.ndarray and x.shape == (3,) else x
        v = (float(a), float(b), float(c))
    except (TypeError, ValueError):
        v = (math.nan, math.nan, math.nan)
    if math.isfinite(v[0]) and math.isfinite(v[1]) and math.isfinite(v[2]):
        return v
    arr = np.asarray(x, dtype=np.float64).reshape(-1)
    if arr.shape != (3,) or not np.isfinite(arr).all():
        where = name if index is None else f"obstacles[{index}].{name}"
        raise LocalUsageError(f"{where} must be 3 finite numbers, got {x!r}")
    return (float(arr[0]), float(arr[1]), float(arr[2]))


def _norm(v: Vec) -> float:
    return math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])


def _angle_deg(a: Vec, b: Vec) -> float:
    na, nb = _norm(a), _norm(b)
    if na <= _TINY or nb <= _TINY:
        return 0.0
    cross = (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])
    return math.degrees(math.atan2(_norm(cross), a[0] * b[0] + a[1] * b[1] + a[2] * b[2]))


def _command(v_new: Vec, v_r: Vec, cfg: ProtectionConfig) -> FloatArray:
    """Plain-float :func:`companion.protection.paper.command_accel_m_s2` of v_new - v_r."""
    tau = cfg.time_constant_s
    a = ((v_new[0] - v_r[0]) / tau, (v_new[1] - v_r[1]) / tau, (v_new[2] - v_r[2]) / tau)
    n = _norm(a)
    scale = cfg.accel_max_m_s2 / n if n > cfg.accel_max_m_s2 else 1.0
    return np.array((a[0] * scale, a[1] * scale, a[2] * scale))


def vertical_limits(altitude_m: float | None, config: ProtectionConfig) -> tuple[float, float]:
    """(vd_min, vd_max) in m/s (NED, down positive) so no escape crosses floor or ceiling.

    Flown for the horizon H, v_d <= (altitude - floor) / H keeps above the floor and
    v_d >= -(ceiling - altitude) / H below the ceiling. Below the floor this demands a climb.
    """
    if altitude_m is None:
        return -math.inf, math.inf
    vd_max = (altitude_m - config.floor_m) / config.horizon_s
    vd_min = -math.inf
    if config.ceiling_m is not None:
        vd_min = -(config.ceiling_m - altitude_m) / config.horizon_s
    return vd_min, vd_max


def decide(
    v_robot_ned_m_s: FloatArray | Sequence[float],
    obstacles: Sequence[ObstacleEstimate],
    altitude_m: float | None = None,
    config: ProtectionConfig | None = None,
    *,
    hint: Hint | None = None,
    defer_global: bool = False,
) -> Decision:
    """Assess every obstacle and, if one is a threat, the velocity to fly and its command.

    In the paper's mode the speed is kept and the velocity turned by the least angle that puts
    every relevant obstacle's relative velocity on or outside its safety cone (eqs. (1)-(12)); in
    ``speed`` mode the smallest velocity change within the speed limits. Without any safe
    velocity, ``feasible`` is False and the velocity is the best escape (largest smallest
    clearance). The acceleration command is eq. (13)'s velocity change over the time constant,
    bounded to ``accel_max_m_s2``.

    ``hint`` is the last scan's ``Decision.hint``. With it, when the general search would run,
    the answer is first refined locally around the hint (:func:`general.refine`) and, if that
    passes the same safety check against every obstacle in reach and the altitude limits, it is
    returned (``search == "warm"``); the global search runs without a hint, when the threats
    changed, when the refinement finds nothing, and every ``GLOBAL_EVERY_SCANS`` scans; with no
    safe velocity the escape starts from the hint's. Paper mode only (in speed mode the hint is
    ignored). Without a hint the result is the same as before warm starts existed.

    ``defer_global``: for a caller with idle time after acting (the daemon, once the setpoint
    has left). When the threats changed or the periodic search is due, a feasible hint is still
    used for a verified warm answer now, and ``Decision.global_due`` asks the caller to run the
    global search on the same inputs without a hint before the next scan and pass that
    decision's hint on instead. The search runs at once when no warm answer passes, when the
    hint is an escape, and when threats only went away.
    """
    cfg = config if config is not None else ProtectionConfig()
    v_r = _vec(v_robot_ned_m_s, "v_robot_ned_m_s")
    if altitude_m is not None and not math.isfinite(altitude_m):
        raise LocalUsageError(f"altitude_m must be finite or None, got {altitude_m!r}")
    ps, vos, rs, threats = _assess(v_r, obstacles, cfg)
    ids = tuple([ob.track_id for ob in obstacles])
    if not ps:
        return Decision(
            False,
            True,
            np.array(v_r),
            np.zeros(3),
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            None,
            (),
            "no obstacles",
            cfg.mode,
            0.0,
            ids,
        )
    hot = [i for i, t in enumerate(threats) if t.threat]
    if hot:
        if len(hot) > 1:
            hot.sort(key=lambda i: (threats[i].t_contact_s, threats[i].d_cpa_m))
        k = hot[0]
    else:
        k = min(range(len(ps)), key=lambda i: threats[i].d_cpa_m - rs[i])
    tk = threats[k]
    t_contact = tk.t_contact_s if tk.has_contact else None
    if not hot:
        d_new = min(t.d_cpa_m for t in threats)
        return Decision(
            False,
            True,
            np.array(v_r),
            np.zeros(3),
            0.0,
            0.0,
            tk.t_cpa_s,
            tk.d_cpa_m,
            d_new,
            t_contact,
            (),
            "clear: no obstacle inside its safety radius within the horizon",
            cfg.mode,
            rs[k],
            ids,
        )
    key: tuple[int, ...] | None = None
    due = False
    if hint is not None:
        key = _threat_key(ids, hot)
        if hint.threat_key != key or hint.scans_since_global + 1 >= GLOBAL_EVERY_SCANS:
            # new threats, or time for a global search: now, or after acting. Not deferred: a
            # last escape (the escape refines only around its start, so a stale one loses
            # clearance), or threats that only went away (the optimum may jump back towards
            # the robot's course, which a refinement near the hint cannot see)
            gone = set(key) < set(hint.threat_key)
            due = defer_global and hint.feasible and not gone
            if not due:
                hint = None
    v_new, feasible, reason, how = _solve(v_r, ps, vos, rs, hot, altitude_m, cfg, hint)
    accel = _command(v_new, v_r, cfg)
    d_new = math.inf
    vx, vy, vz = v_new
    for p, vo in zip(ps, vos, strict=True):
        # closest approach over all future time, as in _threat (inlined: every obstacle of
        # every commanded scan)
        wx, wy, wz = vo[0] - vx, vo[1] - vy, vo[2] - vz
        w2 = wx * wx + wy * wy + wz * wz
        pw = p[0] * wx + p[1] * wy + p[2] * wz
        p2 = p[0] * p[0] + p[1] * p[1] + p[2] * p[2]
        t = max(-pw / w2, 0.0) if w2 > 1e-18 else 0.0
        d = math.sqrt(max(p2 + 2.0 * pw * t + w2 * t * t, 0.0))
        if d < d_new:
            d_new = d
    return Decision(
        threat=True,
        feasible=feasible,
        v_new_ned_m_s=np.array(v_new),
        accel_ned_m_s2=accel,
        rotation_deg=_angle_deg(v_r, v_new),
        speed_change_m_s=_norm(v_new) - _norm(v_r),
        t_cpa_s=tk.t_cpa_s,
        d_cpa_m=tk.d_cpa_m,
        d_cpa_new_m=d_new,
        t_contact_s=t_contact,
        drivers=tuple(hot),
        reason=reason,
        mode=cfg.mode,
        safety_radius_m=rs[k],
        track_ids=ids,
        search=how,
        # a searched answer, or a tangent that cleared several obstacles, is worth refining
        # next scan (the search would come next); a lone obstacle's tangent needs no start,
        # and building a hint on each of those cost the single-obstacle path ~10 %
        hint=Hint(
            v_new,
            feasible,
            key if key is not None else _threat_key(ids, hot),
            hint.scans_since_global + 1 if hint is not None and how == "warm" else 0,
        )
        if how or len(ps) > 1
        else None,
        global_due=due and how == "warm",
    )


def _assess(
    v_r: Vec, obstacles: Sequence[ObstacleEstimate], cfg: ProtectionConfig
) -> tuple[list[Vec], list[Vec], list[float], list[_Threat]]:
    """Each obstacle's position, velocity, safety radius and threat assessment (validated)."""
    ps: list[Vec] = []
    vos: list[Vec] = []
    rs: list[float] = []
    threats: list[_Threat] = []
    for i, ob in enumerate(obstacles):
        p = _vec(ob.p_rel_ned_m, "p_rel_ned_m", i)
        vo = _vec(ob.v_obstacle_ned_m_s, "v_obstacle_ned_m_s", i)
        if not math.isfinite(ob.radius_m) or ob.radius_m < 0.0:
            raise LocalUsageError(f"obstacles[{i}].radius_m must be >= 0, got {ob.radius_m!r}")
        r = ob.radius_m + cfg.robot_radius_m + cfg.margin_m
        if r <= 0.0:
            raise LocalUsageError(f"obstacles[{i}]: the safety radius must be > 0")
        ps.append(p)
        vos.append(vo)
        rs.append(r)
        w = (vo[0] - v_r[0], vo[1] - v_r[1], vo[2] - v_r[2])
        pw = p[0] * w[0] + p[1] * w[1] + p[2] * w[2]
        if pw >= 0.0:
            # receding or passing now: closest approach is now (what _threat gives, cheaper;
            # most obstacles of a cluttered scene are such)
            p2 = p[0] * p[0] + p[1] * p[1] + p[2] * p[2]
            d = math.sqrt(p2)
            threats.append(_Threat(0.0, d, d < r, p2 - r * r <= 0.0, 0.0))
        else:
            threats.append(_threat(p, w, r, cfg.horizon_s))
    return ps, vos, rs, threats


def threatened(
    v_robot_ned_m_s: FloatArray | Sequence[float],
    obstacles: Sequence[ObstacleEstimate],
    config: ProtectionConfig | None = None,
) -> bool:
    """Whether flying ``v_robot_ned_m_s`` makes any obstacle a threat (:func:`decide`'s
    ``threat``, without solving for the answer): "is the mission's course clear?"."""
    cfg = config if config is not None else ProtectionConfig()
    v_r = _vec(v_robot_ned_m_s, "v_robot_ned_m_s")
    return any(t.threat for t in _assess(v_r, obstacles, cfg)[3])


def _threat_key(ids: tuple[int | None, ...] | list[int | None], hot: list[int]) -> tuple[int, ...]:
    """The threats' identity for a hint: track ids, or ``-1 - index`` without one."""
    return tuple(sorted([-1 - i if (tid := ids[i]) is None else tid for i in hot]))


def _solve(
    v_r: Vec,
    ps: list[Vec],
    vos: list[Vec],
    rs: list[float],
    hot: list[int],
    altitude_m: float | None,
    cfg: ProtectionConfig,
    hint: Hint | None = None,
) -> tuple[Vec, bool, str, str]:
    """(v_new, feasible, reason, search) as in :class:`Decision`."""
    speed = _norm(v_r)
    vd_min, vd_max = vertical_limits(altitude_m, cfg)
    k = hot[0]
    paper_mode = cfg.mode == "paper"
    if paper_mode and speed <= _TINY:
        return (
            v_r,
            False,
            "the robot is not moving and the paper's mode keeps the speed, so it cannot turn "
            "(use mode 'speed' for a hover-capable vehicle)",
            "",
        )
    if paper_mode and len(ps) == 1 and cfg.tangent == "min_rotation":
        # the common case first, before any bookkeeping (the daemon calls this every scan)
        got = min_rotation_fast(ps[0], v_r, vos[0], rs[0], speed)
        if got is not None and vd_min - 1e-9 <= got[0][2] <= vd_max + 1e-9:
            return got[0], True, "turned onto the tangent of obstacle 0's safety cone", ""
    pns = [math.sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2]) for p in ps]  # _norm, inlined
    vons = [math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]) for v in vos]
    inside = [i for i in range(len(ps)) if pns[i] <= rs[i]]
    vmax = speed if paper_mode else cfg.speed_max_m_s
    faster = [i for i in hot if vons[i] >= vmax]
    # obstacles that could matter within the horizon, whatever we do
    hot_set = set(hot)
    reach = [
        i
        for i in range(len(ps))
        if i in hot_set or pns[i] - rs[i] <= (vons[i] + vmax) * cfg.horizon_s
    ]
    if paper_mode and cfg.tangent == "plane":
        return (*_plane(v_r, ps[k], vos[k], rs[k], k, speed, inside), "")
    if paper_mode and not inside and len(ps) > 1 and cfg.tangent == "min_rotation":
        # a threat's own least rotation, if it keeps the altitude limits and clears every other
        # cone, is the answer: the whole safe set lies inside that threat's safe set
        # lazily, in order of urgency: the first candidate that clears every cone in reach wins
        # (its own cone it touches); most scenes stop at the first threat's candidate
        cones: dict[int, _Cone] = {}
        for kk in hot:
            got = min_rotation_fast(ps[kk], v_r, vos[kk], rs[kk], speed)
            if got is None or not vd_min - 1e-9 <= got[0][2] <= vd_max + 1e-9:
                continue
            v = got[0]
            fine = True
            for i in reach:
                if i == kk:
                    continue
                if pns[i] <= rs[i]:  # inside a safety sphere: no velocity clears it
                    fine = False
                    break
                p, vo = ps[i], vos[i]
                if (v[0] - vo[0]) * p[0] + (v[1] - vo[1]) * p[1] + (v[2] - vo[2]) * p[2] <= 0.0:
                    continue  # w = vo - v points away from the robot's side: outside any cone
                cone = cones.get(i)
                if cone is None:
                    cone = cones[i] = _cone(ps[i], rs[i])
                if not _clear(v, cone, vos[i]):
                    fine = False
                    break
            if fine:
                return v, True, f"turned onto the tangent of obstacle {kk}'s safety cone", ""
    names = ", ".join(str(i) for i in hot)
    turned = "turned" if cfg.mode == "paper" else "changed velocity"
    passed = f"{turned} to pass obstacle(s) {names} on or outside their safety cones"
    if hint is not None and hint.feasible and not inside and paper_mode:
        # paper mode only: in speed mode the search's threats-first shortcut is cheaper than a
        # refinement against every obstacle in reach on three speed spheres (measured)
        warm, applies = _warm_exact(v_r, ps, vos, rs, reach, vd_min, vd_max, hint.v_new_ned_m_s)
        if warm is None and not applies:
            # folding curves near the hint (a faster obstacle): the sampled refinement handles
            # them; where the exact candidates applied and none passed, it rarely finds one
            # (measured: 1 in 5) and costs as much as the search that follows
            warm = _refine(v_r, ps, vos, rs, reach, vd_min, vd_max, cfg, hint.v_new_ned_m_s)
        if warm is not None:
            return warm, True, passed, "warm"
    # the obstacles in reach as one problem: the lazy search's subsets and the escape share it
    pr = _subproblem(v_r, ps, vos, rs, reach, vd_min, vd_max, cfg)
    found = _search_lazily(pr, ps, vos, rs, hot, reach, inside)
    if found is not None:
        v = (float(found[0]), float(found[1]), float(found[2]))
        return v, True, passed, "global"
    start = (
        None if hint is None or hint.feasible or not paper_mode else np.array(hint.v_new_ned_m_s)
    )
    esc = general.escape(pr, start)
    v = (float(esc[0]), float(esc[1]), float(esc[2]))
    if inside:
        why = f"already inside the safety radius of obstacle(s) {', '.join(map(str, inside))}"
    elif faster:
        why = f"obstacle(s) {', '.join(map(str, faster))} faster than the allowed speed"
    else:
        why = "no velocity at the allowed speeds clears every safety sphere and altitude limit"
    how = "global" if start is None else "warm"
    return v, False, f"no safe velocity ({why}): best escape, largest smallest clearance", how


_Cone = tuple[bool, float, float, float, float]  # (outside, axis x, y, z, cos limit)


def _cone(p: Vec, r: float) -> _Cone:
    """An obstacle's cone for :func:`_clear`: the same test and angle tolerance as
    :func:`general.safe_mask`, in plain floats (a few candidates and obstacles: numpy's per-call
    cost would dominate)."""
    pn = _norm(p)
    if pn <= r:
        return (False, 0.0, 0.0, 0.0, 0.0)
    sa = min(max(r / pn, 0.0), 1.0) if pn > _TINY else 0.0
    cos_limit = math.cos(max(math.asin(sa) - general.ANGLE_TOL_RAD, 0.0))
    pd = pn if pn > _TINY else 1.0
    return (True, -p[0] / pd, -p[1] / pd, -p[2] / pd, cos_limit)


def _clear(v: Vec, cone: _Cone, vo: Vec) -> bool:
    """Whether flying v keeps the obstacle's relative velocity off its cone."""
    outside, ax, ay, az, cl = cone
    if not outside:
        return False
    wx, wy, wz = vo[0] - v[0], vo[1] - v[1], vo[2] - v[2]
    wn = math.sqrt(wx * wx + wy * wy + wz * wz)
    return wn <= _TINY or wx * ax + wy * ay + wz * az <= cl * wn


def _clears(vs: list[Vec], ps: list[Vec], vos: list[Vec], rs: list[float]) -> list[list[bool]]:
    """[candidate][obstacle]: :func:`_clear` for every pair."""
    cones = [_cone(p, r) for p, r in zip(ps, rs, strict=True)]
    return [[_clear(v, c, vo) for c, vo in zip(cones, vos, strict=True)] for v in vs]


def _search_lazily(
    pr: general.Problem,
    ps: list[Vec],
    vos: list[Vec],
    rs: list[float],
    hot: list[int],
    reach: list[int],
    inside: list[int],
) -> FloatArray | None:
    """:func:`general.search` over the obstacles in reach (``pr``: their problem, in the order
    of ``reach``), adding constraints as needed.

    Search against the threats only; if the answer also clears every other obstacle it is the
    answer of the whole problem (the whole safe set lies inside the threats' safe set and
    contains the point), else add the obstacles it violates and search again. Without any
    safe answer on the way, the whole problem is searched, so nothing is lost to the shortcut.
    """
    if inside:  # inside a safety sphere no velocity is safe (general.safe_mask)
        return None
    searcher = general.Searcher(pr)
    row = {i: k for k, i in enumerate(reach)}
    active = list(hot)
    while True:
        found = searcher.search([row[i] for i in active])
        rest = [i for i in reach if i not in active]
        if found is None or not rest:
            break
        v = (float(found[0]), float(found[1]), float(found[2]))
        fine = _clears([v], [ps[i] for i in rest], [vos[i] for i in rest], [rs[i] for i in rest])
        bad = [i for i, ok in zip(rest, fine[0], strict=True) if not ok]
        if not bad:
            return found
        active = sorted(set(active) | set(bad))
    if found is not None or len(active) == len(reach):
        return found
    return searcher.search()


def _warm_exact(
    v_r: Vec,
    ps: list[Vec],
    vos: list[Vec],
    rs: list[float],
    reach: list[int],
    vd_min: float,
    vd_max: float,
    v_hint: Vec,
) -> tuple[Vec | None, bool]:
    """(answer, applies): the best of :func:`warm.candidates` that passes the global answer's
    check (off every cone in reach, altitude limits, the robot's speed) and stays within
    ``general.WARM_NEAR`` of the hint, None when none does; ``applies`` is False when the
    candidates do not apply at all (see :func:`warm.candidates`)."""
    sub_p = [ps[i] for i in reach]
    sub_vo = [vos[i] for i in reach]
    sub_r = [rs[i] for i in reach]
    found = warm.candidates(v_r, sub_p, sub_vo, sub_r, vd_min, vd_max, v_hint)
    if found is None:
        return None, False
    if not found:
        return None, True
    speed = _norm(v_r)
    near = general.WARM_NEAR * max(_norm(v_hint), 1.0)
    cones = [_cone(p, r) for p, r in zip(sub_p, sub_r, strict=True)]
    for v in found:
        if not vd_min - 1e-9 <= v[2] <= vd_max + 1e-9 or abs(_norm(v) - speed) > 1e-9:
            continue
        gap = (v[0] - v_hint[0], v[1] - v_hint[1], v[2] - v_hint[2])
        if _norm(gap) > near:
            continue
        if all(_clear(v, c, vo) for c, vo in zip(cones, sub_vo, strict=True)):
            return v, True
    return None, True


def _refine(
    v_r: Vec,
    ps: list[Vec],
    vos: list[Vec],
    rs: list[float],
    reach: list[int],
    vd_min: float,
    vd_max: float,
    cfg: ProtectionConfig,
    v_hint: Vec,
) -> Vec | None:
    """:func:`general.refine` around the hint over the obstacles in reach, verified.

    The verification is the global answer's: off every cone in reach (:func:`_clears`), inside
    the altitude limits and the speed bounds (paper mode: the robot's speed).
    """
    pr = _subproblem(v_r, ps, vos, rs, reach, vd_min, vd_max, cfg)
    got = general.refine(pr, np.array(v_hint))
    if got is None:
        return None
    v = (float(got[0]), float(got[1]), float(got[2]))
    if not vd_min - 1e-9 <= v[2] <= vd_max + 1e-9:
        return None
    spd = _norm(v)
    if not pr.speed_min_m_s - 1e-9 <= spd <= pr.speed_max_m_s + 1e-9:
        return None
    rows = _clears([v], _rows(pr.p_rel_m), _rows(pr.v_obstacle_m_s), pr.radius_m.tolist())
    return v if all(rows[0]) else None


def _rows(a: FloatArray) -> list[Vec]:
    """Rows of an (m, 3) array as plain-float triples."""
    return [(r[0], r[1], r[2]) for r in a.tolist()]


def _subproblem(
    v_r: Vec,
    ps: list[Vec],
    vos: list[Vec],
    rs: list[float],
    idx: list[int],
    vd_min: float,
    vd_max: float,
    cfg: ProtectionConfig,
) -> general.Problem:
    """:func:`_problem` over the obstacles ``idx`` only."""
    return _problem(
        v_r, [ps[i] for i in idx], [vos[i] for i in idx], [rs[i] for i in idx], vd_min, vd_max, cfg
    )


def _problem(
    v_r: Vec,
    ps: list[Vec],
    vos: list[Vec],
    rs: list[float],
    vd_min: float,
    vd_max: float,
    cfg: ProtectionConfig,
) -> general.Problem:
    speed = _norm(v_r)
    if cfg.mode == "paper":
        speeds: tuple[float, ...] = (speed,)
        smin = smax = speed
        cost = "angle"
    else:
        smin, smax = cfg.speed_min_m_s, cfg.speed_max_m_s
        speeds = tuple(sorted({smin, min(max(speed, smin), smax), smax}))
        cost = "dv"
    return general.Problem(
        v_robot_m_s=np.array(v_r),
        p_rel_m=np.array(ps, dtype=np.float64).reshape(-1, 3),
        v_obstacle_m_s=np.array(vos, dtype=np.float64).reshape(-1, 3),
        radius_m=np.array(rs, dtype=np.float64),
        speeds_m_s=speeds,
        speed_min_m_s=smin,
        speed_max_m_s=smax,
        vd_min_m_s=vd_min,
        vd_max_m_s=vd_max,
        cost=cost,
    )


def _plane(
    v_r: Vec, p: Vec, vo: Vec, r: float, k: int, speed: float, inside: list[int]
) -> tuple[Vec, bool, str]:
    """The literal paper: the plane tangent (line OP), eq. (2), eq. (3); one obstacle only."""
    pa, voa = np.array(p), np.array(vo)
    if _norm(p) <= r:
        pn = _norm(p)
        away = (-p[0] / pn, -p[1] / pn, -p[2] / pn) if pn > _TINY else (1.0, 0.0, 0.0)
        v = (speed * away[0], speed * away[1], speed * away[2])
        return v, False, f"already inside the safety radius of obstacle {k}: moving away"
    u = paper.plane_tangent_direction(pa, voa - np.array(v_r), r)
    vd, ok = paper.v_delta_eq2(voa, u, speed)
    if not ok:
        return v_r, False, f"eq. (1) has no real non-negative root for obstacle {k}: no turn"
    vw = paper.v_want_eq3(voa, u, vd)
    return (float(vw[0]), float(vw[1]), float(vw[2])), True, f"plane tangent for obstacle {k}"
