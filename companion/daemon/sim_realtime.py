"""``selfprotect sim`` in real time: the simulator and the daemon as two processes.

The simulator (``python -m sitl_mock.simulator``) serves MAVLink over UDP (to the daemon's
``udpin`` port), the mock LMS291 over TCP (or a pty) and, for a nodding mount, the tilt encoder's
CAN frames on python-can ``udp_multicast``; the daemon (``selfprotect run``) connects to them as it
would to the real vehicle. Every port is picked free at run time and every file lives in the run's
own folder, so several runs can fly side by side.

The world waits for the daemon, as a paused SITL world does: the simulator starts held
(``--hold``: endpoints open, scenario clock at 0), the daemon starts with ``$NOTIFY_SOCKET``
pointing at us, and its systemd ``READY=1`` (sent once its kernels are loaded and its link is
open) releases the world with SIGUSR1. A daemon that starts slowly on a loaded machine therefore
costs wall time, never encounter time.
"""

from __future__ import annotations

import contextlib
import json
import os
import random
import secrets
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from companion.daemon.sdnotify import NotifyListener, socket_address
from companion.daemon.sim_setup import daemon_table, toml_text
from companion.daemon.sim_summary import SimOutcome, outcome_from
from companion.errors import SelfProtectError
from sitl_mock.scenario import Scenario

READY_TIMEOUT_S = 30.0
STOP_GRACE_S = 3.0  # the simulator keeps flying this long after the daemon is told to stop
DAEMON_STOP_TIMEOUT_S = 15.0


class SimRunError(SelfProtectError):
    """A simulated flight could not be run (a process failed to start or died)."""


_EPHEMERAL_RANGE_FILE = Path("/proc/sys/net/ipv4/ip_local_port_range")
_ports_handed_out: set[int] = set()
_ports_lock = threading.Lock()


def _ephemeral_low() -> int:
    """The first port the kernel gives to sockets that do not bind one (Linux's default)."""
    try:
        return int(_EPHEMERAL_RANGE_FILE.read_text(encoding="ascii").split()[0])
    except (OSError, ValueError, IndexError):
        return 32768


