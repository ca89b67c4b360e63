"""`selfprotect sim`: fly a scenario with the simulator and the daemon, and say what happened."""

from __future__ import annotations

import argparse
import concurrent.futures
import importlib
import json
import logging
import math
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from companion.errors import ConfigError

HELP = "fly a scenario: simulator and daemon as separate processes (or --fast in one)"
SUITE_JOBS = 2  # --suite's processes unless --jobs says


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "scenario", nargs="?", default=None,
        help="scenario TOML file or built-in name (sitl_mock/scenarios/) [head_on]",
    )  # fmt: skip
    parser.add_argument(
        "--scenario",
        dest="scenario_opt",
        metavar="NAME|FILE",
        default=None,
        help="same as the positional argument",
    )
    how = parser.add_mutually_exclusive_group()
    how.add_argument(
        "--no-protect",
        action="store_true",
        help="fly without self-protection (the daemon only monitors)",
    )
    how.add_argument(
        "--compare",
        action="store_true",
        help="fly with and without self-protection, print both side by side",
    )
    parser.add_argument(
        "--fast",
        action="store_true",
        help="one process on simulated time, in-memory pipes (faster than real time)",
    )
    parser.add_argument(
        "--suite",
        metavar="DIR",
        type=Path,
        default=None,
        help="fly every *.toml in DIR (with and without protection)",
    )
    parser.add_argument(
        "--jobs", type=int, default=None, help=f"parallel processes for --suite [{SUITE_JOBS}]"
    )
    parser.add_argument(
        "--autopilot",
        choices=("px4", "ardupilot"),
        default=None,
        help="override the scenario's autopilot personality",
    )
    parser.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="fly this long instead of the scenario's duration_s",
    )
    parser.add_argument(
        "--autopilot-backend",
        choices=("pymavlink", "mavsdk"),
        default="pymavlink",
        help="real time: the daemon's MAVLink backend [pymavlink]",
    )
    parser.add_argument(
        "--pty",
        action="store_true",
        help="real time: connect to the mock scanner over a pty, not TCP",
    )
    parser.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    parser.add_argument(
        "--plot",
        metavar="FILE.png",
        type=Path,
        default=None,
        help="draw the tracks in 3D (the paper's Fig. 4); implies --compare",
    )
    parser.add_argument(
        "--workdir",
        metavar="DIR",
        type=Path,
        default=None,
        help="keep the run's files (recordings, truth, logs) here",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument(
        "--escapes",
        choices=("auto", "3d", "horizontal"),
        default=None,
        help="the daemon's [protection] escapes (default: its own default, auto)",
    )


# -- one flight ----------------------------------------------------------------------------------
def make_workdir(path: Path) -> None:
    """Create ``path`` (and its parents) for a flight's files; a file in the way, or a folder
    that cannot be made, is a ConfigError naming it (it was a NotADirectoryError traceback)."""
    try:
        path.mkdir(parents=True, exist_ok=True)
    except FileExistsError as exc:
        raise ConfigError(f"--workdir: {path} exists and is not a directory") from exc
    except OSError as exc:
        raise ConfigError(f"--workdir: cannot make {path}: {exc.strerror or exc}") from exc


def fly(
    scenario_name: str,
    *,
    protect: bool,
    fast: bool,
    workdir: Path,
    autopilot: str | None = None,
    duration_s: float | None = None,
    pty: bool = False,
    progress: Callable[[float, float], None] | None = None,
    backend: str = "pymavlink",
    escapes: str | None = None,
) -> Any:
    """One flight (real time or fast), its recording in ``workdir``; returns the SimOutcome.
    ``escapes``: the daemon's ``protection.escapes`` (None: its default)."""
    from sitl_mock.scenario import load_scenario

    protection = {"escapes": escapes} if escapes is not None else None

    scenario = load_scenario(scenario_name)
    make_workdir(workdir)
    if fast:
        from companion.daemon.sim_fast import FastRun, fly_fast

        return fly_fast(
            FastRun(
                scenario,
                protect=protect,
                autopilot=autopilot,
                duration_s=duration_s,
                record_file=workdir / "run.mcap",
                truth_file=workdir / "truth.json",
                progress=progress,
                protection=protection,
            )
        )
    from companion.daemon.sim_realtime import RealtimeRun, fly_realtime

    return fly_realtime(
        RealtimeRun(
            scenario,
            workdir,
            protect=protect,
            autopilot=autopilot,
            duration_s=duration_s,
            use_pty=pty,
            progress=progress,
            protection=protection,
        )
    )


def _fly_pair(name: str, base: Path, **kw: Any) -> dict[str, Any]:
    """For --suite workers: both ways, as JSON (picklable)."""
    out: dict[str, Any] = {"scenario": name}
    for protect in (True, False):
        label = "protected" if protect else "unprotected"
        try:
            o = fly(name, protect=protect, workdir=base / label, **kw)
            out[label] = o.to_json()
        except Exception as exc:  # a worker reports, the suite goes on
            out[label] = {"error": f"{type(exc).__name__}: {exc}"}
    return out


# -- output --------------------------------------------------------------------------------------
def _print_table(rows: Sequence[tuple[str, ...]], header: tuple[str, ...], title: str) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title)
    for h in header:
        table.add_column(h)
    for r in rows:
        table.add_row(*r)
    # Written to a file or a pipe, rich would assume 80 columns and cut the scenario names to
    # "head_…" (two rows then read alike); there, the table gets the width it needs.
    width = None if sys.stdout.isatty() else 200
    Console(file=sys.stdout, width=width).print(table)


