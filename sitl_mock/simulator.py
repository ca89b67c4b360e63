"""The one-process SITL: mock vehicle, mock LMS291(s) and mount encoder on one world, one clock.

:class:`Simulation` is the sans-I/O core: ``step(dt_s)`` advances the vehicle, the encoder
frames and the truth; the scanners see the world from where the vehicle is
(``vehicle.pose_at(t)`` through each scanner's mount), and the encoder publishes the tilt of the
same ``SweepProfile`` the scanner uses, at the same times. In-memory byte pipes
(``mavlink_write``/``mavlink_read``, ``scanner_write``/``scanner_read``) let a caller run
vehicle + scanner + daemon in one process on a simulated clock (``selfprotect sim --fast``).

:func:`run_realtime` serves the same core on real sockets (MAVLink UDP, scanner TCP and/or pty,
CAN frames on a python-can bus) in real time; ``python -m sitl_mock.simulator`` is its CLI::

    python -m sitl_mock.simulator --scenario head_on \\
        --mavlink udpout:127.0.0.1:14540 [--gcs udpout:127.0.0.1:14550] \\
        [--scanner-tcp 127.0.0.1:0] [--scanner-pty /tmp/lms291-sim] \\
        [--can-interface udp_multicast --can-channel 239.74.163.2 [--can-port 43113]] \\
        [--truth-out truth.json] [--record mavlink_rx.jsonl] [--duration 14] [--fast] \\
        [--signing-key-file KEY [--allow-unsigned]]

Once ready it prints one JSON object per line: ``{"endpoint": "mavlink", ...}`` (as
``selfprotect mock-vehicle``), ``{"endpoint": "scanner", "scanner": "front", "kind": "tcp",
"address": "127.0.0.1:40123"}`` or ``... "kind": "pty", "path": "/tmp/lms291-sim"}``,
``{"endpoint": "can", "interface": ..., "channel": ..., "rate_hz": ...}``, then
``{"ready": true, "pid": N, "held": false}``, then ``{"started": true, "t0_monotonic": T}`` when
the scenario clock starts (T is ``time.monotonic()`` at scenario time 0: CLOCK_MONOTONIC is one
clock for every process of the machine); at the end ``{"truth": PATH, "collision": ..., ...}``.

``--hold`` opens every endpoint but keeps the scenario clock at 0 until SIGUSR1: a parent starts
its companion first and releases the world once the companion is up, as a SITL's world waits
paused. While held the world does not move and nothing is sent (no heartbeat, no scan); a host's
bytes are read and answered at time 0, a connecting scanner host is accepted. Not released
within ``--hold-timeout`` seconds (120), it exits with status 1.
It stops after the scenario's ``duration_s`` (or ``--duration``), or on SIGTERM/SIGINT, and
writes the truth summary either way. ``--fast`` flies the scenario without any endpoint, as fast
as the CPU allows (the vehicle alone, without a companion: the "no protection" baseline).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import math
import os
import signal
import sys
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any, TextIO

import can

from companion.errors import ConfigError, SelfProtectError
from drivers.encoder.profile import SweepProfile
from sitl_mock.autopilot.from_scenario import vehicle_config_from_scenario
from sitl_mock.autopilot.record import MessageLog
from sitl_mock.autopilot.server import VehicleServer
from sitl_mock.autopilot.udp import EndpointSpec, parse_endpoint
from sitl_mock.autopilot.vehicle import MockVehicle, SigningConfig
from sitl_mock.lms291.emulator import Lms291Emulator
from sitl_mock.lms291.factory import emulator_for_scenario
from sitl_mock.lms291.faults import FaultConfig
from sitl_mock.mount_encoder import MountEncoderSender
from sitl_mock.scenario import Scenario, load_scenario
from sitl_mock.sim_truth import TruthTracker, write_truth

log = logging.getLogger(__name__)

DEFAULT_STEP_S = 0.01
DEFAULT_ENCODER_RATE_HZ = 200.0


class Simulation:
    """One scenario flown by the mock vehicle, seen by the mock scanners (sans-I/O)."""

    def __init__(
        self,
        scenario: Scenario,
        *,
        autopilot: str | None = None,
        system_id: int = 1,
        can_bus: can.BusABC | None = None,
        encoder_rate_hz: float = DEFAULT_ENCODER_RATE_HZ,
        noise: bool = True,
        faults: FaultConfig | None = None,
        message_log: MessageLog | None = None,
        truth_sample_s: float = 0.05,
        signing: SigningConfig | None = None,
        judge_until_s: float = math.inf,
    ) -> None:
        self.scenario = scenario
        self.world = scenario.build_world()
        self._noise = noise
        self._faults = faults
        config = vehicle_config_from_scenario(
            scenario, autopilot=autopilot, system_id=system_id, armed_in_mission=True
        )
        config = replace(config, signing=signing)
        self.vehicle = MockVehicle(config, start_time_s=0.0, message_log=message_log)
        self.emulators: dict[str, Lms291Emulator] = {
            sc.name: self.make_emulator(sc.name) for sc in scenario.scanners
        }
        self.nod: SweepProfile | None = next(
            (sc.nod for sc in scenario.scanners if sc.nod is not None), None
        )
        self.encoder: MountEncoderSender | None = None
        if can_bus is not None and self.nod is not None:
            # one nodding mount: the first scanner with a nod profile drives the encoder
            self.encoder = MountEncoderSender(can_bus, self.nod, rate_hz=encoder_rate_hz)
            self.encoder.step(0.0)
        v = scenario.vehicle
        self.truth = TruthTracker(
            self.world,
            v.radius_m,
            start_ned_m=v.start_ned_m,
            cruise_velocity_ned_m_s=v.cruise_velocity_ned_m_s,
            sample_s=truth_sample_s,
            judge_until_s=judge_until_s,
        )
        self._observe()

    # -- building blocks -------------------------------------------------------------------------
    def make_emulator(self, scanner: str | None = None) -> Lms291Emulator:
        """A mock LMS291 for ``scanner`` riding on this simulation's vehicle, at time now."""
        sc = self.scenario.scanner(scanner)
        return emulator_for_scenario(
            self.scenario,
            sc.name,
            pose_at=sc.mount.pose_fn(self.vehicle.pose_at, self.vehicle.position_attitude_at),
            tilt_at=sc.nod.tilt_rad if sc.nod is not None else None,
            world=self.world,
            noise=self._noise,
            faults=self._faults,
            start_s=self.vehicle.now_s,
        )

    @property
    def now_s(self) -> float:
        return self.vehicle.now_s

    @property
    def done(self) -> bool:
        return self.now_s >= self.scenario.duration_s - 1e-9

    def step(self, dt_s: float) -> None:
        self.vehicle.step(dt_s)
        if self.encoder is not None:
            self.encoder.step(self.now_s)
        self._observe()

    def run_until(self, end_s: float, dt_s: float = DEFAULT_STEP_S) -> None:
        """Step (no companion attached: the baseline) until ``end_s``."""
        while self.now_s < end_s - 1e-9:
            self.step(min(dt_s, end_s - self.now_s))

    def _observe(self) -> None:
        v = self.vehicle
        # the step's remembered pose (the truth only reads it): pose() would copy it again
        self.truth.update(v.last_pose(), v.mode.name, v.state.on_ground)

    # -- in-memory pipes (the --fast mode) -------------------------------------------------------
    def mavlink_write(self, link: str, data: bytes) -> None:
        """Bytes from the companion to the vehicle on ``link`` (created on first use)."""
        self.vehicle.receive(link, data)

    def mavlink_read(self, link: str) -> bytes:
        """What the vehicle sent on ``link`` since the last read."""
        self.vehicle.add_link(link)
        return self.vehicle.data_to_send(link)

    def mavlink_messages(self, link: str) -> list[bytes]:
        """Like :meth:`mavlink_read`, one packed message (one UDP datagram's worth) per item."""
        self.vehicle.add_link(link)
        return self.vehicle.messages_to_send(link)

    def scanner_write(
        self, data: bytes, scanner: str | None = None, host_baud: int | None = None
    ) -> None:
        self.emulators[self.scenario.scanner(scanner).name].receive(data, self.now_s, host_baud)

    def scanner_read(self, scanner: str | None = None, host_baud: int | None = None) -> bytes:
        return self.emulators[self.scenario.scanner(scanner).name].poll(self.now_s, host_baud)

    # -- the end ---------------------------------------------------------------------------------
    def summary(self) -> dict[str, Any]:
        v = self.vehicle
        setpoints = v.log.find("SET_POSITION_TARGET_LOCAL_NED")
        reasons = Counter(r.reason for r in setpoints if r.treatment == "refused")
        return self.truth.summary(
            scenario=self.scenario.name,
            scenario_source=self.scenario.source,
            autopilot=v.personality.name,
            duration_s=self.scenario.duration_s,
            mode_history=[{"t": round(t, 4), "mode": m} for t, m in v.mode_history],
            events=[{"t": round(e.time_s, 4), "kind": e.kind, "text": e.text} for e in v.events],
            final_mode=v.mode.name,
            armed_at_end=v.armed,
            setpoints={
                "received": len(setpoints),
                "accepted": sum(r.treatment == "accepted" for r in setpoints),
                "refused": sum(r.treatment == "refused" for r in setpoints),
                "refused_reasons": dict(reasons),
            },
            encoder_frames_sent=self.encoder.sent if self.encoder is not None else 0,
        )


