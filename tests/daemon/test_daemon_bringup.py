"""What a bench bring-up of `selfprotect run` showed: the service's own checks and log lines."""

from __future__ import annotations

import asyncio
import logging
from pathlib import Path

import pytest

from companion.config import config_from_mapping
from companion.daemon.policy import Announce
from companion.daemon.service import (
    Service,
    device_warnings,
    stream_rate_problem,
    validate_stages,
)
from companion.errors import ConfigError
from drivers.lms2xx.scan import streaming_interval_s


def _config(scanner: dict[str, object], **top: object):  # type: ignore[no-untyped-def]
    return config_from_mapping({"scanner": [{"name": "front", **scanner}], **top})


def test_streaming_interval_matches_the_sensor() -> None:
    # the README's figures: ~1.3 scans/s at 9600, 5.2 at 38400, every one of 37.5/s at 500 kBd
    assert streaming_interval_s(9600, 180, 50) == pytest.approx(732 * 10 / 9600)
    assert 1 / streaming_interval_s(38400, 180, 50) == pytest.approx(5.2, abs=0.1)
    assert streaming_interval_s(500000, 180, 50) == pytest.approx(2 / 75)
    assert streaming_interval_s(500000, 180, 100) == pytest.approx(1 / 75)
    assert streaming_interval_s(500000, 100, 25) == pytest.approx(4 / 75)


def test_a_scanner_too_slow_for_stale_after_s_is_named() -> None:
    # The deploy config with tcp = "HOST:PORT" (tcp_baud_policy "skip") left the sensor at
    # 9600 baud: a scan every 0.76 s, stale_after_s 0.25 s, so "stale scans" / "recovered"
    # flapped forever with nothing saying why.
    tcp = _config({"tcp": "127.0.0.1:2111"})
    sc = tcp.scanner[0]
    text = stream_rate_problem(sc, 0, 9600)
    assert text is not None
    assert "9600 baud" in text and "scanner[0].stale_after_s (0.25 s)" in text
    assert "0.76 s" in text and 'tcp_baud_policy = "send"' in text
    assert stream_rate_problem(sc, 0, 500000) is None
    assert stream_rate_problem(sc, 0, 38400) is None  # 0.19 s
    assert stream_rate_problem(sc, 0, None) is None
    serial = _config({"port": "/dev/lms291"}).scanner[0]
    text = stream_rate_problem(serial, 0, 19200)
    assert text is not None and "scanner[0].target_baud" in text
    lax = _config({"tcp": "127.0.0.1:2111", "stale_after_s": 1.0}).scanner[0]
    assert stream_rate_problem(lax, 0, 9600) is None


def test_check_warns_of_a_missing_serial_port(tmp_path: Path) -> None:
    missing = str(tmp_path / "ttyUSB9")
    c = _config({"port": missing}, autopilot={"url": f"serial:{tmp_path / 'ttyAMA9'}:921600"})
    warnings = device_warnings(c)
    assert len(warnings) == 2
    assert warnings[0].startswith(f"scanner[0].port: {missing} does not exist")
    assert warnings[1].startswith("autopilot.url: serial device")
    present = tmp_path / "tty0"
    present.write_text("")
    assert device_warnings(_config({"port": str(present)})) == []
    assert device_warnings(_config({"tcp": "127.0.0.1:2111"})) == []


def test_a_missing_signing_key_stops_the_check_naming_the_key(tmp_path: Path) -> None:
    c = _config({"tcp": "127.0.0.1:2111"}, autopilot={"signing_key_file": str(tmp_path / "k")})
    with pytest.raises(ConfigError, match=r"autopilot\.signing_key_file: cannot read signing key"):
        validate_stages(c)
    (tmp_path / "k").write_bytes(b"\x01" * 32)
    validate_stages(c)


def test_a_second_stop_signal_is_logged(caplog: pytest.LogCaptureFixture) -> None:
    async def main() -> Service:
        service = Service(_config({"tcp": "127.0.0.1:2111"}))
        service.request_stop("SIGTERM")
        with caplog.at_level(logging.WARNING, logger="companion.daemon.service"):
            service.request_stop("SIGINT")
        return service

    service = asyncio.run(main())
    assert service.stop_reason == "SIGTERM"  # the first reason is the one reported
    assert any("SIGINT: already stopping (SIGTERM)" in r.getMessage() for r in caplog.records)


def test_an_announcement_cut_for_statustext_is_logged_whole(
    caplog: pytest.LogCaptureFixture,
) -> None:
    # The journal showed "SP avoiding (turned to pass obstacle(s) 1 on or ou": the 50-character
    # STATUSTEXT, not the reason.
    from types import SimpleNamespace

    from companion.daemon.core import DaemonCore
    from companion.daemon.policy import CommandPolicy, Verdict

    reason = "turned to pass obstacle(s) 1 on or outside their safety cones"
    verdict = Verdict(threat=True, feasible=True, accel_ned_m_s2=(0.0, 1.0, 0.0), reason=reason)
    actions, _ = CommandPolicy(mode="protect").step(
        verdict, now_s=1.0, healthy=True, link_commanding=False
    )
    ann = [a for a in actions if isinstance(a, Announce)]
    assert len(ann) == 1
    assert ann[0].text == f"SP avoiding ({reason}"[:50] and len(ann[0].text) == 50
    assert ann[0].detail == f"SP avoiding ({reason})"
    short = CommandPolicy(mode="protect").step(
        Verdict(threat=True, feasible=True, accel_ned_m_s2=(0.0, 1.0, 0.0), reason="x"),
        now_s=1.0, healthy=True, link_commanding=False,
    )[0]  # fmt: skip
    assert next(a for a in short if isinstance(a, Announce)).detail == ""

    sent: list[str] = []
    core = object.__new__(DaemonCore)
    core.link = SimpleNamespace(status_text=lambda text, severity: sent.append(text))  # type: ignore[assignment]
    core.recorder = None
    with caplog.at_level(logging.INFO, logger="companion.daemon.core"):
        core._act(SimpleNamespace(actions=ann), 1.0)  # type: ignore[arg-type]
    assert sent == [ann[0].text]  # the STATUSTEXT stays one message
    assert any(r.getMessage() == f"SP avoiding ({reason})" for r in caplog.records)


