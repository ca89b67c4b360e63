"""`selfprotect replay` of recordings that lack a topic, or are odd in another way a flight-log
analyst meets: one clear message naming what is missing and what replay can do without it, and
an exit code a script can tell apart (README, "Recordings (MCAP) and `selfprotect replay`"):
0 reproduced, 3 differs, 4 nothing compared (no /decisions), 1 an error.

The recordings are a real fast-sim flight's, copied without some of their messages.
"""

from __future__ import annotations

import json
import logging
import struct
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
from mcap_edit import copy_recording

from companion.daemon.sim_fast import FastRun, fly_fast
from companion.errors import RecordingError
from companion.recording import read_recording, topics
from companion.recording.reader import _mavlink_packet_length
from companion.recording.replay import Replayer, replay_file
from sitl_mock.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.timeout(240)


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "companion.cli.main", "replay", *args],
        capture_output=True, text=True, timeout=120, cwd=ROOT,
    )  # fmt: skip


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A protected 5-second head-on flight's recording (a takeover in it)."""
    path = tmp_path_factory.mktemp("flight") / "run.mcap"
    fly_fast(FastRun(load_scenario("head_on"), protect=True, record_file=path, duration_s=5.0))
    return path


def _copy(src: Path, dst: Path, keep: Callable[[str, int], bool]) -> Path:
    """``src`` written again with the mcap package, keeping the messages ``keep(topic, i)``
    takes (``i``: the message's index in its topic) and all the metadata."""
    return copy_recording(src, dst, keep)


def _without(src: Path, dst: Path, *prefixes: str) -> Path:
    return _copy(src, dst, lambda topic, _: not topic.startswith(prefixes))


def _summary(out: subprocess.CompletedProcess[str]) -> dict[str, object]:
    doc: dict[str, object] = json.loads(out.stdout.splitlines()[-1])["summary"]
    return doc


def test_the_whole_recording_reproduces(flight: Path) -> None:
    """(The copies below differ from it only in what they lack.)"""
    whole = _copy(flight, flight.with_name("copy.mcap"), lambda _t, _i: True)
    out = _cli(str(whole), "--json", "--quiet")
    assert out.returncode == 0, out.stderr
    s = _summary(out)
    assert s["reproduced"] is True and s["compared"] is True and s["missing_topics"] == []


def test_no_decisions_replays_but_compares_nothing(flight: Path, tmp_path: Path) -> None:
    rec = _without(flight, tmp_path / "nodec.mcap", topics.DECISIONS)
    out = _cli(str(rec))
    assert out.returncode == 4, out.stderr
    lines = out.stdout.splitlines()
    assert len(lines) > 50 and "  =" not in out.stdout  # its own decisions, nothing compared
    assert lines[-1].endswith(
        "the recording has no /decisions: these are the replay's own decisions, nothing was "
        "compared (exit 4)"
    ), lines[-1]
    js = _cli(str(rec), "--json")
    assert js.returncode == 4, js.stderr
    docs = [json.loads(line) for line in js.stdout.splitlines()]
    assert all("reproduced" not in d for d in docs[:-1]) and len(docs) > 50
    s = docs[-1]["summary"]
    assert s["reproduced"] is None and s["compared"] is False
    assert s["missing_topics"] == ["/decisions"] and s["recorded_decisions"] == 0
    assert s["decisions"] == len(docs) - 1


def test_no_vehicle_side_is_an_error_that_suggests_a_tlog(flight: Path, tmp_path: Path) -> None:
    rec = _without(flight, tmp_path / "norx.mcap", topics.MAVLINK_RX)
    for args in ((), ("--json",)):
        out = _cli(str(rec), *args)
        assert out.returncode == 1 and out.stdout == "", (out.stdout[-500:], out.stderr)
        assert out.stderr.count("\n") == 1, out.stderr  # one message, not one per decision
        assert f"{rec} has no /mavlink/rx (the vehicle side)" in out.stderr
        assert "--tlog FILE.tlog" in out.stderr and "Traceback" not in out.stderr
    with pytest.raises(RecordingError, match="no /mavlink/rx"):  # the library's too
        replay_file(rec)


