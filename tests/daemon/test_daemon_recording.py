"""Recording: round trip, crash safety (SIGKILL), .tlog reading."""

from __future__ import annotations

import logging
import os
import signal
import socket
import struct
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from companion.daemon.sim_realtime import free_udp_port
from companion.recording import Recorder, read_recording, read_tlog, topics
from companion.recording.recorder import decode_can_frame

from .conftest import MakeRecordings  # type: ignore[import-not-found]


def test_round_trip_and_complete_file(tmp_path: Path) -> None:
    now = [10.0]
    path = tmp_path / "r.mcap"
    with Recorder(path, clock=lambda: now[0], metadata={"version": "x"}) as rec:
        rec.raw(topics.scanner_rx("front"), b"\x02\x80abc", 10.0)
        rec.raw(topics.MAVLINK_TX, b"\xfd\x01", 10.5)
        rec.can_frame(0x181, b"\x01\x02", 10.6, is_extended_id=False)
        rec.json(
            topics.DECISIONS, {"time_s": 10.7, "threat": True, "accel_ned_m_s2": [1, 2, 3]}, 10.7
        )
    r = read_recording(path)
    assert r.complete and r.recovered_error is None
    assert r.metadata["selfprotect"] == {"version": "x"}
    assert [m.topic for m in r.messages] == [
        "/scanner/front/rx",
        "/mavlink/tx",
        "/encoder/frames",
        "/decisions",
    ]
    assert r.messages[0].data == b"\x02\x80abc"
    assert abs(r.messages[1].time_s - 10.5) < 1e-9
    assert decode_can_frame(r.messages[2].data) == (0x181, False, b"\x01\x02")
    assert r.messages[3].json()["accel_ned_m_s2"] == [1, 2, 3]
    # the standard reader opens it too
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        topics_seen = [c.topic for _, c, _ in make_reader(f).iter_messages()]
    assert topics_seen[0] == "/scanner/front/rx"


_WRITER = textwrap.dedent(
    """
    import sys, time
    from companion.recording import Recorder
    rec = Recorder(sys.argv[1], clock=time.monotonic)  # the defaults: 64 KiB chunks, 0.5 s flush
    i = 0
    while True:
        rec.raw("/mavlink/rx", i.to_bytes(4, "little") * 16, time.monotonic())
        rec.tick()
        if i == 200:
            print("ready", flush=True)
        i += 1
        time.sleep(0.001)
    """
)


def test_sigkilled_writer_leaves_a_readable_file(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-c", _WRITER, str(path)],
        stdout=subprocess.PIPE,
        text=True,
        cwd=Path(__file__).resolve().parents[2],
    )
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == "ready"
        time.sleep(1.6)  # a few flush intervals: complete chunks are on disk
    finally:
        kill_s = time.monotonic()  # CLOCK_MONOTONIC: the writer's clock too
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL
    r = read_recording(path)
    assert not r.complete
    assert len(r.messages) >= 200
    # a killed process loses at most the last second (the bound)
    assert kill_s - r.messages[-1].time_s <= 1.0
    # every recovered message is intact and in order: no gap, no corruption
    counters = [int.from_bytes(m.data[:4], "little") for m in r.messages]
    assert counters == list(range(len(counters)))
    assert all(m.data == m.data[:4] * 16 for m in r.messages)


