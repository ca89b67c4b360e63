"""A lean MCAP writer: the bytes ``mcap.writer.Writer`` writes, with its per-message Python cut.

``mcap.writer.Writer.add_message`` builds a ``Message`` dataclass, updates a ``Statistics``
dataclass and a ``MessageIndex`` and writes five fields through ``struct.pack`` calls into a
``BytesIO`` with a seek back for the length: ~10 us a message, a fifth of ``sim --fast``'s
CPU with the recorder on. Here a message is one ``struct.pack`` of its 31-byte header appended
to the chunk's ``bytearray`` with its data, and one index entry. Everything else (header,
schemas, channels, metadata, chunks, message indexes, chunk indexes, statistics, the summary
and its offsets, the footer) is written with the ``mcap`` package's own record classes, in the
order and at the moments ``Writer`` writes them, so the file is the same, byte for byte, as
``Writer(stream, chunk_size=..., compression=...)`` with every other option at its default
gives for the same calls (tests/recording/test_mcap_writer.py checks that on random call
sequences). The chunk rule is Writer's: a chunk is closed when its uncompressed records exceed
``chunk_size`` after a record is added, at :meth:`flush` and at :meth:`finish`; a chunk with
no messages is not written (its schema and channel records go with the next one).
"""

from __future__ import annotations

import struct
import zlib
from collections import defaultdict
from io import BufferedWriter, RawIOBase
from typing import IO

import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.writer import MCAP0_MAGIC

# opcode, record length, channel id, sequence, log time, publish time (then the data)
_MESSAGE_HEADER = struct.Struct("<BQHIQQ")
_MESSAGE_FIXED_BYTES = _MESSAGE_HEADER.size - 9  # the record's length counts from the channel
_FOOTER_CRC_PREFIX = struct.Struct("<BQQQ")
_ZSTD_LEVEL = 3  # zstandard.compress's default, which Writer calls per chunk


def _end(builder: RecordBuilder) -> bytes:
    """The builder's bytes (it starts empty again)."""
    data: bytes = builder.end()  # type: ignore[no-untyped-call]
    return data


