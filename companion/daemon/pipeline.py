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
        keep_speed_m_s: float | None = None,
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


@numba.njit(inline="always")
def _round_scaled(x: float, scale: float) -> float:
    """``round(x, nd)`` for ``scale`` = 10**nd (see :func:`_rounded`), NaN when ``x`` is not
    finite, +inf (no finite value rounds to it) when that cannot be promised: a scaled value
    not below ``_SCALED_LIMIT`` in magnitude or within max(``_TIE_MARGIN``, |t| ``_TIE_ULPS``)
    of a half-integer. The one formula of both record kernels."""
    if not np.isfinite(x):
        return np.nan
    t = x * scale
    rt = np.rint(t)
    # (not below the limit: also an overflow to inf)
    if not abs(t) < _SCALED_LIMIT or abs(abs(t - rt) - 0.5) <= max(_TIE_MARGIN, abs(t) * _TIE_ULPS):
        return np.inf
    return rt / scale  # type: ignore[no-any-return]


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
        x = _round_scaled(out[i], scale[i] if i < h else _ROW_SCALE)
        if x != x:
            bad += 1
        elif x == np.inf and i >= soft:
            return -1
        out[i] = x
    return bad


_EMPTY = np.empty(0)
_NO_ROWS = np.empty((0, 3))
_NO_ROWS_6 = np.empty((0, 6))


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


# The record's msgpack bytes written straight from its floats (_record_msgpack_kernel), as
# msgpack.packb gives them for the record ScanPipeline.record builds, with the record's other
# values packed by msgpack itself (one tuple, its items copied in place, in the order the
# layout meets them). Each row of a layout is a key, then what its value comes from: the next
# item of that tuple, the float values[index] (the head, then the vehicle's vectors, then the
# track rows: see _record_msgpack_kernel) or the 3 from there, or the tracks (the tuple's item
# is their ids). Its constant bytes (the map's header, the keys, a 3-array's header) are written
# as one template, so the kernel copies runs of bytes instead of reading a key table.
_P_ITEM, _P_FLOAT, _P_VEC3, _P_TRACKS, _P_SKIP = range(5)
_LAYOUT = (
    ("seq", _P_ITEM, -1), ("scanner", _P_ITEM, -1), ("scan_s", _P_FLOAT, 0),
    ("time_s", _P_FLOAT, 1), ("status", _P_ITEM, -1), ("problems", _P_ITEM, -1),
    ("accepted", _P_ITEM, -1), ("n_points", _P_ITEM, -1), ("tracks", _P_TRACKS, -1),
    ("threat", _P_ITEM, -1), ("feasible", _P_ITEM, -1), ("accel_ned_m_s2", _P_VEC3, 3),
    ("t_cpa_s", _P_FLOAT, 6), ("d_cpa_m", _P_FLOAT, 7), ("d_cpa_new_m", _P_FLOAT, 8),
    ("rotation_deg", _P_FLOAT, 9), ("reason", _P_ITEM, -1), ("command", _P_ITEM, -1),
    ("engaged", _P_ITEM, -1), ("resume_clear", _P_ITEM, -1), ("mode", _P_ITEM, -1),
)  # fmt: skip
_POSE_LAYOUT = (
    ("pose_s", _P_FLOAT, 2), ("poses", _P_ITEM, -1), ("vehicle_ned_m", _P_VEC3, 10),
    ("vehicle_v_ned_m_s", _P_VEC3, 13),
)  # fmt: skip
# the tuple's items (_record_msgpack packs them in this order): the layout's, then the pose
# count, which a record without a pose skips (one tuple for both)
_ITEMS = tuple(k for k, kind, _ in _LAYOUT + _POSE_LAYOUT if kind in (_P_ITEM, _P_TRACKS))
_N_ITEMS = len(_ITEMS)


