"""Fixtures for the mock-scanner tests: a host that talks to the emulator on simulated time.

Also makes this folder's helper modules (geometry_reference) importable.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from drivers.lms2xx.codec import Discarded, Event, Lms2xxCodec, Telegram
from drivers.lms2xx.replies import Reply, decode_reply
from sitl_mock.lms291 import EmulatorConfig, Lms291Emulator, SensorModel
from sitl_mock.lms291.faults import FaultConfig
from sitl_mock.world import ScannerMount, World, box, cruise_vehicle

_HERE = str(Path(__file__).parent)
if _HERE not in sys.path:
    sys.path.insert(0, _HERE)


@dataclass
class SimHost:
    """A host on the other end of the line, stepping simulated time (no sockets, no sleeps)."""

    emu: Lms291Emulator
    baud: int = 9600
    t: float = 0.0
    codec: Lms2xxCodec = field(default_factory=lambda: Lms2xxCodec("host"))
    events: list[tuple[float, Event]] = field(default_factory=list)

    def send(self, frame: bytes) -> None:
        self.emu.receive(frame, self.t, self.baud)

    def run(self, duration_s: float, dt_s: float = 0.0005) -> list[tuple[float, Event]]:
        """Advance time, collecting what arrives (each event stamped with its arrival step)."""
        out: list[tuple[float, Event]] = []
        end = self.t + duration_s
        while self.t < end - 1e-12:
            self.t = min(end, self.t + dt_s)
            for ev in self.codec.feed(self.emu.poll(self.t, self.baud)):
                out.append((self.t, ev))
        self.events += out
        return out

    def run_until_reply(self, timeout_s: float = 2.0) -> Reply:
        end = self.t + timeout_s
        while self.t < end:
            for _, ev in self.run(0.005):
                if isinstance(ev, Telegram):
                    return decode_reply(ev)
        raise AssertionError("no reply telegram within the timeout")

    def request(self, frame: bytes, timeout_s: float = 2.0) -> Reply:
        self.send(frame)
        return self.run_until_reply(timeout_s)

    @staticmethod
    def telegrams(events: list[tuple[float, Event]]) -> list[tuple[float, Telegram]]:
        return [(t, e) for t, e in events if isinstance(e, Telegram)]

    @staticmethod
    def discarded(events: list[tuple[float, Event]], reason: str) -> int:
        return sum(e.count for _, e in events if isinstance(e, Discarded) and e.reason == reason)


def wall_world() -> World:
    """A wall 10 m ahead (north) of a scanner at the origin, 40 m wide, no ground."""
    return World((box("wall", [1.0, 40.0, 40.0], [10.5, 0.0, 0.0]),), ground_down_m=None)


MakeEmu = Callable[..., Lms291Emulator]


@pytest.fixture
def make_emulator() -> MakeEmu:
    def make(
        world: World | None = None,
        *,
        config: EmulatorConfig | None = None,
        faults: FaultConfig | None = None,
        seed: int = 7,
        noise: bool = True,
        dropout_rate: float = 0.0,
    ) -> Lms291Emulator:
        w = world or wall_world()
        pose_at = ScannerMount().pose_fn(cruise_vehicle([0.0, 0.0, 0.0], [0.0, 0.0, 0.0]))
        sensor = SensorModel(np.random.default_rng(seed), noise=noise, dropout_rate=dropout_rate)
        return Lms291Emulator(
            w, pose_at, config=config or EmulatorConfig(), faults=faults, sensor=sensor, seed=seed
        )

    return make


@pytest.fixture
def booted_host(make_emulator: MakeEmu) -> SimHost:
    host = SimHost(make_emulator())
    host.run(0.2)  # boot delay + the 90h string at 9600
    assert host.emu.booted
    return host
