"""Entry point of the `selfprotect` command.

Each subcommand lives in its own module under ``companion.cli`` and exposes::

    HELP: str                                   # one line for `selfprotect --help`
    def add_arguments(parser: argparse.ArgumentParser) -> None
    def run(args: argparse.Namespace) -> int    # the process exit code

Modules are imported only when their subcommand is used (as python-can imports a backend only
when asked), so `selfprotect solve` does not pay for pymavlink or mavsdk.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import signal
import sys
from collections.abc import Sequence
from types import ModuleType

from companion import __version__
from companion.errors import SelfProtectError

# subcommand -> (module, one-line help shown even before the module is imported)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "run": ("companion.cli.run_cmd", "run the self-protection service (the daemon)"),
    "sim": ("companion.cli.sim_cmd", "fly a scenario: simulator and daemon as separate processes"),
    "replay": ("companion.cli.replay_cmd", "feed a recording back through the same code"),
    "scan": ("companion.cli.scan_cmd", "initialise an LMS2xx and print its scans"),
    "solve": ("companion.cli.solve_cmd", "solve encounters given as JSON lines on stdin"),
    "encounters": (
        "companion.cli.encounters_cmd",
        "write random collision-course scenarios for `sim --suite`",
    ),
    "mock-scanner": ("companion.cli.mock_scanner_cmd", "run the mock LMS291 (TCP and/or pty)"),
    "mock-vehicle": ("companion.cli.mock_vehicle_cmd", "run the mock PX4/ArduPilot vehicle"),
}


def _load(name: str) -> ModuleType:
    module_name, _ = SUBCOMMANDS[name]
    return importlib.import_module(module_name)


def build_parser(argv: Sequence[str]) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="selfprotect",
        description="Self-protection for flying robots (SICK LMS291 + PX4/ArduPilot over MAVLink).",
    )
    parser.add_argument("--version", action="version", version=f"selfprotect {__version__}")
    parser.add_argument(
        "-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    # Only the chosen subcommand's module is imported; the others get a stub parser with help.
    chosen = next((a for a in argv if a in SUBCOMMANDS), None)
    for name, (_, help_text) in SUBCOMMANDS.items():
        if name == chosen:
            module = _load(name)
            p = sub.add_parser(
                name,
                help=getattr(module, "HELP", help_text),
                description=getattr(module, "HELP", help_text),
            )
            module.add_arguments(p)
        else:
            sub.add_parser(name, help=help_text)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    try:
        try:
            code = _main(argv)
        finally:
            sys.stdout.flush()  # here, not at exit: a closed pipe is caught below
        return code
    except BrokenPipeError:
        # the reader went away (`selfprotect replay run.mcap | head`): stop quietly, as cat
        # does, with SIGPIPE's status; stdout goes to /dev/null so that the interpreter's final
        # flush does not fail again
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 128 + signal.SIGPIPE


def _main(argv: Sequence[str] | None) -> int:
    args_list = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(args_list)
    args = parser.parse_args(args_list)
    level = logging.WARNING - 10 * min(int(args.verbose), 2)
    logging.basicConfig(
        level=level, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr
    )
    if args.command is None:
        parser.print_help()
        return 2
    try:
        code: int = _load(args.command).run(args)
    except SelfProtectError as exc:
        print(f"selfprotect {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        return 130
    return code  # (a closed stdout pipe: main)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
