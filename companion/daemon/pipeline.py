"""The per-scan core: a scan and the latest state in, a decision record and actions out.

Plain objects, no I/O, no clock: the daemon (live, ``sim --fast`` and replay alike, through
:meth:`companion.daemon.core.DaemonCore.on_scan`) calls :meth:`ScanPipeline.decide` with an
explicit ``now_s``, acts, then builds the record and runs :attr:`ScanPipeline.idle`;
:meth:`ScanPipeline.on_scan` does the same steps in one call. The same scan with the same state
gives the same decision wherever it runs (the replay test checks exactly that).

Data flow per scan: perception (points -> tracks -> snapshot, companion.perception) -> solver
(companion.protection.decide, wrapped by :class:`~companion.daemon.stages.Solver`) -> command
policy (:mod:`companion.daemon.policy`) -> actions for the link.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from itertools import islice
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from companion.daemon.policy import CommandPolicy, PolicyAction, Verdict
from companion.jit import kernel
from companion.perception import Perception, PerceptionSnapshot, StackedTracks, TrackEstimate
from companion.perception.slots import slot_setters
from companion.types import PoseSample
from drivers.lms2xx.scan import Scan, beam_directions_scanner

F64 = NDArray[np.float64]


class SolveFn(Protocol):
    """The solver stage: a verdict for the snapshot, for the vehicle's own velocity or another."""

    def __call__(
        self,
        snapshot: PerceptionSnapshot,
        pose: PoseSample | None,
        velocity_ned_m_s: F64 | None = None,
    ) -> Verdict: ...


def _round(x: float | None, nd: int = 6) -> float | None:
    if x is None or not math.isfinite(x):
        return None
    return round(float(x), nd)


def _vec(v: Sequence[float] | F64, nd: int = 6) -> list[float | None]:
    # tolist(): Python floats at once, not one numpy scalar per element (this runs per track)
    if isinstance(v, np.ndarray):
        values: list[float] = np.asarray(v, dtype=np.float64).tolist()
    else:
        values = [float(c) for c in v]
    isfinite = math.isfinite
    return [round(c, nd) if isfinite(c) else None for c in values]


# The record's floats are rounded in one compiled pass (_record_kernel) when that gives exactly
# what Python's round() gives; t = fl(x * 10**nd) is within half an ulp, at most |t| 2**-53, of
# the exact product, so t farther than max(_TIE_MARGIN, |t| 2**-52) from every half-integer is on
# the same side of each as the product (see _rounded)
_TIE_MARGIN = 2.0**-20
_TIE_ULPS = 2.0**-52
_SCALED_LIMIT = 2.0**52  # beyond, every double is an integer and no margin holds
_ROW_SCALE = 1e4  # the pose's and the tracks' values: 4 decimals
_TRACK_VALUES = 7  # per track: p_rel_ned_m (3), v_obstacle_ned_m_s (3), radius_m


@kernel(
    "int64(float64[:], float64[:], int64, float64[:], float64[:], float64[:, :], float64[:, :], "
    "float64[:], float64[:])"
)
def _record_kernel(
    head: F64, scale: F64, soft: int, pos: F64, vel: F64, p: F64, v: F64, r: F64, out: F64
) -> int:
    """The record's floats gathered and rounded in one pass: ``out`` = ``head`` (``scale[i]`` =
    10**nd of ``head[i]``), then ``pos`` and ``vel`` (the vehicle's, 3 each or none), then per
    track row k ``p[k]``, ``v[k]``, ``r[k]`` (these at 4 decimals), each rounded as Python's
    ``round(x, nd)`` (see :func:`_rounded`), NaN where not finite.

    Returns how many were not finite, or -1 (``out`` partly written) when the shapes do not fit
    (``pos``/``vel`` not of one length, rows not (k, 3), ``out`` not the total) or as soon as a
    scaled value is not below ``_SCALED_LIMIT`` in magnitude or is within max(``_TIE_MARGIN``,
    |t| ``_TIE_ULPS``) of a half-integer; except the first ``soft`` values (the stamps), which
    are then written as +inf (no finite value rounds to it) for the caller to round on its own.
    One call instead of the ~15 ``round`` calls and a few per track per scan, and of the numpy
    calls that stacked the values."""
    h, n, k = head.shape[0], pos.shape[0], r.shape[0]
    if (
        scale.shape[0] != h
        or vel.shape[0] != n
        or p.shape[0] != k
        or v.shape[0] != k
        or p.shape[1] != 3
        or v.shape[1] != 3
        or out.shape[0] != h + 2 * n + _TRACK_VALUES * k
    ):
        return -1
    for i in range(h):
        out[i] = head[i]
    for i in range(n):
        out[h + i] = pos[i]
        out[h + n + i] = vel[i]
    o = h + 2 * n
    for j in range(k):
        for c in range(3):
            out[o + c] = p[j, c]
            out[o + 3 + c] = v[j, c]
        out[o + 6] = r[j]
        o += _TRACK_VALUES
    bad = 0
    for i in range(out.shape[0]):
        x = out[i]
        if not np.isfinite(x):
            out[i] = np.nan
            bad += 1
            continue
        s = scale[i] if i < h else _ROW_SCALE
        t = x * s
        rt = np.rint(t)
        # (not below the limit: also an overflow to inf)
        if not abs(t) < _SCALED_LIMIT or abs(abs(t - rt) - 0.5) <= max(
            _TIE_MARGIN, abs(t) * _TIE_ULPS
        ):
            if i >= soft:
                return -1
            out[i] = np.inf
            continue
        out[i] = rt / s
    return bad


