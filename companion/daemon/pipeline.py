"""The per-scan core: a scan and the latest state in, a decision record and actions out.

Plain objects, no I/O, no clock: the daemon (live, ``sim --fast`` and replay alike, through
:meth:`companion.daemon.core.DaemonCore.on_scan`) calls :meth:`ScanPipeline.decide` with an
explicit ``now_s``, acts, then builds the record and runs :attr:`ScanPipeline.idle`;
:meth:`ScanPipeline.on_scan` does the same steps in one call. The same scan with the same state
gives the same decision wherever it runs (the replay test checks exactly that).

The record is made when first read, in the form its reader asks for (:meth:`ScanPipeline.result`,
:class:`StepResult`): the dict :meth:`ScanPipeline.record` builds (the live daemon's recorder
reads it), or its msgpack bytes (replay compares them with the recorded decision's: one compiled
pass from the rounded floats, byte for byte what ``msgpack.packb`` gives for that dict).

Data flow per scan: perception (points -> tracks -> snapshot, companion.perception) -> solver
(companion.protection.decide, wrapped by :class:`~companion.daemon.stages.Solver`) -> command
policy (:mod:`companion.daemon.policy`) -> actions for the link.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from itertools import islice
from typing import Any, Protocol

import msgpack
import numba
import numpy as np
from numpy.typing import NDArray

from companion.daemon.policy import CommandPolicy, PolicyAction, Verdict
from companion.jit import kernel
from companion.perception import Perception, PerceptionSnapshot, StackedTracks, TrackEstimate
from companion.recording.packed import _msgpack_item_end_kernel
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


def _rounded_rows(d: Decision, pos: F64, vel: F64) -> tuple[F64, int, list[int]] | None:
    """The record's floats (``_HEAD_SCALE``'s, then see :func:`_record_kernel`) rounded, NaN
    where not finite (the stamps the kernel declined rounded by round() itself), how many are
    NaN, and the tracks' ids; or None when the per-value form must give them."""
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
    if bad < 0:
        return None
    if out[0] == math.inf or out[1] == math.inf or out[2] == math.inf:
        # (a declined stamp is finite, so round() gives a finite float: not one more NaN)
        for i, x in enumerate((d.scan_s, d.now_s, None if pose is None else pose.time_s)):
            if out[i] == math.inf:
                stamp = _round(x, 9)
                out[i] = math.nan if stamp is None else stamp
    return out, bad, ids


def _rounded_record(
    d: Decision, pos: F64, vel: F64
) -> tuple[list[float | None], list[int], int] | None:
    """The record's floats (see :func:`_rounded_rows`) as Python floats, None where not finite,
    the tracks' ids and where their rows start, or None when the per-value form must give
    them."""
    got = _rounded_rows(d, pos, vel)
    if got is None:
        return None
    out, bad, ids = got
    values = _listed(out, bad)
    assert values is not None  # (bad >= 0)
    return values, ids, _HEAD + 2 * pos.shape[0]


# The record's msgpack bytes written straight from its rounded floats (_record_msgpack_kernel),
# as msgpack.packb gives them for the record ScanPipeline.record builds, with the record's other
# values packed by msgpack itself (one tuple, its items copied in place): each row of the layout
# is a key, then what its value comes from (_record_values' floats: the head, the vehicle's
# vectors, the track rows after them; or an item of that tuple)
_P_ITEM, _P_FLOAT, _P_VEC3, _P_TRACKS = range(4)
# the tuple's items (see _record_msgpack)
(_I_SEQ, _I_SCANNER, _I_STATUS, _I_PROBLEMS, _I_ACCEPTED, _I_N_POINTS, _I_THREAT, _I_FEASIBLE,
 _I_REASON, _I_COMMAND, _I_ENGAGED, _I_RESUME, _I_MODE, _I_POSES, _I_IDS) = range(15)  # fmt: skip
