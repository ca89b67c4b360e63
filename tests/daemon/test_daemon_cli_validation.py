"""Command-line options a review found looping forever, misleading or leaving files behind:
each is now refused up front (argparse's usage error, status 2, or a message naming it)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from companion.cli.main import main
from companion.errors import ConfigError, TransportError

ROOT = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.timeout(180)


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "companion.cli.main", *args],
        capture_output=True, text=True, timeout=150, cwd=ROOT,
    )  # fmt: skip


@pytest.mark.parametrize(
    "args",
    [
        ["--timeout", "0"],
        ["--timeout", "-1"],
        ["--timeout", "nan"],
        ["--timeout", "inf"],
        ["--host-latency", "-5"],
        ["--host-latency", "nan"],
    ],
)
def test_scan_timeouts_are_validated(args: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(["scan", "--tcp", "127.0.0.1:1", *args])
    assert info.value.code == 2
    assert f"argument {args[0]}" in capsys.readouterr().err


def test_mock_durations_are_validated(capsys: pytest.CaptureFixture[str]) -> None:
    for command in ("mock-vehicle", "mock-scanner"):
        for value in ("nan", "0", "-3"):
            with pytest.raises(SystemExit) as info:
                main([command, "--duration", value])
            assert info.value.code == 2
            assert "argument --duration" in capsys.readouterr().err


def test_mock_vehicle_port_ranges_name_the_mode() -> None:
    from sitl_mock.autopilot.udp import parse_endpoint

    with pytest.raises(ConfigError, match=r"port 99999 out of range \(udpin needs 0-65535\)"):
        parse_endpoint("udpin:127.0.0.1:99999")
    with pytest.raises(ConfigError, match=r"\(udpout needs 1-65535\)"):
        parse_endpoint("udpout:127.0.0.1:0")
    assert parse_endpoint("udpin:127.0.0.1:0").port == 0


async def test_a_pty_link_that_cannot_be_made_leaves_nothing_behind(tmp_path: Path) -> None:
    from sitl_mock.lms291 import EmulatorConfig
    from sitl_mock.lms291.factory import emulator_for_scenario
    from sitl_mock.lms291.servers import PtyScannerEndpoint, monotonic_clock
    from sitl_mock.scenario import load_scenario

    clock = monotonic_clock()
    emu = emulator_for_scenario(
        load_scenario("head_on"), config=EmulatorConfig(boot_delay_s=0.01), start_s=clock()
    )
    folder = tmp_path / "dir"
    folder.mkdir()
    with pytest.raises(TransportError, match="cannot link"):
        async with PtyScannerEndpoint(emu, clock, folder):
            pass
    assert sorted(os.listdir(tmp_path)) == ["dir"]  # no .dir.<pid>.tmp symlink


def test_sim_workdir_that_is_a_file_is_named(tmp_path: Path) -> None:
    a_file = tmp_path / "passwd"
    a_file.write_text("x\n")
    out = _cli("sim", "--fast", "--workdir", str(a_file), "--duration", "1", "--no-progress")
    assert out.returncode == 1, out.stderr
    assert "Traceback" not in out.stderr
    assert f"--workdir: {a_file} exists and is not a directory" in out.stderr


def test_plot_paths_are_the_files_written(tmp_path: Path) -> None:
    from companion.protection.plot import png_path

    assert png_path("/tmp") == Path("/tmp.png")
    assert png_path(tmp_path / "fig.svg") == tmp_path / "fig.svg"
    out = _cli("solve", "--plot", str(tmp_path / "fig4"))
    assert out.returncode == 0, out.stderr
    assert f"wrote {tmp_path / 'fig4.png'}:" in out.stdout
    assert (tmp_path / "fig4.png").is_file()
