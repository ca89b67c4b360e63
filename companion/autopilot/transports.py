"""Byte transports for MAVLink: UDP (listen/connect), TCP, serial, and in-memory.

URLs follow mavlink-router's endpoint forms:

- ``udpin:0.0.0.0:14540``: bind and listen; replies go to the sender of the followed autopilot's
  heartbeat once one is heard (the link calls ``follow_current_sender``), before that to the last
  peer heard (as PX4 SITL's 14540 link or mavlink-router's server endpoint expects). A second
  ground station or stray datagrams on the same port cannot divert our output.
- ``udpout:127.0.0.1:14550``: send to a fixed address (from an ephemeral local port) and read
  what comes back.
- ``tcp:HOST:PORT``: a TCP client (e.g. SITL's 5760).
- ``serial:/dev/ttyAMA0:921600``: a UART (pyserial-asyncio-fast).
- ``udp:HOST:PORT``: the same as ``udpin:`` (pymavlink's and MAVSDK's meaning).
- ``memory``: only via :class:`MemoryTransport.pair`, for one-process simulations and tests.

A transport delivers whatever bytes arrive to ``on_bytes`` (one call per datagram or read) and
sends with ``write`` (never blocks; UDP datagrams are one per call).
"""

from __future__ import annotations

import asyncio
import logging
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from companion.errors import ConfigError, TransportClosedError, TransportError

log = logging.getLogger(__name__)

BytesCallback = Callable[[bytes], None]


@dataclass(frozen=True, slots=True)
class Endpoint:
    scheme: str  # udpin | udpout | tcp | serial
    host: str  # host, or the serial device
    port: int  # UDP/TCP port, or the serial baud rate


def parse_url(url: str) -> Endpoint:
    """Parse a link URL (see the module docstring); ConfigError names what is wrong."""
    scheme, sep, rest = url.partition(":")
    if not sep or scheme not in ("udpin", "udpout", "udp", "tcp", "serial"):
        raise ConfigError(
            f"autopilot url {url!r}: expected udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT "
            "or serial:DEVICE:BAUD"
        )
    rest = rest.removeprefix("//")
    host, sep, port_text = rest.rpartition(":")
    if not sep or not host:
        raise ConfigError(f"autopilot url {url!r}: missing host/device or port/baud")
    try:
        port = int(port_text)
    except ValueError as exc:
        raise ConfigError(f"autopilot url {url!r}: {port_text!r} is not a number") from exc
    if scheme == "udp":
        scheme = "udpin"
    if scheme != "serial" and not 0 <= port <= 65535:
        raise ConfigError(f"autopilot url {url!r}: port {port} out of range")
    if scheme == "serial" and port <= 0:
        raise ConfigError(f"autopilot url {url!r}: baud rate {port} must be positive")
    return Endpoint(scheme, host, port)


def describe_url(url: str) -> str:
    """What a link URL does, in words (for `run --check`): ``udp:`` is spelt out as listening,
    so a typo for ``udpout:`` shows."""
    e = parse_url(url)
    if e.scheme == "udpin":
        return f"listens on UDP {e.host}:{e.port}"
    if e.scheme == "udpout":
        return f"sends to UDP {e.host}:{e.port}"
    if e.scheme == "tcp":
        return f"connects to TCP {e.host}:{e.port}"
    return f"opens serial {e.host} at {e.port} baud"


class ByteTransport(ABC):
    """A bidirectional byte pipe; ``open`` starts delivery to ``on_bytes``."""

    datagrams = False  # True: each delivery holds whole MAVLink frames (UDP, memory)

    def __init__(self) -> None:
        self.bytes_in = 0
        self.bytes_out = 0

    @abstractmethod
    async def open(self, on_bytes: BytesCallback) -> None: ...

    @abstractmethod
    def write(self, data: bytes) -> None: ...

    @abstractmethod
    async def close(self) -> None: ...

    @property
    def local_address(self) -> tuple[str, int] | None:
        return None

    @property
    def lost(self) -> bool:
        """Closed by the peer or the device (not by us): worth re-opening."""
        return False

    def follow_current_sender(self) -> None:
        """Called from inside ``on_bytes``: the sender of these bytes is the peer to talk to.

        Only listening UDP has a choice of peers; for the other transports it means nothing.
        """
        return None


class _UdpProtocol(asyncio.DatagramProtocol):
    def __init__(self, owner: UdpTransport) -> None:
        self.owner = owner

    def datagram_received(self, data: bytes, addr: tuple[str | Any, int]) -> None:
        self.owner._received(data, (str(addr[0]), int(addr[1])))

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable when nobody listens yet: normal before the peer starts.
        log.debug("UDP error: %s", exc)


