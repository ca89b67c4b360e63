"""The daemon's figures: scan-to-setpoint latency, CPU share at 75 scans/s, replay speed.

1. Latency: the daemon (in this process, real event loop, real sockets) flies at a wall of ten
   balls (the simulator in its own process), protection on, until it has sent setpoints for
   LATENCY_SAMPLES scans (or LATENCY_MAX_S): from a scan's ``received_s`` (the client's stamp
   when the chunk holding the telegram's last byte arrived) to the moment the
   SET_POSITION_TARGET_LOCAL_NED datagram it caused is handed to the UDP socket ("accel" and
   "hold" scans). Also, for every scan, the time to the end of its processing. Target p99 <= 3 ms
   over >= 1000 commanded scans. Where the time goes (p50/p99/max per stage, every scan, ms):
   ``wait`` the scan's last byte -> DaemonCore.on_scan (telegram decode, the queue hop, whatever
   else the event loop ran first), ``prep`` health and poses, ``perception``, ``solver`` (solver
   and command policy), ``send`` the link's actions (the setpoint leaves), ``record`` poses and
   the decision record, ``after`` OBSTACLE_DISTANCE and the recorder's flush; and the garbage
   collector's pauses during the run (count, max, by generation).
2. CPU: the daemon as its own process, 75 scans a second (180 deg at 1 deg, 500 kBd) with ten
   balls in view (the median number of confirmed tracks is printed); its user+system CPU time
   over wall time (/proc) from 4 s to 10 s. Target <= 15 % of a core.
3. Replay: the latency run's recording (ten tracks, 75 scans/s) through the same code, simulated
   seconds per wall second: the median of three replays, each reproducing every decision.
   Target >= 100x. Judged as ``selfprotect replay`` runs it by default: perception ahead in a
   second process on a machine with two cores (companion.recording.ahead; the CPU time of
   both processes is printed); the one-process figure (``--jobs 1``) is printed after it,
   the two kinds alternated. (``bench replay`` gives it for every shipped scenario.)
4. ``sim --fast`` on the default head-on scenario with its recording, as the CLI flies it (and
   without the recorder, for comparison): the median of three flights. Target >= 20x.
Each figure prints PASS or FAIL against its target.
"""

from __future__ import annotations

import asyncio
import gc
import itertools
import json
import math
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from bench.machine import machine_line
from companion.autopilot.transports import BytesCallback, ByteTransport, transport_for_url
from companion.config import config_from_mapping
from companion.daemon.service import Devices, Service
from companion.daemon.sim_fast import FastRun, fly_fast
from companion.daemon.sim_realtime import SimulatorOutput, free_udp_port
from companion.daemon.sim_setup import daemon_table, toml_text
from companion.recording.replay import replay_file
from sitl_mock.scenario import load_scenario
from sitl_mock.ten_balls import ten_balls_toml

MSG_SET_POSITION_TARGET_LOCAL_NED = 84


class _TimedTransport(ByteTransport):
    """The link's UDP transport, noting when each setpoint datagram leaves."""

    def __init__(self, inner: ByteTransport) -> None:
        super().__init__()
        self.inner = inner
        self.datagrams = inner.datagrams
        self.setpoints_s: list[float] = []

    async def open(self, on_bytes: BytesCallback) -> None:
        await self.inner.open(on_bytes)

    def write(self, data: bytes) -> None:
        self.inner.write(data)
        # MAVLink 2: msgid in bytes 7..9 (little endian)
        msgid = int.from_bytes(data[7:10], "little") if len(data) > 10 else -1
        if data[:1] == b"\xfd" and msgid == MSG_SET_POSITION_TARGET_LOCAL_NED:
            self.setpoints_s.append(time.monotonic())

    async def close(self) -> None:
        await self.inner.close()

    @property
    def local_address(self) -> tuple[str, int] | None:
        return self.inner.local_address


def _start_simulator(
    scenario: str, mav_port: int, workdir: Path, duration_s: float
) -> tuple[subprocess.Popen[str], list[dict[str, Any]]]:
    cmd = [
        sys.executable, "-m", "sitl_mock.simulator", "--scenario", scenario,
        "--mavlink", f"udpout:127.0.0.1:{mav_port}", "--scanner-tcp", "127.0.0.1:0",
        "--truth-out", str(workdir / "truth.json"), "--duration", str(duration_s),
    ]  # fmt: skip
    sim = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
    )  # fmt: skip
    return sim, SimulatorOutput(sim).wait_ready(30.0)


def _scanner_endpoint(endpoints: list[dict[str, Any]]) -> dict[str, str]:
    ep = next(e for e in endpoints if e.get("endpoint") == "scanner")
    return {"tcp": ep["address"]}