_EMPTY = np.empty(0)
_NO_ROWS = np.empty((0, 3))


def _rounded(values: F64, scale: F64) -> list[float | None] | None:
    """``[round(v, nd) if isfinite(v) else None for v in values.tolist()]`` (``scale`` =
    10.0**nd per value, nd <= 22) in one compiled pass, or None when that cannot be promised (a
    scaled value within ~1e-6, or a relative 2**-52, of a tie, or beyond 2**52).

    Why it is equal: ``round(x, nd)`` is the double nearest to D / 10**nd, D being the exact
    x * 10**nd rounded half-even. t = fl(x * 10**nd) is within half an ulp, at most
    |t| 2**-53, of that exact product; t farther than the margin from every half-integer is
    on the same side of each as the product, so rint(t) is D; D (below 2**52) and 10**nd are
    exact doubles and IEEE division rounds their quotient to the nearest double: the same
    float, sign of zero included."""
    out = np.empty(values.shape[0], dtype=np.float64)
    bad = _record_kernel(values, scale, 0, _EMPTY, _EMPTY, _NO_ROWS, _NO_ROWS, _EMPTY, out)
    return _listed(out, bad)


def _listed(out: F64, bad: int) -> list[float | None] | None:
    """:func:`_record_kernel`'s ``out`` as Python floats, None where not finite (None for
    ``bad`` < 0: declined)."""
    if bad < 0:
        return None
    got: list[Any] = out.tolist()
    return [None if v != v else v for v in got] if bad else got


# The record's first floats and their decimals (the per-value form's): the stamps scan_s, time_s
# and pose_s (9; rounded by round() itself where the kernel declines them: scaled by 1e9 they
# pass _TIE_ULPS' margin only below ~26 days of the monotonic clock, and a declined stamp must
# not send the whole record to the per-value form), accel_ned_m_s2 (3), t_cpa_s, d_cpa_m,
# d_cpa_new_m, rotation_deg (6); then the vehicle's position and velocity and the tracks' rows
# (4 decimals).
_STAMPS = 3
_HEAD_SCALE = np.array([1e9] * _STAMPS + [1e6] * 7)
_HEAD = _HEAD_SCALE.shape[0]


def _track_arrays(tracks: Sequence[TrackEstimate]) -> tuple[list[int], F64, F64, F64] | None:
    """The tracks' ids, (k, 3) p_rel_ned_m and v_obstacle_ned_m_s rows and k radii, or None
    when a track has not one 3-vector of numbers for each (the per-track form then).
    Perception's tracks (:class:`StackedTracks`) are its rows as they are, without their
    TrackEstimate objects."""
    k = len(tracks)
    if k == 0:
        return [], _NO_ROWS, _NO_ROWS, _EMPTY
    try:
        if isinstance(tracks, StackedTracks):
            r = np.asarray(tracks.radius_m, dtype=np.float64)
            return tracks.track_ids, tracks.p_rel_ned_m, tracks.v_obstacle_ned_m_s, r
        p, v, r = np.empty((k, 3)), np.empty((k, 3)), np.empty(k)
        p[:] = [t.p_rel_ned_m for t in tracks]
        v[:] = [t.v_obstacle_ned_m_s for t in tracks]
        r[:] = [t.radius_m for t in tracks]
    except (TypeError, ValueError):
        return None
    return [t.track_id for t in tracks], p, v, r


