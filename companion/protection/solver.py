"""``decide``: the daemon's entry point, one call per scan with the tracked obstacles.

The common case (one obstacle in reach, the paper's mode, the least-rotation tangent) is one
compiled call (:func:`companion.protection.cone.min_rotation_fast`); everything else goes to the
general solver (:mod:`companion.protection.general`). Both give the same answer where both apply
(tested), and the vectorised :mod:`companion.protection.batch` follows the fast path's arithmetic.

Per scan, every obstacle is validated and assessed once, in one kernel call
(:func:`companion.protection.assess.assess`: the threat test, who is in reach, who is inside a
safety sphere); the safety check of every answer (:func:`companion.protection.assess.first_clear`,
the exact cone test against every obstacle in reach) is one call per candidate list.

The daemon hands over a scan's tracks as perception's rows to :func:`decide_rows` (no object per
obstacle, not even an :class:`ObstacleArrays`), :func:`decide_assessed`'s answer in plain values
(no Decision and arrays built for the few fields it reads every scan); rows it cannot use go the
general way, as :class:`ObstacleArrays` or estimates.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from typing import NamedTuple, TypeVar

import numpy as np
from numpy.typing import NDArray

from companion.errors import LocalUsageError
from companion.protection import assess, general, horizontal, paper, warm
from companion.protection.assess import MAX_SPEED_M_S, vec3
from companion.protection.cone import min_rotation_fast
from companion.protection.config import ProtectionConfig
from companion.protection.obstacles import ObstacleArrays as ObstacleArrays
from companion.protection.obstacles import ObstacleEstimate as ObstacleEstimate

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
Vec = tuple[float, float, float]
_TINY = 1e-12
_ZERO = (0.0, 0.0, 0.0)
K = TypeVar("K")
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


class DecisionFields(NamedTuple):
    """:class:`Decision`'s fields in field order, velocities as three floats: what
    :func:`decide_fields` answers, for a caller that reads some fields every scan (the
    daemon's solver stage) and needs no Decision object and arrays built for that."""

    threat: bool
    feasible: bool
    v_new_ned_m_s: Vec
    accel_ned_m_s2: Vec
    rotation_deg: float
    speed_change_m_s: float
    t_cpa_s: float
    d_cpa_m: float
    d_cpa_new_m: float
    t_contact_s: float | None
    drivers: tuple[int, ...]
    reason: str
    mode: str
    safety_radius_m: float
    track_ids: tuple[int | None, ...]
    search: str
    hint: Hint | None
    global_due: bool


# Hint(...) and DecisionFields(...) by position, without their Python-level constructors (a
# frozen dataclass's __init__ and a NamedTuple's __new__ cost about twice as much): decide makes
# one of each per threat scan. The hint's slot setters only in its field order (else the module
# does not load: values would land in the wrong fields).
_HINT_FIELDS = ("v_new_ned_m_s", "feasible", "threat_key", "scans_since_global")
if hasattr(Hint, "__post_init__") or hasattr(general.Problem, "__post_init__"):
    raise ImportError("solver builds Hint and Problem without a __post_init__ (by slot setters)")
if tuple(f.name for f in fields(Hint)) != _HINT_FIELDS:
    raise ImportError(f"solver._hint expects Hint's fields {_HINT_FIELDS}")
_SET_HINT = tuple(Hint.__dict__[name].__set__ for name in _HINT_FIELDS)
_new_fields = tuple.__new__


# general.Problem(...) by position through its slots' setters (the escape's and the searches'
# problem, a threat scan's; ImportError if its fields are not these, in this order)
_PROBLEM_FIELDS = (
    "v_robot_m_s", "p_rel_m", "v_obstacle_m_s", "radius_m", "speeds_m_s", "speed_min_m_s",
    "speed_max_m_s", "vd_min_m_s", "vd_max_m_s", "cost",
)  # fmt: skip
if tuple(f.name for f in fields(general.Problem)) != _PROBLEM_FIELDS:
    raise ImportError(f"solver._new_problem expects Problem's fields {_PROBLEM_FIELDS}")
_SET_PROBLEM = tuple(general.Problem.__dict__[name].__set__ for name in _PROBLEM_FIELDS)


def _new_problem(
    v_robot_m_s: FloatArray, p_rel_m: FloatArray, v_obstacle_m_s: FloatArray,
    radius_m: FloatArray, speeds_m_s: tuple[float, ...], speed_min_m_s: float,
    speed_max_m_s: float, vd_min_m_s: float, vd_max_m_s: float, cost: str,
) -> general.Problem:  # fmt: skip
    """``general.Problem(...)`` of these fields, by position: the same instance."""
    s0, s1, s2, s3, s4, s5, s6, s7, s8, s9 = _SET_PROBLEM
    pr: general.Problem = object.__new__(general.Problem)
    s0(pr, v_robot_m_s)
    s1(pr, p_rel_m)
    s2(pr, v_obstacle_m_s)
    s3(pr, radius_m)
    s4(pr, speeds_m_s)
    s5(pr, speed_min_m_s)
    s6(pr, speed_max_m_s)
    s7(pr, vd_min_m_s)
    s8(pr, vd_max_m_s)
    s9(pr, cost)
    return pr


def _hint(v_new: Vec, feasible: bool, threat_key: tuple[int, ...], since: int) -> Hint:
    """``Hint(v_new, feasible, threat_key, since)``, the same instance."""
    s0, s1, s2, s3 = _SET_HINT
    h: Hint = object.__new__(Hint)
    s0(h, v_new)
    s1(h, feasible)
    s2(h, threat_key)
    s3(h, since)
    return h


def _norm(v: Vec) -> float:
    return math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])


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
    f = decide_fields(
        v_robot_ned_m_s, obstacles, altitude_m, config, hint=hint, defer_global=defer_global
    )
    return Decision(
        f.threat, f.feasible, np.array(f.v_new_ned_m_s), np.array(f.accel_ned_m_s2), *f[4:]
    )


