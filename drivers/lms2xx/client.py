"""The asyncio LMS2xx client: initialise the scanner, stream its scans, survive a lost link.

    async with Lms2xxClient(lambda: SerialTransport("/dev/ttyUSB0"), Lms2xxOptions()) as lms:
        async with contextlib.aclosing(lms.scans()) as scans:
            async for scan in scans:
                ...

The client opens the injected transport, runs the initialisation sequence
(:mod:`drivers.lms2xx.client_init`) over a :class:`~drivers.lms2xx.client_link.Lms2xxLink` (the
reader task and request/answer exchanges on the sans-I/O codec), starts continuous output and
yields :class:`~drivers.lms2xx.scan.Scan` s; scans whose status byte the scanner flags as
erroneous, fatal or implausible are withheld (counted and logged by the link, never yielded:
:mod:`drivers.lms2xx.status_byte`). When the link is lost (transport closed, or no scan,
not even a withheld one, for ``scan_timeout_s``) it reconnects with capped exponential backoff
and initialises again, logging what happened. Leaving (context manager, generator ``finally``)
stops streaming.
Clock and sleep are injected so the simulator can run it on simulated time.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import time
from collections.abc import AsyncGenerator
from types import TracebackType
from typing import Self

from companion.errors import (
    LocalUsageError,
    RemoteProtocolError,
    SelfProtectError,
    SensorError,
    TransportError,
)

from .client_init import SensorInfo, initialise
from .client_link import Clock, Lms2xxLink, Sleep
from .client_options import LinkHealth, Lms2xxOptions
from .codec import Lms2xxCodec
from .scan import Scan
from .status_block import StatusReply
from .transport import Lms2xxTransport, TransportFactory

__all__ = ["Lms2xxClient", "Lms2xxOptions", "SensorInfo"]

log = logging.getLogger(__name__)

_CLOSING_ATTEMPTS = 2  # stopping on the way out: each attempt may wait the manual's 3 s


class Lms2xxClient:
    """An LMS2xx on one transport. See the module docstring.

    ``transport`` is either a transport (re-opened on reconnect) or a factory returning a fresh
    one each time it is called (what the daemon uses; a memory pair is single-use).
    """

    def __init__(
        self,
        transport: Lms2xxTransport | TransportFactory,
        options: Lms2xxOptions | None = None,
        *,
        clock: Clock = time.monotonic,
        sleep: Sleep = asyncio.sleep,
    ) -> None:
        if isinstance(transport, Lms2xxTransport):
            instance = transport
            self._factory: TransportFactory = lambda: instance
        else:
            self._factory = transport
        self.options = options or Lms2xxOptions()
        self._clock = clock
        self._sleep = sleep
        self._codec = Lms2xxCodec(role="host")  # one for the client's life: its stats add up
        self._health = LinkHealth()
        self._sensor_baud: int | None = self.options.baud
        self._link: Lms2xxLink | None = None
        self.info: SensorInfo | None = None

    # -- state -------------------------------------------------------------------------------
    @property
    def health(self) -> LinkHealth:
        """A snapshot of the link counters (safe to keep; the client does not mutate it)."""
        stats = self._codec.stats
        link = self._link
        return dataclasses.replace(
            self._health,
            connected=link is not None,
            streaming=link is not None and link.streaming,
            telegrams=stats.telegrams,
            crc_failures=stats.crc_failures,
            discarded_bytes=stats.discarded_bytes,
        )

    @property
    def description(self) -> str:
        return self._link.description if self._link else "lms2xx (not connected)"

    @property
    def streaming(self) -> bool:
        return self._link is not None and self._link.streaming

    def _require_link(self) -> Lms2xxLink:
        if self._link is None:
            raise LocalUsageError("the LMS2xx client is not connected: call connect() first")
        return self._link

    # -- lifecycle ---------------------------------------------------------------------------
    async def __aenter__(self) -> Self:
        await self.connect()
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.close()

    async def connect(self) -> SensorInfo:
        """Open the transport and initialise the sensor; typed errors on failure (link closed)."""
        link = await self._open()
        try:
            self.info = await initialise(link)
        except BaseException:
            await self._teardown()
            raise
        finally:
            self._sensor_baud = link.sensor_baud
        return self.info

    async def close(self) -> None:
        """Stop streaming (20h 25h, best effort) and close the transport."""
        await self._stop_quietly()
        await self._teardown()

    async def _open(self) -> Lms2xxLink:
        await self._teardown()
        transport = self._factory()
        await transport.open()
        link = Lms2xxLink(
            transport,
            self.options,
            codec=self._codec,
            health=self._health,
            clock=self._clock,
            sleep=self._sleep,
            sensor_baud=self._sensor_baud,
        )
        link.start()
        self._link = link
        return link

    async def _teardown(self) -> None:
        link, self._link = self._link, None
        if link is not None:
            self._sensor_baud = link.sensor_baud
            await link.close()

    async def _stop_quietly(self) -> None:
        link = self._link
        if link is None or not link.streaming:
            return
        try:
            await link.stop_streaming(attempts=_CLOSING_ATTEMPTS)
        except SelfProtectError as exc:
            log.warning("%s: could not stop streaming: %s", link.description, exc)

    # -- requests ----------------------------------------------------------------------------
    async def status(self) -> StatusReply:
        """31h: the status block (B1h)."""
        return await self._require_link().status()

    async def start_streaming(self) -> None:
        """20h 24h: continuous output of all measured values."""
        await self._require_link().start_streaming()

    async def stop_streaming(self) -> None:
        """20h 25h: output on request only; ends streaming."""
        await self._require_link().stop_streaming()

    # -- streaming ---------------------------------------------------------------------------
    async def scans(self) -> AsyncGenerator[Scan, None]:
        """Stream scans, reconnecting and re-initialising when the link is lost.

        Connects and starts continuous output if needed. The generator's ``finally`` stops
        streaming, so wrap it in ``contextlib.aclosing`` (or close the client) when leaving early.
        """
        if self._link is None:
            await self.connect()
        link = self._require_link()
        if not link.streaming:
            try:
                await link.start_streaming()
            except TransportError as exc:  # the link died while we were idle
                await self._recover(f"link lost: {exc}")
        try:
            while True:
                link = self._require_link()
                withheld_before = self._health.withheld_scans
                item = await link.next_scan(link.scan_timeout_s())
                if isinstance(item, Scan):
                    yield item
                    continue
                if item is None and self._health.withheld_scans != withheld_before:
                    # The scanner streams, but flags every scan (the link logs what it reports):
                    # a reconnect would not change what it measures, and would hide why.
                    continue
                if item is None:
                    reason = f"no scan for {link.scan_timeout_s():.2f} s"
                    self._health.timeouts += 1
                elif isinstance(item.error, TransportError):
                    reason = f"link lost: {item.error}"
                else:
                    reason = str(item.error)
                await self._recover(reason)
        finally:
            await self._stop_quietly()

    async def _recover(self, reason: str) -> None:
        """Reconnect with capped exponential backoff, re-initialise, and resume streaming."""
        o = self.options
        self._health.reconnects += 1
        self._health.last_error = reason
        log.warning("%s: %s; reconnecting", self.description, reason)
        delay_s = o.reconnect_initial_s
        failures = 0
        while True:
            await self._teardown()
            await self._sleep(delay_s)
            try:
                await self.connect()
                await self._require_link().start_streaming()
            except (TransportError, SensorError, RemoteProtocolError) as exc:
                failures += 1
                self._health.last_error = str(exc)
                await self._teardown()
                if o.max_reconnect_attempts is not None and failures >= o.max_reconnect_attempts:
                    raise
                delay_s = min(delay_s * 2.0, o.reconnect_max_s)
                log.warning(
                    "reconnect attempt %d failed: %s; next try in %.2f s", failures, exc, delay_s
                )
                continue
            log.warning(
                "%s: reconnected after %d failed attempt(s); %d CRC failures so far",
                self.description,
                failures,
                self._codec.stats.crc_failures,
            )
            return
