"""Replay: the recorded bytes back through the same driver, perception, protection and link code.

The recording's own configuration (stored in its metadata) rebuilds the same stages
(:func:`companion.daemon.stages.build_stages`). Messages are fed in file order, which is the
order the live process handled them in:

- scanner bytes -> the LMS2xx codec and reply decoder (the client's own parsing path) -> scans,
  less those the live link withholds for their status byte (erroneous, fatal, implausible);
- MAVLink bytes in -> a :class:`MavlinkSession` (vehicle state, pose history, takeover phase);
- encoder frames -> the encoder decoder -> the tilt history;
- recorded pose samples (``/poses``, the samples the live link held, whatever its backend: MAVSDK
  derives its own from its telemetry) replace the poses the session would derive from MAVLink
  (whose position and attitude frames are then dropped unparsed, CRC-checked, like the other
  telemetry the session ignores); without a ``/poses`` topic (older recordings, other tools) the
  session's own poses are used;
- a recorded decision marks the moment the live daemon processed a scan: the pending scan of that
  scanner is processed then, at that time, by the same :class:`DaemonCore`, and the new decision
  is compared with the recorded one (:func:`companion.daemon.pipeline.comparable`);
- a recorded ``pipeline_error`` event marks a scan the live pipeline failed on (after it had
  counted it and fed perception): replay processes that scan too, at that time, and expects it to
  fail again (a decision there is a mismatch).

A recording without decisions (another tool's) is processed scan by scan at arrival time, and
nothing is compared (:attr:`ReplayResult.compared`). One without the vehicle side (no
``/mavlink/rx`` and no ``tlog``) or without scanner data is refused before anything runs, with
one error naming what is missing (:func:`check_topics`).
Timing differences cannot creep in: every time comes from the recording, none from a clock.

The recorded poses, decisions and encoder frames are decoded a few hundred at a time ahead of
their turn (one tight pass instead of one call between the stages for each; the same values as
one by one: :func:`~companion.recording.recorder.poses_from_json`,
:meth:`~drivers.encoder.frame.EncoderDecoder.decode_rows`); what is fed to the stages, and
when, is unchanged. A payload the batch cannot read is decoded at its turn, so its error, if
any, is raised where it was before. The scanner chunks are read ahead the same way: a chunk
that is one whole reply frame with a good CRC (what a live reader records) becomes its scan in
the batch (:meth:`drivers.lms2xx.codec.Lms2xxCodec.whole_frames`,
:func:`drivers.lms2xx.replies.frames_measured_scans`), and is used at its turn when the codec
would have taken it whole then (no bytes held, the same measuring mode); any other chunk goes
through the codec at its turn, as before (see :class:`_ScannerDecoder`).
"""

from __future__ import annotations

import contextlib
import gc
import itertools
import json
import logging
import math
import os
import signal
import threading
import time
import warnings
from collections import defaultdict, deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from itertools import chain, pairwise
from pathlib import Path
from types import MethodType
from typing import Any, TypeVar

import msgpack
import numpy as np

from companion.autopilot.mavlink_link import PymavlinkLink
from companion.autopilot.session import (
    HANDLED_MESSAGE_IDS,
    MSG_ID_ATTITUDE,
    MSG_ID_LOCAL_POSITION_NED,
)
from companion.autopilot.settings import LinkSettings
from companion.autopilot.state import PoseHistory
from companion.autopilot.transports import BytesCallback, ByteTransport
from companion.config import Config, config_from_mapping
from companion.daemon.core import DaemonCore
from companion.daemon.pipeline import comparable
from companion.daemon.stages import bind_parameters, build_stages, encoder_scanner
from companion.errors import ConfigError, RecordingError, SelfProtectError
from companion.recording import topics
from companion.recording.ahead import (
    PIPE_BYTES,
    AheadLost,
    PerceptionAhead,
    StepWriter,
    perceive_only,
    pipe_reader,
)
from companion.recording.packed import AllRead, LazyRecords, Packed, PackedRecords, json_as_msgpack
from companion.recording.reader import RecordedMessage, Recording, read_recording, read_tlog
from companion.recording.recorder import (
    CAN_HEADER_BYTES,
    decode_can_frame,
    pose_from_json,
    poses_from_json,
)
from companion.types import PoseSample
from drivers.encoder.frame import EncoderDecoder, EncoderFrameFormat
from drivers.encoder.history import TiltHistory, TiltHistoryConfig
from drivers.lms2xx.codec import Lms2xxCodec, Telegram
from drivers.lms2xx.constants import HEADER_BYTES, MEASURING_MODE_DEFAULT, RPL_MEASURED
from drivers.lms2xx.replies import frames_measured_scans, measured_scan
from drivers.lms2xx.reply_types import SCAN_FIELDS as SCAN_FIELDS  # restamped's (a test's)
from drivers.lms2xx.reply_types import new_scan
from drivers.lms2xx.scan import Scan
from drivers.lms2xx.status_byte import WITHHELD_BY_STATUS

log = logging.getLogger(__name__)
X = TypeVar("X")
Y = TypeVar("Y")

LINK_STEP_S = 0.01  # the live link's timer period
REPLAY_GC_THRESHOLDS = (20_000, 50, 100)
"""The collector's thresholds during an unpaced replay, at least (:meth:`Replayer.run`): the
live service's (companion.daemon.service.GC_THRESHOLDS, which a test keeps them equal to; not
imported from there: that module's imports cost a replay ~25 ms at start)."""
TICK_S = 0.05  # the live daemon's tick
AHEAD_MIN_S = 5.0
"""Recorded seconds from which an unpaced replay runs its perception ahead in a second process
when it may (:meth:`Replayer.run`, ``jobs=None``): starting it costs ~5 ms, a few percent of a
shorter replay."""
_F_SETPIPE_SZ = 1031  # fcntl's F_SETPIPE_SZ (Linux; the fcntl module names it from 3.10 only there)
MATCH_TOLERANCE_S = 0.005  # a recorded decision's scan time vs the chunk that completed it
# what a recorded topic carries (Replayer._kind)
_K_OTHER, _K_MAVLINK, _K_POSES, _K_SCANNER, _K_DECISIONS, _K_ENCODER, _K_EVENTS = range(7)


_BATCH = 256  # recorded messages of one kind decoded together
# ... but fewer at first (_FIRST_BATCH, then twice as many each batch up to _BATCH): the
# loop's first scans wait for every kind's first batch, and with perception ahead the parent
# waits for the child's (256 of each kind take ~10 ms; a large batch later is a pause of a few
# ms in the child, which the parent feels while the child is not yet far ahead)
_FIRST_BATCH = 16


def _batch_starts(n: int) -> list[int]:
    """Where each batch of ``n`` items starts (:func:`_in_batches`), and ``n`` last."""
    starts, at, size = [], 0, _FIRST_BATCH
    while at < n:
        starts.append(at)
        at += size
        size = min(_BATCH, 2 * size)
    return [*starts, n]


def _in_batches(items: list[X], decode: Callable[[list[X]], list[Y]]) -> Iterator[Y]:
    """``decode`` of ``items``, a batch at a time (16, 32, ... then ``_BATCH`` items: the
    decoded ones held, a few hundred), each batch decoded when the one before has been used up
    (a C-level chain: the next item is one call, not a generator's resumption)."""
    bounds = _batch_starts(len(items))
    return chain.from_iterable(decode(items[a:b]) for a, b in pairwise(bounds))


_UNREAD: Any = object()  # a payload _json_objects could not read
_RAW_DECODE = json.JSONDecoder().raw_decode  # json.loads' own settings, without its wrapper


def _json_objects(msgs: list[RecordedMessage]) -> list[Any]:
    """Each message's JSON (decisions: ~1 kB each with ten tracks), decoded in one tight loop
    ahead of use rather than one at a time between the stages; _UNREAD where it is not one
    JSON object from its first byte to its last (then :meth:`RecordedMessage.json` reads it, or
    raises, at its turn). Such a payload is what that method reads as its UTF-8 text's one
    value, with no whitespace around it to skip: the same object, read by the decoder's
    ``raw_decode`` without ``decode``'s two whitespace matches."""
    out: list[Any] = []
    for m in msgs:
        data = m.data
        try:
            if data[:1] == b"{":
                text = data.decode("utf-8", "surrogatepass")
                obj, end = _RAW_DECODE(text)
                out.append(obj if end == len(text) else _UNREAD)
                continue
        except Exception:  # JSONDecodeError, UnicodeDecodeError, ...: raised again at its turn
            pass
        out.append(_UNREAD)
    return out


class RecordedDecisions(LazyRecords):
    """The recorded decision records, in file order (:attr:`ReplayResult.recorded`): each read
    from its JSON payload when first used, then kept. A replay that reproduces a decision
    compares it without decoding the recorded one (:meth:`Replayer._replay_packed`), so most are
    never needed as dicts during the replay; reading one gives what ``RecordedMessage.json``
    gives, as a list of them would."""

    __slots__ = ()

    def append_unread(self, message: RecordedMessage) -> None:
        """A record still to be read from its message (a JSON object, checked by the caller)."""
        self._items.append(message)

    def _decoded(self, item: Any) -> dict[str, Any] | None:
        if isinstance(item, RecordedMessage):
            record: dict[str, Any] = item.json()
            return record
        return None


