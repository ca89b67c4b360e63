"""The reader's compiled chunk walk (reader._chunk_records_kernel) against its record-by-record
loop: the same messages, and, on a chunk that loop raises on, nothing read by the walk so that
the loop raises where it did, with the messages before the damage kept."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
from mcap.data_stream import RecordBuilder
from mcap.records import Channel

from companion.recording import reader
from companion.recording.reader import Recording, _chunk_records_kernel, _Walk, read_recording
from companion.recording.recorder import Recorder


def _channel(channel_id: int, topic: str, encoding: str = "raw") -> bytes:
    b = RecordBuilder()
    ch = Channel(id=channel_id, schema_id=0, topic=topic, message_encoding=encoding, metadata={})
    ch.write(b)
    data: bytes = b.end()  # type: ignore[no-untyped-call]  # (mcap's, untyped)
    return data


def _message(channel_id: int, log_time_ns: int, payload: bytes) -> bytes:
    body = struct.pack("<HIQQ", channel_id, 0, log_time_ns, log_time_ns) + payload
    return struct.pack("<BQ", 0x05, len(body)) + body


def _chunk_body(records: bytes) -> memoryview:
    """An uncompressed chunk (no CRC) holding ``records``, as _Walk._chunk takes it."""
    head = struct.pack("<QQQI", 0, 0, len(records), 0) + struct.pack("<I", 0)
    return memoryview(head + struct.pack("<Q", len(records)) + records)


def _messages(rec: Recording) -> list[tuple[str, float, bytes, str]]:
    return [(m.topic, m.time_s, m.data, m.encoding) for m in rec.messages]


def _walk_chunk(body: memoryview, compiled: bool) -> tuple[Recording, Exception | None]:
    result = Recording()
    walk = _Walk(None, result)
    if not compiled:
        walk._chunk_records = lambda data: False  # type: ignore[method-assign]
    try:
        walk._chunk(body)
    except Exception as exc:
        return result, exc
    return result, None


def _records() -> bytes:
    """Two channels (one announced mid-chunk), a message of an unknown channel, an empty
    payload, a schema-like record the walk skips, and more records than a walk's first rows."""
    parts = [_channel(1, "/a"), _message(1, 1_700_000_000_123_456_789, b"x" * 7)]
    parts.append(_message(9, 5, b"unknown channel: skipped"))
    parts.append(struct.pack("<BQ", 0x03, 4) + b"abcd")  # (a schema's opcode: skipped)
    parts.append(_channel(2, "/b", "json"))
    rng = np.random.default_rng(3)
    for i in range(1500):
        parts.append(_message(1 + i % 2, 10**9 * i + int(rng.integers(0, 10**9)), rng.bytes(i % 5)))
    return b"".join(parts)


def test_the_walk_reads_what_the_loop_reads() -> None:
    body = _chunk_body(_records())
    fast, fast_exc = _walk_chunk(body, compiled=True)
    slow, slow_exc = _walk_chunk(body, compiled=False)
    assert fast_exc is None and slow_exc is None
    assert len(fast.messages) == 1501  # (more than the walk's first rows: grown, walked again)
    assert _messages(fast) == _messages(slow)
    assert fast.messages[0].time_s == 1_700_000_000_123_456_789 / 1e9
    assert {m.topic: m.encoding for m in fast.messages} == {"/a": "raw", "/b": "json"}


@pytest.mark.parametrize(
    "tail",
    [
        struct.pack("<BQ", 0x05, 100) + b"short",  # a record past the chunk's end
        struct.pack("<BQ", 0x05, 5) + b"short",  # a message shorter than its head
        b"\x05\x01\x00",  # a record header cut
    ],
)
def test_a_damaged_record_raises_where_the_loop_raises(tail: bytes) -> None:
    records = _channel(1, "/a") + _message(1, 7, b"kept") + tail
    assert _chunk_records_kernel(records, np.empty((8, 5), np.uint64)) == -1
    fast, fast_exc = _walk_chunk(_chunk_body(records), compiled=True)
    slow, slow_exc = _walk_chunk(_chunk_body(records), compiled=False)
    assert fast_exc is not None and slow_exc is not None
    assert (type(fast_exc), str(fast_exc)) == (type(slow_exc), str(slow_exc))
    assert _messages(fast) == _messages(slow) == [("/a", 7e-9, b"kept", "raw")]


def test_recorder_files_read_alike(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "rec.mcap"
    now = [0.0]
    rec = Recorder(path, clock=lambda: now[0], chunk_size_bytes=4096, metadata={"config": "{}"})
    rng = np.random.default_rng(2)
    for i in range(600):
        now[0] = i * 0.0133
        rec.raw("/scanner/front/rx", rng.bytes(int(rng.integers(1, 400))), now[0])
        if i % 2:
            rec.json("/decisions", {"seq": i, "time_s": now[0]}, now[0])
        rec.tick(now[0], idle=True)
    rec.close()
    fast = read_recording(path)
    monkeypatch.setattr(reader._Walk, "_chunk_records", lambda self, data: False)
    slow = read_recording(path)
    assert fast.complete and slow.complete
    assert len(fast.messages) == 900
    assert _messages(fast) == _messages(slow)