def _bindable(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 for a process started later to bind.

    Chosen below the kernel's ephemeral range: a port found with bind(0) and released is
    ephemeral, and the kernel may give it to any socket that sends without binding (the
    simulator's own, started in between) before the daemon binds it, and the daemon would
    then fail to start. Never the same port twice in this process (flights run in parallel).
    """
    low = _ephemeral_low()
    first = max(1024, low - 12000)
    with _ports_lock:
        for _ in range(200 if low - first >= 1000 else 0):
            port = random.randrange(first, low)
            if port not in _ports_handed_out and _bindable(port):
                _ports_handed_out.add(port)
                return port
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:  # no room below the range
            s.bind(("127.0.0.1", 0))
            chosen: int = s.getsockname()[1]
        _ports_handed_out.add(chosen)
        return chosen


@dataclass(slots=True)
class RealtimeRun:
    """Options of one real-time flight."""

    scenario: Scenario
    workdir: Path
    protect: bool = True
    autopilot: str | None = None
    duration_s: float | None = None
    use_pty: bool = False  # scanner over a pty instead of TCP
    gcs_port: int | None = None  # also serve a ground-station link to 127.0.0.1:PORT
    # maps the simulator's scanner endpoint {"tcp": "H:P"} to what the daemon is given (a test's
    # proxy that can pull the cable); identity when None
    scanner_via: Callable[[dict[str, str]], dict[str, str]] | None = None
    stop_at_s: float | None = None  # SIGTERM the daemon at this scenario time [the end]
    progress: Callable[[float, float], None] | None = None
    # (scenario time, callback) pairs run from the supervising thread during the flight
    at: list[tuple[float, Callable[[], None]]] = field(default_factory=list)
    protection: dict[str, Any] | None = None
    python: str = sys.executable
    daemon_env: dict[str, str] = field(default_factory=dict)  # e.g. NOTIFY_SOCKET for tests
    # the daemon may end before stop_at_s (a test stops it itself); its exit code is kept
    daemon_may_exit: bool = False
    backend: str = "pymavlink"  # the daemon's autopilot link backend (pymavlink | mavsdk)
    # MAVLink over TCP (the vehicle a server, as ArduPilot SITL's tcp:5760; a byte stream, as
    # a serial telemetry port) instead of UDP
    mavlink_tcp: bool = False


@dataclass(slots=True)
class RunningFlight:
    """Handles of a flight in progress (for tests that act on it)."""

    sim: subprocess.Popen[str]
    daemon: subprocess.Popen[str] | None = None
    endpoints: list[dict[str, Any]] = field(default_factory=list)
    t0_wall: float = 0.0

    def scenario_time_s(self) -> float:
        return time.monotonic() - self.t0_wall


def _exited_early(what: str, code: int, log_path: Path, lines: int = 12) -> SimRunError:
    """The error for a process that died mid-flight, with the end of its log: a CI run keeps
    only the test's output, not the work directory."""
    try:
        tail = log_path.read_text(encoding="utf-8", errors="replace").splitlines()[-lines:]
    except OSError as exc:
        tail = [f"(log unreadable: {exc})"]
    shown = "\n".join(f"  | {line}" for line in tail) or "  | (log empty)"
    return SimRunError(f"the {what} exited early (code {code}); {log_path}, last lines:\n{shown}")


class SimulatorOutput:
    """The simulator's stdout, one JSON object a line, read by a thread (so a pipe never fills):
    the endpoint lines up to ``{"ready": true}``, then ``{"started": true, "t0_monotonic": T}``."""

    def __init__(self, proc: subprocess.Popen[str]) -> None:
        self.proc = proc
        self.lines: list[dict[str, Any]] = []
        self.t0_monotonic: float | None = None
        self.ready = threading.Event()
        self.started = threading.Event()
        self.ended = False
        threading.Thread(target=self._read, daemon=True, name="sim-stdout").start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for raw in self.proc.stdout:
            try:
                obj = json.loads(raw)
            except json.JSONDecodeError:
                continue
            if not isinstance(obj, dict):
                continue
            if obj.get("started"):
                self.t0_monotonic = float(obj["t0_monotonic"])
                self.started.set()
            elif not self.ready.is_set():
                self.lines.append(obj)
                if obj.get("ready"):
                    self.ready.set()
        self.ended = True
        self.ready.set()  # wakes a waiter, which sees `ended`
        self.started.set()

    def wait_ready(self, timeout_s: float) -> list[dict[str, Any]]:
        """The endpoint lines; SimRunError when the simulator did not get ready in time."""
        if not self.ready.wait(timeout_s) or not self.lines or not self.lines[-1].get("ready"):
            why = "its output ended before it was ready" if self.ended else "timeout"
            raise SimRunError(f"the simulator did not get ready within {timeout_s:.0f} s: {why}")
        return self.lines

    def wait_started(self, timeout_s: float) -> float:
        """``time.monotonic()`` at scenario time 0, once the simulator's clock has started."""
        if not self.started.wait(timeout_s) or self.t0_monotonic is None:
            why = "its output ended" if self.ended else "timeout"
            raise SimRunError(
                f"the simulator's clock did not start within {timeout_s:.0f} s: {why}"
            )
        return self.t0_monotonic


class _NotifyRelay:
    """The daemon's ``$NOTIFY_SOCKET``, in the abstract namespace: notes its ``READY=1`` and
    passes every datagram on to ``forward_to`` (a test's stand-in for systemd) when given."""

    def __init__(self, forward_to: str | None = None) -> None:
        self.forward_to = forward_to
        self.ready = threading.Event()
        self._out = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        name = f"@selfprotect-sim-{os.getpid()}-{secrets.token_hex(6)}"
        self._listener = NotifyListener(name, self._on_message)
        self.name = name

    def _on_message(self, _: float, data: bytes) -> None:
        if b"READY=1" in data.split(b"\n"):
            self.ready.set()
        if self.forward_to is not None:
            with contextlib.suppress(OSError):
                self._out.sendto(data, socket_address(self.forward_to))

    def close(self) -> None:
        self._listener.close()
        self._out.close()


def _wait_for_daemon(
    relay: _NotifyRelay,
    daemon: subprocess.Popen[str],
    sim: subprocess.Popen[str],
    logs: tuple[Path, Path],
    timeout_s: float,
) -> None:
    """Until the daemon says READY=1; SimRunError (with its log's end) if a process dies first."""
    deadline = time.monotonic() + timeout_s
    while not relay.ready.wait(0.02):
        if daemon.poll() is not None:
            raise _exited_early("daemon", daemon.returncode, logs[0])
        if sim.poll() is not None:
            raise _exited_early("simulator", sim.returncode, logs[1])
        if time.monotonic() >= deadline:
            raise SimRunError(
                f"the daemon did not say READY within {timeout_s:.0f} s; see {logs[0]}"
            )


def _drain(stream: IO[str] | None, sink: list[str]) -> None:
    if stream is None:
        return

    def pump() -> None:
        for line in stream:
            sink.append(line)

    threading.Thread(target=pump, daemon=True).start()


def fly_realtime(
    run: RealtimeRun, on_start: Callable[[RunningFlight], None] | None = None
) -> SimOutcome:
    """Fly ``run`` with both processes; returns the outcome once both have ended."""
    run.workdir.mkdir(parents=True, exist_ok=True)
    sc = run.scenario
    end_s = sc.duration_s if run.duration_s is None else run.duration_s
    stop_s = end_s if run.stop_at_s is None else run.stop_at_s
    mav_port = free_udp_port()
    truth_path = run.workdir / "truth.json"
    record_path = run.workdir / "run.mcap"
    sim_log = (run.workdir / "simulator.log").open("w", encoding="utf-8")
    daemon_log = (run.workdir / "daemon.log").open("w", encoding="utf-8")
    uses_nod = any(s.nod is not None for s in sc.scanners)
    can_group = f"239.{random.randint(1, 254)}.{random.randint(1, 254)}.{random.randint(1, 254)}"
    can_port = free_udp_port()
    cmd = [
        run.python, "-m", "sitl_mock.simulator",
        "--scenario", sc.source if sc.source != "<memory>" else sc.name,
        "--mavlink", "tcpin:127.0.0.1:0" if run.mavlink_tcp else f"udpout:127.0.0.1:{mav_port}",
        "--truth-out", str(truth_path),
        "--duration", f"{end_s + STOP_GRACE_S:.3f}",
        "--judge-until", f"{end_s:.3f}",  # (the grace is flown, not judged: as --fast)
    ]  # fmt: skip
    if run.autopilot is not None:
        cmd += ["--autopilot", run.autopilot]
    if run.use_pty:
        cmd += ["--scanner-pty", str(run.workdir / "lms291")]
    else:
        cmd += ["--scanner-tcp", "127.0.0.1:0"]
    if uses_nod:
        cmd += ["--can-interface", "udp_multicast", "--can-channel", can_group]
        cmd += ["--can-port", str(can_port)]
    if run.gcs_port is not None:
        cmd += ["--gcs", f"udpout:127.0.0.1:{run.gcs_port}"]
    cmd += ["--hold"]  # the world waits for the daemon's READY
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    sim = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=sim_log, text=True, env=env, start_new_session=True
    )
    flight = RunningFlight(sim=sim)
    daemon: subprocess.Popen[str] | None = None
    daemon_exit: int | None = None
    relay: _NotifyRelay | None = None
    wall0 = time.perf_counter()
    try:
        sim_out = SimulatorOutput(sim)
        endpoints = sim_out.wait_ready(READY_TIMEOUT_S)
        flight.endpoints = endpoints
        scanners: dict[str, dict[str, str]] = {}
        for ep in endpoints:
            if ep.get("endpoint") != "scanner":
                continue
            where = {"tcp": ep["address"]} if ep.get("kind") == "tcp" else {"port": ep["path"]}
            scanners[ep["scanner"]] = run.scanner_via(where) if run.scanner_via else where
        encoder = None
        if uses_nod and any(ep.get("endpoint") == "can" for ep in endpoints):
            encoder = {"interface": "udp_multicast", "channel": can_group, "port": can_port}
        autopilot_url = f"udpin:127.0.0.1:{mav_port}"
        if run.mavlink_tcp:
            onboard = [e for e in endpoints if e.get("endpoint") == "mavlink"]
            if not onboard:
                raise SimRunError("the simulator announced no MAVLink endpoint")
            autopilot_url = f"tcp:{onboard[0]['local']}"
        table = daemon_table(
            sc,
            protect=run.protect,
            autopilot_url=autopilot_url,
            scanner_endpoints=scanners,
            encoder=encoder,
            record_dir=str(run.workdir),
            extra_protection=run.protection,
            backend=run.backend,
        )
        config_path = run.workdir / "selfprotect.toml"
        config_path.write_text(toml_text(table), encoding="utf-8")
        relay = _NotifyRelay(forward_to=run.daemon_env.get("NOTIFY_SOCKET"))
        daemon = subprocess.Popen(
            [run.python, "-m", "companion.cli.main", "run", "--config", str(config_path),
             "--record-file", str(record_path)],
            stdout=daemon_log, stderr=daemon_log, text=True,
            env={**env, **run.daemon_env, "NOTIFY_SOCKET": relay.name}, start_new_session=True,
        )  # fmt: skip
        flight.daemon = daemon
        if run.progress is not None:
            run.progress(0.0, end_s)
        logs = (Path(daemon_log.name), Path(sim_log.name))
        _wait_for_daemon(relay, daemon, sim, logs, READY_TIMEOUT_S)
        sim.send_signal(signal.SIGUSR1)  # release the world
        flight.t0_wall = sim_out.wait_started(READY_TIMEOUT_S)
        if on_start is not None:
            on_start(flight)
        pending = sorted(run.at, key=lambda a: a[0])
        while True:
            t = flight.scenario_time_s()
            while pending and pending[0][0] <= t:
                pending.pop(0)[1]()
            if run.progress is not None:
                run.progress(min(t, end_s), end_s)
            if daemon.poll() is not None and t < stop_s and not run.daemon_may_exit:
                raise _exited_early("daemon", daemon.returncode, Path(daemon_log.name))
            if sim.poll() is not None:
                raise _exited_early("simulator", sim.returncode, Path(sim_log.name))
            if t >= stop_s:
                break
            time.sleep(0.05)
        if daemon.poll() is None:
            daemon.send_signal(signal.SIGTERM)
        try:
            daemon_exit = daemon.wait(DAEMON_STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            daemon.kill()
            daemon_exit = daemon.wait(5)
        while pending and flight.scenario_time_s() < end_s + STOP_GRACE_S:
            if pending[0][0] <= flight.scenario_time_s():
                pending.pop(0)[1]()
            time.sleep(0.05)
        try:
            sim.wait(end_s + STOP_GRACE_S + 20.0 - flight.scenario_time_s())
        except subprocess.TimeoutExpired:
            sim.send_signal(signal.SIGTERM)
            sim.wait(10)
    finally:
        for proc in (daemon, sim):
            if proc is not None and proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    proc.kill()
                proc.wait(5)
        if relay is not None:
            relay.close()
        sim_log.close()
        daemon_log.close()
    wall = time.perf_counter() - wall0
    try:
        truth = json.loads(truth_path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise SimRunError(
            f"no truth summary from the simulator ({exc}); see {sim_log.name}"
        ) from exc
    return outcome_from(
        truth,
        scenario=sc.name,
        autopilot=str(truth.get("autopilot", run.autopilot or sc.autopilot)),
        protect=run.protect,
        fast=False,
        recording=record_path if record_path.exists() else None,
        wall_s=wall,
        daemon_exit=daemon_exit,
        # the daemon's clock is time.monotonic(), as the simulator's: one CLOCK_MONOTONIC
        daemon_clock_at_start_s=flight.t0_wall,
    )