def _template(
    layout: tuple[tuple[str, int, int], ...],
) -> tuple[NDArray[np.uint8], NDArray[np.int64]]:
    """A layout's constant bytes (the map's header, then per row its key and, for 3 floats,
    the array's header) and its rows (where the constant bytes before its value end, the
    value's kind, its float's index), as the kernel reads them (read-only constants)."""
    tpl = bytearray(msgpack.Packer().pack_map_header(len(layout)))
    rows = []
    for key, kind, src in layout:
        tpl += msgpack.packb(key)
        if kind == _P_VEC3:
            tpl += b"\x93"
        rows.append((len(tpl), kind, src))
    if sum(kind in (_P_ITEM, _P_TRACKS) for _, kind, _ in layout) < _N_ITEMS:
        rows.append((len(tpl), _P_SKIP, -1))  # (the pose count, not in this record)
    program = np.array(rows, np.int64).reshape(-1, 3)
    program.setflags(write=False)
    return np.frombuffer(bytes(tpl), np.uint8), program


_TEMPLATE, _PROGRAM = _template(_LAYOUT)
_TEMPLATE_POSE, _PROGRAM_POSE = _template(_LAYOUT + _POSE_LAYOUT)
# a track's map (its keys in the record's order): the map's header and the id's key, then the
# two vectors' keys and array headers, then the radius' key; where each part ends
_TRACK_PARTS = (
    b"\x84" + msgpack.packb("id"), msgpack.packb("p_rel_ned_m") + b"\x93",
    msgpack.packb("v_obstacle_ned_m_s") + b"\x93", msgpack.packb("radius_m"),
)  # fmt: skip
_TRACK_TEMPLATE = np.frombuffer(b"".join(_TRACK_PARTS), np.uint8)
_T_ID, _T_P, _T_V, _T_R = (int(e) for e in np.cumsum([len(p) for p in _TRACK_PARTS]))


@numba.njit(inline="always")
def _put_bytes(out: NDArray[np.uint8], o: int, src: Any, a: int, b: int) -> int:
    """``src[a:b]`` (bytes or a uint8 array) written at out[o]; the position after them."""
    for q in range(a, b):
        out[o] = src[q]
        o += 1
    return o


@numba.njit(inline="always")
def _put_float(out: NDArray[np.uint8], o: int, x: float, bits: np.uint64) -> int:
    """Write ``x`` (``bits``: its IEEE bits) at out[o] as msgpack writes a Python float (0xCB
    and its 8 bytes, big endian), or None (0xC0) for a NaN (the record's None); the position
    after it."""
    if x != x:
        out[o] = 0xC0
        return o + 1
    out[o] = 0xCB
    out[o + 1] = (bits >> np.uint64(56)) & np.uint64(0xFF)
    out[o + 2] = (bits >> np.uint64(48)) & np.uint64(0xFF)
    out[o + 3] = (bits >> np.uint64(40)) & np.uint64(0xFF)
    out[o + 4] = (bits >> np.uint64(32)) & np.uint64(0xFF)
    out[o + 5] = (bits >> np.uint64(24)) & np.uint64(0xFF)
    out[o + 6] = (bits >> np.uint64(16)) & np.uint64(0xFF)
    out[o + 7] = (bits >> np.uint64(8)) & np.uint64(0xFF)
    out[o + 8] = bits & np.uint64(0xFF)
    return o + 9


