"""Every obstacle of one scan, validated once and assessed in one kernel call.

:func:`companion.protection.solver.decide` runs once per scan over every tracked obstacle (ten
and more in a cluttered scene). Per obstacle in Python, the validation and the threat test were
about half of its time; here they are one pass: :func:`assess` packs the obstacles into arrays
(numpy, one call per field) and one kernel checks them and does the threat test of
:mod:`companion.protection.threat` (closest approach within the horizon, the collision area of
the paper's Fig. 2, time to contact) for all of them, with who is in reach and who is inside a
safety sphere. :func:`first_clear` and :func:`blocking` are the exact cone test of every answer
against every obstacle in reach (general.safe_mask's), :func:`first_tangent` and
:func:`first_fit_clear` the same test fused with the solver's candidates (each threat's own
tangent; the warm start's candidates with their fit check), and :func:`closest_m` the smallest
closest approach over all obstacles for a velocity to fly. :class:`ObstacleArrays` (stacked
rows) go to the kernel as they are; estimates are packed by numpy first.

Frames and units: NED, metres and m/s; positions relative to the robot, velocities over ground.
The kernels keep the plain-float arithmetic of the per-obstacle code they replace, operation by
operation (and Python's ``min``/``max`` on NaN), so every decision is bit for bit the same.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from companion.errors import LocalUsageError
from companion.jit import kernel
from companion.protection.compiled import _curves_kernel, _frames_kernel, _search_kernel
from companion.protection.cone import _min_rotation_kernel
from companion.protection.config import ProtectionConfig
from companion.protection.general import ANGLE_TOL_RAD
from companion.protection.obstacles import ObstacleArrays, ObstacleEstimate

# (below _W2_EPS, a squared relative speed in m^2/s^2, the obstacle is not moving relative to
# the robot: closest approach is now; the threat test's own cut)
from companion.protection.threat import _W2_EPS

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]
B8 = NDArray[np.bool_]
Vec = tuple[float, float, float]

_TINY = 1e-12
# The largest magnitudes accepted (position or radius, m; speed, m/s). Far beyond any sensor's
# (an LMS291 sees 80 m; a drone flies tens of m/s), and small enough that no product or sum of
# the assessment or the searches can overflow: a finite 1e308 would become inf and NaN there
# and reach the command as NaN. Beyond them the input is refused as invalid.
MAX_POSITION_M = 1e6
MAX_SPEED_M_S = 1e3
_NUMERIC = frozenset("fiub")  # dtype kinds numpy converts to float64 as float() does

# the columns of assess()'s table, one row per obstacle: the safety radius R (m), the time (s)
# and distance (m) of closest approach, threat (1.0/0.0), has contact (1.0/0.0), the time to
# contact (s; 0 without), |p| (m), |v_o| (m/s)
SAFETY_RADIUS, T_CPA, D_CPA, THREAT, HAS_CONTACT, T_CONTACT, P_NORM, V_NORM = range(8)
COLUMNS = 8


def vec3(x: Any, name: str, index: int | None = None, *, limit: float) -> Vec:
    """Three finite floats of magnitude at most ``limit`` from x; ``name`` (of obstacle
    ``index``) only for the error message."""
    try:
        # an ndarray's tolist() gives Python numbers in one call: unpacking it element by element
        # makes a numpy scalar each
        a, b, c = x.tolist() if type(x) is np.ndarray and x.shape == (3,) else x
        v = (float(a), float(b), float(c))
    except (TypeError, ValueError):
        v = (math.nan, math.nan, math.nan)
    if abs(v[0]) <= limit and abs(v[1]) <= limit and abs(v[2]) <= limit:  # (False for NaN)
        return v
    where = name if index is None else f"obstacles[{index}].{name}"
    what = f"{where} must be 3 finite numbers"
    try:
        arr = np.asarray(x, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:  # not numbers at all ("abc", None)
        raise LocalUsageError(f"{what}, got {x!r}") from exc
    if arr.shape != (3,) or not np.isfinite(arr).all():
        raise LocalUsageError(f"{what}, got {x!r}")
    if not (np.abs(arr) <= limit).all():
        raise LocalUsageError(f"{what} of magnitude at most {limit:g}, got {x!r}")
    return (float(arr[0]), float(arr[1]), float(arr[2]))


def _pack(obstacles: Sequence[ObstacleEstimate]) -> tuple[F64, F64] | None:
    """(pv, radius) as arrays in one numpy call each, None unless every field is numeric and of
    the right shape (then :func:`_convert` converts element by element)."""
    m = len(obstacles)
    try:
        pv = np.array([(ob.p_rel_ned_m, ob.v_obstacle_ned_m_s) for ob in obstacles])
        radius = np.array([ob.radius_m for ob in obstacles])
    except (TypeError, ValueError, OverflowError):
        return None  # ragged, or not numbers
    # float64 radii only: a float32 radius would add in float32 in the scalar code
    if (
        pv.shape != (m, 2, 3)
        or pv.dtype.kind not in _NUMERIC
        or radius.dtype.char != "d"
        or radius.shape != (m,)
    ):
        return None
    return (pv if pv.dtype.char == "d" else pv.astype(np.float64)), radius


def _convert(obstacles: Sequence[ObstacleEstimate], cfg: ProtectionConfig) -> tuple[F64, F64]:
    """:func:`_pack` element by element: the general conversion (as ``float()`` converts), and
    the error for the first bad field, obstacle by obstacle in order."""
    pv = np.empty((len(obstacles), 2, 3))
    radius = np.empty(len(obstacles))
    for i, ob in enumerate(obstacles):
        pv[i, 0] = vec3(ob.p_rel_ned_m, "p_rel_ned_m", i, limit=MAX_POSITION_M)
        pv[i, 1] = vec3(ob.v_obstacle_ned_m_s, "v_obstacle_ned_m_s", i, limit=MAX_SPEED_M_S)
        if not 0.0 <= ob.radius_m <= MAX_POSITION_M:
            raise LocalUsageError(
                f"obstacles[{i}].radius_m must be >= 0 and at most {MAX_POSITION_M:g}, "
                f"got {ob.radius_m!r}"
            )
        if ob.radius_m + cfg.robot_radius_m + cfg.margin_m <= 0.0:
            raise LocalUsageError(f"obstacles[{i}]: the safety radius must be > 0")
        radius[i] = float(ob.radius_m)
    return pv, radius


# the obstacles' rows as read-only arrays (any array converts to that type): the kernel cannot
# write into them (perception's snapshot's own), which numba checks when it compiles
_ROWS_2D = 'Array(float64, 2, "A", readonly=True)'
_ROWS_1D = 'Array(float64, 1, "A", readonly=True)'


@kernel(
    f"Tuple((int64, int64, int64, int64, float64))({_ROWS_2D}, {_ROWS_2D}, {_ROWS_1D}, "
    "float64, float64, float64, float64, float64, float64, float64, float64[:, :, :], "
    "float64[:, :], int64[:, :])"
)
def _assess_kernel(
    p: F64,
    v: F64,
    radius: F64,
    robot_radius_m: float,
    margin_m: float,
    vx: float,
    vy: float,
    vz: float,
    horizon_s: float,
    vmax_m_s: float,
    pv: F64,
    out: F64,
    index: I64,
) -> tuple[int, int, int, int, float]:
    """Each obstacle's threat assessment under the robot's velocity v = (vx, vy, vz).

    Reads the obstacles' rows ``p`` (m, 3) relative positions, ``v`` (m, 3) velocities over
    ground and ``radius`` (m,) (read-only here); writes them validated into ``pv`` (m, 2, 3)
    [p, v] (the arrays the solver's later kernels read: the assessment's own) and fills
    ``out`` (m, COLUMNS; booleans as 0.0/1.0) and the rows of ``index`` (3, m) with the
    threats, most urgent first (the earliest contact, then the least d_cpa; ties in obstacle
    order), and, in obstacle order, the obstacles in reach (a threat, or one whose sphere it could
    meet within the horizon at up to ``vmax_m_s``: |p| - R <= (|v_o| + vmax) H) and those with
    the robot inside their safety sphere (|p| <= R). Returns (threats, in reach, inside, least
    clearance, least closest approach): counts, the obstacle with the least d_cpa - R (the
    first of equals) and the least d_cpa over all obstacles (Python's ``min``: a NaN is never
    less); threats = -1 when an input is not finite or beyond MAX_POSITION_M /
    MAX_SPEED_M_S, a radius < 0 or a safety radius <= 0; -2 (nothing written) when the arrays'
    shapes do not fit (m rows of 3 in ``p`` and ``v``, m radii, ``pv`` (m, 2, 3), ``out``
    (m, COLUMNS), ``index`` (3, m)). ``pv`` may be the memory ``p`` and ``v`` are views of
    (then the copy writes what is there).

    Relative to the robot the obstacle moves on p + w t, w = v_o - v. Closest approach:
    t* = max(-p.w / |w|^2, 0), d* = |p + w t*| (no horizon); a threat comes inside the safety
    radius R within the horizon (the collision area, Fig. 2); contact is the smaller root
    t >= 0 of |p + w t|^2 = R^2 (0 when already inside). A receding obstacle (p.w >= 0) is
    closest now.
    """
    m = p.shape[0]
    if (
        p.shape[1] != 3
        or v.shape[0] != m
        or v.shape[1] != 3
        or radius.shape[0] != m
        or pv.shape[0] != m
        or pv.shape[1] != 2
        or pv.shape[2] != 3
        or out.shape[0] != m
        or out.shape[1] != COLUMNS
        or index.shape[0] != 3
        or index.shape[1] != m
    ):
        return -2, 0, 0, 0, 0.0
    for i in range(m):
        for c in range(3):  # (not <= is also true for NaN)
            if not abs(p[i, c]) <= MAX_POSITION_M or not abs(v[i, c]) <= MAX_SPEED_M_S:
                return -1, 0, 0, 0, 0.0
        ri = radius[i]
        if not 0.0 <= ri <= MAX_POSITION_M or ri + robot_radius_m + margin_m <= 0.0:
            return -1, 0, 0, 0, 0.0
    for i in range(m):  # validated: the solver's own copy
        for c in range(3):
            pv[i, 0, c] = p[i, c]
            pv[i, 1, c] = v[i, c]
    n_hot = n_reach = n_inside = 0
    k_clear = 0
    d_min = math.inf
    for i in range(m):
        p0, p1, p2_ = pv[i, 0, 0], pv[i, 0, 1], pv[i, 0, 2]
        v0, v1, v2 = pv[i, 1, 0], pv[i, 1, 1], pv[i, 1, 2]
        r = radius[i] + robot_radius_m + margin_m
        w0, w1, w2_ = v0 - vx, v1 - vy, v2 - vz
        pw = p0 * w0 + p1 * w1 + p2_ * w2_
        p2 = p0 * p0 + p1 * p1 + p2_ * p2_
        if pw >= 0.0:
            # receding or passing now: closest approach is now (cheaper than the general case)
            t = 0.0
            d = math.sqrt(p2)
            threat = d < r
            has = p2 - r * r <= 0.0
            tc = 0.0
        else:
            w2 = w0 * w0 + w1 * w1 + w2_ * w2_
            moving = w2 > _W2_EPS
            t = 0.0
            if moving:
                t = -pw / w2
                if t < 0.0:  # max(t, 0.0), NaN kept as Python's max keeps it
                    t = 0.0
            x = p2 + 2.0 * pw * t + w2 * t * t
            d = math.sqrt(0.0 if x < 0.0 else x)
            th = horizon_s if horizon_s < t else t  # min(t, horizon_s)
            x = p2 + 2.0 * pw * th + w2 * th * th
            dh = math.sqrt(0.0 if x < 0.0 else x)
            threat = dh < r
            c = p2 - r * r
            has = False
            tc = 0.0
            if c <= 0.0:
                has = True
            elif moving:
                disc = pw * pw - w2 * c
                if disc >= 0.0:
                    root = (-pw - math.sqrt(disc)) / w2
                    if root >= 0.0:
                        has = True
                        tc = root
        pn = math.sqrt(p2)
        vn = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
        out[i, SAFETY_RADIUS] = r
        out[i, T_CPA] = t
        out[i, D_CPA] = d
        out[i, THREAT] = 1.0 if threat else 0.0
        out[i, HAS_CONTACT] = 1.0 if has else 0.0
        out[i, T_CONTACT] = tc
        out[i, P_NORM] = pn
        out[i, V_NORM] = vn
        if threat:
            index[0, n_hot] = i
            n_hot += 1
        if threat or pn - r <= (vn + vmax_m_s) * horizon_s:
            index[1, n_reach] = i
            n_reach += 1
        if pn <= r:
            index[2, n_inside] = i
            n_inside += 1
        if i > 0 and d - r < out[k_clear, D_CPA] - out[k_clear, SAFETY_RADIUS]:
            k_clear = i
        if i == 0 or d < d_min:
            d_min = d
    # the threats most urgent first: earliest contact, then least d_cpa, ties in obstacle
    # order (a stable insertion sort with the comparison of Python's key tuples; every value
    # is finite here, the inputs being finite and bounded, so the order is total and any
    # stable sort gives this one)
    for a in range(1, n_hot):
        j = a
        while j > 0:
            x, y = index[0, j], index[0, j - 1]
            tx, ty = out[x, T_CONTACT], out[y, T_CONTACT]
            if tx < ty or (tx == ty and out[x, D_CPA] < out[y, D_CPA]):
                index[0, j], index[0, j - 1] = y, x
                j -= 1
            else:
                break
    return n_hot, n_reach, n_inside, k_clear, d_min


class Assessment(NamedTuple):
    """:func:`assess`'s answer.

    ``pv`` (m, 2, 3): the obstacles' (p_rel, v_obstacle) rows, validated; ``table`` (m,
    COLUMNS): the assessment per obstacle; ``hot``: the threats, most urgent first (the
    earliest contact, then the least d_cpa; ties in obstacle order); ``reach`` and ``inside``
    (empty without a threat): the obstacles that could matter within the horizon whatever
    the robot does, and those whose safety sphere the robot is in;
    ``least_clearance``: the obstacle with the least d_cpa - R; ``d_min_m``: the least d_cpa;
    ``reach_rows`` and ``hot_rows``: ``reach`` and ``hot`` as int64 arrays (not to be written
    to).
    """

    pv: F64
    table: F64
    hot: list[int]
    reach: list[int]
    inside: list[int]
    least_clearance: int
    d_min_m: float
    reach_rows: I64 = np.empty(0, dtype=np.int64)  # ``reach`` as an array (for the kernels)
    hot_rows: I64 = np.empty(0, dtype=np.int64)  # ``hot`` as an array (for the kernels)


# Assessment(...) by position without its Python-level __new__ (once or twice a scan); its
# defaults, the empty index arrays, passed explicitly
_new_assessment = tuple.__new__
_NO_ROWS: I64 = Assessment._field_defaults["reach_rows"]


def assess(
    obstacles: Sequence[ObstacleEstimate], v_robot: Vec, cfg: ProtectionConfig
) -> Assessment:
    """Every obstacle validated (LocalUsageError names the first bad field) and assessed under
    the robot's velocity ``v_robot`` (finite): see :func:`_assess_kernel`.

    Numeric arrays and sequences (the daemon's case) are packed by numpy and checked in the
    kernel; anything else, or anything invalid, is converted element by element as
    ``float()`` converts, which raises the error, obstacle by obstacle and field by field.
    """
    # (stacked rows: their ids' count, no __len__ call)
    m = len(obstacles.track_ids) if type(obstacles) is ObstacleArrays else len(obstacles)
    pv = np.empty((m, 2, 3))
    table = np.empty((m, COLUMNS))
    index = np.empty((3, m), np.int64)
    vx, vy, vz = v_robot
    # the speed the robot may fly: its own in the paper's mode (the speed is kept)
    vmax = math.sqrt(vx * vx + vy * vy + vz * vz) if cfg.mode == "paper" else cfg.speed_max_m_s
    r_robot, margin, horizon = cfg.robot_radius_m, cfg.margin_m, cfg.horizon_s
    got = (-1, 0, 0, 0, 0.0)
    if type(obstacles) is ObstacleArrays:
        # the rows as they are: the kernel checks them and writes its own (m, 2, 3) copy
        got = _assess_kernel(
            obstacles.p_rel_ned_m, obstacles.v_obstacle_ned_m_s, obstacles.radius_m, r_robot,
            margin, vx, vy, vz, horizon, vmax, pv, table, index,
        )  # fmt: skip
    else:  # estimates: packed by numpy, the kernel's copy then writes the packed values back
        packed = _pack(obstacles)
        if packed is not None:
            pv, radius = packed
            got = _assess_kernel(
                pv[:, 0], pv[:, 1], radius, r_robot, margin, vx, vy, vz, horizon, vmax, pv,
                table, index,
            )  # fmt: skip
    if got[0] < 0:  # not numbers numpy packs, or invalid: one by one
        pv, radius = _convert(obstacles, cfg)
        got = _assess_kernel(
            pv[:, 0], pv[:, 1], radius, r_robot, margin, vx, vy, vz, horizon, vmax, pv, table,
            index,
        )  # fmt: skip
    return _assessment(pv, table, index, got)


def assess_rows(
    p_rel_ned_m: F64,
    v_obstacle_ned_m_s: F64,
    radius_m: F64 | Sequence[float],
    v_robot: Vec,
    cfg: ProtectionConfig,
) -> Assessment | None:
    """:func:`assess` of ``ObstacleArrays.from_rows(p_rel_ned_m, v_obstacle_ned_m_s,
    radius_m, ids)`` without building it (the daemon's rows, once a scan): the same
    Assessment when the rows are float64 arrays (m, 3), (m, 3), (m,) of valid obstacles;
    None otherwise (not float64 arrays of those shapes, or invalid: the caller then goes the
    general way, :func:`assess` on the obstacles, which raises the error)."""
    p, v, r = p_rel_ned_m, v_obstacle_ned_m_s, radius_m
    if type(p) is not np.ndarray or type(v) is not np.ndarray or type(r) is not np.ndarray:
        return None  # (nor a subclass: the kernel would read a masked array's data, unmasked)
    vx, vy, vz = v_robot
    vmax = math.sqrt(vx * vx + vy * vy + vz * vz) if cfg.mode == "paper" else cfg.speed_max_m_s
    try:
        m = len(r)
        pv = np.empty((m, 2, 3))
        table = np.empty((m, COLUMNS))
        index = np.empty((3, m), np.int64)
        # (the kernel checks the shapes too: -2, nothing written, when they do not fit)
        got = _assess_kernel(
            p, v, r, cfg.robot_radius_m, cfg.margin_m, vx, vy, vz, cfg.horizon_s, vmax, pv,
            table, index,
        )  # fmt: skip
    except TypeError:
        # arrays not of float64 (any byte order but the native one), of other dimensions (2,
        # 2, 1), or an unsized radius: the kernel's signature matches none (its dispatcher
        # raises), the test that costs nothing on the rows it takes (six dtype and ndim reads
        # a scan were a fifth of this function)
        return None
    if got[0] < 0:
        return None
    return _assessment(pv, table, index, got)


def _assessment(
    pv: F64, table: F64, index: I64, got: tuple[int, int, int, int, float]
) -> Assessment:
    """The Assessment of :func:`_assess_kernel`'s arrays and answer (threats >= 0)."""
    n_hot, n_reach, n_inside, k, d_min = got
    if not n_hot:  # no threat: nothing to solve, so no lists of who is in reach
        return _new_assessment(Assessment, (pv, table, [], [], [], k, d_min, _NO_ROWS, _NO_ROWS))
    rows, hot_rows = index[1, :n_reach], index[0, :n_hot]
    inside = index[2, :n_inside].tolist() if n_inside else []
    return _new_assessment(Assessment, (
        pv, table, hot_rows.tolist(), rows.tolist(), inside, k, d_min, rows, hot_rows,
    ))  # fmt: skip


@kernel("int64(float64[:, :, :], float64[:, :], float64, float64, float64, float64)")
def _any_threat_kernel(
    pv: F64, table: F64, vx: float, vy: float, vz: float, horizon_s: float
) -> int:
    """1 when flying v = (vx, vy, vz) makes any obstacle of ``pv`` a threat, 0 when none,
    -1 when ``table`` has not one row of COLUMNS per obstacle: :func:`_assess_kernel`'s threat
    test (its arithmetic, operation by operation) on an :class:`Assessment`'s validated rows
    and safety radii, stopping at the first threat."""
    m = pv.shape[0]
    if pv.shape[1] != 2 or pv.shape[2] != 3 or table.shape[0] != m or table.shape[1] != COLUMNS:
        return -1
    for i in range(m):
        p0, p1, p2_ = pv[i, 0, 0], pv[i, 0, 1], pv[i, 0, 2]
        w0, w1, w2_ = pv[i, 1, 0] - vx, pv[i, 1, 1] - vy, pv[i, 1, 2] - vz
        r = table[i, SAFETY_RADIUS]
        pw = p0 * w0 + p1 * w1 + p2_ * w2_
        p2 = p0 * p0 + p1 * p1 + p2_ * p2_
        if pw >= 0.0:
            threat = math.sqrt(p2) < r
        else:
            w2 = w0 * w0 + w1 * w1 + w2_ * w2_
            t = 0.0
            if w2 > _W2_EPS:
                t = -pw / w2
                if t < 0.0:
                    t = 0.0
            th = horizon_s if horizon_s < t else t  # min(t, horizon_s)
            x = p2 + 2.0 * pw * th + w2 * th * th
            threat = math.sqrt(0.0 if x < 0.0 else x) < r
        if threat:
            return 1
    return 0


def threatened_by(found: Assessment, v_robot: Vec, horizon_s: float) -> bool:
    """Whether flying ``v_robot`` (finite, validated) makes any obstacle of ``found`` a
    threat: :func:`assess`'s ``hot`` non-empty for the same obstacles and configuration (whose
    horizon is ``horizon_s``), without assessing them again (see :func:`_any_threat_kernel`)."""
    got = _any_threat_kernel(found.pv, found.table, v_robot[0], v_robot[1], v_robot[2], horizon_s)
    if got < 0:
        raise ValueError(
            f"threatened_by: the assessment's arrays do not fit: {found.pv.shape} rows, "
            f"{found.table.shape} table"
        )
    return got == 1


@kernel("float64(float64[:, :, :], float64, float64, float64)")
def _closest_kernel(pv: F64, vx: float, vy: float, vz: float) -> float:
    """The least closest approach (m) over all obstacles if v = (vx, vy, vz) is flown: as in
    :func:`_assess_kernel`, over all future time, inf without obstacles."""
    d_min = math.inf
    for i in range(pv.shape[0]):
        wx, wy, wz = pv[i, 1, 0] - vx, pv[i, 1, 1] - vy, pv[i, 1, 2] - vz
        w2 = wx * wx + wy * wy + wz * wz
        pw = pv[i, 0, 0] * wx + pv[i, 0, 1] * wy + pv[i, 0, 2] * wz
        p2 = pv[i, 0, 0] * pv[i, 0, 0] + pv[i, 0, 1] * pv[i, 0, 1] + pv[i, 0, 2] * pv[i, 0, 2]
        t = 0.0
        if w2 > _W2_EPS:
            t = -pw / w2
            if t < 0.0:
                t = 0.0
        x = p2 + 2.0 * pw * t + w2 * t * t
        d = math.sqrt(0.0 if x < 0.0 else x)
        if d < d_min:
            d_min = d
    return d_min


@kernel(
    "UniTuple(float64, 7)(float64[:, :, :], float64, float64, float64, float64, float64, "
    "float64, float64, float64)"
)
def _answer_kernel(
    pv: F64, nx: float, ny: float, nz: float, rx: float, ry: float, rz: float, tau_s: float,
    accel_max_m_s2: float,
) -> tuple[float, float, float, float, float, float, float]:  # fmt: skip
    """What the solver reports of a threat's answer v_new = (nx, ny, nz) for the robot's
    velocity v_r = (rx, ry, rz) (NED, m/s), in one call: (a_n, a_e, a_d, |v_new|,
    |v_r x v_new|, v_r . v_new, d_cpa_new). The command a is eq. (13)'s velocity change over
    the time constant ``tau_s``, its norm bounded to ``accel_max_m_s2`` (both > 0: the
    configuration's); d_cpa_new is :func:`_closest_kernel`'s over all obstacles of ``pv``.
    Plain-float arithmetic in the order of the Python it replaced (solver._command, _norm, the
    angle's cross and dot products), so every value is bit for bit the same."""
    ax, ay, az = (nx - rx) / tau_s, (ny - ry) / tau_s, (nz - rz) / tau_s
    n = math.sqrt(ax * ax + ay * ay + az * az)
    scale = accel_max_m_s2 / n if n > accel_max_m_s2 else 1.0
    cx, cy, cz = ry * nz - rz * ny, rz * nx - rx * nz, rx * ny - ry * nx
    return (
        ax * scale,
        ay * scale,
        az * scale,
        math.sqrt(nx * nx + ny * ny + nz * nz),
        math.sqrt(cx * cx + cy * cy + cz * cz),
        rx * nx + ry * ny + rz * nz,
        _closest_kernel(pv, nx, ny, nz),
    )


def closest_m(pv: F64, v: Vec) -> float:
    """The least closest approach (m) over every obstacle of ``pv`` (:class:`Assessment`'s)
    if ``v`` is flown."""
    return float(_closest_kernel(pv, v[0], v[1], v[2]))


@kernel("float64(float64, float64)")
def cone_cos_limit(pn: float, r: float) -> float:
    """cos(alpha - tol) of a safety cone, alpha = asin(R / |p|) (eq. (1)'s cone; 0 when
    |p| is ~0), the tolerance ANGLE_TOL_RAD: the limit :func:`inside_cone` compares with."""
    sa = 0.0
    if pn > _TINY:
        sa = r / pn
        sa = 0.0 if sa < 0.0 else sa  # min(max(r / pn, 0.0), 1.0) as in Python
        sa = 1.0 if sa > 1.0 else sa
    x = math.asin(sa) - ANGLE_TOL_RAD
    limit: float = math.cos(0.0 if x < 0.0 else x)
    return limit


@kernel("boolean(float64, float64, float64, float64, float64, float64, float64)")
def inside_cone(
    wx: float, wy: float, wz: float, ax: float, ay: float, az: float, cos_limit: float
) -> bool:
    """Whether the relative velocity w = v_o - v is inside the safety cone of axis a = -p/|p|:
    a . w > cos(alpha - tol) |w| (and w not ~0). The one cone test of every compiled safety
    check (general.safe_mask is its numpy reference)."""
    wn = math.sqrt(wx * wx + wy * wy + wz * wz)
    return not (wn <= _TINY or wx * ax + wy * ay + wz * az <= cos_limit * wn)


@kernel(
    "int64(float64[:, :, :], float64[:, :], int64[:], int64, float64[:, :], boolean, boolean[:])"
)
def _first_clear_kernel(
    pv: F64, table: F64, idx: I64, skip: int, vs: F64, shortcut: bool, blocked: B8
) -> int:
    """The first row of ``vs`` (velocities to fly, NED m/s) that keeps every obstacle of
    ``idx`` but ``skip`` off its safety cone, -1 when none does; ``blocked[j]``: whether
    obstacle ``idx[j]`` blocks the last row tried.

    The cone test of general.safe_mask: inside the safety sphere (|p| <= R) nothing clears;
    else w = v_o - v must make an angle of at least alpha - tol with the axis a = -p/|p|,
    alpha = asin(R/|p|) (eq. (1)'s cone): a . w <= cos(alpha - tol) |w|, or w ~ 0.
    ``shortcut``: first pass w pointing away from the robot's side ((v - v_o) . p <= 0), as
    the threat's own tangent check does (outside any cone, up to rounding at the surface).
    """
    found = -1
    for row in range(vs.shape[0]):
        vx, vy, vz = vs[row, 0], vs[row, 1], vs[row, 2]
        clear = True
        for j in range(idx.shape[0]):
            i = idx[j]
            blocked[j] = False
            if i == skip:
                continue
            pn, r = table[i, P_NORM], table[i, SAFETY_RADIUS]
            if pn <= r:  # inside a safety sphere: no velocity clears it
                blocked[j] = True
                clear = False
                continue
            p0, p1, p2 = pv[i, 0, 0], pv[i, 0, 1], pv[i, 0, 2]
            wx, wy, wz = pv[i, 1, 0] - vx, pv[i, 1, 1] - vy, pv[i, 1, 2] - vz
            if (
                shortcut
                and (vx - pv[i, 1, 0]) * p0 + (vy - pv[i, 1, 1]) * p1 + (vz - pv[i, 1, 2]) * p2
                <= 0.0
            ):
                continue
            cos_limit = cone_cos_limit(pn, r)
            pd = pn if pn > _TINY else 1.0
            if inside_cone(wx, wy, wz, -p0 / pd, -p1 / pd, -p2 / pd, cos_limit):
                blocked[j] = True
                clear = False
        if clear:
            found = row
            break
    return found


def first_clear(
    found: Assessment, idx: list[int], vs: list[Vec], skip: int = -1, shortcut: bool = False
) -> int:
    """The first of ``vs`` that keeps every obstacle of ``idx`` (but ``skip``) off its safety
    cone, -1 when none does (see :func:`_first_clear_kernel`)."""
    blocked = np.empty(len(idx), dtype=np.bool_)
    return int(
        _first_clear_kernel(
            found.pv,
            found.table,
            np.array(idx, dtype=np.int64),
            skip,
            np.array(vs, dtype=np.float64).reshape(-1, 3),
            shortcut,
            blocked,
        )
    )


@kernel(
    "int64(float64[:, :, :], float64[:, :], int64[:], float64[:, :], float64, float64, float64, "
    "float64, float64, float64, float64, boolean[:])"
)
def _first_fit_clear_kernel(
    pv: F64, table: F64, idx: I64, vs: F64, vd_min: float, vd_max: float, speed: float,
    hx: float, hy: float, hz: float, near: float, blocked: B8,
) -> int:  # fmt: skip
    """The first row of ``vs`` (velocities NED m/s) that fits and keeps every obstacle of
    ``idx`` off its safety cone (:func:`_first_clear_kernel`'s test), -1 when none does.

    Fits: the vertical speed within [vd_min, vd_max], the speed within 1e-9 of ``speed``, and
    within ``near`` of the hint (hx, hy, hz), each up to 1e-9 m/s (a NaN norm is not refused:
    the cone test refuses it).
    """
    for row in range(vs.shape[0]):
        x, y, z = vs[row, 0], vs[row, 1], vs[row, 2]
        if not vd_min - 1e-9 <= z <= vd_max + 1e-9:
            continue
        if abs(math.sqrt(x * x + y * y + z * z) - speed) > 1e-9:
            continue
        dx, dy, dz = x - hx, y - hy, z - hz
        if math.sqrt(dx * dx + dy * dy + dz * dz) > near:
            continue
        if _first_clear_kernel(pv, table, idx, -1, vs[row : row + 1], False, blocked) == 0:
            return row
    return -1


def first_fit_clear(
    found: Assessment,
    idx: list[int],
    vs: F64,
    vd_min: float,
    vd_max: float,
    speed: float,
    v_hint: Vec,
    near: float,
) -> int:
    """The first row of ``vs`` that fits the altitude limits, the speed and the hint's
    neighbourhood and keeps every obstacle of ``idx`` off its safety cone, -1 when none does
    (see :func:`_first_fit_clear_kernel`)."""
    blocked = np.empty(len(idx), dtype=np.bool_)
    reach = found.reach_rows if idx is found.reach else np.array(idx, dtype=np.int64)
    hx, hy, hz = v_hint
    return int(
        _first_fit_clear_kernel(
            found.pv, found.table, reach, vs, vd_min, vd_max, speed, hx, hy, hz, near, blocked
        )
    )


@kernel(
    "Tuple((int64, float64, float64, float64))(float64[:, :, :], float64[:, :], int64[:], "
    "int64[:], float64, float64, float64, float64, float64, float64)"
)
def _first_tangent_kernel(
    pv: F64, table: F64, hot: I64, reach: I64, vx: float, vy: float, vz: float, speed: float,
    vd_min: float, vd_max: float,
) -> tuple[int, float, float, float]:  # fmt: skip
    """The first threat of ``hot`` whose own least-rotation tangent at ``speed``
    (cone.min_rotation_fast) keeps the vertical speed within [vd_min, vd_max] (up to 1e-9 m/s)
    and every other obstacle of ``reach`` off its safety cone (:func:`_first_clear_kernel`'s
    test, with its shortcut): (its position in ``hot``, the velocity NED m/s); -1 when none.
    Each threat's tangent is made only when the ones before it failed."""
    vs = np.empty((1, 3))
    blocked = np.empty(reach.shape[0], dtype=np.bool_)
    for n in range(hot.shape[0]):
        k = hot[n]
        p = (pv[k, 0, 0], pv[k, 0, 1], pv[k, 0, 2])
        vo = (pv[k, 1, 0], pv[k, 1, 1], pv[k, 1, 2])
        ok, x, y, z, _ = _min_rotation_kernel(p, (vx, vy, vz), vo, table[k, SAFETY_RADIUS], speed)
        if not ok or not vd_min - 1e-9 <= z <= vd_max + 1e-9:
            continue
        vs[0, 0], vs[0, 1], vs[0, 2] = x, y, z
        # (w = vo - v pointing away from the robot's side is outside any cone: the shortcut)
        if _first_clear_kernel(pv, table, reach, k, vs, True, blocked) == 0:
            return n, x, y, z
    return -1, 0.0, 0.0, 0.0


def first_tangent(
    found: Assessment, hot: list[int], v_robot: Vec, speed: float, vd_min: float, vd_max: float
) -> tuple[int, Vec] | None:
    """(k, v): the first threat k of ``hot`` whose own least rotation keeps the altitude
    limits and clears every other cone in reach (it touches its own), None when none does
    (see :func:`_first_tangent_kernel`)."""
    rows = found.hot_rows if hot is found.hot else np.array(hot, dtype=np.int64)
    n, x, y, z = _first_tangent_kernel(
        found.pv, found.table, rows, found.reach_rows, v_robot[0], v_robot[1], v_robot[2],
        speed, vd_min, vd_max,
    )  # fmt: skip
    return None if n < 0 else (hot[n], (x, y, z))


def blocking(found: Assessment, idx: list[int], v: Vec) -> list[int]:
    """The obstacles of ``idx`` whose safety cone flying ``v`` is on or inside (in order)."""
    blocked = np.empty(len(idx), dtype=np.bool_)
    _first_clear_kernel(
        found.pv,
        found.table,
        np.array(idx, dtype=np.int64),
        -1,
        np.array([v], dtype=np.float64),
        False,
        blocked,
    )
    return [i for i, b in zip(idx, blocked.tolist(), strict=True) if b]


@kernel(
    "int64(float64[:, :], float64[:, :], float64[:], float64[:], boolean[:], int64[:], "
    "float64[:, :, :], boolean[:], float64[:, :], float64[:], float64[:], float64, float64, "
    "float64[:], float64[:], int64, float64[:])"
)
def _subset_search_kernel(
    p: F64, vo: F64, r: F64, v_robot: F64, inside: B8, rows: I64, frames: F64, framed: B8,
    obs: F64, lim: F64, speeds: F64, vd_min: float, vd_max: float, params0: F64,
    offsets: F64, levels: int, out: F64,
) -> int:  # fmt: skip
    """general.Searcher.search(rows) of a moving robot's paper-mode (angle cost) problem, in
    one call: 1 with the answer in ``out``, 0 when there is none (``out`` not written).

    The problem's rows ``p``, ``vo``, ``r`` (safety radii), ``v_robot`` and the Searcher's
    ``inside`` (|p| <= R per row), ``frames``/``framed`` (the cone frames made so far, made
    here for the rows that need one), ``obs``/``lim`` (general._pack's) and ``speeds`` (the
    spheres searched). The steps and the arithmetic of the Python it replaces, in order: a row
    inside its safety sphere means nothing is safe; the new rows' frames
    (compiled._frames_kernel, along ``lim``'s direction); the curves of the rows' frames and
    velocities (compiled._curves_kernel); the special points s * direction for each speed
    (general._points of the angle cost); compiled._search_kernel over the rows' ``obs``.
    Rows are trusted (the caller's, within the problem)."""
    k = rows.shape[0]
    for j in range(k):
        if inside[rows[j]]:
            return 0
    n_new = 0
    for j in range(k):
        if not framed[rows[j]]:
            n_new += 1
    d = lim[5:8]
    if n_new:
        new = np.empty(n_new, dtype=np.int64)
        n_new = 0
        for j in range(k):
            if not framed[rows[j]]:
                new[n_new] = rows[j]
                n_new += 1
        if not _frames_kernel(p, vo, r, v_robot, d, new, frames):
            return 0
        for j in range(n_new):
            framed[new[j]] = True
    sub_frames = np.empty((k, 3, 3))
    sub_vo = np.empty((k, 3))
    sub_obs = np.empty((k, obs.shape[1]))
    for j in range(k):
        i = rows[j]
        for a in range(3):
            sub_vo[j, a] = vo[i, a]
            for c in range(3):
                sub_frames[j, a, c] = frames[i, a, c]
        for c in range(obs.shape[1]):
            sub_obs[j, c] = obs[i, c]
    u, q, k0, cvo, sign = _curves_kernel(sub_frames, sub_vo, speeds, vd_min, vd_max)
    pts = np.empty((speeds.shape[0], 3))
    for j in range(speeds.shape[0]):
        s = speeds[j]
        pts[j, 0], pts[j, 1], pts[j, 2] = s * d[0], s * d[1], s * d[2]
    if _search_kernel(pts, u, q, k0, cvo, sign, sub_obs, lim, params0, offsets, levels, out):
        return 1
    return 0


@kernel(
    "int64(float64[:, :], float64[:, :], float64[:], float64[:], boolean[:], "
    "float64[:, :, :], boolean[:], float64[:, :], float64[:], float64[:], float64, float64, "
    "float64[:], float64[:], int64, float64[:, :, :], float64[:, :], int64[:], int64[:], "
    "float64[:])"
)
def _lazy_search_kernel(
    p: F64, vo: F64, r: F64, v_robot: F64, inside: B8, frames: F64, framed: B8, obs: F64,
    lim: F64, speeds: F64, vd_min: float, vd_max: float, params0: F64, offsets: F64,
    levels: int, pv: F64, table: F64, hot: I64, reach: I64, out: F64,
) -> int:  # fmt: skip
    """solver._search_lazily's loop for a moving robot's paper-mode problem, in one call: 1
    with the answer in ``out``, 0 when there is none, -1 (nothing done) when the arrays do not
    fit.

    The problem (``p``... ``speeds``, as :func:`_subset_search_kernel` takes them) is that of
    the obstacles ``reach`` (indices into the assessment's ``pv``/``table``, ascending), row
    k for obstacle reach[k]; ``hot``: the threats (most urgent first, all in ``reach``).
    Search the threats only; if the answer clears every other obstacle in reach
    (:func:`_first_clear_kernel`'s test) it is the answer, else add the obstacles it blocks
    (the subset then in obstacle order) and search again; without a safe answer on the way
    (and not every obstacle searched), the whole problem in its row order. The same subsets in
    the same order as the Python loop, so the same answer bit for bit."""
    m = reach.shape[0]
    n_ob = pv.shape[0]
    if (
        p.shape[0] != m or p.shape[1] != 3 or vo.shape[0] != m or vo.shape[1] != 3
        or r.shape[0] != m or v_robot.shape[0] != 3 or inside.shape[0] != m
        or frames.shape[0] != m or frames.shape[1] != 3 or frames.shape[2] != 3
        or framed.shape[0] != m or obs.shape[0] != m or obs.shape[1] != 8
        or lim.shape[0] != 11 or out.shape[0] != 3 or table.shape[0] != n_ob
        or pv.shape[1] != 2 or pv.shape[2] != 3 or table.shape[1] != COLUMNS
        or hot.shape[0] > m
    ):  # fmt: skip
        return -1
    row_of = np.full(n_ob, -1, dtype=np.int64)
    for j in range(m):
        if not 0 <= reach[j] < n_ob:
            return -1
        row_of[reach[j]] = j
    for j in range(hot.shape[0]):
        if not 0 <= hot[j] < n_ob or row_of[hot[j]] < 0:
            return -1
    active = np.zeros(n_ob, dtype=np.bool_)
    # the subset's problem rows, in search order (the threats' first, most urgent first)
    rows = np.empty(m, dtype=np.int64)
    n_act = hot.shape[0]
    for j in range(n_act):
        active[hot[j]] = True
        rows[j] = row_of[hot[j]]
    best = np.empty(3)
    vs = np.empty((1, 3))
    rest = np.empty(m, dtype=np.int64)
    blocked = np.empty(m, dtype=np.bool_)
    while True:
        got = _subset_search_kernel(
            p, vo, r, v_robot, inside, rows[:n_act], frames, framed, obs, lim, speeds, vd_min,
            vd_max, params0, offsets, levels, best,
        )  # fmt: skip
        n_rest = 0
        for j in range(m):
            if not active[reach[j]]:
                rest[n_rest] = reach[j]
                n_rest += 1
        if got == 0 or n_rest == 0:
            break
        vs[0, 0], vs[0, 1], vs[0, 2] = best[0], best[1], best[2]
        _first_clear_kernel(pv, table, rest[:n_rest], -1, vs, False, blocked[:n_rest])
        n_bad = 0
        for j in range(n_rest):
            if blocked[j]:
                active[rest[j]] = True
                n_bad += 1
        if n_bad == 0:
            out[0], out[1], out[2] = best[0], best[1], best[2]
            return 1
        # sorted(active | bad): the subset in obstacle order
        n_act = 0
        for i in range(n_ob):
            if active[i]:
                rows[n_act] = row_of[i]
                n_act += 1
    if got == 1:
        out[0], out[1], out[2] = best[0], best[1], best[2]
        return 1
    if n_act == m:
        return 0
    for j in range(m):
        rows[j] = j
    got = _subset_search_kernel(
        p, vo, r, v_robot, inside, rows, frames, framed, obs, lim, speeds, vd_min, vd_max,
        params0, offsets, levels, best,
    )  # fmt: skip
    if got == 1:
        out[0], out[1], out[2] = best[0], best[1], best[2]
    return got
