"""Reading recordings back: complete MCAP files, files cut short by a crash, and .tlog files.

:func:`read_recording` walks the file record by record and stops quietly at the first record that
is incomplete or fails its CRC (what a SIGKILL leaves behind), so every complete chunk is used.
"""

from __future__ import annotations

import io
import json
import logging
import struct
import zlib
from collections.abc import Collection, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Metadata
from numpy.typing import NDArray

from companion.errors import RecordingError
from companion.jit import kernel

log = logging.getLogger(__name__)

_DECODER = json.JSONDecoder()  # json.loads' own default decoder's settings
_MAGIC = bytes([0x89]) + b"MCAP0\r\n"
_RECORD_HEAD = struct.Struct("<BQ")  # opcode, length
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_CHUNK_HEAD = struct.Struct("<QQQII")  # start, end, uncompressed size, CRC, compression length
_U32, _U64 = struct.Struct("<I"), struct.Struct("<Q")
_RECORD_SIZE_LIMIT = 256 * 2**20  # beyond this, a length is damage (the writer's are ~256 kB)
_MESSAGE_OPCODE, _CHANNEL_OPCODE = int(Opcode.MESSAGE), int(Opcode.CHANNEL)
_CHUNK_OPCODE, _METADATA_OPCODE = int(Opcode.CHUNK), int(Opcode.METADATA)
_DATA_END_OPCODE, _FOOTER_OPCODE = int(Opcode.DATA_END), int(Opcode.FOOTER)


@dataclass(frozen=True, slots=True)
class RecordedMessage:
    """One recorded message: its topic, companion-clock time and payload."""

    topic: str
    time_s: float
    data: bytes
    encoding: str

    def json(self) -> Any:
        """The payload parsed as JSON (decisions and events)."""
        data = self.data
        if data[:1] == b"{" and data[1:2] != b"\x00":
            # what json.loads does with bytes that start so (its encoding sniff says UTF-8),
            # without the sniff: a replay parses ~3 of these per scan
            return _DECODER.decode(data.decode("utf-8", "surrogatepass"))
        return json.loads(data)


# RecordedMessage(topic, time_s, data, encoding) through its slots' setters: the reader makes
# one per recorded message (thousands a replay), and the frozen dataclass's __init__ costs
# twice as much (its object.__setattr__ per field)
_new_object = object.__new__
_SET_TOPIC, _SET_TIME_S, _SET_DATA, _SET_ENCODING = (
    RecordedMessage.__dict__[name].__set__ for name in ("topic", "time_s", "data", "encoding")
)
if RecordedMessage.__slots__ != ("topic", "time_s", "data", "encoding"):
    raise ImportError(f"_recorded_message expects other fields than {RecordedMessage.__slots__}")


def _recorded_message(topic: str, time_s: float, data: bytes, encoding: str) -> RecordedMessage:
    """``RecordedMessage(topic, time_s, data, encoding)``, every field by position."""
    m: RecordedMessage = _new_object(RecordedMessage)
    _SET_TOPIC(m, topic)
    _SET_TIME_S(m, time_s)
    _SET_DATA(m, data)
    _SET_ENCODING(m, encoding)
    return m


@dataclass(slots=True)
class Recording:
    """A recording's contents, in file order, and whether its end was missing."""

    messages: list[RecordedMessage] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    complete: bool = False  # the footer was read: the writer closed the file
    recovered_error: str | None = None  # why reading stopped early, for a truncated file
    # where a whole record failed to read (a CRC, a bad length: damage, not a cut end), and the
    # file's size: the bytes from there on were not read
    damaged_at_byte: int | None = None
    size_bytes: int = 0

    def topic(self, name: str) -> list[RecordedMessage]:
        return [m for m in self.messages if m.topic == name]

    def topics(self) -> set[str]:
        return {m.topic for m in self.messages}


