"""The systemd notify protocol: datagrams to $NOTIFY_SOCKET (path or abstract), watchdog period."""

from __future__ import annotations

import logging
import os
import socket
import time
import uuid
from pathlib import Path

from companion.daemon.sdnotify import Notifier, NotifyListener, setup_logging


def _listener(address: str | bytes) -> socket.socket:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(address)
    s.settimeout(5.0)
    return s


def test_notify_to_a_socket_path(tmp_path: Path) -> None:
    path = str(tmp_path / "notify.sock")
    with _listener(path) as sock:
        n = Notifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "2000000"})
        assert n.enabled
        assert n.watchdog_interval_s == 1.0  # half of WatchdogSec
        assert n.ready("monitor: starting")
        assert sock.recv(4096) == b"READY=1\nSTATUS=monitor: starting"
        assert n.watchdog()
        assert sock.recv(4096) == b"WATCHDOG=1"
        assert n.status("line one\nline two")  # STATUS is one line
        assert sock.recv(4096) == b"STATUS=line one line two"
        assert n.stopping("bye")
        assert sock.recv(4096) == b"STOPPING=1\nSTATUS=bye"
        n.close()


def test_notify_to_the_abstract_namespace() -> None:
    name = f"selfprotect-test-{uuid.uuid4().hex}"
    with _listener(b"\0" + name.encode()) as sock:
        n = Notifier({"NOTIFY_SOCKET": "@" + name})
        assert n.watchdog_interval_s is None  # no WatchdogSec given
        assert n.ready("ok")
        assert sock.recv(4096).startswith(b"READY=1")


def test_without_systemd_everything_is_a_no_op() -> None:
    n = Notifier({})
    assert not n.enabled
    assert n.ready("x") is False and n.watchdog() is False
    # a watchdog meant for another process is not ours
    other = Notifier({"NOTIFY_SOCKET": "@x", "WATCHDOG_USEC": "1000", "WATCHDOG_PID": "1"})
    assert os.getpid() != 1 and other.watchdog_interval_s is None


def test_a_vanished_socket_does_not_raise(tmp_path: Path) -> None:
    n = Notifier({"NOTIFY_SOCKET": str(tmp_path / "gone.sock")})
    assert n.enabled and n.ready("x") is False


def test_journald_logs_have_no_timestamp(capsys: object) -> None:
    import io

    root = logging.getLogger()
    saved = list(root.handlers), root.level
    try:
        setup_logging(logging.INFO, {"JOURNAL_STREAM": "8:1234"})
        buf = io.StringIO()
        root.handlers[0].stream = buf  # type: ignore[attr-defined]
        logging.getLogger("companion.test").info("hello")
        assert buf.getvalue() == "INFO companion.test: hello\n"
        setup_logging(logging.INFO, {})
        buf2 = io.StringIO()
        root.handlers[0].stream = buf2  # type: ignore[attr-defined]
        logging.getLogger("companion.test").info("hello")
        assert buf2.getvalue().endswith("INFO companion.test: hello\n")
        assert buf2.getvalue()[:4].isdigit()  # a timestamp first
    finally:
        for h in list(root.handlers):
            root.removeHandler(h)
        for h in saved[0]:
            root.addHandler(h)
        root.setLevel(saved[1])


def test_the_listener_hands_every_datagram_on_in_order(tmp_path: Path) -> None:
    """NotifyListener (the manager's side: `selfprotect sim` waits on it for READY=1), on a path
    and in the abstract namespace, fed by the Notifier the daemon uses."""
    for name in (str(tmp_path / "manager.sock"), f"@selfprotect-test-{uuid.uuid4().hex}"):
        got: list[tuple[float, bytes]] = []
        listener = NotifyListener(name, lambda t, data, got=got: got.append((t, data)))
        try:
            n = Notifier({"NOTIFY_SOCKET": name})
            before = time.monotonic()
            assert n.ready("up") and n.watchdog() and n.stopping("bye")
            deadline = time.monotonic() + 5.0
            while len(got) < 3 and time.monotonic() < deadline:
                time.sleep(0.01)
            n.close()
        finally:
            listener.close()
        want = [b"READY=1\nSTATUS=up", b"WATCHDOG=1", b"STOPPING=1\nSTATUS=bye"]
        assert [d for _, d in got] == want
        assert all(t >= before for t, _ in got)
