"""``selfprotect sim --fast``: the simulator and the daemon in one process, on simulated time.

The same :class:`~companion.daemon.service.Service` as ``selfprotect run`` (same client,
perception, solver, link, recorder), with its edges swapped for in-memory pipes: the scanner's
bytes through a drivers.lms2xx memory transport pair into the simulation's LMS291 emulator, the
MAVLink datagrams through a companion.autopilot memory transport into the mock vehicle, the
encoder's CAN frames through a python-can ``virtual`` bus. The loop is a
:class:`~companion.daemon.virtual_time.VirtualTimeLoop`: nothing waits for the wall clock.
"""

from __future__ import annotations

import asyncio
import itertools
import logging
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can

from companion.autopilot.transports import MemoryTransport as MavMemory
from companion.daemon.service import Devices, Service
from companion.daemon.sim_setup import daemon_config
from companion.daemon.sim_summary import SimOutcome, outcome_from
from companion.daemon.virtual_time import SimClock, run_virtual
from companion.errors import TransportClosedError
from drivers.encoder.reader import EncoderReader
from drivers.lms2xx.transport import Lms2xxTransport, MemoryTransport, memory_pair
from sitl_mock.scenario import Scenario, load_scenario
from sitl_mock.sim_truth import write_truth
from sitl_mock.simulator import Simulation

log = logging.getLogger(__name__)

VEHICLE_STEP_S = 0.01  # the simulator's step, as in real time
SCANNER_POLL_S = 0.005  # scanner bytes move at this granularity (a scan's stamp is <= 5 ms late)
STOP_GRACE_S = 2.0  # simulated time the world keeps running while the daemon stops
_channels = itertools.count()


@dataclass(slots=True)
class FastRun:
    """Options of one --fast flight."""

    scenario: Scenario
    protect: bool = True
    autopilot: str | None = None
    record_file: Path | None = None
    duration_s: float | None = None
    # called every simulated 0.1 s with (sim time, duration); the CLI's progress bar
    progress: Callable[[float, float], None] | None = None
    # called once per step: tests inject faults (a silent scanner, a pilot's mode change)
    on_step: Callable[[FastControls], None] | None = None
    protection: dict[str, Any] | None = None
    # the truth (sitl_mock.sim_truth's document, as the real-time simulator's --truth-out)
    truth_file: Path | None = None


@dataclass(slots=True)
class FastControls:
    """What an ``on_step`` hook may look at and do during a --fast flight."""

    sim: Simulation
    service: Service
    pipes: dict[str, _ScannerPipe]

    @property
    def now_s(self) -> float:
        return self.sim.now_s

    def silence_scanner(self, name: str | None = None) -> None:
        """The scanner stops sending (as a dead sensor: no bytes at all)."""
        for pipe_name, pipe in self.pipes.items():
            if name is None or pipe_name == name:
                pipe.silent = True

    def stop_daemon(self, reason: str = "test") -> None:
        """As SIGTERM does."""
        self.service.request_stop(reason)


class _ScannerPipe:
    """The daemon's end is a drivers.lms2xx memory transport; the far end feeds the emulator."""

    def __init__(self, sim: Simulation, name: str, clock: SimClock) -> None:
        self.sim = sim
        self.name = name
        self.clock = clock
        self.host: MemoryTransport | None = None
        self.device: MemoryTransport | None = None
        self.silent = False  # fault injection: the scanner stops sending
        self._reader: asyncio.Task[None] | None = None

    def factory(self) -> Lms2xxTransport:
        # the emulator garbles by itself when the rates differ (it is told the host's rate)
        host, device = memory_pair(host_baud=9600, device_baud=9600, garble_on_baud_mismatch=False)
        self.host, self.device = host, device
        if self._reader is not None:
            self._reader.cancel()
        self._reader = asyncio.get_running_loop().create_task(self._from_host(host, device))
        return host

    async def _from_host(self, host: MemoryTransport, device: MemoryTransport) -> None:
        await device.open()
        emu = self.sim.emulators[self.name]
        try:
            while True:
                data = await device.read()
                emu.receive(data, self.clock(), host.baud)
        except TransportClosedError:
            return

    def pump(self) -> None:
        host, device = self.host, self.device
        if host is None or device is None or not device.is_open:
            return
        out = self.sim.emulators[self.name].poll(self.clock(), host.baud)
        if out and not self.silent:
            try:
                device.write_nowait(out)
            except TransportClosedError:
                return


@dataclass(slots=True)
class _DriveState:
    """Where the simulator's driver is between two of its timer callbacks."""

    poll: int = 0  # scanner polls since the last vehicle step
    next_progress_s: float = 0.0
    stop_sent: bool = False


