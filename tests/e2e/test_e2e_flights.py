"""End to end: the simulator and the daemon as separate processes over UDP, TCP, a pty and CAN.

One batch of real-time flights (one per core at a time, every port picked free) is flown once per
session; the tests below each look at one of them. Scenarios are cut to 9 s: every contact in the
shipped head-on and crossing scenarios happens before 6 s.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.config import HealthConfig
from companion.daemon.sdnotify import NotifyListener
from companion.daemon.sim_fast import FastRun, fly_fast
from companion.daemon.sim_realtime import RealtimeRun, RunningFlight, fly_realtime
from companion.daemon.sim_summary import SimOutcome
from companion.recording import read_recording, topics
from companion.recording.replay import replay_file
from sitl_mock.scenario import load_scenario

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(300)]

ROOT = Path(__file__).resolve().parents[2]
DURATION_S = 9.0
# static_box is left out: a 2D scanner sees the box's centre at the scan plane's height, so a
# vertical escape makes the box seem to move with the vehicle and the outcome hinges on noise
# (it differs between runs of the same mode, not only between fast and real time).
OUTCOME_SCENARIOS = (
    "head_on", "crossing", "head_on_ardupilot", "crossing_ardupilot", "two_crossing",
)  # fmt: skip
MAV_CMD_DO_SET_MODE = 176
# Each flight is two processes (simulator, daemon) on real-time staleness limits of 0.25 s. The
# daemon's start (a second of CPU, loading kernels) no longer eats into its own encounter (the
# world waits for its READY); in flight the pair needs under half a core, so one flight per core
# leaves room. SELFPROTECT_E2E_FLIGHTS overrides it.
PARALLEL_FLIGHTS = int(os.environ.get("SELFPROTECT_E2E_FLIGHTS") or max(1, os.cpu_count() or 1))
COMMAND_HOLD_S = HealthConfig().command_hold_s  # the sim config's: the default


# -- test-side tools -----------------------------------------------------------------------------
class TcpCable:
    """A TCP forwarder between the daemon and the mock scanner; :meth:`cut` pulls the cable."""

    def __init__(self, upstream: str) -> None:
        host, _, port = upstream.rpartition(":")
        self.upstream = (host, int(port))
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.address = f"127.0.0.1:{self.listener.getsockname()[1]}"
        self._socks: list[socket.socket] = []
        self._cut = threading.Event()
        self.cut_at: float | None = None
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while not self._cut.is_set():
            try:
                client, _ = self.listener.accept()
            except OSError:
                return
            up = socket.create_connection(self.upstream, timeout=5)
            self._socks += [client, up]
            for a, b in ((client, up), (up, client)):
                threading.Thread(target=self._pump, args=(a, b), daemon=True).start()

    def _pump(self, a: socket.socket, b: socket.socket) -> None:
        with contextlib.suppress(OSError):
            while not self._cut.is_set():
                data = a.recv(65536)
                if not data:
                    break
                b.sendall(data)

    def cut(self) -> None:
        self.cut_at = time.monotonic()
        self._cut.set()
        with contextlib.suppress(OSError):
            self.listener.close()
        for s in self._socks:
            with contextlib.suppress(OSError):
                s.shutdown(socket.SHUT_RDWR)
            with contextlib.suppress(OSError):
                s.close()


class GroundStation:
    """A plain pymavlink parser on the simulator's ground-station link. The first time the
    vehicle shows OFFBOARD/GUIDED (self-protection in control) it calls ``on_takeover``.

    A command is resent until its COMMAND_ACK arrives (every 0.25 s, 5 tries), as QGroundControl
    and MAVSDK do: one UDP datagram dropped on a loaded machine must not turn a pilot's mode
    change into no mode change."""

    RETRY_S = 0.25
    TRIES = 5

    def __init__(self, on_takeover: Callable[[GroundStation], None] | None = None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port: int = self.sock.getsockname()[1]
        self.sock.settimeout(0.2)
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.mav.robust_parsing = True
        self.on_takeover = on_takeover
        self.vehicle_addr: tuple[str, int] | None = None
        self.autopilot: int | None = None
        self.takeover_at: float | None = None
        self.sent_at: list[float] = []  # every send of the pending command
        self.acked: tuple[int, int] | None = None  # (command, result) of its ACK
        self._pending: bytes | None = None
        self._pending_command = 0
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _in_control(self, custom_mode: int) -> bool:
        if self.autopilot == 12:  # PX4: main mode 6 = OFFBOARD
            return bool((custom_mode >> 16) & 0xFF == 6)
        return custom_mode == 4  # ArduCopter GUIDED

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65536)
            except TimeoutError:
                self._resend()
                continue
            except OSError:
                return
            self._resend()
            for msg in self.mav.parse_buffer(data) or []:
                if msg.get_type() == "COMMAND_ACK" and msg.command == self._pending_command:
                    self.acked, self._pending = (msg.command, msg.result), None
                if msg.get_type() != "HEARTBEAT" or msg.get_srcComponent() != 1:
                    continue
                self.vehicle_addr, self.autopilot = addr, msg.autopilot
                if self.takeover_at is None and self._in_control(msg.custom_mode):
                    self.takeover_at = time.monotonic()
                    if self.on_takeover is not None:
                        self.on_takeover(self)

    def set_mode(self, main_or_number: float, sub: float = 0.0) -> None:
        """DO_SET_MODE as a pilot's ground station sends it (param1 = 1: custom mode)."""
        assert self.vehicle_addr is not None
        msg = mavlink.MAVLink_command_long_message(
            1, 1, MAV_CMD_DO_SET_MODE, 0, 1.0, main_or_number, sub, 0, 0, 0, 0
        )
        self._pending, self._pending_command = msg.pack(self.mav), MAV_CMD_DO_SET_MODE
        self._send_pending()

    def _send_pending(self) -> None:
        assert self._pending is not None and self.vehicle_addr is not None
        self.sent_at.append(time.monotonic())
        self.sock.sendto(self._pending, self.vehicle_addr)

    def _resend(self) -> None:
        if self._pending is None or not self.sent_at:
            return
        if len(self.sent_at) >= self.TRIES:
            self._pending = None  # given up, as a GCS does: the test reports sent_at
        elif time.monotonic() - self.sent_at[-1] >= self.RETRY_S:
            self._send_pending()

    def close(self) -> None:
        self._stop.set()
        self.thread.join(2)
        self.sock.close()