def decide_fields(
    v_robot_ned_m_s: FloatArray | Sequence[float],
    obstacles: Sequence[ObstacleEstimate],
    altitude_m: float | None = None,
    config: ProtectionConfig | None = None,
    *,
    hint: Hint | None = None,
    defer_global: bool = False,
) -> DecisionFields:
    """:func:`decide`'s answer as plain values (:class:`DecisionFields`), the same inputs and
    checks: for the daemon, which reads some of them every scan."""
    return decide_assessed(
        v_robot_ned_m_s, obstacles, altitude_m, config, hint=hint, defer_global=defer_global
    )[0]


def decide_assessed(
    v_robot_ned_m_s: FloatArray | Sequence[float],
    obstacles: Sequence[ObstacleEstimate],
    altitude_m: float | None = None,
    config: ProtectionConfig | None = None,
    *,
    hint: Hint | None = None,
    defer_global: bool = False,
) -> tuple[DecisionFields, assess.Assessment]:
    """:func:`decide_fields` and the obstacles' assessment it made (validated rows and safety
    radii): :func:`threatened_assessed` asks the "what if" question of the same obstacles and
    configuration with it, without validating and assessing them again."""
    cfg = config if config is not None else ProtectionConfig()
    v_r = vec3(v_robot_ned_m_s, "v_robot_ned_m_s", limit=MAX_SPEED_M_S)
    if altitude_m is not None and not math.isfinite(altitude_m):
        raise LocalUsageError(f"altitude_m must be finite or None, got {altitude_m!r}")
    # every obstacle validated and assessed at once (one kernel call)
    found = assess.assess(obstacles, v_r, cfg)
    if isinstance(obstacles, ObstacleArrays):
        ids = obstacles.track_ids
    else:
        ids = tuple([ob.track_id for ob in obstacles])
    return _decided(v_r, found, ids, altitude_m, cfg, hint, defer_global), found


