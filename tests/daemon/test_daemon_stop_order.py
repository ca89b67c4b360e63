"""On a stop (SIGTERM), the hand-back goes first, the scanners are closed after it.

A review finding: the scanner tasks closed their clients (stop streaming, retried, ~3 s an
attempt when the scanner does not answer) inside the task group's cancellation, before the
hand-back was even asked for, so a mute scanner held the vehicle in OFFBOARD with no setpoints
until the autopilot's offboard-loss failsafe took it. Flown with ``sim --fast`` (the real
Service, core, link and LMS2xx client on a simulated clock).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.daemon.sim_fast import FastControls, FastRun, fly_fast
from companion.recording import read_recording, topics
from sitl_mock.scenario import load_scenario

MAV_CMD_DO_SET_MODE = 176


def _stop_mid_takeover(path: Path, mute_scanner: bool) -> tuple[Any, float]:
    """Fly head-on and stop the daemon 0.1 s into its takeover; (outcome, stop time)."""
    state: dict[str, float] = {}

    def hook(c: FastControls) -> None:
        if "at" not in state and c.sim.vehicle.mode.name == "OFFBOARD":
            state["at"] = c.now_s + 0.1
        if "at" in state and "sent" not in state and c.now_s >= state["at"]:
            state["sent"] = c.now_s
            if mute_scanner:  # the scanner answers nothing any more (nor streams)
                for p in c.pipes.values():
                    p.silent = True
            c.stop_daemon("SIGTERM (test)")

    out = fly_fast(FastRun(load_scenario("head_on"), record_file=path, on_step=hook))
    assert "sent" in state, "the daemon never took over"
    return out, state["sent"]


@pytest.mark.parametrize("mute_scanner", [False, True], ids=["answering", "mute"])
def test_the_hand_back_does_not_wait_for_the_scanners(tmp_path: Path, mute_scanner: bool) -> None:
    path = tmp_path / "run.mcap"
    out, stop_s = _stop_mid_takeover(path, mute_scanner)
    assert out.daemon_exit == 0
    rec = read_recording(path)
    events = [e.json() for e in rec.topic(topics.EVENTS)]
    hand_back = [e["time_s"] - stop_s for e in events if e["kind"] == "hand_back"]
    assert len(hand_back) == 1 and 0.0 <= hand_back[0] < 0.05, hand_back
    assert sum(1 for e in events if e["kind"] == "stop") == 1  # shutdown ran once
    parser = mavlink.MAVLink(None)
    restores = []
    for m in rec.topic(topics.MAVLINK_TX):
        for msg in parser.parse_buffer(m.data) or []:
            if (
                msg.get_type() == "COMMAND_LONG"
                and msg.command == MAV_CMD_DO_SET_MODE
                and m.time_s >= stop_s
            ):
                restores.append((m.time_s - stop_s, msg.param2, msg.param3))
    # AUTO.MISSION (main mode 4, sub mode 4) asked for at once
    assert restores and restores[0][0] < 0.05 and restores[0][1:] == (4.0, 4.0), restores
    # back in the mission, and left there: a scan still buffered at the stop took over again
    # before the core ignored scans once shut down
    after = [name for t, name in out.mode_history if t >= stop_s]
    assert after == ["AUTO.MISSION"], out.mode_history
