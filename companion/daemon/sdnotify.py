"""The systemd notify protocol, and logging set up for journald.

Under systemd (``Type=notify``) the service tells the manager it is ready (``READY=1``), proves it
is alive (``WATCHDOG=1`` at half of ``WatchdogSec``, which systemd passes as ``WATCHDOG_USEC``),
says what it is doing (``STATUS=...``, shown by ``systemctl status``) and that it is stopping
(``STOPPING=1``). Each message is one datagram to the unix socket named by ``$NOTIFY_SOCKET``; a
name starting with ``@`` is in the abstract namespace (a leading NUL byte). Without
``$NOTIFY_SOCKET`` every call is a no-op, so the same code runs from a shell.
"""

from __future__ import annotations

import logging
import os
import socket
import sys
import threading
import time
from collections.abc import Callable, Mapping

log = logging.getLogger(__name__)


def socket_address(name: str) -> str | bytes:
    """The address of the socket ``$NOTIFY_SOCKET`` names (``@name``: the abstract namespace)."""
    if name.startswith("@"):
        return b"\0" + name[1:].encode()
    return name


class NotifyListener:
    """The manager's side, for a harness (``selfprotect sim``) or a test standing in for
    systemd: binds the socket ``name`` (``$NOTIFY_SOCKET``'s syntax: a path, or ``@name`` in the
    abstract namespace) and hands every datagram, with its ``time.monotonic()`` arrival, to
    ``on_message``, from a thread of its own."""

    def __init__(self, name: str, on_message: Callable[[float, bytes], None]) -> None:
        self.name = name
        self._on_message = on_message
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._sock.bind(socket_address(name))
        self._sock.settimeout(0.2)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name="sd-notify-listener")
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self._sock.recv(4096)
            except TimeoutError:
                continue
            except OSError:
                return
            self._on_message(time.monotonic(), data)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self._sock.close()


class Notifier:
    """Sends sd_notify datagrams; silent when not run by systemd."""

    def __init__(self, environ: Mapping[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        self._name = env.get("NOTIFY_SOCKET") or None
        self._sock: socket.socket | None = None
        usec = env.get("WATCHDOG_USEC", "")
        pid = env.get("WATCHDOG_PID", "")
        watchdog_ok = usec.isdigit() and int(usec) > 0 and (not pid or pid == str(os.getpid()))
        self.watchdog_interval_s: float | None = int(usec) / 2e6 if watchdog_ok else None
        if self._name is not None:
            try:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
                self._sock.setblocking(False)
            except OSError as exc:
                log.warning("cannot create the systemd notify socket: %s", exc)
                self._sock = None

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    def notify(self, *fields: str) -> bool:
        """Send ``KEY=value`` fields in one datagram; True when it was sent."""
        if self._sock is None or self._name is None:
            return False
        payload = "\n".join(f.replace("\n", " ") for f in fields).encode()
        try:
            self._sock.sendto(payload, socket_address(self._name))
        except OSError as exc:
            # The manager may be restarting; the watchdog will tell if this persists.
            log.debug("sd_notify failed: %s", exc)
            return False
        return True

    def ready(self, status: str) -> bool:
        return self.notify("READY=1", f"STATUS={status}")

    def watchdog(self) -> bool:
        return self.notify("WATCHDOG=1")

    def status(self, text: str) -> bool:
        return self.notify(f"STATUS={text}")

    def stopping(self, status: str = "stopping") -> bool:
        return self.notify("STOPPING=1", f"STATUS={status}")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


def setup_logging(level: int, environ: Mapping[str, str] | None = None) -> None:
    """Plain logs to stderr; no timestamps under journald (it stamps lines itself)."""
    env = os.environ if environ is None else environ
    fmt = "%(levelname)s %(name)s: %(message)s"
    if not env.get("JOURNAL_STREAM"):
        fmt = "%(asctime)s " + fmt
    root = logging.getLogger()
    for handler in list(root.handlers):
        root.removeHandler(handler)
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter(fmt))
    root.addHandler(handler)
    root.setLevel(level)
