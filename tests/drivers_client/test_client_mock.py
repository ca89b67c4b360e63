"""The client against the mock LMS291 (sitl_mock/lms291) over real TCP sockets and ptys.

The pty mock reads the rate the client set on the port with termios, so a wrong rate garbles
both ways, as on a real line. The world: a wall 9.9 m ahead of a level scanner.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from drivers.lms2xx.client import Lms2xxClient
from drivers.lms2xx.client_options import Lms2xxOptions
from drivers.lms2xx.scan import Scan, SpecialValue
from drivers.lms2xx.transport import SerialTransport, TcpTransport
from sitl_mock.lms291 import FaultConfig
from sitl_mock.lms291.servers import PtyScannerEndpoint, TcpScannerServer, monotonic_clock

from .conftest import take  # type: ignore[import-not-found]

pytestmark = pytest.mark.timeout(60)

# The mock's ranges: 10 mm noise (1 sigma), up to 50 mm bias in cm mode, 5 mm rounding.
RANGE_TOLERANCE_M = 0.05 + 5 * 0.010 + 0.005


# The mock and the client share one process and run in real time over real sockets/ptys. On a
# loaded 2-core machine the process can be descheduled for tens of milliseconds, more than the
# manual's 60 ms ACK window leaves after the default 50 ms host latency: an ACK that is late only
# because our own process did not run looks like a sensor that does not answer (at the wrong baud
# rate, two such misses skip the right rate). ``host_latency_s`` is the option for a busy host;
# 0.3 s keeps every deadline well clear of scheduling delays. The scan timeout is long for the
# same reason: a link loss shows as a closed connection, never as a silence to wait out.
LOADED_HOST: dict[str, Any] = {"host_latency_s": 0.3, "scan_timeout_s": 5.0}


def opts(**kw: Any) -> Lms2xxOptions:
    base: dict[str, Any] = {"reconnect_initial_s": 0.05, "reconnect_max_s": 0.5, **LOADED_HOST}
    return Lms2xxOptions(**{**base, **kw})


class StallingSerialTransport(SerialTransport):
    """A host process that is not scheduled for ``STALL_S`` after each write, as happens on a
    loaded 2-core machine (the event loop blocks: the mock's reply waits in the pty meanwhile).
    With the default 50 ms host latency the 110 ms ACK window is gone when the loop resumes and
    the right rate counts as "no answer"; ``LOADED_HOST`` leaves room for it."""

    STALL_S = 0.15

    def __init__(self, device: str, baud: int = 9600) -> None:
        super().__init__(device, baud)
        self.stalls = 0

    async def write(self, data: bytes) -> None:
        await super().write(data)
        # Once the client's ACK timer runs (a timer due now fires after the callbacks already
        # queued: the client's wait starts first), block the whole loop as a descheduled process
        # is blocked; the mock shares the loop, so the ACK goes out only after the stall.
        asyncio.get_running_loop().call_later(0.0, time.sleep, self.STALL_S)
        self.stalls += 1


async def booted(emu: Any) -> None:
    """Wait for the mock's power-on string: a request sent while it boots is ignored (as a real
    LMS does), which would spend one of the two probe attempts at the right rate."""
    while not emu.booted:
        await asyncio.sleep(0.005)


def check_wall(scan: Scan, kit: Any) -> None:
    """Ranges match the world: the wall where beams hit it, no echo where they miss."""
    deg = np.rad2deg(scan.angles_rad)
    on_wall = (deg > 30) & (deg < 150)
    assert np.all(scan.codes[on_wall] == SpecialValue.MEASURED)
    err = np.abs(scan.ranges_m[on_wall] - kit.expected_range_m(scan.angles_rad[on_wall]))
    assert float(err.max()) < RANGE_TOLERANCE_M
    off_wall = (deg < 24) | (deg > 156)
    assert np.all(scan.codes[off_wall] == SpecialValue.NO_ECHO)
    assert np.all(np.isnan(scan.ranges_m[off_wall]))


async def test_tcp_initialises_and_reads_the_world(mock_kit: Any) -> None:
    emu = mock_kit.emulator()
    async with TcpScannerServer(emu, monotonic_clock()) as server:
        t = TcpTransport("127.0.0.1", server.port)
        async with Lms2xxClient(t, opts(target_baud=500000, tcp_baud_policy="send")) as client:
            assert client.info is not None
            assert client.info.device_type.startswith("LMS291")
            assert emu.baud == 500000
            scans = await take(client, 5)
        for s in scans:
            assert s.ranges_m.shape == (361,) and s.unit == "cm"
            check_wall(s, mock_kit)
        assert [s.received_s for s in scans] == sorted(s.received_s for s in scans)
        assert not emu.streaming  # stopped on exit


async def test_tcp_default_keeps_the_converter_rate(mock_kit: Any) -> None:
    emu = mock_kit.emulator()
    async with TcpScannerServer(emu, monotonic_clock()) as server:
        t = TcpTransport("127.0.0.1", server.port)
        async with Lms2xxClient(t, opts(angle_deg=100, resolution_cdeg=100)) as client:
            assert client.info is not None and client.info.baud == 9600
            scans = await take(client, 2)
        assert emu.baud == 9600
        assert scans[0].ranges_m.shape == (101,)
        check_wall(scans[1], mock_kit)


@pytest.mark.parametrize("target_baud", [9600, 38400, 500000])
async def test_pty_at_each_rate(mock_kit: Any, tmp_path: Path, target_baud: int) -> None:
    # mm mode reaches 8.18 m: bring the wall closer for it
    mm = target_baud == 38400
    emu = mock_kit.emulator(unit="mm" if mm else "cm", wall_m=4.0 if mm else 9.9)
    link = tmp_path / "lms291"
    async with PtyScannerEndpoint(emu, monotonic_clock(), link) as pty:
        await booted(emu)
        unit = "mm" if mm else "cm"
        o = opts(target_baud=target_baud, angle_deg=100, resolution_cdeg=100, unit=unit)
        async with Lms2xxClient(SerialTransport(pty.path, 9600), o) as client:
            assert client.info is not None and client.info.baud == target_baud
            assert emu.baud == target_baud
            assert pty.host_baud() == target_baud  # the port really runs at that rate
            scans = await take(client, 2)
        for s in scans:
            assert s.unit == unit
            check_wall(s, mock_kit)
        assert client.health.crc_failures <= 2  # at most the frames our requests cut short


async def test_pty_finds_an_unknown_start_rate(mock_kit: Any, tmp_path: Path) -> None:
    emu = mock_kit.emulator()
    async with PtyScannerEndpoint(emu, monotonic_clock(), tmp_path / "lms") as pty:
        await booted(emu)
        # A first session leaves the sensor at 500 kBd ...
        async with Lms2xxClient(SerialTransport(pty.path), opts(target_baud=500000)) as first:
            assert first.info is not None and first.info.found_baud == 9600
        assert emu.baud == 500000
        # ... a second, not told, tries 9600 (garbled both ways), 19200, 38400, then 500 kBd,
        # on a host that stalls after every request as a loaded machine does.
        stalling = StallingSerialTransport(pty.path)
        second = Lms2xxClient(stalling, opts(baud=None, target_baud=None))
        async with second:
            assert second.info is not None and second.info.found_baud == 500000
            scans = await take(second, 2)
        assert emu.stats.garbled_bytes_in > 0
        assert stalling.stalls >= 7  # six wrong-rate probes and the right one, at least
        # Only the wrong-rate probes (2 attempts at each of 3 rates) may time out: none of the
        # requests at the right rate did, stalls and all.
        assert second.health.timeouts <= 6
        check_wall(scans[-1], mock_kit)


async def test_faults_lose_no_valid_frame(mock_kit: Any) -> None:
    faults = FaultConfig(crc_error_rate=0.1, drop_byte_rate=0.1, nak_rate=0.3)
    emu = mock_kit.emulator(seed=11, faults=faults)
    async with TcpScannerServer(emu, monotonic_clock()) as server:
        await booted(emu)  # the power-on string goes nowhere: nobody is connected yet
        before = emu.stats.valid_telegrams_sent
        t = TcpTransport("127.0.0.1", server.port)
        client = Lms2xxClient(t, opts(target_baud=500000, tcp_baud_policy="send"))
        async with client:
            scans = await take(client, 20)  # 20 show what 60 did (and every fault fires)
        for s in scans:
            check_wall(s, mock_kit)
        h = client.health
        counters = emu.faults.counters
        assert counters.crc_corrupted > 0 and counters.bytes_dropped > 0
        assert counters.naks_injected > 0 and h.naks == counters.naks_injected
        assert h.crc_failures >= counters.crc_corrupted
        # Every telegram the mock sent intact reached the client as a telegram ...
        assert h.telegrams == emu.stats.valid_telegrams_sent - before
        # ... and every intact streamed one became a scan (none arrived outside streaming).
        assert h.stray_scans == 0 and h.scans >= 20


async def take_across_a_hang_up(client: Lms2xxClient, emu: Any, clock: Any) -> list[Scan]:
    """Stream; after 3 scans arm the mock's disconnect fault (due at once); return the scans up
    to 5 after the reconnect. Armed from here, not at a fixed time after the mock started: a
    slow initialisation on a loaded machine must not meet the hang-up (connect() does not retry).
    """
    out: list[Scan] = []
    after = 0
    async with contextlib.aclosing(client.scans()) as it:
        async for scan in it:
            out.append(scan)
            if len(out) == 3:
                # the edge counts from its start, which is no later than now on this clock
                emu.faults.config = FaultConfig(disconnect_after_s=clock() + 0.05)
            if client.health.reconnects:
                after += 1
                if after >= 5:
                    break
    return out


async def test_tcp_disconnect_reconnects(mock_kit: Any) -> None:
    emu = mock_kit.emulator()
    clock = monotonic_clock()
    async with TcpScannerServer(emu, clock) as server:
        t = TcpTransport("127.0.0.1", server.port)
        client = Lms2xxClient(t, opts(target_baud=500000, tcp_baud_policy="send"))
        async with client:
            scans = await take_across_a_hang_up(client, emu, clock)
        assert server.stats.disconnects == 1 and server.stats.connections == 2
        assert client.health.reconnects == 1
        assert "link lost" in (client.health.last_error or "")
        check_wall(scans[-1], mock_kit)


async def test_pty_hang_up_reconnects(mock_kit: Any, tmp_path: Path) -> None:
    emu = mock_kit.emulator()
    clock = monotonic_clock()
    async with PtyScannerEndpoint(emu, clock, tmp_path / "lms") as pty:
        first_slave = pty.slave_name
        await booted(emu)
        client = Lms2xxClient(SerialTransport(pty.path), opts(target_baud=500000))
        async with client:
            scans = await take_across_a_hang_up(client, emu, clock)
        assert pty.slave_name != first_slave  # the path now leads to a new pty
        assert pty.stats.disconnects == 1
        assert client.health.reconnects == 1
        assert "link lost" in (client.health.last_error or "")  # seen as a hang-up, not silence
        check_wall(scans[-1], mock_kit)
