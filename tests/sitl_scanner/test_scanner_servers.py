"""The TCP server and the pty endpoint, from a real socket and a real pyserial client, and the
`selfprotect mock-scanner` command as a subprocess."""

from __future__ import annotations

import asyncio
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import serial

from drivers.lms2xx import requests as rq
from drivers.lms2xx.codec import Lms2xxCodec, Telegram
from drivers.lms2xx.replies import (
    MeasuredValues,
    PowerOn,
    Reply,
    StatusReply,
    TypeReply,
    decode_reply,
)
from sitl_mock.lms291 import EmulatorConfig, FaultConfig
from sitl_mock.lms291.factory import emulator_for_scenario
from sitl_mock.lms291.servers import PtyScannerEndpoint, TcpScannerServer, monotonic_clock
from sitl_mock.scenario import load_scenario

REPO = Path(__file__).resolve().parents[2]


def _emulator(**kw):  # type: ignore[no-untyped-def]
    clock = monotonic_clock()
    emu = emulator_for_scenario(
        load_scenario("head_on"), config=EmulatorConfig(boot_delay_s=0.01), start_s=clock(), **kw
    )
    return emu, clock


async def _read_replies(reader: asyncio.StreamReader, want: int, timeout_s: float) -> list[Reply]:
    codec = Lms2xxCodec("host")
    out: list[Reply] = []
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout_s
    while len(out) < want and loop.time() < end:
        try:
            data = await asyncio.wait_for(reader.read(4096), max(0.01, end - loop.time()))
        except TimeoutError:
            break
        if not data:
            break
        out += [decode_reply(e) for e in codec.feed(data) if isinstance(e, Telegram)]
    return out


async def test_tcp_server_status_and_stream() -> None:
    emu, clock = _emulator()
    async with TcpScannerServer(emu, clock, "127.0.0.1", 0) as server:
        assert server.port > 0 and server.endpoint == f"tcp 127.0.0.1:{server.port}"
        await asyncio.sleep(0.1)  # the 90h goes out while nobody listens: lost, like a converter
        reader, writer = await asyncio.open_connection("127.0.0.1", server.port)
        writer.write(rq.request_status())
        (st,) = await _read_replies(reader, 1, 3.0)
        assert isinstance(st, StatusReply) and st.baud == 9600
        writer.write(rq.set_baud(500000))
        await _read_replies(reader, 1, 3.0)
        writer.write(rq.start_continuous())
        replies = await _read_replies(reader, 6, 5.0)
        scans = [r for r in replies if isinstance(r, MeasuredValues)]
        assert len(scans) >= 4 and scans[0].n_values == 361
        writer.close()
        await writer.wait_closed()
    assert server.stats.connections == 1 and server.stats.bytes_out > 0


async def test_tcp_disconnect_fault_closes_the_connection() -> None:
    emu, clock = _emulator(faults=FaultConfig(disconnect_after_s=0.3))
    async with TcpScannerServer(emu, clock) as server:
        reader, writer = await asyncio.open_connection("127.0.0.1", server.port)
        data = await asyncio.wait_for(reader.read(), 5.0)  # returns at EOF (the hang-up)
        assert isinstance(data, bytes)
        writer.close()
        assert emu.faults.counters.disconnects == 1 and server.stats.disconnects == 1
        # the sensor keeps running: a new connection is served
        reader, writer = await asyncio.open_connection("127.0.0.1", server.port)
        writer.write(rq.request_type())
        (t,) = await _read_replies(reader, 1, 3.0)
        assert isinstance(t, TypeReply)
        writer.close()


def _serial_replies(port: serial.Serial, want: int, timeout_s: float) -> list[Reply]:
    codec = Lms2xxCodec("host")
    out: list[Reply] = []
    end = time.monotonic() + timeout_s
    while len(out) < want and time.monotonic() < end:
        data = port.read(4096)
        out += [decode_reply(e) for e in codec.feed(data) if isinstance(e, Telegram)]
    return out