def decide_rows(
    v_robot_ned_m_s: FloatArray | Sequence[float],
    p_rel_ned_m: FloatArray,
    v_obstacle_ned_m_s: FloatArray,
    radius_m: FloatArray | Sequence[float],
    track_ids: Sequence[int | None],
    altitude_m: float | None,
    config: ProtectionConfig,
    hint: Hint | None,
    defer_global: bool,
) -> tuple[DecisionFields, assess.Assessment] | None:
    """:func:`decide_assessed` of ``ObstacleArrays.from_rows(p_rel_ned_m, v_obstacle_ned_m_s,
    radius_m, track_ids)`` (the daemon's case, once a scan), the obstacles not built: the
    same answer when the rows are float64 arrays of m valid obstacles and ``track_ids`` has m
    ids; None otherwise (nothing decided: call :func:`decide_assessed` on the obstacles, which
    says what is wrong). The robot's velocity and the altitude are checked first, as there."""
    v_r = vec3(v_robot_ned_m_s, "v_robot_ned_m_s", limit=MAX_SPEED_M_S)
    if altitude_m is not None and not math.isfinite(altitude_m):
        raise LocalUsageError(f"altitude_m must be finite or None, got {altitude_m!r}")
    found = assess.assess_rows(p_rel_ned_m, v_obstacle_ned_m_s, radius_m, v_r, config)
    ids = tuple(track_ids)
    if found is None or len(ids) != found.pv.shape[0]:
        return None
    return _decided(v_r, found, ids, altitude_m, config, hint, defer_global), found


def _decided(
    v_r: Vec,
    found: assess.Assessment,
    ids: tuple[int | None, ...],
    altitude_m: float | None,
    cfg: ProtectionConfig,
    hint: Hint | None,
    defer_global: bool,
) -> DecisionFields:
    """:func:`decide_assessed`'s answer for the validated velocity ``v_r`` and the obstacles'
    assessment ``found`` (their track ids ``ids``)."""
    if not ids:
        return _new_fields(DecisionFields, (
            False, True, v_r, _ZERO, 0.0, 0.0, 0.0, 0.0, 0.0, None, (), "no obstacles", cfg.mode,
            0.0, ids, "", None, False,
        ))  # fmt: skip
    hot = found.hot  # (most urgent first)
    tk = found.table[hot[0] if hot else found.least_clearance].tolist()
    t_contact = tk[assess.T_CONTACT] if tk[assess.HAS_CONTACT] else None
    if not hot:
        return _new_fields(DecisionFields, (
            False, True, v_r, _ZERO, 0.0, 0.0, tk[assess.T_CPA], tk[assess.D_CPA], found.d_min_m,
            t_contact, (), "clear: no obstacle inside its safety radius within the horizon",
            cfg.mode, tk[assess.SAFETY_RADIUS], ids, "", None, False,
        ))  # fmt: skip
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
    speed = _norm(v_r)  # (once: every step below reads it)
    v_new, feasible, reason, how = _solve(v_r, speed, found, hot, altitude_m, cfg, hint)
    # the command, |v_new|, the rotation's cross and dot products and the closest approach
    # flying v_new, in one kernel call (the plain-float arithmetic of _command, _norm and
    # _angle_deg, bit for bit)
    ax, ay, az, n_new, cross_n, dot, d_new = assess._answer_kernel(
        found.pv, v_new[0], v_new[1], v_new[2], v_r[0], v_r[1], v_r[2], cfg.time_constant_s,
        cfg.accel_max_m_s2,
    )  # fmt: skip
    # a searched answer, or a tangent that cleared several obstacles, is worth refining next
    # scan (the search would come next); a lone obstacle's tangent needs no start, and
    # building a hint on each of those cost the single-obstacle path ~10 %
    next_hint = None
    if how or len(ids) > 1:
        since = hint.scans_since_global + 1 if hint is not None and how == "warm" else 0
        next_hint = _hint(v_new, feasible, key if key is not None else _threat_key(ids, hot), since)
    # positional, in field order (a NamedTuple's keywords cost more than the rest of this)
    answer = _new_fields(DecisionFields, (
        True,  # threat
        feasible,
        v_new,
        (ax, ay, az),  # accel_ned_m_s2 (_command's)
        # rotation_deg (_angle_deg's)
        0.0 if speed <= _TINY or n_new <= _TINY else math.degrees(math.atan2(cross_n, dot)),
        n_new - speed,  # speed_change_m_s
        tk[assess.T_CPA],
        tk[assess.D_CPA],
        d_new,  # d_cpa_new_m
        t_contact,
        tuple(hot),  # drivers
        reason,
        cfg.mode,
        tk[assess.SAFETY_RADIUS],
        ids,  # track_ids
        how,  # search
        next_hint,
        due and how == "warm",  # global_due
    ))  # fmt: skip
    return answer


