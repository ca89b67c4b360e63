"""Byte transports for the LMS2xx client: one small interface, three backends.

Like python-can's ``BusABC``, a backend implements a handful of coroutines and the client does the
rest. Backends never parse anything: bytes in, bytes out. They are chosen by configuration
(:func:`transport_from_config`) and injected into :class:`drivers.lms2xx.client.Lms2xxClient`.

- :class:`SerialTransport`: a serial port (RS-232/RS-422 adapter) through pyserial-asyncio-fast,
  8N1, 9600/19200/38400/500000 baud; :meth:`set_baud` changes the open port's rate.
- :class:`TcpTransport`: a serial-to-Ethernet converter carrying the same bytes. The socket
  cannot change the converter's own rate, so :meth:`set_baud` is a configurable no-op or an error.
- :class:`MemoryTransport`: an in-process pair (:func:`memory_pair`) for unit tests and the
  simulator's ``--fast`` mode. With ``garble_on_baud_mismatch`` a rate mismatch between the two
  ends corrupts the bytes as a real line would.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import logging
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from types import TracebackType
from typing import Any, Literal, Self

from companion.errors import ConfigError, TransportClosedError, TransportError

log = logging.getLogger(__name__)

SUPPORTED_BAUDS: tuple[int, ...] = (9600, 19200, 38400, 500000)
"""The rates an LMS2xx speaks (PROTOCOL.md, 20h 40h/41h/42h/48h); power-up rate is 9600."""

_CLOSE_WAIT_S = 2.0  # how long close() waits for the serial library to release the port

_SERIAL_HINT = (
    "check the cable and power, that the adapter is plugged in, that your user may open it "
    "(member of the 'dialout' group), and RS-232 vs RS-422 (500 kBd needs RS-422)"
)


def check_baud(baud: int) -> int:
    """Return ``baud`` if an LMS2xx can speak it, else raise :class:`ConfigError`."""
    if baud not in SUPPORTED_BAUDS:
        rates = "/".join(str(b) for b in SUPPORTED_BAUDS)
        raise ConfigError(f"baud rate {baud} is not one an LMS2xx speaks (use {rates})")
    return baud


class Lms2xxTransport(ABC):
    """A byte pipe to one scanner.

    ``read`` waits for at least one byte and returns what is there; it raises
    :class:`TransportClosedError` once the link is gone. ``description`` names the device in error
    messages ("/dev/ttyUSB0", "tcp 10.0.0.7:4001").
    """

    description: str = "lms2xx transport"

    @property
    @abstractmethod
    def is_open(self) -> bool: ...

    @property
    @abstractmethod
    def baud(self) -> int | None:
        """The line rate the host side is set to, or None when the host cannot know it."""

    @property
    @abstractmethod
    def can_set_baud(self) -> bool:
        """True when :meth:`set_baud` really changes the rate the bytes travel at."""

    @abstractmethod
    async def open(self) -> None: ...

    @abstractmethod
    async def close(self) -> None: ...

    @abstractmethod
    async def read(self) -> bytes: ...

    async def read_at_least(self, count: int) -> bytes:
        """Like :meth:`read`, told that nothing can complete before ``count`` bytes are there
        (the codec's ``awaiting``): a backend may hold what it receives until then, saving the
        reader a wake-up per chunk. The end of the link is reported with what was held, so a
        wrong hint delays bytes but never loses them. Default: :meth:`read`."""
        return await self.read()

    def release_held(self) -> None:
        """End the wait of a :meth:`read_at_least` in progress: it returns what is held now,
        or with the next byte (a request was sent: its reply must not wait)."""
        return None

    @abstractmethod
    async def write(self, data: bytes) -> None: ...

    @abstractmethod
    async def set_baud(self, baud: int) -> None:
        """Change the host side's rate (after the bytes already written have left)."""

    async def discard_input(self) -> None:
        """Drop whatever has been received and not read yet (stale replies, garbage)."""
        return None

    async def __aenter__(self) -> Self:
        await self.open()
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.close()


class _ChunkQueue:
    """Chunks received by a callback-driven backend, waiting for ``read``.

    ``None`` in the queue marks the end of the link; the exception, if any, says why.
    """

    def __init__(self) -> None:
        self._queue: asyncio.Queue[bytes | None] = asyncio.Queue()
        self.closed_reason: BaseException | None = None
        self.closed = False
        self.closed_event = asyncio.Event()

    def put(self, data: bytes) -> None:
        if not self.closed:
            self._queue.put_nowait(data)

    def close(self, reason: BaseException | None) -> None:
        if not self.closed:
            self.closed = True
            self.closed_reason = reason
            self._queue.put_nowait(None)
            self.closed_event.set()

    async def get(self) -> bytes | None:
        item = await self._queue.get()
        if item is None:
            # Leave the marker for any later reader as well.
            self._queue.put_nowait(None)
        return item

    def drain(self) -> None:
        while True:
            try:
                item = self._queue.get_nowait()
            except asyncio.QueueEmpty:
                return
            if item is None:
                self._queue.put_nowait(None)
                return


class _InputBuffer:
    """Bytes received by a callback-driven backend, waiting for ``read``: the reader is woken
    only once it has the bytes it asked for (or the link ended), not on every chunk."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self._want = 1
        self._waiter: asyncio.Future[None] | None = None
        self.closed_reason: BaseException | None = None
        self.closed = False
        self.closed_event = asyncio.Event()

    def put(self, data: bytes) -> None:
        if self.closed:
            return
        self._buf += data
        waiter = self._waiter
        if waiter is not None and len(self._buf) >= self._want and not waiter.done():
            waiter.set_result(None)

    def close(self, reason: BaseException | None) -> None:
        if not self.closed:
            self.closed = True
            self.closed_reason = reason
            self.closed_event.set()
            waiter = self._waiter
            if waiter is not None and not waiter.done():
                waiter.set_result(None)

    async def get(self, count: int = 1) -> bytes | None:
        """All bytes held, once there are ``count`` (at least one) or the link ended; None at
        the end of the link when nothing is held."""
        self._want = max(1, count)
        while len(self._buf) < self._want and not self.closed:
            self._waiter = asyncio.get_running_loop().create_future()
            try:
                await self._waiter
            finally:
                self._waiter = None
        if not self._buf:
            return None
        data = bytes(self._buf)
        self._buf.clear()
        return data

    def release(self) -> None:
        """Wake a waiting ``get`` with what is held now (or with the next byte)."""
        self._want = 1
        waiter = self._waiter
        if waiter is not None and self._buf and not waiter.done():
            waiter.set_result(None)

    def drain(self) -> None:
        self._buf.clear()


# -- serial --------------------------------------------------------------------------------------
class _SerialProtocol(asyncio.Protocol):
    def __init__(self, chunks: _InputBuffer) -> None:
        self._chunks = chunks

    def data_received(self, data: bytes) -> None:
        self._chunks.put(bytes(data))

    def connection_lost(self, exc: Exception | None) -> None:
        self._chunks.close(exc)


def _serial_open_hint(exc: BaseException) -> str:
    code = getattr(exc, "errno", None)
    if code == errno.EACCES:
        return "permission denied: add your user to the 'dialout' group (then log in again)"
    if code == errno.ENOENT:
        return "no such device: is the adapter plugged in, is the path right (ls /dev/tty*)?"
    if code == errno.EBUSY:
        return "the port is busy: another program has it open"
    return _SERIAL_HINT


class SerialTransport(Lms2xxTransport):
    """A serial port through pyserial-asyncio-fast (8N1, fixed by the LMS2xx)."""

    def __init__(self, device: str, baud: int = 9600) -> None:
        self.device = device
        self.description = device
        self._baud = check_baud(baud)
        self._chunks = _InputBuffer()
        self._transport: Any = None  # serial_asyncio_fast.SerialTransport (untyped library)

    @property
    def is_open(self) -> bool:
        return self._transport is not None and not self._chunks.closed

    @property
    def baud(self) -> int | None:
        return self._baud

    @property
    def can_set_baud(self) -> bool:
        return True

    async def open(self) -> None:
        import serial
        import serial_asyncio_fast

        if self.is_open:
            return
        if self._transport is not None:  # the library already gave up on it (link lost)
            self._transport.close()
            self._transport = None
        self._chunks = _InputBuffer()
        chunks = self._chunks
        loop = asyncio.get_running_loop()
        try:
            transport, _ = await serial_asyncio_fast.create_serial_connection(
                loop,
                lambda: _SerialProtocol(chunks),
                self.device,
                baudrate=self._baud,
                bytesize=serial.EIGHTBITS,
                parity=serial.PARITY_NONE,
                stopbits=serial.STOPBITS_ONE,
                xonxoff=False,
                rtscts=False,
                exclusive=True,  # a second program on the same port would steal our bytes
            )
        except (OSError, serial.SerialException, ValueError) as exc:
            raise TransportError(
                f"cannot open serial port {self.device} at {self._baud} baud: {exc}; "
                f"{_serial_open_hint(exc)}"
            ) from exc
        self._transport = transport

    async def close(self) -> None:
        transport, self._transport = self._transport, None
        if transport is not None:
            transport.close()
            # The library flushes and closes the port in the background, then reports
            # connection_lost: wait for it so a reopen finds the port (and its lock) free.
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._chunks.closed_event.wait(), _CLOSE_WAIT_S)
        self._chunks.close(None)

    async def read(self) -> bytes:
        return await self.read_at_least(1)

    def release_held(self) -> None:
        self._chunks.release()

    async def read_at_least(self, count: int) -> bytes:
        if self._transport is None:
            raise TransportClosedError(f"serial port {self.device} is not open")
        data = await self._chunks.get(count)
        if data is None:
            reason = self._chunks.closed_reason
            raise TransportClosedError(
                f"serial port {self.device} closed"
                + (f": {reason}" if reason else "")
                + f"; {_SERIAL_HINT}"
            ) from reason
        return data

    async def write(self, data: bytes) -> None:
        if self._transport is None or self._chunks.closed:
            raise TransportClosedError(f"serial port {self.device} is not open")
        try:
            self._transport.write(data)
        except (OSError, RuntimeError) as exc:
            raise TransportError(f"cannot write to {self.device}: {exc}; {_SERIAL_HINT}") from exc

    async def _drain(self) -> None:
        # The baud change must not catch bytes still in our buffer or the UART's FIFO.
        transport = self._transport
        if transport is None:
            return
        while transport.get_write_buffer_size() > 0 and not self._chunks.closed:
            await asyncio.sleep(0.001)
        port = transport.serial
        if port is not None:
            await asyncio.get_running_loop().run_in_executor(None, port.flush)

    async def set_baud(self, baud: int) -> None:
        check_baud(baud)
        if self._transport is None:
            self._baud = baud
            return
        await self._drain()
        port = self._transport.serial
        try:
            port.baudrate = baud
        except (OSError, ValueError) as exc:
            raise TransportError(
                f"cannot set {self.device} to {baud} baud: {exc}; does the adapter support "
                "this rate (500 kBd needs an RS-422 adapter that can)?"
            ) from exc
        self._baud = baud

    async def discard_input(self) -> None:
        self._chunks.drain()
        port = None if self._transport is None else self._transport.serial
        if port is not None:
            with contextlib.suppress(OSError):
                port.reset_input_buffer()


# -- TCP (serial-to-Ethernet converter) ----------------------------------------------------------
class _TcpProtocol(asyncio.Protocol):
    """Received bytes into an :class:`_InputBuffer`; write flow control for ``drain``."""

    def __init__(self) -> None:
        self.input = _InputBuffer()
        self._resume: asyncio.Future[None] | None = None  # set while the socket is full

    def data_received(self, data: bytes) -> None:
        self.input.put(data)

    def eof_received(self) -> bool | None:
        return None  # close the transport: connection_lost follows

    def connection_lost(self, exc: Exception | None) -> None:
        self.input.close(exc)
        self._wake_writer(exc)

    def pause_writing(self) -> None:
        if self._resume is None:
            self._resume = asyncio.get_running_loop().create_future()

    def resume_writing(self) -> None:
        self._wake_writer(None)

    def _wake_writer(self, exc: Exception | None) -> None:
        resume, self._resume = self._resume, None
        if resume is not None and not resume.done():
            if exc is None:
                resume.set_result(None)
            else:
                resume.set_exception(ConnectionError(str(exc)))

    async def drain(self) -> None:
        """Wait while the socket's send buffer is over its high-water mark."""
        if self.input.closed:
            raise ConnectionError("connection lost")
        if self._resume is not None:
            await asyncio.shield(self._resume)


class TcpTransport(Lms2xxTransport):
    """A TCP connection to a serial-to-Ethernet converter in front of the scanner.

    ``on_set_baud``: "ignore" records the requested rate (the converter is assumed to follow, or is
    reconfigured by other means) and logs it; "error" raises :class:`TransportError`.
    ``line_baud`` is the converter's serial rate when known (used only for timing estimates).
    ``write_timeout_s`` bounds how long :meth:`write` waits for the socket to take the bytes: a
    converter that stopped reading (hung, or the path to it gone without a reset) would otherwise
    block the client forever. On expiry the connection is dropped and
    :class:`TransportClosedError` raised, so the client reconnects.
    """

    def __init__(
        self,
        host: str,
        port: int,
        *,
        connect_timeout_s: float = 3.0,
        on_set_baud: Literal["ignore", "error"] = "ignore",
        line_baud: int | None = None,
        write_timeout_s: float = 3.0,
    ) -> None:
        if not write_timeout_s > 0:
            raise ConfigError(f"TCP write timeout must be positive, got {write_timeout_s}")
        self.host = host
        self.port = port
        self.description = f"tcp {host}:{port}"
        self.connect_timeout_s = connect_timeout_s
        self.on_set_baud = on_set_baud
        self.write_timeout_s = write_timeout_s
        self._baud = line_baud
        self._transport: asyncio.Transport | None = None
        self._protocol: _TcpProtocol | None = None

    @property
    def is_open(self) -> bool:
        return self._transport is not None and not self._transport.is_closing()

    @property
    def baud(self) -> int | None:
        return self._baud

    @property
    def can_set_baud(self) -> bool:
        return False

    async def open(self) -> None:
        if self.is_open:
            return
        loop = asyncio.get_running_loop()
        try:
            async with asyncio.timeout(self.connect_timeout_s):
                transport, protocol = await loop.create_connection(
                    _TcpProtocol, self.host, self.port
                )
        except (OSError, TimeoutError) as exc:
            raise TransportError(
                f"cannot connect to {self.description}: {exc or 'timed out'}; check that the "
                "serial-to-Ethernet converter is powered, its address and port, and the network"
            ) from exc
        self._transport, self._protocol = transport, protocol

    async def close(self) -> None:
        transport, self._transport = self._transport, None
        protocol, self._protocol = self._protocol, None
        if transport is not None and protocol is not None:
            transport.close()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(protocol.input.closed_event.wait(), _CLOSE_WAIT_S)

    async def read(self) -> bytes:
        return await self.read_at_least(1)

    def release_held(self) -> None:
        if self._protocol is not None:
            self._protocol.input.release()

    async def read_at_least(self, count: int) -> bytes:
        protocol = self._protocol
        if protocol is None:
            raise TransportClosedError(f"{self.description} is not connected")
        data = await protocol.input.get(count)
        if data is None:
            reason = protocol.input.closed_reason
            if reason is not None:
                raise TransportClosedError(
                    f"{self.description} failed while reading: {reason}; check the converter "
                    "and network"
                ) from reason
            raise TransportClosedError(
                f"{self.description} closed by the converter; check its power and that no other "
                "client took the connection"
            )
        return data

    async def write(self, data: bytes) -> None:
        transport, protocol = self._transport, self._protocol
        if transport is None or protocol is None or transport.is_closing():
            raise TransportClosedError(f"{self.description} is not connected")
        try:
            transport.write(data)
            async with asyncio.timeout(self.write_timeout_s):
                await protocol.drain()
        except TimeoutError as exc:
            transport.abort()  # wedged: drop it, the reader sees the end and we reconnect
            raise TransportClosedError(
                f"{self.description} took no data for {self.write_timeout_s:g} s; dropped the "
                "connection: check that the converter is powered and reachable, and that no "
                "other client holds it"
            ) from exc
        except (OSError, ConnectionError) as exc:
            raise TransportClosedError(
                f"{self.description} failed while writing: {exc}; check the converter and network"
            ) from exc

    async def set_baud(self, baud: int) -> None:
        check_baud(baud)
        if self.on_set_baud == "error":
            raise TransportError(
                f"{self.description} cannot change the converter's serial rate to {baud} baud "
                "through the socket; configure the converter instead"
            )
        log.info("%s: baud %s requested; the converter's own rate is not changed", self, baud)
        self._baud = baud

    def __str__(self) -> str:
        return self.description


# -- in-memory pair ------------------------------------------------------------------------------
@dataclass(slots=True)
class _Line:
    """What both ends of a memory pair share."""

    garble_on_baud_mismatch: bool
    closed: bool = False


def garble(data: bytes) -> bytes:
    """What a receiver at the wrong rate makes of ``data``: fewer bytes, none of them right."""
    return bytes((b ^ 0x5A) | 0x01 for b in data[::2])


class MemoryTransport(Lms2xxTransport):
    """One end of an in-process byte pipe. Make a pair with :func:`memory_pair`."""

    def __init__(self, name: str, line: _Line, baud: int | None) -> None:
        self.description = f"memory:{name}"
        self._line = line
        self._baud = baud
        self._chunks = _ChunkQueue()
        self._open = True
        self.peer: MemoryTransport | None = None
        self.bytes_written = 0

    @property
    def is_open(self) -> bool:
        return self._open and not self._line.closed

    @property
    def baud(self) -> int | None:
        return self._baud

    @property
    def can_set_baud(self) -> bool:
        return True

    async def open(self) -> None:
        if self._line.closed:
            raise TransportClosedError(f"{self.description}: the peer has hung up")
        self._open = True

    async def close(self) -> None:
        self._open = False
        self._line.closed = True
        self._chunks.close(None)
        if self.peer is not None:
            self.peer._chunks.close(None)

    def hang_up(self) -> None:
        """Break the link from this end (as a pulled cable would); synchronous for tests."""
        self._open = False
        self._line.closed = True
        self._chunks.close(None)
        if self.peer is not None:
            self.peer._chunks.close(None)

    async def read(self) -> bytes:
        if not self._open:
            raise TransportClosedError(f"{self.description} is not open")
        data = await self._chunks.get()
        if data is None:
            raise TransportClosedError(f"{self.description}: the link was closed")
        return data

    def write_nowait(self, data: bytes) -> None:
        """Send ``data`` to the peer; raises :class:`TransportClosedError` on a closed link."""
        if not self.is_open or self.peer is None:
            raise TransportClosedError(f"{self.description}: the link was closed")
        self.bytes_written += len(data)
        peer = self.peer
        mismatch = (
            self._line.garble_on_baud_mismatch
            and self._baud is not None
            and peer._baud is not None
            and self._baud != peer._baud
        )
        peer._chunks.put(garble(data) if mismatch else bytes(data))

    async def write(self, data: bytes) -> None:
        self.write_nowait(data)

    async def set_baud(self, baud: int) -> None:
        self._baud = check_baud(baud)

    def set_baud_nowait(self, baud: int) -> None:
        self._baud = check_baud(baud)

    async def discard_input(self) -> None:
        self._chunks.drain()


def memory_pair(
    *,
    host_baud: int | None = 9600,
    device_baud: int | None = 9600,
    garble_on_baud_mismatch: bool = True,
) -> tuple[MemoryTransport, MemoryTransport]:
    """Two connected in-memory ends: (host side for the client, device side for a mock sensor)."""
    line = _Line(garble_on_baud_mismatch=garble_on_baud_mismatch)
    host = MemoryTransport("host", line, host_baud)
    device = MemoryTransport("device", line, device_baud)
    host.peer, device.peer = device, host
    return host, device


# -- configuration -------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class TransportConfig:
    """Which backend to open, as configuration gives it.

    ``kind`` "serial" needs ``device``; "tcp" needs ``host`` and ``port``.
    """

    kind: Literal["serial", "tcp"]
    device: str | None = None
    baud: int = 9600
    host: str | None = None
    port: int | None = None
    tcp_on_set_baud: Literal["ignore", "error"] = "ignore"
    connect_timeout_s: float = 3.0
    tcp_write_timeout_s: float = 3.0


def transport_from_config(config: TransportConfig) -> Lms2xxTransport:
    """Build (not open) the transport ``config`` names."""
    if config.kind == "serial":
        if not config.device:
            raise ConfigError("scanner transport 'serial' needs a device path (e.g. /dev/ttyUSB0)")
        return SerialTransport(config.device, check_baud(config.baud))
    if config.kind == "tcp":
        if not config.host or config.port is None:
            raise ConfigError("scanner transport 'tcp' needs host and port (e.g. 10.0.0.7:4001)")
        return TcpTransport(
            config.host,
            config.port,
            connect_timeout_s=config.connect_timeout_s,
            on_set_baud=config.tcp_on_set_baud,
            write_timeout_s=config.tcp_write_timeout_s,
        )
    raise ConfigError(f"unknown scanner transport {config.kind!r} (use 'serial' or 'tcp')")


def parse_host_port(text: str) -> tuple[str, int]:
    """Split "HOST:PORT" (IPv6 as "[::1]:4001") or raise :class:`ConfigError`."""
    host, sep, port_text = text.rpartition(":")
    if not sep or not host or not port_text.isdigit():
        raise ConfigError(f"expected HOST:PORT, got {text!r} (e.g. 192.168.0.10:4001)")
    port = int(port_text)
    if not 0 < port < 65536:
        raise ConfigError(f"TCP port {port} out of range 1..65535 in {text!r}")
    return host.strip("[]"), port


TransportFactory = Callable[[], Lms2xxTransport]
