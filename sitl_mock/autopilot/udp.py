"""The mock vehicle's UDP edge: endpoints as PX4 SITL and mavlink-router spell them.

``udpout:HOST:PORT`` binds an ephemeral local port and sends to HOST:PORT (PX4 SITL's onboard link
sends to 14540, its ground station link to 14550); ``udpin:HOST:PORT`` binds HOST:PORT (0 = any
free port) and waits for a peer to speak first. Either way the link also answers every address a
datagram came from, as PX4 and mavlink-router do, so a peer may connect from any port.
``tcpin:HOST:PORT`` is a TCP server (ArduPilot SITL's ``tcp:5760``): a byte stream, like a
serial telemetry port (see :mod:`sitl_mock.autopilot.tcp`).
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

from companion.errors import ConfigError, TransportError

log = logging.getLogger(__name__)

Address = tuple[str, int]
MAX_PEERS = 8
DATAGRAM_MAX = 1400  # below a 1500-byte MTU


@dataclass(frozen=True, slots=True)
class EndpointSpec:
    mode: Literal["udpout", "udpin", "tcpin"]
    host: str
    port: int

    def __str__(self) -> str:
        return f"{self.mode}:{self.host}:{self.port}"


def parse_endpoint(text: str) -> EndpointSpec:
    """``udpout:127.0.0.1:14540``, ``udpin:0.0.0.0:14550`` or ``tcpin:127.0.0.1:5760`` (also
    ``udpout://host:port``)."""
    cleaned = text.strip().replace("://", ":")
    parts = cleaned.rsplit(":", 2)
    if len(parts) != 3 or parts[0] not in ("udpout", "udpin", "tcpin"):
        raise ConfigError(
            f"endpoint {text!r}: expected udpout:HOST:PORT, udpin:HOST:PORT or tcpin:HOST:PORT "
            "(e.g. udpout:127.0.0.1:14540)"
        )
    mode, host, port_text = parts
    try:
        port = int(port_text)
    except ValueError as exc:
        raise ConfigError(f"endpoint {text!r}: port {port_text!r} is not a number") from exc
    lowest = 1 if mode == "udpout" else 0  # udpin/tcpin on port 0: an ephemeral port
    if not lowest <= port <= 65535:
        raise ConfigError(
            f"endpoint {text!r}: port {port} out of range ({mode} needs {lowest}-65535)"
        )
    kind: Literal["udpout", "udpin", "tcpin"] = (
        "udpout" if mode == "udpout" else "tcpin" if mode == "tcpin" else "udpin"
    )
    return EndpointSpec(mode=kind, host=host, port=port)


class _Protocol(asyncio.DatagramProtocol):
    def __init__(self, link: UdpLink) -> None:
        self._link = link

    def datagram_received(self, data: bytes, addr: tuple[str | int, ...]) -> None:
        self._link._received(data, (str(addr[0]), int(addr[1])))

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable while nobody listens on a udpout target: normal, keep going
        self._link.send_errors += 1
        log.debug("link %s: %s", self._link.name, exc)


class UdpLink:
    """One UDP socket carrying one vehicle link."""

    datagrams = True  # each read holds whole MAVLink messages

    def __init__(
        self, name: str, spec: EndpointSpec, on_datagram: Callable[[str, bytes], None]
    ) -> None:
        self.name = name
        self.spec = spec
        self._on_datagram = on_datagram
        self._transport: asyncio.DatagramTransport | None = None
        self.peers: list[Address] = [] if spec.mode == "udpin" else [(spec.host, spec.port)]
        self.send_errors = 0
        self.datagrams_in = 0
        self.datagrams_out = 0

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        local = (self.spec.host, self.spec.port) if self.spec.mode == "udpin" else ("0.0.0.0", 0)
        if self.spec.mode == "udpout" and self.spec.host.startswith("127."):
            local = ("127.0.0.1", 0)
        try:
            transport, _ = await loop.create_datagram_endpoint(
                lambda: _Protocol(self), local_addr=local
            )
        except OSError as exc:
            raise TransportError(
                f"MAVLink link {self.name}: cannot bind UDP {local[0]}:{local[1]} for "
                f"{self.spec} ({exc}); is another vehicle already using the port?"
            ) from exc
        self._transport = transport

    @property
    def local_address(self) -> Address:
        if self._transport is None:
            raise TransportError(f"MAVLink link {self.name} is not open")
        host, port = self._transport.get_extra_info("sockname")[:2]
        return str(host), int(port)

    def _received(self, data: bytes, addr: Address) -> None:
        self.datagrams_in += 1
        if addr in self.peers:
            if self.peers[-1] != addr:
                self.peers.remove(addr)
                self.peers.append(addr)
        else:
            self.peers.append(addr)
            if len(self.peers) > MAX_PEERS:
                self.peers.pop(0)
        self._on_datagram(self.name, data)

    def send(self, data: bytes) -> None:
        if not data or self._transport is None or self._transport.is_closing():
            return
        for peer in self.peers:
            self._transport.sendto(data, peer)
            self.datagrams_out += 1

    def send_messages(self, messages: list[bytes]) -> None:
        """Pack whole messages into datagrams of at most ``DATAGRAM_MAX`` bytes, as PX4 does."""
        chunk = bytearray()
        for message in messages:
            if chunk and len(chunk) + len(message) > DATAGRAM_MAX:
                self.send(bytes(chunk))
                chunk.clear()
            chunk += message
        self.send(bytes(chunk))

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