def read_recording(path: str | Path, topics: Collection[str] | None = None) -> Recording:
    """Read every complete record of an MCAP file (tolerant of a cut-short end).

    ``topics``: keep only the messages of these topics (None: all). Every record is still read
    and checked (a damaged chunk ends the readable part either way); only the others' messages
    are not kept, which is what makes a summary that needs two topics of ten cheap.

    The file is walked here, record by record (the MCAP format: magic, then opcode u8, length
    u64 LE, body), rather than by mcap's StreamReader, which builds a stream object and a record
    object for every message and every index entry: most of a replay's reading time. Chunks are
    decompressed and checked against their CRC, the data section against its CRC when the
    writer stored one; indexes and the summary are skipped (they repeat what was read).
    """
    wanted = None if topics is None else frozenset(topics)
    p = Path(path)
    try:
        with open(p, "rb") as f:
            buf = f.read()
    except OSError as exc:
        raise RecordingError(f"cannot open recording {p}: {exc.strerror or exc}") from exc
    result = Recording(size_bytes=len(buf))
    walk = _Walk(wanted, result)
    try:
        walk.run(buf)
        result.complete = True
    except Exception as exc:  # any damage ends the readable part
        if not buf:
            raise RecordingError(
                f"{p} is empty (0 bytes): not a readable MCAP recording (its writer never "
                "wrote to it: killed at start, or a disk full?)"
            ) from exc
        if not result.messages and not walk.channels:
            why = (
                f"{exc}, before its first complete message (the file is {len(buf)} bytes: "
                "cut short or damaged there)"
                if buf.startswith(_MAGIC)
                else f"{type(exc).__name__}: {exc}"
            )
            raise RecordingError(f"{p} is not a readable MCAP recording: {why}") from exc
        result.recovered_error = f"{type(exc).__name__}: {exc}"
        result.damaged_at_byte = walk.damaged_at
        if walk.damaged_at is None:
            log.warning(
                "%s is cut short (%s); using the %d complete messages",
                p,
                result.recovered_error,
                len(result.messages),
            )
        else:  # the rest of the file is there but not read: say so, it is not a killed run
            log.warning(
                "%s is damaged at byte %d of %d (%s); using the %d messages before it, the "
                "rest of the file is not read",
                p,
                walk.damaged_at,
                len(buf),
                result.recovered_error,
                len(result.messages),
            )
    return result


