"""Replay runs the link's timer and the daemon's tick when they ran live (the /timers topic),
not on a regular grid.

Why it matters: what only a timer decides (a mode switch timing out, a hold-off expiring, a
heartbeat declared lost) falls between two particular scans live. On a grid, replay could put it
on the other side of a scan, and that scan's decision differ. Live, the timer's runs are not on
a grid: each sleep starts after the run before it, so the loop's work delays every later run.
These flights run the link's timer every 23 ms (a loaded loop's drift, exaggerated) in sim --fast
(the daemon's own code on a simulated clock), so that the recorded times and the grid differ.
"""

from __future__ import annotations

import itertools
import logging
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink

import companion.daemon.service as service_mod
import sitl_mock.autopilot.vehicle as vehicle_mod
from companion.autopilot.mavlink_link import PymavlinkLink
from companion.daemon.sim_fast import FastRun, fly_fast
from companion.recording import read_recording, topics
from companion.recording import replay as replay_mod
from companion.recording.reader import RecordedMessage
from companion.recording.replay import recorded_timers, replay_file
from sitl_mock.scenario import load_scenario

LIVE_PERIOD_S = 0.023  # the link's timer in these flights (the replay grid's is 0.01)
PX4_OFFBOARD = 6  # DO_SET_MODE param2 (PX4's main mode)


@pytest.fixture
def slow_link_timer(monkeypatch: pytest.MonkeyPatch) -> None:
    """The daemon's link runs its timer every LIVE_PERIOD_S."""
    opened = service_mod.open_link

    def open_slow(*args: Any, **kwargs: Any) -> Any:
        link = opened(*args, **kwargs)
        link.tick_s = LIVE_PERIOD_S
        return link

    monkeypatch.setattr(service_mod, "open_link", open_slow)


@pytest.fixture
def offboard_never_shown(monkeypatch: pytest.MonkeyPatch) -> None:
    """The mock PX4 acknowledges OFFBOARD and stays where it is (as PX4 does for a mode it
    cannot enter without saying so): the daemon's switch times out, on its timer."""
    set_mode = vehicle_mod._COMMANDS[mavlink.MAV_CMD_DO_SET_MODE]

    def ignoring_offboard(vehicle: Any, link: Any, p: list[float]) -> tuple[int, str]:
        if int(p[1]) == PX4_OFFBOARD:
            return mavlink.MAV_RESULT_ACCEPTED, "acknowledged, not entered (test)"
        return set_mode(vehicle, link, p)

    monkeypatch.setitem(vehicle_mod._COMMANDS, mavlink.MAV_CMD_DO_SET_MODE, ignoring_offboard)


def _fly(path: Path, scenario: str = "crossing") -> None:
    fly_fast(FastRun(load_scenario(scenario), protect=True, record_file=path))


@pytest.mark.usefixtures("slow_link_timer")
def test_the_recording_holds_when_the_timers_ran(tmp_path: Path) -> None:
    path = tmp_path / "r.mcap"
    _fly(path, "head_on")
    msgs = read_recording(path).topic(topics.TIMERS)
    polls, ticks = recorded_timers(msgs)
    gaps = [b - a for a, b in itertools.pairwise(polls)]
    # (the first two: the run at connect, then the timer's first, at the same instant)
    assert gaps[0] == 0.0
    assert all(g == pytest.approx(LIVE_PERIOD_S, abs=1e-6) for g in gaps[1:])
    assert all(b - a == pytest.approx(service_mod.TICK_S, abs=1e-6)
               for a, b in itertools.pairwise(ticks))  # fmt: skip
    # one message a tick, stamped with it, and the last one the stop's: the hand-back's runs
    assert [m.time_s for m in msgs[:-1]] == pytest.approx(ticks)
    assert msgs[-1].json()["tick_s"] is None and msgs[-1].json()["poll_s"]
    assert polls[-1] > ticks[-1]


@pytest.mark.usefixtures("slow_link_timer")
def test_replay_steps_the_link_at_the_recorded_times(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "r.mcap"
    _fly(path, "head_on")
    polls, _ = recorded_timers(read_recording(path).topic(topics.TIMERS))
    stepped: list[float] = []
    step = PymavlinkLink.step

    def spied(self: PymavlinkLink, now_s: float) -> None:
        stepped.append(now_s)
        step(self, now_s)

    monkeypatch.setattr(PymavlinkLink, "step", spied)
    result = replay_file(path, jobs=1)
    assert result.reproduced
    last_s = read_recording(path).messages[-1].time_s
    assert stepped == [t for t in polls if t <= last_s]


@pytest.mark.usefixtures("slow_link_timer", "offboard_never_shown")
def test_a_switch_timing_out_replays_between_the_same_scans(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "r.mcap"
    with caplog.at_level(logging.WARNING):
        _fly(path)
    assert any("not shown" in r.getMessage() or "timed out" in r.getMessage()
               for r in caplog.records), "the flight's switch did not time out"  # fmt: skip
    result = replay_file(path, jobs=1)
    assert result.reproduced, result.mismatches[:1]
    # the control: on the grid the timeout falls on the other side of a scan (so this flight
    # does test the timers' times)
    monkeypatch.setattr(replay_mod, "recorded_timers", lambda msgs: ([], []))
    on_grid = replay_file(path, jobs=1)
    assert not on_grid.reproduced
    assert [(new["engaged"], new["command"]) for _, _, new in on_grid.mismatches] == [
        (False, "none")
    ]


def _messages(*payloads: bytes) -> Iterator[RecordedMessage]:
    return (RecordedMessage(topics.TIMERS, float(i), p, "json") for i, p in enumerate(payloads))


def test_recorded_timers_read_every_message() -> None:
    polls, ticks = recorded_timers(
        _messages(b'{"poll_s":[0.0,0.01],"tick_s":0.0}', b'{"poll_s":[0.02],"tick_s":null}')
    )
    assert polls == [0.0, 0.01, 0.02] and ticks == [0.0]


@pytest.mark.parametrize(
    "damaged",
    [b"{not json", b'{"poll_s":"0.1","tick_s":0.1}', b'{"poll_s":[0.1,true],"tick_s":0.1}',
     b'{"poll_s":[NaN],"tick_s":0.1}', b'{"poll_s":[0.1]}', b'{"poll_s":[0.1],"tick_s":"x"}',
     b"[1, 2]"],
)  # fmt: skip
def test_a_damaged_timers_message_ends_them_with_a_warning(
    damaged: bytes, caplog: pytest.LogCaptureFixture
) -> None:
    with caplog.at_level(logging.WARNING):
        polls, ticks = recorded_timers(
            _messages(b'{"poll_s":[0.0],"tick_s":0.0}', damaged, b'{"poll_s":[9.0],"tick_s":9.0}')
        )
    assert polls == [0.0] and ticks == [0.0]  # (the grid from there)
    assert any("damaged /timers message at 1.000 s" in r.getMessage() for r in caplog.records)