def _poses_with_rows(payloads: list[bytes]) -> list[tuple[PoseSample | None, Any]]:
    """:func:`poses_from_json` of the payloads, each sample with the row it was read into
    (its :attr:`PoseBatch.rows`: its ``pose_row``, which the pose history then need not make)
    or None (a payload the batch left, or a batch without rows)."""
    samples = poses_from_json(payloads)
    rows = getattr(samples, "rows", None)
    if rows is None:
        return [(sample, None) for sample in samples]
    return list(zip(samples, rows, strict=True))


def _decisions_ahead(msgs: list[RecordedMessage]) -> list[Any]:
    """Each recorded decision as :func:`json_as_msgpack` reads it (a :class:`Packed` with its
    head), or else as :func:`_json_objects` decodes it (the record, or _UNREAD)."""
    packed = json_as_msgpack([m.data for m in msgs])
    if type(packed) is AllRead:  # (the usual batch: every record the recorder wrote)
        return packed
    rest = _json_objects([m for m, p in zip(msgs, packed, strict=True) if p is None or not p.head])
    decoded = iter(rest)
    return [p if p is not None and p.head else next(decoded) for p in packed]


def restamped(scan: Scan, received_s: float) -> Scan:
    """``dataclasses.replace(scan, received_s=received_s)``: the same scan stamped as the live
    daemon stamped it (a real-time recording's chunk time is a few microseconds earlier), a new
    scan built by :func:`new_scan` (a sixth of ``replace``'s cost). Replay's own pending scans
    are stamped in place instead (:func:`_stamped_pending`: the same fields)."""
    return new_scan(
        scan.ranges_m, scan.codes, scan.angles_rad, scan.unit, scan.status, received_s,
        scan.partial_scan, scan.interlaced, scan.scan_index, scan.telegram_index,
    )  # fmt: skip


# Scan's own slot setter for received_s (what new_scan sets it with): a pending scan is stamped
# with it in place (_stamped_pending)
_set_received_s = Scan.__dict__["received_s"].__set__


def _stamped_pending(scan: Scan, received_s: float) -> Scan:
    """:func:`restamped` of a scan just taken out of a scanner decoder's ``pending`` queue,
    without building it again: the scan itself, stamped ``received_s`` (a real-time
    recording's every scan comes here). Safe only there: such a scan is the replay's own
    (decoded by :meth:`_ScannerDecoder.feed` from the recorded bytes, held by nothing but the
    queue, and by no one once it is taken out: the read-ahead's tuple for its chunk is never
    read again), so no one can see it stamped otherwise. Nothing of it is hashed or compared
    before this (a frozen dataclass's fields may be set through its slots, as new_scan does)."""
    _set_received_s(scan, received_s)
    return scan


class _RecordedPoses(PoseHistory):
    """A pose history fed only from the recording's /poses: the session's own appends (from
    the replayed MAVLink) are ignored, so the pipeline gets the live link's samples exactly."""

    def append(self, sample: PoseSample) -> None:
        return None

    def feed(self, sample: PoseSample) -> None:
        super().append(sample)

    def feed_with_row(self, sample: PoseSample, row: Any) -> None:
        """:meth:`feed`, with the sample's row as it was decoded (:class:`PoseBatch`), kept
        as its row when it can be (:meth:`PoseHistory.made_row`), None: made when asked for."""
        PoseHistory.append(self, sample)
        if row is not None:
            self.made_row(sample, row)


class _NullTransport(ByteTransport):
    """Replay sends nothing anywhere: what the replayed link would send is dropped. It delivers
    the recorded pieces as the live transport did: whole frames (UDP) or a byte stream."""

    def __init__(self, datagrams: bool = True) -> None:
        super().__init__()
        self.datagrams = datagrams

    async def open(self, on_bytes: BytesCallback) -> None:
        return None

    def write(self, data: bytes) -> None:
        self.bytes_out += len(data)

    async def close(self) -> None:
        return None


@dataclass(slots=True)
class ReplayResult:
    """What replay decided, and how it compares with the recording."""

    # the new decision records, in order: a read-only sequence (len, index, slice, iterate,
    # == a list), each held as its msgpack bytes until read when it was made so; for
    # json.dumps or to change it, take list(result.decisions)
    decisions: PackedRecords = field(default_factory=PackedRecords)
    recorded: RecordedDecisions = field(default_factory=RecordedDecisions)
    mismatches: list[tuple[int, dict[str, Any], dict[str, Any]]] = field(default_factory=list)
    scans_decoded: int = 0
    scans_unmatched: int = 0
    pipeline_errors: int = 0  # recorded pipeline_error events
    errors_reproduced: int = 0  # ... that failed again in replay
    poses_recorded: bool = False  # the recording has /poses (used instead of the session's)
    duration_s: float = 0.0  # recorded time span
    wall_s: float = 0.0
    complete_file: bool = True
    vehicle_modes: list[tuple[float, str]] = field(default_factory=list)
    # recorded decisions replay found no recorded scan for, by scanner (one warning at the
    # end names them: a scanner stream cut or damaged, not one warning per decision)
    without_scan: dict[str, list[int]] = field(default_factory=dict)
    # recorded decisions of scanners the replay's configuration has none of (a --config
    # without them), by scanner: not made, so not reproduced; one warning at the end
    not_configured: dict[str, int] = field(default_factory=dict)
    # 2 when perception ran ahead in a second process (Replayer.run's jobs), and that
    # process's CPU seconds (None when it did not say)
    processes: int = 1
    ahead_cpu_s: float | None = None

    @property
    def compared(self) -> bool:
        """Whether anything was compared: the recording has decisions (without ``/decisions``
        replay makes its own and :attr:`reproduced` does not apply)."""
        return bool(self.recorded)

    @property
    def reproduced(self) -> bool:
        return (
            bool(self.recorded)
            and not self.mismatches
            and len(self.decisions) == len(self.recorded)
        )

    @property
    def speed_x(self) -> float:
        return self.duration_s / self.wall_s if self.wall_s > 0 else math.inf


def mavlink_datagrams(metadata: dict[str, dict[str, str]], config: Config) -> bool:
    """Whether the recorded /mavlink/rx pieces are whole frames (a UDP link) or a byte stream
    (serial, TCP): the recording says (``topics.MAVLINK_DATAGRAMS_KEY``); an older one that does
    not is judged from its configured autopilot URLs."""
    flag = metadata.get("selfprotect", {}).get(topics.MAVLINK_DATAGRAMS_KEY)
    if flag in ("0", "1"):
        return flag == "1"
    return LinkSettings.from_config(config.autopilot, config.health).delivers_datagrams


def config_from_recording(metadata: dict[str, dict[str, str]]) -> Config:
    """The configuration the recording was made with."""
    meta = metadata.get("selfprotect", {})
    if "config" not in meta:
        raise RecordingError(
            "the recording has no configuration in its metadata (not written by selfprotect?): "
            "pass --config FILE"
        )
    try:
        table = json.loads(meta["config"])
        if isinstance(table, dict):
            protection = table.get("protection", {})
            if isinstance(protection, dict) and "escapes" not in protection:
                # recorded before protection.escapes existed (the service records the value it
                # resolved): those flew the 3D solver, whatever "auto" would resolve to now
                table["protection"] = {**protection, "escapes": "3d"}
        return config_from_mapping(table)
    except (ConfigError, json.JSONDecodeError) as exc:
        raise RecordingError(f"the recording's configuration cannot be used: {exc}") from exc


def check_topics(
    recording: Recording, config: Config, *, path: str | Path, tlog: str | Path | None = None
) -> None:
    """Raise a :class:`RecordingError` naming every topic replay cannot do without that the
    recording lacks, and what to do about it: the vehicle side (``/mavlink/rx``, unless a
    ``tlog`` stands in for it: every decision depends on the vehicle's mode, arming and link
    health) and the scanner data (a ``/scanner/<name>/rx`` of a configured scanner: without
    scans there is nothing to decide on). A topic counts as present when it holds a message.
    ``/decisions`` is not required (replay then makes its own and compares nothing:
    :attr:`ReplayResult.compared`)."""
    present = recording.topics()
    if not present:
        held = (
            "no message (only its metadata)"
            if recording.complete
            else f"no complete message (cut short: {recording.recovered_error})"
        )
        raise RecordingError(f"{path} holds {held}: nothing to replay")
    missing: list[str] = []
    advice: list[str] = []
    if tlog is None and topics.MAVLINK_RX not in present:
        missing.append(f"{topics.MAVLINK_RX} (the vehicle side)")
        advice.append(
            "every decision depends on the vehicle's mode, arming and link health: take them "
            "from the flight's telemetry log with --tlog FILE.tlog"
        )
    wanted = [topics.scanner_rx(sc.name) for sc in config.scanner]
    if not any(t in present for t in wanted):
        recorded = sorted(
            t for t in present if topics.scanner_name(t) is not None and t.endswith("/rx")
        )
        missing.append(f"{' or '.join(wanted)} (the scanner data)")
        advice.append(
            f"the recording holds scanner data only for {', '.join(recorded)}: a --config "
            "naming other scanners?"
            if recorded
            else "without scans there is nothing to decide on"
        )
    if missing:
        raise RecordingError(
            f"{path} has no {' and no '.join(missing)}: replay cannot run without "
            f"{'it' if len(missing) == 1 else 'them'}; {'; '.join(advice)}"
        )


