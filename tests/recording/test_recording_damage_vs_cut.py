"""A damaged recording is told from one merely cut short (reader.py, ``_Walk``'s rule).

A cut (a killed writer) ends the file inside a record and changes no byte before it: the reader
keeps what was whole and reports no damage (replay exits 0). Damage (a flipped length, opcode,
CRC...) leaves the rest of the file there but unread: ``damaged_at_byte`` (replay exits 5). A
file whose every record was read but whose closing magic is cut or wrong is neither: nothing is
missing. The files are the Recorder's own (its Header's library is "selfprotect") and mcap's
Writer's (another writer: fewer of its bytes can be checked), damaged here byte by byte.
"""

from __future__ import annotations

import io
import struct
from pathlib import Path
from typing import Any

import pytest
from mcap.writer import CompressionType, Writer

from companion.recording.reader import Recording, read_recording

_HEAD = struct.Struct("<BQ")
_CHUNK, _FOOTER = 0x06, 0x02


def _recorder_file(make: Any, tmp_path: Path, compression: str = "zstd") -> Path:
    """The shared synthetic recording (tests/conftest.py), this file's draw of it."""
    path = tmp_path / f"rec-{compression}.mcap"
    return make(path, frames=300, seed=7, compression=compression, metadata={"config": "{}"})  # type: ignore[no-any-return]


def _writer_file(tmp_path: Path) -> Path:
    """A file of another writer (mcap's, library "test"), closed, with a summary CRC."""
    buf = io.BytesIO()
    w = Writer(buf, compression=CompressionType.ZSTD, chunk_size=600)
    w.start(profile="", library="test")
    schema = w.register_schema(name="s", encoding="jsonschema", data=b"{}")
    a = w.register_channel("/a", "json", schema)
    for i in range(300):
        w.add_message(a, log_time=i * 1000, data=b"%d" % i * (i % 7), publish_time=0)
    w.finish()  # type: ignore[no-untyped-call]
    path = tmp_path / "w.mcap"
    path.write_bytes(buf.getvalue())
    return path


def _records(data: bytes) -> list[tuple[int, int, int]]:
    """(offset, opcode, length) of each top-level record, up to the footer."""
    out, pos = [], 8
    while True:
        op, length = _HEAD.unpack_from(data, pos)
        out.append((pos, op, length))
        if op == _FOOTER:
            return out
        pos += _HEAD.size + length