def _pose_vector(x: Sequence[float] | F64) -> F64 | None:
    """A pose's 3-vector as float64 (the array itself when it is one), None unless 3 numbers."""
    if type(x) is np.ndarray and x.dtype == np.float64:
        a: F64 = x
    else:
        try:
            a = np.array(x, dtype=np.float64)
        except (TypeError, ValueError):
            return None
    return a if a.shape == (3,) else None


def _rounded_record(
    d: Decision, pos: F64, vel: F64
) -> tuple[list[float | None], list[int], int] | None:
    """The record's floats (``_HEAD_SCALE``'s, then see :func:`_record_kernel`), the tracks'
    ids and where their rows start, or None when the per-value form must give them."""
    rows = _track_arrays(d.snapshot.tracks)
    if rows is None:
        return None
    ids, p, v, r = rows
    verdict, pose = d.verdict, d.pose
    accel = _floats(verdict.accel_ned_m_s2)
    if len(accel) != 3:
        return None
    try:
        # (None, here: no pose stamp, or a verdict value not known, becomes NaN, then None)
        head = np.array(
            [d.scan_s, d.now_s, None if pose is None else pose.time_s, *accel, verdict.t_cpa_s,
             verdict.d_cpa_m, verdict.d_cpa_new_m, verdict.rotation_deg], dtype=np.float64,
        )  # fmt: skip
        out = np.empty(_HEAD + 2 * pos.shape[0] + _TRACK_VALUES * len(ids))
        bad = _record_kernel(head, _HEAD_SCALE, _STAMPS, pos, vel, p, v, r, out)
    except (TypeError, ValueError):  # not numbers, or arrays not of the kernel's types
        return None
    values = _listed(out, bad)
    if values is None:
        return None
    if values[0] == math.inf or values[1] == math.inf or values[2] == math.inf:
        values[0:3] = [_stamp(d.scan_s, values[0]), _stamp(d.now_s, values[1]),
                       None if pose is None else _stamp(pose.time_s, values[2])]  # fmt: skip
    return values, ids, _HEAD + 2 * pos.shape[0]


def _track_dicts(ids: list[int], values: list[float | None], start: int) -> list[dict[str, Any]]:
    """The tracks' records from their rounded rows (``values[start:]``, 7 per track)."""
    # seven at a time: the same iterator, zipped seven times (islice: no copy of the rows)
    it = islice(values, start, None)
    return [
        {"id": i, "p_rel_ned_m": [x, y, z], "v_obstacle_ned_m_s": [a, b, c], "radius_m": rad}
        for i, x, y, z, a, b, c, rad in zip(ids, it, it, it, it, it, it, it, strict=True)
    ]


def _tracks_record(tracks: Sequence[TrackEstimate]) -> list[dict[str, Any]]:
    """The /decisions record's tracks: what ``_track_record`` per track gives (rounded to 4
    decimals, None where not finite), from the stacked rows rounded at once when that is
    exact."""
    rows = _track_arrays(tracks)
    if rows is not None:
        ids, p, v, r = rows
        out = np.empty(_TRACK_VALUES * len(ids))
        try:
            values = _listed(out, _record_kernel(_EMPTY, _EMPTY, 0, _EMPTY, _EMPTY, p, v, r, out))
        except TypeError:  # arrays not of the kernel's types
            values = None
        if values is not None:
            return _track_dicts(ids, values, 0)
    return [_track_record(t) for t in tracks]


def _stamp(x: float | None, rounded: float | None) -> float | None:
    """A stamp as the record has it (:func:`_round` to 9 decimals): the kernel's ``rounded``
    unless it declined it (+inf)."""
    return _round(x, 9) if rounded == math.inf else rounded


# scan_s, time_s, pose_s, accel_ned_m_s2, t_cpa_s, d_cpa_m, d_cpa_new_m, rotation_deg,
# vehicle_ned_m, vehicle_v_ned_m_s, tracks: rounded, None where not finite
_RecordValues = tuple[
    float | None, float | None, float | None, list[float | None], float | None, float | None,
    float | None, float | None, list[float | None], list[float | None], list[dict[str, Any]],
]  # fmt: skip


