"""The recording reader's own MCAP walk against mcap's reader: same messages, same tolerance.

read_recording parses chunks itself (mcap's StreamReader built two objects per message); here
its output is compared with mcap's own reader on files from the Recorder and from mcap's Writer
with other settings (no compression, no chunks, a data-section CRC), and it is checked to stop
quietly, keeping every complete message, at any cut or damaged byte.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from companion.errors import RecordingError
from companion.recording.reader import read_recording


def _mcap_messages(data: bytes) -> list[tuple[str, float, bytes]]:
    reader = make_reader(io.BytesIO(data))
    return [
        (ch.topic, msg.log_time / 1e9, bytes(msg.data))
        for _, ch, msg in reader.iter_messages(log_time_order=False)
    ]


def _ours(path: Path, topics: set[str] | None = None) -> list[tuple[str, float, bytes]]:
    return [(m.topic, m.time_s, m.data) for m in read_recording(path, topics).messages]


def _recorder_file(make: Any, tmp_path: Path, compression: str = "zstd") -> Path:
    """The shared synthetic recording (tests/conftest.py), this file's draw of it."""
    path = tmp_path / f"rec-{compression}.mcap"
    return make(
        path, frames=400, seed=1, compression=compression, metadata={"config": "{}", "k": "v"}
    )  # type: ignore[no-any-return]


@pytest.mark.parametrize("compression", ["zstd", "none"])
def test_recorder_files_read_as_mcap_reads_them(
    synthetic_recording: Any, tmp_path: Path, compression: str
) -> None:
    path = _recorder_file(synthetic_recording, tmp_path, compression)
    data = path.read_bytes()
    ref = _mcap_messages(data)
    assert len(ref) > 900
    r = read_recording(path)
    assert r.complete and r.recovered_error is None
    assert _ours(path) == ref
    assert r.metadata["selfprotect"] == {"config": "{}", "k": "v"}
    some = {"/decisions", "/mavlink/rx"}
    assert _ours(path, some) == [m for m in ref if m[0] in some]


@pytest.mark.parametrize(
    "options",
    [
        {"use_chunking": False},
        {"compression": CompressionType.NONE, "enable_data_crcs": True},
        {"compression": CompressionType.ZSTD, "chunk_size": 300},
    ],
)
def test_other_writer_settings(tmp_path: Path, options: dict[str, object]) -> None:
    buf = io.BytesIO()
    w = Writer(buf, **options)  # type: ignore[arg-type]
    w.start(profile="", library="test")
    schema = w.register_schema(name="s", encoding="jsonschema", data=b"{}")
    a = w.register_channel("/a", "json", schema)
    b = w.register_channel("/b", "raw", 0)
    for i in range(200):
        w.add_message(a if i % 2 else b, log_time=i * 1000, data=b"x" * (i % 17), publish_time=0)
    w.finish()  # type: ignore[no-untyped-call]
    path = tmp_path / "w.mcap"
    path.write_bytes(buf.getvalue())
    r = read_recording(path)
    assert r.complete
    assert _ours(path) == _mcap_messages(buf.getvalue())


def test_cut_short_keeps_every_complete_message(synthetic_recording: Any, tmp_path: Path) -> None:
    path = _recorder_file(synthetic_recording, tmp_path)
    data = path.read_bytes()
    full = _ours(path)
    cut_path = tmp_path / "cut.mcap"
    seen_partial = 0
    for cut in range(200, len(data), max(1, len(data) // 97)):
        cut_path.write_bytes(data[:cut])
        try:
            r = read_recording(cut_path)
        except RecordingError:
            assert cut < 2000  # only before the first channel and message
            continue
        assert not r.complete and r.recovered_error
        got = [(m.topic, m.time_s, m.data) for m in r.messages]
        assert got == full[: len(got)]
        seen_partial += 0 < len(got) < len(full)
    assert seen_partial > 50


def test_a_damaged_chunk_ends_the_readable_part(synthetic_recording: Any, tmp_path: Path) -> None:
    path = _recorder_file(
        synthetic_recording, tmp_path, "none"
    )  # uncompressed: a flipped byte fails the chunk CRC
    data = bytearray(path.read_bytes())
    full = _ours(path)
    i = len(data) // 2
    data[i] ^= 0xFF
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    r = read_recording(bad)
    assert not r.complete and r.recovered_error
    got = [(m.topic, m.time_s, m.data) for m in r.messages]
    assert 0 < len(got) < len(full) and got == full[: len(got)]


def test_not_an_mcap_file(tmp_path: Path) -> None:
    p = tmp_path / "x.mcap"
    p.write_bytes(b"hello, this is not a recording" * 10)
    with pytest.raises(RecordingError, match="not a readable MCAP"):
        read_recording(p)
    with pytest.raises(RecordingError, match="cannot open"):
        read_recording(tmp_path / "missing.mcap")