_LAYOUT = (
    ("seq", _P_ITEM, _I_SEQ), ("scanner", _P_ITEM, _I_SCANNER), ("scan_s", _P_FLOAT, 0),
    ("time_s", _P_FLOAT, 1), ("status", _P_ITEM, _I_STATUS), ("problems", _P_ITEM, _I_PROBLEMS),
    ("accepted", _P_ITEM, _I_ACCEPTED), ("n_points", _P_ITEM, _I_N_POINTS),
    ("tracks", _P_TRACKS, _I_IDS), ("threat", _P_ITEM, _I_THREAT),
    ("feasible", _P_ITEM, _I_FEASIBLE), ("accel_ned_m_s2", _P_VEC3, 3), ("t_cpa_s", _P_FLOAT, 6),
    ("d_cpa_m", _P_FLOAT, 7), ("d_cpa_new_m", _P_FLOAT, 8), ("rotation_deg", _P_FLOAT, 9),
    ("reason", _P_ITEM, _I_REASON), ("command", _P_ITEM, _I_COMMAND),
    ("engaged", _P_ITEM, _I_ENGAGED), ("resume_clear", _P_ITEM, _I_RESUME),
    ("mode", _P_ITEM, _I_MODE),
)  # fmt: skip
_POSE_LAYOUT = (
    ("pose_s", _P_FLOAT, 2), ("poses", _P_ITEM, _I_POSES), ("vehicle_ned_m", _P_VEC3, 10),
    ("vehicle_v_ned_m_s", _P_VEC3, 13),
)  # fmt: skip
_TRACK_KEYS = ("id", "p_rel_ned_m", "v_obstacle_ned_m_s", "radius_m")  # (the kernel's order)
_KEY_NAMES = tuple(k for k, _, _ in _LAYOUT + _POSE_LAYOUT) + _TRACK_KEYS
_KEY_BYTES = [msgpack.packb(k) for k in _KEY_NAMES]
_KEYS = np.frombuffer(b"".join(_KEY_BYTES), np.uint8)
_KEY_ENDS = np.cumsum([len(b) for b in _KEY_BYTES]).astype(np.int64)
_KEY_ENDS.setflags(write=False)  # (constants, as the compiled code sees them)


def _program(layout: tuple[tuple[str, int, int], ...], rows_start: int) -> NDArray[np.int64]:
    """The kernel's rows (key, kind, source, where the track rows start) of a layout."""
    return np.array(
        [(_KEY_NAMES.index(k), kind, src, rows_start) for k, kind, src in layout], np.int64
    ).reshape(-1, 4)


_PROGRAM = _program(_LAYOUT, _HEAD)
_PROGRAM_POSE = _program(_LAYOUT + _POSE_LAYOUT, _HEAD + 6)
_PROGRAM.setflags(write=False)
_PROGRAM_POSE.setflags(write=False)


@numba.njit(inline="always")
def _put_float(out: NDArray[np.uint8], o: int, x: float, fs: F64, bits: NDArray[np.uint64]) -> int:
    """Write ``x`` at out[o] as msgpack writes a Python float (0xCB and its 8 bytes, big
    endian), or None (0xC0) for a NaN (the record's None); the position after it. ``fs`` and
    ``bits``: one float64 and its uint64 view (the bits without a copy)."""
    if x != x:
        out[o] = 0xC0
        return o + 1
    fs[0] = x
    bb = bits[0]
    out[o] = 0xCB
    for z in range(8):
        out[o + 8 - z] = bb & np.uint64(0xFF)
        bb = bb >> np.uint64(8)
    return o + 9