async def test_pty_with_pyserial_and_baud_switch(tmp_path: Path) -> None:
    emu, clock = _emulator()
    link = tmp_path / "lms291-mock"
    async with PtyScannerEndpoint(emu, clock, link) as pty:
        assert link.is_symlink() and os.readlink(link).startswith("/dev/pts/")
        assert pty.endpoint == f"pty {link}"
        await asyncio.sleep(0.2)

        def client() -> tuple[list[Reply], list[Reply], list[Reply], int | None]:
            with serial.Serial(str(link), 9600, timeout=0.05) as port:
                port.reset_input_buffer()
                port.write(rq.request_status())
                first = _serial_replies(port, 1, 3.0)
                port.baudrate = 38400  # wrong: the sensor still runs at 9600
                seen_rate = pty.host_baud()
                port.write(rq.request_type())
                wrong = _serial_replies(port, 1, 1.0)
                port.baudrate = 9600
                port.write(rq.set_baud(38400))
                _serial_replies(port, 1, 3.0)
                port.baudrate = 38400
                port.write(rq.request_type())
                after = _serial_replies(port, 1, 3.0)
                return first, wrong, after, seen_rate

        first, wrong, after, seen_rate = await asyncio.to_thread(client)
    assert isinstance(first[0], StatusReply)
    assert seen_rate == 38400  # read back from the slave with tcgetattr
    assert wrong == [] and emu.stats.garbled_bytes_in > 0
    assert isinstance(after[0], TypeReply)
    assert not link.exists()


async def test_pty_hang_up_keeps_the_path(tmp_path: Path) -> None:
    emu, clock = _emulator(faults=FaultConfig(disconnect_after_s=0.3))
    link = tmp_path / "scanner"
    async with PtyScannerEndpoint(emu, clock, link) as pty:
        for _ in range(100):
            await asyncio.sleep(0.02)
            if emu.faults.counters.disconnects:
                break
        assert emu.faults.counters.disconnects == 1
        assert pty.stats.disconnects == 1 and pty.stats.connections == 2  # reopened once
        assert link.is_symlink() and os.readlink(link) == pty.slave_name

        def client() -> list[Reply]:
            with serial.Serial(str(link), 9600, timeout=0.05) as port:
                port.write(rq.request_type())
                return _serial_replies(port, 1, 3.0)

        assert isinstance((await asyncio.to_thread(client))[0], TypeReply)


def test_cli_subprocess_prints_endpoints_and_serves(tmp_path: Path) -> None:
    link = tmp_path / "lms291-cli"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "companion.cli.main",
            "mock-scanner",
            "--tcp",
            "127.0.0.1:0",
            "--pty",
            str(link),
            "--world",
            "crossing",
            "--boot-delay",
            "0.5",
            "--duration",
            "30",
        ],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        lines = [proc.stdout.readline().strip() for _ in range(3)]
        assert lines[0].startswith("tcp 127.0.0.1:") and lines[1] == f"pty {link}"
        assert lines[2] == "ready"
        port = int(lines[0].rsplit(":", 1)[1])
        with socket.create_connection(("127.0.0.1", port), timeout=5.0) as s:
            s.settimeout(0.1)
            codec = Lms2xxCodec("host")
            replies: list[Reply] = []
            start = time.monotonic()
            sent = False
            while time.monotonic() < start + 8.0:
                if any(isinstance(r, TypeReply) for r in replies):
                    break
                try:
                    data = s.recv(4096)
                except TimeoutError:
                    data = b""
                replies += [decode_reply(e) for e in codec.feed(data) if isinstance(e, Telegram)]
                # ask once the sensor has booted (its 90h seen, or surely over on a slow machine)
                booted = any(isinstance(r, PowerOn) for r in replies)
                if not sent and (booted or time.monotonic() > start + 2.0):
                    s.sendall(rq.request_type())
                    sent = True
            assert any(isinstance(r, TypeReply) for r in replies)
    finally:
        proc.terminate()
        code = proc.wait(10)
    assert code == 0
    assert proc.stderr is not None and "requests" in proc.stderr.read()


def test_tcp_server_closes_with_a_client_connected_without_a_traceback() -> None:
    # `selfprotect mock-scanner` stopped (SIGTERM) while the daemon was connected printed an
    # asyncio "Exception in callback ... connection_made" CancelledError traceback: close()
    # left the connection's handler running, and asyncio.run() cancelled it at exit.
    reported: list[dict[str, object]] = []
    handler_done: list[bool] = []

    async def main() -> None:
        asyncio.get_running_loop().set_exception_handler(lambda _loop, ctx: reported.append(ctx))
        emu, clock = _emulator()
        server = TcpScannerServer(emu, clock, "127.0.0.1", 0)
        await server.start()
        _reader, writer = await asyncio.open_connection("127.0.0.1", server.port)
        for _ in range(100):  # until the server has accepted it
            if server.stats.connections:
                break
            await asyncio.sleep(0.01)
        assert server.stats.connections == 1
        clients = set(server._clients)
        assert len(clients) == 1
        await server.close()
        handler_done.append(all(t.done() for t in clients))
        writer.close()

    asyncio.run(main())
    assert handler_done == [True]
    assert reported == [], reported