class UdpTransport(ByteTransport):
    datagrams = True

    def __init__(self, endpoint: Endpoint) -> None:
        super().__init__()
        self.endpoint = endpoint
        self._transport: asyncio.DatagramTransport | None = None
        self._on_bytes: BytesCallback | None = None
        self._peer: tuple[str, int] | None = (
            (endpoint.host, endpoint.port) if endpoint.scheme == "udpout" else None
        )
        self._followed = endpoint.scheme == "udpout"  # the peer is fixed
        self._current: tuple[str, int] | None = None  # sender of the datagram being delivered

    async def open(self, on_bytes: BytesCallback) -> None:
        loop = asyncio.get_running_loop()
        self._on_bytes = on_bytes
        try:
            if self.endpoint.scheme == "udpin":
                transport, _ = await loop.create_datagram_endpoint(
                    lambda: _UdpProtocol(self), local_addr=(self.endpoint.host, self.endpoint.port)
                )
            else:
                transport, _ = await loop.create_datagram_endpoint(
                    lambda: _UdpProtocol(self), local_addr=("0.0.0.0", 0)
                )
        except OSError as exc:
            raise TransportError(
                f"cannot open UDP {self.endpoint.scheme}:{self.endpoint.host}:"
                f"{self.endpoint.port}: {exc.strerror or exc} (port in use? address valid?)"
            ) from exc
        self._transport = transport

    def _received(self, data: bytes, addr: tuple[str, int]) -> None:
        if not self._followed and self._peer != addr:
            log.info("UDP peer is now %s:%d", *addr)
            self._peer = addr
        self.bytes_in += len(data)
        if self._on_bytes is not None:
            self._current = addr
            try:
                self._on_bytes(data)
            finally:
                self._current = None

    def follow_current_sender(self) -> None:
        addr = self._current
        if self.endpoint.scheme != "udpin" or addr is None:
            return
        if self._peer != addr or not self._followed:
            log.info("UDP: following the autopilot at %s:%d", *addr)
        self._peer, self._followed = addr, True

    @property
    def peer(self) -> tuple[str, int] | None:
        """Where writes go (None: udpin before anything was heard)."""
        return self._peer

    def write(self, data: bytes) -> None:
        if self._transport is None:
            raise TransportClosedError("UDP transport is not open")
        if self._peer is None:
            return  # udpin before the first datagram: nobody to talk to yet
        self._transport.sendto(data, self._peer)
        self.bytes_out += len(data)

    async def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None

    @property
    def local_address(self) -> tuple[str, int] | None:
        if self._transport is None:
            return None
        host, port = self._transport.get_extra_info("sockname")[:2]
        return (str(host), int(port))


class _StreamProtocol(asyncio.Protocol):
    def __init__(self, owner: StreamTransport) -> None:
        self.owner = owner

    def data_received(self, data: bytes) -> None:
        self.owner._received(data)

    def connection_lost(self, exc: Exception | None) -> None:
        self.owner._lost(exc)


class StreamTransport(ByteTransport):
    """TCP client or serial port: a byte stream (MAVLink frames may span reads)."""

    def __init__(self, endpoint: Endpoint) -> None:
        super().__init__()
        self.endpoint = endpoint
        self._transport: asyncio.Transport | None = None
        self._on_bytes: BytesCallback | None = None
        self.closed_by_peer = False

    async def open(self, on_bytes: BytesCallback) -> None:
        loop = asyncio.get_running_loop()
        self._on_bytes = on_bytes
        ep = self.endpoint
        try:
            if ep.scheme == "tcp":
                transport, _ = await loop.create_connection(
                    lambda: _StreamProtocol(self), ep.host, ep.port
                )
            else:
                import serial_asyncio_fast

                transport, _ = await serial_asyncio_fast.create_serial_connection(
                    loop, lambda: _StreamProtocol(self), ep.host, baudrate=ep.port
                )
        except (OSError, ValueError) as exc:
            raise TransportError(
                f"cannot open {ep.scheme}:{ep.host}:{ep.port}: {exc} "
                "(is the autopilot/router running, the device present, the user in 'dialout'?)"
            ) from exc
        self._transport = transport
        self.closed_by_peer = False

    def _received(self, data: bytes) -> None:
        self.bytes_in += len(data)
        if self._on_bytes is not None:
            self._on_bytes(data)

    @property
    def lost(self) -> bool:
        return self.closed_by_peer and self._transport is None

    def _lost(self, exc: Exception | None) -> None:
        self.closed_by_peer = self._transport is not None
        self._transport = None
        if exc is not None:
            log.warning("%s link lost: %s", self.endpoint.scheme, exc)

    def write(self, data: bytes) -> None:
        if self._transport is None:
            raise TransportClosedError(
                f"{self.endpoint.scheme}:{self.endpoint.host}:{self.endpoint.port} is closed"
            )
        self._transport.write(data)
        self.bytes_out += len(data)

    async def close(self) -> None:
        t, self._transport = self._transport, None
        if t is not None:
            t.close()