def _record_values(d: Decision) -> _RecordValues | None:
    """The record's rounded floats and tracks from one :func:`_record_kernel` pass, or None
    when the per-value form (:func:`_record_values_per_value`) must give them: a near tie, a
    vector not 3 numbers."""
    pose = d.pose
    if pose is None:  # (as the per-value form: nothing of a pose)
        got = _rounded_record(d, _EMPTY, _EMPTY)
        if got is None:
            return None
        h, ids, start = got
        return h[0], h[1], None, h[3:6], h[6], h[7], h[8], h[9], [], [], _track_dicts(ids, h, start)
    pos, vel = _pose_vector(pose.position_ned_m), _pose_vector(pose.velocity_ned_m_s)
    if pos is None or vel is None:
        return None
    got = _rounded_record(d, pos, vel)
    if got is None:
        return None
    h, ids, start = got
    return (
        h[0], h[1], h[2], h[3:6], h[6], h[7], h[8], h[9], h[10:13], h[13:16],
        _track_dicts(ids, h, start),
    )  # fmt: skip


def _record_values_per_value(d: Decision) -> _RecordValues:
    """:func:`_record_values`, each float rounded on its own (the general form)."""
    v, pose = d.verdict, d.pose
    pose_s, p, vel = (
        (None, [], []) if pose is None
        else (_round(pose.time_s, 9), _vec(pose.position_ned_m, 4), _vec(pose.velocity_ned_m_s, 4))
    )  # fmt: skip
    return (
        _round(d.scan_s, 9), _round(d.now_s, 9), pose_s, _vec(v.accel_ned_m_s2),
        _round(v.t_cpa_s), _round(v.d_cpa_m), _round(v.d_cpa_new_m), _round(v.rotation_deg),
        p, vel, _tracks_record(d.snapshot.tracks),
    )  # fmt: skip


def _floats(v: Sequence[float] | F64) -> Sequence[float]:
    """A vector's items, as Python floats when it is an array (unpacking one makes numpy
    scalars, one by one)."""
    out: Sequence[float] = v.tolist() if isinstance(v, np.ndarray) else v
    return out


def _track_record(t: TrackEstimate) -> dict[str, Any]:
    return {
        "id": t.track_id,
        "p_rel_ned_m": _vec(t.p_rel_ned_m, 4),
        "v_obstacle_ned_m_s": _vec(t.v_obstacle_ned_m_s, 4),
        "radius_m": _round(t.radius_m, 4),
    }


# the verdict of a scan perception could not vouch for (verdicts are immutable: made once)
_UNKNOWN = Verdict(False, True, (0.0, 0.0, 0.0), reason="unknown")


@dataclass(frozen=True, slots=True)
class StepResult:
    """What one scan produced: the record (JSON-ready) and the actions for the link."""

    record: dict[str, Any]
    actions: list[PolicyAction]
    snapshot: PerceptionSnapshot
    verdict: Verdict


# StepResult(...) through its slots' setters, one by one: one a scan, and a frozen dataclass's
# __init__ costs twice as much (ImportError if its fields are not these)
_STEP_RESULT_SETTERS = slot_setters(StepResult, ("record", "actions", "snapshot", "verdict"))


def _new_step_result(
    record: dict[str, Any], actions: list[PolicyAction], snapshot: PerceptionSnapshot,
    verdict: Verdict,
) -> StepResult:  # fmt: skip
    """``StepResult(record, actions, snapshot, verdict)``."""
    s0, s1, s2, s3 = _STEP_RESULT_SETTERS
    r: StepResult = object.__new__(StepResult)
    s0(r, record)
    s1(r, actions)
    s2(r, snapshot)
    s3(r, verdict)
    return r


@dataclass(slots=True)
class Decision:
    """One scan decided, its record not built yet (:meth:`ScanPipeline.record` builds it).

    The daemon sends the setpoint between the two: the record (rounding, a dict per track) is
    not on the scan -> setpoint path. ``command`` and ``engaged`` may be corrected by the caller
    before the record is built (a takeover the link refused: nothing commanded, not engaged).
    """

    seq: int
    scanner: str
    scan_s: float
    now_s: float
    healthy: bool
    problems: tuple[str, ...]
    accepted: bool
    n_points: int
    snapshot: PerceptionSnapshot
    verdict: Verdict
    actions: list[PolicyAction]
    command: str
    engaged: bool
    resume_clear: bool | None  # None: not checked this scan
    mode: str
    pose: PoseSample | None
    n_poses: int


@dataclass(slots=True)
class StageTimes:
    """Where one scan's time went, on an injected clock (seconds at each stage's end)."""

    start_s: float = 0.0
    perception_s: float = 0.0
    solver_s: float = 0.0


