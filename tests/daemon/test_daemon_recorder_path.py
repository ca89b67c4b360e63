"""The recorder off the scan path: raw bytes queued in call order, chunks closed at ticks."""

from __future__ import annotations

import io
from pathlib import Path

from companion.recording import Recorder, read_recording, topics
from companion.recording.recorder import IDLE_FLUSH_FRACTION


def test_raw_is_queued_and_written_in_call_order(tmp_path: Path) -> None:
    path = tmp_path / "r.mcap"
    rec = Recorder(path, clock=lambda: 0.0, compression="none")
    rec.raw(topics.scanner_rx("front"), b"\x02a", 1.0)
    rec.raw(topics.MAVLINK_RX, b"\xfdb", 1.5)
    assert rec._pending_raw  # not written yet: nothing on the scan path
    rec.json(topics.DECISIONS, {"seq": 1}, 2.0)  # the raw bytes go first
    rec.raw(topics.scanner_rx("front"), b"\x02c", 2.5)
    rec.close()  # close writes what is still queued
    r = read_recording(path)
    assert [(m.topic, m.time_s, m.data) for m in r.messages] == [
        (topics.scanner_rx("front"), 1.0, b"\x02a"),
        (topics.MAVLINK_RX, 1.5, b"\xfdb"),
        (topics.DECISIONS, 2.0, b'{"seq":1}'),
        (topics.scanner_rx("front"), 2.5, b"\x02c"),
    ]


def test_tick_writes_queued_raw_bytes(tmp_path: Path) -> None:
    rec = Recorder(io.BytesIO(), clock=lambda: 0.0)
    rec.raw("/x", b"abc", 0.1)
    rec.tick(0.1)
    assert not rec._pending_raw and rec.messages == 1


def _flushes(rec: Recorder) -> list[int]:
    calls: list[int] = []
    inner = rec._flush

    def counting() -> None:
        calls.append(1)
        inner()

    rec._flush = counting  # type: ignore[method-assign]
    return calls


def test_idle_tick_flushes_early_timer_tick_at_the_interval() -> None:
    rec = Recorder(io.BytesIO(), clock=lambda: 0.0, flush_interval_s=0.5)
    calls = _flushes(rec)
    early = 0.5 * IDLE_FLUSH_FRACTION
    rec.json(topics.EVENTS, {"a": 1}, 0.1)
    rec.tick(early - 0.01)
    rec.tick(early - 0.01, idle=True)
    assert calls == []
    rec.tick(early + 0.01)  # the timer waits for the whole interval
    assert calls == []
    rec.tick(early + 0.01, idle=True)  # right after a scan: most of it has passed, flush now
    assert calls == [1]
    rec.tick(early + 0.5 - 0.01)  # counted from that flush
    assert calls == [1]
    rec.tick(early + 0.51)
    assert calls == [1, 1]


def test_idle_tick_flushes_a_full_chunk() -> None:
    rec = Recorder(io.BytesIO(), clock=lambda: 0.0, chunk_size_bytes=1000)
    calls = _flushes(rec)
    rec.json(topics.EVENTS, {"pad": "x" * 500}, 0.0)
    rec.tick(0.0, idle=True)
    assert calls == []
    rec.json(topics.EVENTS, {"pad": "x" * 500}, 0.0)
    rec.tick(0.0)  # the timer's tick leaves it to the idle one (or the interval)
    assert calls == []
    rec.tick(0.0, idle=True)
    assert calls == [1]


def test_the_writer_still_closes_chunks_without_ticks(tmp_path: Path) -> None:
    # Nobody ticks: the writer's own limit (a few chunk sizes) still makes several chunks.
    path = tmp_path / "t.mcap"
    rec = Recorder(path, clock=lambda: 0.0, chunk_size_bytes=512, compression="none")
    for i in range(200):
        rec.json("/x", {"i": i, "pad": "y" * 40}, i * 0.01)
    rec.close()
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    r = read_recording(cut)
    assert 10 < len(r.messages) < 200


async def test_coalescing_tap_joins_reads_up_to_the_one_completing_a_telegram() -> None:
    from companion.daemon.taps import TappedTransport
    from drivers.lms2xx.transport import memory_pair

    host, device = memory_pair(garble_on_baud_mismatch=False)
    seen: list[tuple[str, bytes, float]] = []
    now = [1.0]
    tapped = TappedTransport(host, lambda d, b, t: seen.append((d, b, t)), lambda: now[0],
                             coalesce=True)  # fmt: skip
    await tapped.open()
    await device.open()
    for i, part in enumerate((b"\x02\x80", b"ab", b"cd")):
        now[0] = 1.0 + i
        device.write_nowait(part)
        assert await tapped.read() == part  # the reader gets every read as it comes
    assert seen == []  # held: no telegram completed yet
    tapped.events_completed()  # the reader's codec completed one with the last read
    assert seen == [("rx", b"\x02\x80abcd", 3.0)]  # one piece, the last read's stamp
    now[0] = 4.0
    device.write_nowait(b"\x02")
    await tapped.read()
    now[0] = 5.0
    await tapped.write(b"\x02\x00req")  # what came in is reported before what goes out
    assert seen[1:] == [("rx", b"\x02", 4.0), ("tx", b"\x02\x00req", 5.0)]
    await device.read()
    tapped.events_completed()  # nothing held: nothing reported
    assert len(seen) == 3