class _ScannerDecoder:
    """Recorded scanner bytes -> scans, through the driver's codec and reply decoder.

    The recorded chunks are read ahead a batch at a time (:meth:`read_ahead`): those of one
    length that are each one whole reply frame with a good CRC (a live reader hands the
    telegrams over whole) become scans together (:meth:`Lms2xxCodec.whole_frames`,
    :func:`frames_measured_scans`: the same scans, each stamped with its chunk's time). At its
    turn such a chunk's scan is used when the codec holds no bytes of an earlier chunk (then
    :meth:`Lms2xxCodec.feed` would take it whole: :meth:`Lms2xxCodec.take_whole_frame` makes
    the same state change) and the measuring mode is still the one it was decoded with; any
    other chunk goes through the codec and :func:`measured_scan` at its turn, as before."""

    def __init__(self) -> None:
        self.codec = Lms2xxCodec(role="host")
        self.measuring_mode: int | None = None
        self.pending: deque[Scan] = deque(maxlen=256)
        # (chunk, its time, the measuring mode, its scan) of each chunk read ahead, or None
        self._ahead: Iterator[tuple[bytes, float, int, Scan] | None] = iter(())

    def _mode(self) -> int:
        return MEASURING_MODE_DEFAULT if self.measuring_mode is None else self.measuring_mode

    def reads(self, kind: tuple[int, str, _ScannerDecoder | None]) -> bool:
        """Whether a topic of this kind (:meth:`Replayer._kind`) is this decoder's."""
        return kind[2] is self

    def read_ahead(self, chunks: list[RecordedMessage]) -> None:
        """The chunks :meth:`feed` will be given, in that order (this scanner's /rx)."""
        self._ahead = _in_batches(chunks, self._scans_ahead)

    def _scans_ahead(
        self, chunks: list[RecordedMessage]
    ) -> list[tuple[bytes, float, int, Scan] | None]:
        """The scans of the chunks that are whole B0h frames, decoded with the measuring mode
        of now (the events before the batch's first chunk are in), by chunk length."""
        out: list[tuple[bytes, float, int, Scan] | None] = [None] * len(chunks)
        mode = self._mode()
        datas = [m.data for m in chunks]
        lengths = list(map(len, datas))
        by_length: dict[int, list[int]] = {}
        if lengths and lengths.count(lengths[0]) == len(lengths):
            by_length[lengths[0]] = list(range(len(lengths)))  # (the usual batch: one length)
        else:
            for i, size in enumerate(lengths):
                by_length.setdefault(size, []).append(i)
        for size, where in by_length.items():
            if size <= HEADER_BYTES:
                continue
            frames = np.frombuffer(b"".join([datas[i] for i in where]), np.uint8)
            frames = frames.reshape(len(where), size)
            whole = np.flatnonzero(self.codec.whole_frames(frames)).tolist()
            if not whole:
                continue
            taken = [where[j] for j in whole]
            times = [chunks[i].time_s for i in taken]
            # (every row taken, as usual: the rows as they are, not a copy of them)
            rows = frames if len(whole) == len(where) else frames[whole]
            scans = frames_measured_scans(rows, times, mode)
            for i, t, scan in zip(taken, times, scans, strict=True):
                if scan is not None:
                    out[i] = (datas[i], t, mode, scan)
        return out

    def feed(self, data: bytes, t: float) -> list[Scan]:
        ahead = next(self._ahead, None)
        mode = self.measuring_mode
        if (
            ahead is not None
            and ahead[0] is data
            and ahead[1] == t
            and ahead[2] == (MEASURING_MODE_DEFAULT if mode is None else mode)  # (_mode())
            and self.codec.take_whole_frame(len(data))
        ):
            scan = ahead[3]
            # a scan the live link withheld (its status byte: error, fatal, implausible)
            return [] if WITHHELD_BY_STATUS[scan.status] else [scan]
        out: list[Scan] = []
        for event in self.codec.feed(data):
            if not isinstance(event, Telegram) or event.command != RPL_MEASURED:
                continue
            if event.status is not None and WITHHELD_BY_STATUS[event.status]:
                continue  # withheld live too (drivers.lms2xx.status_byte)
            try:
                if self.measuring_mode is None:
                    scan = measured_scan(event, t)
                else:
                    scan = measured_scan(event, t, self.measuring_mode)
            except SelfProtectError as exc:
                log.debug("replay: skipped a measured-values telegram: %s", exc)
                continue
            out.append(scan)
        return out


def _next_pending(pending: deque[Scan], scan_s: float) -> Scan | None:
    """:meth:`Replayer._pending_scan`'s answer when the first pending scan is the one (the
    common case): taken as it is when stamped at ``scan_s`` (a fast sim's), restamped when
    within the tolerance (a real-time recording's chunk time is a few microseconds earlier);
    None, nothing taken, otherwise (then ask ``_pending_scan``: its loop and counts)."""
    if not pending:
        return None
    cand = pending[0]
    t = cand.received_s
    if t == scan_s:
        return pending.popleft()
    # _pending_scan's tests on its first candidate, in its order: not too old, then close
    if not t < scan_s - MATCH_TOLERANCE_S and abs(t - scan_s) <= MATCH_TOLERANCE_S:
        return _stamped_pending(pending.popleft(), float(scan_s))
    return None


def _unused(*_: Any) -> None:
    """(A callable where one is needed and never called.)"""


def recorded_timers(messages: Iterable[RecordedMessage]) -> tuple[list[float], list[float]]:
    """When the live link's timer ran, and the daemon's tick, from a recording's /timers
    messages (in file order): both lists in the order they ran. A damaged message (not JSON,
    fields of other types) ends them there, with a warning: replay runs the timers on their
    regular grid from there on, as for a recording without them (older than the topic)."""
    polls: list[float] = []
    ticks: list[float] = []
    for m in messages:
        try:
            obj = m.json()
            poll_s, tick_s = obj["poll_s"], obj["tick_s"]
            if type(poll_s) is not list or not all(map(_finite_number, poll_s)):
                raise TypeError("poll_s is not a list of numbers")
            if tick_s is not None and not _finite_number(tick_s):
                raise TypeError("tick_s is not a number")
            times = [float(t) for t in poll_s]
            # (a monotonic clock's: a run before the one before it is damage, which would
            # otherwise send the grid back in time from there)
            last_poll = polls[-1] if polls else -math.inf
            if any(b < a for a, b in itertools.pairwise([last_poll, *times])):
                raise ValueError("poll_s goes back in time")
            if tick_s is not None and ticks and tick_s < ticks[-1]:
                raise ValueError("tick_s goes back in time")
        except (ValueError, TypeError, KeyError, OverflowError, RecursionError) as exc:
            log.warning(
                "replay: a damaged %s message at %.3f s (%s): the timers run on a regular grid "
                "from there",
                topics.TIMERS, m.time_s, exc,
            )  # fmt: skip
            break
        polls.extend(times)
        if tick_s is not None:
            ticks.append(float(tick_s))
    return polls, ticks


def _json_object(m: RecordedMessage) -> dict[str, Any]:
    """A recorded JSON message (a decision, an event) as the object it must be; a
    RecordingError naming the topic and time when it is not (damaged, or not ours)."""
    try:
        obj = m.json()
    except (ValueError, RecursionError) as exc:  # (UnicodeDecodeError is a ValueError)
        raise RecordingError(
            f"the {m.topic} message at {m.time_s:.3f} s is not JSON ({exc})"
        ) from exc
    if type(obj) is not dict:
        raise RecordingError(
            f"the {m.topic} message at {m.time_s:.3f} s is not a JSON object ({type(obj).__name__})"
        )
    return obj


def _finite_number(value: Any) -> bool:
    # (an int too large for a float raises OverflowError in isfinite: damage, as NaN is)
    return type(value) in (float, int) and math.isfinite(value)


TLOG_MARGIN_S = 10.0
"""A .tlog's packets stamped further than this before the recording's first message or after
its last are left out (Replayer._mavlink_rx): they reach no decision."""
GAP_S = 60.0
"""A silence longer than this between two recorded messages (a suspended process, a clock
jump, a damaged stamp) is not run through on the timers' grid (a stamp decades off would be
10^11 steps): the timers run next at the message after it (:func:`silences`)."""


def silences(times: Iterable[float], gap_s: float = GAP_S) -> list[tuple[float, float]]:
    """The (start, end) of each stretch over ``gap_s`` with no recorded message, in order."""
    t = np.sort(np.fromiter(times, dtype=np.float64))
    if len(t) < 2:
        return []
    at = np.flatnonzero(np.diff(t) > gap_s)
    return [(float(t[i]), float(t[i + 1])) for i in at]


