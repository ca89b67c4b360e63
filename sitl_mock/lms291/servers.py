"""The mock LMS291's edges: a TCP server (a serial-to-Ethernet converter) and a pty (a serial
port), each driving one :class:`Lms291Emulator` in real time with asyncio.

A pump polls the emulator at its ``next_event_s`` (at least every 20 ms, at most every 0.5 ms)
and writes what it sent; bytes from the host go to ``receive`` at once. The emulator runs on
``clock`` (scenario seconds); the simulator passes its own, standalone use counts from the start.

- TCP: one host at a time (a newer connection replaces the older one, as converters do). The
  sensor keeps running while nobody is connected; what it sends then is lost.
- pty: a pty pair with a stable symlink to the slave (e.g. ``/tmp/lms291-mock -> /dev/pts/7``).
  The emulator keeps a slave fd open, so the pty survives the host closing and reopening the
  port, and reads the rate the host set on it with ``termios.tcgetattr``: a host at the wrong
  baud receives junk and sends junk, as on a real line. Master and slave are raw (no echo).
- A disconnect fault closes the TCP connection, or hangs the pty up (closes it and opens a new
  one behind the same symlink; the host must reopen the path).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import termios
import time
import tty
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from companion.errors import TransportError
from sitl_mock.lms291.emulator import Lms291Emulator

log = logging.getLogger(__name__)

Clock = Callable[[], float]

_MIN_SLEEP_S = 0.0005
_MAX_SLEEP_S = 0.02
_CLIENT_EXIT_S = 1.0  # close(): how long a hung-up connection's handler gets to return

_BAUD_BY_TERMIOS: dict[int, int] = {
    getattr(termios, f"B{b}"): b
    for b in (
        1200,
        2400,
        4800,
        9600,
        19200,
        38400,
        57600,
        115200,
        230400,
        460800,
        500000,
        576000,
        921600,
        1000000,
    )
    if hasattr(termios, f"B{b}")
}


def monotonic_clock() -> Clock:
    """Seconds since this call: the standalone scanner's scenario time."""
    t0 = time.monotonic()
    return lambda: time.monotonic() - t0


@dataclass(slots=True)
class EdgeStats:
    connections: int = 0  # TCP: clients accepted; pty: ptys opened (1 + hang-ups)
    bytes_in: int = 0
    bytes_out: int = 0
    bytes_lost: int = 0  # sent while no host was connected, or the pty buffer was full
    disconnects: int = 0  # hang-ups the fault injector asked for


class _Pump:
    """Moves the emulator's output to ``write`` in real time and wakes on host input."""

    def __init__(
        self,
        emulator: Lms291Emulator,
        clock: Clock,
        write: Callable[[bytes], None],
        host_baud: Callable[[], int | None],
        hang_up: Callable[[], None],
        stats: EdgeStats,
    ) -> None:
        self.emulator = emulator
        self.clock = clock
        self.write = write
        self.host_baud = host_baud
        self.hang_up = hang_up
        self.stats = stats
        self._wake = asyncio.Event()
        self._started_s = clock()

    def feed(self, data: bytes) -> None:
        self.stats.bytes_in += len(data)
        self.emulator.receive(data, self.clock(), self.host_baud())
        self._wake.set()

    async def run(self) -> None:
        emu = self.emulator
        while True:
            now = self.clock()
            out = emu.poll(now, self.host_baud())
            if out:
                self.write(out)
            elapsed = now - self._started_s
            if emu.faults.disconnect_due(elapsed, emu.faults.counters.disconnects):
                emu.faults.count_disconnect()
                self.stats.disconnects += 1
                self.hang_up()
            nxt = emu.next_event_s()
            wait = _MAX_SLEEP_S if nxt is None else min(max(nxt - now, 0.0), _MAX_SLEEP_S)
            self._wake.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._wake.wait(), max(wait, _MIN_SLEEP_S))


