"""One open link to an LMS2xx: the reader task, request/answer exchanges, the scan queue.

A single reader task feeds every received chunk to the sans-I/O codec and stamps what it
completes with the injected clock at the chunk's arrival (so a scan's ``received_s`` is the time
its last byte arrived). Measured-value telegrams go to the scan queue while streaming; everything
else goes to the reply queue that :meth:`Lms2xxLink.request` waits on, but only while a request
is waiting: every attempt drops stale replies anyway, and a sensor streaming for hours (ACK bytes,
stray telegrams) must not grow a queue nobody reads. The queue is bounded as well (oldest
dropped). NAKs are counted as they arrive, late ones included. Timeouts race the injected
``sleep``, so a simulated clock and sleep run the link in simulated time.

The link lives as long as its transport; :class:`drivers.lms2xx.client.Lms2xxClient` makes a new
one on every (re)connect and keeps the codec and the health counters across them.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import dataclasses
import logging
import math
from collections.abc import Awaitable, Callable, Hashable
from typing import TypeVar

from companion.errors import (
    DeviceError,
    LocalUsageError,
    RemoteProtocolError,
    SensorError,
    SensorRejectedError,
    SensorTimeoutError,
    TransportError,
)

from . import requests
from .client_options import LARGEST_REPLY_BYTES, LinkHealth, Lms2xxOptions, wire_time_s
from .codec import Ack, Discarded, Event, Lms2xxCodec, Nak, Telegram
from .constants import (
    HEADER_BYTES,
    MODE_CHANGE_BAD_PASSWORD,
    MODE_CONTINUOUS_ALL,
    MODE_ON_REQUEST,
    RPL_INVALID_COMMAND,
    RPL_MEASURED,
    RPL_MODE_CHANGE,
    RPL_POWER_ON,
    RPL_STATUS,
)
from .replies import ModeChangeReply, Reply, decode_reply, measured_scan
from .scan import Scan
from .status_block import StatusReply
from .status_byte import (
    SCAN_STATUS_CONCERNS,
    WITHHELD_BY_STATUS,
    scan_worth_a_warning,
    status_in_words,
)
from .transport import Lms2xxTransport

log = logging.getLogger(__name__)

Clock = Callable[[], float]
Sleep = Callable[[float], Awaitable[None]]
T = TypeVar("T")

REPLY_QUEUE_SIZE = 64
"""Replies kept while a request waits (a reply and its ACK are 2; the rest is noise)."""
REPEAT_LOG_INTERVAL_S = 1.0
"""A condition met with every telegram (75 a second) is logged at most this often."""


class _RepeatLog:
    """When to log a condition that can repeat with every telegram: the first time each key
    (a status byte, a kind of fault) is met, then at most once per ``interval_s`` for that key,
    on the link's clock (simulated time in the simulator). :meth:`due` counts the meetings in
    between, so the line that is logged can say how many it stands for."""

    def __init__(self, interval_s: float = REPEAT_LOG_INTERVAL_S) -> None:
        self.interval_s = interval_s
        self._next_s: dict[Hashable, float] = {}
        self._met: dict[Hashable, int] = {}

    def due(self, key: Hashable, now_s: float) -> int:
        """0 when this meeting is not to be logged, else how many it stands for (itself and
        the ones not logged since the key's last line)."""
        met = self._met.get(key, 0) + 1
        if now_s < self._next_s.get(key, -math.inf):
            self._met[key] = met
            return 0
        self._next_s[key] = now_s + self.interval_s
        self._met[key] = 0
        return met


@dataclasses.dataclass(frozen=True, slots=True)
class LinkLost:
    """Put in the queues by the reader when the transport fails (both queues) or the sensor
    restarts while streaming (scan queue); ``error`` says why."""

    error: DeviceError


class _ScanQueue:
    """The scan queue: a deque and at most one waiting reader, handed each item directly.

    An asyncio.Queue read with a timeout costs two tasks (the get and the timer), an
    asyncio.wait and their cancellations per scan, and three event-loop turns between a scan's
    last byte and its reader; here the reader's future is resolved by the put itself. With the
    stock ``asyncio.sleep`` the timeout is a loop timer (what asyncio.sleep is made of); any
    other injected sleep (a test's) runs in a task, as before.
    """

    def __init__(self) -> None:
        self._items: collections.deque[Scan | LinkLost] = collections.deque()
        self._waiter: asyncio.Future[None] | None = None

    def qsize(self) -> int:
        return len(self._items)

    def empty(self) -> bool:
        return not self._items

    def put_nowait(self, item: Scan | LinkLost) -> None:
        self._items.append(item)
        waiter = self._waiter
        if waiter is not None and not waiter.done():
            waiter.set_result(None)

    def get_nowait(self) -> Scan | LinkLost:
        if not self._items:
            raise asyncio.QueueEmpty
        return self._items.popleft()

    async def get(self, timeout_s: float, sleep: Sleep) -> Scan | LinkLost | None:
        """The next item, or None after ``timeout_s`` on ``sleep``."""
        if self._items:
            return self._items.popleft()
        loop = asyncio.get_running_loop()
        waiter: asyncio.Future[None] = loop.create_future()
        self._waiter = waiter
        handle: asyncio.TimerHandle | None = None
        timer: asyncio.Future[None] | None = None
        if sleep is asyncio.sleep:
            handle = loop.call_later(max(0.0, timeout_s), _expire, waiter)
        else:
            timer = asyncio.ensure_future(_expire_after(sleep, timeout_s, waiter))
        try:
            await waiter
        finally:
            self._waiter = None
            if handle is not None:
                handle.cancel()
            if timer is not None:
                timer.cancel()
        return self._items.popleft() if self._items else None


def _expire(waiter: asyncio.Future[None]) -> None:
    if not waiter.done():
        waiter.set_result(None)


async def _expire_after(sleep: Sleep, timeout_s: float, waiter: asyncio.Future[None]) -> None:
    await sleep(max(0.0, timeout_s))
    _expire(waiter)


@dataclasses.dataclass(frozen=True, slots=True)
class _Rx:
    event: Event
    received_s: float


class Lms2xxLink:
    """Exchanges with the sensor over one open transport (see the module docstring)."""

    def __init__(
        self,
        transport: Lms2xxTransport,
        options: Lms2xxOptions,
        *,
        codec: Lms2xxCodec,
        health: LinkHealth,
        clock: Clock,
        sleep: Sleep,
        sensor_baud: int | None,
    ) -> None:
        self.transport = transport
        self.options = options
        self.codec = codec
        self.health = health
        self.clock = clock
        self.sleep = sleep
        self.sensor_baud = sensor_baud  # the rate the sensor runs at, as far as we know
        self.measuring_mode = 0  # configuration block D: the value mask of B0h words
        self.streaming = False
        self.route_scans = False  # B0h telegrams go to the scan queue (set just before 20h 24h)
        self._replies: asyncio.Queue[_Rx | LinkLost] = asyncio.Queue()
        self._awaiting_reply = False  # a request() is in progress: replies are kept for it
        self._scans = _ScanQueue()
        self._reader: asyncio.Task[None] | None = None
        self._repeats = _RepeatLog()

    @property
    def description(self) -> str:
        return self.transport.description

    def start(self) -> None:
        """Start the reader (the transport is open)."""
        self.codec.reset()
        self._reader = asyncio.get_running_loop().create_task(self._pump())

    async def close(self) -> None:
        """Stop the reader and close the transport (no request is sent)."""
        reader, self._reader = self._reader, None
        if reader is not None:
            reader.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await reader
        with contextlib.suppress(TransportError, OSError):
            await self.transport.close()
        self.streaming = False
        self.route_scans = False

    # -- the reader --------------------------------------------------------------------------
    async def _pump(self) -> None:
        # A transport may want to know which chunks completed something (a recording tap
        # joins the others to the next one that does): an optional ``events_completed()``.
        completed: Callable[[], None] | None = getattr(self.transport, "events_completed", None)
        read_at_least: Callable[[int], Awaitable[bytes]] | None = getattr(
            self.transport, "read_at_least", None
        )
        codec = self.codec
        try:
            while True:
                # While streaming, the transport may hold a telegram's chunks until the codec
                # can complete it (one wake-up per telegram, not per chunk; same events, same
                # stamps). While a request waits for its reply, bytes are read as they come.
                want = codec.awaiting
                if want <= 1 and not codec.buffered:
                    # Between telegrams: only a header's worth. Guessing "the next is as long as
                    # the last" would hold a shorter one until more bytes came, for ever at the
                    # end of a stream; from the header on the codec knows the exact length.
                    want = HEADER_BYTES + 1
                hold = self.streaming and not self._awaiting_reply
                if read_at_least is not None and hold and want > 1:
                    chunk = await read_at_least(want)
                else:
                    chunk = await self.transport.read()
                now_s = self.clock()
                events = self.codec.feed(chunk)
                for event in events:
                    self._dispatch(event, now_s)
                if events and completed is not None:
                    completed()
        except TransportError as exc:
            lost = LinkLost(exc)
            self.health.last_error = str(exc)
            self._replies.put_nowait(lost)  # always kept: nothing is queued after it
            self._scans.put_nowait(lost)

    def _dispatch(self, event: Event, now_s: float) -> None:
        if isinstance(event, Discarded):
            return  # counted by the codec's stats
        if isinstance(event, Telegram) and event.command == RPL_MEASURED:
            if self.route_scans:
                self._on_measured(event, now_s)
            else:  # a stream left running by an earlier session, until we stop it
                self.health.stray_scans += 1
            return
        if isinstance(event, Telegram) and event.command == RPL_POWER_ON:
            # Sent at power-up and after a reset: expected at start, a restart while streaming
            # (the sensor is back at 9600 baud in request mode, so no scan will come).
            log.info("%s: power-on string (90h) received", self.description)
            if self.streaming:
                restarted = SensorError(
                    f"{self.description}: the scanner restarted (power-on string while "
                    "streaming); check its supply voltage and connector"
                )
                self._scans.put_nowait(LinkLost(restarted))
            return
        if isinstance(event, Nak):
            self.health.naks += 1  # here, so a NAK arriving after its request gave up counts too
        if not self._awaiting_reply:
            if isinstance(event, Telegram):
                self.health.unexpected_replies += 1
                log.info(
                    "%s: ignored reply %02Xh: no request is waiting",
                    self.description,
                    event.command,
                )
            return
        if self._replies.qsize() >= REPLY_QUEUE_SIZE:
            with contextlib.suppress(asyncio.QueueEmpty):
                self._replies.get_nowait()
        self._replies.put_nowait(_Rx(event, now_s))

    @property
    def pending_replies(self) -> int:
        """Items in the reply queue (for tests and diagnostics)."""
        return self._replies.qsize()

    def _on_measured(self, telegram: Telegram, now_s: float) -> None:
        status = telegram.status
        if status is not None and status & SCAN_STATUS_CONCERNS:  # (the usual 0x10 has none)
            if WITHHELD_BY_STATUS[status]:
                self._withhold(status, now_s)
                return  # not even decoded: nothing of it may reach perception
            if scan_worth_a_warning(status):
                self._warn_of_status(status, now_s)
        try:
            scan = measured_scan(telegram, now_s, self.measuring_mode)
        except (RemoteProtocolError, LocalUsageError) as exc:
            self.health.skipped_telegrams += 1
            skipped = self._repeats.due("skipped", now_s)
            if skipped:
                log.warning(
                    "%s: skipped %d measured-values telegram(s) (%d so far): %s",
                    self.description,
                    skipped,
                    self.health.skipped_telegrams,
                    exc,
                )
            return
        if self.health.withheld_in_a_row:
            # (throttled too: a scanner flagging every other scan would say it 37 times a second)
            if self._repeats.due("usable again", now_s):
                log.info(
                    "%s: scans usable again (status 0x%02X) after %d withheld in a row",
                    self.description,
                    scan.status,
                    self.health.withheld_in_a_row,
                )
            self.health.withheld_in_a_row = 0
        if self._scans.qsize() >= self.options.scan_queue_size:
            with contextlib.suppress(asyncio.QueueEmpty):
                self._scans.get_nowait()
                self.health.dropped_scans += 1
        self._scans.put_nowait(scan)
        self.health.scans += 1
        self.health.last_scan_s = now_s

    def _withhold(self, status: int, now_s: float) -> None:
        """A scan the scanner flags as erroneous, fatal or implausible: counted, not delivered.
        With no scan delivered the daemon's health soon reports the scanner's scans stale and
        stops commanding; this line says why."""
        health = self.health
        health.withheld_scans += 1
        health.last_flagged_status = status
        health.withheld_in_a_row += 1
        withheld = self._repeats.due(status, now_s)
        if withheld:
            log.warning(
                "%s: withheld %d scan(s) from perception (%d so far): the scanner reports "
                "%s (status 0x%02X)",
                self.description,
                withheld,
                health.withheld_scans,
                status_in_words(status),
                status,
            )

    def _warn_of_status(self, status: int, now_s: float) -> None:
        """A scan that is used although its status warns (a dirty front screen, ...)."""
        self.health.warned_scans += 1
        self.health.last_flagged_status = status
        warned = self._repeats.due(status, now_s)
        if warned:
            log.warning(
                "%s: the scanner reports %s (status 0x%02X) in %d scan(s); they are used",
                self.description,
                status_in_words(status),
                status,
                warned,
            )

    # -- queues ------------------------------------------------------------------------------
    async def _get(self, queue: asyncio.Queue[T], timeout_s: float) -> T | None:
        """The next item, or None after ``timeout_s`` on the injected sleep."""
        if not queue.empty():
            return queue.get_nowait()
        getter = asyncio.ensure_future(queue.get())
        timer = asyncio.ensure_future(self.sleep(max(0.0, timeout_s)))
        try:
            await asyncio.wait({getter, timer}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            timer.cancel()
            if not getter.done():
                getter.cancel()
        if getter.done() and not getter.cancelled():
            return getter.result()
        return None

    async def next_scan(self, timeout_s: float) -> Scan | LinkLost | None:
        """The next scan, a LinkLost marker, or None after ``timeout_s`` without either."""
        return await self._scans.get(timeout_s, self.sleep)

    def drain_replies(self) -> None:
        """Drop stale replies before a new request, keeping a link-lost marker."""
        lost: LinkLost | None = None
        while not self._replies.empty():
            item = self._replies.get_nowait()
            if isinstance(item, LinkLost):
                lost = item
        if lost is not None:
            self._replies.put_nowait(lost)

    # -- timing ------------------------------------------------------------------------------
    def line_baud(self) -> int:
        if self.transport.baud is not None:
            return self.transport.baud
        return self.sensor_baud or 9600

    def reply_timeout_s(self, base_s: float | None = None) -> float:
        """Manual's answer time (or a mode change's) + the longest reply's wire time + slack."""
        o = self.options
        base = o.reply_timeout_s if base_s is None else base_s
        wire = wire_time_s(LARGEST_REPLY_BYTES, self.line_baud())
        return o.ack_timeout_s + base + wire + o.host_latency_s

    def scan_timeout_s(self) -> float:
        if self.options.scan_timeout_s is not None:
            return self.options.scan_timeout_s
        wire = wire_time_s(LARGEST_REPLY_BYTES, self.line_baud())
        return max(1.0, 3.0 * wire) + self.options.host_latency_s

    # -- request / reply ---------------------------------------------------------------------
    async def request(
        self,
        request: bytes,
        reply_command: int,
        what: str,
        timeout_s: float,
        *,
        attempts: int | None = None,
    ) -> Reply:
        """Send ``request`` until its reply arrives; return the decoded reply.

        An ACK is expected within the manual's 60 ms except while streaming (ACK bytes are then
        unreliable); a NAK waits >= 30 ms and retries; a reply to another command is logged and
        ignored; 92h means the sensor refused the command.
        """
        self._awaiting_reply = True
        release: Callable[[], None] | None = getattr(self.transport, "release_held", None)
        if release is not None:
            release()  # the reader may be holding a telegram's chunks: the reply must not wait
        try:
            return await self._request(request, reply_command, what, timeout_s, attempts)
        finally:
            self._awaiting_reply = False
            self.drain_replies()

    async def _request(
        self, request: bytes, reply_command: int, what: str, timeout_s: float, attempts: int | None
    ) -> Reply:
        o = self.options
        tries = o.attempts if attempts is None else attempts
        failure = "no answer"
        for attempt in range(1, tries + 1):
            self.drain_replies()
            await self.transport.write(request)
            sent_s = self.clock()
            need_ack = not self.streaming
            ack_deadline_s = sent_s + o.ack_timeout_s + o.host_latency_s
            reply_deadline_s = sent_s + timeout_s
            while True:
                deadline_s = min(ack_deadline_s, reply_deadline_s) if need_ack else reply_deadline_s
                item = await self._get(self._replies, deadline_s - self.clock())
                if item is None:
                    failure = "no ACK" if need_ack else "no reply"
                    self.health.timeouts += 1
                    log.info("%s: %s: %s (%d/%d)", self.description, what, failure, attempt, tries)
                    break
                if isinstance(item, LinkLost):
                    raise item.error
                event = item.event
                if isinstance(event, Ack):
                    need_ack = False
                    continue
                if isinstance(event, Nak):  # counted by _dispatch
                    failure = "NAK (the sensor saw a bad CRC)"
                    await self.sleep(o.nak_wait_s)
                    break
                if not isinstance(event, Telegram):
                    continue
                if event.command == reply_command:
                    try:
                        return decode_reply(event)
                    except RemoteProtocolError as exc:
                        failure = f"malformed reply ({exc})"
                        log.info("%s: %s: %s", self.description, what, failure)
                        break
                if event.command == RPL_INVALID_COMMAND:
                    raise SensorRejectedError(
                        f"{self.description}: the scanner refused {what} as not allowed (92h); "
                        "is it an LMS2xx, and in a mode that accepts this command?"
                    )
                self.health.unexpected_replies += 1
                log.info(
                    "%s: ignored reply %02Xh while waiting for %02Xh (%s)",
                    self.description,
                    event.command,
                    reply_command,
                    what,
                )
        raise SensorTimeoutError(
            f"{self.description}: {what}: {failure} after {tries} attempts; check the scanner's "
            "power and cable, and that nothing else is talking to it"
        )

    async def mode_change(
        self, mode: int, what: str, *, password: bytes | None = None, attempts: int | None = None
    ) -> None:
        """20h with ``mode`` (installation mode when ``password`` is given); A0h must say ok."""
        request = (
            requests.installation_mode(password)
            if password is not None
            else requests.set_operating_mode(mode)
        )
        reply = await self.request(
            request,
            RPL_MODE_CHANGE,
            what,
            self.reply_timeout_s(self.options.mode_change_timeout_s),
            attempts=attempts,
        )
        if not isinstance(reply, ModeChangeReply) or not reply.ok:
            result = reply.result if isinstance(reply, ModeChangeReply) else None
            bad_password = result == MODE_CHANGE_BAD_PASSWORD
            hint = "wrong password" if bad_password else "the mode change is not possible now"
            raise SensorRejectedError(f"{self.description}: {what} refused ({hint})")

    async def status(self, *, attempts: int | None = None, what: str | None = None) -> StatusReply:
        """31h: the status block (B1h)."""
        reply = await self.request(
            requests.request_status(),
            RPL_STATUS,
            what or "status request (31h)",
            self.reply_timeout_s(),
            attempts=attempts,
        )
        if not isinstance(reply, StatusReply):
            raise RemoteProtocolError(f"{self.description}: status reply decoded as {reply!r}")
        return reply

    async def start_streaming(self) -> None:
        """20h 24h: continuous output of all measured values."""
        while not self._scans.empty():
            self._scans.get_nowait()
        # Route B0h to the scan queue before the A0h arrives: the first scan may share its chunk.
        self.route_scans = True
        try:
            await self.mode_change(MODE_CONTINUOUS_ALL, "start continuous output (20h 24h)")
        except BaseException:
            self.route_scans = False
            raise
        self.streaming = True

    async def stop_streaming(self, *, attempts: int | None = None) -> None:
        """20h 25h: output on request only; ends streaming."""
        await self.mode_change(
            MODE_ON_REQUEST, "stop continuous output (20h 25h)", attempts=attempts
        )
        self.streaming = False
        self.route_scans = False