def test_a_tlog_stands_in_for_the_missing_vehicle_side(flight: Path, tmp_path: Path) -> None:
    """The flight's /mavlink/rx written as a .tlog (what QGroundControl would have logged):
    with --tlog the recording without /mavlink/rx replays and reproduces."""
    whole = read_recording(flight)
    meta = whole.metadata["selfprotect"]
    to_unix = float(meta["wall_start_s"]) - float(meta["clock_start_s"])
    tlog = bytearray()
    for m in whole.topic(topics.MAVLINK_RX):  # (a datagram may hold several frames)
        i = 0
        while (n := _mavlink_packet_length(m.data, i)) is not None and i + n <= len(m.data):
            tlog += struct.pack(">Q", round((m.time_s + to_unix) * 1e6)) + m.data[i : i + n]
            i += n
    (tmp_path / "vehicle.tlog").write_bytes(bytes(tlog))
    rec = _without(flight, tmp_path / "norx.mcap", topics.MAVLINK_RX)
    out = _cli(str(rec), "--json", "--quiet", "--tlog", str(tmp_path / "vehicle.tlog"))
    assert out.returncode == 0, out.stderr  # (the stamps' microseconds change no decision)
    s = _summary(out)
    assert (
        s["compared"] is True
        and s["reproduced"] is True
        and s["recorded_decisions"] == len(whole.topic(topics.DECISIONS))
    )


def test_no_scanner_data_is_one_error_not_a_warning_per_scan(flight: Path, tmp_path: Path) -> None:
    for drop in ("/scanner/", topics.scanner_rx("front")):  # all its topics, or only its /rx
        rec = _without(flight, tmp_path / "noscan.mcap", drop)
        out = _cli(str(rec))
        assert out.returncode == 1 and out.stdout == "", (out.stdout[-500:], out.stderr)
        assert out.stderr.count("\n") == 1, out.stderr[:2000]
        assert f"{rec} has no /scanner/front/rx (the scanner data)" in out.stderr
        assert "WARNING" not in out.stderr


def test_both_missing_are_named_in_one_message(flight: Path, tmp_path: Path) -> None:
    rec = _without(flight, tmp_path / "neither.mcap", topics.MAVLINK_RX, "/scanner/")
    with pytest.raises(RecordingError) as err:
        Replayer(rec)
    text = str(err.value)
    assert "has no /mavlink/rx (the vehicle side) and no /scanner/front/rx" in text
    assert "without them" in text and "--tlog" in text
    # the scanner data is still missing when a .tlog gives the vehicle side
    with pytest.raises(RecordingError, match=r"no /scanner/front/rx \(the scanner data\): "):
        Replayer(rec, tlog=tmp_path / "never-read.tlog")


def test_a_config_naming_another_scanner_says_what_the_recording_holds(
    flight: Path, tmp_path: Path
) -> None:
    from companion.config import config_from_mapping

    cfg = config_from_mapping({"scanner": [{"name": "left", "tcp": "127.0.0.1:2111"}]})
    with pytest.raises(RecordingError, match=r"scanner data only for /scanner/front/rx"):
        Replayer(flight, config=cfg)