# -- real time -------------------------------------------------------------------------------
class ScenarioClock:
    """Scenario seconds on the machine's monotonic clock; it stands at ``start_s`` until
    :meth:`start` (a held world), then runs in real time from there."""

    def __init__(self, start_s: float = 0.0) -> None:
        self._start_s = start_s
        self.t0_monotonic: float | None = None  # time.monotonic() at scenario time 0

    def start(self) -> None:
        if self.t0_monotonic is None:
            self.t0_monotonic = time.monotonic() - self._start_s

    def __call__(self) -> float:
        t0 = self.t0_monotonic
        return self._start_s if t0 is None else time.monotonic() - t0


async def _until_either(a: asyncio.Event, b: asyncio.Event) -> None:
    waits = [asyncio.ensure_future(a.wait()), asyncio.ensure_future(b.wait())]
    try:
        await asyncio.wait(waits, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for w in waits:
            w.cancel()


async def run_realtime(
    sim: Simulation,
    *,
    mavlink: dict[str, EndpointSpec],
    scanner_tcp: tuple[str, int] | None = None,
    scanner_pty: str | None = None,
    can_info: dict[str, Any] | None = None,
    duration_s: float | None = None,
    announce: Callable[[str], None] = print,
    stop: asyncio.Event | None = None,
    step_s: float = DEFAULT_STEP_S,
    hold: bool = False,
    hold_timeout_s: float = 120.0,
) -> None:
    """Serve ``sim`` on real endpoints until the duration, ``stop`` or a signal; with ``hold``,
    the scenario clock waits at its start for SIGUSR1 (see the module's docstring)."""
    from sitl_mock.lms291.run import EndpointSpec as ScannerSpec
    from sitl_mock.lms291.run import start_endpoints

    stop = stop or asyncio.Event()
    end_s = sim.scenario.duration_s if duration_s is None else duration_s
    clock = ScenarioClock(sim.now_s)
    if not hold:
        clock.start()

    def check_end(_: MockVehicle) -> None:
        if sim.now_s >= end_s:
            stop.set()

    server = VehicleServer(
        sim.vehicle, mavlink, clock=clock, step_s=step_s, on_step=check_end, step_fn=sim.step
    )
    await server.open()
    # every scanner of the scenario is served: the first on the given TCP port / pty path, the
    # next ones on port + i (or their own ephemeral port) and PATH-<name>
    pairs = []
    names: list[str] = []
    for i, sc in enumerate(sim.scenario.scanners):
        if scanner_tcp is not None:
            host, port = scanner_tcp
            pairs.append((ScannerSpec(tcp=(host, port + i if port else 0)), sim.emulators[sc.name]))
            names.append(sc.name)
        if scanner_pty is not None:
            path = scanner_pty if i == 0 else f"{scanner_pty}-{sc.name}"
            emu = sim.emulators[sc.name] if scanner_tcp is None else sim.make_emulator(sc.name)
            pairs.append((ScannerSpec(pty=path), emu))
            names.append(sc.name)
    endpoints = await start_endpoints(pairs, clock)
    loop = asyncio.get_running_loop()
    go = asyncio.Event()
    handled = {signal.SIGINT: stop.set, signal.SIGTERM: stop.set, signal.SIGUSR1: go.set}
    for sig, handler in handled.items():
        with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
            loop.add_signal_handler(sig, handler)
    try:
        for line in server.endpoint_lines():
            announce(line)
        for name, e in zip(names, endpoints, strict=True):
            kind, _, where = e.endpoint.partition(" ")
            key = "address" if kind == "tcp" else "path"
            announce(json.dumps({"endpoint": "scanner", "scanner": name, "kind": kind, key: where}))
        if can_info is not None:
            announce(json.dumps({"endpoint": "can", **can_info}))
        announce(json.dumps({"ready": True, "pid": os.getpid(), "held": hold}))
        if hold:
            try:
                await asyncio.wait_for(_until_either(go, stop), hold_timeout_s)
            except TimeoutError:
                # the parent that was to release us is gone: do not hold the ports forever
                raise SelfProtectError(
                    f"held for {hold_timeout_s:g} s and never released (SIGUSR1)"
                ) from None
            if stop.is_set():
                return
            clock.start()
        announce(json.dumps({"started": True, "t0_monotonic": clock.t0_monotonic}))
        await server.run(stop)
    finally:
        for sig in handled:
            with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
                loop.remove_signal_handler(sig)
        for e in endpoints:
            await e.close()
        server.close()


# -- CLI -------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m sitl_mock.simulator",
        description="Fly a scenario: mock vehicle + mock LMS291 + mount encoder, one clock.",
    )
    p.add_argument("--scenario", default="head_on", help="scenario TOML path or built-in name")
    p.add_argument("--autopilot", choices=("px4", "ardupilot"), default=None)
    p.add_argument("--system-id", type=int, default=1)
    p.add_argument(
        "--mavlink",
        default="udpout:127.0.0.1:14540",
        help="onboard MAVLink link (udpout:/udpin:HOST:PORT) [udpout:127.0.0.1:14540]",
    )
    p.add_argument("--gcs", default="none", help="ground station link, same syntax ['none']")
    p.add_argument("--scanner-tcp", default=None, help="serve the scanner on TCP HOST:PORT")
    p.add_argument("--scanner-pty", default=None, help="serve the scanner on a pty (symlink)")
    p.add_argument("--can-interface", default="udp_multicast", help="python-can interface")
    p.add_argument("--can-channel", default=None, help="python-can channel (none: no encoder)")
    p.add_argument("--can-port", type=int, default=None, help="udp_multicast port")
    p.add_argument("--encoder-rate-hz", type=float, default=DEFAULT_ENCODER_RATE_HZ)
    p.add_argument("--truth-out", type=Path, default=None, help="write the truth JSON here")
    p.add_argument("--record", type=Path, default=None, help="received MAVLink as JSON lines")
    p.add_argument("--duration", type=float, default=None, help="seconds [scenario duration_s]")
    p.add_argument(
        "--judge-until",
        type=float,
        default=None,
        metavar="S",
        help="judge the outcome (separations, collision) up to S s; fly on to --duration [all]",
    )
    p.add_argument("--no-noise", action="store_true", help="scanner without range noise")
    p.add_argument("--fast", action="store_true", help="no endpoints: fly at CPU speed")
    p.add_argument(
        "--hold",
        action="store_true",
        help="open the endpoints, keep the scenario clock at 0 until SIGUSR1",
    )
    p.add_argument(
        "--hold-timeout",
        type=float,
        default=120.0,
        metavar="S",
        help="with --hold: give up (exit 1) when not released this long [120]",
    )
    from companion.cli.mock_vehicle_cmd import add_signing_arguments

    add_signing_arguments(p)
    p.add_argument("-v", "--verbose", action="count", default=0)
    return p


