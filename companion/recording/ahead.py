"""Replay's perception, run ahead of the rest in a second process (``selfprotect replay --jobs 2``).

Why: perception (the points and segments, the tracker, the snapshot) is about a third of a
replayed scan's time, and what it makes depends only on the recording (the scans, the poses,
the encoder's tilt), never on a decision. So a second process can run it ahead, on the other
core, while this one runs the solver, the policy, the link and the comparison. The decisions
are the same: the same code makes the same outcomes, and they are handed over bit for bit
(:mod:`companion.perception.transfer`).

How (:meth:`companion.recording.replay.Replayer.run`): the replayer forks once it is set up
(the recording read, the stages built), so the child starts from the same state. The child runs
the same replay loop with the core's ``on_scan`` replaced by perception alone: the two calls
the daemon's pipeline makes, on the same pose window (:func:`perceive_only`). Each call's
outcome goes into a :class:`StepWriter`, which sends them down a pipe a batch at a time, with
the recorded decisions the loop read and the stamps of the scans it decoded (which the parent
then need not read or decode again: a scan's stamp is all the parent reads of it). In the
parent, :class:`PerceptionAhead` stands in for the pipeline's perception: each call takes the
next outcome, after checking that it is the outcome of this very call (the same scanner, scan
time, pose count and newest pose; the same snapshot time). An outcome that does not match, the
child gone, or an exception it could not send raises :class:`AheadLost`, and the replayer starts
again in one process.

A frame on the pipe: a header (three little-endian uint32: the frame's snapshots, their tracks
in all, the byte count of the pickled outcomes), then the snapshots' arrays
(:class:`~companion.perception.transfer.SnapshotPacker`'s, first, so that they are aligned as
read), then the pickled list of outcomes. Making and reading frames does no I/O
(:func:`frame_bytes`, :func:`frame_outcomes`); the pipe is :func:`pipe_reader`'s and the
replayer's.
"""

from __future__ import annotations

import math
import os
import pickle
import struct
from collections.abc import Callable, Iterator
from typing import Any

from companion.daemon.core import POSE_WINDOW_S
from companion.perception import Perception, PerceptionSnapshot, ScanResult
from companion.perception.slots import slot_setters
from companion.perception.transfer import SnapshotPacker, SnapshotRows, batch_total_bytes
from companion.recording.packed import Packed
from drivers.lms2xx.scan import Scan

HEADER = struct.Struct("<III")  # snapshots, tracks, pickled outcome bytes
# snapshots in a frame: FIRST_BATCH in the first, each frame's twice the one before's up to
# BATCH (~0.15 MB with ten tracks; 64 and 128 gave less): the parent waits for the first ones
# (the child's first scans are its slowest: their pages copied after the fork, the first
# batches of each kind decoded), so they are small
FIRST_BATCH = 2
BATCH = 32
# outcomes in a frame at most, whatever its snapshots: a stretch of scanner chunks or recorded
# decisions without a scan decided (a gap in the scans, another scanner's decisions) is sent
# on, not held until the next snapshot while the parent waits
OUTCOMES_MAX = 8 * BATCH
PIPE_BYTES = 1 << 20  # asked of the pipe (Linux: F_SETPIPE_SZ): how far the child may run ahead

# the outcomes: (kind, the call's key..., what it made); the kinds from _CONTROL on are the
# child's own news, not a call's outcome
SCANNED = 0  # (SCANNED, scanner, received_s, n_poses, newest pose_s, accepted, reason, n_points)
SNAPSHOT = 1  # (SNAPSHOT, now_s, n_poses, head)
RECORD = 2  # (RECORD, msgpack bytes, head): a recorded decision as json_as_msgpack read it
RECORD_OTHER = 3  # (RECORD_OTHER, the record): one it read otherwise (a dict, or unread: None)
FAILED = 4  # (FAILED, which call: SCANNED or SNAPSHOT, its key, the exception)
SCANS = 5  # (SCANS, scanner, the received_s of each scan decoded from one recorded chunk)
_CONTROL = 6
END = 6  # (END, the child's CPU seconds): the child's replay is over
BROKEN = 7  # (BROKEN, what): the child's replay stopped on an error
UNSENDABLE = 8  # (UNSENDABLE, what): an outcome that could not be sent

