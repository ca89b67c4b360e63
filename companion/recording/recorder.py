"""Crash-safe MCAP recording of every byte in and out and every decision.

Small chunks, closed and written out at least every ``flush_interval_s`` (default 0.5 s): a
process killed with SIGKILL loses at most the chunk in progress, and every chunk already written
is complete and CRC-checked, so :func:`companion.recording.reader.read_recording` recovers it
(the file simply lacks its summary section; standard MCAP tools call such a file "unindexed" and
can re-index it with ``mcap recover``).

The recorder does no I/O of its own besides the file: callers hand it bytes and the companion-
clock time (seconds) at which they crossed the wire, and call :meth:`Recorder.tick` now and then
(the daemon does so from a task; the --fast simulator from its loop).

Keeping it off the scan -> setpoint path: raw bytes (:meth:`Recorder.raw`) are queued and written
just before the next message of any other kind, at a tick or at close (the file order is the call
order, which is what replay relies on: a scan's bytes always precede its decision); a chunk is
closed and compressed only in :meth:`Recorder.tick`, which the daemon calls right after each scan
(``idle=True``: the moment the next scan is furthest away) and from its timer. The writer's own
size limit is a backstop at ``CHUNK_BACKSTOP`` times the chunk size for callers that never tick.
"""

from __future__ import annotations

import json
import logging
import math
import os
import re
import struct
from collections.abc import Callable, Mapping, Sequence
from dataclasses import fields
from pathlib import Path
from typing import IO, Any

import numpy as np
import orjson
from numpy.typing import NDArray

from companion.errors import RecordingError
from companion.jit import kernel
from companion.recording import topics
from companion.recording.jsonnum import _scan_number_kernel, decimal_to_double
from companion.recording.mcap_writer import McapWriter
from companion.recording.reader import OUR_LIBRARY
from companion.types import PoseSample

log = logging.getLogger(__name__)

_DECISION_SCHEMA = {
    "title": "selfprotect decision",
    "description": "What the service decided for one scan",
    "type": "object",
    "properties": {
        "time_s": {"type": "number", "description": "companion clock, scan arrival"},
        "scanner": {"type": "string"},
        "seq": {"type": "integer", "description": "scan number in this run"},
        "status": {"type": "string", "description": "ok, or why the picture is unknown"},
        "threat": {"type": "boolean"},
        "feasible": {"type": "boolean"},
        "accel_ned_m_s2": {"type": "array", "items": {"type": "number"}},
        "command": {"type": "string", "description": "what was sent: none, accel, hold, hand_back"},
    },
    "additionalProperties": True,
}
_EVENT_SCHEMA = {
    "title": "selfprotect event",
    "type": "object",
    "properties": {
        "time_s": {"type": "number"},
        "kind": {"type": "string"},
        "text": {"type": "string"},
    },
    "additionalProperties": True,
}
_POSE_SCHEMA = {
    "title": "selfprotect pose",
    "description": "A vehicle pose sample as the live link held it (companion.types.PoseSample)",
    "type": "object",
    "properties": {
        "time_s": {"type": "number", "description": "companion clock, telemetry arrival"},
        "position_ned_m": {"type": "array", "items": {"type": "number"}},
        "velocity_ned_m_s": {"type": "array", "items": {"type": "number"}},
        "roll_rad": {"type": "number"},
        "pitch_rad": {"type": "number"},
        "yaw_rad": {"type": "number"},
    },
    "required": [
        "time_s",
        "position_ned_m",
        "velocity_ned_m_s",
        "roll_rad",
        "pitch_rad",
        "yaw_rad",
    ],
}
_TIMERS_SCHEMA = {
    "title": "selfprotect timers",
    "description": (
        "When the MAVLink link's timer ran since the last such message, and the daemon's tick "
        "that wrote it (null: written at the stop, not by a tick): replay runs both at these "
        "times"
    ),
    "type": "object",
    "properties": {
        "poll_s": {
            "type": "array",
            "items": {"type": "number"},
            "description": "companion clock, each run of the link's timer",
        },
        "tick_s": {"type": ["number", "null"], "description": "companion clock, the tick"},
    },
    "required": ["poll_s", "tick_s"],
}
_JSON_SCHEMAS: dict[str, dict[str, Any]] = {
    topics.DECISIONS: _DECISION_SCHEMA,
    topics.EVENTS: _EVENT_SCHEMA,
    topics.POSES: _POSE_SCHEMA,
    topics.TIMERS: _TIMERS_SCHEMA,
}