def test_sigkilled_daemon_leaves_a_readable_recording(tmp_path: Path) -> None:
    """A real `selfprotect run` process, fed MAVLink heartbeats at 50 Hz, SIGKILLed."""
    from pymavlink.dialects.v20 import common

    port = free_udp_port()
    rec_dir = tmp_path / "rec"
    rec_dir.mkdir()
    cfg = tmp_path / "c.toml"
    cfg.write_text(
        f'mode = "monitor"\n[autopilot]\nurl = "udpin:127.0.0.1:{port}"\n'
        f'[[scanner]]\nname = "front"\ntcp = "127.0.0.1:1"\n'  # refused: it keeps retrying
        f'[recording]\ndir = "{rec_dir}"\n'
    )
    proc = subprocess.Popen(
        [sys.executable, "-m", "companion.cli.main", "run", "--config", str(cfg)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        cwd=Path(__file__).resolve().parents[2],
    )
    mav = common.MAVLink(None, srcSystem=1, srcComponent=1)
    sent = 0
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:

            def heartbeats_for(seconds: float, until_recording: bool = False) -> int:
                n = 0
                deadline = time.monotonic() + seconds
                while time.monotonic() < deadline:
                    if until_recording and any(rec_dir.glob("*.mcap")):
                        break
                    hb = common.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3).pack(mav)
                    tx.sendto(hb, ("127.0.0.1", port))
                    n += 1
                    time.sleep(0.02)
                return n

            # however long the start takes (imports, kernels loaded from their cache), then 3 s
            heartbeats_for(60.0, until_recording=True)
            sent = heartbeats_for(3.0)
            assert proc.poll() is None, "the daemon stopped by itself"
    finally:
        kill_s = time.monotonic()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL
    files = list(rec_dir.glob("*.mcap"))
    assert len(files) == 1
    r = read_recording(files[0])
    assert not r.complete
    rx = [m for m in r.messages if m.topic == topics.MAVLINK_RX]
    # received and recorded (the first ones may precede the link's bind; at most the last
    # second, 50 heartbeats, may be lost)
    assert len(rx) >= sent - 50 - 25
    assert all(m.data[0] == 0xFD for m in rx)  # whole MAVLink 2 packets
    assert kill_s - rx[-1].time_s <= 1.0


def test_truncated_mid_chunk_keeps_earlier_chunks(tmp_path: Path) -> None:
    path = tmp_path / "t.mcap"
    now = [0.0]
    rec = Recorder(path, clock=lambda: now[0], chunk_size_bytes=512, compression="none")
    for i in range(100):
        now[0] = i * 0.01
        rec.raw("/x", bytes([i]) * 50, now[0])
    rec.close()
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    r = read_recording(cut)
    assert not r.complete and r.recovered_error
    assert 10 < len(r.messages) < 100
    assert [m.data[0] for m in r.messages] == list(range(len(r.messages)))


def test_tlog_reader(tmp_path: Path) -> None:
    from pymavlink.dialects.v20 import common

    mav = common.MAVLink(None, srcSystem=1, srcComponent=1)
    pkts = [
        common.MAVLink_heartbeat_message(2, 12, 129, 0x60000, 4, 3).pack(mav),
        common.MAVLink_attitude_message(1000, 0.1, 0.2, 0.3, 0, 0, 0).pack(mav),
    ]
    blob = b"".join(
        struct.pack(">Q", 1_700_000_000_000_000 + k * 1000) + p for k, p in enumerate(pkts)
    )
    path = tmp_path / "x.tlog"
    path.write_bytes(b"\x00garbage" + blob)
    out = list(read_tlog(path))
    assert [p for _, p in out] == pkts
    assert abs(out[1][0] - out[0][0] - 0.001) < 1e-6


def test_tlog_reader_checks_each_packets_crc(tmp_path: Path) -> None:
    """A start byte and a length are found in any file: without the CRC, random bytes gave
    "packets" stamped thousands of years apart (and a replay with them never ended)."""
    import random

    import pytest
    from pymavlink.dialects.v20 import common

    from companion.errors import RecordingError

    mav = common.MAVLink(None, srcSystem=1, srcComponent=1)
    good = common.MAVLink_heartbeat_message(2, 12, 129, 0x60000, 4, 3).pack(mav)
    hurt = bytearray(common.MAVLink_heartbeat_message(2, 12, 129, 0x60000, 4, 3).pack(mav))
    hurt[12] ^= 0x01  # one payload bit: the CRC no longer holds
    stamp = struct.pack(">Q", 1_700_000_000_000_000)
    path = tmp_path / "x.tlog"
    path.write_bytes(stamp + bytes(hurt) + stamp + good)
    assert [p for _, p in read_tlog(path)] == [good]
    rng = random.Random(7)
    noise = tmp_path / "noise.tlog"
    noise.write_bytes(bytes(rng.randrange(256) for _ in range(20000)))
    with pytest.raises(RecordingError, match=r"holds no MAVLink packet .*not a \.tlog"):
        list(read_tlog(noise))
    empty = tmp_path / "empty.tlog"
    empty.write_bytes(b"")
    with pytest.raises(RecordingError, match="holds no MAVLink packet"):
        list(read_tlog(empty))


