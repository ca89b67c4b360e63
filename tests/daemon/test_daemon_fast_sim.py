"""The daemon against the simulator in one process on simulated time (sim --fast), and replay.

Each flight here runs the real Service (client, perception, solver, link, recorder) with its
edges swapped for in-memory pipes; a 14 s scenario takes about a second or two.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion.daemon.sim_fast import STOP_GRACE_S, FastControls, FastRun, fly_fast
from companion.daemon.sim_summary import SimOutcome
from companion.recording import read_recording, topics
from companion.recording.replay import Replayer, replay_file
from sitl_mock.scenario import load_scenario

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module")
def head_on(tmp_path_factory: pytest.TempPathFactory) -> tuple[SimOutcome, SimOutcome]:
    d = tmp_path_factory.mktemp("fast_head_on")
    protected = fly_fast(FastRun(load_scenario("head_on"), record_file=d / "on.mcap"))
    unprotected = fly_fast(
        FastRun(load_scenario("head_on"), protect=False, record_file=d / "off.mcap")
    )
    return protected, unprotected


def test_head_on_collides_without_and_not_with_protection(
    head_on: tuple[SimOutcome, SimOutcome],
) -> None:
    on, off = head_on
    assert off.collision and off.min_separation_m is not None and off.min_separation_m < 0
    assert off.activations == 0 and off.max_accel_m_s2 == 0.0
    assert not on.collision and on.min_separation_m is not None and on.min_separation_m > 0
    assert on.activations >= 1 and on.first_activation_s is not None
    assert on.first_activation_s < 5.89  # before the unprotected contact time
    assert on.last_activation_end_s is not None  # handed back after the danger
    assert on.mode_history[-1][1] == "AUTO.MISSION"
    assert 0 < on.max_accel_m_s2 <= 6.0 + 1e-6  # bounded by the vehicle's limit
    assert on.daemon_exit == 0 and off.daemon_exit == 0
    assert on.sim_s >= 14.0


def test_recording_holds_every_stream(head_on: tuple[SimOutcome, SimOutcome]) -> None:
    on, _ = head_on
    assert on.recording is not None
    rec = read_recording(on.recording)
    assert rec.complete
    have = rec.topics()
    for topic in (
        topics.scanner_rx("front"),
        topics.scanner_tx("front"),
        topics.MAVLINK_RX,
        topics.MAVLINK_TX,
        topics.DECISIONS,
        topics.EVENTS,
    ):
        assert topic in have, topic
    decisions = [m.json() for m in rec.topic(topics.DECISIONS)]
    assert len(decisions) == on.decisions > 300
    assert any(d["command"] == "accel" for d in decisions)
    kinds = [m.json()["kind"] for m in rec.topic(topics.EVENTS)]
    assert "takeover" in kinds and "hand_back" in kinds and "stop" in kinds
    assert "config" in rec.metadata["selfprotect"]
    # the first decision's time, on the scenario's clock (the fast daemon's is that clock)
    assert on.first_decision_s == decisions[0]["time_s"]
    assert on.first_activation_s is not None and 0 < on.first_decision_s < on.first_activation_s
    assert on.to_json()["first_decision_s"] == round(on.first_decision_s, 3)


def test_monitor_mode_never_commands(head_on: tuple[SimOutcome, SimOutcome]) -> None:
    _, off = head_on
    assert off.recording is not None
    rec = read_recording(off.recording)
    decisions = [m.json() for m in rec.topic(topics.DECISIONS)]
    assert any(d["threat"] for d in decisions)  # it saw the threat ...
    assert all(d["command"] == "none" for d in decisions)  # ... and never acted on it
    texts = [m.json()["text"] for m in rec.topic(topics.EVENTS) if m.json()["kind"] == "announce"]
    assert any("monitor: threat" in t for t in texts)


def test_replay_reproduces_the_recorded_decisions(head_on: tuple[SimOutcome, SimOutcome]) -> None:
    on, _ = head_on
    assert on.recording is not None
    result = replay_file(on.recording)
    assert len(result.recorded) == on.decisions
    assert result.mismatches == []
    assert result.reproduced
    assert sum(1 for d in result.decisions if d["threat"]) == on.threat_decisions


def test_replay_of_a_cut_recording_uses_the_whole_part(
    head_on: tuple[SimOutcome, SimOutcome], tmp_path: Path
) -> None:
    on, _ = head_on
    assert on.recording is not None
    data = Path(on.recording).read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    result = replay_file(cut)
    assert not result.complete_file
    assert 0 < len(result.recorded) < on.decisions
    assert result.mismatches == []


def _first_offboard(c: FastControls) -> bool:
    return c.sim.vehicle.mode.name in ("OFFBOARD", "GUIDED")


def test_silent_scanner_stops_commands_and_autopilot_failsafe_acts(tmp_path: Path) -> None:
    state: dict[str, float] = {}

    def hook(c: FastControls) -> None:
        if "silenced" not in state and _first_offboard(c):
            state["silenced"] = c.now_s + 0.2  # mid-avoidance
        if "silenced" in state and c.now_s >= state["silenced"] and "done" not in state:
            state["done"] = c.now_s
            c.silence_scanner()

    out = fly_fast(FastRun(load_scenario("head_on"), record_file=tmp_path / "r.mcap", on_step=hook))
    t_silent = state["done"]
    rec = read_recording(tmp_path / "r.mcap")
    # no protection command after the scanner fell silent, beyond one command hold (0.1 s)
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    parser = mavlink.MAVLink(None)
    late = []
    for m in rec.topic(topics.MAVLINK_TX):
        for msg in parser.parse_buffer(m.data) or []:
            if msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and m.time_s > t_silent + 0.12:
                late.append(math.hypot(msg.afx, msg.afy, msg.afz))
    assert late == [] or max(late) == 0.0
    events = [m.json() for m in rec.topic(topics.EVENTS)]
    assert any(e["kind"] == "health" and "stale scans front" in e["text"] for e in events)
    # the autopilot's own failsafe took the vehicle (PX4: COM_OF_LOSS_T, then its action)
    modes_after = [m for t, m in out.mode_history if t > t_silent]
    assert modes_after and modes_after[0] not in ("OFFBOARD", "AUTO.MISSION")
    assert any(e["kind"] == "failsafe" for e in out.truth["events"])
    # and the daemon did not switch modes on data it could not trust
    assert not any(e["kind"] == "hand_back" and e["time_s"] > t_silent for e in events)


def test_pilot_mode_change_ends_the_takeover(tmp_path: Path) -> None:
    state: dict[str, float] = {}

    def hook(c: FastControls) -> None:
        if "pilot" not in state and _first_offboard(c):
            state["pilot"] = c.now_s
            c.sim.vehicle.set_mode("POSCTL")  # the pilot takes the sticks

    out = fly_fast(FastRun(load_scenario("head_on"), record_file=tmp_path / "p.mcap", on_step=hook))
    assert "pilot" in state
    after = [(t, m) for t, m in out.mode_history if t >= state["pilot"]]
    assert after[0][1] == "POSCTL"
    # the pilot's mode stands: the service neither switched back nor took over again
    assert all(m == "POSCTL" for _, m in after)
    assert out.truth["final_mode"] == "POSCTL"


def test_stop_mid_avoidance_hands_back_and_exits_0(tmp_path: Path) -> None:
    state: dict[str, float] = {}

    def hook(c: FastControls) -> None:
        if "stop" not in state and _first_offboard(c):
            state["stop"] = c.now_s + 0.1
        if "stop" in state and c.now_s >= state["stop"] and "sent" not in state:
            state["sent"] = c.now_s
            c.stop_daemon("SIGTERM (test)")

    out = fly_fast(FastRun(load_scenario("head_on"), record_file=tmp_path / "s.mcap", on_step=hook))
    assert out.daemon_exit == 0
    after = [m for t, m in out.mode_history if t >= state["sent"]]
    assert after and after[-1] == "AUTO.MISSION"  # handed back to the mission
    rec = read_recording(tmp_path / "s.mcap")
    assert rec.complete  # closed properly: a full, indexed MCAP
    events = [m.json() for m in rec.topic(topics.EVENTS)]
    assert any(e["kind"] == "hand_back" and e["text"] == "service stopping" for e in events)


def test_ardupilot_personality_avoids_too() -> None:
    out = fly_fast(FastRun(load_scenario("head_on_ardupilot")))
    assert not out.collision
    assert any(m == "GUIDED" for _, m in out.mode_history)
    assert out.mode_history[-1][1] == "AUTO"


def test_replay_processes_a_scan_the_live_pipeline_failed_on(
    tmp_path: Path, fails_once: Any, fly_with_solver_fault: Any
) -> None:
    path = tmp_path / "err.mcap"
    out = fly_with_solver_fault(path, 6.0)
    rec = read_recording(path)
    errors = [m.json() for m in rec.topic(topics.EVENTS) if m.json()["kind"] == "pipeline_error"]
    assert len(errors) == 1 and errors[0]["scan_s"] is not None
    # the same build with the same fault: that scan fails again, everything else matches
    replayer = Replayer(path)
    replayer.core.pipeline.solve = fails_once(replayer.core.pipeline.solve, nth=40)
    result = replayer.run()
    assert result.pipeline_errors == 1 and result.errors_reproduced == 1
    assert result.mismatches == [], result.mismatches[:2]
    assert result.reproduced and len(result.decisions) == out.decisions
    # without the fault, replay decides where the live run failed: reported, not hidden
    clean = replay_file(path)
    assert clean.errors_reproduced == 0
    assert [seq for seq, _, _ in clean.mismatches][:1] == [errors[0]["seq"]]
    assert not clean.reproduced


def _with_poses(src: Path, dst: Path, shift_north_m_s: float = 0.0) -> int:
    """A copy of a recording with a /poses topic: the pose samples its link derived from the
    recorded MAVLink, at their arrival (as a live daemon records them), optionally changed."""
    import dataclasses

    from companion.autopilot.mavlink_link import PymavlinkLink
    from companion.autopilot.settings import LinkSettings
    from companion.recording import Recorder
    from companion.recording.replay import _NullTransport, config_from_recording

    rec = read_recording(src)
    cfg = config_from_recording(rec.metadata)
    now = [0.0]
    settings = LinkSettings.from_config(cfg.autopilot, cfg.health)
    link = PymavlinkLink(
        settings, transport=_NullTransport(), clock=lambda: now[0], run_timer=False
    )
    n = 0
    newest_s = -math.inf
    north = np.array([shift_north_m_s, 0.0, 0.0])
    with Recorder(dst, clock=lambda: now[0], metadata=rec.metadata["selfprotect"]) as out:
        for m in rec.messages:
            now[0] = m.time_s
            if m.topic == topics.POSES:
                continue  # the live run's own poses: replaced by the ones derived below
            if m.topic in (topics.DECISIONS, topics.EVENTS):
                out.json(m.topic, m.json(), m.time_s)
            elif m.topic == topics.ENCODER_FRAMES:
                from companion.recording.recorder import decode_can_frame

                arb, ext, data = decode_can_frame(m.data)
                out.can_frame(arb, data, m.time_s, is_extended_id=ext)
            else:
                out.raw(m.topic, m.data, m.time_s)
            if m.topic == topics.MAVLINK_RX:
                link.session.receive_data(m.data, m.time_s)
                # only the history's tail back to a sample a second older than the newest one
                # recorded: Recorder.poses records what follows, from the end, the last one it
                # recorded or an older one, so the tail gives what the whole history gives
                # (the same file, byte for byte) without changing thousands of samples a
                # message (14 s of the test)
                samples = link.poses.samples()
                start = len(samples)
                while start > 0 and samples[start - 1].time_s >= newest_s - 1.0:
                    start -= 1
                shifted = [
                    dataclasses.replace(p, velocity_ned_m_s=p.velocity_ned_m_s + north)
                    for p in samples[start:]
                ]
                made = out.poses(shifted, m.time_s)
                if made:
                    newest_s = shifted[-1].time_s
                n += made
    return n


def test_replay_uses_the_recorded_poses(
    head_on: tuple[SimOutcome, SimOutcome], tmp_path: Path
) -> None:
    on, _ = head_on
    assert on.recording is not None
    same = tmp_path / "poses.mcap"
    assert _with_poses(Path(on.recording), same) > 500
    result = replay_file(same)
    assert result.poses_recorded
    assert result.mismatches == [] and result.reproduced
    # poses that differ from what the MAVLink says: replay follows the poses (so a MAVSDK run,
    # whose poses come from MAVSDK's telemetry, replays as it flew)
    moved = tmp_path / "moved.mcap"
    _with_poses(Path(on.recording), moved, shift_north_m_s=1.0)
    shifted = replay_file(moved)
    assert shifted.poses_recorded and shifted.mismatches
    assert shifted.decisions[0]["vehicle_v_ned_m_s"][0] == pytest.approx(
        result.decisions[0]["vehicle_v_ned_m_s"][0] + 1.0, abs=1e-3
    )


def test_the_simulator_steps_every_10_ms_on_the_loops_clock() -> None:
    """The driver's timer callbacks step the world at k * 10 ms and keep the clock on it."""
    seen: list[tuple[float, float]] = []

    def hook(c: FastControls) -> None:
        import asyncio

        seen.append((c.now_s, asyncio.get_running_loop().time()))

    scenario = load_scenario("head_on")
    fly_fast(FastRun(scenario, duration_s=1.0, on_step=hook))
    times = [t for t, _ in seen]
    assert times[0] == pytest.approx(0.01, abs=1e-12)
    assert all(abs(loop_t - t) < 1e-12 for t, loop_t in seen)  # loop time = simulated time
    assert np.allclose(np.diff(times), 0.01, atol=1e-9)
    # after the 1 s flight the world runs on while the daemon stops (at most STOP_GRACE_S)
    assert 1.0 < times[-1] <= 3.0 + 1e-9