@kernel(
    "int64(float64[::1], float64[:], float64[:], float64[:, :], float64[:, :], float64[:], "
    "Bytes(uint8, 1, 'C', readonly=True), boolean, boolean, uint8[::1])"
)
def _record_msgpack_kernel(
    head: F64,
    pos: F64,
    vel: F64,
    rel: F64,
    state: F64,
    r: F64,
    items: bytes,
    with_pose: bool,
    rounded: bool,
    out: NDArray[np.uint8],
) -> int:  # pragma: no cover (compiled; tested against msgpack.packb)
    """The record's msgpack bytes (msgpack-python's default form: the smallest headers, floats
    as 0xcb and their 8 big-endian bytes, None as nil) from its floats and ``items``, written
    to ``out[:n]``; returns n (> 0: a record is never empty).

    (Into the caller's buffer, a count returned: boxing a new array as the result cost more
    than the rest of the call.) When ``out`` is shorter than the most the record can take, it
    returns -m (m: that room, > 0) before writing anything: call again with m bytes or more.

    The floats: ``head``, the ``_HEAD`` values at ``_HEAD_SCALE``'s decimals; the vehicle's
    position ``pos`` and velocity ``vel`` (``with_pose``: 3 each, the layout with the pose's
    keys; else none, without); per track row k, p_rel_ned_m ``rel[k, 0:3]``, v_obstacle_ned_m_s
    ``state[k, 3:6]`` (a snapshot's (k, 6) rows as they are: no views made in Python) and
    radius_m ``r[k]``, at 4 decimals. Each is rounded as Python's ``round(x, nd)`` (see
    :func:`_rounded`; NaN where not finite: None), unless ``rounded`` (then written as given,
    NaN as None). ``items``: the msgpack array of the tuple :func:`_record_msgpack` packs (the
    ``_ITEMS``), copied in place, the tracks' ids each into its track's map.

    0 (none: ``out`` then holds nothing of use) when the rounding declines a value (the
    caller then rounds the stamps by round() and calls again with ``rounded``), the shapes do
    not fit, or ``items`` is not such an array (another count, the ids not one per row, an item
    :func:`_msgpack_item_end_kernel` does not read, bytes left over)."""
    n, k = pos.shape[0], r.shape[0]
    none = 0
    if (
        head.shape[0] != _HEAD
        or vel.shape[0] != n
        or n != (3 if with_pose else 0)
        or rel.shape[0] != k
        or state.shape[0] != k
        or rel.shape[1] < 3
        or state.shape[1] < 6
    ):
        return none
    # the floats in the order their indices count (the head, the vehicle's, the rows)
    rows_start = _HEAD + 2 * n
    n_values = rows_start + _TRACK_VALUES * k
    values = np.empty(n_values)
    for i in range(_HEAD):
        values[i] = head[i]
    for i in range(n):
        values[_HEAD + i] = pos[i]
        values[_HEAD + n + i] = vel[i]
    v = rows_start
    for j in range(k):
        for c in range(3):
            values[v + c] = rel[j, c]
            values[v + 3 + c] = state[j, 3 + c]
        values[v + 6] = r[j]
        v += _TRACK_VALUES
    if not rounded:
        for i in range(n_values):
            x = _round_scaled(values[i], _HEAD_SCALE[i] if i < _HEAD else _ROW_SCALE)
            if x == np.inf:
                return none
            values[i] = x
    bits = values.view(np.uint64)
    n_in = len(items)
    if n_in == 0:
        return none
    h = items[0]
    if 0x90 <= h <= 0x9F:
        count = np.int64(h & 0x0F)
        q = 1
    elif h == 0xDC and n_in >= 3:
        count = (np.int64(items[1]) << 8) | np.int64(items[2])
        q = 3
    else:
        return none
    if count != _N_ITEMS:
        return none
    if with_pose:
        template, program = _TEMPLATE_POSE, _PROGRAM_POSE
    else:
        template, program = _TEMPLATE, _PROGRAM
    # room for every byte it can write: the template once, a track's k times, each item once,
    # each float as 9 bytes (no write below is checked against it: out must hold it all)
    room: int = template.shape[0] + k * _TRACK_TEMPLATE.shape[0] + n_in + 9 * n_values
    if out.shape[0] < room:
        return -room
    o = 0
    c = 0  # the template's bytes written
    for row in range(program.shape[0]):
        end, kind, src = program[row, 0], program[row, 1], program[row, 2]
        o = _put_bytes(out, o, template, c, end)
        c = end
        if kind in (_P_ITEM, _P_SKIP):
            e = _msgpack_item_end_kernel(items, q)
            if e < 0:
                return none
            if kind == _P_ITEM:
                o = _put_bytes(out, o, items, q, e)
            q = e
        elif kind == _P_FLOAT:
            o = _put_float(out, o, values[src], bits[src])
        elif kind == _P_VEC3:
            for z in range(src, src + 3):
                o = _put_float(out, o, values[z], bits[z])
        else:  # the tracks: the ids' array header (k of them), then each track's map
            if q >= n_in:
                return none
            h = items[q]
            if 0x90 <= h <= 0x9F:
                ids, e = np.int64(h & 0x0F), q + 1
            elif h == 0xDC and q + 2 < n_in:
                ids, e = (np.int64(items[q + 1]) << 8) | np.int64(items[q + 2]), q + 3
            else:
                return none
            if ids != k:
                return none
            o = _put_bytes(out, o, items, q, e)
            q = e
            v = rows_start
            for _ in range(k):
                e = _msgpack_item_end_kernel(items, q)
                if e < 0:
                    return none
                o = _put_bytes(out, o, _TRACK_TEMPLATE, 0, _T_ID)
                o = _put_bytes(out, o, items, q, e)
                q = e
                o = _put_bytes(out, o, _TRACK_TEMPLATE, _T_ID, _T_P)
                for z in range(v, v + 3):
                    o = _put_float(out, o, values[z], bits[z])
                o = _put_bytes(out, o, _TRACK_TEMPLATE, _T_P, _T_V)
                for z in range(v + 3, v + 6):
                    o = _put_float(out, o, values[z], bits[z])
                o = _put_bytes(out, o, _TRACK_TEMPLATE, _T_V, _T_R)
                o = _put_float(out, o, values[v + 6], bits[v + 6])
                v += _TRACK_VALUES
    if q != n_in:
        return none
    return o