def pose_to_record(sample: PoseSample) -> dict[str, Any]:
    """A pose sample as the /poses JSON object (floats round-trip exactly through JSON)."""
    return {
        "time_s": float(sample.time_s),
        "position_ned_m": [float(x) for x in sample.position_ned_m],
        "velocity_ned_m_s": [float(x) for x in sample.velocity_ned_m_s],
        "roll_rad": float(sample.roll_rad),
        "pitch_rad": float(sample.pitch_rad),
        "yaw_rad": float(sample.yaw_rad),
    }


_POSE_JSON = (
    '{"time_s":%r,"position_ned_m":[%r,%r,%r],"velocity_ned_m_s":[%r,%r,%r],'
    '"roll_rad":%r,"pitch_rad":%r,"yaw_rad":%r}'
)


def pose_json(sample: PoseSample) -> bytes:
    """``json.dumps(pose_to_record(sample))`` (compact), byte for byte, without the encoder's
    per-call set-up (one pose arrives with every telemetry message); ValueError on a non-finite
    value, as the encoder raises."""
    values = (
        float(sample.time_s),
        *np.asarray(sample.position_ned_m, dtype=np.float64).tolist(),
        *np.asarray(sample.velocity_ned_m_s, dtype=np.float64).tolist(),
        float(sample.roll_rad),
        float(sample.pitch_rad),
        float(sample.yaw_rad),
    )
    if len(values) != 10 or not all(map(math.isfinite, values)):
        # the generic path: its own error for NaN, any shape
        return json.dumps(pose_to_record(sample), separators=(",", ":"), allow_nan=False).encode()
    return (_POSE_JSON % values).encode()  # %r of a float is what json writes for it


def _same_pose(a: PoseSample, b: PoseSample) -> bool:
    return a is b or (
        a.time_s == b.time_s
        and (a.roll_rad, a.pitch_rad, a.yaw_rad) == (b.roll_rad, b.pitch_rad, b.yaw_rad)
        and bool(np.array_equal(a.position_ned_m, b.position_ned_m))
        and bool(np.array_equal(a.velocity_ned_m_s, b.velocity_ned_m_s))
    )