def _print_outcomes(outcomes: list[Any]) -> None:
    from companion.daemon.sim_summary import outcome_lines

    columns = [outcome_lines(o) for o in outcomes]
    header = ("", *[("with" if o.protect else "without") + " self-protection" for o in outcomes])
    rows = [(label, *[col[i][1] for col in columns]) for i, (label, _) in enumerate(columns[0])]
    _print_table(rows, header, title=f"{outcomes[0].scenario} ({outcomes[0].autopilot})")


class _Progress:
    """A rich progress bar per flight on stderr (thread-safe updates)."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled and sys.stderr.isatty()
        self._lock = threading.Lock()
        self._bar: Any = None

    def __enter__(self) -> _Progress:
        if self.enabled:
            from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

            self._bar = Progress(
                TextColumn("{task.description}"), BarColumn(),
                TextColumn("{task.completed:.1f}/{task.total:.1f} s"), TimeRemainingColumn(),
                transient=True,
            )  # fmt: skip
            self._bar.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._bar is not None:
            self._bar.__exit__(None, None, None)

    def task(self, label: str) -> Callable[[float, float], None] | None:
        if self._bar is None:
            return None
        with self._lock:
            tid = self._bar.add_task(label, total=1.0)

        def update(t: float, end: float) -> None:
            with self._lock:
                self._bar.update(tid, completed=t, total=end)

        return update


# -- run -----------------------------------------------------------------------------------------
# The solver's kernels (about half of them) import nothing of the rest's, and the rest nothing of
# theirs: on a cold cache the solver's compile in a second process while this one compiles the
# others (perception's, the driver's, the recorder's, the mock scanner's and world's).
_SOLVER_KERNELS = ("companion.protection",)
_OTHER_KERNELS = (
    "companion.perception", "drivers.lms2xx.crc", "drivers.lms2xx.measured",
    "drivers.encoder.history", "companion.recording.recorder", "companion.recording.reader",
    "companion.recording.packed", "companion.autopilot.codec", "sitl_mock.world.world",
    "sitl_mock.lms291.sensor_model", "sitl_mock.lms291.optics",
)  # fmt: skip


def _cache_cold() -> bool:
    """Whether the solver's kernels have never been cached where numba caches them by default
    (next to their sources: a fresh clone or install). A cache elsewhere (NUMBA_CACHE_DIR) or
    one made with other sources (then stale) counts as warm: compiled in one process, as
    before."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return False
    pycache = Path(__file__).resolve().parents[1] / "protection" / "__pycache__"
    return not any(pycache.glob("horizontal.*.nbi"))