Pack = Callable[[Any], bytes]


def _record_msgpack(d: Decision, pack: Pack) -> bytes | None:
    """``msgpack.packb(ScanPipeline.record(d))`` (``pack``: a default msgpack Packer's) built
    without the record: its floats rounded as :func:`_rounded_rows` rounds them and its other
    values packed by ``pack`` as one tuple, written together (:func:`_record_msgpack_kernel`;
    when it declines a stamp, again from the floats rounded step by step). None when the
    one-pass rounding declines (the per-value form gives the record then) or msgpack cannot
    pack a value (as it could not pack the record): build the record as a dict then."""
    tracks = d.snapshot.tracks
    if type(tracks) is StackedTracks and tracks.track_ids:  # (perception's rows as they are)
        ids, rel, state, radius = (
            tracks.track_ids, tracks.rel_ned, tracks.state_ned, tracks.radius_m,
        )  # fmt: skip
        r = radius if isinstance(radius, np.ndarray) else np.asarray(radius, dtype=np.float64)
    elif not tracks:  # (no tracks: no rows to make)
        ids, rel, state, r = [], _NO_ROWS_6, _NO_ROWS_6, _EMPTY
    else:
        rows = _track_arrays(tracks)
        if rows is None:
            return None
        ids, p, v, r = rows
        rel, state = np.empty((len(ids), 6)), np.empty((len(ids), 6))
        rel[:, 0:3] = p
        state[:, 3:6] = v
    verdict, pose = d.verdict, d.pose
    if pose is None:
        pos = vel = _EMPTY
    else:
        # (the arrays as they are: the kernel takes float64 3-vectors only, a TypeError or no
        # bytes otherwise, the dict form then; others as the per-value form reads them)
        pos, vel = pose.position_ned_m, pose.velocity_ned_m_s
        if type(pos) is not np.ndarray or type(vel) is not np.ndarray:
            got_pos, got_vel = _pose_vector(pos), _pose_vector(vel)
            if got_pos is None or got_vel is None:
                return None
            pos, vel = got_pos, got_vel
    # (a tuple as a rule; an array's items as Python floats)
    accel: Sequence[float] = verdict.accel_ned_m_s2
    if type(accel) is not tuple:
        accel = _floats(accel)
    try:
        if len(accel) != 3:
            return None
        # (_ITEMS, in order; msgpack packs a tuple as the list the record holds: problems)
        items = pack((
            d.seq, d.scanner, "ok" if d.healthy else "unknown", d.problems, d.accepted,
            d.n_points, ids, verdict.threat, verdict.feasible, verdict.reason, d.command,
            d.engaged, d.resume_clear, d.mode, d.n_poses,
        ))  # fmt: skip
        # (None, here: no pose stamp, or a verdict value not known, becomes NaN, then None)
        head = np.array(
            [d.scan_s, d.now_s, None if pose is None else pose.time_s, *accel, verdict.t_cpa_s,
             verdict.d_cpa_m, verdict.d_cpa_new_m, verdict.rotation_deg], dtype=np.float64,
        )  # fmt: skip
        # (a radius column not of float64, rows not of the kernel's types: a TypeError, the
        # dict form then; _record_bytes, inlined: once a scan)
        buffers = _RECORD_BUFFERS
        try:  # (_take_buffer, inlined: once a scan)
            buf = buffers.pop()
        except IndexError:
            buf = np.empty(_RECORD_BUFFER_BYTES, np.uint8)
        size = _record_msgpack_kernel(
            head, pos, vel, rel, state, r, items, pose is not None, False, buf
        )
        if size > 0:
            data = buf[:size].tobytes()
            buffers.append(buf)
            return data
        buffers.append(buf)
        if size < 0:  # (more tracks than the buffer has room for)
            grown = _record_bytes(head, pos, vel, rel, state, r, items, pose is not None, False)
            if grown is not None:
                return grown
    except (TypeError, ValueError, OverflowError):
        # what msgpack cannot pack (as it could not pack the record; UnicodeEncodeError is a
        # ValueError), not numbers, arrays not of the kernel's types
        return None
    # step by step: the stamps the kernel declined rounded by round(), or declined for good
    got = _rounded_rows(d, pos, vel)
    if got is None:
        return None
    out = got[0]
    n = pos.shape[0]
    rows_rounded = out[_HEAD + 2 * n :].reshape(-1, _TRACK_VALUES)  # (p, v, r: 7 a row)
    return _record_bytes(
        out[:_HEAD], out[_HEAD : _HEAD + n], out[_HEAD + n : _HEAD + 2 * n], rows_rounded,
        rows_rounded, rows_rounded[:, 6], items, pose is not None, True,
    )  # fmt: skip