def threatened(
    v_robot_ned_m_s: FloatArray | Sequence[float],
    obstacles: Sequence[ObstacleEstimate],
    config: ProtectionConfig | None = None,
) -> bool:
    """Whether flying ``v_robot_ned_m_s`` makes any obstacle a threat (:func:`decide`'s
    ``threat``, without solving for the answer): "is the mission's course clear?"."""
    cfg = config if config is not None else ProtectionConfig()
    v_r = vec3(v_robot_ned_m_s, "v_robot_ned_m_s", limit=MAX_SPEED_M_S)
    return bool(assess.assess(obstacles, v_r, cfg).hot)


def threatened_assessed(
    v_robot_ned_m_s: FloatArray | Sequence[float],
    found: assess.Assessment,
    config: ProtectionConfig,
) -> bool:
    """:func:`threatened` of the obstacles that ``found`` (:func:`decide_assessed`'s
    assessment, made with ``config``) assessed: the same answer, the velocity validated the
    same way, the obstacles not validated and assessed again (they were, with ``config``)."""
    v_r = vec3(v_robot_ned_m_s, "v_robot_ned_m_s", limit=MAX_SPEED_M_S)
    return assess.threatened_by(found, v_r, config.horizon_s)


def _threat_key(ids: tuple[int | None, ...] | list[int | None], hot: list[int]) -> tuple[int, ...]:
    """The threats' identity for a hint: track ids, or ``-1 - index`` without one."""
    if len(hot) == 1:  # (most threat scans: one threat, nothing to sort)
        i = hot[0]
        tid = ids[i]
        return (-1 - i if tid is None else tid,)
    return tuple(sorted([-1 - i if (tid := ids[i]) is None else tid for i in hot]))


def _obstacle(found: assess.Assessment, i: int) -> tuple[Vec, Vec, float]:
    """Obstacle i's (p_rel, v_obstacle, safety radius) in plain floats."""
    (px, py, pz), (vx, vy, vz) = found.pv[i].tolist()
    return (px, py, pz), (vx, vy, vz), float(found.table[i, assess.SAFETY_RADIUS])