def _solver_kernels_elsewhere() -> subprocess.Popen[bytes] | None:
    """A second process compiling the solver's kernels into the cache, when that can help (a
    cold cache, two cores or more); None otherwise or when it cannot start."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    if (cores or 1) < 2 or not _cache_cold():
        return None
    code = "; ".join(f"import {name}" for name in _SOLVER_KERNELS)
    try:
        return subprocess.Popen([sys.executable, "-c", code])
    except OSError:
        return None  # (compiled here then)


def compile_kernels() -> float:
    """Compile (or load from the cache) every kernel the flights use, here, before any daemon or
    simulator process starts: on a fresh install each process would otherwise compile them
    itself, all at the same time (and a daemon could outlast its READY timeout). `make test`
    calls it too, before its test processes start. On a cold cache with two cores, the solver's
    kernels compile in a second process meanwhile (~half the time); whatever it did not cache
    (it failed, say) is compiled here after it. Returns the seconds."""
    t0 = time.monotonic()
    helper = _solver_kernels_elsewhere()
    if helper is not None:
        for name in _OTHER_KERNELS:
            importlib.import_module(name)
        helper.wait()
    import companion.daemon.service  # noqa: F401  (perception and solver kernels)
    import sitl_mock.simulator  # noqa: F401  (the mock scanner's kernels)

    took = time.monotonic() - t0
    # Loading them from the cache takes ~1.3 s, over 2 s on a loaded machine; compiling takes a
    # minute. Said only then: "compiled the kernels in 2.3 s" after a cache load was not true.
    if took > 10.0:
        print(
            f"compiled the kernels in {took:.1f} s (once: later runs load them from the cache)"
            + (", two processes" if helper is not None else ""),
            file=sys.stderr,
        )
    return took


def _check_suite_options(args: argparse.Namespace) -> None:
    """--suite flies every scenario of its folder with and without protection, and prints a
    table: the options of a single flight would be ignored there, so they are refused, as
    --jobs is without --suite (a user review found them ignored without a word)."""
    if args.suite is None:
        if args.jobs is not None:
            raise ConfigError("--jobs sets the processes of --suite: give --suite DIR too")
        return
    given = [
        opt
        for opt, value in (
            ("a scenario", args.scenario or args.scenario_opt),
            ("--plot", args.plot),
            ("--no-protect", args.no_protect),
            ("--compare", args.compare),
        )
        if value
    ]
    if given:
        raise ConfigError(
            f"--suite flies every scenario in {args.suite} with and without protection: "
            f"{', '.join(given)} cannot go with it"
        )


UNSAFE_3D_NOTE = (
    "--escapes 3d with only fixed scanners: they cannot observe obstacle heights, and a 3D "
    "escape that climbs or descends leaves their plane (crossing collides so); `selfprotect "
    "run` refuses it in protect mode unless allow_3d_escapes_with_fixed_scanners = true"
)


def run(args: argparse.Namespace) -> int:
    name = args.scenario_opt or args.scenario or "head_on"
    if args.jobs is not None and args.jobs < 1:
        raise ConfigError(f"--jobs must be >= 1, got {args.jobs}")
    _check_suite_options(args)
    if args.fast and args.autopilot_backend != "pymavlink":
        raise ConfigError(
            "--fast runs the pymavlink backend over in-memory pipes; "
            "--autopilot-backend mavsdk needs real time (MAVSDK opens its own UDP)"
        )
    if args.duration is not None and not (0 < args.duration < math.inf):
        raise ConfigError(f"--duration must be a number of seconds > 0, got {args.duration}")
    if args.workdir is not None:
        # before the kernels' minute of compiling, as the scenario below
        make_workdir(args.workdir)
    if args.suite is not None:
        if not args.suite.is_dir():
            raise ConfigError(f"--suite {args.suite}: not a directory (give the folder of *.toml)")
        if args.escapes == "3d":
            print(f"selfprotect sim: warning: {UNSAFE_3D_NOTE}", file=sys.stderr)
    else:
        from sitl_mock.scenario import load_scenario

        # Before the kernels: on a fresh clone they take a minute to compile, and a typo in the
        # scenario should not cost that minute to be reported.
        scenario = load_scenario(name)
        if args.escapes == "3d" and all(sc.nod is None for sc in scenario.scanners):
            # (the daemon's own warning goes to its log, unseen here without -v)
            print(f"selfprotect sim: warning: {UNSAFE_3D_NOTE}", file=sys.stderr)
    if int(getattr(args, "verbose", 0)) == 0:
        # --fast runs the daemon in this process: its flight log belongs in the recording and
        # -v, not between the progress bar and the summary.
        for logger in ("companion", "drivers", "sitl_mock"):
            logging.getLogger(logger).setLevel(logging.ERROR)
    tmp: tempfile.TemporaryDirectory[str] | None = None
    if args.workdir is None:
        tmp = tempfile.TemporaryDirectory(prefix="selfprotect-sim-")
        base = Path(tmp.name)
    else:
        base = args.workdir
    kw: dict[str, Any] = {
        "fast": args.fast, "autopilot": args.autopilot, "duration_s": args.duration,
        "pty": args.pty, "backend": args.autopilot_backend, "escapes": args.escapes,
    }  # fmt: skip
    try:
        compile_kernels()
        if args.suite is not None:
            return _run_suite(args, base, kw)
        compare = args.compare or (args.plot is not None and not args.no_protect)
        ways = [True, False] if compare else [not args.no_protect]
        with _Progress(not args.no_progress and not args.json) as bar:
            if args.fast or len(ways) == 1:
                outcomes = [
                    fly(name, protect=p, workdir=base / ("protected" if p else "unprotected"),
                        progress=bar.task("with" if p else "without"), **kw)
                    for p in ways
                ]  # fmt: skip
            else:
                # Real time: both flights side by side (their own ports and folders).
                with concurrent.futures.ThreadPoolExecutor(len(ways)) as pool:
                    futures = [
                        pool.submit(fly, name, protect=p,
                                    workdir=base / ("protected" if p else "unprotected"),
                                    progress=bar.task("with" if p else "without"), **kw)
                        for p in ways
                    ]  # fmt: skip
                    outcomes = [f.result() for f in futures]
        if args.plot is not None:
            from companion.daemon.sim_plot import plot_outcomes

            plot_file = plot_outcomes(outcomes, args.plot)
        if tmp is not None:
            for o in outcomes:
                o.recording = None  # in a temporary folder, removed below: not kept
        if args.json:
            if len(outcomes) == 1:
                doc: dict[str, Any] = outcomes[0].to_json()
            else:
                doc = {"scenario": outcomes[0].scenario, "protected": outcomes[0].to_json(),
                       "unprotected": outcomes[1].to_json()}  # fmt: skip
            print(json.dumps(doc, indent=1))
        else:
            _print_outcomes(outcomes)
            if args.plot is not None:
                print(f"plot: {plot_file}")  # (matplotlib adds .png to a name without one)
            if args.workdir is not None:
                print(f"files: {base}")
        protected = [o for o in outcomes if o.protect]
        return 1 if any(o.daemon_exit not in (0, None) for o in protected) else 0
    finally:
        if tmp is not None:
            tmp.cleanup()


def _avoided(r: dict[str, Any]) -> bool:
    return bool(r.get("unprotected", {}).get("collision")) and not r.get("protected", {}).get(
        "collision", True
    )


def _smallest(results: Sequence[dict[str, Any]]) -> float | None:
    """The smallest separation (m) of the flights with protection that gave one."""
    seps = [r.get("protected", {}).get("min_separation_m") for r in results]
    numbers = [float(x) for x in seps if isinstance(x, int | float)]
    return min(numbers) if numbers else None


def _by_family(results: Sequence[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Counts by family for the scenarios named FAMILY-NNN (as ``selfprotect encounters``
    names them); empty when none is."""
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in results:
        m = re.fullmatch(r"(.+)-\d+", Path(str(r["scenario"])).stem)
        if m:
            groups.setdefault(m.group(1), []).append(r)
    return {
        family: {
            "scenarios": len(rs),
            "collisions_without_protection": sum(
                1 for r in rs if r.get("unprotected", {}).get("collision")
            ),
            "avoided": sum(1 for r in rs if _avoided(r)),
            "collisions_with_protection": sum(
                1 for r in rs if r.get("protected", {}).get("collision")
            ),
            "min_separation_with_protection_m": _smallest(rs),
        }
        for family, rs in sorted(groups.items())
    }


