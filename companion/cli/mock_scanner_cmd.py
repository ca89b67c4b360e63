"""`selfprotect mock-scanner`: a mock SICK LMS291 on TCP and/or a pty, ranges from a scenario."""

from __future__ import annotations

import argparse
import asyncio
import sys

from companion.cli.argtypes import positive_seconds
from companion.errors import ConfigError

HELP = "run the mock LMS291 (TCP and/or pty), ranges ray-cast in a scenario's world"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--tcp",
        metavar="HOST:PORT",
        help="serve on TCP, like a serial-to-Ethernet converter (port 0 = any free port; "
        "the default when neither --tcp nor --pty is given: 127.0.0.1:0)",
    )
    parser.add_argument(
        "--pty",
        metavar="PATH",
        help="serve on a pty and make PATH a symlink to its slave (e.g. /tmp/lms291-mock)",
    )
    parser.add_argument(
        "--world",
        metavar="FILE",
        default="head_on",
        help="scenario TOML (a path or a built-in name; default: head_on)",
    )
    parser.add_argument("--scanner", metavar="NAME", help="which [[scanner]] (default: the first)")
    parser.add_argument(
        "--static", action="store_true", help="the vehicle hovers at its start instead of cruising"
    )
    parser.add_argument(
        "--faults",
        metavar="SPEC",
        default="",
        help="fault injection, e.g. crc=0.02,drop=0.01,nak=0.05,disconnect_after=5,"
        "disconnect_rate=0.1",
    )
    parser.add_argument("--seed", type=int, help="random seed (default: the scenario's)")
    parser.add_argument("--boot-delay", type=float, metavar="S", help="power-on delay in seconds")
    parser.add_argument(
        "--duration",
        type=positive_seconds,
        metavar="S",
        help="stop after S seconds (default: run until ^C)",
    )


def run(args: argparse.Namespace) -> int:
    # Imported here so `selfprotect --help` does not pay for numpy and the world.
    from sitl_mock.lms291.emulator import EmulatorConfig
    from sitl_mock.lms291.faults import parse_faults
    from sitl_mock.lms291.run import parse_host_port, run_mock_scanner
    from sitl_mock.scenario import load_scenario

    scenario = load_scenario(args.world)
    sc = scenario.scanner(args.scanner)
    config = None
    if args.boot_delay is not None:
        if args.boot_delay < 0:
            raise ConfigError(f"--boot-delay must be >= 0, got {args.boot_delay}")
        config = EmulatorConfig(
            angle_deg=sc.angle_deg,
            resolution_cdeg=round(sc.resolution_deg * 100),
            unit=sc.unit,
            boot_delay_s=args.boot_delay,
        )
    if args.seed is not None and args.seed < 0:
        raise ConfigError(f"--seed must be >= 0, got {args.seed}")

    def announce(line: str) -> None:
        print(line, flush=True)

    endpoints = asyncio.run(
        run_mock_scanner(
            scenario,
            tcp=parse_host_port(args.tcp) if args.tcp else None,
            pty=args.pty,
            scanner=args.scanner,
            faults=parse_faults(args.faults),
            seed=args.seed,
            static=args.static,
            config=config,
            duration_s=args.duration,
            announce=announce,
        )
    )
    for e in endpoints:
        s = e.emulator.stats
        print(
            f"{e.endpoint}: {s.requests} requests, {s.telegrams_sent} telegrams "
            f"({s.scans_sent} streamed scans, {s.scans_skipped} skipped), "
            "faults " + _counts(e.emulator.faults.counters),
            file=sys.stderr,
        )
    return 0


def _counts(counters: object) -> str:
    """``crc_corrupted=0, bytes_dropped=1, ...``: the summary a user reads, not a repr."""
    import dataclasses

    if not dataclasses.is_dataclass(counters):
        return str(counters)
    return ", ".join(f"{f.name}={getattr(counters, f.name)}" for f in dataclasses.fields(counters))