def _solve(
    v_r: Vec,
    speed: float,
    found: assess.Assessment,
    hot: list[int],
    altitude_m: float | None,
    cfg: ProtectionConfig,
    hint: Hint | None = None,
) -> tuple[Vec, bool, str, str]:
    """(v_new, feasible, reason, search) as in :class:`Decision`; ``hot``: the threats, most
    urgent first; ``speed``: |v_r| (:func:`_norm`)."""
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
    if cfg.escapes == "horizontal":
        return _solve_horizontal(v_r, speed, found, hot, vd_min, vd_max, cfg)
    m = found.pv.shape[0]
    if paper_mode and m == 1 and cfg.tangent == "min_rotation":
        # the common case first, before any bookkeeping (the daemon calls this every scan)
        p, vo, r = _obstacle(found, 0)
        got = min_rotation_fast(p, v_r, vo, r, speed)
        if got is not None and vd_min - 1e-9 <= got[0][2] <= vd_max + 1e-9:
            return got[0], True, "turned onto the tangent of obstacle 0's safety cone", ""
    inside, reach = found.inside, found.reach
    if paper_mode and cfg.tangent == "plane":
        return (*_plane(v_r, *_obstacle(found, k), k, speed, inside), "")
    # the warm start's hint (paper mode only: in speed mode the search's threats-first
    # shortcut is cheaper than a refinement against every obstacle in reach on three speed
    # spheres, measured)
    v_hint = (
        hint.v_new_ned_m_s
        if hint is not None and hint.feasible and not inside and paper_mode
        else None
    )
    kind = warm.NOT_TRIED  # (no tangent tried yet)
    if paper_mode and not inside and m > 1 and cfg.tangent == "min_rotation":
        # a threat's own least rotation, if it keeps the altitude limits and clears every other
        # cone, is the answer: the whole safe set lies inside that threat's safe set
        # lazily, in order of urgency: the first candidate that clears every cone in reach wins
        # (its own cone it touches); most scenes stop at the first threat's candidate. Then,
        # with a hint, the exact warm answer: both in one kernel call
        near = 0.0 if v_hint is None else general.WARM_NEAR * max(_norm(v_hint), 1.0)
        rows = found.hot_rows if hot is found.hot else np.array(hot, dtype=np.int64)
        kind, n, v = warm.tangent_or_warm(
            v_r, speed, found.pv, found.table, rows, found.reach_rows, vd_min, vd_max, v_hint,
            near,
        )  # fmt: skip
        if kind == warm.TANGENT:
            return v, True, f"turned onto the tangent of obstacle {hot[n]}'s safety cone", ""
    if v_hint is not None:
        if kind == warm.NOT_TRIED:  # (not tried with the tangents)
            answer, applies = _warm_exact(v_r, speed, found, vd_min, vd_max, v_hint)
        else:
            answer, applies = (v if kind == warm.WARM else None), kind != warm.WARM_NOT_APPLICABLE
        if answer is None and not applies:
            # folding curves near the hint (a faster obstacle): the sampled refinement handles
            # them; where the exact candidates applied and none passed, it rarely finds one
            # (measured: 1 in 5) and costs as much as the search that follows
            answer = _refine(v_r, speed, found, vd_min, vd_max, cfg, v_hint)
        if answer is not None:
            return answer, True, _passed(hot, cfg), "warm"
    start = (
        None if hint is None or hint.feasible or not paper_mode else np.array(hint.v_new_ned_m_s)
    )
    how = "global" if start is None else "warm"
    if inside:
        # inside a safety sphere no velocity is safe (general.safe_mask; the search is not
        # run, as _search_lazily runs none): the escape at once, on the assessment's rows as
        # they are when every obstacle is in reach (the escape's kernels read any strides),
        # no Problem built
        pv, table = found.pv, found.table
        if len(reach) == pv.shape[0]:  # (reach in obstacle order: every one of them)
            ps, vos, rs = pv[:, 0], pv[:, 1], table[:, assess.SAFETY_RADIUS]
        else:
            rows = found.reach_rows
            ps, vos, rs = pv[rows, 0], pv[rows, 1], table[rows, assess.SAFETY_RADIUS]
        speeds, cost = _speeds(speed, cfg)
        esc = general.escape_rows(
            ps, vos, rs, np.array(v_r), speeds, cost, vd_min, vd_max, start
        )  # fmt: skip
        v = (float(esc[0]), float(esc[1]), float(esc[2]))
        return v, False, _escape_reason(tuple(inside), True), how
    # the obstacles in reach as one problem: the lazy search's subsets and the escape share it
    pr = _problem(v_r, speed, found, reach, vd_min, vd_max, cfg)
    best = _search_lazily(pr, found, hot)
    if best is not None:
        v = (float(best[0]), float(best[1]), float(best[2]))
        return v, True, _passed(hot, cfg), "global"
    esc = general.escape(pr, start)
    v = (float(esc[0]), float(esc[1]), float(esc[2]))
    vmax = speed if paper_mode else cfg.speed_max_m_s
    faster = tuple([i for i in hot if found.table[i, assess.V_NORM] >= vmax])
    return v, False, _escape_reason(faster, False), how


def _solve_horizontal(
    v_r: Vec,
    speed: float,
    found: assess.Assessment,
    hot: list[int],
    vd_min: float,
    vd_max: float,
    cfg: ProtectionConfig,
) -> tuple[Vec, bool, str, str]:
    """:func:`_solve` with ``escapes = "horizontal"``: every answer (the safe one and the
    escape) keeps the robot's vertical velocity, or the nearest one the floor and ceiling
    allow (:func:`horizontal.kept_vertical_speed`). The fast path, the warm start and the
    general search are 3D and not used (:mod:`companion.protection.horizontal`)."""
    vd = horizontal.kept_vertical_speed(v_r[2], vd_min, vd_max)
    note = ""
    if vd != v_r[2]:
        limit = "floor" if vd < v_r[2] else "ceiling"
        note = f", but the {limit} limit wins: {v_r[2]:.3f} -> {vd:.3f} m/s down"
    paper_mode = cfg.mode == "paper"
    pv, table = found.pv, found.table
    if paper_mode and len(found.reach) == pv.shape[0]:
        # every obstacle in reach (the daemon's wall of obstacles, every threat scan of it):
        # the assessment's rows as they are, views, not the three copies _problem makes (reach
        # is in obstacle order: all of them). The paper mode's consumers only read them, and
        # any strides: the least rotation reads the vertical speed and heading alone (the
        # rows, a hover's, through numpy, which makes its products contiguous), the escape's
        # kernel is compiled for any layout (the same machine code, the same answer)
        pr = _new_problem(
            np.array(v_r), pv[:, 0], pv[:, 1], table[:, assess.SAFETY_RADIUS], (speed,), speed,
            speed, vd, vd, "angle",
        )  # fmt: skip
    else:
        pr = _problem(v_r, speed, found, found.reach, vd, vd, cfg)
    if not found.inside:
        if paper_mode:
            # one compiled call, its safety test the compiled cone test over the obstacles in
            # reach (the one every answer passes, general.safe_mask's)
            got = horizontal.least_rotation_rows(pv, table, found.reach_rows, pr)
        else:
            got = horizontal.least_change(pr)
        if got is not None:
            v = (float(got[0]), float(got[1]), float(got[2]))
            return v, True, _turned_horizontally(hot, paper_mode, note), "global"
    esc = horizontal.escape(pr)
    v = (float(esc[0]), float(esc[1]), float(esc[2]))
    return v, False, _escaped_horizontally(found.inside, note), "global"