@dataclass(slots=True)
class ScanPipeline:
    """Perception + solver + command policy, for every configured scanner."""

    perception: Perception
    solve: SolveFn
    policy: CommandPolicy
    ground_down_m: float = 0.0
    seq: int = 0
    scans_in: dict[str, int] = field(default_factory=dict)
    # a clock to time the stages with (bench); None: not timed
    stage_clock: Callable[[], float] | None = None
    stages: StageTimes = field(default_factory=StageTimes)
    # work that may wait until the scan's setpoint has left (the solver's periodic global
    # search); the daemon calls it after acting and recording, replay at the same point
    idle: Callable[[], None] | None = None

    def on_scan(
        self,
        scanner: str,
        scan: Scan,
        *,
        now_s: float,
        poses: Sequence[PoseSample],
        healthy: bool,
        problems: tuple[str, ...] = (),
        link_commanding: bool = False,
    ) -> StepResult:
        """Process one complete scan. ``poses`` is the pose history up to ``now_s``."""
        d = self.decide(
            scanner,
            scan,
            now_s=now_s,
            poses=poses,
            healthy=healthy,
            problems=problems,
            link_commanding=link_commanding,
        )
        result = self.result(d)
        if self.idle is not None:
            self.idle()  # as the daemon does once the setpoint has left
        return result

    def decide(
        self,
        scanner: str,
        scan: Scan,
        *,
        now_s: float,
        poses: Sequence[PoseSample],
        healthy: bool,
        problems: tuple[str, ...] = (),
        link_commanding: bool = False,
    ) -> Decision:
        """Perception, solver and policy for one complete scan: the actions, no record yet."""
        clock = self.stage_clock
        if clock is not None:
            self.stages.start_s = clock()
        self.seq += 1
        self.scans_in[scanner] = self.scans_in.get(scanner, 0) + 1
        result = self.perception.process_scan(scan, poses, scanner)
        snapshot = self.perception.snapshot(now_s, poses)
        if clock is not None:
            self.stages.perception_s = clock()
        pose = poses[-1] if poses else None
        all_problems = tuple(problems)
        if not snapshot.ok:
            all_problems = (*all_problems, f"perception: {snapshot.reason}")
        healthy_now = healthy and snapshot.ok
        verdict = self.solve(snapshot, pose) if snapshot.ok else _UNKNOWN
        policy = self.policy
        resume_clear = True
        resume_checked = False
        resume_v = policy.resume_velocity_ned_m_s
        # The resume check costs a second solve; the policy only reads it once the threat has
        # been gone for clear_hold_s, so skip it before then.
        clear_long_enough = (
            policy.last_threat_s is None or now_s - policy.last_threat_s >= policy.clear_hold_s
        )
        if (
            policy.engaged
            and resume_v is not None
            and snapshot.ok
            and not verdict.threat
            and clear_long_enough
        ):
            v_resume = np.asarray(resume_v, dtype=np.float64)
            resume_clear = not self.solve(snapshot, pose, v_resume).threat
            resume_checked = True
        actions, command = policy.step(
            verdict,
            now_s=now_s,
            healthy=healthy_now,
            link_commanding=link_commanding,
            problems=all_problems,
            resume_clear=resume_clear,
        )
        if policy.engaged and policy.resume_velocity_ned_m_s is None and pose is not None:
            # the velocity the vehicle flew before we took over: its mission's course
            v = pose.velocity_ned_m_s
            policy.resume_velocity_ned_m_s = (float(v[0]), float(v[1]), float(v[2]))
        elif not policy.engaged:
            policy.resume_velocity_ned_m_s = None
        if clock is not None:
            self.stages.solver_s = clock()
        return Decision(
            seq=self.seq,
            scanner=scanner,
            scan_s=scan.received_s,
            now_s=now_s,
            healthy=healthy_now,
            problems=all_problems,
            accepted=result.accepted,
            n_points=result.n_points,
            snapshot=snapshot,
            verdict=verdict,
            actions=actions,
            command=command,
            engaged=policy.engaged,
            resume_clear=resume_clear if resume_checked else None,
            mode=policy.mode,
            pose=pose,
            n_poses=len(poses),
        )

    def result(self, d: Decision) -> StepResult:
        """The decision with its record (see :meth:`record`)."""
        return _new_step_result(self.record(d), d.actions, d.snapshot, d.verdict)

    @staticmethod
    def record(d: Decision) -> dict[str, Any]:
        """The decision as the JSON-ready /decisions record (replay compares these)."""
        fast = _record_values(d)
        scan_s, time_s, pose_s, accel, t_cpa, d_cpa, d_cpa_new, rotation, p, v, tracks = (
            fast if fast is not None else _record_values_per_value(d)
        )
        verdict = d.verdict
        record: dict[str, Any] = {
            "seq": d.seq,
            "scanner": d.scanner,
            "scan_s": scan_s,
            "time_s": time_s,
            "status": "ok" if d.healthy else "unknown",
            "problems": list(d.problems),
            "accepted": d.accepted,
            "n_points": d.n_points,
            "tracks": tracks,
            "threat": verdict.threat,
            "feasible": verdict.feasible,
            "accel_ned_m_s2": accel,
            "t_cpa_s": t_cpa,
            "d_cpa_m": d_cpa,
            "d_cpa_new_m": d_cpa_new,
            "rotation_deg": rotation,
            "reason": verdict.reason,
            "command": d.command,
            "engaged": d.engaged,
            "resume_clear": d.resume_clear,
            "mode": d.mode,
        }
        if d.pose is not None:
            record["pose_s"] = pose_s  # the newest pose used (replay checks)
            record["poses"] = d.n_poses
            record["vehicle_ned_m"] = p
            record["vehicle_v_ned_m_s"] = v
        return record