# _record_msgpack_kernel's output buffers, reused: each taken off this list for a call and put
# back after its bytes are copied out (a list's pop and append are atomic, so no two threads
# ever write one buffer; one lost to an exception is simply made anew)
_RECORD_BUFFERS: list[NDArray[np.uint8]] = []
_RECORD_BUFFER_BYTES = 4096  # (a record of ten tracks takes ~1.5 kB)


def _take_buffer(buffers: list[NDArray[np.uint8]]) -> NDArray[np.uint8]:
    """A buffer off ``buffers``, or a new one when it is empty. (The pop itself is the test:
    checking the list first and then popping would be two steps, a race where threads run at
    once, as on a free-threaded build.)"""
    try:
        return buffers.pop()
    except IndexError:
        return np.empty(_RECORD_BUFFER_BYTES, np.uint8)


def _record_bytes(
    head: F64, pos: F64, vel: F64, rel: F64, state: F64, r: F64, items: bytes, with_pose: bool,
    rounded: bool,
) -> bytes | None:  # fmt: skip
    """:func:`_record_msgpack_kernel`'s bytes (None: declined), in a buffer of
    ``_RECORD_BUFFERS`` or, when it asks for more room, in one as large as it asks (which is
    then kept for the next records)."""
    buffers = _RECORD_BUFFERS
    buf = _take_buffer(buffers)
    size = _record_msgpack_kernel(head, pos, vel, rel, state, r, items, with_pose, rounded, buf)
    if size < 0:
        buf = np.empty(-size, np.uint8)
        size = _record_msgpack_kernel(head, pos, vel, rel, state, r, items, with_pose, rounded, buf)
    data = buf[:size].tobytes() if size > 0 else None
    buffers.append(buf)
    return data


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
    s0, s1, s2, s3, s4, s5, s6 = _STEP_SLOTS  # (_set_step_result's, inlined: once a scan)
    s0(r, None)
    s1(r, d.actions)
    s2(r, _NOT_YET)
    s3(r, d.snapshot)
    s4(r, d.verdict)
    s5(r, d)
    s6(r, pack)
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
        policy = self.policy
        resume_v = policy.resume_velocity_ned_m_s
        keep_speed = None
        if policy.engaged and resume_v is not None:
            # in control: the speed flown before the takeover is kept (drag would take it)
            rx, ry, rz = resume_v
            keep_speed = math.sqrt(rx * rx + ry * ry + rz * rz)
        verdict = self.solve(snapshot, pose, None, keep_speed) if ok else _UNKNOWN
        resume_clear = True
        resume_checked = False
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
