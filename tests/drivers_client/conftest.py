"""A scripted LMS2xx peer on the in-memory transport, for the client's unit tests.

Not a mock scanner (that lives in sitl_mock/lms291): just enough sensor to drive each branch of
the client's init sequence, with knobs for the faults under test. Each scan's first value word
carries a sequence number so tests can tell exactly which frames reached the client.
"""

from __future__ import annotations

import asyncio
import contextlib
import selectors
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import pytest

from companion.errors import TransportClosedError
from drivers.lms2xx.client import Lms2xxClient
from drivers.lms2xx.codec import Lms2xxCodec, Telegram
from drivers.lms2xx.constants import (
    ACK,
    MODE_CONTINUOUS_ALL,
    MODE_INSTALLATION,
    MODE_ON_REQUEST,
    NAK,
    STATUS_OK,
    mode_to_baud,
)
from drivers.lms2xx.lms_config import LmsConfig
from drivers.lms2xx.measured import count_for_variant
from drivers.lms2xx.replies import (
    encode_config_reply,
    encode_config_write_reply,
    encode_measured_values,
    encode_mode_change_reply,
    encode_power_on,
    encode_status_reply,
    encode_type_reply,
    encode_variant_reply,
)
from drivers.lms2xx.requests import (
    OperatingModeRequest,
    ReadConfigRequest,
    Request,
    StatusRequest,
    TypeRequest,
    VariantRequest,
    WriteConfigRequest,
    parse_request,
)
from drivers.lms2xx.scan import Scan
from drivers.lms2xx.status_block import StatusReply
from drivers.lms2xx.transport import MemoryTransport, memory_pair


# -- virtual time ---------------------------------------------------------------------------------
class _JumpingSelector(selectors.DefaultSelector):
    """A selector that, instead of sleeping until the next timer, moves the clock there."""

    def __init__(self) -> None:
        super().__init__()
        self.now_s = 1000.0

    def select(self, timeout: float | None = None) -> list[tuple[selectors.SelectorKey, int]]:
        ready = super().select(0)
        if ready or timeout == 0:
            return ready
        if timeout is None:  # no timer at all: only I/O (the loop's self-pipe) can wake us
            return super().select(None)
        self.now_s += timeout
        return []


class VirtualTimeLoop(asyncio.SelectorEventLoop):
    """An event loop on virtual time: whenever every task waits, time jumps to the next timer.

    For tests whose peers are in memory (no sockets, no threads): the client's 60 ms windows and
    the scripted sensor's scan period then hold exactly, however loaded the machine is, and
    waiting costs no wall time. Give the client ``clock=loop.time`` so its deadlines use the
    same time as its sleeps.
    """

    def __init__(self) -> None:
        self._jumping = _JumpingSelector()
        super().__init__(self._jumping)

    def time(self) -> float:
        return self._jumping.now_s


VIRTUAL_TIME_MODULES = frozenset({"test_client_init.py", "test_client_scan_status.py"})


def pytest_asyncio_loop_factories(config: pytest.Config, item: pytest.Item) -> dict[str, Any]:
    """pytest-asyncio's hook: virtual time for the in-memory modules, a real loop elsewhere
    (the mock-scanner tests use real sockets and ptys)."""
    if item.path.name in VIRTUAL_TIME_MODULES:
        return {"virtual_time": VirtualTimeLoop}
    return {"asyncio": asyncio.new_event_loop}


@dataclass
class SensorState:
    baud: int = 9600
    operating_mode: int = MODE_ON_REQUEST
    angle_deg: int = 180
    resolution_cdeg: int = 50
    config: LmsConfig = field(default_factory=LmsConfig)


@dataclass
class Script:
    """Fault knobs. Counts refer to requests received (0-based)."""

    nak_requests: set[int] = field(default_factory=set)  # answer these with NAK only
    silent_from: int | None = None  # stop answering from this request on
    drop_acks: bool = False
    wrong_reply_first: bool = False  # answer the first request with an unrelated BAh first
    corrupt_scans: set[int] = field(default_factory=set)  # flip a byte in these scan numbers
    scan_period_s: float = 0.004
    hang_up_after_scans: int | None = None
    reject_variant: bool = False
    power_on_after_scans: int | None = None  # restart (90h at 9600, request mode) mid-stream
    scan_statuses: dict[int, int] = field(default_factory=dict)  # scan number -> status byte