def test_a_stopped_service_puts_the_signal_handlers_back(caplog: pytest.LogCaptureFixture) -> None:
    # `kill -TERM PID; kill -TERM PID` exited 143: the first stop finished, the loop's close set
    # SIGTERM back to SIG_DFL, and the second one, arriving then, killed the process.
    import os
    import signal

    from companion.autopilot.transports import MemoryTransport
    from companion.cli.run_cmd import late_signal_handler
    from companion.daemon.service import Devices

    # a scanner that never answers (port 1 refuses), an in-memory link: the service just runs
    service = Service(
        _config({"tcp": "127.0.0.1:1"}, recording={"enabled": False}),
        devices=Devices(link_transport=MemoryTransport(), tune_gc=False),
    )
    late = late_signal_handler(service)
    before = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        signal.signal(signal.SIGTERM, late)
        signal.signal(signal.SIGINT, late)
        with pytest.raises(SystemExit) as stopped:  # not stopping yet: as the signal would
            late(signal.SIGTERM, None)
        assert stopped.value.code == 128 + signal.SIGTERM

        async def main() -> int:
            loop = asyncio.get_running_loop()
            loop.call_later(0.5, os.kill, os.getpid(), signal.SIGTERM)
            loop.call_later(0.6, os.kill, os.getpid(), signal.SIGTERM)  # while stopping
            return await service.run()

        with caplog.at_level(logging.WARNING, logger="companion.daemon.service"):
            code = asyncio.run(asyncio.wait_for(main(), 30))
            assert code == 0 and service.stop_reason == "SIGTERM"
            assert signal.getsignal(signal.SIGTERM) is late  # not SIG_DFL
            assert signal.getsignal(signal.SIGINT) is late
            os.kill(os.getpid(), signal.SIGTERM)  # after the stop: logged, nothing else
        messages = [r.getMessage() for r in caplog.records]
        assert sum("already stopping (SIGTERM)" in m for m in messages) >= 1
    finally:
        for s, h in before.items():
            signal.signal(s, h)


_LATE_SIGNALS = r"""
import asyncio, os, signal, sys, time
from companion.autopilot.transports import MemoryTransport
from companion.cli.run_cmd import run_service
from companion.config import config_from_mapping
from companion.daemon.service import Devices, Service

service = Service(
    config_from_mapping({"scanner": [{"name": "front", "tcp": "127.0.0.1:1"}],
                         "recording": {"enabled": False}}),
    devices=Devices(link_transport=MemoryTransport(), tune_gc=False),
)
loop_kill = lambda: asyncio.get_running_loop().call_later(0.5, os.kill, os.getpid(), signal.SIGTERM)
orig_run = service.run
async def run():
    loop_kill()
    return await orig_run()
service.run = run
code = run_service(service)
# what Python's finalization (_PySignal_Fini) does: a handler written in Python becomes SIG_DFL,
# SIG_IGN and SIG_DFL stay
for s in (signal.SIGTERM, signal.SIGINT):
    if callable(signal.getsignal(s)):
        signal.signal(s, signal.SIG_DFL)
os.kill(os.getpid(), signal.SIGTERM)  # a second `kill PID` while the process exits
os.kill(os.getpid(), signal.SIGINT)
time.sleep(0.2)
sys.exit(code)
"""


def test_a_signal_while_the_process_exits_keeps_the_exit_code(tmp_path: Path) -> None:
    # `kill -TERM PID; kill -TERM PID; kill -INT PID` on a bench: exit 130 or 143 (killed while
    # the interpreter shut down) for a stop that had completed cleanly.
    import os
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[2]
    script = tmp_path / "late.py"
    script.write_text(_LATE_SIGNALS)
    env = {**os.environ, "PYTHONPATH": str(root)}
    out = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, timeout=240, env=env,
        check=False,
    )  # fmt: skip
    assert out.returncode == 0, (out.returncode, out.stderr[-2000:])


def test_the_recording_options_exclude_each_other(capsys: pytest.CaptureFixture[str]) -> None:
    from companion.cli.main import build_parser

    for extra in (
        ["--no-record", "--record-file", "/tmp/x.mcap"],
        ["--record-dir", "/tmp", "--no-record"],
        ["--record-dir", "/tmp", "--record-file", "/tmp/x.mcap"],
    ):
        argv = ["run", "--config", "c.toml", *extra]
        with pytest.raises(SystemExit) as exc:
            build_parser(argv).parse_args(argv)
        assert exc.value.code == 2
        assert "not allowed with argument" in capsys.readouterr().err
    argv = ["run", "--config", "c.toml", "--record-file", "/tmp/x.mcap"]
    assert build_parser(argv).parse_args(argv).record_file == "/tmp/x.mcap"
