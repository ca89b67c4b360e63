"""`selfprotect scan` as a subprocess against the mock LMS291 served over TCP by this test."""

from __future__ import annotations

import asyncio
import json
import math
import socket
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion.cli.scan_cmd import scan_summary, scan_to_json
from drivers.lms2xx.scan import Scan, SpecialValue
from sitl_mock.lms291.servers import TcpScannerServer, monotonic_clock

pytestmark = pytest.mark.timeout(60)

REPO = Path(__file__).resolve().parents[2]


async def run_cli(*args: str, timeout_s: float = 40.0) -> tuple[int, str, str]:
    proc = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "companion.cli.main",
        "scan",
        *args,
        cwd=REPO,
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.PIPE,
    )
    try:
        out, err = await asyncio.wait_for(proc.communicate(), timeout_s)
    except TimeoutError:
        proc.kill()
        await proc.wait()
        raise
    assert proc.returncode is not None
    return proc.returncode, out.decode(), err.decode()


async def test_scan_json_prints_three_valid_lines(mock_kit: Any) -> None:
    emu = mock_kit.emulator()
    async with TcpScannerServer(emu, monotonic_clock()) as server:
        code, out, err = await run_cli(
            "--tcp", f"127.0.0.1:{server.port}", "--count", "3", "--json"
        )
    assert code == 0, err
    lines = out.splitlines()
    assert len(lines) == 3
    for line in lines:
        obj = json.loads(line)
        assert obj["unit"] == "cm" and obj["status"] == 0x10
        assert isinstance(obj["received_s"], float)
        ranges, codes, angles = obj["ranges_m"], obj["codes"], obj["angles_deg"]
        assert len(ranges) == len(codes) == len(angles) == 361
        for r, c, a in zip(ranges, codes, angles, strict=True):
            assert (r is None) == (c is not None)
            if 30 < a < 150:
                assert c is None
                assert r == pytest.approx(mock_kit.wall_m / math.sin(math.radians(a)), abs=0.11)
            if a < 24 or a > 156:
                assert c == "NO_ECHO"
    assert "LMS291" in err  # what initialisation found goes to stderr


async def test_scan_human_output_and_options(mock_kit: Any) -> None:
    emu = mock_kit.emulator()
    async with TcpScannerServer(emu, monotonic_clock()) as server:
        code, out, err = await run_cli(
            "--tcp",
            f"127.0.0.1:{server.port}",
            "--count",
            "2",
            "--angle",
            "100",
            "--resolution",
            "1",
            "--target-baud",
            "500000",
        )
    assert code == 0, err
    lines = out.splitlines()
    assert len(lines) == 2
    assert all(" 101 values " in line and "nearest 9.9" in line for line in lines)
    assert emu.baud == 500000 and emu.variant.angle_deg == 100


async def test_scan_reports_a_dead_port_plainly() -> None:
    # A bound socket that never listens: a connect to it is refused, and no other process (a
    # parallel test worker) can take the port meanwhile, as it could a closed one's.
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as held:
        held.bind(("127.0.0.1", 0))
        port = held.getsockname()[1]
        code, out, err = await run_cli("--tcp", f"127.0.0.1:{port}", "--count", "1")
    assert code == 1 and out == ""
    assert f"cannot connect to tcp 127.0.0.1:{port}" in err


def test_json_and_summary_of_a_scan() -> None:
    codes = np.zeros(3, dtype=np.uint8)
    codes[1] = SpecialValue.DAZZLED
    scan = Scan(
        ranges_m=np.array([1.5, np.nan, 2.0]),
        codes=codes,
        angles_rad=np.deg2rad([0.0, 90.0, 180.0]),
        unit="mm",
        status=0x10,
        received_s=12.5,
    )
    obj = scan_to_json(scan)
    assert obj["ranges_m"] == [1.5, None, 2.0]
    assert obj["codes"] == [None, "DAZZLED", None]
    assert obj["angles_deg"] == [0.0, 90.0, 180.0]
    json.dumps(obj)  # serialisable
    line = scan_summary(4, scan)
    assert "valid 2/3" in line and "nearest 1.500 m at 0.00 deg" in line


async def test_scan_over_a_pty_switches_to_target_baud(mock_kit: Any, tmp_path: Path) -> None:
    from sitl_mock.lms291.servers import PtyScannerEndpoint

    emu = mock_kit.emulator()
    async with PtyScannerEndpoint(emu, monotonic_clock(), tmp_path / "lms") as pty:
        code, out, err = await run_cli(
            # the mock shares this test's event loop: give the client a busy host's slack
            "--port",
            pty.path,
            "--count",
            "2",
            "--json",
            "--host-latency",
            "0.3",
        )
    assert emu.baud == 38400  # the CLI's serial default target
    assert code == 0, err
    assert len(out.splitlines()) == 2
    assert "found at 9600 baud, streaming at 38400 baud" in err


async def test_scan_against_mock_scanner_subprocess() -> None:
    """Both ends as `selfprotect` subprocesses: the mock announces its endpoint first."""
    mock = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "companion.cli.main",
        "mock-scanner",
        "--tcp",
        "127.0.0.1:0",
        "--static",
        "--duration",
        "30",
        cwd=REPO,
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.DEVNULL,
    )
    try:
        assert mock.stdout is not None
        line = (await asyncio.wait_for(mock.stdout.readline(), 20)).decode().strip()
        assert line.startswith("tcp "), line
        code, out, err = await run_cli("--tcp", line.split()[1], "--count", "3", "--json")
        assert code == 0, err
        objs = [json.loads(x) for x in out.splitlines()]
        assert len(objs) == 3 and all(len(o["ranges_m"]) == len(o["codes"]) for o in objs)
    finally:
        mock.kill()
        await mock.wait()
