"""The real-time flight harness: a process that dies mid-flight is reported with the end of its
log (CI keeps no work directory), and the UDP ports it hands out cannot be taken meanwhile."""

from __future__ import annotations

import socket
from pathlib import Path

from companion.daemon import sim_realtime
from companion.daemon.sim_realtime import SimRunError, _exited_early, free_udp_port


def test_the_error_carries_the_last_lines_of_the_log(tmp_path: Path) -> None:
    log = tmp_path / "daemon.log"
    log.write_text("".join(f"line {i}\n" for i in range(30)), encoding="utf-8")
    err = _exited_early("daemon", 1, log)
    assert isinstance(err, SimRunError)
    text = str(err)
    assert text.startswith("the daemon exited early (code 1)")
    assert str(log) in text
    assert "  | line 29" in text and "  | line 18" in text
    assert "| line 17" not in text  # twelve lines, no more


def test_an_empty_or_missing_log_is_said_so(tmp_path: Path) -> None:
    empty = tmp_path / "empty.log"
    empty.write_text("", encoding="utf-8")
    assert "(log empty)" in str(_exited_early("simulator", -9, empty))
    missing = str(_exited_early("simulator", 2, tmp_path / "none.log"))
    assert "code 2" in missing and "(log unreadable:" in missing


def test_free_ports_are_outside_the_kernels_ephemeral_range_and_never_repeat() -> None:
    low = sim_realtime._ephemeral_low()
    ports = [free_udp_port() for _ in range(50)]
    assert len(set(ports)) == len(ports)
    if low - 12000 >= 1024:  # room below the range (Linux's default 32768-60999)
        assert all(max(1024, low - 12000) <= p < low for p in ports)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", ports[0]))  # free to bind, as the daemon will