Frame = tuple[SnapshotRows, list[Any]]

# ScanResult(accepted, reason, n_points, (), ()) through its slots' setters (one a scan)
_set_accepted, _set_reason, _set_n_points, _set_measurements, _set_pairs, _set_points = (
    slot_setters(ScanResult, ("accepted", "reason", "n_points", "measurements", "pairs", "points"))
)
_new_object = object.__new__
# (Scan's own slot setter for received_s: the parent's stand-in scans, PerceptionAhead.scans)
_set_scan_received_s = Scan.__dict__["received_s"].__set__
_new_tuple = tuple.__new__


class AheadLost(BaseException):
    """The perception process cannot be followed any further: the replay starts again in one
    process (Replayer.run). A BaseException, not an Exception, because it is raised inside
    the pipeline, whose failures the daemon core catches and records as a scan not processed:
    this one must leave the replay loop instead."""


def _newest_s(poses: Any) -> float:
    return poses[-1].time_s if len(poses) else -math.inf  # type: ignore[no-any-return]


def frame_bytes(snapshots: int, tracks: int, arrays: list[Any], outcomes: list[Any]) -> bytes:
    """One frame: the header, the snapshots' arrays (SnapshotPacker.take's), the outcomes."""
    pickled = pickle.dumps(outcomes, protocol=pickle.HIGHEST_PROTOCOL)
    return b"".join(
        (HEADER.pack(snapshots, tracks, len(pickled)), *(a.data for a in arrays), pickled)
    )


def frame_body_bytes(header: tuple[int, int, int]) -> int:
    """The byte count of a frame's body (after its header)."""
    snapshots, tracks, n_pickled = header
    return batch_total_bytes(snapshots, tracks) + n_pickled


def frame_outcomes(body: bytearray, header: tuple[int, int, int]) -> Frame:
    """A frame's snapshots' arrays (views of ``body``: a bytearray, writable, its start
    aligned) and its outcomes."""
    snapshots, tracks, n_pickled = header
    start = batch_total_bytes(snapshots, tracks)
    outcomes: list[Any] = pickle.loads(memoryview(body)[start : start + n_pickled])
    return SnapshotRows(body, 0, snapshots, tracks), outcomes


class StepWriter:
    """The child's side: each perception outcome, then the frames (``write``: the pipe's)."""

    def __init__(self, write: Callable[[bytes], None]) -> None:
        self._write = write
        self._outcomes: list[Any] = []
        self._packer = SnapshotPacker()
        self._limit = FIRST_BATCH

    def scanned(self, scanner: str, scan: Scan, poses: Any, result: ScanResult) -> None:
        self._outcomes.append(
            (SCANNED, scanner, scan.received_s, len(poses), _newest_s(poses),
             result.accepted, result.reason, result.n_points)
        )  # fmt: skip

    def scans(self, scanner: str, scans: list[Scan]) -> None:
        """The scans decoded from one recorded chunk of ``scanner``'s (often none or one): their
        stamps are all the parent needs of them (:meth:`PerceptionAhead.scans`)."""
        outcomes = self._outcomes
        outcomes.append((SCANS, scanner, tuple([scan.received_s for scan in scans])))
        if len(outcomes) >= OUTCOMES_MAX:
            self.flush()

    def snapshot(self, now_s: float, poses: Any, snap: PerceptionSnapshot) -> None:
        packer = self._packer
        try:
            head = packer.add(snap)
        except TypeError as exc:
            self.unsendable(f"snapshot: {exc}")
            return
        self._outcomes.append((SNAPSHOT, now_s, len(poses), head))
        if packer.snapshots >= self._limit:
            self.flush()

    def passing_records(self, records: Iterator[Any], unread: object) -> Iterator[Any]:
        """``records`` (the replay loop's recorded decisions, one at each /decisions message,
        as replay read them: Packed, a dict, or ``unread``), each also sent, so that the parent
        need not read them again."""
        for rec in records:
            outcomes = self._outcomes  # (a new list after each flush)
            if type(rec) is Packed:
                outcomes.append((RECORD, rec.data, rec.head))
            else:
                outcomes.append((RECORD_OTHER, None if rec is unread else rec))
            if len(outcomes) >= OUTCOMES_MAX:
                self.flush()
            yield rec

    def failed(self, call: int, key: tuple[Any, ...], exc: Exception) -> None:
        try:  # sent as it is when it comes back as it went (most do)
            pickle.loads(pickle.dumps(exc, protocol=pickle.HIGHEST_PROTOCOL))
        except Exception:
            self.unsendable(f"{type(exc).__name__}: {exc}")
            return
        self._outcomes.append((FAILED, call, key, exc))
        self.flush()  # (rare: sent at once)

    def unsendable(self, what: str) -> None:
        self._outcomes.append((UNSENDABLE, what))
        self.flush()

    def end(self, cpu_s: float) -> None:
        self._outcomes.append((END, cpu_s))
        self.flush()

    def broken(self, what: str) -> None:
        self._outcomes.append((BROKEN, what))
        self.flush()

    def flush(self) -> None:
        if not self._outcomes:
            return
        packer = self._packer
        snapshots, tracks = packer.snapshots, packer.tracks
        data = frame_bytes(snapshots, tracks, packer.take(), self._outcomes)
        self._outcomes = []
        self._limit = min(BATCH, 2 * self._limit)
        self._write(data)