class NotifyLog:
    """Stands in for systemd: collects sd_notify datagrams on a unix socket at ``path``."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.messages: list[tuple[float, str]] = []
        self._listener = NotifyListener(
            str(path), lambda t, data: self.messages.append((t, data.decode()))
        )

    def close(self) -> None:
        self._listener.close()


# -- the batch -----------------------------------------------------------------------------------
@dataclass
class Flight:
    name: str
    run: RealtimeRun
    outcome: SimOutcome | None = None
    error: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)
    on_start: Callable[[RunningFlight], None] | None = None


def _outcome_flight(base: Path, scenario: str, protect: bool, **kw: Any) -> Flight:
    name = f"{scenario}-{'on' if protect else 'off'}"
    return Flight(name, RealtimeRun(load_scenario(scenario), base / name, protect=protect,
                                    duration_s=DURATION_S, **kw))  # fmt: skip


def _fly(f: Flight) -> Flight:
    try:
        f.outcome = fly_realtime(f.run, on_start=f.on_start)
    except Exception as exc:  # reported by the test that looks at this flight
        f.error = f"{type(exc).__name__}: {exc}"
    return f


@pytest.fixture(scope="session")
def flights(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Flight]:
    base = tmp_path_factory.mktemp("e2e")
    batch: list[Flight] = []
    for sc in OUTCOME_SCENARIOS:
        for protect in (True, False):
            # the ArduPilot head-on flight reads its scanner over a pty instead of TCP
            batch.append(_outcome_flight(base, sc, protect, use_pty=(sc == "head_on_ardupilot")))
    # systemd: the protected head-on flight runs under a fake $NOTIFY_SOCKET with a watchdog
    notify = NotifyLog(base / "notify.sock")
    batch[0].run.daemon_env = {"NOTIFY_SOCKET": str(notify.path), "WATCHDOG_USEC": "1000000"}
    batch[0].extra["notify"] = notify

    # a pilot takes over (POSCTL) the moment self-protection is in control
    pilot = Flight("pilot", RealtimeRun(load_scenario("head_on"), base / "pilot",
                                        duration_s=DURATION_S))  # fmt: skip
    pilot.extra["gcs"] = GroundStation(lambda g: g.set_mode(3))
    pilot.run.gcs_port = pilot.extra["gcs"].port

    # the scanner's cable is pulled 0.2 s into the avoidance
    cable_f = Flight("cable", RealtimeRun(load_scenario("head_on"), base / "cable",
                                          duration_s=DURATION_S))  # fmt: skip
    cables: list[TcpCable] = []

    def via(where: dict[str, str]) -> dict[str, str]:
        cable = TcpCable(where["tcp"])
        cables.append(cable)
        return {"tcp": cable.address}

    cable_f.run.scanner_via = via
    cable_f.extra["cables"] = cables
    cable_f.extra["gcs"] = GroundStation(
        lambda g: threading.Timer(0.2, lambda: [c.cut() for c in cables]).start()
    )
    cable_f.run.gcs_port = cable_f.extra["gcs"].port

    # SIGTERM 0.2 s into the avoidance (ArduPilot this time)
    term = Flight("sigterm", RealtimeRun(load_scenario("head_on_ardupilot"), base / "sigterm",
                                         duration_s=DURATION_S, daemon_may_exit=True))  # fmt: skip
    handles: list[RunningFlight] = []
    term.on_start = handles.append
    term.extra["sent"] = []

    def stop_daemon() -> None:
        term.extra["sent"].append(time.monotonic())
        handles[0].daemon.send_signal(signal.SIGTERM)  # type: ignore[union-attr]

    term.extra["gcs"] = GroundStation(lambda g: threading.Timer(0.2, stop_daemon).start())
    term.run.gcs_port = term.extra["gcs"].port

    # the MAVSDK backend, as an unmodified MAVSDK client, flies the same head-on encounter
    msdk = Flight("mavsdk", RealtimeRun(load_scenario("head_on"), base / "mavsdk",
                                        duration_s=DURATION_S, backend="mavsdk"))  # fmt: skip

    # MAVLink over TCP (the vehicle a server, as ArduPilot SITL's tcp:5760): a byte stream, as
    # a serial telemetry port is
    tcp = Flight("tcp-link", RealtimeRun(load_scenario("head_on_ardupilot"), base / "tcp-link",
                                         duration_s=DURATION_S, mavlink_tcp=True))  # fmt: skip

    batch += [pilot, cable_f, term, msdk, tcp]
    with concurrent.futures.ThreadPoolExecutor(PARALLEL_FLIGHTS) as pool:
        done = list(pool.map(_fly, batch))
    for f in done:
        gcs = f.extra.get("gcs")
        if gcs is not None:
            gcs.close()
    notify.close()
    return {f.name: f for f in done}


def _get(flights: dict[str, Flight], name: str) -> SimOutcome:
    f = flights[name]
    assert f.error is None, f"{name}: {f.error}"
    assert f.outcome is not None
    # a daemon that never got going (a stalled start) says nothing about protection: say so
    assert f.outcome.decisions > 0, (
        f"{name}: the daemon processed no scan; see {f.run.workdir / 'daemon.log'}"
    )
    return f.outcome


# -- outcomes ------------------------------------------------------------------------------------
@pytest.mark.parametrize("scenario", ["head_on", "crossing", "head_on_ardupilot",
                                      "crossing_ardupilot"])  # fmt: skip
def test_collides_without_protection_and_not_with_it(
    flights: dict[str, Flight], scenario: str
) -> None:
    on, off = _get(flights, f"{scenario}-on"), _get(flights, f"{scenario}-off")
    assert off.collision, f"{scenario} without protection should collide"
    assert off.activations == 0 and off.max_accel_m_s2 == 0.0
    assert not on.collision, (
        f"{scenario}: min separation {on.min_separation_m} m, the daemon's first decision at "
        f"{on.first_decision_s} s, protection from {on.first_activation_s} s"
    )
    assert on.min_separation_m is not None and on.min_separation_m > 0
    assert on.activations >= 1
    assert on.first_activation_s is not None and off.first_collision_s is not None
    assert on.first_activation_s < off.first_collision_s
    assert 0 < on.max_accel_m_s2 <= 6.0 + 1e-6
    mission = "AUTO" if "ardupilot" in scenario else "AUTO.MISSION"
    assert on.mode_history[-1][1] == mission  # handed back when clear
    assert on.daemon_exit == 0 and off.daemon_exit == 0


def test_fast_and_real_time_agree_on_the_shipped_scenarios(flights: dict[str, Flight]) -> None:
    disagreements = []
    for sc in OUTCOME_SCENARIOS:
        for protect in (True, False):
            rt = _get(flights, f"{sc}-{'on' if protect else 'off'}")
            fast = fly_fast(FastRun(load_scenario(sc), protect=protect, duration_s=DURATION_S))
            if (rt.collision, rt.activations > 0) != (fast.collision, fast.activations > 0):
                disagreements.append((sc, protect, rt.to_json(), fast.to_json()))
            assert fast.fast and fast.sim_s >= DURATION_S - 0.1  # flew it all, simulated
    assert disagreements == []


# -- failure handling ----------------------------------------------------------------------------
def test_pilot_mode_change_mid_avoidance_hands_control_back(flights: dict[str, Flight]) -> None:
    out = _get(flights, "pilot")
    gcs = flights["pilot"].extra["gcs"]
    modes = [m for _, m in out.mode_history]
    assert "OFFBOARD" in modes
    after = modes[modes.index("OFFBOARD") + 1 :]
    said = (
        f"modes {out.mode_history}; the GCS saw OFFBOARD at {gcs.takeover_at}, sent the "
        f"change at {gcs.sent_at}, ACK {gcs.acked}; protection {out.first_activation_s}-"
        f"{out.last_activation_end_s} s"
    )
    assert after and all(m == "POSCTL" for m in after), said  # the pilot's choice stands
    assert out.truth["final_mode"] == "POSCTL"
    log = (flights["pilot"].run.workdir / "daemon.log").read_text()
    assert "yielded" in log
    assert out.recording is not None
    events = [m.json() for m in read_recording(out.recording).topic(topics.EVENTS)]
    assert [e["kind"] for e in events].count("takeover") == 1  # no fight for control


def test_killed_scanner_stops_commands_and_leaves_the_autopilot_failsafe(
    flights: dict[str, Flight],
) -> None:
    out = _get(flights, "cable")
    cables = flights["cable"].extra["cables"]
    assert cables and cables[0].cut_at is not None
    cut_at = cables[0].cut_at  # monotonic, the same clock the daemon records on
    assert out.recording is not None
    rec = read_recording(out.recording)
    parser = mavlink.MAVLink(None)
    late = [
        math.hypot(msg.afx, msg.afy, msg.afz)
        for m in rec.topic(topics.MAVLINK_TX) if m.time_s > cut_at + COMMAND_HOLD_S + 0.1
        for msg in parser.parse_buffer(m.data) or []
        if msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    ]  # fmt: skip
    assert not late or max(late) == 0.0  # nothing but PX4 keep-alive zeros, if anything
    events = [m.json() for m in rec.topic(topics.EVENTS)]
    assert any(e["kind"] == "health" and "stale scans front" in e["text"] for e in events)
    assert not any(e["kind"] == "hand_back" and e["time_s"] > cut_at for e in events)
    failsafes = [e for e in out.truth["events"] if e["kind"] == "failsafe"]
    assert failsafes, out.truth["events"]
    final = out.truth["final_mode"]
    assert final not in ("OFFBOARD", "AUTO.MISSION")  # the autopilot's own failsafe mode
    log = (flights["cable"].run.workdir / "daemon.log").read_text()
    assert "stale scans front" in log


def test_sigterm_hands_back_and_exits_0(flights: dict[str, Flight]) -> None:
    out = _get(flights, "sigterm")
    assert flights["sigterm"].extra["sent"], "the flight never reached GUIDED"
    assert out.daemon_exit == 0
    modes = [m for _, m in out.mode_history]
    assert "GUIDED" in modes and modes[-1] == "AUTO"
    assert out.recording is not None
    rec = read_recording(out.recording)
    assert rec.complete  # closed cleanly: the summary and indexes are there
    kinds = [m.json()["kind"] for m in rec.topic(topics.EVENTS)]
    assert "hand_back" in kinds and kinds[-1] == "stop"


def test_systemd_notify_ready_watchdog_status(flights: dict[str, Flight]) -> None:
    _get(flights, "head_on-on")
    msgs = [m for _, m in flights["head_on-on"].extra["notify"].messages]
    assert msgs and msgs[0].startswith("READY=1")
    watchdogs = [m for m in msgs if m == "WATCHDOG=1"]
    assert len(watchdogs) >= DURATION_S  # every 0.5 s for WatchdogSec = 1 s
    statuses = [m for m in msgs if m.startswith("STATUS=") and "scans" in m]
    assert statuses and "protect" in statuses[-1]
    assert any(m.startswith("STOPPING=1") for m in msgs)


def test_replay_of_a_recorded_flight_reproduces_its_decisions(flights: dict[str, Flight]) -> None:
    out = _get(flights, "head_on-on")
    assert out.recording is not None
    result = replay_file(out.recording)
    assert len(result.recorded) == out.decisions > 100
    assert result.mismatches == [], result.mismatches[:2]
    assert result.reproduced
    # and the command-line form says so
    proc = subprocess.run(
        [sys.executable, "-m", "companion.cli.main", "replay", out.recording, "--json",
         "--quiet"], capture_output=True, text=True, timeout=120, cwd=ROOT,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout.strip().splitlines()[-1])["summary"]
    assert summary["reproduced"] and summary["decisions"] == out.decisions
    assert summary["pipeline_errors"] == 0


def test_a_byte_stream_autopilot_link_avoids_and_replays(flights: dict[str, Flight]) -> None:
    """The same encounter over a TCP MAVLink link (a stream, as a serial port): avoided, the
    recording marked as a stream, and its replay (parsing the recorded reads as a stream)
    reproduces every decision."""
    out = _get(flights, "tcp-link")
    assert not out.collision and out.activations >= 1, out
    assert out.recording is not None
    meta = read_recording(out.recording).metadata["selfprotect"]
    assert meta[topics.MAVLINK_DATAGRAMS_KEY] == "0"
    result = replay_file(out.recording)
    assert result.mismatches == [], result.mismatches[:2]
    assert result.reproduced and len(result.decisions) == out.decisions > 100


def test_encoder_frames_are_recorded_when_the_mount_nods(tmp_path: Path) -> None:
    out = fly_realtime(
        RealtimeRun(load_scenario("from_above"), tmp_path, protect=False, duration_s=3.0)
    )
    assert out.recording is not None
    rec = read_recording(out.recording)
    frames = rec.topic(topics.ENCODER_FRAMES)
    assert len(frames) > 100  # the simulator's CAN frames crossed processes (udp_multicast)
    # From its first scan to its last, the daemon kept up with the nodding scanner (~37 scans
    # a second): a rate, not a count, so a daemon that starts late on a loaded machine is not
    # failed for it
    stamps = [m.time_s for m in rec.topic(topics.DECISIONS)]
    assert len(stamps) == out.decisions > 25, out
    assert out.decisions >= 25.0 * (stamps[-1] - stamps[0]), (out.decisions, stamps[-1] - stamps[0])


def test_mavsdk_backend_avoids_and_hands_back(flights: dict[str, Flight]) -> None:
    out = _get(flights, "mavsdk")
    assert not out.collision and out.activations >= 1
    assert out.mode_history[-1][1] == "AUTO.MISSION"  # MAVSDK's stop is Hold; then restored
    assert out.daemon_exit == 0 and out.setpoints > 0
    # MAVSDK derives its own poses; the recording keeps them (/poses), so replay, which runs the
    # pymavlink session, still reproduces every decision
    assert out.recording is not None
    result = replay_file(out.recording)
    assert result.poses_recorded
    assert result.mismatches == [] and result.reproduced