def _run_suite(args: argparse.Namespace, base: Path, kw: dict[str, Any]) -> int:
    folder: Path = args.suite
    files = sorted(folder.glob("*.toml"))
    if not files:
        raise ConfigError(f"--suite {folder}: no *.toml scenario files there")
    results: list[dict[str, Any]] = []
    jobs = args.jobs if args.jobs is not None else SUITE_JOBS
    with concurrent.futures.ProcessPoolExecutor(max_workers=jobs) as pool:
        futures = {pool.submit(_fly_pair, str(f), base / f.stem, **kw): f for f in files}
        for fut in concurrent.futures.as_completed(futures):
            results.append(fut.result())
    if args.workdir is None:  # the flights' folders are temporary: their recordings are gone
        for r in results:
            for side in ("protected", "unprotected"):
                if "recording" in r[side]:
                    r[side]["recording"] = None
    results.sort(key=lambda r: str(r["scenario"]))

    def cell(r: dict[str, Any], side: str, key: str) -> str:
        o = r.get(side, {})
        if "error" in o:
            return "error"
        v = o.get(key)
        if isinstance(v, bool):
            return "YES" if v else "no"
        if isinstance(v, float):
            return f"{v:.2f}"
        return "-" if v is None else str(v)

    rows = [
        (Path(r["scenario"]).stem, cell(r, "protected", "autopilot"),
         cell(r, "unprotected", "collision"), cell(r, "protected", "collision"),
         cell(r, "unprotected", "min_separation_m"), cell(r, "protected", "min_separation_m"),
         cell(r, "protected", "first_activation_s"), cell(r, "protected", "max_accel_m_s2"),
         cell(r, "protected", "path_deviation_m"))
        for r in results
    ]  # fmt: skip
    header = ("scenario", "autopilot", "collision off", "collision on", "min sep off [m]",
              "min sep on [m]", "start [s]", "max |a| [m/s2]", "deviation [m]")  # fmt: skip
    summary = {
        "suite": str(folder),
        "fast": bool(kw.get("fast")),
        "scenarios": results,
        "collisions_without_protection": sum(
            1 for r in results if r.get("unprotected", {}).get("collision")
        ),
        "avoided": sum(1 for r in results if _avoided(r)),
        "collisions_with_protection": sum(
            1 for r in results if r.get("protected", {}).get("collision")
        ),
        "errors": sum(1 for r in results for s in ("protected", "unprotected") if "error" in r[s]),
        "min_separation_with_protection_m": _smallest(results),
    }  # fmt: skip
    families = _by_family(results)
    if families:
        summary["by_family"] = families
    if args.json:
        print(json.dumps(summary, indent=1))
    else:
        _print_table(
            rows, header, title=f"suite {folder} ({'fast' if kw.get('fast') else 'real time'})"
        )
        print(json.dumps({k: v for k, v in summary.items() if k != "scenarios"}))
    # A cell that says "error" is no help without the error itself.
    for r in results:
        for side in ("protected", "unprotected"):
            if "error" in r[side]:
                print(f"{r['scenario']} ({side}): {r[side]['error']}", file=sys.stderr)
    return 1 if summary["errors"] else 0
