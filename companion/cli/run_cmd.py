"""`selfprotect run`: the self-protection service (the daemon)."""

from __future__ import annotations

import argparse
import asyncio
import logging
import signal
import sys
from collections.abc import Callable
from types import FrameType
from typing import TYPE_CHECKING

from companion.config import (
    Config,
    apply_overrides,
    escapes_warning,
    load_config,
    resolved_escapes,
)
from companion.errors import ConfigError, StartConfigError

if TYPE_CHECKING:
    from companion.daemon.service import Service

HELP = "run the self-protection service (the daemon)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", metavar="FILE", help="the TOML configuration file")
    parser.add_argument("--mode", choices=("monitor", "protect"), help="override mode")
    parser.add_argument(
        "--autopilot-url",
        metavar="URL",
        help="udpin:HOST:PORT | udpout:HOST:PORT | tcp:HOST:PORT | serial:DEV:BAUD",
    )
    parser.add_argument("--autopilot-backend", choices=("pymavlink", "mavsdk"))
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--scanner-port", metavar="DEV", help="the first scanner's serial device")
    group.add_argument("--scanner-tcp", metavar="HOST:PORT", help="the first scanner over TCP")
    parser.add_argument(
        "--scanner-baud",
        type=int,
        metavar="N",
        help="the first scanner's current baud rate (default: search)",
    )
    parser.add_argument(
        "--encoder-interface",
        choices=("socketcan", "udp_multicast", "virtual"),
        help="python-can interface of the tilt encoder",
    )
    parser.add_argument("--encoder-channel", metavar="CH", help="CAN channel of the tilt encoder")
    # one of them (README: --record-dir DIR | --record-file FILE | --no-record): together, the
    # file silently won over --no-record
    record = parser.add_mutually_exclusive_group()
    record.add_argument("--record-dir", metavar="DIR", help="write recordings here")
    record.add_argument("--record-file", metavar="FILE", help="record to exactly this file")
    record.add_argument("--no-record", action="store_true", help="do not record")
    parser.add_argument(
        "--check", action="store_true", help="validate the configuration, print a summary and exit"
    )


def _configured(args: argparse.Namespace) -> Config:
    """The file, the command line's overrides and every pure stage built once: what the start
    needs of the configuration, checked (ConfigError naming the key)."""
    if args.config is None and args.scanner_port is None and args.scanner_tcp is None:
        raise ConfigError(
            "no configuration: give --config FILE (deploy/selfprotect.toml is the annotated "
            "example), or at least --scanner-port DEV or --scanner-tcp HOST:PORT"
        )
    config = apply_overrides(
        load_config(args.config),
        mode=args.mode,
        autopilot_url=args.autopilot_url,
        autopilot_backend=args.autopilot_backend,
        scanner_port=args.scanner_port,
        scanner_tcp=args.scanner_tcp,
        scanner_baud=args.scanner_baud,
        encoder_interface=args.encoder_interface,
        encoder_channel=args.encoder_channel,
        record_dir=args.record_dir,
        no_record=args.no_record,
    )
    from companion.daemon.service import validate_stages

    validate_stages(config)
    return config


def run(args: argparse.Namespace) -> int:
    try:
        config = _configured(args)
    except ConfigError as exc:
        # (status 78, EX_CONFIG: the unit's RestartPreventExitStatus does not restart a start
        # that the same configuration will stop again)
        raise StartConfigError(str(exc)) from exc
    from companion.autopilot.transports import describe_url
    from companion.daemon.service import Service, device_warnings

    if args.check:
        for warning in device_warnings(config):
            print(f"selfprotect run: warning: {warning}", file=sys.stderr)
        scanners = ", ".join(f"{s.name}@{s.endpoint()}" for s in config.scanner)
        url = config.autopilot.url
        escapes, why = resolved_escapes(config)
        print(
            f"configuration OK: mode {config.mode}, autopilot {url} ({describe_url(url)}), "
            f"scanners {scanners}, escapes {escapes} ({why})"
        )
        unsafe = escapes_warning(config)
        if unsafe is not None:
            print(f"warning: {unsafe}", file=sys.stderr)
        return 0
    from companion.daemon.sdnotify import setup_logging

    level = {
        "debug": logging.DEBUG,
        "info": logging.INFO,
        "warning": logging.WARNING,
        "error": logging.ERROR,
    }[config.log_level]
    if int(getattr(args, "verbose", 0)) > 0:
        level = min(level, logging.WARNING - 10 * min(int(args.verbose), 2))
    setup_logging(level)
    return run_service(Service(config, record_file=args.record_file))


def run_service(service: Service) -> int:
    """Run the service in this process, as `selfprotect run` does, and return its exit code.

    A second SIGTERM/SIGINT must not turn a clean stop (0) into death by signal (143/130):
    outside the service's own handlers :func:`late_signal_handler` takes them, and once the
    service has returned both are ignored. Python's finalization puts SIG_DFL back in place of
    a handler written in Python (not of SIG_IGN), so a signal arriving while the interpreter
    shuts down would otherwise kill the process. (Blocking them would not do: the mask is the
    main thread's, and a signal to the process goes to any thread that does not block it.)
    """
    handler = late_signal_handler(service)
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, handler)
    try:
        return asyncio.run(service.run())
    finally:
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, signal.SIG_IGN)


def late_signal_handler(service: Service) -> Callable[[int, FrameType | None], None]:
    """SIGTERM/SIGINT outside the service's own handlers (before its loop runs, and after it
    has stopped, while the process exits): before a stop, exit as the signal would (128 + its
    number); once stopping, a second signal is logged and changes nothing, so the stop's exit
    code (0) stands."""

    def handler(signum: int, _frame: FrameType | None) -> None:
        name = signal.Signals(signum).name
        if not service.stopping:
            raise SystemExit(128 + signum)
        logging.getLogger("companion.daemon.service").warning(
            "%s: already stopping (%s)", name, service.stop_reason
        )

    return handler
