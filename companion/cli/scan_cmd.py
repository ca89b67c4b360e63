"""`selfprotect scan`: initialise an LMS2xx and print its scans (a bench and cabling check).

    selfprotect scan --port /dev/ttyUSB0 [--baud 9600] [--target-baud 38400] [--count 10]
    selfprotect scan --tcp 192.168.0.10:4001 --count 3 --json

Human output is one summary line per scan; ``--json`` prints one JSON object per line (stdout
only carries scans; what initialisation found goes to stderr).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import sys
from typing import Any, Literal, cast

import numpy as np

from companion.cli.argtypes import non_negative_seconds, positive_seconds
from companion.errors import ConfigError
from drivers.lms2xx.client import Lms2xxClient, SensorInfo
from drivers.lms2xx.client_options import Lms2xxOptions
from drivers.lms2xx.constants import MEASURING_MODES
from drivers.lms2xx.scan import Scan, SpecialValue
from drivers.lms2xx.transport import (
    SUPPORTED_BAUDS,
    Lms2xxTransport,
    SerialTransport,
    TcpTransport,
    parse_host_port,
)

HELP = "initialise an LMS2xx (serial or TCP converter) and print its scans"

_RESOLUTIONS_CDEG = {"0.25": 25, "0.5": 50, "1": 100}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    where = parser.add_mutually_exclusive_group(required=True)
    where.add_argument("--port", metavar="DEV", help="serial device, e.g. /dev/ttyUSB0")
    where.add_argument(
        "--tcp", metavar="HOST:PORT", help="serial-to-Ethernet converter (or the mock scanner)"
    )
    parser.add_argument(
        "--baud",
        type=int,
        choices=SUPPORTED_BAUDS,
        help="the scanner's current rate, if known (default: try all four)",
    )
    parser.add_argument(
        "--target-baud",
        type=int,
        choices=SUPPORTED_BAUDS,
        help="rate to stream at (serial default 38400; TCP: only when given, the converter "
        "must follow)",
    )
    parser.add_argument(
        "--count", type=int, default=0, metavar="N", help="stop after N scans (0: until Ctrl-C)"
    )
    parser.add_argument("--json", action="store_true", help="one JSON object per scan and line")
    parser.add_argument(
        "--unit", choices=("mm", "cm"), help="measured-value unit (default: keep the scanner's)"
    )
    parser.add_argument(
        "--measuring-mode",
        type=_measuring_mode,
        metavar="MODE",
        help="configuration block D to write if the scanner has another, e.g. 0x00 (default: "
        "keep the scanner's)",
    )
    parser.add_argument(
        "--resolution", choices=tuple(_RESOLUTIONS_CDEG), default="0.5", help="degrees"
    )
    parser.add_argument("--angle", type=int, choices=(100, 180), default=180, help="degrees")
    parser.add_argument(
        "--timeout",
        type=positive_seconds,
        default=None,
        metavar="S",
        help="seconds without a scan before reconnecting (default: from the baud rate)",
    )
    parser.add_argument(
        "--host-latency",
        type=non_negative_seconds,
        default=0.05,
        metavar="S",
        help="slack added to every protocol timeout for a busy host or a USB adapter [0.05]",
    )


def _measuring_mode(text: str) -> int:
    """An LMS2xx measuring mode (00h..06h, 0Fh, 3Fh), decimal or 0x-prefixed."""
    try:
        mode = int(text, 0)
    except ValueError:
        mode = -1
    if mode not in MEASURING_MODES:
        modes = ", ".join(f"0x{m:02X}" for m in MEASURING_MODES)
        raise argparse.ArgumentTypeError(f"{text!r} is not an LMS2xx measuring mode ({modes})")
    return mode


def _options(args: argparse.Namespace) -> Lms2xxOptions:
    tcp = args.tcp is not None
    target = args.target_baud if (tcp or args.target_baud is not None) else 38400
    if args.count < 0:
        raise ConfigError("--count must be >= 0")
    return Lms2xxOptions(
        baud=args.baud,
        target_baud=target,
        angle_deg=args.angle,
        resolution_cdeg=_RESOLUTIONS_CDEG[args.resolution],
        unit=cast(Literal["mm", "cm"] | None, args.unit),
        measuring_mode=args.measuring_mode,
        tcp_baud_policy="send" if tcp and args.target_baud is not None else "skip",
        scan_timeout_s=args.timeout,
        host_latency_s=args.host_latency,
    )


def _transport(args: argparse.Namespace) -> Lms2xxTransport:
    if args.tcp is not None:
        host, port = parse_host_port(args.tcp)
        return TcpTransport(host, port)
    return SerialTransport(args.port, args.baud or 9600)


def scan_to_json(scan: Scan) -> dict[str, Any]:
    """The JSON form of one scan (also what tests and tools read back)."""
    valid = scan.valid
    ranges: list[float | None] = [
        float(r) if ok else None
        for r, ok in zip(scan.ranges_m.tolist(), valid.tolist(), strict=True)
    ]
    codes: list[str | None] = [
        None if c == SpecialValue.MEASURED else SpecialValue(c).name for c in scan.codes.tolist()
    ]
    return {
        "received_s": scan.received_s,
        "unit": scan.unit,
        "status": scan.status,
        "n": int(scan.ranges_m.shape[0]),
        "partial_scan": scan.partial_scan,
        "interlaced": scan.interlaced,
        "scan_index": scan.scan_index,
        "telegram_index": scan.telegram_index,
        "angles_deg": [round(a, 4) for a in np.rad2deg(scan.angles_rad).tolist()],
        "ranges_m": ranges,
        "codes": codes,
    }


def scan_summary(index: int, scan: Scan) -> str:
    """One human line: count, valid share, nearest return and where."""
    valid = scan.valid
    n = int(scan.ranges_m.shape[0])
    n_valid = int(valid.sum())
    head = f"scan {index:5d}  t={scan.received_s:.3f} s  {n} values  {scan.unit}"
    if n_valid:
        ranges = np.where(valid, scan.ranges_m, np.inf)
        i = int(np.argmin(ranges))
        near = f"nearest {ranges[i]:.3f} m at {math.degrees(scan.angles_rad[i]):.2f} deg"
        far = f"farthest {float(np.nanmax(scan.ranges_m)):.3f} m"
    else:
        near, far = "no valid return", ""
    return f"{head}  valid {n_valid}/{n}  {near}  {far}  status 0x{scan.status:02X}".rstrip()


def _describe(info: SensorInfo, where: str) -> str:
    found = f"found at {info.found_baud} baud, " if info.found_baud else ""
    return (
        f"{where}: {info.device_type}; {found}streaming at {info.baud or 'the line rate'} baud, "
        f"{info.angle_deg} deg / {info.resolution_cdeg / 100:g} deg, unit {info.unit}, "
        f"measuring mode {info.measuring_mode:02X}h"
        + (" (configuration written)" if info.config_written else "")
    )


async def _scan(args: argparse.Namespace) -> int:
    transport = _transport(args)
    options = _options(args)
    async with Lms2xxClient(transport, options) as client:
        if client.info is not None:
            print(_describe(client.info, transport.description), file=sys.stderr)
        printed = 0
        async with contextlib.aclosing(client.scans()) as scans:
            async for scan in scans:
                printed += 1
                if args.json:
                    print(json.dumps(scan_to_json(scan)), flush=True)
                else:
                    print(scan_summary(printed, scan), flush=True)
                if args.count and printed >= args.count:
                    break
        h = client.health
        print(
            f"{printed} scans; crc failures {h.crc_failures}, discarded bytes "
            f"{h.discarded_bytes}, reconnects {h.reconnects}, naks {h.naks}",
            file=sys.stderr,
        )
    return 0


def run(args: argparse.Namespace) -> int:
    return asyncio.run(_scan(args))
