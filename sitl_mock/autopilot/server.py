"""Real-time edge: a MockVehicle served over UDP (or TCP) links, stepped by a wall clock.

The vehicle core stays sans-I/O; this module owns the sockets and the loop. Incoming datagrams are
fed to the vehicle at once and its replies flushed at once; telemetry goes out after every step.
"""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Callable, Mapping
from typing import Any

from sitl_mock.autopilot.tcp import TcpServerLink
from sitl_mock.autopilot.udp import EndpointSpec, UdpLink
from sitl_mock.autopilot.vehicle import MockVehicle

DEFAULT_STEP_S = 0.01


class VehicleServer:
    """Serves ``vehicle`` on one link per endpoint (link name -> endpoint): UDP, or a TCP
    server (a byte stream, as a serial port) for ``tcpin``."""

    def __init__(
        self,
        vehicle: MockVehicle,
        endpoints: Mapping[str, EndpointSpec],
        *,
        clock: Callable[[], float] = time.monotonic,
        step_s: float = DEFAULT_STEP_S,
        on_step: Callable[[MockVehicle], None] | None = None,
        step_fn: Callable[[float], None] | None = None,
    ) -> None:
        """``step_fn`` advances the simulation (default: just the vehicle); ``on_step`` runs once
        per loop turn after it (a simulator checks its end condition there)."""
        self.vehicle = vehicle
        self._step_fn = step_fn if step_fn is not None else vehicle.step
        self._clock = clock
        self._step_s = step_s
        self._on_step = on_step
        self.links: dict[str, UdpLink | TcpServerLink] = {
            name: (TcpServerLink if spec.mode == "tcpin" else UdpLink)(name, spec, self._received)
            for name, spec in endpoints.items()
        }
        for name in self.links:
            vehicle.add_link(name)

    async def open(self) -> None:
        for link in self.links.values():
            await link.open()

    def endpoint_lines(self) -> list[str]:
        """One JSON line per link, for a parent process to read (see README)."""
        lines = []
        for name, link in self.links.items():
            host, port = link.local_address
            info: dict[str, Any] = {
                "endpoint": "mavlink",
                "link": name,
                "mode": link.spec.mode,
                "local": f"{host}:{port}",
                "system_id": self.vehicle.system_id,
                "autopilot": self.vehicle.personality.name,
            }
            if link.spec.mode == "udpout":
                info["remote"] = f"{link.spec.host}:{link.spec.port}"
            lines.append(json.dumps(info))
        return lines

    def _received(self, name: str, data: bytes) -> None:
        self.vehicle.receive(name, data, datagram=self.links[name].datagrams)
        self.flush(name)

    def flush(self, name: str | None = None) -> None:
        names = [name] if name is not None else list(self.links)
        for n in names:
            self.links[n].send_messages(self.vehicle.messages_to_send(n))

    async def run(self, stop: asyncio.Event, duration_s: float | None = None) -> None:
        """Step the vehicle in real time until ``stop`` is set (or ``duration_s`` has passed)."""
        start = last = self._clock()
        while not stop.is_set():
            now = self._clock()
            if duration_s is not None and now - start >= duration_s:
                break
            elapsed = now - last
            last = now
            # long stalls (a suspended process) are caught up in bounded steps
            while elapsed > 1e-6:
                dt = min(elapsed, self._step_s)
                self._step_fn(dt)
                elapsed -= dt
            if self._on_step is not None:
                self._on_step(self.vehicle)
            self.flush()
            # sleep to the next tick (stop is checked once per tick: at most one step late)
            await asyncio.sleep(max(0.0, self._step_s - (self._clock() - now)))

    def close(self) -> None:
        self.flush()
        for link in self.links.values():
            link.close()
