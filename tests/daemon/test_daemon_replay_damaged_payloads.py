"""Replay of recordings whose chunks are whole but whose payloads or stamps are not what the
service writes (an editing tool's, a clock jump, a stray .tlog stamp): a warning and the rest
replayed, or one clear RecordingError; never a traceback, never a hang (a timer grid run
through decades). Each case is a copy of one short sim --fast recording with one message
edited (tests/daemon/mcap_edit.py)."""

from __future__ import annotations

import logging
import struct
from collections.abc import Callable
from pathlib import Path

import pytest
from mcap_edit import copy_recording
from pymavlink.dialects.v20 import common as mavlink

from companion.daemon.sim_fast import FastRun, fly_fast
from companion.errors import RecordingError
from companion.recording import read_recording, topics
from companion.recording.replay import GAP_S, TLOG_MARGIN_S, replay_file, silences
from sitl_mock.scenario import load_scenario

# (a hang would be the grid run through the edited gap: the bound makes it a failure)
pytestmark = pytest.mark.timeout(120)

Edit = Callable[[str, int, int, bytes], tuple[int, bytes]]


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("flight") / "head_on.mcap"
    fly_fast(FastRun(load_scenario("head_on"), protect=True, record_file=path, duration_s=6.0))
    return path


def _edited(flight: Path, tmp_path: Path, topic: str, index: int, change: Edit) -> Path:
    def edit(t: str, i: int, log_ns: int, data: bytes) -> tuple[int, bytes]:
        return change(t, i, log_ns, data) if (t, i) == (topic, index) else (log_ns, data)

    return copy_recording(flight, tmp_path / "edited.mcap", edit=edit)


def _payload(data: bytes) -> Edit:
    return lambda _t, _i, log_ns, _d: (log_ns, data)


def _middle(flight: Path, topic: str) -> int:
    return len(read_recording(flight).topic(topic)) // 2


@pytest.mark.parametrize(
    "payload",
    [
        b'{"poll_s":[1' + b"0" * 400 + b'],"tick_s":1.0}',  # an int no float holds
        b'{"poll_s":' + b"[" * 100_000 + b"]" * 100_000 + b',"tick_s":1.0}',  # nested deep
        b'{"poll_s":[-1000000.0],"tick_s":1.0}',  # back in time (the grid would re-run 1e8 s)
        b'{"poll_s":[],"tick_s":-5.0}',  # the tick back in time
    ],
    ids=["bigint", "nested", "poll-back", "tick-back"],
)
def test_a_damaged_timers_message_is_warned_of_and_the_replay_goes_on(
    flight: Path, tmp_path: Path, payload: bytes, caplog: pytest.LogCaptureFixture
) -> None:
    middle = _middle(flight, topics.TIMERS)
    path = _edited(flight, tmp_path, topics.TIMERS, middle, _payload(payload))
    with caplog.at_level(logging.WARNING):
        result = replay_file(path, jobs=1)
    assert any("damaged /timers message" in r.getMessage() for r in caplog.records)
    assert result.decisions and result.duration_s < 10.0


def test_a_stamp_decades_away_is_jumped_not_run_through(flight: Path, tmp_path: Path) -> None:
    decades_ns = 10**18  # ~32 years
    path = _edited(
        flight, tmp_path, topics.MAVLINK_TX, 3, lambda _t, _i, log_ns, d: (log_ns + decades_ns, d)
    )
    times = [m.time_s for m in read_recording(path).messages]
    (gap,) = silences(times)
    assert gap[1] - gap[0] > 0.9e9
    result = replay_file(path, jobs=1)  # (the timers jump the silence: seconds, not years)
    assert result.decisions
    # a silence under GAP_S is run through on the grid, as live
    assert silences([0.0, GAP_S - 1.0, 2 * GAP_S - 2.0]) == []


@pytest.mark.parametrize("payload", [b"[1]", b"not json", b'"text"'])
def test_a_damaged_event_is_left_out_with_a_warning(
    flight: Path, tmp_path: Path, payload: bytes, caplog: pytest.LogCaptureFixture
) -> None:
    path = _edited(flight, tmp_path, topics.EVENTS, 0, _payload(payload))
    with caplog.at_level(logging.WARNING):
        result = replay_file(path, jobs=1)
    assert result.reproduced
    assert any(
        "/events message at" in r.getMessage() and "left out" in r.getMessage()
        for r in caplog.records
    )


@pytest.mark.parametrize(
    ("topic", "payload", "says"),
    [
        (topics.DECISIONS, b"[1]", r"the /decisions message at [0-9.]+ s is not a JSON object"),
        (topics.DECISIONS, b"{not json", r"the /decisions message at [0-9.]+ s is not JSON"),
        (topics.POSES, b"xx", r"a /poses record that is not JSON"),
        (topics.POSES, b"[1]", r"malformed /poses record \[1\]"),
    ],
)
def test_a_damaged_decision_or_pose_is_one_clear_error(
    flight: Path, tmp_path: Path, topic: str, payload: bytes, says: str
) -> None:
    path = _edited(flight, tmp_path, topic, _middle(flight, topic), _payload(payload))
    with pytest.raises(RecordingError, match=says):
        replay_file(path, jobs=1)


def _tlog_of(recording: Path, out: Path, stray_s: float | None = None) -> Path:
    """The recording's MAVLink in as a .tlog (unix stamps), one packet a stamp; ``stray_s``:
    one more packet (a copy of the first) stamped that far after the start."""
    rec = read_recording(recording)
    meta = rec.metadata["selfprotect"]
    to_unix = float(meta["wall_start_s"]) - float(meta["clock_start_s"])
    parser = mavlink.MAVLink(None)
    packets: list[tuple[float, bytes]] = []
    for m in rec.topic(topics.MAVLINK_RX):
        for msg in parser.parse_buffer(m.data) or []:
            packets.append((m.time_s + to_unix, bytes(msg.get_msgbuf())))
    if stray_s is not None:
        packets.insert(len(packets) // 2, (packets[0][0] + stray_s, packets[0][1]))
    out.write_bytes(b"".join(struct.pack(">Q", round(t * 1e6)) + p for t, p in packets))
    return out


def test_a_tlog_packet_stamped_years_off_is_left_out(
    flight: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    plain = replay_file(flight, tlog=_tlog_of(flight, tmp_path / "plain.tlog"), jobs=1)
    fifty_years_s = 50 * 365.25 * 86400
    stray = _tlog_of(flight, tmp_path / "stray.tlog", stray_s=fifty_years_s)
    with caplog.at_level(logging.WARNING):
        result = replay_file(flight, tlog=stray, jobs=1)
    assert any(
        "1 of the .tlog's" in (text := r.getMessage())
        and f"more than {TLOG_MARGIN_S:.0f} s" in text
        for r in caplog.records
    )
    # the replay's span is the recording's, and it decides as without the stray packet
    assert result.duration_s == pytest.approx(plain.duration_s)
    assert list(result.decisions) == list(plain.decisions) and plain.decisions