class _TimerRuns:
    """One timer's run times in a replay: the recorded ones in order, then (past the last, or
    with none recorded) every ``period_s``, as the live timer's period, except through a
    silence of the recording (``gaps``: :func:`silences`), where it runs next at its end."""

    __slots__ = ("_gap", "_gaps", "_i", "_period_s", "_times")

    def __init__(
        self, times: list[float], period_s: float, gaps: list[tuple[float, float]] | None = None
    ) -> None:
        self._times = times
        self._period_s = period_s
        self._i = 0
        self._gaps = gaps or []
        self._gap = 0  # the first gap not yet behind

    def first(self, default_s: float) -> float:
        """The first run: the first recorded, else ``default_s`` (the recording's start)."""
        if not self._times:
            return default_s
        self._i = 1
        return self._times[0]

    def after(self, ran_s: float) -> float:
        """The run after the one at ``ran_s``."""
        i = self._i
        if i < len(self._times):
            self._i = i + 1
            return self._times[i]
        nxt = ran_s + self._period_s
        gaps, g = self._gaps, self._gap
        while g < len(gaps) and gaps[g][1] <= nxt:
            g += 1
        self._gap = g
        if g < len(gaps) and gaps[g][0] < nxt:
            return gaps[g][1]  # (inside a silence: at its end)
        return nxt


def _without_idle(
    msgs: list[RecordedMessage], kinds: list[tuple[int, str, _ScannerDecoder | None]]
) -> tuple[list[RecordedMessage], list[tuple[int, str, _ScannerDecoder | None]]]:
    """The messages (and kinds) the replay loop must meet: all but those of a topic nothing
    reads (``_K_OTHER``: /mavlink/tx, a scanner's /tx, ...) whose time is not after the next
    message met. Such a message only runs the timers up to its time; the next one met runs
    them up to its own, which is not earlier, in the same order, before it is handled: so
    leaving it out changes nothing. One later than the next one met (times need not be in
    file order), or the last one, is kept: its timers are due before what follows."""
    keep = [True] * len(msgs)
    next_s = -math.inf  # the time of the next message kept (none yet: keep)
    i = len(msgs)
    # (from the last, without indexing)
    for m, kind in zip(reversed(msgs), reversed(kinds), strict=True):
        i -= 1
        if kind[0] == _K_OTHER and m.time_s <= next_s:
            keep[i] = False
        else:
            next_s = m.time_s
    if all(keep):
        return msgs, kinds
    return (
        [m for m, kept in zip(msgs, keep, strict=True) if kept],
        [k for k, kept in zip(kinds, keep, strict=True) if kept],
    )