def test_a_gap_in_the_scanner_stream_is_one_warning(
    flight: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """Ten scans cut out of the scanner's /rx: their decisions differ (exit 3), and one warning
    names them, not one a decision."""
    rx = topics.scanner_rx("front")
    rec = _copy(flight, tmp_path / "gap.mcap", lambda t, i: t != rx or not 40 <= i < 50)
    with caplog.at_level(logging.WARNING, logger="companion.recording.replay"):
        result = replay_file(rec)
    assert result.compared and not result.reproduced
    assert sum(map(len, result.without_scan.values())) >= 10
    warned = [r.getMessage() for r in caplog.records if "no recorded scan" in r.getMessage()]
    assert len(warned) == 1, warned
    assert warned[0].startswith("replay: ") and "scanner front: seq " in warned[0]
    out = _cli(str(rec), "--quiet")
    assert out.returncode == 3 and out.stderr.count("no recorded scan") == 1, out.stderr


def test_a_recording_of_a_monitor_mode_flight_reproduces(tmp_path: Path) -> None:
    path = tmp_path / "monitor.mcap"
    fly_fast(FastRun(load_scenario("head_on"), protect=False, record_file=path, duration_s=4.0))
    out = _cli(str(path), "--json")
    assert out.returncode == 0, out.stderr
    docs = [json.loads(line) for line in out.stdout.splitlines()]
    assert all(d["reproduced"] for d in docs[:-1]) and len(docs) > 50
    assert all(d["command"] == "none" for d in docs[:-1])  # it only watched
    assert docs[-1]["summary"]["reproduced"] is True


def test_empty_metadata_only_and_truncated_files(flight: Path, tmp_path: Path) -> None:
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    out = _cli(str(empty), "--json")
    assert out.returncode == 1 and out.stdout == ""
    assert f"{empty} is empty (0 bytes): not a readable MCAP recording" in out.stderr
    # only the metadata (a file with every message left out)
    bare = _copy(flight, tmp_path / "bare.mcap", lambda _t, _i: False)
    out = _cli(str(bare))
    assert out.returncode == 1, out.stderr
    assert f"{bare} holds no message (only its metadata): nothing to replay" in out.stderr
    data = flight.read_bytes()
    # cut before the first chunk was complete: the magic is there, no message
    head = tmp_path / "head.mcap"
    head.write_bytes(data[:3000])
    out = _cli(str(head))
    assert out.returncode == 1 and "before its first complete message" in out.stderr
    assert "(the file is 3000 bytes: cut short or damaged there)" in out.stderr
    # cut in the middle: what was whole replays and reproduces; the summary says it was cut
    half = tmp_path / "half.mcap"
    half.write_bytes(data[: len(data) // 2])
    out = _cli(str(half), "--json", "--quiet")
    assert out.returncode == 0, out.stderr
    s = _summary(out)
    assert s["complete_file"] is False and s["reproduced"] is True
    assert 0 < int(str(s["decisions"])) < len(read_recording(flight).topic(topics.DECISIONS))
    assert "is cut short" in out.stderr


def test_a_damaged_file_is_not_reported_as_cut_short(flight: Path, tmp_path: Path) -> None:
    """A byte flipped mid-file (a chunk fails its CRC): the part before it replays, and the
    summary says where the damage is (the rest of the file is there, unlike a killed run's), and
    the exit status is 5, not 0: the decisions after the damage were never compared."""
    data = bytearray(flight.read_bytes())
    data[len(data) // 2] ^= 0xFF
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    rec = read_recording(bad)
    assert rec.damaged_at_byte is not None and 0 < rec.damaged_at_byte <= len(data) // 2
    out = _cli(str(bad), "--quiet")
    assert out.returncode == 5, out.stderr
    assert "reproduces the recorded decisions exactly" in out.stdout, out.stdout
    assert out.stdout.rstrip().endswith(
        f"(the file is damaged at byte {rec.damaged_at_byte} of {len(data)}: only what came "
        "before it was replayed, exit 5)"
    ), out.stdout
    assert "cut short" not in out.stdout + out.stderr, out.stdout + out.stderr
    assert f"is damaged at byte {rec.damaged_at_byte} of {len(data)}" in out.stderr
    s = _summary(_cli(str(bad), "--quiet", "--json"))
    assert s["complete_file"] is False and s["damaged_at_byte"] == rec.damaged_at_byte
    # a cut end is not damage
    half = tmp_path / "half.mcap"
    half.write_bytes(flight.read_bytes()[: len(data) // 2])
    assert read_recording(half).damaged_at_byte is None
    cut = _cli(str(half), "--quiet", "--json")
    assert cut.returncode == 0, cut.stderr
    assert _summary(cut)["damaged_at_byte"] is None


def _middle_chunk(data: bytes) -> int:
    """The offset of the file's middle chunk record (walked from the magic: opcode, length)."""
    pos, chunks = 8, []
    while True:
        opcode, length = struct.unpack_from("<BQ", data, pos)
        if opcode == 0x02:  # the footer
            break
        if opcode == 0x06:
            chunks.append(pos)
        pos += 9 + length
    assert len(chunks) > 4
    return chunks[len(chunks) // 2]


@pytest.mark.parametrize("damage", ["length-high-bit", "length-past-eof", "opcode"])
def test_a_damaged_chunk_header_exits_5(flight: Path, tmp_path: Path, damage: str) -> None:
    """The middle chunk's length (its high bit; 1 MiB more, past the end of the file but under
    the size limit) or opcode (0x06 -> 0x86) damaged: not a cut short file (exit 0, half of it
    unread) nor a chunk silently skipped (exit 3, its decisions unexplained), but damage at the
    chunk: the part before it replays and reproduces, exit 5."""
    data = bytearray(flight.read_bytes())
    c = _middle_chunk(bytes(data))
    if damage == "opcode":
        data[c] ^= 0x80
    else:
        (length,) = struct.unpack_from("<Q", data, c + 1)
        struct.pack_into("<Q", data, c + 1, length | 1 << 63 if "bit" in damage else length + 2**20)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    out = _cli(str(bad), "--quiet", "--json")
    assert out.returncode == 5, out.stderr
    s = _summary(out)
    assert s["damaged_at_byte"] == c and s["complete_file"] is False
    assert s["reproduced"] is True
    whole = len(read_recording(flight).topic(topics.DECISIONS))
    assert 0 < int(str(s["decisions"])) < whole
    assert f"is damaged at byte {c} of {len(data)}" in out.stderr
    assert "cut short" not in out.stderr


def test_a_file_cut_in_its_closing_magic_replays_whole(flight: Path, tmp_path: Path) -> None:
    """The last 3 bytes (in the closing magic) cut, or one of them wrong: every record, the
    footer included, was read, so every decision replays: exit 0, never "only what came before
    it was replayed"."""
    data = flight.read_bytes()
    whole = len(read_recording(flight).topic(topics.DECISIONS))
    wrong = bytearray(data)
    wrong[-2] ^= 0x01
    for name, content in (("cut.mcap", data[:-3]), ("wrong.mcap", bytes(wrong))):
        path = tmp_path / name
        path.write_bytes(content)
        out = _cli(str(path), "--quiet")
        assert out.returncode == 0, out.stdout + out.stderr
        assert out.stdout.rstrip().endswith(
            "reproduces the recorded decisions exactly (the file's closing magic is cut or "
            "wrong; every record was read)"
        ), out.stdout
        assert "damaged" not in out.stdout + out.stderr
        s = _summary(_cli(str(path), "--quiet", "--json"))
        assert s["decisions"] == whole and s["reproduced"] is True
        assert s["complete_file"] is False and s["damaged_at_byte"] is None


def test_decisions_of_a_scanner_not_in_the_config_are_named(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, two_scanner_scenario: Path
) -> None:
    """A two-scanner flight replayed with a --config that has only one of them: the other's
    decisions are not made (not reproduced), and one warning names the scanner and how many."""
    import dataclasses

    from companion.recording.replay import config_from_recording

    rec = tmp_path / "two.mcap"
    fly_fast(FastRun(load_scenario(str(two_scanner_scenario)), record_file=rec, duration_s=2.0))
    recorded = read_recording(rec)
    cfg = config_from_recording(recorded.metadata)
    assert [sc.name for sc in cfg.scanner] == ["front", "rear"]
    assert replay_file(rec).reproduced  # with the recording's own configuration
    front_only = dataclasses.replace(cfg, scanner=cfg.scanner[:1])
    with caplog.at_level(logging.WARNING, logger="companion.recording.replay"):
        result = Replayer(rec, config=front_only).run()
    assert not result.reproduced
    assert set(result.not_configured) == {"rear"} and result.not_configured["rear"] > 10
    warned = [r.getMessage() for r in caplog.records if "has none of" in r.getMessage()]
    assert len(warned) == 1, warned
    assert f"rear: {result.not_configured['rear']}" in warned[0]
    assert "configured: front" in warned[0]