class MemoryTransport(ByteTransport):
    """One end of an in-process byte pipe; ``pair()`` makes two connected ends.

    Delivery is synchronous (``write`` hands the bytes to the peer's callback before it returns),
    so a simulation on a simulated clock sees no hidden latency and needs no event loop. Bytes
    written before the peer opens are queued. Re-entrant writes (a reply written from inside a
    receive callback) are queued and delivered in order after the current delivery.
    """

    datagrams = True

    def __init__(self) -> None:
        super().__init__()
        self.peer: MemoryTransport | None = None
        self._on_bytes: BytesCallback | None = None
        self._queue: list[bytes] = []
        self._delivering = False
        self.closed = False

    @classmethod
    def pair(cls) -> tuple[MemoryTransport, MemoryTransport]:
        a, b = cls(), cls()
        a.peer, b.peer = b, a
        return a, b

    def open_sync(self, on_bytes: BytesCallback) -> None:
        self._on_bytes = on_bytes
        self.closed = False
        self._drain()

    async def open(self, on_bytes: BytesCallback) -> None:
        self.open_sync(on_bytes)

    def write(self, data: bytes) -> None:
        if self.closed or self.peer is None:
            raise TransportClosedError("memory transport is closed")
        self.bytes_out += len(data)
        self.peer._deliver(bytes(data))

    def _deliver(self, data: bytes) -> None:
        if self.closed:
            return
        self._queue.append(data)
        self._drain()

    def _drain(self) -> None:
        if self._delivering or self._on_bytes is None:
            return
        self._delivering = True
        try:
            while self._queue:
                data = self._queue.pop(0)
                self.bytes_in += len(data)
                self._on_bytes(data)
        finally:
            self._delivering = False

    async def close(self) -> None:
        self.closed = True
        self._on_bytes = None


def url_delivers_datagrams(url: str) -> bool:
    """Whether the transport a URL names delivers whole MAVLink frames per read (UDP), as
    opposed to a byte stream cut wherever a read ends (serial, TCP)."""
    return parse_url(url).scheme in ("udpin", "udpout")


def transport_for_url(url: str) -> ByteTransport:
    """The transport a URL names (not yet open)."""
    ep = parse_url(url)
    if url_delivers_datagrams(url):
        return UdpTransport(ep)
    return StreamTransport(ep)


class FanoutTransport(ByteTransport):
    """Several transports as one (mavlink-router style): input from all, output to all.

    Used to give a ground station its own endpoint next to the autopilot's. A write that fails
    on one member is counted there and does not stop the others. It is ``lost`` when any member
    is, and opening it again re-opens only the lost members.
    """

    def __init__(self, members: list[ByteTransport]) -> None:
        super().__init__()
        if not members:
            raise ConfigError("a fan-out transport needs at least one endpoint")
        self.members = members
        self.datagrams = all(m.datagrams for m in members)
        self.write_errors = 0
        self._open = False
        self._current: ByteTransport | None = None  # the member delivering right now

    def _deliver_from(self, member: ByteTransport, on_bytes: BytesCallback) -> BytesCallback:
        def deliver(data: bytes) -> None:
            self._current = member
            try:
                on_bytes(data)
            finally:
                self._current = None

        return deliver

    async def open(self, on_bytes: BytesCallback) -> None:
        if self._open:
            # Re-open after a loss: only the members that went away (the others keep their
            # sockets, and a listening UDP port could not be bound twice).
            for m in self.members:
                if m.lost:
                    await m.open(self._deliver_from(m, on_bytes))
            return
        opened: list[ByteTransport] = []
        try:
            for m in self.members:
                await m.open(self._deliver_from(m, on_bytes))
                opened.append(m)
        except TransportError:
            for m in opened:
                await m.close()
            raise
        self._open = True

    @property
    def lost(self) -> bool:
        return any(m.lost for m in self.members)

    def follow_current_sender(self) -> None:
        if self._current is not None:
            self._current.follow_current_sender()

    def write(self, data: bytes) -> None:
        failures = 0
        for m in self.members:
            try:
                m.write(data)
            except TransportError:
                failures += 1
        self.write_errors += failures
        if failures == len(self.members):
            raise TransportClosedError("every MAVLink endpoint refused the write")
        self.bytes_out += len(data)

    async def close(self) -> None:
        self._open = False
        for m in self.members:
            await m.close()

    @property
    def local_address(self) -> tuple[str, int] | None:
        return self.members[0].local_address


def transport_for_urls(url: str, extra_urls: tuple[str, ...] = ()) -> ByteTransport:
    """The transport for ``url``, fanned out to ``extra_urls`` when there are any."""
    if not extra_urls:
        return transport_for_url(url)
    return FanoutTransport([transport_for_url(u) for u in (url, *extra_urls)])