class _Walk:
    """One pass over an MCAP file's records (see :func:`read_recording`)."""

    def __init__(self, wanted: frozenset[str] | None, result: Recording) -> None:
        self.wanted = wanted
        self.result = result
        self.channels: dict[int, Channel] = {}
        # channel id -> (topic, encoding) if its messages are kept, else None
        self.kept: dict[int, tuple[str, str] | None] = {}
        self.damaged_at: int | None = None  # a whole record that could not be read starts here
        self._rows = np.empty((_CHUNK_ROWS, _CHUNK_ROW), np.uint64)  # (_chunk_records' rows)

    def run(self, buf: bytes) -> None:
        """Raises at the first damage (the messages read so far stay in the result)."""
        if buf[: len(_MAGIC)] != _MAGIC:
            raise RecordingError("no MCAP magic at the start")
        view = memoryview(buf)
        n = len(buf)
        pos = len(_MAGIC)
        while True:
            if pos == n:  # every record whole, the summary and footer never written
                raise RecordingError(
                    f"the file ends after its last complete record (byte {pos}) without its "
                    "summary and footer: the writer never closed it (killed?)"
                )
            if pos + _RECORD_HEAD.size > n:
                raise RecordingError(f"the file ends inside a record header at byte {pos}")
            opcode, length = _RECORD_HEAD.unpack_from(buf, pos)
            if length > _RECORD_SIZE_LIMIT:
                raise RecordingError(f"a record of {length} bytes at byte {pos} (damaged)")
            body = pos + _RECORD_HEAD.size
            end = body + length
            if end > n:
                raise RecordingError(f"the file ends inside a record at byte {pos}")
            try:
                if opcode == _CHUNK_OPCODE:
                    self._chunk(view[body:end])
                elif opcode == _MESSAGE_OPCODE:  # written outside a chunk
                    self._message(buf, body, end)
                elif opcode == _CHANNEL_OPCODE:
                    self._channel(buf[body:end])
                elif opcode == _METADATA_OPCODE:
                    md = Metadata.read(ReadDataStream(io.BytesIO(buf[body:end])))
                    self.result.metadata[md.name] = dict(md.metadata)
                elif opcode == _DATA_END_OPCODE:
                    (crc,) = _U32.unpack_from(buf, body)
                    if crc != 0 and zlib.crc32(view[:pos]) != crc:
                        raise RecordingError("the data section fails its CRC")
                elif opcode == _FOOTER_OPCODE:
                    if buf[end : end + len(_MAGIC)] != _MAGIC:
                        raise RecordingError("no MCAP magic after the footer")
                    return
            except Exception:
                self.damaged_at = pos  # the record is all there and cannot be read: damage
                raise
            pos = end  # header, indexes, statistics, summary: skipped

    def _channel(self, body: bytes) -> None:
        record = Channel.read(ReadDataStream(io.BytesIO(body)))
        self.channels[record.id] = record
        use = self.wanted is None or record.topic in self.wanted
        self.kept[record.id] = (record.topic, record.message_encoding) if use else None

    def _message(self, data: bytes, body: int, end: int) -> None:
        if end - body < _MESSAGE_HEAD.size:
            raise RecordingError(f"a message record of {end - body} bytes is too short")
        channel_id, _, log_time, _ = _MESSAGE_HEAD.unpack_from(data, body)
        ch = self.kept.get(channel_id)
        if ch is not None:
            payload = data[body + _MESSAGE_HEAD.size : end]
            self.result.messages.append(_recorded_message(ch[0], log_time / 1e9, payload, ch[1]))

    def _chunk(self, body: memoryview) -> None:
        """A chunk: message start and end times u64, uncompressed size u64, uncompressed CRC
        u32, compression (a u32-prefixed string), records (u64-prefixed bytes)."""
        _, _, size, crc, name_len = _CHUNK_HEAD.unpack_from(body, 0)
        at = _CHUNK_HEAD.size
        compression = str(body[at : at + name_len], "utf-8")
        at += name_len
        (data_len,) = _U64.unpack_from(body, at)
        at += _U64.size
        if at + data_len > len(body):
            raise RecordingError("a chunk's records run past the chunk")
        packed = body[at : at + data_len]
        if compression == "zstd":  # what the recorder writes
            data: bytes = zstandard.decompress(packed, size)
        elif compression == "lz4":  # another tool's recording
            try:
                import lz4.frame  # type: ignore[import-untyped]
            except ImportError as exc:
                raise RecordingError("the recording is lz4-compressed: install lz4") from exc
            data = lz4.frame.decompress(packed)
        elif compression == "":
            data = bytes(packed)
        else:
            raise RecordingError(f"unknown chunk compression {compression!r}")
        if crc != 0 and zlib.crc32(data) != crc:
            raise RecordingError("a chunk fails its CRC")
        if self._chunk_records(data):
            return
        # (a record the compiled walk declined: one by one, to raise where it is damaged)
        n = len(data)
        pos = 0
        while pos < n:
            opcode, length = _RECORD_HEAD.unpack_from(data, pos)
            start = pos + _RECORD_HEAD.size
            end = start + length
            if end > n:
                raise RecordingError(f"a record of {length} bytes runs past its chunk's end")
            if opcode == _MESSAGE_OPCODE:
                self._message(data, start, end)
            elif opcode == _CHANNEL_OPCODE:
                self._channel(data[start:end])
            pos = end  # schemas and unknown records: skipped, as mcap's reader skips them

    def _chunk_records(self, data: bytes) -> bool:
        """The chunk's records (``data``, decompressed) as :meth:`_chunk`'s loop reads them, the
        records' bounds found by one compiled walk (:func:`_chunk_records_kernel`) and the
        messages made in one loop; False, nothing read, when the walk finds a record that loop
        would raise on (it then reads the chunk, and raises where it did)."""
        rows = self._rows
        k = _chunk_records_kernel(data, rows)
        if k > rows.shape[0]:  # (more records than rows: room for them all, then again)
            rows = self._rows = np.empty((k, _CHUNK_ROW), np.uint64)
            k = _chunk_records_kernel(data, rows)
        if k < 0:
            return False
        kept = self.kept
        append = self.result.messages.append
        head = _MESSAGE_HEAD.size
        opcodes, starts, ends, channel_ids, log_times = rows[:k].T.tolist()
        for opcode, start, end, channel_id, log_time in zip(
            opcodes, starts, ends, channel_ids, log_times, strict=True
        ):
            if opcode == _MESSAGE_OPCODE:  # (_message, its checks made by the walk)
                ch = kept.get(channel_id)
                if ch is not None:
                    append(
                        _recorded_message(ch[0], log_time / 1e9, data[start + head : end], ch[1])
                    )
            elif opcode == _CHANNEL_OPCODE:
                self._channel(data[start:end])
        return True


# _chunk_records_kernel's row per record: opcode, body start, end, and for a message its
# channel id and log time (ns)
_CHUNK_ROW = 5
_CHUNK_ROWS = 1024  # rows a walk starts with (a chunk of the recorder's holds ~150 records)


