"""Taps that record bytes where they cross the wire, without the drivers knowing.

:class:`TappedTransport` wraps any scanner transport: every chunk read and every write goes to a
callback with the companion-clock time, then on unchanged. The recorder is one such callback; the
latency benchmark another.

With ``coalesce`` (the service's recording tap) received chunks that complete no telegram are
held and reported together with the chunk that does, as one piece stamped with that chunk's
arrival: the reader (:class:`drivers.lms2xx.client_link.Lms2xxLink`) calls
:meth:`TappedTransport.events_completed` after feeding a chunk that completed something. Replay
decodes the joined bytes into exactly the telegrams, with exactly the stamps, the live reader
saw (every telegram in a piece ends in its last chunk), from a fifth of the messages: a scan
arrives in ~5 TCP reads, and each recorded message costs ~25 us.
"""

from __future__ import annotations

from collections.abc import Callable

from drivers.lms2xx.transport import Lms2xxTransport

ByteTap = Callable[[str, bytes, float], None]
"""(direction "rx" | "tx", bytes, companion time in s)."""

MAX_HELD_BYTES = 65536
"""Received bytes held at most without a telegram (noise, a stalled frame) before they are
reported anyway (a piece that completes no telegram is exact whatever its stamp)."""


class TappedTransport(Lms2xxTransport):
    """Delegates to ``inner``; reports each chunk to ``tap`` first (see the module docstring)."""

    def __init__(
        self,
        inner: Lms2xxTransport,
        tap: ByteTap,
        clock: Callable[[], float],
        *,
        coalesce: bool = False,
    ) -> None:
        self.inner = inner
        self._tap = tap
        self._clock = clock
        self.description = inner.description
        self.coalesce = coalesce
        self._held: list[bytes] = []
        self._held_bytes = 0
        self._held_s = 0.0

    @property
    def is_open(self) -> bool:
        return self.inner.is_open

    @property
    def baud(self) -> int | None:
        return self.inner.baud

    @property
    def can_set_baud(self) -> bool:
        return self.inner.can_set_baud

    async def open(self) -> None:
        await self.inner.open()

    async def close(self) -> None:
        self.events_completed()
        await self.inner.close()

    async def read(self) -> bytes:
        return await self.read_at_least(1)

    async def read_at_least(self, count: int) -> bytes:
        try:
            data = await (self.inner.read() if count <= 1 else self.inner.read_at_least(count))
        except BaseException:
            self.events_completed()  # the link is going away: report what it received
            raise
        if data:
            now_s = self._clock()
            if not self.coalesce:
                self._tap("rx", data, now_s)
                return data
            self._held.append(data)
            self._held_bytes += len(data)
            self._held_s = now_s
            if self._held_bytes >= MAX_HELD_BYTES:
                self.events_completed()
        return data

    def release_held(self) -> None:
        self.inner.release_held()

    def events_completed(self) -> None:
        """The chunk just read completed a telegram (or an ACK, a NAK, a discard): report the
        held chunks, ending with it, as one piece stamped with its arrival."""
        if self._held:
            data = self._held[0] if len(self._held) == 1 else b"".join(self._held)
            self._held = []
            self._held_bytes = 0
            self._tap("rx", data, self._held_s)

    async def write(self, data: bytes) -> None:
        self.events_completed()  # in wire order: what came in before this went out
        self._tap("tx", data, self._clock())
        await self.inner.write(data)

    async def set_baud(self, baud: int) -> None:
        await self.inner.set_baud(baud)

    async def discard_input(self) -> None:
        await self.inner.discard_input()

    def __str__(self) -> str:
        return str(self.inner)