def _middle_chunk(data: bytes) -> int:
    chunks = [pos for pos, op, _ in _records(data) if op == _CHUNK]
    assert len(chunks) > 10
    return chunks[len(chunks) // 2]


def _messages(r: Recording) -> list[tuple[str, float, bytes]]:
    return [(m.topic, m.time_s, m.data) for m in r.messages]


def _read(tmp_path: Path, data: bytes | bytearray, name: str = "x.mcap") -> Recording:
    path = tmp_path / name
    path.write_bytes(bytes(data))
    return read_recording(path)


def _assert_damaged_at(r: Recording, at: int, whole: Recording, before: int) -> None:
    """Damage at byte ``at``; the messages are exactly the ``before`` ones read before it."""
    assert not r.complete and not r.records_complete
    assert r.damaged_at_byte == at, r.recovered_error
    assert _messages(r) == _messages(whole)[:before]
    assert 0 < before < len(whole.messages)


def _messages_before(tmp_path: Path, data: bytes, at: int) -> int:
    """How many messages the records before byte ``at`` hold (the file cut there)."""
    return len(_read(tmp_path, data[:at], "before.mcap").messages)


@pytest.mark.parametrize(
    "damage",
    [
        lambda n: n | 1 << 63,  # the high bit flipped: 9.2e18 bytes
        lambda n: n + (1 << 24),  # 16 MiB longer: past the end, under the size limit
        lambda n: n + (1 << 16),  # 64 KiB longer: past the end of this small file
        lambda n: n + 1,  # off by one, within the file
    ],
    ids=["high-bit", "past-eof-16MiB", "past-eof-64KiB", "plus-1"],
)
@pytest.mark.parametrize("compression", ["zstd", "none"])
def test_a_damaged_chunk_length_is_damage_not_a_cut(
    synthetic_recording: Any, tmp_path: Path, compression: str, damage: object
) -> None:
    path = _recorder_file(synthetic_recording, tmp_path, compression)
    data = path.read_bytes()
    whole = read_recording(path)
    c = _middle_chunk(data)
    (length,) = struct.unpack_from("<Q", data, c + 1)
    bad = bytearray(data)
    struct.pack_into("<Q", bad, c + 1, damage(length))  # type: ignore[operator]
    r = _read(tmp_path, bad)
    _assert_damaged_at(r, c, whole, _messages_before(tmp_path, data, c))


@pytest.mark.parametrize("opcode", [0x86, 0x16, 0x46, 0x0E, 0x07])
def test_a_damaged_chunk_opcode_is_damage(
    synthetic_recording: Any, tmp_path: Path, opcode: int
) -> None:
    """0x06 flipped to an opcode the spec lacks (0x86, 0x16, 0x46) or to another record's
    (a summary offset, a message index) whose fields do not make the chunk's length."""
    path = _recorder_file(synthetic_recording, tmp_path)
    data = path.read_bytes()
    whole = read_recording(path)
    c = _middle_chunk(data)
    bad = bytearray(data)
    bad[c] = opcode
    r = _read(tmp_path, bad)
    _assert_damaged_at(r, c, whole, _messages_before(tmp_path, data, c))


def test_another_writers_closed_file_is_checked_against_its_chunk_indexes(
    tmp_path: Path,
) -> None:
    """In mcap's Writer's file an unknown opcode may be a record the spec does not have yet,
    and a longer record one with more fields; but the file is closed (footer, magic, summary
    CRC): its chunk indexes say where its chunks are, and nothing of it was cut."""
    path = _writer_file(tmp_path)
    data = path.read_bytes()
    whole = read_recording(path)
    assert whole.complete
    c = _middle_chunk(data)
    before = _messages_before(tmp_path, data, c)
    flipped = bytearray(data)
    flipped[c] ^= 0x80  # the chunk's opcode: a record of an unknown opcode, skipped alone
    _assert_damaged_at(_read(tmp_path, flipped), c, whole, before)
    (length,) = struct.unpack_from("<Q", data, c + 1)
    for longer in (1 << 20, 1 << 8):  # past the end of the file; over the next chunk
        bad = bytearray(data)
        struct.pack_into("<Q", bad, c + 1, length + longer)
        _assert_damaged_at(_read(tmp_path, bad), c, whole, before)
    # the same file cut (no footer any more): a cut, wherever it is
    for cut in range(c, len(data) - 8, 97):
        r = _read(tmp_path, data[:cut])
        assert r.damaged_at_byte is None and not r.complete, (cut, r.recovered_error)
        assert _messages(r) == _messages(whole)[: len(r.messages)]


def test_the_closing_magic_cut_or_wrong_loses_nothing(
    synthetic_recording: Any, tmp_path: Path
) -> None:
    """Every record, the footer included, was read: not damage (nothing after it is unread),
    and the file is not complete either (other readers reject it)."""
    path = _recorder_file(synthetic_recording, tmp_path)
    data = path.read_bytes()
    whole = read_recording(path)
    assert whole.complete and not whole.records_complete
    files = [data[:-k] for k in range(1, 9)]  # cut inside the last 8 bytes
    for i in range(1, 9):
        wrong = bytearray(data)
        wrong[-i] ^= 0x01
        files.append(bytes(wrong))
    files.append(data[:-8] + b"\0" * 8)
    for f in files:
        r = _read(tmp_path, f)
        assert r.damaged_at_byte is None, r.recovered_error
        assert not r.complete and r.records_complete
        assert _messages(r) == _messages(whole)
        assert r.recovered_error is not None and "closing magic" in r.recovered_error


def test_a_cut_anywhere_stays_a_cut(synthetic_recording: Any, tmp_path: Path) -> None:
    """A killed writer's file ends anywhere: inside a record's header or body, on a record's
    boundary, in the summary or the footer, or (a power loss) on a record's boundary followed
    by zero bytes its writer never wrote: never damage, and the messages read are the whole
    ones."""
    path = _recorder_file(synthetic_recording, tmp_path, "none")
    data = path.read_bytes()
    full = _messages(read_recording(path))
    records = _records(data)
    boundaries = {pos for pos, _, _ in records}
    first = min(pos + _HEAD.size + n for pos, op, n in records if op == _CHUNK)  # (a message)
    cuts = set(range(first, len(data), 53)) | set(range(len(data) - 300, len(data)))
    for b in boundaries:
        cuts |= {b - 1, b, b + 1, b + 5, b + 9, b + 10, b + 40}
    seen = 0
    for cut in sorted(x for x in cuts if first <= x < len(data)):
        for tail in (b"", b"\0" * 4096) if cut in boundaries else (b"",):
            r = _read(tmp_path, data[:cut] + tail)
            assert r.damaged_at_byte is None, (cut, len(tail), r.recovered_error)
            assert not r.complete
            got = _messages(r)
            assert got == full[: len(got)]
            seen += 0 < len(got) < len(full)
    assert seen > 100
