"""`selfprotect mock-vehicle`: the mock PX4/ArduPilot vehicle on UDP, in real time."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import signal
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import TextIO

from companion.cli.argtypes import positive_seconds
from companion.errors import ConfigError
from sitl_mock.autopilot.personality import PERSONALITIES
from sitl_mock.autopilot.record import MessageLog
from sitl_mock.autopilot.server import VehicleServer
from sitl_mock.autopilot.udp import EndpointSpec, parse_endpoint
from sitl_mock.autopilot.vehicle import MissionLeg, MockVehicle, SigningConfig, VehicleConfig

HELP = "run the mock PX4/ArduPilot vehicle (MAVLink 2 over UDP, PX4 SITL ports by default)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--autopilot",
        choices=sorted(PERSONALITIES),
        default=None,
        help="firmware personality (default: the scenario's, else px4)",
    )
    parser.add_argument("--system-id", type=int, default=1, help="MAVLink system id [1]")
    parser.add_argument(
        "--onboard",
        default="udpout:127.0.0.1:14540",
        help="onboard/API link: udpout:HOST:PORT or udpin:HOST:PORT, 'none' to disable "
        "[udpout:127.0.0.1:14540]",
    )
    parser.add_argument(
        "--gcs",
        default="udpout:127.0.0.1:14550",
        help="ground station link, same syntax, 'none' to disable [udpout:127.0.0.1:14550]",
    )
    parser.add_argument("--scenario", default=None, help="scenario TOML (path or built-in name)")
    parser.add_argument(
        "--record", type=Path, default=None, help="write every received message to FILE.jsonl"
    )
    parser.add_argument(
        "--armed-in-mission",
        action="store_true",
        help="start in the air, armed, flying the mission (as after takeoff)",
    )
    parser.add_argument(
        "--duration", type=positive_seconds, default=None, help="stop after this many seconds"
    )
    add_signing_arguments(parser)


def add_signing_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--signing-key-file",
        default=None,
        help="sign MAVLink 2 with this key (32 bytes or 64 hex digits) and require signatures",
    )
    parser.add_argument(
        "--allow-unsigned", action="store_true", help="with a key: accept unsigned messages too"
    )


def signing_from_args(args: argparse.Namespace) -> SigningConfig | None:
    """The signing setup the options ask for (the wall clock is read here, at the edge)."""
    if args.signing_key_file is None:
        if args.allow_unsigned:
            raise ConfigError("--allow-unsigned needs --signing-key-file")
        return None
    from companion.autopilot.settings import load_signing_key

    return SigningConfig(
        key=load_signing_key(args.signing_key_file),
        require_signed=not args.allow_unsigned,
        unix_time_s=time.time(),
    )


def _endpoints(args: argparse.Namespace) -> dict[str, EndpointSpec]:
    endpoints: dict[str, EndpointSpec] = {}
    for name, text in (("onboard", args.onboard), ("gcs", args.gcs)):
        if text and text.lower() != "none":
            endpoints[name] = parse_endpoint(text)
    if not endpoints:
        raise ConfigError("mock-vehicle: --onboard and --gcs are both 'none': no link to serve")
    return endpoints


def _config(args: argparse.Namespace) -> VehicleConfig:
    if not 1 <= args.system_id <= 255:
        raise ConfigError(f"--system-id must be 1-255, got {args.system_id}")
    if args.scenario is not None:
        from sitl_mock.autopilot.from_scenario import vehicle_config_from_scenario
        from sitl_mock.scenario import load_scenario

        return vehicle_config_from_scenario(
            load_scenario(args.scenario),
            autopilot=args.autopilot,
            system_id=args.system_id,
            armed_in_mission=args.armed_in_mission,
        )
    start = (0.0, 0.0, -10.0) if args.armed_in_mission else (0.0, 0.0, 0.0)
    return VehicleConfig(
        personality=PERSONALITIES[args.autopilot or "px4"],
        system_id=args.system_id,
        mission=(MissionLeg((5.0, 0.0, 0.0)),),
        armed_in_mission=args.armed_in_mission,
        start_position_ned_m=start,
    )


async def _serve(args: argparse.Namespace, sink: TextIO | None) -> int:
    config = replace(_config(args), signing=signing_from_args(args))
    vehicle = MockVehicle(config, message_log=MessageLog(sink=sink, max_records=100_000))
    server = VehicleServer(vehicle, _endpoints(args))
    await server.open()
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError):
            loop.add_signal_handler(sig, stop.set)
    for line in server.endpoint_lines():
        print(line, flush=True)
    print(json.dumps({"ready": True, "pid": os.getpid()}), flush=True)
    try:
        await server.run(stop, duration_s=args.duration)
    finally:
        server.close()
        vehicle.log.flush()
    return 0


def run(args: argparse.Namespace) -> int:
    if args.record is None:
        return asyncio.run(_serve(args, None))
    try:
        sink = args.record.open("w", encoding="utf-8", buffering=1)
    except OSError as exc:
        raise ConfigError(f"--record {args.record}: cannot write ({exc})") from exc
    with sink:
        code = asyncio.run(_serve(args, sink))
    print(f"recorded messages to {args.record}", file=sys.stderr)
    return code