def pose_from_record(obj: Mapping[str, Any]) -> PoseSample:
    """Inverse of :func:`pose_to_record` (RecordingError on a malformed object)."""
    try:
        return PoseSample(
            time_s=float(obj["time_s"]),
            position_ned_m=np.array(obj["position_ned_m"], dtype=np.float64).reshape(3),
            velocity_ned_m_s=np.array(obj["velocity_ned_m_s"], dtype=np.float64).reshape(3),
            roll_rad=float(obj["roll_rad"]),
            pitch_rad=float(obj["pitch_rad"]),
            yaw_rad=float(obj["yaw_rad"]),
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise RecordingError(f"malformed /poses record {repr(obj)[:200]}: {exc}") from exc


# a JSON number with a fraction or an exponent (which json reads as a float, by ``float``); an
# integer (json reads an int: "-0" is 0, not -0.0) goes the decoder's way
_NUM = rb"(-?(?:0|[1-9][0-9]*)(?:\.[0-9]+(?:[eE][-+]?[0-9]+)?|[eE][-+]?[0-9]+))"
_POSE_RE = re.compile(
    rb'\{"time_s":%s,"position_ned_m":\[%s,%s,%s\],"velocity_ned_m_s":\[%s,%s,%s\],'
    rb'"roll_rad":%s,"pitch_rad":%s,"yaw_rad":%s\}' % ((_NUM,) * 10)
)


def pose_from_json(data: bytes) -> PoseSample:
    """``pose_from_record(json.loads(data))`` for a /poses payload, the same sample: the layout
    :func:`pose_json` writes is matched directly (its numbers in JSON's own grammar, read by
    ``float`` as the JSON decoder reads them); anything else goes through the JSON decoder and
    :func:`pose_from_record`, as before."""
    m = _POSE_RE.fullmatch(data)
    if m is None:
        try:
            obj = json.loads(data)
        except (ValueError, RecursionError) as exc:  # (UnicodeDecodeError is a ValueError)
            raise RecordingError(f"a /poses record that is not JSON ({exc})") from exc
        return pose_from_record(obj)
    v = list(map(float, m.groups()))
    # position and velocity: two halves of one array (one allocation, not two)
    pv = np.array(v[1:7], dtype=np.float64)
    return PoseSample(v[0], pv[0:3], pv[3:6], v[7], v[8], v[9])  # positional: cheaper


# The literal pieces of :func:`pose_json`'s layout around its ten numbers, as one byte array and
# each piece's end in it (what _pose_numbers_kernel matches a payload against).
_POSE_PIECES = [piece.encode() for piece in _POSE_JSON.split("%r")]
_PIECE_BYTES = np.frombuffer(b"".join(_POSE_PIECES), np.uint8)
_PIECE_ENDS = np.cumsum([len(piece) for piece in _POSE_PIECES]).astype(np.int64)


# 10**0 .. 10**22: every one exact in float64 (5**22 < 2**53), from exact integers
_EXACT_POWERS_OF_TEN = np.array([float(10**i) for i in range(23)])


@kernel(
    "int64(Array(uint8, 1, 'C', readonly=True), int64[:], Array(uint8, 1, 'C', readonly=True), "
    "int64[:], float64[:], float64[:], boolean[:], uint8[:], boolean[:])"
)
def _pose_numbers_kernel(
    text: NDArray[np.uint8],
    ends: NDArray[np.int64],
    pieces: NDArray[np.uint8],
    piece_ends: NDArray[np.int64],
    powers: NDArray[np.float64],
    values: NDArray[np.float64],
    exact: NDArray[np.bool_],
    numbers: NDArray[np.uint8],
    taken: NDArray[np.bool_],
) -> int:  # pragma: no cover (compiled; tested against _POSE_RE and float())
    """Which of the payloads ``text`` holds back to back (payload i ends at ``ends[i]``) have
    exactly :func:`pose_json`'s layout: the literal ``pieces`` (piece j ends at
    ``piece_ends[j]``) with a JSON number between each two, one with a fraction or an exponent
    (``_NUM``: what the JSON decoder reads as a float). ``taken[i]`` says so.

    The numbers of the taken payloads, in order, go into ``values``. One whose digits make an
    integer M <= 2**53 and whose decimal exponent E is within +-22 is M * 10**E or M / 10**-E
    (``powers``): one IEEE operation on two exact operands, so the correctly rounded value of
    the decimal, which is what ``float`` returns (Clinger's fast path); one of at most 18
    digits otherwise (the 17 of a float's repr, a third of a pose's numbers) is
    :func:`~companion.recording.jsonnum.decimal_to_double`'s, also the correctly rounded value,
    where it promises it; ``exact`` marks those. Every other number is copied into
    ``numbers``, each followed by a space, for ``float`` (np.fromstring) to read; returns the
    bytes written (never more than ``text`` holds: a piece follows every number)."""
    n_out = 0
    n_values = 0
    start = 0
    n_pieces = piece_ends.shape[0]
    for i in range(ends.shape[0]):
        end = ends[i]
        pos = start
        mark_out, mark_values = n_out, n_values
        good = True
        p0 = 0
        for j in range(n_pieces):
            size = piece_ends[j] - p0
            if end - pos < size:
                good = False
                break
            for q in range(size):
                if text[pos + q] != pieces[p0 + q]:
                    good = False
                    break
            if not good:
                break
            pos += size
            p0 = piece_ends[j]
            if j == n_pieces - 1:
                break
            # -?(0|[1-9][0-9]*)(\.[0-9]+([eE][-+]?[0-9]+)?|[eE][-+]?[0-9]+), and its value
            first = pos
            pos, good, negative, mantissa, significant, shift, exponent, fraction_or_exponent = (
                _scan_number_kernel(text, pos, end)
            )
            if not good:
                break
            if not fraction_or_exponent:
                good = False
                break
            e10 = exponent - shift
            if significant < 18 and mantissa <= 9007199254740992 and -22 <= e10 <= 22:  # 2**53
                v = float(mantissa) * powers[e10] if e10 >= 0 else float(mantissa) / powers[-e10]
            elif significant <= 18:  # (every digit in the mantissa: 17 of them, as a rule)
                v = decimal_to_double(mantissa, e10)
            else:
                v = np.nan
            if v == v:
                values[n_values] = -v if negative else v
                exact[n_values] = True
            else:
                exact[n_values] = False
                for q in range(first, pos):
                    numbers[n_out] = text[q]
                    n_out += 1
                numbers[n_out] = 32  # space
                n_out += 1
            n_values += 1
        good = good and pos == end
        taken[i] = good
        if not good:
            n_out, n_values = mark_out, mark_values
        start = end
    return n_out


class PoseBatch(list[PoseSample | None]):
    """What :func:`poses_from_json` returns: the samples (a list), and in ``rows`` each taken
    one's :func:`~companion.autopilot.state.pose_row` as the float64 row it was read into (a
    view; None where the sample is None): the same ten values, not made again."""

    __slots__ = ("rows",)
    rows: list[NDArray[np.float64] | None]


def poses_from_json(payloads: Sequence[bytes]) -> PoseBatch:
    """:func:`pose_from_json` of many /poses payloads at once (replay reads ~2.5 a scan): the
    same samples, or None for a payload this batch path does not take (call
    :func:`pose_from_json` on that one: it reads any layout, and raises where it is malformed,
    so the error comes where the payload is used).

    A payload is taken when it has exactly :func:`pose_json`'s layout (what every selfprotect
    recording holds): one compiled pass over all of them checks the layout and JSON's number
    grammar and gathers the numbers; ``np.fromstring`` then reads them all at once with
    ``PyOS_string_to_double``, the function ``float`` (and so the JSON decoder) reads a number
    with: the same values. The ten numbers of every taken payload are one row of one array; the
    samples' vectors are views of its rows (one allocation a batch instead of one a sample)."""
    k = len(payloads)
    out = PoseBatch([None] * k)
    out.rows = [None] * k
    if not k:
        return out
    text = np.frombuffer(b"".join(payloads), np.uint8)
    ends = np.cumsum(np.fromiter(map(len, payloads), np.int64, k))
    values = np.empty(10 * k, np.float64)
    exact = np.empty(10 * k, np.bool_)
    numbers = np.empty(text.shape[0], np.uint8)
    taken = np.empty(k, np.bool_)
    size = _pose_numbers_kernel(
        text, ends, _PIECE_BYTES, _PIECE_ENDS, _EXACT_POWERS_OF_TEN, values, exact, numbers, taken
    )
    idx = np.flatnonzero(taken).tolist()
    if not idx:
        return out
    values, exact = values[: 10 * len(idx)], exact[: 10 * len(idx)]
    rest = np.flatnonzero(~exact)
    if rest.shape[0]:  # (np.fromstring of nothing but spaces is not empty: only called so)
        read = np.fromstring(numbers[:size].tobytes(), np.float64, sep=" ")
        if read.shape[0] != rest.shape[0]:  # cannot happen (each was written for it)
            return out
        values[rest] = read
    rows = values.reshape(-1, 10)
    t, roll, pitch, yaw = rows[:, [0, 7, 8, 9]].T.tolist()
    # PoseSample(...) of each, positionally, through its slots' setters (half the cost)
    new = object.__new__
    # (the rows' columns are pose_row's: time, position, velocity, roll, pitch, yaw)
    row_of = out.rows
    for i, time_s, p, v, r, pi, y, row in zip(
        idx, t, list(rows[:, 1:4]), list(rows[:, 4:7]), roll, pitch, yaw, list(rows), strict=True
    ):
        row_of[i] = row
        sample = new(PoseSample)
        _set_time_s(sample, time_s)
        _set_position(sample, p)
        _set_velocity(sample, v)
        _set_roll(sample, r)
        _set_pitch(sample, pi)
        _set_yaw(sample, y)
        out[i] = sample
    return out


_POSE_FIELDS = ("time_s", "position_ned_m", "velocity_ned_m_s", "roll_rad", "pitch_rad", "yaw_rad")
if hasattr(PoseSample, "__post_init__"):  # the setters would skip its checks
    raise ImportError("poses_from_json builds PoseSample without its __post_init__")
if tuple(f.name for f in fields(PoseSample)) != _POSE_FIELDS:  # the setters would mix them up
    raise ImportError(f"poses_from_json expects PoseSample's fields {_POSE_FIELDS}")
_set_time_s, _set_position, _set_velocity, _set_roll, _set_pitch, _set_yaw = (
    PoseSample.__dict__[name].__set__ for name in _POSE_FIELDS
)


_CAN_HEADER = struct.Struct("<IB")  # arbitration id, flags (bit 0: extended id)
CAN_HEADER_BYTES = _CAN_HEADER.size
"""A recorded CAN frame's bytes before its data (:func:`encode_can_frame`)."""


def encode_can_frame(arbitration_id: int, data: bytes, *, is_extended_id: bool) -> bytes:
    """The recording's layout of one CAN frame: u32 LE id, u8 flags (bit 0 extended), data."""
    return _CAN_HEADER.pack(arbitration_id, 1 if is_extended_id else 0) + bytes(data)


def decode_can_frame(payload: bytes) -> tuple[int, bool, bytes]:
    """Inverse of :func:`encode_can_frame`: (arbitration id, extended, data)."""
    if len(payload) < _CAN_HEADER.size:
        raise RecordingError(f"CAN frame record too short ({len(payload)} bytes)")
    arbitration_id, flags = _CAN_HEADER.unpack_from(payload)
    return arbitration_id, bool(flags & 1), payload[_CAN_HEADER.size :]


CHUNK_BACKSTOP = 4
"""The MCAP writer closes a chunk by itself only beyond this many times ``chunk_size_bytes``."""
IDLE_FLUSH_FRACTION = 0.8
"""At an idle tick (right after a scan) a chunk is closed once this much of the flush interval
has passed, so that while scans flow the timer's tick (at the full interval) finds nothing to do
and a flush never lands in the middle of a scan."""
MAX_PENDING_RAW = 256  # raw messages queued at most before they are written anyway
_MESSAGE_OVERHEAD_BYTES = 31  # an MCAP message record's header, for the chunk size estimate


def _ns(time_s: float) -> int:
    # MCAP times are unsigned: a clock that starts below zero (a test's) is clamped, not wrapped.
    return max(0, round(time_s * 1e9))


class Recorder:
    """Writes one MCAP file. Not thread-safe: call it from the event loop only."""

    def __init__(
        self,
        output: str | Path | IO[bytes],
        *,
        clock: Callable[[], float],
        chunk_size_bytes: int = 65536,
        flush_interval_s: float = 0.5,
        compression: str = "zstd",
        metadata: Mapping[str, str] | None = None,
    ) -> None:
        self._clock = clock
        self._owns_file = not hasattr(output, "write")
        self.path: Path | None = None
        if self._owns_file:
            self.path = Path(str(output))
            try:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                self._file: IO[bytes] = open(self.path, "wb")  # noqa: SIM115 (closed in close())
            except OSError as exc:
                raise RecordingError(
                    f"cannot create recording {self.path}: {exc.strerror or exc} "
                    "(check recording.dir exists and is writable by the service user)"
                ) from exc
        else:
            self._file = output  # type: ignore[assignment]
        self._chunk_size = chunk_size_bytes
        self._writer = McapWriter(
            self._file, chunk_size=CHUNK_BACKSTOP * chunk_size_bytes, zstd=compression == "zstd"
        )
        self._writer.start(profile="", library=OUR_LIBRARY)
        self._channels: dict[str, int] = {}
        self._flush_interval_s = flush_interval_s
        self._last_flush_s = clock()
        self._sequence = 0
        self._closed = False
        self._last_pose: PoseSample | None = None
        self._pending_raw: list[tuple[str, bytes, float]] = []
        self._chunk_bytes = 0  # in the chunk in progress (estimate)
        self.messages = 0
        self.bytes_recorded = 0
        if metadata:
            self._writer.add_metadata("selfprotect", dict(metadata))
        self._flush()

    # -- channels --------------------------------------------------------------------------------
    def _channel(self, topic: str) -> int:
        channel_id = self._channels.get(topic)
        if channel_id is not None:
            return channel_id
        if topic in _JSON_SCHEMAS:
            schema_id = self._writer.register_schema(
                name=_JSON_SCHEMAS[topic]["title"],
                encoding="jsonschema",
                data=json.dumps(_JSON_SCHEMAS[topic]).encode(),
            )
            channel_id = self._writer.register_channel(topic, "json", schema_id)
        elif topic == topics.ENCODER_FRAMES:
            channel_id = self._writer.register_channel(topic, topics.CAN_ENCODING, 0)
        else:
            channel_id = self._writer.register_channel(topic, topics.RAW_ENCODING, 0)
        self._channels[topic] = channel_id
        return channel_id

    # -- writing ---------------------------------------------------------------------------------
    def _add(self, topic: str, payload: bytes, time_s: float) -> None:
        if self._closed:
            return
        if self._pending_raw:
            self._write_pending_raw()
        self._write(topic, payload, time_s)

    def _write_pending_raw(self) -> None:
        pending, self._pending_raw = self._pending_raw, []
        for topic, data, time_s in pending:
            self._write(topic, data, time_s)

    def _write(self, topic: str, payload: bytes, time_s: float) -> None:
        t_ns = _ns(time_s)
        self._sequence += 1
        try:
            self._writer.add_message(self._channel(topic), t_ns, payload, self._sequence)
        except OSError as exc:
            raise RecordingError(f"writing the recording failed: {exc}") from exc
        self.messages += 1
        self.bytes_recorded += len(payload)
        self._chunk_bytes += len(payload) + _MESSAGE_OVERHEAD_BYTES

    def raw(self, topic: str, data: bytes, time_s: float) -> None:
        """Record bytes that crossed a wire at companion time ``time_s`` (queued: written before
        the next message of another kind, at the next tick or at close, in call order)."""
        if data and not self._closed:
            self._pending_raw.append((topic, bytes(data), time_s))
            if len(self._pending_raw) >= MAX_PENDING_RAW:
                self._write_pending_raw()

    def can_frame(
        self, arbitration_id: int, data: bytes, time_s: float, *, is_extended_id: bool = False
    ) -> None:
        """Record one CAN frame from the tilt encoder."""
        payload = encode_can_frame(arbitration_id, data, is_extended_id=is_extended_id)
        self._add(topics.ENCODER_FRAMES, payload, time_s)

    def json(self, topic: str, obj: Mapping[str, Any], time_s: float) -> None:
        """Record a decision or an event (a JSON object): a decision, one a scan, by
        :func:`decision_payload`; anything else by the standard encoder (compact, and a NaN
        raises ValueError: JSON has none)."""
        if topic == topics.DECISIONS:
            payload = decision_payload(obj)
        else:
            # (json.dumps(obj, separators=(",", ":"), allow_nan=False, default=_plain), its
            # encoder built once: dumps builds one a call)
            payload = _JSON_ENCODER.encode(obj).encode()
        self.json_bytes(topic, payload, time_s)

    def json_bytes(self, topic: str, payload: bytes, time_s: float) -> None:
        """Record a JSON object already encoded (compact UTF-8); every JSON message, :meth:`json`
        and :meth:`poses` included, is written through here."""
        self._add(topic, payload, time_s)

    def poses(self, samples: Sequence[PoseSample], time_s: float) -> int:
        """Record the samples of ``samples`` (a pose history, oldest first) not yet recorded, at
        companion time ``time_s``; returns how many. Call it before each scan is processed and
        on each tick, with the link's history: replay then holds exactly the poses the live
        pipeline was given, whatever the link backend. (Successive samples may share a time:
        a pose is stamped with its older half, so "new" means after the last one recorded.)"""
        last = self._last_pose
        start = len(samples)
        while start > 0:
            s = samples[start - 1]
            if last is not None and (s.time_s < last.time_s or _same_pose(s, last)):
                break
            start -= 1
        for sample in samples[start:]:
            self.json_bytes(topics.POSES, pose_json(sample), time_s)
        if start < len(samples):
            self._last_pose = samples[-1]
        return len(samples) - start

    def timers(self, poll_s: Sequence[float], tick_s: float | None, time_s: float) -> None:
        """Record when the link's timer ran (``poll_s``, since the last call) and the tick that
        records them (``tick_s``; None at the stop), at companion time ``time_s``."""
        self.json(topics.TIMERS, {"poll_s": list(poll_s), "tick_s": tick_s}, time_s)

    # -- durability ------------------------------------------------------------------------------
    def _flush(self) -> None:
        try:
            self._writer.flush()
        except OSError as exc:
            raise RecordingError(f"flushing the recording failed: {exc}") from exc
        self._chunk_bytes = 0

    def tick(self, now_s: float | None = None, *, idle: bool = False) -> None:
        """Write queued raw bytes; close the chunk in progress and write it out when the flush
        interval has passed (or, ``idle``: right after a scan, when most of it has or the chunk
        is full; see the module docstring)."""
        if self._closed:
            return
        now = self._clock() if now_s is None else now_s
        if self._pending_raw:
            self._write_pending_raw()
        interval = self._flush_interval_s * (IDLE_FLUSH_FRACTION if idle else 1.0)
        if now - self._last_flush_s >= interval or (idle and self._chunk_bytes >= self._chunk_size):
            self._flush()
            self._last_flush_s = now

    def close(self) -> None:
        """Write the summary (indexes) and close: the file is then a complete, indexed MCAP."""
        if self._closed:
            return
        pending_error: RecordingError | None = None
        try:
            self._write_pending_raw()
        except RecordingError as exc:  # closed below as far as it goes, then reported
            pending_error = exc
        self._closed = True
        try:
            self._writer.finish()
            self._file.flush()
            if self._owns_file:
                os.fsync(self._file.fileno())
                self._file.close()
        except OSError as exc:
            raise RecordingError(f"closing the recording failed: {exc}") from exc
        if pending_error is not None:
            raise pending_error
        log.info("recording closed: %d messages, %d bytes", self.messages, self.bytes_recorded)

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _plain(value: Any) -> Any:
    # numpy scalars and arrays in decisions: JSON has only lists and floats.
    if hasattr(value, "tolist"):
        return value.tolist()
    raise TypeError(f"cannot record {type(value).__name__} as JSON")


_JSON_ENCODER = json.JSONEncoder(separators=(",", ":"), allow_nan=False, default=_plain)


def decision_payload(obj: Mapping[str, Any]) -> bytes:
    """A decision record as compact UTF-8 JSON, by orjson: the values the standard encoder
    writes (:meth:`Recorder.json`'s form for other messages), mostly the same bytes: orjson
    writes 1e-05 as 0.00001 and 1e-07 as 1e-7 (the same doubles read back), and a non-ASCII
    character as itself where the standard encoder escapes it (both valid JSON, both read by
    replay's readers).

    Why orjson: the standard encoder took ~40 us for a decision with ten tracks (a float's
    repr a number, ~80 of them); orjson takes ~3 us, and the daemon records one decision a scan.
    Why decisions only: a non-finite number, which JSON cannot hold, is written by orjson as
    null, where the standard encoder raises (the message is then skipped, and said so). A
    decision's numbers are finite by construction (validated tracks and telemetry; a
    non-finite closest approach is recorded as None) and a replay would report such a record
    as a mismatch; events, rarer and written from anything, keep the standard encoder's check."""
    try:
        return orjson.dumps(obj, default=_plain)
    except orjson.JSONEncodeError as exc:  # (a TypeError: what json.dumps raises there)
        raise TypeError(f"cannot record as JSON: {exc}") from exc


def recording_path(directory: str | Path, *, wall_time_s: float, prefix: str = "run") -> Path:
    """A new file name in ``directory``: run-YYYYmmdd-HHMMSS[-N].mcap (UTC)."""
    import time as _time

    stamp = _time.strftime("%Y%m%d-%H%M%S", _time.gmtime(wall_time_s))
    base = Path(directory)
    candidate = base / f"{prefix}-{stamp}.mcap"
    n = 1
    while candidate.exists():
        candidate = base / f"{prefix}-{stamp}-{n}.mcap"
        n += 1
    return candidate


def _free_bytes(directory: Path) -> int:
    import shutil

    return shutil.disk_usage(directory).free


def prune_recordings(
    directory: str | Path,
    keep: int,
    *,
    max_total_bytes: int = 0,
    min_free_bytes: int = 0,
    free_bytes: Callable[[Path], int] = _free_bytes,
    new_files: int = 0,
    prefix: str = "run",
) -> list[Path]:
    """Remove the oldest recordings (``prefix``-*.mcap, the names :func:`recording_path` gives:
    another .mcap in the directory, an analyst's edited copy, is not ours to remove): beyond
    ``keep`` files counting the ``new_files`` about to be opened, then while all of them take
    more than ``max_total_bytes``, then while the disk has less than ``min_free_bytes`` free
    (0: that limit is off). Returns the removed paths, oldest first, and logs each one. Call it
    before opening a new file: the newest recordings are the ones kept, and a full disk must not
    stop the next run's recording. ``free_bytes`` is injectable for tests."""
    base = Path(directory)
    sized: list[tuple[Path, float, int]] = []
    for f in base.glob(f"{prefix}-*.mcap"):
        try:
            st = f.stat()
        except OSError:
            continue  # removed meanwhile
        sized.append((f, st.st_mtime, st.st_size))
    sized.sort(key=lambda item: item[1])
    total = sum(size for _, _, size in sized)
    free = free_bytes(base) if min_free_bytes > 0 and sized else 0
    # The free-space rule removes recordings only where removing them can meet it: a disk that
    # would stay short with every recording gone is filled by something else, and deleting the
    # flight logs would lose them for nothing (then a warning says so, below).
    free_rule = min_free_bytes > 0 and free + total >= min_free_bytes
    removed: list[Path] = []
    for i, (f, _, size) in enumerate(sized):
        over_count = keep > 0 and len(sized) - i + new_files > keep
        over_size = max_total_bytes > 0 and total > max_total_bytes
        short_free = free_rule and free < min_free_bytes
        if not (over_count or over_size or short_free):
            break
        try:
            f.unlink()
        except OSError as exc:
            log.warning("could not remove old recording %s: %s", f, exc)
            continue
        removed.append(f)
        total -= size
        free += size
        why = "count" if over_count else "total size" if over_size else "free space"
        log.info("removed old recording %s (%d bytes; recording.%s)", f, size,
                 {"count": "keep_files", "total size": "max_total_mb",
                  "free space": "min_free_mb"}[why])  # fmt: skip
    if removed:
        log.info("removed %d old recording(s) from %s", len(removed), base)
    if min_free_bytes > 0 and sized and free < min_free_bytes:
        # Short of the limit with the recordings kept: something else fills the disk. Say so
        # loudly (the recordings are kept for it: removing them all would not have been enough).
        log.warning(
            "the disk of %s has %.0f MB free, less than recording.min_free_mb = %.0f, and "
            "removing every old recording (%.0f MB) would not free enough: none removed for "
            "it; something else is filling the disk",
            base, free / 1e6, min_free_bytes / 1e6, total / 1e6,
        )  # fmt: skip
    return removed