# _solve_horizontal's reasons made so far, by what they say (the threats, the mode and the
# limit's note; those inside and the note): most threat scans of a wall repeat the last one's
_TURNED: dict[tuple[tuple[int, ...], bool, str], str] = {}
_ESCAPED_HORIZONTALLY: dict[tuple[tuple[int, ...], str], str] = {}


def _turned_horizontally(hot: list[int], paper_mode: bool, note: str) -> str:
    """The reason of a safe horizontal answer (``note``: the floor or ceiling's, or "")."""
    key = (tuple(hot), paper_mode, note)
    reason = _TURNED.get(key)
    if reason is None:
        names = ", ".join(map(str, hot))
        turned = "turned about the vertical" if paper_mode else "changed velocity"
        reason = (
            f"{turned} to pass obstacle(s) {names} on or outside their safety cones, "
            f"vertical speed kept{note}"
        )
        _remember(_TURNED, key, reason)
    return reason


def _escaped_horizontally(inside: list[int], note: str) -> str:
    """The reason of a horizontal escape: inside the safety radius of ``inside`` (if any)."""
    key = (tuple(inside), note)
    reason = _ESCAPED_HORIZONTALLY.get(key)
    if reason is None:
        if inside:
            why = f"already inside the safety radius of obstacle(s) {', '.join(map(str, inside))}"
        else:
            why = (
                "no velocity at the allowed speeds and this vertical speed clears every safety "
                "sphere"
            )
        reason = f"no safe velocity ({why}): best horizontal escape{note}"
        _remember(_ESCAPED_HORIZONTALLY, key, reason)
    return reason


def _remember(memo: dict[K, str], key: K, reason: str) -> None:
    """``memo[key] = reason``, the memo forgotten, all at once, beyond _PASSED_MAX entries (a
    bounded memo, not a record)."""
    if len(memo) >= _PASSED_MAX:
        memo.clear()
    memo[key] = reason


# _escape_reason's reasons made so far, by (obstacles, inside): an escape lasts many scans
_ESCAPED: dict[tuple[tuple[int, ...], bool], str] = {}


def _escape_reason(obstacles: tuple[int, ...], inside: bool) -> str:
    """The reason of an escape: the robot is inside the safety radius of ``obstacles``
    (``inside``), else ``obstacles`` (the threats faster than the allowed speed, maybe none)."""
    key = (obstacles, inside)
    reason = _ESCAPED.get(key)
    if reason is None:
        names = ", ".join(map(str, obstacles))
        if inside:
            why = f"already inside the safety radius of obstacle(s) {names}"
        elif obstacles:
            why = f"obstacle(s) {names} faster than the allowed speed"
        else:
            why = "no velocity at the allowed speeds clears every safety sphere and altitude limit"
        reason = f"no safe velocity ({why}): best escape, largest smallest clearance"
        if len(_ESCAPED) >= _PASSED_MAX:
            _ESCAPED.clear()
        _ESCAPED[key] = reason
    return reason


# _passed's reasons made so far, by (threats, mode): most threat scans repeat the last one's
_PASSED: dict[tuple[tuple[int, ...], str], str] = {}
_PASSED_MAX = 256  # (forgotten, all at once, beyond this many: a bounded memo, not a record)


