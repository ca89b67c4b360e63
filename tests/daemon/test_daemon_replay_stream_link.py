"""Replay of a recording from a serial (or TCP) autopilot link: a byte stream cut at reads.

A UDP link delivers whole MAVLink frames per read, a serial one whatever the read returned. The
recording says which (metadata ``mavlink_datagrams``) and replay parses the recorded pieces the
same way. Here a fast-sim recording's /mavlink/rx datagrams are cut into pieces the way a UART
read would return them (each piece stamped with the time its bytes arrived) and marked as a
stream: replay must reproduce every decision; marked as datagrams, the cut frames are lost and
it must not. The service marks its own recordings from the link it opened.
"""

from __future__ import annotations

import random
from pathlib import Path

from companion.autopilot.transports import MemoryTransport
from companion.config import config_from_mapping
from companion.daemon.service import Devices, Service
from companion.daemon.sim_fast import FastRun, fly_fast
from companion.daemon.sim_setup import daemon_table
from companion.recording import read_recording, topics
from companion.recording.recorder import Recorder
from companion.recording.replay import replay_file
from sitl_mock.scenario import load_scenario


def _rewrite(src: Path, dst: Path, *, datagrams: str, seed: int) -> int:
    """``src`` with each /mavlink/rx datagram cut into 1-3 pieces; returns how many were cut."""
    rec = read_recording(src)
    meta = dict(rec.metadata["selfprotect"])
    meta[topics.MAVLINK_DATAGRAMS_KEY] = datagrams
    rng = random.Random(seed)
    out = Recorder(dst, clock=lambda: 0.0, metadata=meta)
    cut = 0
    for m in rec.messages:
        if m.topic == topics.MAVLINK_RX and len(m.data) > 2:
            points = sorted(rng.sample(range(1, len(m.data)), k=min(2, len(m.data) - 1)))
            if rng.random() < 0.7:
                cut += 1
                pieces = [
                    m.data[a:b] for a, b in zip([0, *points], [*points, len(m.data)], strict=True)
                ]
            else:
                pieces = [m.data]
            for piece in pieces:
                out.raw(m.topic, piece, m.time_s)
        elif m.encoding == topics.RAW_ENCODING:
            out.raw(m.topic, m.data, m.time_s)
        else:
            out.json_bytes(m.topic, m.data, m.time_s)
    out.close()
    return cut


def test_a_stream_link_recording_replays_as_a_stream(tmp_path: Path) -> None:
    src = tmp_path / "udp.mcap"
    fly_fast(FastRun(load_scenario("head_on"), protect=True, record_file=src, duration_s=7.0))
    meta = read_recording(src).metadata["selfprotect"]
    assert meta[topics.MAVLINK_DATAGRAMS_KEY] == "1"  # the fast sim's memory link: datagrams
    assert replay_file(src).reproduced

    stream = tmp_path / "serial.mcap"
    assert _rewrite(src, stream, datagrams="0", seed=3) > 100
    result = replay_file(stream)
    assert result.reproduced, result.mismatches[:2]
    assert len(result.decisions) == len(replay_file(src).decisions)

    wrong = tmp_path / "serial-as-udp.mcap"
    _rewrite(src, wrong, datagrams="1", seed=3)
    assert not replay_file(wrong).reproduced  # the cut frames are lost: the flag matters


def _service(url: str, transport: MemoryTransport | None = None) -> Service:
    scenario = load_scenario("head_on")
    table = daemon_table(
        scenario, protect=True, autopilot_url=url,
        scanner_endpoints={"front": {"tcp": "127.0.0.1:2112"}},
    )  # fmt: skip
    return Service(config_from_mapping(table), devices=Devices(link_transport=transport))


def test_the_service_marks_its_link() -> None:
    assert _service("udpin:127.0.0.1:14540")._link_delivers_datagrams()
    assert not _service("tcp:127.0.0.1:5760")._link_delivers_datagrams()
    assert not _service("serial:/dev/ttyAMA0:921600")._link_delivers_datagrams()
    assert _service("tcp:127.0.0.1:5760", MemoryTransport())._link_delivers_datagrams()