class McapWriter:
    """``mcap.writer.Writer`` for what the recorder uses: chunked, zstd or no compression, every
    index, statistics, summary offsets and CRCs (no data-section CRC), no attachments."""

    def __init__(self, stream: IO[bytes], *, chunk_size: int, zstd: bool) -> None:
        # (an unbuffered stream is buffered, as Writer does: the file is written out at flush)
        self._stream: IO[bytes] = (
            BufferedWriter(stream) if isinstance(stream, RawIOBase) else stream
        )
        self._chunk_size = chunk_size
        # one compressor for the whole file: the bytes zstandard.compress(data) gives (the same
        # level and parameters), without a new context per chunk
        self._compressor = zstandard.ZstdCompressor(level=_ZSTD_LEVEL) if zstd else None
        self._compression = "zstd" if zstd else ""
        self._records = RecordBuilder()  # records outside chunks, until written out
        self._chunk = bytearray()  # the chunk in progress: its records, uncompressed
        self._chunk_messages = 0
        self._chunk_start_ns = 0
        self._chunk_end_ns = 0
        self._chunk_index: dict[int, list[tuple[int, int]]] = {}  # channel -> (time, offset)
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._message_count = 0
        self._message_start_ns = 0
        self._message_end_ns = 0
        self._channel_counts: defaultdict[int, int] = defaultdict(int)
        self._chunk_count = 0
        self._metadata_count = 0

    # -- records in the data section -------------------------------------------------------------
    def start(self, *, profile: str, library: str) -> None:
        self._stream.write(MCAP0_MAGIC)
        Header(profile, library).write(self._records)
        self._write_records()

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema_id = len(self._schemas) + 1
        schema = Schema(id=schema_id, data=data, encoding=encoding, name=name)
        self._schemas[schema_id] = schema
        self._add_to_chunk(schema)
        return schema_id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int) -> int:
        channel_id = len(self._channels) + 1
        channel = Channel(
            id=channel_id,
            topic=topic,
            message_encoding=message_encoding,
            schema_id=schema_id,
            metadata={},
        )
        self._channels[channel_id] = channel
        self._add_to_chunk(channel)
        return channel_id

    def _add_to_chunk(self, record: Schema | Channel) -> None:
        builder = RecordBuilder()
        record.write(builder)
        self._chunk += _end(builder)
        if len(self._chunk) > self._chunk_size:
            self._finish_chunk()

    def add_message(self, channel_id: int, time_ns: int, data: bytes, sequence: int) -> None:
        """One message, its log and publish time both ``time_ns``."""
        if self._message_count:
            if time_ns < self._message_start_ns:
                self._message_start_ns = time_ns
        else:
            self._message_start_ns = time_ns
        if time_ns > self._message_end_ns:
            self._message_end_ns = time_ns
        self._channel_counts[channel_id] += 1
        self._message_count += 1
        chunk = self._chunk
        if self._chunk_messages:
            if time_ns < self._chunk_start_ns:
                self._chunk_start_ns = time_ns
        else:
            self._chunk_start_ns = time_ns
        if time_ns > self._chunk_end_ns:
            self._chunk_end_ns = time_ns
        entries = self._chunk_index.get(channel_id)
        if entries is None:
            entries = self._chunk_index[channel_id] = []
        entries.append((time_ns, len(chunk)))
        self._chunk_messages += 1
        chunk += _MESSAGE_HEADER.pack(
            Opcode.MESSAGE,
            _MESSAGE_FIXED_BYTES + len(data),
            channel_id,
            sequence,
            time_ns,
            time_ns,
        )
        chunk += data
        if len(chunk) > self._chunk_size:
            self._finish_chunk()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._write_records()
        offset = self._stream.tell()
        self._metadata_count += 1
        Metadata(name=name, metadata=data).write(self._records)
        self._metadata_indexes.append(
            MetadataIndex(offset=offset, length=self._records.count, name=name)
        )
        self._write_records()

    def _write_records(self) -> None:
        self._stream.write(_end(self._records))

    def _finish_chunk(self) -> None:
        if not self._chunk_messages:
            return
        self._chunk_count += 1
        data = bytes(self._chunk)
        compressed = data if self._compressor is None else self._compressor.compress(data)
        chunk = Chunk(
            compression=self._compression,
            data=compressed,
            message_start_time=self._chunk_start_ns,
            message_end_time=self._chunk_end_ns,
            uncompressed_crc=zlib.crc32(data),
            uncompressed_size=len(data),
        )
        self._write_records()
        chunk_start = self._stream.tell()
        chunk.write(self._records)
        chunk_index = ChunkIndex(
            message_start_time=chunk.message_start_time,
            message_end_time=chunk.message_end_time,
            chunk_start_offset=chunk_start,
            chunk_length=self._records.count,
            message_index_offsets={},
            message_index_length=0,
            compression=chunk.compression,
            compressed_size=len(compressed),
            uncompressed_size=chunk.uncompressed_size,
        )
        self._write_records()
        index_start = self._stream.tell()
        for channel_id, entries in self._chunk_index.items():
            chunk_index.message_index_offsets[channel_id] = index_start + self._records.count
            MessageIndex(channel_id=channel_id, records=entries).write(self._records)
        chunk_index.message_index_length = self._records.count
        self._write_records()
        self._chunk_indexes.append(chunk_index)
        self._chunk = bytearray()
        self._chunk_messages = 0
        self._chunk_start_ns = self._chunk_end_ns = 0
        self._chunk_index = {}

    def flush(self) -> None:
        """Close the chunk in progress (if it holds a message), write everything out and flush
        the stream (no fsync), as ``Writer.flush``."""
        self._finish_chunk()
        self._write_records()
        self._stream.flush()

    # -- the summary -----------------------------------------------------------------------------
    def finish(self) -> None:
        """The last chunk, the data end, the summary, its offsets and the footer (the stream is
        left open), as ``Writer.finish``."""
        self._finish_chunk()
        DataEnd(0).write(self._records)
        self._write_records()
        summary_start = self._stream.tell()
        summary = RecordBuilder()
        offsets: list[SummaryOffset] = []

        def group(opcode: Opcode, records: list[Schema] | list[Channel] | list[Statistics]
                  | list[ChunkIndex] | list[MetadataIndex]) -> None:  # fmt: skip
            start = summary.count
            for record in records:
                record.write(summary)
            offsets.append(SummaryOffset(opcode, summary_start + start, summary.count - start))

        statistics = Statistics(
            attachment_count=0,
            channel_count=len(self._channels),
            channel_message_counts=self._channel_counts,
            chunk_count=self._chunk_count,
            message_count=self._message_count,
            metadata_count=self._metadata_count,
            message_start_time=self._message_start_ns,
            message_end_time=self._message_end_ns,
            schema_count=len(self._schemas),
        )
        group(Opcode.SCHEMA, list(self._schemas.values()))
        group(Opcode.CHANNEL, list(self._channels.values()))
        group(Opcode.STATISTICS, [statistics])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, [])
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        offset_start = summary_start + summary.count
        for offset in offsets:
            offset.write(summary)
        summary_data = _end(summary)
        crc = zlib.crc32(summary_data)
        start_field = summary_start if summary_data else 0
        crc = zlib.crc32(
            _FOOTER_CRC_PREFIX.pack(Opcode.FOOTER, 8 + 8 + 4, start_field, offset_start), crc
        )
        self._stream.write(summary_data)
        Footer(summary_start=start_field, summary_offset_start=offset_start, summary_crc=crc).write(
            self._records
        )
        self._write_records()
        self._stream.write(MCAP0_MAGIC)