LATENCY_SAMPLES = 1000
LATENCY_MAX_S = 35.0
FAST_RUNS = 3  # sim --fast flights timed (the median is judged)
REPLAY_RUNS = 3  # replays of the latency recording timed (the median is judged)


STAGES = ("wait", "prep", "perception", "solver", "send", "record", "after")


class _StageClock:
    """time.monotonic for the stage stamps (the service's clock: comparable with ``scan_s``),
    noting this thread's CPU time at each stamp too: wall minus CPU is time spent preempted."""

    def __init__(self) -> None:
        self.cpu_s: list[float] = []

    def __call__(self) -> float:
        self.cpu_s.append(time.thread_time())
        return time.monotonic()


def _stage_durations(core: Any, scan_s: float) -> tuple[float, ...]:
    """The last scan's stage durations (s), in STAGES order (see the module docstring)."""
    st = core.last_stages
    ps = core.pipeline.stages
    return (
        st["entry"] - scan_s,
        ps.start_s - st["entry"],
        ps.perception_s - ps.start_s,
        ps.solver_s - ps.perception_s,
        st["sent"] - ps.solver_s,
        st["recorded"] - st["sent"],
        st["end"] - st["recorded"],
    )


def _stage_cpu(cpu_s: list[float]) -> tuple[float, ...] | None:
    """CPU time of the stages after ``wait`` (the 7 stamps of one scan), else None."""
    if len(cpu_s) != 7:
        return None
    return tuple(b - a for a, b in itertools.pairwise(cpu_s))