def comparable(record: dict[str, Any]) -> dict[str, Any]:
    """The parts of a decision record that replay must reproduce exactly."""
    keys = (
        "seq",
        "scanner",
        "scan_s",
        "status",
        "accepted",
        "n_points",
        "tracks",
        "threat",
        "feasible",
        "accel_ned_m_s2",
        "t_cpa_s",
        "d_cpa_m",
        "rotation_deg",
        "command",
        "engaged",
        "problems",
        "pose_s",
    )
    return {k: record.get(k) for k in keys}


def scan_bearings_body(
    scan: Scan, rotation_body_from_scanner: F64
) -> tuple[F64, F64, float, float]:
    """Body-FRD bearing (rad, clockwise from forward) and horizontal range of each beam.

    The mount's fixed orientation is applied, its tilt and offset are not: OBSTACLE_DISTANCE is a
    horizontal picture for the autopilot's own collision prevention. Returns (bearing, range,
    fov_min, fov_max). (The daemon keeps the geometry between scans: :class:`BodyBearings`.)
    """
    bearing, horizontal, fov = _beam_geometry(scan.angles_rad, rotation_body_from_scanner)
    return bearing, scan.ranges_m * horizontal, fov[0], fov[1]


def _beam_geometry(
    angles_rad: F64, rotation_body_from_scanner: F64
) -> tuple[F64, F64, tuple[float, float]]:
    """Each beam's body bearing and horizontal factor, and the bearings' span (the field of
    view; +-90 deg when there are no beams)."""
    d_body = beam_directions_scanner(angles_rad) @ rotation_body_from_scanner.T
    bearing = np.arctan2(d_body[:, 1], d_body[:, 0])
    horizontal = np.hypot(d_body[:, 0], d_body[:, 1])
    if bearing.size == 0:
        return bearing, horizontal, (-math.pi / 2, math.pi / 2)
    return bearing, horizontal, (float(np.min(bearing)), float(np.max(bearing)))


@dataclass(slots=True)
class BodyBearings:
    """:func:`scan_bearings_body` for one scanner, its beam geometry kept between scans.

    The bearings and the horizontal factor depend only on the beam angles and the fixed mount,
    which are the same scan after scan: they are computed again only when the angles change
    (the same arithmetic on the same input, so the same arrays); each scan costs one product.
    """

    rotation_body_from_scanner: F64
    _angles_rad: F64 | None = None
    _bearing: F64 = field(default_factory=lambda: np.empty(0))
    _horizontal: F64 = field(default_factory=lambda: np.empty(0))
    _fov: tuple[float, float] = (-math.pi / 2, math.pi / 2)

    def of(self, scan: Scan) -> tuple[F64, F64, float, float]:
        """(bearing, horizontal range, fov_min, fov_max), as :func:`scan_bearings_body`."""
        angles = scan.angles_rad
        known = self._angles_rad
        if known is None or not (
            angles is known or (angles.shape == known.shape and np.array_equal(angles, known))
        ):
            self._bearing, self._horizontal, self._fov = _beam_geometry(
                angles, self.rotation_body_from_scanner
            )
            self._angles_rad = np.array(angles, dtype=np.float64)  # a copy: never aliased
        rng = scan.ranges_m * self._horizontal
        return self._bearing, rng, self._fov[0], self._fov[1]