def test_prune_by_count_size_and_free_space(
    tmp_path: Path, make_recordings: MakeRecordings
) -> None:
    from companion.recording import prune_recordings

    def make(n: int) -> list[Path]:
        return make_recordings(tmp_path, n)  # run-00 is the oldest

    files = make(10)
    assert prune_recordings(tmp_path, keep=8) == files[:2]
    # all of them take 8000 bytes; at most 5500: the three oldest go
    assert prune_recordings(tmp_path, keep=100, max_total_bytes=5500) == files[2:5]
    # 1500 bytes free of 4000 wanted: the three oldest go (each frees 1000)
    got = prune_recordings(tmp_path, keep=0, min_free_bytes=4000, free_bytes=lambda _: 1500)
    assert got == files[5:8]
    assert sorted(tmp_path.glob("*.mcap")) == files[8:]
    # nothing over any limit: nothing removed
    assert prune_recordings(tmp_path, keep=2, max_total_bytes=2000, min_free_bytes=1) == []


def test_prune_leaves_other_files_counts_the_new_one_and_names_what_it_removes(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, make_recordings: MakeRecordings
) -> None:
    """An analyst's edited copy in recording.dir is not a recording to prune; keep_files counts
    the file the run is about to open; each removal is logged by name; a disk that would stay
    short of min_free_mb with every recording gone keeps them, with a warning."""
    from companion.recording import prune_recordings

    files = make_recordings(tmp_path, 4)
    edited = tmp_path / "head-on-edited.mcap"  # the oldest file of all
    edited.write_bytes(b"x" * 1000)
    os.utime(edited, (1.0, 1.0))
    # keep 3 with one about to be opened: two old ones stay
    assert prune_recordings(tmp_path, keep=3, new_files=1) == files[:2]
    assert edited.exists()
    # a disk short by more than every recording frees: none removed for it, and a warning
    with caplog.at_level(logging.INFO, logger="companion.recording.recorder"):
        got = prune_recordings(tmp_path, keep=0, min_free_bytes=10**9, free_bytes=lambda _: 0)
    assert got == [] and files[2].exists() and files[3].exists()
    warned = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warned) == 1 and "less than recording.min_free_mb" in warned[0].getMessage()
    assert "would not free enough" in warned[0].getMessage()
    # short by less than they free: the oldest go, each named, until the limit is met
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="companion.recording.recorder"):
        got = prune_recordings(tmp_path, keep=0, min_free_bytes=1500, free_bytes=lambda _: 0)
    assert got == files[2:] and edited.exists()
    assert str(files[2]) in caplog.text and str(files[3]) in caplog.text
    with caplog.at_level(logging.INFO, logger="companion.recording.recorder"):
        got = prune_recordings(tmp_path, keep=0, min_free_bytes=1500, free_bytes=lambda _: 0)
    assert got == []


def test_a_never_closed_recording_says_it_was_not_closed(tmp_path: Path) -> None:
    """A killed writer's file ends after a whole chunk: not 'inside a record header'."""
    path = tmp_path / "open.mcap"
    rec = Recorder(path, clock=lambda: 0.0)
    rec.json(topics.EVENTS, {"time_s": 0.0, "kind": "x", "text": "y"}, 0.0)
    rec.tick(10.0)  # the chunk is closed and written out; the file is never finished
    r = read_recording(path)
    assert not r.complete and len(r.messages) == 1
    assert r.recovered_error is not None
    assert "without its summary and footer" in r.recovered_error
    rec.close()