def _passed(hot: list[int], cfg: ProtectionConfig) -> str:
    """The reason of a searched (or refined) safe answer."""
    key = (tuple(hot), cfg.mode)
    reason = _PASSED.get(key)
    if reason is None:
        turned = "turned" if cfg.mode == "paper" else "changed velocity"
        names = ", ".join(map(str, hot))
        reason = f"{turned} to pass obstacle(s) {names} on or outside their safety cones"
        if len(_PASSED) >= _PASSED_MAX:
            _PASSED.clear()
        _PASSED[key] = reason
    return reason


def _search_lazily(
    pr: general.Problem, found: assess.Assessment, hot: list[int]
) -> FloatArray | None:
    """:func:`general.search` over the obstacles in reach (``pr``: their problem, in the order
    of ``found.reach``), adding constraints as needed.

    Search against the threats only; if the answer also clears every other obstacle it is the
    answer of the whole problem (the whole safe set lies inside the threats' safe set and
    contains the point), else add the obstacles it violates and search again. Without any
    safe answer on the way, the whole problem is searched, so nothing is lost to the shortcut.
    In paper mode with the robot moving (the daemon's case) the loop is one kernel call
    (:func:`assess._lazy_search_kernel`: ~100 us of Python per search around the searches'
    kernels were most of its time); else :func:`_search_lazily_general`.
    """
    if found.inside:  # inside a safety sphere no velocity is safe (general.safe_mask)
        return None
    searcher = general.Searcher(pr)
    if pr.cost == "angle" and searcher.moving:
        # paper mode, moving (the daemon's case): the loop below in one kernel call, the
        # subsets' frames, curves, points and searches and the blocking test in machine code
        best = np.empty(3)
        got = assess._lazy_search_kernel(
            pr.p_rel_m, pr.v_obstacle_m_s, pr.radius_m, pr.v_robot_m_s, searcher.inside,
            searcher.frames, searcher.framed, searcher.obs, searcher.lim,
            np.array(pr.speeds_m_s, dtype=np.float64), pr.vd_min_m_s, pr.vd_max_m_s,
            general._PARAMS0, general._ZOOM_OFFSETS, general.ZOOM_LEVELS, found.pv,
            found.table, found.hot_rows if hot is found.hot else np.array(hot, dtype=np.int64),
            found.reach_rows, best,
        )  # fmt: skip
        if got < 0:
            raise ValueError(
                f"lazy search: the problem's arrays do not fit the assessment's: "
                f"{pr.p_rel_m.shape} positions for {len(found.reach)} obstacles in reach"
            )
        return best if got else None
    return _search_lazily_general(searcher, found, hot)


def _search_lazily_general(
    searcher: general.Searcher, found: assess.Assessment, hot: list[int]
) -> FloatArray | None:
    """:func:`_search_lazily`'s loop in Python, for any problem (speed mode, a hovering
    robot): :func:`assess._lazy_search_kernel` is this loop for a moving robot in paper
    mode."""
    reach = found.reach
    row = {i: k for k, i in enumerate(reach)}
    active = list(hot)
    while True:
        best = searcher.search([row[i] for i in active])
        rest = [i for i in reach if i not in active]
        if best is None or not rest:
            break
        v = (float(best[0]), float(best[1]), float(best[2]))
        bad = assess.blocking(found, rest, v)
        if not bad:
            return best
        active = sorted(set(active) | set(bad))
    if best is not None or len(active) == len(reach):
        return best
    return searcher.search()


def _warm_exact(
    v_r: Vec,
    speed: float,
    found: assess.Assessment,
    vd_min: float,
    vd_max: float,
    v_hint: Vec,
) -> tuple[Vec | None, bool]:
    """(answer, applies): the best of :func:`warm.candidates` that passes the global answer's
    check (off every cone in reach, altitude limits, the robot's speed) and stays within
    ``general.WARM_NEAR`` of the hint, None when none does; ``applies`` is False when the
    candidates do not apply at all (see :func:`warm.candidates`)."""
    near = general.WARM_NEAR * max(_norm(v_hint), 1.0)
    # the assessment's arrays as they are: the obstacles in reach by index, not copied out;
    # the candidates made, checked and the best that fits and clears picked in one kernel call
    return warm.warm_answer(
        v_r, speed, found.pv, found.table, found.reach_rows, vd_min, vd_max, v_hint, near
    )