class Replayer:
    """Feeds one recording through the stages; see the module docstring."""

    def __init__(
        self,
        path: str | Path,
        *,
        config: Config | None = None,
        tlog: str | Path | None = None,
        on_decision: Callable[[dict[str, Any], dict[str, Any] | None], None] | None = None,
    ) -> None:
        self.recording = read_recording(path)
        if not self.recording.messages:  # (before the configuration: a file cut short lacks it)
            check_topics(self.recording, config or Config(), path=path, tlog=tlog)
        self.config = config or config_from_recording(self.recording.metadata)
        check_topics(self.recording, self.config, path=path, tlog=tlog)
        self.tlog = tlog
        self.on_decision = on_decision
        self._recorded_timers = recorded_timers(self.recording.topic(topics.TIMERS))
        self._merged: list[RecordedMessage] | None = None  # (messages(), with a .tlog: once)
        self._silences = silences(m.time_s for m in self.messages())
        # a perception process started before the recording was read (replayed()), for run()
        self._early: _Child | None = None
        self._set_up()

    def _set_up(self) -> None:
        """The stages, the link and the core, as the recording's start finds them (again, for
        a replay that starts over: :meth:`run`)."""
        self.now_s = 0.0
        cfg = self.config
        histories: dict[str, TiltHistory] = {}
        self._encoder: EncoderDecoder | None = None
        if cfg.encoder is not None:
            name = encoder_scanner(cfg)
            assert name is not None
            histories[name] = TiltHistory(TiltHistoryConfig(silence_s=cfg.encoder.silent_after_s))
            fmt = EncoderFrameFormat.from_mapping(cfg.encoder.frame_format_mapping())
            self._encoder = EncoderDecoder(fmt)
        self._histories = histories
        stages = build_stages(cfg, tilt_histories=histories)
        first = self.recording.messages[0].time_s if self.recording.messages else 0.0
        self.now_s = first
        settings = LinkSettings.from_config(cfg.autopilot, cfg.health)
        self.mavlink_datagrams = mavlink_datagrams(self.recording.metadata, cfg)
        self.link = PymavlinkLink(
            settings,
            transport=_NullTransport(self.mavlink_datagrams),
            clock=lambda: self.now_s,
            run_timer=False,
        )
        bind_parameters(self.link.parameters, stages, cfg)
        # what the replayed link sends goes nowhere: its bytes are not built
        self.link.session.discard_output = True
        self._recorded_poses: _RecordedPoses | None = None
        if any(m.topic == topics.POSES for m in self.recording.messages):
            self._recorded_poses = _RecordedPoses(settings.pose_history)
            session = self.link.session
            session.poses = self._recorded_poses
            if session.codec.keep_ids is not None:
                # The session's own poses are not used: its position and attitude messages
                # are dropped unparsed (CRC-checked), as the other telemetry is.
                session.codec.keep_ids = HANDLED_MESSAGE_IDS - {
                    MSG_ID_ATTITUDE,
                    MSG_ID_LOCAL_POSITION_NED,
                }
        self.core = DaemonCore(
            pipeline=stages.pipeline,
            health=stages.health,
            link=self.link,
            clock=lambda: self.now_s,
            geometry=stages.geometry,
            encoder_last_s=self._encoder_last if histories else None,
            obstacle_distance_rate_hz=cfg.health.obstacle_distance_rate_hz,
        )
        # what the replayed link sends goes nowhere and no decision depends on the autopilot's
        # obstacle picture: replay does not build it (a quarter of its per-scan bookkeeping)
        self.core.publish_obstacle_distance = False
        self._scanners = {sc.name: _ScannerDecoder() for sc in cfg.scanner}
        # the timers at their recorded times (a grid from the first message without them)
        self._link_times = _TimerRuns(self._recorded_timers[0], LINK_STEP_S, self._silences)
        self._tick_times = _TimerRuns(self._recorded_timers[1], TICK_S, self._silences)
        self._next_link_s = self._link_times.first(first)
        self._next_tick_s = self._tick_times.first(first)
        # msgpack-python's default form, what json_as_msgpack writes (one packer, reused)
        self._pack: Callable[[Any], bytes] = msgpack.Packer().pack
        self._built_marks = self._marks()

    def _marks(self) -> tuple[Any, ...]:
        """What a caller may have changed in the built state before run(): the attributes
        (their objects' identities) of the core, the pipeline, perception, the policy, the
        health supervisor, the link and its session, and their types. Equal to the marks taken
        when _set_up built them: nothing was replaced there (a test's or tool's replaced
        solver, on_scan or perception would not be known to a perception process, nor kept
        by a restart, so the replay then stays in one process)."""
        core = self.core
        pipeline = core.pipeline
        objs = (core, pipeline, pipeline.perception, pipeline.policy, core.health, self.link,
                self.link.session)  # fmt: skip
        return tuple((type(o), id(o), _attribute_ids(o)) for o in objs)

    def _encoder_last(self) -> float | None:
        for h in self._histories.values():
            last = h.last
            return None if last is None else last[0]
        return None

    def _advance(self, t: float) -> None:
        """Run the link's timer and the daemon's tick up to ``t``, as the live loop did: in
        the order they fall due (the link's first at the same time), so that advancing to t and
        then to t2 runs them as advancing to t2 at once does (_without_idle relies on it)."""
        if t < self._next_link_s and t < self._next_tick_s:
            self.now_s = t  # the common case: nothing due between two messages
            return
        while True:
            link_s, tick_s = self._next_link_s, self._next_tick_s
            if link_s <= tick_s:
                if link_s > t:
                    break
                self.now_s = link_s
                self.link.step(link_s)
                self._next_link_s = self._link_times.after(link_s)
            else:
                if tick_s > t:
                    break
                self.now_s = tick_s
                self.core.tick()
                self._next_tick_s = self._tick_times.after(tick_s)
        self.now_s = t

    def _mavlink_rx(self) -> list[RecordedMessage]:
        if self.tlog is None:
            return []
        # A .tlog is stamped in unix time: map it onto the recording's clock via its metadata.
        meta = self.recording.metadata.get("selfprotect", {})
        try:
            offset = float(meta["clock_start_s"]) - float(meta["wall_start_s"])
        except (KeyError, ValueError) as exc:
            raise RecordingError(
                "cannot align the .tlog: the recording has no start times"
            ) from exc
        rx = [
            RecordedMessage(topics.MAVLINK_RX, t + offset, data, topics.RAW_ENCODING)
            for t, data in read_tlog(self.tlog)
        ]
        own = self.recording.messages
        if not own or not rx:
            return rx
        # (the spans by their extremes, not the files' first and last: a stamp need not be in
        # order, and one stray stamp must not pass for an overlap)
        own_lo = min(m.time_s for m in own)
        own_hi = max(m.time_s for m in own)
        rx_lo = min(m.time_s for m in rx)
        rx_hi = max(m.time_s for m in rx)
        if not (rx_lo <= own_hi and rx_hi >= own_lo):
            # Another flight's log: its packets would all fall outside the scans, and the link's
            # timers would run through the gap between them (days, for yesterday's flight).
            tlog_span = _unix_span(rx_lo - offset, rx_hi - offset)
            own_span = _unix_span(own_lo - offset, own_hi - offset)
            raise RecordingError(
                f"the .tlog {self.tlog} ({tlog_span}) does not overlap the recording "
                f"({own_span}): another flight's log?"
            )
        # Packets stamped far outside the recording (a stray stamp, a log that runs on for
        # hours) reach no decision: left out, so that the replay's span is the recording's.
        kept = [m for m in rx if own_lo - TLOG_MARGIN_S <= m.time_s <= own_hi + TLOG_MARGIN_S]
        if len(kept) != len(rx):
            log.warning(
                "replay: %d of the .tlog's %d packets are stamped more than %.0f s outside the "
                "recording (%s): left out",
                len(rx) - len(kept), len(rx), TLOG_MARGIN_S,
                _unix_span(own_lo - offset, own_hi - offset),
            )  # fmt: skip
        return kept

    def messages(self) -> list[RecordedMessage]:
        msgs = self.recording.messages
        if self.tlog is None:
            return msgs
        if self._merged is None:
            own = [m for m in msgs if m.topic != topics.MAVLINK_RX]
            merged = own + self._mavlink_rx()
            merged.sort(key=lambda m: m.time_s)  # stable: recorded order kept among equal times
            self._merged = merged
        return self._merged

    def run(self, *, speed: float | None = None, jobs: int | None = None) -> ReplayResult:
        """Replay everything; ``speed`` paces it (x real time), None as fast as it goes.

        ``jobs``: 2 runs perception ahead in a second process (companion.recording.ahead: the
        same decisions, on two cores), 1 keeps the replay in this one, None (the default) takes
        2 for an unpaced replay of at least AHEAD_MIN_S recorded seconds on a machine with two
        cores or more, from a process with no other thread (a fork copies only the thread that
        makes it). A paced replay, or one where the second process cannot start, runs in one.
        If the second process is lost or its outcomes cannot be followed, a warning says so
        and the replay starts over in one process (``on_decision`` is then told only the
        decisions it has not had yet).

        What exists when it starts (the recording's messages, the stages, the modules) stays
        alive throughout, so it is frozen out of the cyclic garbage collector's way for the
        replay (gc.freeze): a full collection would walk all of it again (~50 ms with a
        recording of a few thousand messages: a tenth of a millisecond a scan of a short
        replay) for nothing to collect. Garbage that exists when it starts is then collected
        only after the replay: so a paced replay (``speed``), which may last minutes and gains
        nothing from it, does not freeze. Unfrozen at the end (a freeze made meanwhile, by an
        ``on_decision`` callback or another thread, is undone with it: telling it apart would
        take gc.get_freeze_count(), which walks every frozen object); left alone when the
        caller has frozen objects itself (checked before freezing, when it is cheap).

        While it runs so, the collector's thresholds are at least the live service's
        (:data:`REPLAY_GC_THRESHOLDS`), the caller's put back after: what a replay keeps (every
        decision record, a few dozen objects each) is walked by each young collection that
        finds it and again by each older one; the replays find no cyclic garbage, and what
        there is, is still freed, only in fewer, larger collections (the older ones cost ~3 us
        a scan with ten tracks at the default thresholds)."""
        thresholds = gc.get_threshold()
        # (a threshold 0 is the caller's way of turning automatic collection off: left so)
        freeze = (
            speed is None and gc.isenabled() and thresholds[0] != 0 and gc.get_freeze_count() == 0
        )
        early, self._early = self._early, None
        if jobs not in (None, 1, 2):
            if early is not None:
                early.stop(kill=True)
            raise ConfigError(f"replay jobs must be 1 or 2 (or None: chosen), got {jobs!r}")
        if freeze:
            gc.freeze()
            gc.set_threshold(*map(max, thresholds, REPLAY_GC_THRESHOLDS))
        try:
            if self._ahead_wanted(speed, jobs):
                return self._run_ahead(speed, early)
            if early is not None:
                early.stop(kill=True)  # (started from the file's size: not wanted after all)
            return self._run(speed)
        finally:
            if freeze:
                gc.set_threshold(*thresholds)
                gc.unfreeze()

    def _ahead_wanted(self, speed: float | None, jobs: int | None) -> bool:
        possible = _fork_possible(speed, jobs, warn=True)
        if possible is False:
            return False
        if self._marks() != self._built_marks:
            if jobs == 2:
                log.warning(
                    "replay: the replayer's stages were changed after they were built: "
                    "perception stays in this process"
                )
            return False
        if possible:
            return True
        msgs = self.recording.messages
        return bool(msgs) and msgs[-1].time_s - msgs[0].time_s >= AHEAD_MIN_S and _two_cores()

    def _run_ahead(self, speed: float | None, child: _Child | None = None) -> ReplayResult:
        """:meth:`_run` with perception from a second process (companion.recording.ahead:
        ``child``, one started before the recording was read, or one forked now); in one
        process from the start when that process is lost."""
        if child is None:
            child = _start_child(self._perception_child)
        if child is None:
            return self._run(speed)
        ahead = child.ahead
        attempt0 = time.perf_counter()
        pipeline = self.core.pipeline
        own = pipeline.perception
        callback = self.on_decision
        told = [0]
        if callback is not None:

            def counted(new: dict[str, Any], rec: dict[str, Any] | None) -> None:
                told[0] += 1
                callback(new, rec)

            self.on_decision = counted
        pipeline.perception = ahead  # type: ignore[assignment]
        poses = self._recorded_poses
        if poses is not None:
            # the parent reads a window's samples (the newest, the count), never their rows
            poses.recent = poses.recent_without_rows  # type: ignore[method-assign]
        with _Repeats() as repeats:
            try:
                result = self._run(speed, ahead=ahead)
                left = ahead.drain()
                if left:
                    log.warning(
                        "replay: the perception process made %d outcome(s) no call took", left
                    )
            except AheadLost as exc:
                pipeline.perception = own
                _own_windows(poses)
                child.stop(kill=True)
                lost_s = time.perf_counter() - attempt0 + child.start_s
                # (what the lost attempt said, the replay again says once: its warnings are not
                # repeated, as its decisions are not told twice)
                repeats.dropping = True
                log.warning(
                    "replay: the perception process is lost (%s): replaying again in this process",
                    exc,
                )
                skip = told[0]
                if callback is not None:

                    def untold(new: dict[str, Any], rec: dict[str, Any] | None) -> None:
                        nonlocal skip
                        if skip > 0:
                            skip -= 1  # (told already: the same decision, made again)
                            return
                        callback(new, rec)

                    self.on_decision = untold
                # (the stages built again as the replayer's construction built them: what that
                # said, said then, is not said again)
                try:
                    with repeats.mute():
                        self._set_up()
                    again = self._run(speed)
                    again.wall_s += lost_s  # (the lost attempt: part of this replay's time)
                    return again
                finally:
                    self.on_decision = callback
            except BaseException:
                pipeline.perception = own
                _own_windows(poses)
                child.stop(kill=True)
                self.on_decision = callback
                raise
        pipeline.perception = own  # (a replayer run again finds its own, as before)
        _own_windows(poses)
        child.stop(kill=False)
        self.on_decision = callback
        result.wall_s += child.start_s  # (the fork and the pipe: part of the replay's time)
        result.processes = 2
        result.ahead_cpu_s = ahead.child_cpu_s
        return result

    def _perception_child(self, writer: StepWriter) -> None:
        """The perception process's work (in it, started by :func:`_start_child`): the replay
        loop with perception only in place of the core's on_scan, the outcomes to ``writer``."""
        cpu0 = time.process_time()
        link = self.link
        self.core.on_scan = perceive_only(  # type: ignore[method-assign,assignment]
            self.core.pipeline.perception, link.scan_inputs, lambda: self.now_s, writer
        )
        self._not_made = _not_made_ignored  # type: ignore[method-assign,assignment]
        self.on_decision = None
        self._run(None, child=writer)
        writer.end(time.process_time() - cpu0)

    def _run(
        self,
        speed: float | None,
        *,
        child: StepWriter | None = None,
        ahead: PerceptionAhead | None = None,
    ) -> ReplayResult:
        """The replay loop.

        ``child``: the perception process's loop (the core's on_scan then perception alone,
        its outcomes to ``child``): when the poses are the recorded ones, what cannot reach
        perception is left out: the vehicle's MAVLink (the session's poses are then not used),
        the link's timers and the daemon's tick (health and the link's own messages); the
        recorded decisions it reads, and the stamps of the scans it decodes, are sent too.
        ``ahead``: the parent's loop with that process, which takes the recorded decisions and
        the scans' stamps from it rather than reading and decoding them again (the parent's
        scans are stand-ins holding their stamp: all the core and the pipeline read of a scan
        once perception is the child's)."""
        perception_only = child is not None
        result = ReplayResult(
            complete_file=self.recording.complete, poses_recorded=self._recorded_poses is not None
        )
        msgs = self.messages()
        wall0 = time.perf_counter()
        t0 = msgs[0].time_s if msgs else 0.0
        paced = speed is not None and speed > 0
        # each topic's messages in file order (one pass), and what each topic is (one of the
        # _K_ kinds, and its scanner decoder), looked up once
        by_topic: defaultdict[str, list[RecordedMessage]] = defaultdict(list)
        for m in msgs:
            by_topic[m.topic].append(m)
        kind_of = {topic: self._kind(topic) for topic in by_topic}
        kinds = [kind_of[m.topic] for m in msgs]
        has_decisions = any(kind[0] == _K_DECISIONS for kind in kind_of.values())

        def taken(want: Callable[[tuple[int, str, _ScannerDecoder | None]], bool]) -> list[Any]:
            """The messages of the topics of the kinds ``want`` takes, in file order."""
            chosen = [topic for topic, kind in kind_of.items() if want(kind)]
            if len(chosen) == 1:  # (every kind is one topic's: each scanner's /rx its own)
                return by_topic[chosen[0]]
            if not chosen:  # (no such topic, as /encoder/frames in most: no walk of them all)
                return []
            return [m for m, kind in zip(msgs, kinds, strict=True) if want(kind)]

        # The recorded poses are decoded many at a time (the same samples: poses_from_json),
        # in the order the loop below meets them; one the batch path leaves (None) is decoded
        # at its turn, where its error, if any, belongs.
        pose_samples = _in_batches(
            [m.data for m in taken(lambda kind: kind[0] == _K_POSES)], _poses_with_rows
        )
        records: Iterator[Any]
        if ahead is not None:
            records = ahead.records(_UNREAD)
        else:
            records = _in_batches(taken(lambda kind: kind[0] == _K_DECISIONS), _decisions_ahead)
            if child is not None:
                records = child.passing_records(records, _UNREAD)
        tilts = _in_batches(
            [m.data for m in taken(lambda kind: kind[0] == _K_ENCODER)], self._tilts
        )
        # The recorded MAVLink datagrams made only of frames the session drops unparsed (most
        # telemetry) are found a batch at a time (the same walk and CRC checks); at its turn
        # such a datagram makes the same state change, without being walked again.
        dropped = _in_batches(
            [m.data for m in taken(lambda kind: kind[0] == _K_MAVLINK)],
            self.link.session.codec.dropped_frames
            if self.link.session.datagrams
            else lambda chunk: [0] * len(chunk),
        )
        for scanner in self._scanners.values():
            scanner.read_ahead(taken(scanner.reads))
        last_mode: str | None = None
        session = self.link.session
        poses = self._recorded_poses
        # (_RecordedPoses.feed_with_row, inlined: the history's own append, the session's
        # being ignored, then the row it was decoded into)
        pose_append: Callable[[PoseSample], None] = _unused
        made_row: Callable[[PoseSample, Any], None] = _unused
        if poses is not None:
            pose_append, made_row = MethodType(PoseHistory.append, poses), poses.made_row
            if ahead is not None:
                # (perception is the other process's: no pose rows wanted here, none kept;
                # the core's windows come without them, _run_ahead)
                made_row = _unused
        advance = self._advance
        taps = session.taps  # (the list itself: a tap added meanwhile is in it)
        drop = session.codec.drop_datagram
        # the first time a timer is due (only _advance changes it)
        due = min(self._next_link_s, self._next_tick_s)
        # (the perception process's shortcut: with recorded poses, nothing of the vehicle's
        # MAVLink or the timers reaches perception; from MAVLink's poses, the session's
        # timer decides which system is followed, so both stay)
        skip_mavlink = perception_only and poses is not None
        if skip_mavlink:
            due = math.inf  # no timer ever due
        # (every message counts, those nothing here reads too: the timers run up to its time
        # before the next one is handled, and a recording's times need not be in file order)
        loop = zip(msgs, kinds, strict=True)
        if not paced:  # (a paced replay sleeps until each message's time: all of them)
            loop = zip(*_without_idle(msgs, kinds), strict=True)
        for m, kind in loop:
            k = kind[0]
            t = m.time_s
            if paced:
                assert speed is not None
                lag = (t - t0) / speed - (time.perf_counter() - wall0)
                if lag > 0:
                    time.sleep(lag)
            if t < due:
                self.now_s = t  # the common case: no timer due between two messages
            else:
                advance(t)
                due = min(self._next_link_s, self._next_tick_s)
            if k == _K_MAVLINK:
                if skip_mavlink:
                    continue
                frames = next(dropped)
                if frames:  # nothing parsed: the vehicle's state (its mode) is unchanged
                    if taps:
                        session.receive_dropped(m.data, frames, t)
                    else:
                        drop(frames)  # (all receive_dropped does then)
                    continue
                session.receive_data(m.data, t)
                st = session.state
                if st is not None and st.mode.name != last_mode:
                    last_mode = st.mode.name
                    result.vehicle_modes.append((t, last_mode))
            elif k == _K_POSES:
                sample, row = next(pose_samples)  # (row: None when sample is)
                if poses is not None:
                    if sample is None:
                        sample = pose_from_json(m.data)
                    pose_append(sample)
                    if row is not None:
                        made_row(sample, row)
            elif k == _K_SCANNER:
                name, dec = kind[1], kind[2]
                assert dec is not None
                if ahead is not None:
                    scans = ahead.scans(name)  # (decoded by the child: only their stamps here)
                else:
                    scans = dec.feed(m.data, t)
                    if child is not None:
                        child.scans(name, scans)
                for scan in scans:
                    result.scans_decoded += 1
                    if has_decisions:
                        dec.pending.append(scan)
                    else:
                        self._process(name, scan, None, result)
            elif k == _K_DECISIONS:
                rec = next(records)
                if type(rec) is Packed:  # (json never gives one)
                    result.recorded.append_unread(m)
                    self._replay_packed(rec, result)
                    continue
                if rec is _UNREAD:
                    rec = _json_object(m)  # raises here, where the old loop raised
                result.recorded.append(rec)
                self._replay_decision(rec, result)
            elif k == _K_ENCODER and self._encoder is not None:
                tilt = next(tilts)
                if tilt is not _UNREAD:
                    for h in self._histories.values():
                        h.add_reading(t, tilt)
                    continue
                # the decoder's own checks on the recorded fields (a live frame's, minus the
                # can.Message the bus hands over)
                reading = self._encoder.decode_frame(*decode_can_frame(m.data), t)
                if reading is not None:
                    for h in self._histories.values():
                        h.add(reading)
            elif k == _K_EVENTS:
                try:
                    ev = _json_object(m)
                except RecordingError as exc:  # (informational but for the two kinds below)
                    log.warning("replay: %s: left out", exc)
                    continue
                if ev.get("kind") == "pipeline_error" and has_decisions:
                    self._replay_error(ev, result)
                elif ev.get("kind") == "scanner_streaming":
                    sdec = self._scanners.get(str(ev.get("scanner")))
                    if sdec is not None and ev.get("measuring_mode") is not None:
                        sdec.measuring_mode = int(ev["measuring_mode"])
        result.wall_s = time.perf_counter() - wall0
        if msgs:
            result.duration_s = msgs[-1].time_s - msgs[0].time_s
        if result.not_configured:
            log.warning(
                "replay: %d recorded decision(s) of scanner(s) the configuration has none of "
                "were not replayed (%s; configured: %s): replay with the recording's own "
                "configuration, or add a [[scanner]] of that name to --config",
                sum(result.not_configured.values()),
                ", ".join(f"{name}: {n}" for name, n in result.not_configured.items()),
                ", ".join(self._scanners) or "none",
            )
        if result.without_scan:
            log.warning(
                "replay: %d recorded decision(s) had no recorded scan to replay (%s): the "
                "scanner stream is cut or damaged there",
                sum(map(len, result.without_scan.values())),
                "; ".join(
                    f"scanner {name}: seq {_seq_ranges(seqs)}"
                    for name, seqs in result.without_scan.items()
                ),
            )
        return result

    def _tilts(self, payloads: list[bytes]) -> list[Any]:
        """The tilt (rad, a float) of each recorded encoder frame, decoded together
        (:meth:`EncoderDecoder.decode_rows`: the same values and counters as one by one, the
        counters only reaching them ahead of the frames' turns); all _UNREAD when the frames
        are not of one id and length (damaged records, another device's frames): those are
        decoded at their turn, one by one."""
        dec = self._encoder
        unread = [_UNREAD] * len(payloads)
        size = len(payloads[0]) if payloads else 0
        if dec is None or size <= CAN_HEADER_BYTES or set(map(len, payloads)) != {size}:
            return unread
        rows = np.frombuffer(b"".join(payloads), np.uint8).reshape(len(payloads), size)
        if not bool((rows[:, :CAN_HEADER_BYTES] == rows[0, :CAN_HEADER_BYTES]).all()):
            return unread
        arbitration_id, extended, _ = decode_can_frame(payloads[0])
        tilt_rad = dec.decode_rows(arbitration_id, extended, rows[:, CAN_HEADER_BYTES:])
        return unread if tilt_rad is None else tilt_rad.tolist()

    def _kind(self, topic: str) -> tuple[int, str, _ScannerDecoder | None]:
        """What a topic carries for replay: (kind, scanner name, its decoder)."""
        name = topics.scanner_name(topic)
        if name is not None:
            dec = self._scanners.get(name) if topic.endswith("/rx") else None
            return (_K_OTHER, name, None) if dec is None else (_K_SCANNER, name, dec)
        fixed = {
            topics.MAVLINK_RX: _K_MAVLINK,
            topics.POSES: _K_POSES,
            topics.DECISIONS: _K_DECISIONS,
            topics.ENCODER_FRAMES: _K_ENCODER,
            topics.EVENTS: _K_EVENTS,
        }
        return fixed.get(topic, _K_OTHER), "", None

    def _pending_scan(self, name: str, scan_s: float, result: ReplayResult) -> Scan | None:
        """The decoded scan the live daemon processed at ``scan_s`` (older ones were not)."""
        dec = self._scanners[name]
        scan: Scan | None = None
        while dec.pending:
            cand = dec.pending.popleft()
            if cand.received_s < scan_s - MATCH_TOLERANCE_S:
                result.scans_unmatched += 1  # seen on the wire, not processed live
                continue
            if cand.received_s == scan_s:
                scan = cand  # stamped as live (a fast sim's chunk time is the scan's)
            elif abs(cand.received_s - scan_s) <= MATCH_TOLERANCE_S:
                scan = _stamped_pending(cand, float(scan_s))  # (taken out above)
            else:
                dec.pending.appendleft(cand)
            break
        return scan

    def _replay_error(self, ev: dict[str, Any], result: ReplayResult) -> None:
        result.pipeline_errors += 1
        name = str(ev.get("scanner"))
        scan_s = ev.get("scan_s")
        seq = int(ev.get("seq", -1))
        expected = {"pipeline_error": ev.get("text"), "seq": seq}
        if name not in self._scanners or scan_s is None:
            result.mismatches.append((seq, expected, {}))  # cannot say which scan it was
            return
        scan = self._pending_scan(name, float(scan_s), result)
        if scan is None:
            log.warning("replay: no recorded scan for the pipeline error at %s", scan_s)
            result.mismatches.append((seq, expected, {}))
            return
        self.now_s = float(ev.get("time_s", scan_s))
        step = self.core.on_scan(name, scan)
        if step is None:
            result.errors_reproduced += 1
        else:  # live it failed, here it decided: the build or the input differs
            result.decisions.append(step.record)
            result.mismatches.append((seq, expected, comparable(step.record)))

    def _scan_for(self, name: str, scan_s: float, result: ReplayResult) -> Scan | None:
        """The recorded scan of scanner ``name`` that the decision at ``scan_s`` was made on
        (the usual case inline: the next pending one, stamped so), or None."""
        scan = _next_pending(self._scanners[name].pending, scan_s)
        return scan if scan is not None else self._pending_scan(name, scan_s, result)

    @staticmethod
    def _not_made(rec: dict[str, Any] | None, result: ReplayResult, no_scan: bool = False) -> None:
        """A recorded decision the replay made none for (``rec``, None: the last one recorded,
        read only now): a mismatch (against nothing); ``no_scan``: because it found no
        recorded scan (counted, warned about once at the end)."""
        if rec is None:
            rec = result.recorded[-1]
        seq = int(rec.get("seq", -1))
        if no_scan:
            result.without_scan.setdefault(str(rec.get("scanner")), []).append(seq)
        result.mismatches.append((seq, comparable(rec), {}))

    def _replay_decision(self, rec: dict[str, Any], result: ReplayResult) -> None:
        name = str(rec.get("scanner"))
        scan_s = rec.get("scan_s")
        if name not in self._scanners:
            result.not_configured[name] = result.not_configured.get(name, 0) + 1
            return
        if scan_s is None:
            return
        scan = self._scan_for(name, float(scan_s), result)
        if scan is None:
            self._not_made(rec, result, no_scan=True)
            return
        self.now_s = float(rec.get("time_s", scan_s))
        self._process(name, scan, rec, result)

    def _replay_packed(self, packed: Packed, result: ReplayResult) -> None:
        """:meth:`_replay_decision` of the last recorded decision (``result.recorded[-1]``, not
        decoded yet) from what :func:`json_as_msgpack` read of it: its head (scanner, scan_s,
        time_s, as the decoded record's) and its msgpack bytes. The new record's msgpack bytes
        (the pipeline's :attr:`StepResult.packed`, or ``msgpack.packb`` of its dict) equal to
        them is the same value, item for item and bit for bit, so :meth:`_process`'s comparison
        would find nothing: the new record is then kept as those bytes, not decoded (unless
        ``on_decision`` wants it). Anything else (other bytes, a record msgpack cannot pack) is
        compared as there, field by field, with both records decoded."""
        assert packed.head is not None
        name, scan_s, time_s = packed.head
        if name not in self._scanners:
            result.not_configured[name] = result.not_configured.get(name, 0) + 1
            return
        # (_scan_for, inlined)
        scan = _next_pending(self._scanners[name].pending, scan_s)
        if scan is None:
            scan = self._pending_scan(name, scan_s, result)
        if scan is None:
            self._not_made(None, result, no_scan=True)
            return
        self.now_s = time_s
        step = self.core.on_scan(name, scan)
        if step is None:  # the pipeline failed on it, as it may have live (a pipeline_error)
            self._not_made(None, result)
            return
        data = step.packed
        if data is not None and data == packed.data and self.on_decision is None:
            result.decisions.append_packed(data)  # the recorded value exactly: nothing differs
            return
        new = step.record
        result.decisions.append(new)
        if data is None:
            try:
                data = self._pack(new)
            except Exception:  # (TypeError, OverflowError, ...: what msgpack cannot pack)
                data = None
        if data != packed.data:
            rec = result.recorded[-1]
            if new != rec and comparable(new) != comparable(rec):
                result.mismatches.append(
                    (int(rec.get("seq", -1)), comparable(rec), comparable(new))
                )
        if self.on_decision is not None:
            self.on_decision(new, result.recorded[-1])

    def _process(
        self, name: str, scan: Scan, rec: dict[str, Any] | None, result: ReplayResult
    ) -> None:
        step = self.core.on_scan(name, scan)
        if step is None:  # the pipeline failed on it, as it may have live (a pipeline_error)
            if rec is not None:
                self._not_made(rec, result)
            return
        if rec is None and self.on_decision is None and step.packed is not None:
            result.decisions.append_packed(step.packed)  # nothing to compare it with: kept so
            return
        new = step.record
        result.decisions.append(new)
        # The whole record equal (the common case, one C-level comparison) implies the
        # comparable parts are; otherwise they are compared (non-compared keys may differ).
        if rec is not None and new != rec and comparable(new) != comparable(rec):
            result.mismatches.append((int(rec.get("seq", -1)), comparable(rec), comparable(new)))
        if self.on_decision is not None:
            self.on_decision(new, rec)