class TcpScannerServer:
    """Serves one emulator on ``host:port`` (port 0: an ephemeral port, see :attr:`port`)."""

    def __init__(
        self,
        emulator: Lms291Emulator,
        clock: Clock,
        host: str = "127.0.0.1",
        port: int = 0,
    ) -> None:
        self.emulator = emulator
        self.clock = clock
        self.host = host
        self.requested_port = port
        self.stats = EdgeStats()
        self._server: asyncio.Server | None = None
        self._writer: asyncio.StreamWriter | None = None
        self._pump = _Pump(emulator, clock, self._write, lambda: None, self._hang_up, self.stats)
        self._pump_task: asyncio.Task[None] | None = None
        self._port: int | None = None
        # the connection handlers still running: close() waits for them, else asyncio.run()
        # cancels them at exit and Python 3.11's StreamReaderProtocol logs a CancelledError
        # traceback for each ("Exception in callback ... connection_made")
        self._clients: set[asyncio.Task[Any]] = set()

    @property
    def port(self) -> int:
        """The bound port (the ephemeral one when 0 was asked for)."""
        if self._port is None:
            raise TransportError("the mock scanner's TCP server is not started: await start()")
        return self._port

    @property
    def endpoint(self) -> str:
        """The machine-readable ready line: ``tcp HOST:PORT``."""
        return f"tcp {self.host}:{self.port}"

    async def start(self) -> int:
        try:
            self._server = await asyncio.start_server(
                self._on_client, self.host, self.requested_port
            )
        except OSError as exc:
            raise TransportError(
                f"mock scanner cannot listen on {self.host}:{self.requested_port}: {exc}"
            ) from exc
        self._port = int(self._server.sockets[0].getsockname()[1])
        self._pump_task = asyncio.create_task(self._pump.run(), name="lms291-tcp-pump")
        return self._port

    async def close(self) -> None:
        if self._pump_task is not None:
            self._pump_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._pump_task
        self._hang_up()
        if self._server is not None:
            self._server.close()
        # hung up, each handler sees EOF and returns; one that does not is cancelled here,
        # while close() can still collect it
        clients = {t for t in self._clients if not t.done()}
        if clients:
            _done, pending = await asyncio.wait(clients, timeout=_CLIENT_EXIT_S)
            for task in pending:
                task.cancel()
            for task in pending:
                with contextlib.suppress(asyncio.CancelledError):
                    await task
        if self._server is not None:
            await self._server.wait_closed()

    async def __aenter__(self) -> TcpScannerServer:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    def _write(self, data: bytes) -> None:
        w = self._writer
        if w is None or w.is_closing():
            self.stats.bytes_lost += len(data)
            return
        w.write(data)
        self.stats.bytes_out += len(data)

    def _hang_up(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    async def _on_client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        if task is not None:
            self._clients.add(task)
            task.add_done_callback(self._clients.discard)
        self._hang_up()  # one host at a time: the newest wins
        self._writer = writer
        self.stats.connections += 1
        try:
            while True:
                data = await reader.read(4096)
                if not data:
                    break
                if self._writer is writer:
                    self._pump.feed(data)
        except (ConnectionError, OSError):
            pass
        finally:
            if self._writer is writer:
                self._writer = None
            writer.close()


class PtyScannerEndpoint:
    """Serves one emulator on a pty; ``link_path`` (optional) is a symlink to the slave."""

    def __init__(
        self, emulator: Lms291Emulator, clock: Clock, link_path: str | Path | None = None
    ) -> None:
        self.emulator = emulator
        self.clock = clock
        self.link_path = Path(link_path) if link_path is not None else None
        self.stats = EdgeStats()
        self._master = -1
        self._slave = -1
        self.slave_name = ""
        self._pump = _Pump(emulator, clock, self._write, self.host_baud, self._hang_up, self.stats)
        self._pump_task: asyncio.Task[None] | None = None

    @property
    def path(self) -> str:
        """What the host opens: the symlink if one was asked for, else the slave device."""
        return str(self.link_path) if self.link_path is not None else self.slave_name

    @property
    def endpoint(self) -> str:
        """The machine-readable ready line: ``pty PATH``."""
        return f"pty {self.path}"

    def host_baud(self) -> int | None:
        """The output rate the host set on its end of the pty (None if unknown)."""
        if self._slave < 0:
            return None
        try:
            attrs = termios.tcgetattr(self._slave)
        except termios.error:
            return None
        return _BAUD_BY_TERMIOS.get(attrs[5])

    async def start(self) -> str:
        self._open()
        self._pump_task = asyncio.create_task(self._pump.run(), name="lms291-pty-pump")
        return self.path

    async def close(self) -> None:
        if self._pump_task is not None:
            self._pump_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._pump_task
        self._close_fds()
        if self.link_path is not None and self.link_path.is_symlink():
            with contextlib.suppress(OSError):
                self.link_path.unlink()

    async def __aenter__(self) -> PtyScannerEndpoint:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    def _open(self) -> None:
        try:
            master, slave = os.openpty()
        except OSError as exc:
            raise TransportError(f"mock scanner cannot open a pty: {exc}") from exc
        # Raw both ways: no echo of the sensor's bytes back to it, no line editing, 8 bits.
        tty.setraw(master)
        tty.setraw(slave)
        attrs = termios.tcgetattr(slave)
        attrs[4] = attrs[5] = termios.B9600  # the LMS291's power-up rate
        termios.tcsetattr(slave, termios.TCSANOW, attrs)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self.slave_name = os.ttyname(slave)
        self.stats.connections += 1
        if self.link_path is not None:
            tmp = self.link_path.with_name(f".{self.link_path.name}.{os.getpid()}.tmp")
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
            try:
                os.symlink(self.slave_name, tmp)
                os.replace(tmp, self.link_path)  # atomic: the path never dangles
            except OSError as exc:
                # the replace can fail after the temporary link was made (the path is a
                # directory): it must not stay behind, next to the path asked for
                with contextlib.suppress(OSError):
                    tmp.unlink()
                self._close_fds()
                raise TransportError(
                    f"mock scanner cannot link {self.link_path} -> {self.slave_name}: {exc}"
                ) from exc
        asyncio.get_running_loop().add_reader(master, self._on_readable)

    def _close_fds(self) -> None:
        if self._master >= 0:
            with contextlib.suppress(Exception):
                asyncio.get_running_loop().remove_reader(self._master)
            os.close(self._master)
            self._master = -1
        if self._slave >= 0:
            os.close(self._slave)
            self._slave = -1

    def _on_readable(self) -> None:
        try:
            data = os.read(self._master, 4096)
        except BlockingIOError:
            return
        except OSError:
            return  # EIO: nothing to read until a host writes
        if data:
            self._pump.feed(data)

    def _write(self, data: bytes) -> None:
        if self._master < 0:
            self.stats.bytes_lost += len(data)
            return
        try:
            n = os.write(self._master, data)
        except (BlockingIOError, OSError):
            n = 0
        self.stats.bytes_out += n
        self.stats.bytes_lost += len(data) - n

    def _hang_up(self) -> None:
        """Close the pty (the host sees a hang-up) and open a new one behind the same path."""
        self._close_fds()
        self._open()
        log.info("mock LMS291 pty hung up; now %s", self.slave_name)