def _refine(
    v_r: Vec,
    speed: float,
    found: assess.Assessment,
    vd_min: float,
    vd_max: float,
    cfg: ProtectionConfig,
    v_hint: Vec,
) -> Vec | None:
    """:func:`general.refine` around the hint over the obstacles in reach, verified.

    The verification is the global answer's: off every cone in reach
    (:func:`assess.first_clear`), inside the altitude limits and the speed bounds (paper mode:
    the robot's speed).
    """
    pr = _problem(v_r, speed, found, found.reach, vd_min, vd_max, cfg)
    got = general.refine(pr, np.array(v_hint))
    if got is None:
        return None
    v = (float(got[0]), float(got[1]), float(got[2]))
    if not vd_min - 1e-9 <= v[2] <= vd_max + 1e-9:
        return None
    spd = _norm(v)
    if not pr.speed_min_m_s - 1e-9 <= spd <= pr.speed_max_m_s + 1e-9:
        return None
    return v if assess.first_clear(found, found.reach, [v]) == 0 else None


def _problem(
    v_r: Vec,
    speed: float,
    found: assess.Assessment,
    idx: list[int],
    vd_min: float,
    vd_max: float,
    cfg: ProtectionConfig,
) -> general.Problem:
    """The general solver's problem over the obstacles ``idx`` (in that order); ``speed``:
    |v_r| (:func:`_norm`)."""
    speeds, cost = _speeds(speed, cfg)
    if cfg.mode == "paper":
        smin = smax = speed
    else:
        smin, smax = cfg.speed_min_m_s, cfg.speed_max_m_s
    pv, table = found.pv, found.table
    rows = found.reach_rows if idx is found.reach else idx
    p, vo, r = pv[rows, 0], pv[rows, 1], table[rows, assess.SAFETY_RADIUS]
    return _new_problem(np.array(v_r), p, vo, r, speeds, smin, smax, vd_min, vd_max, cost)


def _speeds(speed: float, cfg: ProtectionConfig) -> tuple[tuple[float, ...], str]:
    """(the speeds searched, the cost): the robot's speed and the angle in the paper's mode,
    the speed limits and the robot's speed within them and the velocity change else."""
    if cfg.mode == "paper":
        return (speed,), "angle"
    smin, smax = cfg.speed_min_m_s, cfg.speed_max_m_s
    return tuple(sorted({smin, min(max(speed, smin), smax), smax})), "dv"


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


def _warm_up() -> None:
    """Run decide()'s own kernels once, at import (as general._warm_up runs the general
    solver's): numba's first call of a kernel links its cached machine code (0.2-16 ms), paid
    here, before the daemon says READY, rather than on the first threat's scan."""
    cfg = ProtectionConfig()
    v = (5.0, 0.0, 0.0)
    rows = ObstacleArrays.from_rows(
        np.array([[10.0, 0.5, 0.0], [12.0, -3.0, 0.0]]),
        np.array([[-1.0, 0.0, 0.0], [0.0, 6.0, 0.0]]),
        np.array([1.0, 0.5]),
        (1, 2),
    )
    assert rows is not None
    found = assess.assess(rows, v, cfg)  # (obstacle 0 is a threat, head-on)
    assess.first_tangent(found, found.hot, v, 5.0, -1.0, 1.0)
    warm.warm_answer(v, 5.0, found.pv, found.table, found.reach_rows, -1.0, 1.0, v, 0.5)
    warm.tangent_or_warm(
        v, 5.0, found.pv, found.table, found.hot_rows, found.reach_rows, -1.0, 1.0, v, 0.5
    )
    assess.closest_m(found.pv, v)
    assess._answer_kernel(found.pv, 4.0, 3.0, 0.0, *v, cfg.time_constant_s, cfg.accel_max_m_s2)
    assess.threatened_by(found, v, cfg.horizon_s)
    # the lazy search's kernel (a global search: not every scene of the warm-up below needs one)
    lo, hi = vertical_limits(20.0, cfg)
    _search_lazily(_problem(v, 5.0, found, found.reach, lo, hi, cfg), found, found.hot)
    decide_fields(v, rows, 20.0, cfg)


_warm_up()