class _GcPauses:
    """The collector's pauses (s) by generation, while installed."""

    def __init__(self) -> None:
        self.pauses: dict[int, list[float]] = {0: [], 1: [], 2: []}
        self._start = 0.0

    def __call__(self, phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            self._start = time.perf_counter()
        else:
            self.pauses[info["generation"]].append(time.perf_counter() - self._start)


class LatencyRun:
    """What the latency run measured."""

    def __init__(self) -> None:
        self.samples: list[float] = []
        self.done: list[float] = []
        self.commands: dict[str, int] = {}
        self.stages: list[tuple[float, ...]] = []
        self.commanded_stages: list[tuple[float, ...]] = []
        self.stage_cpu: list[tuple[float, ...]] = []
        self.commanded_cpu: list[tuple[float, ...]] = []
        self.gc = _GcPauses()


def latency(workdir: Path) -> tuple[LatencyRun, Path]:
    """Scan -> setpoint latency of every scan that made the daemon send a setpoint ("accel" and
    "hold" both stream one), until LATENCY_SAMPLES or LATENCY_MAX_S of flight; and, for every
    scan, the latency to the end of its processing (decision made, setpoint sent if any,
    recorded): an upper bound of the setpoint latency that every scan gives."""
    scen_path = workdir / "ten_balls_closing.toml"
    scen_path.write_text(ten_balls_toml(LATENCY_MAX_S + 5.0, closing=True))
    scenario = load_scenario(str(scen_path))
    mav_port = free_udp_port()
    sim, endpoints = _start_simulator(str(scen_path), mav_port, workdir, scenario.duration_s + 2)
    url = f"udpin:127.0.0.1:{mav_port}"
    table = daemon_table(
        scenario, protect=True, autopilot_url=url,
        scanner_endpoints={"front": _scanner_endpoint(endpoints)}, record_dir=str(workdir),
        # a wide berth, a long horizon, a gentle turn, and a floor and ceiling (8 and 12 m up,
        # the balls at 7.8-12.2 m) that keep the 3D solver from going over or under the wall:
        # it stays a threat for long, so the daemon keeps commanding and nearly every scan is
        # a latency sample
        extra_protection={"margin_m": 2.0, "horizon_s": 20.0, "accel_max_m_s2": 0.5,
                          "floor_m": 8.0, "ceiling_m": 12.0},
    )  # fmt: skip
    config = config_from_mapping(table)
    timed = _TimedTransport(transport_for_url(url))
    record = workdir / "latency.mcap"
    service = Service(config, record_file=str(record), devices=Devices(link_transport=timed))
    run = LatencyRun()
    samples, done, commands = run.samples, run.done, run.commands

    async def main() -> int:
        task = asyncio.create_task(service.run())
        while service.core is None:
            await asyncio.sleep(0.01)
        core = service.core
        # the service's clock is time.monotonic: stage times are on the same clock as scan_s
        stage_clock = _StageClock()
        core.stage_clock = stage_clock
        core.pipeline.stage_clock = stage_clock
        gc.callbacks.append(run.gc)
        seen = [0]

        def on_step(result: Any) -> None:
            scan_s = float(result.record["scan_s"])
            done.append(time.monotonic() - scan_s)
            stages = _stage_durations(core, scan_s)
            run.stages.append(stages)
            cpu = _stage_cpu(stage_clock.cpu_s)
            stage_clock.cpu_s.clear()
            if cpu is not None:
                run.stage_cpu.append(cpu)
            new = timed.setpoints_s[seen[0] :]
            seen[0] = len(timed.setpoints_s)
            command = str(result.record["command"])
            commands[command] = commands.get(command, 0) + 1
            if command in ("accel", "hold") and new:
                # the last setpoint before this step is the scan's own (earlier ones in
                # ``new`` are the streamer's repeats, sent before the scan arrived)
                samples.append(new[-1] - float(result.record["scan_s"]))
                run.commanded_stages.append(stages)
                if cpu is not None:
                    run.commanded_cpu.append(cpu)

        core.on_step = on_step
        t_end = time.monotonic() + LATENCY_MAX_S
        while len(samples) < LATENCY_SAMPLES and time.monotonic() < t_end and not task.done():
            await asyncio.sleep(0.1)
        service.request_stop("bench over")
        return await task

    try:
        asyncio.run(main())
    finally:
        if run.gc in gc.callbacks:
            gc.callbacks.remove(run.gc)
        sim.send_signal(signal.SIGTERM)
        sim.wait(20)
    return run, record


def _proc_cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    ticks = os.sysconf("SC_CLK_TCK")
    return (int(fields[11]) + int(fields[12])) / ticks  # utime + stime


def cpu_share(workdir: Path) -> tuple[float, float, int]:
    """(CPU share of one core, scans per second, median tracks) of the daemon process."""
    scen_path = workdir / "ten_balls.toml"
    scen_path.write_text(ten_balls_toml(14.0, closing=False))
    scenario = load_scenario(str(scen_path))
    mav_port = free_udp_port()
    sim, endpoints = _start_simulator(str(scen_path), mav_port, workdir, scenario.duration_s + 2)
    table = daemon_table(
        scenario, protect=False, autopilot_url=f"udpin:127.0.0.1:{mav_port}",
        scanner_endpoints={"front": _scanner_endpoint(endpoints)}, record_dir=str(workdir),
    )  # fmt: skip
    cfg_path = workdir / "cpu.toml"
    cfg_path.write_text(toml_text(table))
    record = workdir / "cpu.mcap"
    daemon = subprocess.Popen(
        [sys.executable, "-m", "companion.cli.main", "run", "--config", str(cfg_path),
         "--record-file", str(record)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        time.sleep(4.0)  # initialisation and track confirmation are not the steady state
        c0, w0 = _proc_cpu_s(daemon.pid), time.monotonic()
        time.sleep(6.0)
        c1, w1 = _proc_cpu_s(daemon.pid), time.monotonic()
    finally:
        daemon.send_signal(signal.SIGTERM)
        daemon.wait(20)
        sim.send_signal(signal.SIGTERM)
        sim.wait(20)
    from companion.recording import read_recording, topics

    decisions = [m.json() for m in read_recording(record).topic(topics.DECISIONS)]
    steady = [d for d in decisions if d["time_s"] - decisions[0]["time_s"] > 4.0]
    span = steady[-1]["time_s"] - steady[0]["time_s"] if len(steady) > 1 else 1.0
    tracks = statistics.median(len(d["tracks"]) for d in steady) if steady else 0
    return (c1 - c0) / (w1 - w0), len(steady) / span, int(tracks)


def _percentiles(samples_s: list[float]) -> tuple[float, float, float]:
    """p50, p99 (nearest rank) and max, in ms."""
    ms = sorted(1e3 * s for s in samples_s)
    return statistics.median(ms), ms[min(len(ms) - 1, math.ceil(0.99 * len(ms)) - 1)], ms[-1]


def _verdict(ok: bool) -> str:
    return "PASS" if ok else "FAIL"


def main() -> None:
    with tempfile.TemporaryDirectory(prefix="bench-daemon-") as tmp:
        work = Path(tmp)
        (work / "lat").mkdir()
        (work / "cpu").mkdir()
        run, record = latency(work / "lat")
        samples, done, commands = run.samples, run.done, run.commands
        if run.stages and run.stage_cpu:
            print(
                f"stages, p50/p99/max in ms: wall over all {len(run.stages)} scans | wall over "
                f"the {len(run.commanded_stages)} commanded ones | CPU (this thread) over all | "
                "CPU over the commanded ones (wall - CPU = preempted: other processes ran)"
            )
            for i, name in enumerate(STAGES):
                cells = []
                columns = (
                    (run.stages, i),
                    (run.commanded_stages, i),
                    (run.stage_cpu, i - 1),
                    (run.commanded_cpu, i - 1),
                )
                for rows, k in columns:
                    if k < 0 or not rows:
                        cells.append(" " * 26)
                        continue
                    p50, p99, top = _percentiles([row[k] for row in rows])
                    cells.append(f"{p50:6.3f} {p99:6.3f} {top:7.3f}   ")
                print(f"  {name:<10} " + "| ".join(cells))
        for gen, pauses in run.gc.pauses.items():
            if pauses:
                print(
                    f"gc generation {gen}: {len(pauses)} collections, "
                    f"max {1e3 * max(pauses):.2f} ms, total {1e3 * sum(pauses):.1f} ms"
                )
        if done:
            p50, p99, top = _percentiles(done)
            print(
                f"scan -> end of its processing (every scan; bounds the setpoint latency): "
                f"p50 {p50:.2f} ms, p99 {p99:.2f} ms, max {top:.2f} ms over {len(done)} scans"
            )
        if samples:
            ms = sorted(1e3 * s for s in samples)
            p50, p99, _ = _percentiles(samples)
            enough = len(ms) >= LATENCY_SAMPLES
            print(
                f"scan -> setpoint latency: p50 {p50:.2f} ms, p99 {p99:.2f} ms, max "
                f"{ms[-1]:.2f} ms over {len(ms)} commanded scans (target p99 <= 3 ms): "
                f"{_verdict(p99 <= 3.0 and enough)}"
                + ("" if enough else f" (fewer than {LATENCY_SAMPLES} samples: {commands})")
            )
        else:
            print(f"scan -> setpoint latency: FAIL: no commanded scan ({commands})")
        share, rate, tracks = cpu_share(work / "cpu")
        print(
            f"CPU at {rate:.0f} scans/s with {tracks} tracked obstacles: {100 * share:.1f} % "
            f"of one core (target <= 15 % at 75 scans/s with 10): "
            f"{_verdict(share <= 0.15 and tracks >= 10 and rate >= 70)}"
        )
        # (three replays, the median judged, as for sim --fast below: one replay is a sixth of
        # a second, and a neighbour on the other vCPU moves a single figure by a third; each
        # is a fresh Replayer, so each must reproduce every decision on its own)
        # (the default and --jobs 1 alternated, so that both meet the same machine)
        replays: dict[int | None, list[tuple[Any, float]]] = {None: [], 1: []}
        print(machine_line("the replays next"), flush=True)
        for _ in range(REPLAY_RUNS):
            for jobs, runs in replays.items():
                cpu0 = time.thread_time()
                result = replay_file(record, jobs=jobs)
                runs.append((result, time.thread_time() - cpu0))
        for jobs, runs in replays.items():
            runs.sort(key=lambda rc: rc[0].speed_x)
            result, cpu_s = runs[REPLAY_RUNS // 2]
            reproduced = all(r.reproduced for r, _ in runs)
            n = max(1, len(result.decisions))
            how = (
                "in one process (--jobs 1)"
                if result.processes == 1
                else "perception in a second process (the default), "
                f"{1e3 * (result.ahead_cpu_s or 0.0) / n:.3f} ms of its CPU a scan"
            )
            line = (
                f"replay: {len(result.decisions)} decisions, {result.duration_s:.1f} s in "
                f"{result.wall_s:.2f} s = {result.speed_x:.0f}x real time {how} (median of "
                f"{REPLAY_RUNS}: {runs[0][0].speed_x:.0f}-{runs[-1][0].speed_x:.0f}x; "
                f"{1e3 * cpu_s / n:.3f} ms of this process's CPU a scan"
            )
            if jobs is None:  # (the figure judged: what `selfprotect replay` does)
                line += (
                    f"; target >= 100x): {_verdict(result.speed_x >= 100 and reproduced)}, "
                    f"reproduced: {reproduced}"
                )
            else:
                line += f"), reproduced: {reproduced}"
            print(line)
        # as `selfprotect sim --fast` flies it: recording on (every run records); and without
        # the recorder, to show what the recording costs
        # (three flights each, the median judged: one flight is half a second, and a neighbour
        # on the other vCPU moves a single figure by a third)
        head_on = load_scenario("head_on")
        print(machine_line("sim --fast next"), flush=True)
        bare = sorted(fly_fast(FastRun(head_on, protect=True)).speed_x for _ in range(FAST_RUNS))
        fast = sorted(
            fly_fast(FastRun(head_on, protect=True, record_file=work / f"fast{i}.mcap")).speed_x
            for i in range(FAST_RUNS)
        )
        mid = fast[FAST_RUNS // 2]
        print(
            f"sim --fast head_on: {head_on.duration_s:.1f} s simulated at {mid:.1f}x real time "
            f"with the recording, as `selfprotect sim --fast` runs (median of {FAST_RUNS}: "
            f"{fast[0]:.1f}-{fast[-1]:.1f}x; target >= 20x): {_verdict(mid >= 20)}; without the "
            f"recorder {bare[FAST_RUNS // 2]:.1f}x"
        )
        print(
            json.dumps(
                {"latency_samples": len(samples), "scans_timed": len(done), "commands": commands}
            )
        )


if __name__ == "__main__":
    main()