def test_a_simulator_error_ends_the_run_and_is_raised() -> None:
    class BoomError(RuntimeError):
        pass

    def hook(c: FastControls) -> None:
        if c.now_s >= 0.5:
            raise BoomError("hook failed")

    with pytest.raises(BoomError, match="hook failed"):
        fly_fast(FastRun(load_scenario("head_on"), duration_s=2.0, on_step=hook))


def test_with_and_without_protection_are_judged_over_the_same_span(tmp_path: Path) -> None:
    """Stopped mid-avoidance at the scenario's end (5 s here), the protecting daemon hands back
    and takes longer to stop than a monitoring one; the world ran until each daemon was done, so
    the protected flight's truth covered a second more and its hand-back collision (5.92 s)
    counted against it while the unprotected one (contact at 5.89 s) was cut off before it. Now
    both fly the same grace (STOP_GRACE_S) and are judged up to the scenario's end alike."""
    on_truth, off_truth = tmp_path / "on.json", tmp_path / "off.json"
    on = fly_fast(FastRun(load_scenario("head_on"), duration_s=5.0, truth_file=on_truth))
    off = fly_fast(
        FastRun(load_scenario("head_on"), duration_s=5.0, protect=False, truth_file=off_truth)
    )
    assert on.sim_s == pytest.approx(5.0, abs=0.02)
    assert off.sim_s == pytest.approx(on.sim_s, abs=1e-9)
    assert not off.collision and not on.collision  # contact at 5.89 s: after the end
    # the grace is flown by both (and sampled: the paths go on past the end), not judged
    for path in (on_truth, off_truth):
        truth = json.loads(path.read_text(encoding="utf-8"))
        assert truth["end_time_s"] == pytest.approx(5.0 + STOP_GRACE_S, abs=0.02)
        assert truth["judged_end_time_s"] == pytest.approx(5.0, abs=0.02)
        assert truth["vehicle_path"][-1]["t"] > 5.0 + STOP_GRACE_S - 0.1
    full = fly_fast(FastRun(load_scenario("head_on"), duration_s=6.0, protect=False))
    assert full.collision and full.first_collision_s == pytest.approx(5.89, abs=0.02)


def test_the_truth_file_and_the_path_deviation_from_the_cruise_line(tmp_path: Path) -> None:
    """--fast writes the truth as real time does; the path deviation is the distance from the
    cruise line (north through the start here), not from the scheduled point: the keep-speed
    turn's along-track lag made it 8.06 m on head_on where the vehicle left the line by ~3 m."""
    truth_file = tmp_path / "truth.json"
    out = fly_fast(FastRun(load_scenario("head_on"), truth_file=truth_file))
    truth = json.loads(truth_file.read_text(encoding="utf-8"))
    assert truth["format"] == "selfprotect-truth/1" and truth["collision"] is out.collision
    assert truth["max_deviation_from_cruise_m"] == out.path_deviation_m
    # start (0, 0, -10), cruise north: the cross-track offset is (east, down + 10)
    cross = max(math.hypot(s["position_ned_m"][1], s["position_ned_m"][2] + 10.0)
                for s in truth["vehicle_path"])  # fmt: skip
    assert out.path_deviation_m is not None and cross > 1.0
    assert cross - 1e-3 <= out.path_deviation_m <= cross + 0.05  # sampled every 0.05 s