class ScriptedSensor:
    def __init__(self, end: MemoryTransport, state: SensorState, script: Script) -> None:
        self.end = end
        self.state = state
        self.script = script
        self.codec = Lms2xxCodec(role="sensor")
        self.requests: list[Request] = []
        self.eeprom_writes = 0
        self.scans_sent = 0
        self.sent_seq: list[int] = []
        self._stream: asyncio.Task[None] | None = None
        end.set_baud_nowait(state.baud)

    def _send(self, data: bytes) -> None:
        with contextlib.suppress(TransportClosedError):
            self.end.write_nowait(data)

    async def run(self) -> None:
        try:
            while True:
                chunk = await self.end.read()
                for ev in self.codec.feed(chunk):
                    if isinstance(ev, Telegram):
                        await self._handle(parse_request(ev))
        except TransportClosedError:
            pass
        finally:
            if self._stream is not None:
                self._stream.cancel()

    async def _handle(self, req: Request) -> None:
        index = len(self.requests)
        self.requests.append(req)
        s, sc = self.state, self.script
        if sc.silent_from is not None and index >= sc.silent_from:
            return
        if self._stream is not None:
            # A request aborts the telegram in flight: the host sees a cut frame.
            self._send(self._scan_frame(-1)[:40])
        if index in sc.nak_requests:
            self._send(bytes([NAK]))
            return
        if not sc.drop_acks:
            self._send(bytes([ACK]))
        if sc.wrong_reply_first and index == 0:
            self._send(encode_type_reply("LMS291;S05 unrelated"))
        match req:
            case StatusRequest():
                self._send(
                    encode_status_reply(
                        StatusReply.for_baud(
                            s.baud,
                            operating_mode=s.operating_mode,
                            angle_deg=s.angle_deg,
                            resolution_cdeg=s.resolution_cdeg,
                            unit_code=s.config.unit_code,
                            measuring_mode=s.config.measuring_mode,
                        )
                    )
                )
            case TypeRequest():
                self._send(encode_type_reply("LMS291;S05 scripted"))
            case VariantRequest(angle_deg=a, resolution_cdeg=r):
                ok = not sc.reject_variant
                if ok:
                    s.angle_deg, s.resolution_cdeg = a, r
                self._send(encode_variant_reply(ok, s.angle_deg, s.resolution_cdeg))
            case ReadConfigRequest():
                self._send(encode_config_reply(s.config))
            case WriteConfigRequest(config=cfg):
                ok = s.operating_mode == MODE_INSTALLATION
                if ok:
                    s.config = cfg
                    self.eeprom_writes += 1
                self._send(encode_config_write_reply(ok, cfg if ok else None))
            case OperatingModeRequest(mode=mode):
                baud = mode_to_baud(mode)
                self._send(encode_mode_change_reply(0))
                if baud is not None:
                    s.baud = baud
                    self.end.set_baud_nowait(baud)
                    return
                s.operating_mode = mode
                if mode == MODE_CONTINUOUS_ALL and self._stream is None:
                    self._stream = asyncio.get_running_loop().create_task(self._streamer())
                elif mode != MODE_CONTINUOUS_ALL and self._stream is not None:
                    self._stream.cancel()
                    self._stream = None
            case _:
                pass

    def _scan_frame(self, seq: int) -> bytes:
        n = count_for_variant(self.state.angle_deg, self.state.resolution_cdeg)
        words = np.full(n, 500, dtype=np.uint16)  # 5 m in cm, 0.5 m in mm
        words[0] = max(seq, 0) % 8000
        words[1] = 8191  # no echo
        status = self.script.scan_statuses.get(seq, STATUS_OK)
        return encode_measured_values(words, unit=self.state.config.unit, status=status)

    async def _streamer(self) -> None:
        seq = 0
        while True:
            await asyncio.sleep(self.script.scan_period_s)
            frame = self._scan_frame(seq)
            if seq in self.script.corrupt_scans:
                frame = frame[:100] + bytes([frame[100] ^ 0xFF]) + frame[101:]
            else:
                self.sent_seq.append(seq)
            self._send(frame)
            self.scans_sent += 1
            seq += 1
            if self.scans_sent == self.script.power_on_after_scans:
                self.state.baud, self.state.operating_mode = 9600, MODE_ON_REQUEST
                self.end.set_baud_nowait(9600)
                self._send(encode_power_on())
                self._stream = None
                return
            if (
                self.script.hang_up_after_scans is not None
                and self.scans_sent >= self.script.hang_up_after_scans
            ):
                self.end.hang_up()
                return