@kernel("int64(Bytes(uint8, 1, 'C', readonly=True), uint64[:, ::1])")
def _chunk_records_kernel(data: bytes, rows: NDArray[np.uint64]) -> int:  # pragma: no cover
    """The records of a decompressed chunk (opcode u8, length u64 LE, body), in order: per
    record (opcode, body start, body end, channel id, log time) into ``rows`` (the last two
    for a message record only: its u16 channel id and u64 log time, little endian; 0 else).
    Returns how many; more than ``rows`` holds: only that count is meaningful (call again with
    as many rows); -1 when :meth:`_Walk._chunk`'s loop would raise on a record (a header or a
    body past the chunk's end, a message shorter than its 22-byte head)."""
    n = len(data)
    pos = 0
    k = 0
    while pos < n:
        if n - pos < 9:
            return -1
        opcode = data[pos]
        length = np.uint64(0)
        for q in range(8):
            length |= np.uint64(data[pos + 1 + q]) << np.uint64(8 * q)
        start = pos + 9
        if length > np.uint64(n - start):
            return -1
        end = start + int(np.int64(length))  # (below n - start: an int64)
        channel_id = np.uint64(0)
        log_time = np.uint64(0)
        if opcode == _MESSAGE_OPCODE:  # channel id u16, sequence u32, log time u64, ...
            if end - start < 22:
                return -1
            channel_id = np.uint64(data[start]) | (np.uint64(data[start + 1]) << np.uint64(8))
            for q in range(8):
                log_time |= np.uint64(data[start + 6 + q]) << np.uint64(8 * q)
        if k < rows.shape[0]:
            rows[k, 0] = opcode
            rows[k, 1] = start
            rows[k, 2] = end
            rows[k, 3] = channel_id
            rows[k, 4] = log_time
        k += 1
        pos = end
    return k


# -- MAVLink telemetry logs (.tlog) ----------------------------------------------------------------
_TLOG_STAMP = struct.Struct(">Q")


def _mavlink_packet_length(buf: bytes, i: int) -> int | None:
    """Length of the MAVLink packet starting at ``buf[i]``, or None if it is not a start byte."""
    if i + 2 > len(buf):
        return None
    magic = buf[i]
    if magic == 0xFE:  # v1: magic len seq sys comp msgid payload crc(2)
        return 6 + buf[i + 1] + 2
    if magic == 0xFD:  # v2: magic len incompat compat seq sys comp msgid(3) payload crc(2) [sig 13]
        if i + 3 > len(buf):
            return None
        signed = buf[i + 2] & 0x01
        return 10 + buf[i + 1] + 2 + (13 if signed else 0)
    return None


def _tlog_packet_ok(buf: bytes, i: int, n: int) -> bool:
    """Whether the ``n`` bytes at ``buf[i]`` are a MAVLink packet of a known id whose CRC holds.

    A start byte and a length alone are found in any file (random bytes hold one every 128):
    without the CRC a damaged or foreign file yields "packets" with stamps thousands of years
    apart, and replay's timers would then run through all of them. An id outside the dialect
    cannot be checked, and nothing downstream could parse it either: skipped as damage."""
    from companion.autopilot.codec import _CRC_EXTRA_BYTE, mcrf4xx_crc

    if buf[i] == 0xFE:  # v1: the id is byte 5; the CRC covers bytes 1..end-2
        msg_id, crc_end = buf[i + 5], i + n
    else:  # v2: 24-bit id at 7..9; a signature (13 bytes) follows the CRC
        if n < 12:
            return False
        msg_id = buf[i + 7] | buf[i + 8] << 8 | buf[i + 9] << 16
        crc_end = i + n - (13 if buf[i + 2] & 0x01 else 0)
    extra = _CRC_EXTRA_BYTE.get(msg_id)
    if extra is None:
        return False
    crc = mcrf4xx_crc(buf[i + 1 : crc_end - 2] + extra)
    return bool(crc == buf[crc_end - 2] | (buf[crc_end - 1] << 8))


def read_tlog(path: str | Path) -> Iterator[tuple[float, bytes]]:
    """(unix time in s, packet bytes) for each packet of a .tlog (8-byte BE us stamp + packet).

    A damaged entry is skipped by hunting for the next stamp + packet whose CRC holds. A file
    with no such packet at all is not a .tlog: RecordingError, naming the file.
    """
    p = Path(path)
    try:
        buf = p.read_bytes()
    except OSError as exc:
        raise RecordingError(f"cannot open telemetry log {p}: {exc.strerror or exc}") from exc
    i = 0
    skipped = 0
    found = 0
    while i + 8 < len(buf):
        (stamp_us,) = _TLOG_STAMP.unpack_from(buf, i)
        n = _mavlink_packet_length(buf, i + 8)
        if n is None or i + 8 + n > len(buf) or not _tlog_packet_ok(buf, i + 8, n):
            i += 1
            skipped += 1
            continue
        found += 1
        yield stamp_us / 1e6, buf[i + 8 : i + 8 + n]
        i += 8 + n
    if not found:
        raise RecordingError(
            f"{p} holds no MAVLink packet ({len(buf)} bytes): not a .tlog "
            "(8-byte big-endian microsecond stamps, each before one MAVLink packet)"
        )
    if skipped:
        log.warning("%s: skipped %d bytes that were not stamp+packet", p, skipped)