@kernel(
    "int64(float64[:], Bytes(uint8, 1, 'C', readonly=True), Array(uint8, 1, 'C', readonly=True), "
    "Array(int64, 1, 'C', readonly=True), Array(int64, 2, 'C', readonly=True), uint8[:])"
)
def _write_record_kernel(
    values: F64,
    items: bytes,
    keys: NDArray[np.uint8],
    key_ends: NDArray[np.int64],
    program: NDArray[np.int64],
    out: NDArray[np.uint8],
) -> int:  # pragma: no cover (compiled; tested against msgpack.packb of the record)
    """The msgpack bytes (msgpack-python's default form: the smallest headers, floats as 0xcb
    and their 8 big-endian bytes, None as nil) of the map whose rows ``program`` lists: each row
    (key, kind, source, rows start) is the key ``keys[key_ends[key - 1]:key_ends[key]]`` (msgpack
    bytes) and its value: an item of the msgpack array ``items`` (copied as it is), the float
    ``values[source]`` or the array of the 3 from there (NaN: nil), or the tracks: per id of the
    array ``items[source]``, the map (id, the 3 values, the next 3, the next one) of the next 7
    values from ``rows start`` (``key_ends``' last 4 keys), which must use them up. Written into
    ``out``; returns how many bytes, or -1 when it does not fit in ``out``, an index is out of
    range, or an item is not one :func:`_msgpack_item_end_kernel` reads."""
    fs = np.empty(1, np.float64)
    bits = fs.view(np.uint64)
    n_in = len(items)
    if n_in == 0:
        return -1
    head = items[0]
    if 0x90 <= head <= 0x9F:
        count = np.int64(head & 0x0F)
        pos = 1
    elif head == 0xDC and n_in >= 3:
        count = (np.int64(items[1]) << 8) | np.int64(items[2])
        pos = 3
    else:
        return -1
    starts = np.empty(count + 1, np.int64)
    for i in range(count):
        starts[i] = pos
        pos = _msgpack_item_end_kernel(items, pos)
        if pos < 0:
            return -1
    starts[count] = pos
    if pos != n_in:
        return -1
    cap = out.shape[0]
    n_values = values.shape[0]
    n_keys = key_ends.shape[0]
    rows = program.shape[0]
    if cap < 3 or rows >= 65536 or n_keys < 4:
        return -1
    if rows < 16:
        out[0] = 0x80 | rows
        o = 1
    else:
        out[0] = 0xDE
        out[1] = rows >> 8
        out[2] = rows & 0xFF
        o = 3
    track_key = n_keys - 4
    for r in range(rows):
        key, kind, src, rows_start = program[r, 0], program[r, 1], program[r, 2], program[r, 3]
        # the segments: (key, then a value), each checked to fit before it is written
        n_floats = 0  # the floats of this row's value (then written below)
        first = 0
        for part in range(2):
            if part == 0:
                if not 0 <= key < n_keys:
                    return -1
                a, b = (key_ends[key - 1] if key else 0), key_ends[key]
                if o + (b - a) > cap:
                    return -1
                for q in range(a, b):
                    out[o] = keys[q]
                    o += 1
            elif kind == 0:  # an item, as it is
                if not 0 <= src < count or o + (starts[src + 1] - starts[src]) > cap:
                    return -1
                for q in range(starts[src], starts[src + 1]):
                    out[o] = items[q]
                    o += 1
            elif kind == 1 or kind == 2:
                n_floats = 1 if kind == 1 else 3
                first = src
                if not 0 <= src <= n_values - n_floats or o + 1 + 9 * n_floats > cap:
                    return -1
                if kind == 2:
                    out[o] = 0x93
                    o += 1
            elif kind == 3:  # the tracks
                if not 0 <= src < count:
                    return -1
                s, e = starts[src], starts[src + 1]
                h = items[s]
                if 0x90 <= h <= 0x9F:
                    k = np.int64(h & 0x0F)
                    q = s + 1
                elif h == 0xDC and e - s >= 3:
                    k = (np.int64(items[s + 1]) << 8) | np.int64(items[s + 2])
                    q = s + 3
                else:
                    return -1
                if rows_start < 0 or rows_start + _TRACK_VALUES * k != n_values or o + 3 > cap:
                    return -1
                if k < 16:
                    out[o] = 0x90 | k
                    o += 1
                else:
                    out[o] = 0xDC
                    out[o + 1] = k >> 8
                    out[o + 2] = k & 0xFF
                    o += 3
                v = rows_start
                for _ in range(k):
                    id_end = _msgpack_item_end_kernel(items, q)
                    if id_end < 0 or id_end > e:
                        return -1
                    # the map, its 4 keys, the id, 2 arrays, 7 floats
                    need = 1 + (key_ends[n_keys - 1] - key_ends[track_key - 1]) + (id_end - q)
                    if o + need + 2 + 63 > cap:
                        return -1
                    out[o] = 0x84
                    o += 1
                    for t in range(4):
                        kk = track_key + t
                        for z in range(key_ends[kk - 1], key_ends[kk]):
                            out[o] = keys[z]
                            o += 1
                        if t == 0:
                            for z in range(q, id_end):
                                out[o] = items[z]
                                o += 1
                            continue
                        m = 3 if t < 3 else 1
                        if m == 3:
                            out[o] = 0x93
                            o += 1
                        for _ in range(m):
                            o = _put_float(out, o, values[v], fs, bits)
                            v += 1
                    q = id_end
                if q != e:
                    return -1
            else:
                return -1
        for c in range(n_floats):
            o = _put_float(out, o, values[first + c], fs, bits)
    return o