def perceive_only(
    perception: Perception,
    scan_inputs: Callable[[], tuple[Any, Any, Any]],
    clock: Callable[[], float],
    writer: StepWriter,
) -> Callable[[str, Scan], None]:
    """The child's ``DaemonCore.on_scan``: what the pipeline asks of perception for the scan
    (``process_scan`` on the pose window since POSE_WINDOW_S before the scan, then
    ``snapshot`` at the core's time), as DaemonCore.on_scan and ScanPipeline.decide ask it;
    the outcomes to ``writer``. Returns None, as the core does for a scan it did not decide."""

    def on_scan(scanner: str, scan: Scan) -> None:
        now_s = clock()
        history = scan_inputs()[1]
        poses = history.recent(scan.received_s - POSE_WINDOW_S)
        try:
            result = perception.process_scan(scan, poses, scanner)
        except Exception as exc:
            writer.failed(SCANNED, (scanner, scan.received_s, len(poses), _newest_s(poses)), exc)
            return
        writer.scanned(scanner, scan, poses, result)
        try:
            snap = perception.snapshot(now_s, poses)
        except Exception as exc:
            writer.failed(SNAPSHOT, (now_s, len(poses)), exc)
            return
        writer.snapshot(now_s, poses, snap)

    return on_scan


class PerceptionAhead:
    """The parent's side: the pipeline's perception, its outcomes read from the child.

    ``read_frame`` gives the next frame, or raises AheadLost when there is none (the child
    gone). A frame's arrays stay alive as long as a snapshot made of them does (views). The
    checks compare the call's key with the outcome's as tuples: a NaN stamp (a new float
    object each time) never matches, and the replay starts over in one process, which is
    slower but right."""

    def __init__(self, read_frame: Callable[[], Frame]) -> None:
        self._read_frame = read_frame
        self._outcomes: Iterator[Any] = iter(())
        self._rows: SnapshotRows | None = None
        self.ended = False
        self.child_cpu_s: float | None = None

    def _next(self) -> Any:
        item = next(self._outcomes, None)
        if item is not None and 0 <= item[0] < _CONTROL:
            return item  # (the usual case)
        while item is None:
            if self.ended:
                raise AheadLost("it ended before this replay did")
            self._rows, outcomes = self._read_frame()
            self._outcomes = iter(outcomes)
            item = next(self._outcomes, None)
        kind = item[0]
        if not 0 <= kind <= UNSENDABLE:
            raise AheadLost(f"an outcome of unknown kind {kind!r}")
        if kind == END:
            self.ended = True
            self.child_cpu_s = float(item[1])
            return self._next()
        if kind == BROKEN:
            raise AheadLost(f"its replay stopped: {item[1]}")
        if kind == UNSENDABLE:
            raise AheadLost(f"it could not send an outcome ({item[1]})")
        return item

    def process_scan(
        self,
        scan: Scan,
        poses: Any,
        scanner: str | None = None,
        ground_down_m: float | None = None,
    ) -> ScanResult:
        item = self._next()
        n = len(poses)  # (_newest_s, inlined: once a scan)
        key = (scanner, scan.received_s, n, poses[-1].time_s if n else -math.inf)
        if item[0] == SCANNED and item[1:5] == key and ground_down_m is None:
            # ScanResult(accepted, reason, n_points, (), ()) without the frozen __init__: the
            # pipeline reads accepted and n_points (the points, measurements and pairs stay
            # in the child)
            result: ScanResult = _new_object(ScanResult)
            _set_accepted(result, item[5])
            _set_reason(result, item[6])
            _set_n_points(result, item[7])
            _set_measurements(result, ())
            _set_pairs(result, ())
            _set_points(result, None)
            return result
        if item[0] == FAILED and item[1] == SCANNED and item[2] == key:
            raise item[3]
        raise AheadLost(f"its outcome {item[:5]!r} is not that of the scan asked for {key!r}")

    def snapshot(self, now_s: float, poses: Any) -> PerceptionSnapshot:
        item = self._next()
        rows = self._rows
        if item[0] == SNAPSHOT and item[1] == now_s and item[2] == len(poses) and rows:
            return rows.next(item[3])
        if item[0] == FAILED and item[1] == SNAPSHOT and item[2] == (now_s, len(poses)):
            raise item[3]
        raise AheadLost(
            f"its outcome {item[:3]!r} is not that of the snapshot asked for ({now_s!r} s, "
            f"{len(poses)} poses)"
        )

    def scans(self, scanner: str) -> list[Scan]:
        """The scans the child decoded from the recorded chunk of ``scanner``'s that the
        replay loop meets now, as the parent uses them: stand-ins that hold only their stamp
        (``received_s``, the one field the core, the pipeline and this stand-in read of a scan
        in the parent; perception, which reads the rest, is the child's). Reading any other
        field of one raises AttributeError."""
        item = self._next()
        if item[0] != SCANS or item[1] != scanner:
            raise AheadLost(f"its outcome {item[:2]!r} is not the scans of {scanner!r}")
        out = []
        for received_s in item[2]:
            scan = _new_object(Scan)
            _set_scan_received_s(scan, received_s)
            out.append(scan)
        return out

    def records(self, unread: object) -> Iterator[Any]:
        """The recorded decisions the child read (its :meth:`StepWriter.passing_records`), in
        the same forms (``unread`` for one it could not read)."""
        while True:
            item = self._next()
            kind = item[0]
            if kind == RECORD:
                yield _new_tuple(Packed, (item[1], item[2]))
            elif kind == RECORD_OTHER:
                yield unread if item[1] is None else item[1]
            else:
                raise AheadLost(f"its outcome {item[:3]!r} is not a recorded decision's")

    def drain(self) -> int:
        """Read to the child's END (its CPU time), after the replay; how many outcomes were
        left over, for no call (none, when the child followed the same loop)."""
        left = 0
        while not self.ended:
            try:
                self._next()
            except AheadLost:
                break
            left += 1
        return left


def pipe_reader(fd: int) -> Callable[[], Frame]:
    """PerceptionAhead's ``read_frame`` on the read end of a pipe (blocking reads)."""

    def read_exact(n: int) -> bytearray:
        buf = bytearray(n)
        view = memoryview(buf)
        got = 0
        while got < n:
            k = os.readv(fd, [view[got:]])
            if k == 0:
                raise AheadLost("it stopped without saying so (the pipe closed)")
            got += k
        return buf

    def read_frame() -> Frame:
        header: tuple[int, int, int] = HEADER.unpack(read_exact(HEADER.size))
        return frame_outcomes(read_exact(frame_body_bytes(header)), header)

    return read_frame
