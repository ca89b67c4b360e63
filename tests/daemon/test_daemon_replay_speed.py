"""What the replay and sim --fast speed-ups must not change: exact reproduction, same summaries.

- simulated time moves in whole nanoseconds (what a recording can store), so a fast-sim recording
  replays exactly even when a threshold is met at the very instant (ten balls: a track confirmed
  at 0.565 s, which the clock had as 0.5650000000000001 and the recording as 0.565);
- reading only some topics gives exactly those messages of a full read;
- the summary's setpoint figures (which skip parsing packets that cannot be setpoints) equal a
  full parse of every packet sent;
- ``selfprotect replay``'s pacing flags;
- replay's cheaper paths (JSON without the encoding sniff, the session's pose telemetry dropped
  when /poses are recorded, a whole-record comparison first) change no verdict: an edited
  decision is still reported, garbage MAVLink still never raises.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import json
import math
import random
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.cli import replay_cmd
from companion.daemon.sim_fast import FastRun, fly_fast
from companion.daemon.sim_summary import setpoint_stats
from companion.daemon.virtual_time import SimClock, run_virtual
from companion.errors import ConfigError
from companion.recording import read_recording, topics
from companion.recording.reader import RecordedMessage
from companion.recording.replay import Replayer, replay_file
from sitl_mock.scenario import load_scenario
from sitl_mock.ten_balls import ten_balls_toml

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module")
def ten_balls(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("ten_balls")
    scen = d / "ten_balls.toml"
    scen.write_text(ten_balls_toml(1.5, closing=True))
    record = d / "ten_balls.mcap"
    out = fly_fast(FastRun(load_scenario(str(scen)), protect=True, record_file=record))
    assert out.decisions > 50
    return record


def test_sim_clock_stays_on_whole_nanoseconds() -> None:
    clock = SimClock(0.1)
    for _ in range(1000):
        clock.advance(0.005)
        assert clock() == round(clock(), 9)
    assert clock() == pytest.approx(5.1, abs=1e-12)
    clock.advance(0.0)
    clock.advance(-1.0)  # never backwards
    assert clock() == pytest.approx(5.1, abs=1e-12)


def test_virtual_loop_times_are_whole_nanoseconds() -> None:
    clock = SimClock(0.0)
    seen: list[float] = []

    async def main() -> None:
        for _ in range(300):
            await asyncio.sleep(0.005)
            seen.append(clock())
            await asyncio.sleep(0.0033)
            seen.append(clock())

    run_virtual(main(), clock)
    assert all(t == round(t, 9) for t in seen)
    assert seen[-1] == pytest.approx(300 * 0.0083, abs=1e-9)


def test_ten_balls_fast_recording_replays_exactly(ten_balls: Path) -> None:
    result = replay_file(ten_balls)
    assert result.recorded and len(result.decisions) == len(result.recorded)
    assert result.mismatches == []
    assert result.reproduced
    assert any(d["tracks"] for d in result.decisions)  # the balls were tracked
    # every recorded time is already a whole nanosecond (nothing was lost in the file)
    assert all(d["scan_s"] == round(d["scan_s"], 9) for d in result.recorded)


def test_reading_some_topics_gives_exactly_those_messages(ten_balls: Path) -> None:
    full = read_recording(ten_balls)
    wanted = (topics.MAVLINK_TX, topics.DECISIONS)
    some = read_recording(ten_balls, topics=wanted)
    assert some.complete and some.metadata == full.metadata
    assert some.messages == [m for m in full.messages if m.topic in wanted]
    assert some.topics() == set(wanted)
    assert read_recording(ten_balls, topics=()).messages == []


def test_setpoint_stats_equal_a_full_parse(ten_balls: Path) -> None:
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    n, amax = 0, 0.0
    rec = read_recording(ten_balls)
    for m in rec.topic(topics.MAVLINK_TX):
        for msg in parser.parse_buffer(m.data) or []:
            if msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
                n += 1
                amax = max(amax, math.sqrt(msg.afx**2 + msg.afy**2 + msg.afz**2))
    decisions = rec.topic(topics.DECISIONS)
    threats = sum(1 for d in decisions if d.json().get("threat"))
    assert n > 0
    assert setpoint_stats(ten_balls) == (n, amax, len(decisions), threats)


def _replay_args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    replay_cmd.add_arguments(parser)
    return parser.parse_args(argv)


def test_replay_flags(ten_balls: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert _replay_args([str(ten_balls)]).speed is None  # as fast as it goes by default
    assert _replay_args([str(ten_balls), "--fast"]).fast
    assert _replay_args([str(ten_balls), "--speed", "20"]).speed == 20.0
    with pytest.raises(SystemExit):
        _replay_args([str(ten_balls), "--fast", "--speed", "2"])  # one or the other
    with pytest.raises(ConfigError, match="--speed must be a number > 0"):
        replay_cmd.run(_replay_args([str(ten_balls), "--speed", "0"]))
    assert replay_cmd.run(_replay_args([str(ten_balls), "--fast", "--quiet"])) == 0
    assert "reproduces the recorded decisions exactly" in capsys.readouterr().out


# -- what replay's cheaper paths must not change ---------------------------------------------


@settings(max_examples=200, deadline=None)
@given(
    obj=st.recursive(
        st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(),
        lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(), inner, max_size=4),
        max_leaves=12,
    ),
    spaced=st.booleans(),
)
def test_recorded_json_parses_as_json_loads(obj: object, spaced: bool) -> None:
    data = json.dumps(obj, separators=(", ", ": ") if spaced else (",", ":")).encode()
    assert RecordedMessage("/t", 0.0, data, "json").json() == json.loads(data)


@pytest.mark.parametrize(
    "data",
    [
        b'{"a": 1}',
        b"\xef\xbb\xbf{}",  # a UTF-8 BOM: json.loads' own handling
        '{"a": 1}'.encode("utf-16-le"),  # '{' then a NUL: json.loads sniffs UTF-16
        '{"a": 1}'.encode("utf-16"),
        b'{"a": "\\ud800"}',  # a lone surrogate escape
        b"[1, 2]",
        b"{",  # broken: the same error
        b'{"a": "\xff"}',  # not UTF-8: the same error
    ],
)
def test_recorded_json_edge_cases(data: bytes) -> None:
    try:
        want: object = json.loads(data)
    except ValueError as exc:  # JSONDecodeError and UnicodeDecodeError
        with pytest.raises(type(exc)):
            RecordedMessage("/t", 0.0, data, "json").json()
        return
    assert RecordedMessage("/t", 0.0, data, "json").json() == want


def test_recorded_poses_replace_the_sessions_own(ten_balls: Path) -> None:
    replayer = Replayer(ten_balls)
    codec = replayer.link.session.codec
    assert replayer.recording.topic(topics.POSES)
    assert codec.keep_ids is not None
    assert mavlink.MAVLINK_MSG_ID_ATTITUDE not in codec.keep_ids
    assert mavlink.MAVLINK_MSG_ID_HEARTBEAT in codec.keep_ids
    result = replayer.run()
    assert result.reproduced
    # position and attitude were dropped unparsed; the vehicle's modes still followed
    assert codec.skipped_count >= len(replayer.recording.topic(topics.MAVLINK_RX)) // 2
    assert replayer.link.state is not None and replayer.link.state.pose is None
    assert result.vehicle_modes


def _edited(replayer: Replayer, index: int, **changes: object) -> int:
    """Change the ``index``-th recorded decision in memory; returns its seq."""
    msgs = replayer.recording.messages
    at = [i for i, m in enumerate(msgs) if m.topic == topics.DECISIONS][index]
    rec = msgs[at].json()
    rec.update(changes)
    msgs[at] = dataclasses.replace(msgs[at], data=json.dumps(rec).encode())
    return int(rec["seq"])


def test_a_changed_decision_is_still_reported(ten_balls: Path) -> None:
    replayer = Replayer(ten_balls)
    seq = _edited(replayer, 30, n_points=12345)
    result = replayer.run()
    assert not result.reproduced
    assert [m[0] for m in result.mismatches] == [seq]
    assert result.mismatches[0][1]["n_points"] == 12345


def test_a_changed_non_compared_field_is_not_a_mismatch(ten_balls: Path) -> None:
    replayer = Replayer(ten_balls)
    _edited(replayer, 30, reason="edited by hand")  # "reason" is not compared
    result = replayer.run()
    assert result.mismatches == [] and result.reproduced


def test_garbage_mavlink_in_a_recording_never_raises(ten_balls: Path) -> None:
    replayer = Replayer(ten_balls)
    msgs = replayer.recording.messages
    rng = random.Random(5)
    for i, m in enumerate(msgs):
        if m.topic == topics.MAVLINK_RX and i % 7 == 0:
            junk = bytearray(m.data)
            for _ in range(3):
                junk[rng.randrange(len(junk))] = rng.randrange(256)
            msgs[i] = dataclasses.replace(m, data=bytes(junk) + bytes([0xFD, 9, 0]))
    result = replayer.run()  # decisions may differ; nothing raises
    assert len(result.decisions) == len(result.recorded)
    assert replayer.link.session.codec.bad_count > 0
