"""The command-line forms: run --check, sim --fast --json, replay of a .tlog."""

from __future__ import annotations

import json
import struct
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.timeout(180)


def _cli(*args: str, timeout: float = 150) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "companion.cli.main", *args],
        capture_output=True, text=True, timeout=timeout, cwd=ROOT,
    )  # fmt: skip


def test_run_check_validates_and_names_the_key(tmp_path: Path) -> None:
    ok = _cli("run", "--config", str(ROOT / "deploy" / "selfprotect.toml"), "--check")
    assert ok.returncode == 0, ok.stderr
    assert "configuration OK: mode monitor" in ok.stdout
    bad = tmp_path / "bad.toml"
    bad.write_text('mode = "protect"\n[[scanner]]\ntcp = "127.0.0.1:1"\nbaud = 9601\n')
    out = _cli("run", "--config", str(bad), "--check")
    assert out.returncode == 1
    assert "scanner[0].baud must be one of" in out.stderr
    over = _cli("run", "--config", str(ROOT / "deploy" / "selfprotect.toml"), "--check",
                "--mode", "protect", "--scanner-tcp", "10.0.0.7:4001")  # fmt: skip
    assert (
        over.returncode == 0
        and "mode protect" in over.stdout
        and "tcp:10.0.0.7:4001" in over.stdout
    )


def test_run_check_refuses_unsafe_limits_and_bad_overrides(tmp_path: Path) -> None:
    deploy = str(ROOT / "deploy" / "selfprotect.toml")
    bad = tmp_path / "lax.toml"
    bad.write_text(
        'mode = "protect"\n[[scanner]]\ntcp = "127.0.0.1:1"\n[health]\ncommand_hold_s = 60.0\n'
    )
    out = _cli("run", "--config", str(bad), "--check")
    assert out.returncode == 1 and "health.command_hold_s must be > 0 and <= 0.5" in out.stderr
    out = _cli("run", "--config", deploy, "--check", "--autopilot-url", "udpin:nohost")
    assert out.returncode == 1 and "autopilot.url must be udpin:HOST:PORT" in out.stderr
    out = _cli("run", "--config", deploy, "--check", "--encoder-interface", "socketcann")
    assert out.returncode == 2 and "--encoder-interface" in out.stderr


def test_sim_fast_json_summary() -> None:
    out = _cli("sim", "head_on", "--fast", "--json", "--compare")
    assert out.returncode == 0, out.stderr[-2000:]
    doc = json.loads(out.stdout)
    on, off = doc["protected"], doc["unprotected"]
    for key in ("collision", "min_separation_m", "activations", "first_activation_s",
                "max_accel_m_s2"):  # fmt: skip
        assert key in on and key in off
    assert off["collision"] and not on["collision"]
    assert on["activations"] >= 1 and on["fast"]
    assert on["sim_s"] / on["wall_s"] > 1.0


def test_replay_reads_a_tlog(tmp_path: Path) -> None:
    from pymavlink.dialects.v20 import common

    mav = common.MAVLink(None, srcSystem=1, srcComponent=1)
    t0 = 1_700_000_000_000_000
    blob = b""
    for k, custom in enumerate(
        (4 << 16 | 4 << 24, 4 << 16 | 4 << 24, 6 << 16)
    ):  # mission, offboard
        hb = common.MAVLink_heartbeat_message(2, 12, 129, custom, 4, 3).pack(mav)
        blob += struct.pack(">Q", t0 + k * 1_000_000) + hb
    st = common.MAVLink_statustext_message(4, b"SP avoiding", 0, 0).pack(mav)
    blob += struct.pack(">Q", t0 + 3_000_000) + st
    path = tmp_path / "flight.tlog"
    path.write_bytes(blob)
    out = _cli("replay", str(path), "--json")
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    assert doc["packets"] == 4
    assert [m for _, m in doc["modes"]] == ["AUTO.MISSION", "OFFBOARD"]
    assert doc["status_texts"][0][1] == "SP avoiding"


def test_replay_of_a_missing_file_is_a_clear_error(tmp_path: Path) -> None:
    out = _cli("replay", str(tmp_path / "nope.mcap"))
    assert out.returncode == 1
    assert "cannot open recording" in out.stderr


def test_run_check_reports_what_the_start_would_meet(tmp_path: Path) -> None:
    # A bench bring-up: each of these passed `run --check` silently ("configuration OK").
    text = (ROOT / "deploy" / "selfprotect.toml").read_text()
    missing_port = tmp_path / "port.toml"
    missing_port.write_text(text.replace('"/dev/lms291"', f'"{tmp_path / "ttyUSB9"}"'))
    out = _cli("run", "--config", str(missing_port), "--check")
    # a warning, not an error: install.sh checks before the adapter is there; the service waits
    assert out.returncode == 0, out.stderr
    assert f"warning: scanner[0].port: {tmp_path / 'ttyUSB9'} does not exist" in out.stderr
    udp = tmp_path / "udp.toml"
    udp.write_text(text.replace('"udpin:127.0.0.1:14540"', '"udp:10.0.0.2:14550"'))
    out = _cli("run", "--config", str(udp), "--check")
    assert out.returncode == 0 and "(listens on UDP 10.0.0.2:14550)" in out.stdout
    key = tmp_path / "key.toml"
    key.write_text(
        text.replace("# signing_key_file = ", f'signing_key_file = "{tmp_path / "no.key"}" # ')
    )
    out = _cli("run", "--config", str(key), "--check")
    assert out.returncode == 1
    assert "autopilot.signing_key_file: cannot read signing key file" in out.stderr
    out = _cli("run", "--check")
    assert out.returncode == 1 and "give --config FILE" in out.stderr


def test_a_closed_pipe_is_not_a_traceback(tmp_path: Path) -> None:
    # `selfprotect replay run.mcap | head` ended in a BrokenPipeError traceback.
    import os

    from pymavlink.dialects.v20 import common

    mav = common.MAVLink(None, srcSystem=1, srcComponent=1)
    hb = common.MAVLink_heartbeat_message(2, 12, 129, 4 << 16 | 4 << 24, 4, 3).pack(mav)
    path = tmp_path / "flight.tlog"
    path.write_bytes(b"".join(struct.pack(">Q", 1_700_000_000_000_000 + k) + hb for k in range(3)))
    # unbuffered: the write itself fails; buffered: the flush at the end does
    for unbuffered in ("1", ""):
        read_end, write_end = os.pipe()
        os.close(read_end)  # the reader has gone before anything is written
        env = {**os.environ, "PYTHONUNBUFFERED": unbuffered}
        try:
            out = subprocess.run(
                [sys.executable, "-m", "companion.cli.main", "replay", str(path), "--json"],
                stdout=write_end, stderr=subprocess.PIPE, text=True, timeout=60, cwd=ROOT,
                env=env, check=False,
            )  # fmt: skip
        finally:
            os.close(write_end)
        assert "Traceback" not in out.stderr and "BrokenPipe" not in out.stderr, out.stderr
        assert out.returncode == 141, (unbuffered, out.returncode, out.stderr)