async def _fly(run: FastRun, clock: SimClock) -> tuple[Simulation, int]:
    channel = f"selfprotect-fast-{os.getpid()}-{next(_channels)}"
    sim_bus = can.Bus(interface="virtual", channel=channel)
    daemon_bus = can.Bus(interface="virtual", channel=channel)
    end_s = run.scenario.duration_s if run.duration_s is None else run.duration_s
    try:
        # (judged up to the end, as a real-time flight: the grace is flown, not judged)
        sim = Simulation(
            run.scenario, autopilot=run.autopilot, can_bus=sim_bus, judge_until_s=end_s
        )
        uses_encoder = sim.encoder is not None
        pipes = {sc.name: _ScannerPipe(sim, sc.name, clock) for sc in run.scenario.scanners}
        link_end, vehicle_end = MavMemory.pair()
        vehicle_end.open_sync(lambda data: sim.mavlink_write("onboard", data))
        config = daemon_config(
            run.scenario,
            protect=run.protect,
            autopilot_url="udpin:127.0.0.1:14540",  # never opened: the memory pipe is injected
            scanner_endpoints={name: {"port": f"memory:{name}"} for name in pipes},
            encoder={"interface": "virtual", "channel": channel} if uses_encoder else None,
            record_dir=None,
            extra_protection=run.protection,
        )

        async def encoder_pump(reader: EncoderReader) -> None:
            while True:
                msg = daemon_bus.recv(0.0)
                while msg is not None:
                    reader.feed(msg, clock())
                    msg = daemon_bus.recv(0.0)
                await asyncio.sleep(SCANNER_POLL_S)

        devices = Devices(
            scanner_transports={name: p.factory for name, p in pipes.items()},
            link_transport=link_end,
            encoder_bus=daemon_bus,
            encoder_pump=encoder_pump,
            signals=False,
        )
        service = Service(
            config,
            record_file=None if run.record_file is None else str(run.record_file),
            clock=clock,
            devices=devices,
        )

        daemon: asyncio.Task[int] | None = None
        controls = FastControls(sim, service, pipes)
        loop = asyncio.get_running_loop()
        driver: asyncio.Future[None] = loop.create_future()
        polls = round(VEHICLE_STEP_S / SCANNER_POLL_S)
        state = _DriveState()

        def finish() -> None:
            if not state.stop_sent:
                service.request_stop("scenario over")
            if not driver.done():
                driver.set_result(None)

        def tick() -> None:
            # One scanner poll instant. A timer callback, not a task sleeping: the same instants
            # as ``await asyncio.sleep(SCANNER_POLL_S)`` (loop.time() + the poll), without a
            # future and a task wake-up per poll.
            if driver.done():
                return
            try:
                for p in pipes.values():
                    p.pump()
                state.poll += 1
                if state.poll == polls:
                    state.poll = 0
                    step()
                    # After the scenario's end the daemon is stopped (it hands back, closes the
                    # scanner); the world keeps running for STOP_GRACE_S, as in a real-time run.
                    # Always the full grace, not until the daemon is done: a daemon in control
                    # takes longer to stop than a monitoring one, and the truth (collision,
                    # separation) of a flight with and without protection must cover the same
                    # span, or a hand-back's aftermath counts against one side only.
                    if sim.now_s >= end_s + STOP_GRACE_S - 1e-9:
                        finish()
                        return
            except Exception as exc:  # the simulator's error ends the run (raised below)
                driver.set_exception(exc)
                return
            loop.call_at(loop.time() + SCANNER_POLL_S, wake)

        def wake() -> None:
            # as a sleeping task's wake-up: its step runs on the loop's next turn, so the
            # simulator's place among the callbacks due at the same instant is unchanged
            loop.call_soon(tick)

        def step() -> None:
            sim.step(VEHICLE_STEP_S)
            # the clock and the simulation must agree: both are simulated seconds
            clock.now_s = sim.now_s
            for msg in sim.mavlink_messages("onboard"):
                vehicle_end.write(msg)
            if run.on_step is not None:
                run.on_step(controls)
            if run.progress is not None and sim.now_s >= state.next_progress_s:
                state.next_progress_s = sim.now_s + 0.1
                run.progress(min(sim.now_s, end_s), end_s)
            if not state.stop_sent and sim.now_s >= end_s - 1e-9:
                state.stop_sent = True
                service.request_stop("scenario over")

        daemon = asyncio.create_task(service.run(), name="daemon")
        if sim.now_s < end_s + STOP_GRACE_S - 1e-9:
            loop.call_at(loop.time() + SCANNER_POLL_S, wake)
        else:
            finish()
        both: set[asyncio.Future[Any]] = {daemon, driver}
        await asyncio.wait(both, return_when=asyncio.FIRST_COMPLETED)
        if driver.done() and driver.exception() is not None:
            daemon.cancel()
            await asyncio.gather(daemon, return_exceptions=True)
            driver.result()  # raises the simulator's error
        code = await daemon
        await driver
        return sim, code
    finally:
        sim_bus.shutdown()
        daemon_bus.shutdown()


def fly_fast(run: FastRun) -> SimOutcome:
    """Fly ``run`` in simulated time; the outcome (truth + recorded commands)."""
    clock = SimClock(0.0)
    wall0 = time.perf_counter()
    sim, code = run_virtual(_fly(run, clock), clock)
    wall = time.perf_counter() - wall0
    truth = sim.summary()
    if run.truth_file is not None:
        write_truth(run.truth_file, truth)
    return outcome_from(
        truth,
        scenario=run.scenario.name,
        autopilot=str(truth.get("autopilot", run.autopilot or run.scenario.autopilot)),
        protect=run.protect,
        fast=True,
        recording=run.record_file,
        wall_s=wall,
        daemon_exit=code,
    )


def fly_fast_named(name: str, **kwargs: Any) -> SimOutcome:
    """Convenience: a scenario by path or built-in name."""
    return fly_fast(FastRun(load_scenario(name), **kwargs))
