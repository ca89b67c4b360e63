"""Replay speed on every shipped scenario and on ten balls; where a replayed scan's time goes.

Each scenario is flown once by ``sim --fast`` with protection on and its recording kept; that
recording is then replayed three times (``selfprotect replay FILE --fast``: the same driver,
perception, solver and link code, every recorded decision compared). Printed per recording, for
the median of the three by speed (each must reproduce on its own): simulated seconds
per wall second of the replay (target >= 100x), whether every decision was reproduced, and the
wall time split into the pipeline (perception + solver + command, ``DaemonCore.on_scan``) and
everything else replay does (decoding the recorded scanner and MAVLink bytes, the link's timers,
the comparison), in wall time and in this thread's CPU time (which a loaded machine's preemption
does not inflate: compare those across runs); and the speed on the process's CPU time (about
what the figure would be on an idle machine: on a loaded one the replay is preempted, and wall
time counts that). The replay's wall time starts once the file is read (as ``selfprotect
replay`` reports); the read (with the setting up) is printed apart, and is in the CPU times.
The flights' own ``sim --fast`` speed (with the recorder on) is printed too. The ten-ball
recording here comes from ``sim --fast``; the headline figure, on the real-time latency
recording, is bench_daemon's. The replays run as ``selfprotect replay`` runs them by default:
those of 5 s or more with perception ahead in a second process on a machine with two cores
(companion.recording.ahead), the pipeline figure then without perception; which is printed.
"""

from __future__ import annotations

import logging
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from companion.daemon.core import DaemonCore
from companion.daemon.sim_fast import FastRun, fly_fast
from companion.recording.replay import replayed
from sitl_mock.scenario import load_scenario

SCENARIOS = Path(__file__).resolve().parents[1] / "sitl_mock" / "scenarios"
TARGET_X = 100.0
TEN_BALLS_S = 15.0
REPLAY_RUNS = 3  # replays of each recording timed (the median is printed and judged)


def _speed(r: dict[str, Any]) -> float:
    speed: float = r["speed_x"]
    return speed


def _ten_balls(workdir: Path) -> Path:
    from sitl_mock.ten_balls import ten_balls_toml  # the latency bench's wall of ten balls

    path = workdir / "ten_balls_closing.toml"
    path.write_text(ten_balls_toml(TEN_BALLS_S, closing=True))
    return path


def _replay(record: Path) -> dict[str, Any]:
    inner: Callable[..., Any] = DaemonCore.on_scan
    pipeline_s = [0.0]
    pipeline_cpu_s = [0.0]

    def timed(*args: Any) -> Any:
        t, c = time.perf_counter(), time.thread_time()
        try:
            return inner(*args)
        finally:
            pipeline_s[0] += time.perf_counter() - t
            pipeline_cpu_s[0] += time.thread_time() - c

    # (the class's method, for this replay: a replayer whose own core was changed after it
    # was built would stay in one process, not run as `selfprotect replay` does)
    DaemonCore.on_scan = timed  # type: ignore[method-assign,assignment]
    try:
        # as `selfprotect replay` runs it (replayed(): a perception process, if any, started
        # before the file is read); the read, and the setting up before the clock starts, is
        # what the whole call took beyond the replay's own wall time
        t0 = time.perf_counter()
        cpu0, thread0 = time.process_time(), time.thread_time()
        _, result = replayed(record)
        cpu_s = time.process_time() - cpu0
        thread_s = time.thread_time() - thread0
        read_s = time.perf_counter() - t0 - result.wall_s
    finally:
        DaemonCore.on_scan = inner  # type: ignore[method-assign]
    n = max(1, len(result.decisions))
    return {
        "decisions": len(result.decisions),
        "duration_s": result.duration_s,
        "wall_s": result.wall_s,
        "speed_x": result.speed_x,
        "cpu_x": result.duration_s / cpu_s if cpu_s > 0 else float("inf"),
        "reproduced": result.reproduced,
        "read_s": read_s,
        "pipeline_ms": 1e3 * pipeline_s[0] / n,
        "rest_ms": 1e3 * (result.wall_s - pipeline_s[0]) / n,
        "pipeline_cpu_ms": 1e3 * pipeline_cpu_s[0] / n,
        "rest_cpu_ms": 1e3 * (thread_s - pipeline_cpu_s[0]) / n,
        "processes": result.processes,
        "ahead_cpu_ms": 1e3 * (result.ahead_cpu_s or 0.0) / n,
    }


def _line(name: str, r: dict[str, Any]) -> str:
    ok = r["speed_x"] >= TARGET_X and r["reproduced"]
    return (
        f"replay {name:<20s} {r['decisions']:5d} decisions, {r['duration_s']:5.1f} s in "
        f"{r['wall_s']:5.2f} s = {r['speed_x']:5.1f}x (target >= {TARGET_X:.0f}x): "
        f"{'PASS' if ok else 'FAIL'}, reproduced: {r['reproduced']}; "
        + (
            f"perception in a second process ({r['ahead_cpu_ms']:.3f} ms of its CPU a scan); "
            if r["processes"] == 2
            else "in one process; "
        )
        + f"{r['cpu_x']:.1f}x on this process's CPU time; per scan: pipeline "
        + ("(without perception) " if r["processes"] == 2 else "")
        + f"{r['pipeline_ms']:.2f} ms, rest of replay {r['rest_ms']:.2f} ms (on this thread's CPU "
        f"time: {r['pipeline_cpu_ms']:.2f} + {r['rest_cpu_ms']:.3f} ms); file read "
        f"{r['read_s']:.2f} s"
    )


def main() -> None:
    logging.disable(logging.WARNING)  # the replayed daemon's "taking over" lines
    try:
        with tempfile.TemporaryDirectory(prefix="bench-replay-") as tmp:
            work = Path(tmp)
            flights = [(p.stem, p) for p in sorted(SCENARIOS.glob("*.toml"))]
            flights.append(("ten_balls (fast sim)", _ten_balls(work)))
            for i, (name, path) in enumerate(flights):
                record = work / f"{i}.mcap"
                fast = fly_fast(FastRun(load_scenario(str(path)), protect=True, record_file=record))
                print(
                    f"sim --fast {name:<20s} {fast.sim_s:5.1f} s in {fast.wall_s:5.2f} s = "
                    f"{fast.speed_x:5.1f}x (recording on), {fast.decisions} decisions"
                )
                # (three replays, the median by speed printed, as bench_daemon judges its own:
                # one replay is a few hundredths of a second, and a neighbour on the other vCPU
                # moves a single figure by a third; each must reproduce on its own)
                runs = sorted((_replay(record) for _ in range(REPLAY_RUNS)), key=_speed)
                mid = dict(runs[REPLAY_RUNS // 2])
                mid["reproduced"] = all(r["reproduced"] for r in runs)
                print(
                    _line(name, mid) + f" (median of {REPLAY_RUNS}: {runs[0]['speed_x']:.0f}-"
                    f"{runs[-1]['speed_x']:.0f}x)",
                    flush=True,
                )
    finally:
        logging.disable(logging.NOTSET)


if __name__ == "__main__":
    main()