def _not_made_ignored(
    rec: dict[str, Any] | None, result: ReplayResult, no_scan: bool = False
) -> None:
    """The perception process's Replayer._not_made: it makes no decision, and compares none."""


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view) :]


def _own_windows(poses: PoseHistory | None) -> None:
    """The pose history's own ``recent`` again (after _run_ahead's)."""
    if poses is not None:
        poses.__dict__.pop("recent", None)


def _attribute_ids(obj: object) -> tuple[tuple[str, int], ...]:
    """(name, id of its value) of each instance attribute of ``obj``: __dict__'s and slots'."""
    names = list(getattr(obj, "__dict__", ()))
    for cls in type(obj).__mro__:
        slots = cls.__dict__.get("__slots__", ())
        names.extend((slots,) if isinstance(slots, str) else slots)
    return tuple((n, id(getattr(obj, n, None))) for n in names if n != "__weakref__")


@dataclass(slots=True)
class _Child:
    """A started perception process: its pid, the pipe's read end, the parent's side of it,
    and how long starting it took (wall seconds: counted in the replay's time)."""

    pid: int
    fd: int
    ahead: PerceptionAhead
    start_s: float

    def stop(self, *, kill: bool) -> None:
        """Close the pipe (a child still writing then stops: EPIPE) and reap the child;
        ``kill``: at once (a replay that stopped early, or that does not want it)."""
        os.close(self.fd)
        if kill:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.pid, signal.SIGKILL)
        with contextlib.suppress(ChildProcessError):  # (a host that reaps children itself)
            os.waitpid(self.pid, 0)


