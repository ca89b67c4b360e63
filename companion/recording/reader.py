"""Reading recordings back: complete MCAP files, files cut short by a crash, and .tlog files.

:func:`read_recording` walks the file record by record and stops quietly at the first record that
is incomplete or fails its CRC (what a SIGKILL leaves behind), so every complete chunk is used.
"""

from __future__ import annotations

import json
import logging
import struct
from collections.abc import Collection, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.records import Channel, Message, Metadata
from mcap.stream_reader import StreamReader

from companion.errors import RecordingError

log = logging.getLogger(__name__)

_DECODER = json.JSONDecoder()  # json.loads' own default decoder's settings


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


@dataclass(slots=True)
class Recording:
    """A recording's contents, in file order, and whether its end was missing."""

    messages: list[RecordedMessage] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    complete: bool = False  # the footer was read: the writer closed the file
    recovered_error: str | None = None  # why reading stopped early, for a truncated file

    def topic(self, name: str) -> list[RecordedMessage]:
        return [m for m in self.messages if m.topic == name]

    def topics(self) -> set[str]:
        return {m.topic for m in self.messages}


def read_recording(path: str | Path, topics: Collection[str] | None = None) -> Recording:
    """Read every complete record of an MCAP file (tolerant of a cut-short end).

    ``topics``: keep only the messages of these topics (None: all). Every record is still read
    and checked (a damaged chunk ends the readable part either way); only the others' messages
    are not kept, which is what makes a summary that needs two topics of ten cheap.
    """
    wanted = None if topics is None else frozenset(topics)
    p = Path(path)
    try:
        f = open(p, "rb")  # noqa: SIM115 (closed below)
    except OSError as exc:
        raise RecordingError(f"cannot open recording {p}: {exc.strerror or exc}") from exc
    result = Recording()
    channels: dict[int, Channel] = {}
    kept: dict[int, tuple[str, str] | None] = {}  # channel id -> (topic, encoding) if wanted
    messages = result.messages
    with f:
        reader = StreamReader(f, validate_crcs=True, record_size_limit=256 * 2**20)
        try:
            for record in reader.records:
                if isinstance(record, Message):  # the common case first
                    ch = kept.get(record.channel_id)
                    if ch is not None:
                        messages.append(
                            RecordedMessage(ch[0], record.log_time / 1e9, bytes(record.data), ch[1])
                        )
                elif isinstance(record, Channel):
                    channels[record.id] = record
                    use = wanted is None or record.topic in wanted
                    kept[record.id] = (record.topic, record.message_encoding) if use else None
                elif isinstance(record, Metadata):
                    result.metadata[record.name] = dict(record.metadata)
            result.complete = True
        except Exception as exc:  # any damage ends the readable part
            if not result.messages and not channels:
                raise RecordingError(
                    f"{p} is not a readable MCAP recording: {type(exc).__name__}: {exc}"
                ) from exc
            result.recovered_error = f"{type(exc).__name__}: {exc}"
            log.warning(
                "%s is cut short (%s); using the %d complete messages",
                p,
                result.recovered_error,
                len(result.messages),
            )
    return result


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


def read_tlog(path: str | Path) -> Iterator[tuple[float, bytes]]:
    """(unix time in s, packet bytes) for each packet of a .tlog (8-byte BE us stamp + packet).

    A damaged entry is skipped by hunting for the next plausible stamp + start byte.
    """
    p = Path(path)
    try:
        buf = p.read_bytes()
    except OSError as exc:
        raise RecordingError(f"cannot open telemetry log {p}: {exc.strerror or exc}") from exc
    i = 0
    skipped = 0
    while i + 8 < len(buf):
        (stamp_us,) = _TLOG_STAMP.unpack_from(buf, i)
        n = _mavlink_packet_length(buf, i + 8)
        if n is None or i + 8 + n > len(buf):
            i += 1
            skipped += 1
            continue
        yield stamp_us / 1e6, buf[i + 8 : i + 8 + n]
        i += 8 + n
    if skipped:
        log.warning("%s: skipped %d bytes that were not stamp+packet", p, skipped)
