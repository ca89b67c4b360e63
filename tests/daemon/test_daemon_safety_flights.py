"""Safety faults injected into whole flights (sim --fast: one process, simulated clock).

The solver failing while in control (finding 2), SP_ENABLE = 0 mid-avoidance (3), the recording
failing at start, mid-flight and at close (4, 14), the PX4 keep-alive in monitor mode and after a
health loss (7) and a pilot's mode change (9), a scanner flagging every scan by its status byte
(the mock LMS291's ``status_after`` fault), each checked on what went out on the wire.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.daemon.core import PROCESSING_ERROR, RECORDING_STOPPED_TEXT
from companion.daemon.sim_fast import FastControls, FastRun, fly_fast
from companion.errors import RecordingError
from companion.recording import read_recording, topics
from sitl_mock.lms291.faults import FaultConfig
from sitl_mock.scenario import load_scenario


def _in_control(c: FastControls) -> bool:
    return c.sim.vehicle.mode.name in ("OFFBOARD", "GUIDED")


def _sent(path: Path) -> list[tuple[float, Any]]:
    """(time, message) of every MAVLink message the daemon sent."""
    parser = mavlink.MAVLink(None)
    out = []
    for m in read_recording(path).topic(topics.MAVLINK_TX):
        for msg in parser.parse_buffer(m.data) or []:
            out.append((m.time_s, msg))
    return out


def _setpoints(path: Path) -> list[tuple[float, float]]:
    return [
        (t, math.hypot(x.afx, x.afy, x.afz))
        for t, x in _sent(path)
        if x.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    ]


def _texts(path: Path) -> list[tuple[float, str]]:
    return [(t, x.text) for t, x in _sent(path) if x.get_type() == "STATUSTEXT"]


def _events(path: Path) -> list[dict[str, Any]]:
    return [m.json() for m in read_recording(path).topic(topics.EVENTS)]


def _boom(*_a: object, **_k: object) -> Any:
    raise FloatingPointError("odd data")


def test_solver_raising_in_control_cancels_at_once_and_says_so(tmp_path: Path) -> None:
    state: dict[str, float] = {}

    def hook(c: FastControls) -> None:
        core = c.service.core
        if core is None or "done" in state:
            return
        if "t" not in state and _in_control(c):
            state["t"] = c.now_s + 0.2
        if "t" in state and c.now_s >= state["t"]:
            state["done"] = c.now_s
            core.pipeline.solve = _boom

    path = tmp_path / "raise.mcap"
    out = fly_fast(FastRun(load_scenario("head_on"), record_file=path, on_step=hook))
    assert "done" in state and out.daemon_exit == 0  # the service kept running
    errors = [e for e in _events(path) if e["kind"] == "pipeline_error"]
    assert errors and all(e.get("scan_s") is not None and "seq" in e for e in errors)
    t_fail = errors[0]["time_s"]
    # not one non-zero setpoint after the first failed scan (before: 0.28 s more of them)
    late = [a for t, a in _setpoints(path) if t > t_fail + 1e-9]
    assert late == [] or max(late) == 0.0
    texts = [x for t, x in _texts(path) if t >= t_fail]
    assert texts.count(f"SP: {PROCESSING_ERROR}") == 1
    health = [e for e in _events(path) if e["kind"] == "health" and e["time_s"] >= t_fail]
    assert health and health[0]["text"] == f"SP: {PROCESSING_ERROR}" and health[0]["lost"]


def test_sp_enable_0_mid_avoidance_hands_back(tmp_path: Path) -> None:
    state: dict[str, float] = {}

    def hook(c: FastControls) -> None:
        core = c.service.core
        if core is None or "done" in state:
            return
        if "t" not in state and _in_control(c):
            state["t"] = c.now_s + 0.2
        if "t" in state and c.now_s >= state["t"] and _in_control(c):
            state["done"] = c.now_s
            assert core.link.parameters.set("SP_ENABLE", 0.0) is None  # as a GCS would

    path = tmp_path / "disable.mcap"
    out = fly_fast(FastRun(load_scenario("head_on"), record_file=path, on_step=hook))
    assert "done" in state
    events = [e for e in _events(path) if e["time_s"] >= state["done"]]
    assert any(e["kind"] == "hand_back" and e["text"] == "SP disabled" for e in events)
    after = [m for t, m in out.mode_history if t >= state["done"]]
    assert after and after[-1] == "AUTO.MISSION"  # handed back to the mission, not left hovering
    # monitor from then on: no setpoint at all (no command, no keep-alive) once handed back
    handed = min(e["time_s"] for e in events if e["kind"] == "hand_back")
    assert [t for t, _ in _setpoints(path) if t > handed + 0.1] == []


def test_monitor_flight_sends_no_setpoints(tmp_path: Path) -> None:
    path = tmp_path / "monitor.mcap"
    out = fly_fast(FastRun(load_scenario("head_on"), protect=False, record_file=path))
    assert out.daemon_exit == 0
    assert _setpoints(path) == []  # no keep-alive either (before: 147 zero setpoints)


def test_silent_scanner_stops_every_setpoint_at_detection(tmp_path: Path) -> None:
    state: dict[str, float] = {}

    def hook(c: FastControls) -> None:
        if "t" not in state and _in_control(c):
            state["t"] = c.now_s + 0.2
        if "t" in state and c.now_s >= state["t"] and "done" not in state:
            state["done"] = c.now_s
            c.silence_scanner()

    path = tmp_path / "silent.mcap"
    fly_fast(FastRun(load_scenario("head_on"), record_file=path, on_step=hook))
    stale = [
        e["time_s"]
        for e in _events(path)
        if e["kind"] == "health" and e["lost"] and e["time_s"] >= state["done"]
    ]
    assert stale
    # from the moment the daemon saw the data go stale, not one setpoint (command or keep-alive)
    assert [t for t, _ in _setpoints(path) if t > stale[0] + 1e-9] == []


def test_pilot_mode_change_records_no_command(tmp_path: Path) -> None:
    state: dict[str, float] = {}

    def hook(c: FastControls) -> None:
        link = c.service.link
        if "pilot" not in state and _in_control(c):
            state["pilot"] = c.now_s
            c.sim.vehicle.set_mode("POSCTL")
        elif (
            "pilot" in state
            and "seen" not in state
            and link is not None
            and link.takeover_phase.value not in ("entering", "active")
        ):
            state["seen"] = c.now_s  # the daemon's link has seen the pilot's mode

    path = tmp_path / "pilot.mcap"
    out = fly_fast(FastRun(load_scenario("head_on"), record_file=path, on_step=hook))
    assert out.truth["final_mode"] == "POSCTL"
    assert "seen" in state
    decisions = [
        m.json()
        for m in read_recording(path).topic(topics.DECISIONS)
        if m.json()["time_s"] >= state["seen"]
    ]
    assert any(d["threat"] for d in decisions)  # the threat went on after the pilot's change
    # nothing was sent from then on, and the record says so
    assert all(d["command"] == "none" and not d["engaged"] for d in decisions)


def test_a_recording_that_cannot_start_never_stops_protection(tmp_path: Path) -> None:
    (tmp_path / "not-a-dir").write_text("")
    state: dict[str, Any] = {}

    def hook(c: FastControls) -> None:
        state["service"] = c.service

    bad = tmp_path / "not-a-dir" / "run.mcap"  # its folder cannot be created
    out = fly_fast(FastRun(load_scenario("head_on"), record_file=bad, on_step=hook))
    assert out.daemon_exit == 0
    assert not out.collision and out.activations >= 1  # protected all the same
    service = state["service"]
    assert service.recorder is None and service.recording_error is not None
    assert any(RECORDING_STOPPED_TEXT in e for e in service.core.stats.health_events)


def test_recording_failing_mid_flight_and_at_close_never_stops_protection(
    tmp_path: Path,
) -> None:
    state: dict[str, Any] = {}

    def fail(*_a: object, **_k: object) -> None:
        raise RecordingError("writing the recording failed: [Errno 28] No space left on device")

    def hook(c: FastControls) -> None:
        rec = c.service.recorder
        if rec is None or "done" in state or not _in_control(c):
            return
        state["done"] = c.now_s
        state["guard"] = rec
        rec.recorder._add = fail  # type: ignore[method-assign]
        rec.recorder.close = fail  # type: ignore[method-assign]

    texts: list[str] = []

    def spy(c: FastControls) -> None:
        hook(c)
        core = c.service.core
        if core is not None and "spied" not in state:
            state["spied"] = True
            original = core.link.status_text

            def status_text(text: str, *a: Any, **k: Any) -> None:
                texts.append(text)
                original(text, *a, **k)

            core.link.status_text = status_text  # type: ignore[method-assign]

    out = fly_fast(
        FastRun(load_scenario("head_on"), record_file=tmp_path / "mid.mcap", on_step=spy)
    )
    assert "done" in state
    assert out.daemon_exit == 0  # SIGTERM at the end: exit 0 though close() raised
    assert not out.collision
    assert not state["guard"].active
    assert texts.count(RECORDING_STOPPED_TEXT) == 1


# A scanner that flags every scan (its status byte: error) mid-avoidance: the scans are withheld,
# commanding stops, and the pilot's STATUSTEXT says why, not only that scans are stale.
def test_a_scanner_flagging_its_scans_stops_commands_and_says_why(tmp_path: Path) -> None:
    state: dict[str, float] = {}

    def hook(c: FastControls) -> None:
        if "flag_s" not in state and _in_control(c):
            state["flag_s"] = c.now_s + 0.3  # mid-avoidance
            c.sim.emulators["front"].faults.config = FaultConfig(status_after_s=state["flag_s"])

    path = tmp_path / "flagged.mcap"
    out = fly_fast(FastRun(load_scenario("head_on"), record_file=path, on_step=hook))
    assert "flag_s" in state and out.daemon_exit == 0
    flag_s = state["flag_s"]
    lost = [(t, text) for t, text in _texts(path) if "stale scans front" in text]
    assert lost, _texts(path)
    t_lost, text = lost[0]
    assert text.endswith(": LMS error 0x13") and len(text) <= 50, text
    assert flag_s < t_lost < flag_s + 0.5
    # the same words in the recorded health event
    health = [e for e in _events(path) if e["kind"] == "health" and e.get("lost")]
    assert [e["text"] for e in health][:1] == [text]
    # no setpoint computed after the last good scan: the only ones after it are zero (the
    # stop's) or none
    assert all(a == 0.0 for t, a in _setpoints(path) if t > t_lost)
    # no decision made on a flagged scan
    scans_s = [m.json()["scan_s"] for m in read_recording(path).topic(topics.DECISIONS)]
    assert not [s for s in scans_s if s > flag_s + 0.02]


def test_the_cause_is_left_out_when_the_scanner_is_only_silent(tmp_path: Path) -> None:
    state: dict[str, float] = {}

    def hook(c: FastControls) -> None:
        if "quiet_s" not in state and _in_control(c):
            state["quiet_s"] = c.now_s
            c.silence_scanner()

    path = tmp_path / "silent.mcap"
    fly_fast(FastRun(load_scenario("head_on"), record_file=path, on_step=hook))
    lost = [text for _, text in _texts(path) if "stale scans front" in text]
    assert lost and "LMS" not in lost[0], lost