class _Repeats(logging.Filter):
    """What a lost two-process attempt logged, said once: while the attempt runs each record is
    counted; once it is lost (:meth:`dropping`), the replay in one process makes the same
    records again for the same part of the recording, and each is dropped as many times as it
    was said; what the stages' building again says is dropped whole (:meth:`mute`: the
    replayer's construction said it). On every logger of our packages (a logger's filter sees
    only its own records, not those its children propagate), inside its ``with``."""

    PACKAGES = ("companion", "drivers")

    def __init__(self) -> None:
        super().__init__()
        self.said: defaultdict[tuple[str, int, str], int] = defaultdict(int)
        self.dropping = False
        self.muted = False  # (everything dropped)
        self.loggers: list[logging.Logger] = []

    def __enter__(self) -> _Repeats:
        names = [n for n in logging.Logger.manager.loggerDict if n.split(".")[0] in self.PACKAGES]
        self.loggers = [logging.getLogger(n) for n in names]
        for lg in self.loggers:
            lg.addFilter(self)
        return self

    def __exit__(self, *exc: object) -> None:
        for lg in self.loggers:
            lg.removeFilter(self)
        self.loggers = []

    @contextlib.contextmanager
    def mute(self) -> Iterator[None]:
        """Everything our loggers say inside it is dropped."""
        self.muted = True
        try:
            yield
        finally:
            self.muted = False

    def filter(self, record: logging.LogRecord) -> bool:
        if self.muted:
            return False
        key = (record.name, record.levelno, record.getMessage())
        if not self.dropping:
            self.said[key] += 1
            return True
        if self.said.get(key, 0) > 0:
            self.said[key] -= 1
            return False
        return True


