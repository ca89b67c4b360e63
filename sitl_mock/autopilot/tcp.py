"""The mock vehicle's TCP edge: a server, as ArduPilot SITL's ``tcp:5760``.

A byte stream, as a serial telemetry port is: reads are cut wherever the kernel cut them, so the
vehicle parses it as a stream (``MockVehicle.receive(..., datagram=False)``) and so must the
companion (its ``tcp:`` URL). Every connected client gets the vehicle's output; a client that
goes away is dropped, and a new one may connect at any time.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable

from companion.errors import TransportError
from sitl_mock.autopilot.udp import Address, EndpointSpec

log = logging.getLogger(__name__)


class TcpServerLink:
    """One listening TCP socket carrying one vehicle link (same interface as UdpLink)."""

    datagrams = False  # a byte stream: reads are not message boundaries

    def __init__(
        self, name: str, spec: EndpointSpec, on_bytes: Callable[[str, bytes], None]
    ) -> None:
        self.name = name
        self.spec = spec
        self._on_bytes = on_bytes
        self._server: asyncio.Server | None = None
        self._clients: list[asyncio.StreamWriter] = []
        self._readers: set[asyncio.Task[None]] = set()
        self.bytes_in = 0
        self.bytes_out = 0

    async def open(self) -> None:
        try:
            self._server = await asyncio.start_server(self._serve, self.spec.host, self.spec.port)
        except OSError as exc:
            raise TransportError(
                f"MAVLink link {self.name}: cannot listen on TCP {self.spec.host}:"
                f"{self.spec.port} ({exc}); is another vehicle already using the port?"
            ) from exc

    @property
    def local_address(self) -> Address:
        if self._server is None or not self._server.sockets:
            raise TransportError(f"MAVLink link {self.name} is not open")
        host, port = self._server.sockets[0].getsockname()[:2]
        return str(host), int(port)

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self._clients.append(writer)
        task = asyncio.current_task()
        if task is not None:
            self._readers.add(task)
        try:
            while data := await reader.read(4096):
                self.bytes_in += len(data)
                self._on_bytes(self.name, data)
        except (ConnectionError, OSError) as exc:
            log.debug("link %s: client gone: %s", self.name, exc)
        finally:
            if writer in self._clients:
                self._clients.remove(writer)
            writer.close()
            if task is not None:
                self._readers.discard(task)

    def send_messages(self, messages: list[bytes]) -> None:
        """Write the messages to every connected client (a stream: no packing needed)."""
        data = b"".join(messages)
        if not data:
            return
        for writer in list(self._clients):
            if writer.is_closing():
                self._clients.remove(writer)
                continue
            writer.write(data)
            self.bytes_out += len(data)

    def close(self) -> None:
        for writer in self._clients:
            writer.close()
        self._clients.clear()
        if self._server is not None:
            self._server.close()
