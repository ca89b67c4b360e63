"""Reading recordings back: complete MCAP files, files cut short by a crash, and .tlog files.

:func:`read_recording` walks the file record by record and stops at the first record that is
incomplete (what a SIGKILL leaves behind: a cut) or damaged (it fails its CRC, its length
contradicts its own fields, ...: the rest of the file is there but unread), so every complete
chunk before it is used; :class:`_Walk` says how the two are told apart.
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
from typing import Any, NoReturn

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
_CHUNK_INDEX_AT = struct.Struct("<QQ")  # a chunk index's chunk offset and record length
_FOOTER = struct.Struct("<BQQQI")  # opcode, length, summary start, summary offset start, CRC
_FOOTER_CRC_END = 1 + 8 + 8 + 8  # the footer's CRC covers it up to its CRC field
# beyond this, a length is damage: no record of any writer we read is this large (the
# recorder's chunks are ~CHUNK_BACKSTOP x 64 KiB, mcap's Writer's ~1 MiB)
_RECORD_SIZE_LIMIT = 256 * 2**20
_MESSAGE_OPCODE, _CHANNEL_OPCODE = int(Opcode.MESSAGE), int(Opcode.CHANNEL)
_CHUNK_OPCODE, _METADATA_OPCODE = int(Opcode.CHUNK), int(Opcode.METADATA)
_DATA_END_OPCODE, _FOOTER_OPCODE = int(Opcode.DATA_END), int(Opcode.FOOTER)
_HEADER_OPCODE, _CHUNK_INDEX_OPCODE = int(Opcode.HEADER), int(Opcode.CHUNK_INDEX)
OUR_LIBRARY = "selfprotect"  # the Header's library in the files the Recorder writes
# Each record's body as the MCAP spec lays it out, by opcode: fixed bytes (a count) and
# length-prefixed fields (_P4: a u32 byte count then those bytes; _P8: a u64 count), in order,
# so a body's fields imply its length; a message's data runs to the record's end (None).
_P4, _P8 = -4, -8
_LAYOUTS: dict[int, tuple[int, ...] | None] = {
    int(Opcode.HEADER): (_P4, _P4),  # profile, library
    int(Opcode.FOOTER): (8 + 8 + 4,),
    int(Opcode.SCHEMA): (2, _P4, _P4, _P4),  # id, name, encoding, data
    int(Opcode.CHANNEL): (2 + 2, _P4, _P4, _P4),  # ids, topic, encoding, metadata map
    int(Opcode.MESSAGE): None,
    int(Opcode.CHUNK): (8 + 8 + 8 + 4, _P4, _P8),  # times, size, CRC; compression; records
    int(Opcode.MESSAGE_INDEX): (2, _P4),  # channel id, entries
    # times, chunk offset and length; message index offsets; their length; compression; sizes
    int(Opcode.CHUNK_INDEX): (8 * 4, _P4, 8, _P4, 8 + 8),
    int(Opcode.ATTACHMENT): (8 + 8, _P4, _P4, _P8, 4),  # times, name, media type, data, CRC
    int(Opcode.ATTACHMENT_INDEX): (8 * 5, _P4, _P4),
    int(Opcode.STATISTICS): (8 + 2 + 4 * 4 + 8 + 8, _P4),  # counts, times; per-channel counts
    int(Opcode.METADATA): (_P4, _P4),  # name, map
    int(Opcode.METADATA_INDEX): (8 + 8, _P4),  # offset, length, name
    int(Opcode.SUMMARY_OFFSET): (1 + 8 + 8,),
    int(Opcode.DATA_END): (4,),
}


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
    # where a record failed to read (a CRC, a bad length: damage, not a cut end), and the
    # file's size: the bytes from there on were not read
    damaged_at_byte: int | None = None
    size_bytes: int = 0
    # every record, the footer included, was read; only the closing magic after the footer is
    # cut short or damaged (``complete`` stays False: other readers reject such a file)
    records_complete: bool = False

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
        name = RecordingError.__name__ if isinstance(exc, _CutError) else type(exc).__name__
        result.recovered_error = f"{name}: {exc}"
        result.damaged_at_byte = walk.damaged_at
        result.records_complete = walk.records_complete
        if walk.records_complete:
            log.warning(
                "%s lacks its closing magic (%s); every record was read (%d messages)",
                p,
                result.recovered_error,
                len(result.messages),
            )
        elif walk.damaged_at is None:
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


class _CutError(RecordingError):
    """The walk stops with nothing after it left unread: the file ends where its writer stopped
    (a killed run), or only the closing magic after the footer is cut or wrong. Not damage."""


class _Walk:
    """One pass over an MCAP file's records (see :func:`read_recording`).

    Cut or damaged? The walk stops at the first record it cannot read. That is a cut when the
    file ends there (a killed writer: nothing was written after it; exit 0) or damage when the
    bytes there are not what the writer wrote (what follows may be whole, but it is not read:
    ``damaged_at``, exit 5). A cut removes the file's end and never changes a byte before it,
    and a record's fields (their length prefixes, ``_LAYOUTS``) repeat its length, so:

    - a record that ends inside the file and cannot be read is damage (a CRC, ...);
    - a record header whose length no writer writes is damage, wherever the record ends: over
      ``_RECORD_SIZE_LIMIT``, or shorter than its own fields say; in a file the Recorder wrote
      (the Header's library is ``OUR_LIBRARY``: its records are exactly as long as their fields,
      it writes only the spec's opcodes), any other length than the fields', or an opcode the
      spec lacks. (Another writer may append fields the spec does not have yet, and records of
      opcodes it lacks, which the spec's readers skip: so does this one.);
    - a record that runs past the end of the file, or a header cut short, is a cut, unless the
      file is closed: it ends in a footer and the magic, its summary CRC stored and holding,
      so the writer finished it and nothing was cut (then damage). In a closed file a
      data-section record must also end by the summary's start, and each chunk the summary's
      chunk indexes name must be where the walk reads a chunk record (else damage: an opcode
      or a length damaged, in any writer's file);
    - the file ending in nothing but zero bytes from a record's start is a cut (space its
      writer never wrote: a power loss), and so is a file whose footer was read but whose
      closing magic after it is cut or wrong (``records_complete``: nothing is missing).

    So a cut of the Recorder's file is never damage (its bytes before the cut are as written),
    and its damaged lengths and opcodes are. Undecidable, so taken for a cut: in an unclosed
    file of another writer, a length damaged to a larger value under the limit and running past
    the end of the file (its fields may be longer than the spec's), and an unknown opcode there.
    """

    def __init__(self, wanted: frozenset[str] | None, result: Recording) -> None:
        self.wanted = wanted
        self.result = result
        self.channels: dict[int, Channel] = {}
        # channel id -> (topic, encoding) if its messages are kept, else None
        self.kept: dict[int, tuple[str, str] | None] = {}
        self.damaged_at: int | None = None  # a record that could not be read starts here
        self.records_complete = False  # (the footer read, the closing magic cut or wrong)
        self.ours = False  # the Header's library is OUR_LIBRARY
        self.closed = False  # the file ends in a footer and magic whose summary CRC holds
        self.data_end = 0  # (closed) where the summary (or the footer) starts
        # (closed) the summary's chunk indexes: (offset, record length) of each chunk
        self.indexed: list[tuple[int, int]] = []
        self.next_indexed = 0  # the first of `indexed` not yet met
        self._rows = np.empty((_CHUNK_ROWS, _CHUNK_ROW), np.uint64)  # (_chunk_records' rows)

    def run(self, buf: bytes) -> None:
        """Raises at the first cut (:class:`_CutError`) or damage (``damaged_at`` set); the messages
        read so far stay in the result."""
        if buf[: len(_MAGIC)] != _MAGIC:
            raise RecordingError("no MCAP magic at the start")
        closed = _closed_file(buf)
        if closed is not None:
            self.closed = True
            self.data_end, self.indexed = closed
        view = memoryview(buf)
        pos = len(_MAGIC)
        while True:
            try:
                opcode, body, end = self._record(buf, pos)
                if opcode == _CHUNK_OPCODE:
                    self._chunk(view[body:end])
                elif opcode == _MESSAGE_OPCODE:  # written outside a chunk
                    self._message(buf, body, end)
                elif opcode == _CHANNEL_OPCODE:
                    self._channel(buf[body:end])
                elif opcode == _METADATA_OPCODE:
                    md = Metadata.read(ReadDataStream(io.BytesIO(buf[body:end])))
                    self.result.metadata[md.name] = dict(md.metadata)
                elif opcode == _HEADER_OPCODE and pos == len(_MAGIC):
                    (profile,) = _U32.unpack_from(buf, body)
                    at = body + _U32.size + profile
                    (library,) = _U32.unpack_from(buf, at)
                    at += _U32.size
                    self.ours = buf[at : at + library] == OUR_LIBRARY.encode()
                elif opcode == _DATA_END_OPCODE:
                    (crc,) = _U32.unpack_from(buf, body)
                    if crc != 0 and zlib.crc32(view[:pos]) != crc:
                        raise RecordingError("the data section fails its CRC")
                elif opcode == _FOOTER_OPCODE:
                    tail = buf[end : end + len(_MAGIC)]
                    if tail != _MAGIC:
                        self.records_complete = True
                        raise _CutError(
                            f"the file ends inside its closing magic ({len(tail)} of "
                            f"{len(_MAGIC)} bytes, at byte {end})"
                            if _MAGIC.startswith(tail)
                            else f"the closing magic after the footer (byte {end}) is wrong"
                        )
                    return
            except _CutError:
                raise
            except Exception:
                self.damaged_at = pos  # the record cannot be read and is not cut: damage
                raise
            pos = end  # indexes, statistics, summary: skipped

    def _record(self, buf: bytes, pos: int) -> tuple[int, int, int]:
        """The record at ``pos``: (opcode, body start, end), its header checked by the class's
        rule (raises :class:`_CutError` at a cut, RecordingError at damage)."""
        n = len(buf)
        if pos + _RECORD_HEAD.size > n:
            self._ends(
                buf,
                pos,
                f"the file ends after its last complete record (byte {pos}) without its "
                "summary and footer: the writer never closed it (killed?)"
                if pos == n
                else f"the file ends inside a record header at byte {pos}",
            )
        opcode, length = _RECORD_HEAD.unpack_from(buf, pos)
        body = pos + _RECORD_HEAD.size
        end = body + length
        damage = None
        if self.ours and opcode not in _LAYOUTS:
            damage = f"a record of the unknown opcode 0x{opcode:02x} at byte {pos}"
        elif length > _RECORD_SIZE_LIMIT:
            damage = f"a record of {length} bytes at byte {pos}"
        else:
            layout = _LAYOUTS.get(opcode)
            implied = None if layout is None else _implied_length(layout, buf, body, length)
            if implied is not None and (implied > length or (self.ours and implied != length)):
                damage = (
                    f"a record (opcode 0x{opcode:02x}) of {length} bytes at byte {pos} whose "
                    f"fields make {implied}"
                )
            elif self.closed and pos < self.data_end < end:
                damage = (
                    f"a record of {length} bytes at byte {pos} runs past the summary's start "
                    f"(byte {self.data_end})"
                )
            elif end > n:
                self._ends(buf, pos, f"the file ends inside a record at byte {pos}")
        if damage is not None:
            if not self.closed and buf.count(0, pos) == n - pos:
                self._ends(buf, pos, "")
            raise RecordingError(f"{damage} (damaged)")
        k = self.next_indexed
        if k < len(self.indexed) and self.indexed[k][0] < end:
            at, size = self.indexed[k]
            if at != pos or opcode != _CHUNK_OPCODE or size != end - pos:
                where = (
                    f"inside the record of {length} bytes at byte {pos}"
                    if at != pos
                    else f"where a record of opcode 0x{opcode:02x} is"
                    if opcode != _CHUNK_OPCODE
                    else f"of {size} bytes, where one of {end - pos} is"
                )  # fmt: skip
                raise RecordingError(f"the summary indexes a chunk at byte {at}, {where} (damaged)")
            self.next_indexed = k + 1
        return opcode, body, end

    def _ends(self, buf: bytes, pos: int, why: str) -> NoReturn:
        """The file ends inside the record at ``pos``: a cut (:class:`_CutError`), unless the file
        is closed (its writer finished it: damage)."""
        n = len(buf)
        if self.closed:
            raise RecordingError(
                f"{why}, yet the file ends in its footer (its writer closed it): damaged"
            )
        if buf.count(0, pos) == n - pos and n > pos:
            why = (
                f"the file ends in {n - pos} zero bytes from byte {pos}: space its writer never "
                "wrote (a power loss?)"
            )
        raise _CutError(why)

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


def _implied_length(layout: tuple[int, ...], buf: bytes, body: int, length: int) -> int | None:
    """The body length a record's fields (``layout``, from ``_LAYOUTS``) make, read from the
    bytes at ``body``; more than ``length`` as soon as a field's length prefix lies past it
    (its fields run past the record); None when the file ends before a length prefix."""
    at = 0
    for f in layout:
        if f >= 0:
            at += f
            continue
        if at - f > length:
            return at - f
        if body + at - f > len(buf):
            return None
        at += -f + (_U32 if f == _P4 else _U64).unpack_from(buf, body + at)[0]
    return at


def _closed_file(buf: bytes) -> tuple[int, list[tuple[int, int]]] | None:
    """For a file its writer closed (it ends in a footer and the magic, and the summary CRC the
    footer stores holds over the summary and footer): where its data section ends (the summary
    starts, or the footer without a summary), and each chunk its chunk indexes name (offset,
    record length), by offset; else None (a file without a summary CRC too: its summary cannot
    be trusted)."""
    n = len(buf)
    footer = n - len(_MAGIC) - _FOOTER.size
    if footer < len(_MAGIC) or buf[n - len(_MAGIC) :] != _MAGIC:
        return None
    opcode, length, summary_start, _, crc = _FOOTER.unpack_from(buf, footer)
    if opcode != _FOOTER_OPCODE or length != _FOOTER.size - _RECORD_HEAD.size or crc == 0:
        return None
    start = summary_start or footer
    if not len(_MAGIC) <= start <= footer:
        return None
    if zlib.crc32(memoryview(buf)[start : footer + _FOOTER_CRC_END]) != crc:
        return None
    chunks: dict[int, int] = {}
    pos = start
    while pos < footer:  # the summary's records, up to the footer
        if pos + _RECORD_HEAD.size > footer:
            return None
        opcode, length = _RECORD_HEAD.unpack_from(buf, pos)
        end = pos + _RECORD_HEAD.size + length
        if end > footer:
            return None
        if opcode == _CHUNK_INDEX_OPCODE and length >= 32:  # (u64s: times, offset, length)
            at, size = _CHUNK_INDEX_AT.unpack_from(buf, pos + _RECORD_HEAD.size + 16)
            chunks[at] = size
        pos = end
    return start, sorted(chunks.items())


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