def _record_bytes_bound(n_items: int, n_values: int, k: int) -> int:
    """Room enough for a record's bytes: every key once and the tracks' k times, the items, each
    float as 9 bytes, the headers."""
    return len(_KEYS) * (1 + k) + n_items + 9 * n_values + 8 * (k + 8)


@kernel(
    "Array(uint8, 1, 'C')(float64[:], float64[:, :], float64[:, :], float64[:], "
    "Bytes(uint8, 1, 'C', readonly=True))"
)
def _record_msgpack_kernel(
    head: F64, rel: F64, state: F64, r: F64, items: bytes
) -> NDArray[np.uint8]:  # pragma: no cover (compiled; tested against msgpack.packb)
    """:func:`_record_kernel` (``head``: the ``_HEAD`` values at ``_HEAD_SCALE``'s decimals,
    then the vehicle's position and velocity, 3 each, or nothing; the track rows: p_rel_ned_m
    ``rel[:, 0:3]``, v_obstacle_ned_m_s ``state[:, 3:6]`` (a snapshot's (k, 6) rows as they
    are: no views made in Python), radius_m ``r``) then :func:`_write_record_kernel` of its
    values and ``items`` (the layout with the pose's keys when ``head`` has the vehicle's
    vectors, without when not) in one call: the record's msgpack bytes; none (an empty array)
    when the rounding declines, a stamp included (:func:`_record_msgpack` then goes step by
    step), the writer does, or ``head`` is of another length."""
    n = head.shape[0] - _HEAD
    if n != 0 and n != 6:
        return np.empty(0, np.uint8)
    values = np.empty(head.shape[0] + _TRACK_VALUES * r.shape[0])
    bad = _record_kernel(
        head[:_HEAD], _HEAD_SCALE.copy(), _STAMPS, head[_HEAD : _HEAD + n // 2],
        head[_HEAD + n // 2 :], rel[:, 0:3], state[:, 3:6], r, values,
    )  # fmt: skip
    if bad < 0 or values[0] == np.inf or values[1] == np.inf or values[2] == np.inf:
        return np.empty(0, np.uint8)
    # (the constants' own bound, as _record_bytes_bound gives it)
    size = _KEYS.shape[0] * (1 + r.shape[0]) + len(items) + 9 * values.shape[0]
    size += 8 * (r.shape[0] + 8)
    buf = np.empty(size, np.uint8)
    program = _PROGRAM if n == 0 else _PROGRAM_POSE
    written = _write_record_kernel(values, items, _KEYS, _KEY_ENDS, program, buf)
    return buf[: max(written, 0)]


Pack = Callable[[Any], bytes]


def _record_msgpack(d: Decision, pack: Pack) -> bytes | None:
    """``msgpack.packb(ScanPipeline.record(d))`` (``pack``: a default msgpack Packer's) built
    without the record: its floats rounded as :func:`_rounded_rows` rounds them and its other
    values packed by ``pack`` as one tuple, written together (:func:`_record_msgpack_kernel`,
    or step by step when it declines: a stamp it does not round). None when the one-pass
    rounding declines (the per-value form gives the record then) or msgpack cannot pack a value
    (as it could not pack the record): build the record as a dict then."""
    tracks = d.snapshot.tracks
    if type(tracks) is StackedTracks and tracks.track_ids:  # (perception's rows as they are)
        ids, rel, state, radius = (
            tracks.track_ids, tracks.rel_ned, tracks.state_ned, tracks.radius_m,
        )  # fmt: skip
        r = radius if isinstance(radius, np.ndarray) else np.asarray(radius, dtype=np.float64)
    else:
        rows = _track_arrays(tracks)
        if rows is None:
            return None
        ids, p, v, r = rows
        rel, state = np.empty((len(ids), 6)), np.empty((len(ids), 6))
        rel[:, 0:3] = p
        state[:, 3:6] = v
    verdict, pose = d.verdict, d.pose
    accel = _floats(verdict.accel_ned_m_s2)
    try:
        if len(accel) != 3:
            return None
        # (msgpack packs a tuple as the list the record holds: problems, the tuple itself)
        items = pack((
            d.seq, d.scanner, "ok" if d.healthy else "unknown", d.problems, d.accepted,
            d.n_points, verdict.threat, verdict.feasible, verdict.reason, d.command, d.engaged,
            d.resume_clear, d.mode, d.n_poses, ids,
        ))  # fmt: skip
        # (None, here: no pose stamp, or a verdict value not known, becomes NaN, then None;
        # then the vehicle's vectors, 3 numbers each as _pose_vector takes them)
        values = [
            d.scan_s, d.now_s, None if pose is None else pose.time_s, *accel, verdict.t_cpa_s,
            verdict.d_cpa_m, verdict.d_cpa_new_m, verdict.rotation_deg,
        ]  # fmt: skip
        if pose is not None:
            position, velocity = _items(pose.position_ned_m), _items(pose.velocity_ned_m_s)
            if len(position) != 3 or len(velocity) != 3:
                return None
            values += position
            values += velocity
        head = np.array(values, dtype=np.float64)
        # (a radius column not of float64, rows not of the kernel's types: a TypeError, the
        # dict form then)
        data = _record_msgpack_kernel(head, rel, state, r, items)
    except (TypeError, ValueError, OverflowError):
        # what msgpack cannot pack (as it could not pack the record; UnicodeEncodeError is a
        # ValueError), not numbers, arrays not of the kernel's types
        return None
    if data.shape[0]:
        return data.tobytes()
    # step by step: the stamps the kernel declined rounded by round(), or declined for good
    if pose is None:
        pos = vel = _EMPTY
    else:
        got_pos, got_vel = _pose_vector(pose.position_ned_m), _pose_vector(pose.velocity_ned_m_s)
        if got_pos is None or got_vel is None:
            return None
        pos, vel = got_pos, got_vel
    got = _rounded_rows(d, pos, vel)
    if got is None:
        return None
    out = got[0]
    buf = np.empty(_record_bytes_bound(len(items), out.shape[0], len(ids)), np.uint8)
    n = _write_record_kernel(
        out, items, _KEYS, _KEY_ENDS, _PROGRAM if pose is None else _PROGRAM_POSE, buf
    )
    return None if n < 0 else buf[:n].tobytes()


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


def _items(v: Sequence[float] | F64) -> list[Any]:
    """A vector's items in a list: an array's as Python objects (tolist: unpacking one makes
    numpy scalars one by one, which np.array then reads one by one)."""
    return v.tolist() if isinstance(v, np.ndarray) else list(v)  # type: ignore[no-any-return]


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


# the record's bytes not made yet (StepResult.packed: None is "declined")
_NOT_YET: Any = object()


class StepResult:
    """What one scan produced: the record (JSON-ready) and the actions for the link.

    The record is made when first read, from the decision it was made for (:meth:`result`),
    in the form the reader asks for: :attr:`record` builds the dict (:meth:`ScanPipeline.record`:
    what the live daemon records), :attr:`packed` its msgpack bytes (what ``msgpack.packb``
    gives for it, written straight from the rounded floats: replay compares those with the
    recorded decision's) or None where that form declines; :attr:`record` read after
    :attr:`packed` decodes the bytes (``msgpack.unpackb``: the same dict, item for item and bit
    for bit). Either is kept once made: a live scan pays for the dict only, a replayed one for
    the bytes only. Immutable, as a frozen dataclass (assigning raises FrozenInstanceError),
    equal when the record, actions, snapshot and verdict are."""

    __slots__ = ("_decision", "_pack", "_packed", "_record", "actions", "snapshot", "verdict")
    _record: dict[str, Any] | None
    _packed: Any  # bytes, None (declined) or _NOT_YET
    actions: list[PolicyAction]
    snapshot: PerceptionSnapshot
    verdict: Verdict
    _decision: Decision | None  # what the record is made from, when it is not made yet
    _pack: Pack | None

    def __init__(
        self, record: dict[str, Any], actions: list[PolicyAction], snapshot: PerceptionSnapshot,
        verdict: Verdict,
    ) -> None:  # fmt: skip
        _set_step_result(self, record, None, actions, snapshot, verdict, None, None)

    @property
    def record(self) -> dict[str, Any]:
        record = self._record
        if record is None:
            packed = self._packed
            if type(packed) is bytes:
                record = msgpack.unpackb(packed)
            else:
                assert self._decision is not None
                record = ScanPipeline.record(self._decision)
            _SET_RECORD(self, record)
        assert isinstance(record, dict)
        return record

    @property
    def packed(self) -> bytes | None:
        """The record's msgpack bytes (made when first read), or None when they were not made
        so (a record the one-pass form declines: read :attr:`record`)."""
        packed = self._packed
        if packed is _NOT_YET:
            d, pack = self._decision, self._pack
            assert d is not None and pack is not None
            packed = _record_msgpack(d, pack)
            _SET_PACKED(self, packed)
        assert packed is None or type(packed) is bytes
        return packed

    def __setattr__(self, name: str, value: Any) -> None:
        raise dataclasses.FrozenInstanceError(f"cannot assign to field {name!r}")

    def __delattr__(self, name: str) -> None:
        raise dataclasses.FrozenInstanceError(f"cannot delete field {name!r}")

    def __eq__(self, other: object) -> bool:
        if other.__class__ is not self.__class__:
            return NotImplemented
        assert isinstance(other, StepResult)
        return (self.record, self.actions, self.snapshot, self.verdict) == (
            other.record, other.actions, other.snapshot, other.verdict,
        )  # fmt: skip

    __hash__ = None  # type: ignore[assignment]  # (the record is a dict: as the dataclass was)

    def __reduce__(self) -> tuple[Any, ...]:
        # (copy and pickle, past the frozen __setattr__: the record made in both forms, so the
        # copy reads as this one does without the decision)
        return _restored_step_result, (
            self.record, self.packed, self.actions, self.snapshot, self.verdict,
        )  # fmt: skip

    def __repr__(self) -> str:
        return (
            f"StepResult(record={self.record!r}, actions={self.actions!r}, "
            f"snapshot={self.snapshot!r}, verdict={self.verdict!r})"
        )


# the slots' own setters: past the frozen __setattr__, and a third of object.__setattr__'s cost
# (in _set_step_result's order)
_STEP_FIELDS = ("_record", "actions", "_packed", "snapshot", "verdict", "_decision", "_pack")
_STEP_SLOTS = tuple(StepResult.__dict__[n].__set__ for n in _STEP_FIELDS)
_SET_RECORD, _SET_PACKED = _STEP_SLOTS[0], _STEP_SLOTS[2]


def _set_step_result(
    r: StepResult, record: dict[str, Any] | None, packed: Any, actions: list[PolicyAction],
    snapshot: PerceptionSnapshot, verdict: Verdict, decision: Decision | None,
    pack: Pack | None,
) -> None:  # fmt: skip
    s0, s1, s2, s3, s4, s5, s6 = _STEP_SLOTS
    s0(r, record)
    s1(r, actions)
    s2(r, packed)
    s3(r, snapshot)
    s4(r, verdict)
    s5(r, decision)
    s6(r, pack)


def _restored_step_result(
    record: dict[str, Any], packed: bytes | None, actions: list[PolicyAction],
    snapshot: PerceptionSnapshot, verdict: Verdict,
) -> StepResult:  # fmt: skip
    """A StepResult as :meth:`StepResult.__reduce__` gave it."""
    r: StepResult = object.__new__(StepResult)
    _set_step_result(r, record, packed, actions, snapshot, verdict, None, None)
    return r


def _new_step_result(
    record: dict[str, Any], actions: list[PolicyAction], snapshot: PerceptionSnapshot,
    verdict: Verdict,
) -> StepResult:  # fmt: skip
    """``StepResult(record, actions, snapshot, verdict)``."""
    r: StepResult = object.__new__(StepResult)
    _set_step_result(r, record, None, actions, snapshot, verdict, None, None)
    return r


def _unmade_step_result(d: Decision, pack: Pack) -> StepResult:
    """The StepResult of ``d``, its record made (as the dict or the bytes) when first read."""
    r: StepResult = object.__new__(StepResult)
    _set_step_result(r, None, _NOT_YET, d.actions, d.snapshot, d.verdict, d, pack)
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
    # msgpack-python's default packer, for the record's bytes (one per pipeline: not shared
    # between threads)
    _pack: Pack = field(default_factory=lambda: msgpack.Packer().pack, repr=False, compare=False)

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
        ok = snapshot.ok  # (a property: read once)
        all_problems = problems if type(problems) is tuple else tuple(problems)
        if not ok:
            all_problems = (*all_problems, f"perception: {snapshot.reason}")
        healthy_now = healthy and ok
        verdict = self.solve(snapshot, pose) if ok else _UNKNOWN
        policy = self.policy
        resume_clear = True
        resume_checked = False
        resume_v = policy.resume_velocity_ned_m_s
        # The resume check costs a second solve; the policy only reads it once the threat has
        # been gone for clear_hold_s, so skip it before then.
        if policy.engaged and resume_v is not None and ok and not verdict.threat:
            last_threat_s = policy.last_threat_s
            if last_threat_s is None or now_s - last_threat_s >= policy.clear_hold_s:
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
        engaged = policy.engaged
        if engaged and policy.resume_velocity_ned_m_s is None and pose is not None:
            # the velocity the vehicle flew before we took over: its mission's course
            v = pose.velocity_ned_m_s
            policy.resume_velocity_ned_m_s = (float(v[0]), float(v[1]), float(v[2]))
        elif not engaged:
            policy.resume_velocity_ned_m_s = None
        if clock is not None:
            self.stages.solver_s = clock()
        # (by position, in the fields' order: keywords cost a third more)
        return Decision(
            self.seq, scanner, scan.received_s, now_s, healthy_now, all_problems,
            result.accepted, result.n_points, snapshot, verdict, actions, command, engaged,
            resume_clear if resume_checked else None, policy.mode, pose, len(poses),
        )  # fmt: skip

    def result(self, d: Decision) -> StepResult:
        """The decision with its record (see :meth:`record`), made when first read in the form
        asked for (:class:`StepResult`: the dict the live daemon records, or the msgpack bytes
        replay compares): nothing is made for the form nobody reads. ``d`` must not change
        after this (the record is made from it then)."""
        return _unmade_step_result(d, self._pack)

    @staticmethod
    def record(d: Decision) -> dict[str, Any]:
        """The decision as the JSON-ready /decisions record (replay compares these).

        Its keys, in this order, are also ``_LAYOUT`` + ``_POSE_LAYOUT``'s (what replay's bytes
        form writes): a key added or moved here goes there too (test_daemon_r9_record_msgpack
        compares the two forms byte for byte)."""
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