def _open_can(args: argparse.Namespace) -> tuple[can.BusABC | None, dict[str, Any] | None]:
    if args.can_channel is None or args.fast:
        return None, None
    from drivers.encoder.reader import open_bus

    kwargs: dict[str, Any] = {}
    if args.can_port is not None:
        kwargs["port"] = args.can_port
    bus = open_bus(args.can_interface, args.can_channel, **kwargs)
    info = {
        "interface": args.can_interface,
        "channel": args.can_channel,
        "port": args.can_port,
        "rate_hz": args.encoder_rate_hz,
    }
    return bus, info


def _finish(sim: Simulation, truth_out: Path | None, out: TextIO) -> None:
    doc = sim.summary()
    if truth_out is not None:
        write_truth(truth_out, doc)
    line = {
        "truth": str(truth_out) if truth_out is not None else None,
        "collision": doc["collision"],
        "min_separation_m": doc["min_separation_m"],
        "end_time_s": doc["end_time_s"],
    }
    print(json.dumps(line), file=out, flush=True)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.WARNING - 10 * min(int(args.verbose), 2),
        format="%(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    sink: TextIO | None = None
    bus: can.BusABC | None = None
    from companion.cli.mock_vehicle_cmd import signing_from_args

    try:
        scenario = load_scenario(args.scenario)
        if args.record is not None:
            sink = args.record.open("w", encoding="utf-8", buffering=1)
        bus, can_info = _open_can(args)
        sim = Simulation(
            scenario,
            autopilot=args.autopilot,
            system_id=args.system_id,
            can_bus=bus,
            encoder_rate_hz=args.encoder_rate_hz,
            noise=not args.no_noise,
            message_log=MessageLog(sink=sink, max_records=200_000),
            signing=signing_from_args(args),
            judge_until_s=math.inf if args.judge_until is None else args.judge_until,
        )
        end_s = scenario.duration_s if args.duration is None else args.duration
        if args.fast:
            sim.run_until(end_s)
        else:
            links = {"onboard": parse_endpoint(args.mavlink)}
            if args.gcs and args.gcs.lower() != "none":
                links["gcs"] = parse_endpoint(args.gcs)
            tcp = None
            if args.scanner_tcp is not None:
                from sitl_mock.lms291.run import parse_host_port

                tcp = parse_host_port(args.scanner_tcp)
            with contextlib.suppress(KeyboardInterrupt):
                asyncio.run(
                    run_realtime(
                        sim,
                        mavlink=links,
                        scanner_tcp=tcp,
                        scanner_pty=args.scanner_pty,
                        can_info=can_info,
                        duration_s=end_s,
                        announce=lambda s: print(s, flush=True),
                        hold=args.hold,
                        hold_timeout_s=args.hold_timeout,
                    )
                )
        _finish(sim, args.truth_out, sys.stdout)
    except (SelfProtectError, OSError) as exc:
        if isinstance(exc, OSError) and not isinstance(exc, SelfProtectError):
            exc = ConfigError(str(exc))
        print(f"sitl_mock.simulator: error: {exc}", file=sys.stderr)
        return 1
    finally:
        if sink is not None:
            sink.close()
        if bus is not None:
            bus.shutdown()
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
