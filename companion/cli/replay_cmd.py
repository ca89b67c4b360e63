"""`selfprotect replay`: feed a recording back through the same driver, perception and solver."""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from companion import __version__
from companion.errors import ConfigError, RecordingError

if TYPE_CHECKING:
    from companion.recording.reader import Recording

HELP = "feed a recording back through the same code and report its decisions, scan by scan"

# exit codes (README, "Recordings (MCAP) and `selfprotect replay`"); 1: an error (main)
EXIT_REPRODUCED = 0
EXIT_DIFFERS = 3
EXIT_NOTHING_COMPARED = 4  # no /decisions recorded: the replay's own decisions, unchecked
# the part before a damaged chunk reproduced, but the decisions after it were never compared
# (a killed run's cut end is not damage: nothing was recorded after it)
EXIT_DAMAGED = 5


EPILOG = f"""exit status:
  {EXIT_REPRODUCED}  every recorded decision reproduced
  {EXIT_DIFFERS}  some decisions differ from the recording (each line says which fields)
  {EXIT_NOTHING_COMPARED}  nothing compared: the recording has no /decisions
  {EXIT_DAMAGED}  the file is damaged: what came before the damage reproduced, the rest was
     never compared
  1  an error (an unreadable or unusable file, a bad option value)
  2  a usage error
  141  stdout closed early (replay FILE | head), as SIGPIPE"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    # (the exit statuses as written: a script's author reads them here, not in the README)
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = EPILOG
    parser.add_argument("file", type=Path, help="a recording (.mcap) or a MAVLink .tlog")
    pace = parser.add_mutually_exclusive_group()
    pace.add_argument(
        "--speed",
        type=float,
        default=None,
        metavar="X",
        help="replay at X times real time (default: as fast as possible)",
    )
    pace.add_argument("--fast", action="store_true", help="as fast as possible (the default)")
    parser.add_argument(
        "--config",
        type=Path,
        default=None,
        metavar="FILE",
        help="use this configuration instead of the recording's own",
    )
    parser.add_argument(
        "--tlog",
        type=Path,
        default=None,
        metavar="FILE.tlog",
        help="take the vehicle side (MAVLink in) from this telemetry log",
    )
    parser.add_argument(
        "--json", action="store_true", help="one JSON decision per line, then a JSON summary line"
    )
    parser.add_argument(
        "--plot",
        type=Path,
        default=None,
        metavar="FILE.png",
        help="plot the vehicle's track and the tracked obstacles",
    )
    parser.add_argument(
        "--jobs",
        type=int,
        choices=(1, 2),
        default=None,
        help="2: run perception ahead in a second process (the same decisions, on two cores); "
        "1: one process (default: 2 for an unpaced replay of 5 s or more on two cores or more)",
    )
    parser.add_argument("--quiet", action="store_true", help="only the summary")


def _line(d: dict[str, Any], rec: dict[str, Any] | None) -> str:
    acc = d.get("accel_ned_m_s2") or [0, 0, 0]
    differs = [] if rec is None else _differing(d, rec)
    same = "" if rec is None else f"  DIFFERS ({', '.join(differs)})" if differs else "  ="
    tracks = d.get("tracks") or []
    nearest = ""
    if tracks:
        p = tracks[0]["p_rel_ned_m"]
        rng = sum(float(c or 0.0) ** 2 for c in p) ** 0.5
        nearest = f" nearest {rng:5.1f} m"
    return (
        f"{d['time_s']:9.3f} s #{d['seq']:<5d} {d['scanner']:<6s} {d['status']:<7s} "
        f"tracks {len(tracks):2d}{nearest:<15s} "
        f"{'THREAT' if d['threat'] else 'clear ':6s} "
        f"a=[{acc[0]:+6.2f} {acc[1]:+6.2f} {acc[2]:+6.2f}] {d['command']:<9s}{same}"
    )


def _differing(a: dict[str, Any], b: dict[str, Any]) -> list[str]:
    """The compared fields (``comparable``) in which decision ``a`` differs from ``b``: what an
    analyst reads first (``seq``: a scan missing; ``accel_ned_m_s2``: the solver)."""
    from companion.daemon.pipeline import comparable

    ca, cb = comparable(a), comparable(b)
    return [k for k in ca if ca[k] != cb[k]]


def _replay_tlog(args: argparse.Namespace) -> int:
    from companion.recording.replay import summarise_tlog

    s = summarise_tlog(args.file)
    doc = {
        "file": str(args.file),
        "packets": s.packets,
        "duration_s": round(s.duration_s, 3),
        "poses": s.poses,
        "setpoints": s.setpoints,
        "modes": [[round(t, 3), m] for t, m in s.modes],
        "status_texts": [[round(t, 3), m] for t, m in s.status_texts],
    }
    if args.json:
        print(json.dumps(doc))
    else:
        print(
            f"{args.file}: {s.packets} packets over {s.duration_s:.1f} s, {s.poses} poses, "
            f"{s.setpoints} acceleration setpoints"
        )
        for t, m in s.modes:
            print(f"  {t:8.2f} s  mode {m}")
        for t, m in s.status_texts:
            print(f"  {t:8.2f} s  STATUSTEXT {m}")
    return 0


def _check_readable(path: Path) -> None:
    """The reader's error for a recording that cannot be opened (missing, a folder, no
    permission), without reading it."""
    try:
        with open(path, "rb"):
            pass
    except OSError as exc:
        raise RecordingError(f"cannot open recording {path}: {exc.strerror or exc}") from exc


def run(args: argparse.Namespace) -> int:
    if args.speed is not None and not (0 < args.speed < math.inf):
        raise ConfigError(
            f"--speed must be a number > 0 (leave it out: as fast as possible), got {args.speed}"
        )
    if args.file.suffix.lower() == ".tlog":
        return _replay_tlog(args)
    from companion.config import load_config

    # A mistyped path or config is said before the replay's machinery loads (its kernels: ~2 s)
    _check_readable(args.file)
    config = load_config(args.config) if args.config is not None else None
    from companion.recording import topics
    from companion.recording.replay import replayed

    if int(getattr(args, "verbose", 0)) == 0:
        # The replayed daemon's own warnings ("taking over") would read as if it were flying.
        for name in ("companion.daemon", "companion.autopilot", "companion.perception"):
            logging.getLogger(name).setLevel(logging.ERROR)

    out = sys.stdout

    def on_decision(d: dict[str, Any], rec: dict[str, Any] | None) -> None:
        if args.quiet:
            return
        if args.json:
            line = dict(d)
            if rec is not None:
                differs = _differing(d, rec)
                line["reproduced"] = not differs
                if differs:
                    line["differs"] = differs
            out.write(json.dumps(line) + "\n")
        else:
            out.write(_line(d, rec) + "\n")

    # (--quiet: no callback at all, so replay keeps each reproduced record as its bytes, not
    # decoded for a callback that would print nothing: what replay_file does)
    replayer, result = replayed(
        args.file,
        config=config,
        tlog=args.tlog,
        on_decision=None if args.quiet else on_decision,
        speed=args.speed,
        jobs=getattr(args, "jobs", None),
    )
    recorded_version = replayer.recording.metadata.get("selfprotect", {}).get("version")
    summary = {
        "file": str(args.file),
        "recorded_version": recorded_version,
        "replayed_version": __version__,
        "complete_file": result.complete_file,
        # the byte where a record could not be read (damage; the rest not replayed), else null
        "damaged_at_byte": replayer.recording.damaged_at_byte,
        "decisions": len(result.decisions),
        "recorded_decisions": len(result.recorded),
        "mismatches": len(result.mismatches),
        # null: not applicable (nothing recorded to compare with; "compared" says so)
        "reproduced": result.reproduced if result.compared else None,
        "compared": result.compared,
        "missing_topics": [] if result.compared else [topics.DECISIONS],
        "threats": sum(1 for d in result.decisions if d.get("threat")),
        "pipeline_errors": result.pipeline_errors,
        "errors_reproduced": result.errors_reproduced,
        "poses": "recorded" if result.poses_recorded else "from MAVLink",
        "duration_s": round(result.duration_s, 3),
        "wall_s": round(result.wall_s, 3),
        "speed_x": round(result.speed_x, 1) if result.wall_s > 0 else None,
        # 2: perception ran ahead in a second process (--jobs); its CPU seconds
        "processes": result.processes,
        "perception_process_cpu_s": None
        if result.ahead_cpu_s is None
        else round(result.ahead_cpu_s, 3),
        "vehicle_modes": [[round(t, 3), m] for t, m in result.vehicle_modes],
    }
    if args.plot is not None:
        _plot(result.decisions, args.plot)
    if args.json:
        print(json.dumps({"summary": summary}))
    else:
        verdict = (
            "reproduces the recorded decisions exactly" if result.reproduced
            else f"{len(result.mismatches)} decision(s) differ from the recording"
            if result.compared
            else f"the recording has no {topics.DECISIONS}: these are the replay's own "
            f"decisions, nothing was compared (exit {EXIT_NOTHING_COMPARED})"
        )  # fmt: skip
        print(
            f"{summary['decisions']} decisions over {result.duration_s:.1f} s in "
            f"{result.wall_s:.2f} s ({summary['speed_x']}x"
            + (", perception in a second process" if result.processes == 2 else "")
            + f"): {verdict}"
            + _incomplete(replayer.recording)
            + (
                ""
                if recorded_version in (None, __version__)
                else f" (recorded by selfprotect {recorded_version}, replayed by {__version__})"
            )
        )
    if not result.compared:
        return EXIT_NOTHING_COMPARED
    if not result.reproduced:
        return EXIT_DIFFERS
    return EXIT_DAMAGED if replayer.recording.damaged_at_byte is not None else EXIT_REPRODUCED


def _incomplete(recording: Recording) -> str:
    """What the summary line adds for a file not read to its end."""
    if recording.complete:
        return ""
    if recording.records_complete:
        return " (the file's closing magic is cut or wrong; every record was read)"
    at = recording.damaged_at_byte
    if at is None:
        return " (the file was cut short; read what was whole)"
    return (
        f" (the file is damaged at byte {at} of {recording.size_bytes}: only what came before "
        f"it was replayed, exit {EXIT_DAMAGED})"
    )


def _plot(decisions: Sequence[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    veh = [(d["time_s"], d["vehicle_ned_m"]) for d in decisions if d.get("vehicle_ned_m")]
    fig = plt.figure(figsize=(8, 6))
    ax = fig.add_subplot(projection="3d")
    if veh:
        xs = [v[1] for v in veh]
        ax.plot(
            [p[0] for p in xs],
            [p[1] for p in xs],
            [-p[2] for p in xs],
            color="tab:blue",
            lw=2,
            label="vehicle",
        )
    pts = []
    for d in decisions:
        v = d.get("vehicle_ned_m")
        if not v:
            continue
        for t in d.get("tracks", []):
            p = t["p_rel_ned_m"]
            pts.append((v[0] + p[0], v[1] + p[1], -(v[2] + p[2]), d["threat"]))
    if pts:
        ax.scatter(
            [p[0] for p in pts],
            [p[1] for p in pts],
            [p[2] for p in pts],
            s=4,
            c=["tab:red" if p[3] else "0.4" for p in pts],
            label="tracked obstacles",
        )
    ax.set_xlabel("north [m]")
    ax.set_ylabel("east [m]")
    ax.set_zlabel("up [m]")
    ax.set_title("replay: vehicle and tracks (red: threat)")
    ax.legend()
    fig.tight_layout()
    from companion.daemon.sim_plot import save_figure

    save_figure(plt, fig, Path(path))