@dataclass
class Rig:
    """Factory of (host end, sensor) pairs; each call is one 'power cycle' of the link."""

    state: SensorState
    script: Script
    host_baud: int = 9600
    sensors: list[ScriptedSensor] = field(default_factory=list)
    tasks: list[asyncio.Task[None]] = field(default_factory=list)
    next_scripts: list[Script] = field(default_factory=list)

    def factory(self) -> MemoryTransport:
        host, dev = memory_pair(host_baud=self.host_baud, device_baud=self.state.baud)
        if not self.sensors:
            script = replace(self.script)
        else:
            script = self.next_scripts.pop(0) if self.next_scripts else Script()
        sensor = ScriptedSensor(dev, self.state, script)
        self.sensors.append(sensor)
        self.tasks.append(asyncio.get_running_loop().create_task(sensor.run()))
        return host

    @property
    def sensor(self) -> ScriptedSensor:
        return self.sensors[-1]


@pytest.fixture
async def make_rig() -> AsyncIterator[Callable[..., Rig]]:
    rigs: list[Rig] = []

    def make(
        state: dict[str, Any] | None = None,
        script: dict[str, Any] | None = None,
        host_baud: int = 9600,
        next_scripts: list[dict[str, Any]] | None = None,
    ) -> Rig:
        rig = Rig(
            SensorState(**(state or {})),
            Script(**(script or {})),
            host_baud=host_baud,
            next_scripts=[Script(**k) for k in next_scripts or []],
        )
        rigs.append(rig)
        return rig

    yield make
    for rig in rigs:
        for t in rig.tasks:
            t.cancel()
        for t in rig.tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await t


# -- the mock LMS291 (sitl_mock/lms291) in a simple world ------------------------------------------
WALL_NORTH_M = 9.9  # the near face of a wall ahead of the scanner (the box centre is at 10 m)


@dataclass
class MockKit:
    """Builds emulators of a level scanner at 10 m altitude facing a wall ahead (its near face
    ``wall_m`` north of the scanner; 9.9 m by default, inside cm range but beyond mm range)."""

    wall_m: float = WALL_NORTH_M

    def emulator(
        self, seed: int = 7, faults: Any = None, wall_m: float = WALL_NORTH_M, **config: Any
    ) -> Any:
        from sitl_mock.lms291 import EmulatorConfig, Lms291Emulator
        from sitl_mock.world import ScannerMount, World, box, cruise_vehicle

        self.wall_m = wall_m
        centre = (wall_m + 0.1, 0.0, -10.0)
        world = World(obstacles=(box("wall", (0.2, 4 * wall_m, 40.0), centre),))
        pose_at = ScannerMount().pose_fn(cruise_vehicle((0.0, 0.0, -10.0), (0.0, 0.0, 0.0)))
        return Lms291Emulator(
            world, pose_at, config=EmulatorConfig(**config), faults=faults, seed=seed
        )

    def expected_range_m(self, angles_rad: np.ndarray) -> np.ndarray:
        """Range to the wall's face along each beam (beam at a points along [sin a, cos a]).

        The wall is 4 x wall_m wide, so beams between about 26.6 and 153.4 deg hit it."""
        return self.wall_m / np.sin(angles_rad)


@pytest.fixture
def mock_kit() -> MockKit:
    return MockKit()


async def take(client: Lms2xxClient, n: int) -> list[Scan]:
    """The client's first ``n`` scans (its stream closed after them)."""
    out: list[Scan] = []
    async with contextlib.aclosing(client.scans()) as it:
        async for scan in it:
            out.append(scan)
            if len(out) >= n:
                break
    return out