def _start_child(work: Callable[[StepWriter], None]) -> _Child | None:
    """Fork a perception process that does ``work`` (a replayer's _perception_child, or one
    that builds its replayer first) with a writer on a pipe to this one; None when it cannot
    start (said why). The child never returns: it leaves without Python's exit (nothing of
    the parent's, its buffers or atexit handlers, runs twice), after saying, if it can, why
    its work stopped."""
    t0 = time.perf_counter()
    try:
        rfd, wfd = os.pipe()
    except OSError as exc:
        log.warning("replay: no pipe for a perception process (%s): one process", exc)
        return None
    try:
        import fcntl

        fcntl.fcntl(wfd, _F_SETPIPE_SZ, PIPE_BYTES)
    except (ImportError, OSError):
        pass  # (the default size: the child waits for the parent more often)
    try:
        with warnings.catch_warnings():
            # (3.12+ warns of a fork with threads: numpy's own native ones are always there,
            # and the child runs no code of theirs)
            warnings.simplefilter("ignore", DeprecationWarning)
            pid = os.fork()
    except OSError as exc:
        os.close(rfd)
        os.close(wfd)
        log.warning("replay: cannot start a perception process (%s): one process", exc)
        return None
    if pid == 0:
        code = 0
        writer: StepWriter | None = None
        try:
            os.close(rfd)
            # Ctrl-C is the parent's to handle: it stops the child (not the child itself, whose
            # stop would read as a lost process, to replay again)
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            logging.disable(logging.CRITICAL)  # the parent says what the replay has to say
            warnings.simplefilter("ignore")
            writer = StepWriter(lambda data: _write_all(wfd, data))
            work(writer)
        except BrokenPipeError:
            pass  # the parent stopped reading: nothing more is wanted
        except BaseException as exc:
            code = 1
            with contextlib.suppress(BaseException):
                if writer is not None:
                    writer.broken(f"{type(exc).__name__}: {exc}")
        finally:
            os._exit(code)
    os.close(wfd)
    return _Child(pid, rfd, PerceptionAhead(pipe_reader(rfd)), time.perf_counter() - t0)


AHEAD_MIN_BYTES = 200_000
"""A recording's size from which :func:`replayed` starts the perception process before reading
it (a 5 s single-scanner recording is about 250 kB); Replayer.run still checks AHEAD_MIN_S."""


def _fork_possible(speed: float | None, jobs: int | None, *, warn: bool) -> bool | None:
    """Whether a replay at ``speed`` with ``jobs`` may have a perception process: False (it may
    not: one job asked for, a paced replay, no fork, other threads running; ``warn``: said so
    when two were asked for), True (two were asked for), None (the caller chooses)."""
    if jobs == 1 or (speed is not None and speed > 0) or not hasattr(os, "fork"):
        return False
    if threading.active_count() > 1:
        if warn and jobs == 2:
            log.warning("replay: other threads are running: perception stays in this process")
        return False
    return True if jobs == 2 else None


def _two_cores() -> bool:
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return (cores or 1) >= 2


def _early_wanted(path: str | Path, speed: float | None, jobs: int | None) -> bool:
    possible = _fork_possible(speed, jobs, warn=False)  # (run() warns)
    if possible is not None:
        return possible
    try:
        return os.path.getsize(path) >= AHEAD_MIN_BYTES and _two_cores()
    except OSError:
        return False  # (reading it will say what is wrong)


def replayed(
    path: str | Path,
    *,
    config: Config | None = None,
    tlog: str | Path | None = None,
    speed: float | None = None,
    on_decision: Callable[[dict[str, Any], dict[str, Any] | None], None] | None = None,
    jobs: int | None = None,
) -> tuple[Replayer, ReplayResult]:
    """``Replayer(path, ...)`` and its :meth:`~Replayer.run`, with the perception process,
    when the replay will want one, started before the recording is read: the child then reads
    it and builds its stages itself, at the same time as this process, and neither has the
    other's copy of them (after a fork, the first write to each page either process had
    before it copies the page: ~1500 page faults fewer in this process for the ten-track
    recording, ~5 % of its replay). What it then replays is what the parent reads and builds
    from the same file and arguments; nothing runs between the two (a caller that changes the
    replayer before running it uses Replayer, which forks after)."""
    early = None
    if _early_wanted(path, speed, jobs):

        def work(writer: StepWriter) -> None:
            replayer = Replayer(path, config=config, tlog=tlog)
            _replay_collector()
            replayer._perception_child(writer)

        early = _start_child(work)
    try:
        replayer = Replayer(path, config=config, tlog=tlog, on_decision=on_decision)
    except BaseException:
        if early is not None:
            early.stop(kill=True)
        raise
    replayer._early = early
    return replayer, replayer.run(speed=speed, jobs=jobs)


def _replay_collector() -> None:
    """The collector as Replayer.run sets it for an unpaced replay (the early child's, which
    does not go through run)."""
    thresholds = gc.get_threshold()
    if gc.isenabled() and thresholds[0] != 0:
        gc.freeze()
        gc.set_threshold(*map(max, thresholds, REPLAY_GC_THRESHOLDS))


def replay_file(
    path: str | Path,
    *,
    config: Config | None = None,
    tlog: str | Path | None = None,
    speed: float | None = None,
    on_decision: Callable[[dict[str, Any], dict[str, Any] | None], None] | None = None,
    jobs: int | None = None,
) -> ReplayResult:
    """Replay one recording (see :class:`Replayer` and its :meth:`~Replayer.run`; the
    perception process, if any, started early: :func:`replayed`)."""
    return replayed(
        path, config=config, tlog=tlog, speed=speed, on_decision=on_decision, jobs=jobs
    )[1]


def _seq_ranges(seqs: list[int]) -> str:
    """``[3, 4, 5, 9]`` as ``"3-5, 9"`` (at most six ranges, then how many more)."""
    ranges: list[list[int]] = []
    for q in seqs:
        if ranges and q == ranges[-1][1] + 1:
            ranges[-1][1] = q
        else:
            ranges.append([q, q])
    text = [f"{a}" if a == b else f"{a}-{b}" for a, b in ranges[:6]]
    if len(ranges) > 6:
        text.append(f"{len(ranges) - 6} more ranges")
    return ", ".join(text)


def _unix_span(start_s: float, end_s: float) -> str:
    """``start_s``..``end_s`` (unix time) as UTC date-times, for a message."""
    import datetime

    def fmt(t: float) -> str:
        try:
            return datetime.datetime.fromtimestamp(t, datetime.UTC).strftime("%Y-%m-%d %H:%M:%S")
        except (OverflowError, OSError, ValueError):
            return f"{t:.0f} s"

    return f"{fmt(start_s)} to {fmt(end_s)} UTC"


@dataclass(slots=True)
class TlogSummary:
    """What a .tlog says about the vehicle side."""

    packets: int = 0
    duration_s: float = 0.0
    modes: list[tuple[float, str]] = field(default_factory=list)
    setpoints: int = 0
    status_texts: list[tuple[float, str]] = field(default_factory=list)
    poses: int = 0


def summarise_tlog(path: str | Path) -> TlogSummary:
    """Feed a .tlog through the link's session: modes, poses, setpoints and STATUSTEXT seen."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    now = [0.0]
    link = PymavlinkLink(
        LinkSettings(), transport=_NullTransport(), clock=lambda: now[0], run_timer=False
    )
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    out = TlogSummary()
    first: float | None = None
    last_mode: str | None = None
    for t, data in read_tlog(path):
        first = t if first is None else first
        now[0] = t
        out.packets += 1
        link.session.receive_data(data, t)
        st = link.state
        if st is not None and st.mode.name != last_mode:
            last_mode = st.mode.name
            out.modes.append((t - first, last_mode))
        try:
            msgs = parser.parse_buffer(data) or []
        except mavlink.MAVError:
            continue
        for msg in msgs:
            kind = msg.get_type()
            if kind == "SET_POSITION_TARGET_LOCAL_NED":
                out.setpoints += 1
            elif kind == "STATUSTEXT":
                out.status_texts.append((t - first, str(msg.text)))
        out.duration_s = t - first
    out.poses = len(link.poses)
    return out
