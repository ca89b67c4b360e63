"""Sans-I/O framing of LMS2xx telegrams: bytes in, events out; ``encode_frame`` returns bytes.

    STX(0x02) | ADDR | LEN_lo LEN_hi | CMD | DATA ... | [STATUS, replies only] | CRC_lo CRC_hi

:class:`Lms2xxCodec` never raises on wire input. It hunts for STX and checks each candidate's
header as soon as its bytes are in (address range for the role, LEN range, command bit 7), so a
false STX costs one byte; then it verifies the CRC. Every byte it drops is reported in a
:class:`Discarded` event. After a CRC failure it resumes at the next STX after the failed STX
(bytes inside the failed span are not taken for ACK/NAK), so a frame cut short by a request
(PROTOCOL.md, "Handshake") never hides the frame behind it. While a candidate waits for the rest
of its bytes, later STX positions are probed too: if a complete frame with a good CRC starts
inside the waiting one, the waiting one was cut short and is dropped at once instead of stalling
until a timeout. The buffer never holds more than one partial frame (at most
``MAX_FRAME_BYTES - 1`` bytes) and each byte is examined a bounded number of times, so ``feed``
is linear in its input.

Why the look-ahead can be trusted: a good frame found inside a waiting one could in principle be
data of a real frame that happens to contain a whole telegram with a matching CRC; measured
values never do, and the alternative (waiting for a frame that will never complete) loses the
reply to the very request that cut the stream short.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from companion.errors import LocalUsageError

from .constants import (
    ACK,
    FRAME_OVERHEAD_BYTES,
    HEADER_BYTES,
    MAX_FRAME_BYTES,
    MAX_LEN_FIELD,
    NAK,
    REPLY_FLAG,
    STX,
)
from .crc import crc16_lms, crc16_lms_array, crc16_lms_rows

Role = Literal["host", "sensor"]

_STX_BYTES = bytes([STX])
_ACK_NAK = bytes([ACK, NAK])
_U8 = np.dtype(np.uint8)  # np.frombuffer(buffer, _U8, count): keywords cost more than the call


@dataclass(frozen=True, slots=True)
class Telegram:
    """One frame with a good CRC.

    Host role: a reply (address 0x80..0xFF); ``status`` is the byte before the CRC and ``data``
    excludes it. Sensor role: a request (address 0x00..0x7F); ``status`` is None.
    """

    address: int
    command: int
    data: bytes
    status: int | None = None


@dataclass(frozen=True, slots=True)
class Ack:
    """A raw 0x06 between frames: the sensor accepted a request (unreliable while streaming)."""


@dataclass(frozen=True, slots=True)
class Nak:
    """A raw 0x15 between frames: the sensor saw a bad CRC in our request."""


@dataclass(frozen=True, slots=True)
class Discarded:
    """``count`` bytes dropped. Reasons: "garbage" (between frames, no STX), "address", "length",
    "command" (a header impossible for this role; only its STX byte is dropped), "crc",
    "cut short" (a frame that stopped early, found because a good frame starts inside it),
    "echo" (a whole good frame of the other direction, e.g. our request echoed by a half-duplex
    adapter), "reset" (dropped by :meth:`Lms2xxCodec.reset`).
    """

    count: int
    reason: str


Event = Telegram | Ack | Nak | Discarded


@dataclass(slots=True)
class CodecStats:
    """Running counters of one codec (never reset by :meth:`Lms2xxCodec.reset`)."""

    telegrams: int = 0
    crc_failures: int = 0
    discarded_bytes: int = 0
    acks: int = 0
    naks: int = 0
    discarded_by_reason: dict[str, int] = field(default_factory=dict)


def encode_frame(
    command: int, data: bytes = b"", *, address: int = 0x00, status: int | None = None
) -> bytes:
    """STX ADDR LEN CMD DATA [STATUS] CRC, ready for the wire.

    Raises LocalUsageError for a byte value out of range or a frame longer than the protocol
    allows.
    """
    for name, value in (("address", address), ("command", command)):
        if not 0 <= value <= 0xFF:
            raise LocalUsageError(f"LMS2xx {name} must be a byte (0..255), got {value}")
    if status is not None and not 0 <= status <= 0xFF:
        raise LocalUsageError(f"LMS2xx status must be a byte (0..255), got {status}")
    body = bytes([command]) + bytes(data) + (b"" if status is None else bytes([status]))
    if len(body) > MAX_LEN_FIELD:
        raise LocalUsageError(
            f"LMS2xx telegram of {len(body) + FRAME_OVERHEAD_BYTES} bytes is longer than the "
            f"{MAX_FRAME_BYTES} the protocol allows: send less data"
        )
    head = bytes([STX, address, len(body) & 0xFF, len(body) >> 8]) + body
    crc = crc16_lms(head)
    return head + bytes([crc & 0xFF, crc >> 8])


class Lms2xxCodec:
    """Frames LMS2xx telegrams out of a byte stream, for the host or the sensor side."""

    def __init__(self, role: Role = "host") -> None:
        if role not in ("host", "sensor"):
            raise LocalUsageError(f"codec role must be 'host' or 'sensor', got {role!r}")
        self.role: Role = role
        self._host = role == "host"
        self._min_len = 2 if self._host else 1  # CMD + STATUS for replies, CMD for requests
        self._buf = bytearray()
        self.stats = CodecStats()
        # Look-ahead state, in absolute stream offsets so it survives head changes and trims:
        # STX positions before _la_scan have had their header checked; _la_heap holds the
        # plausible inner candidates still waiting for bytes, as (end, start).
        self._base = 0  # stream offset of self._buf[0]
        self._la_scan = 0
        self._la_heap: list[tuple[int, int]] = []
        # Bytes before this buffer index lie inside a frame that failed its CRC: a 06h/15h there
        # is data, not an ACK/NAK.
        self._quiet = 0
        self._awaiting = 1

    @property
    def buffered(self) -> int:
        """Bytes held for a frame not yet complete."""
        return len(self._buf)

    @property
    def awaiting(self) -> int:
        """Bytes that must still arrive before the frame in progress (or a candidate already
        seen inside it, or a header to judge) can complete; 1 when nothing is known.

        A reader may hold the bytes it receives until this many are there (one wake-up per
        telegram instead of one per chunk; a 500 kBd telegram arrives in several). The events
        are the same however the bytes are cut. On a stream of well-formed frames they also
        come out with the same chunk; only when the frame in progress is corrupt can a good
        frame hidden in bytes not yet fed come out later: at the corrupt frame's claimed end."""
        return self._awaiting

    def reset(self) -> None:
        """Drop a partial frame (e.g. after a timeout); counted as discarded, reason "reset"."""
        if self._buf:
            self._count_discard(len(self._buf), "reset")
        self._base += len(self._buf)
        self._buf.clear()
        self._quiet = 0
        self._awaiting = 1
        self._la_reset()

    def feed(self, data: bytes | bytearray | memoryview) -> list[Event]:
        """Take bytes from the wire; return the events they complete, in wire order."""
        buf = self._buf
        n = len(data)
        if (
            not buf
            and n > HEADER_BYTES
            and isinstance(data, bytes | bytearray)
            and data[0] == STX
            and self._header(data, 0, n) == n
        ):
            # The common case: one whole frame in one chunk, nothing held. Judged straight from
            # the chunk (no copy into the buffer); anything else takes the general path below.
            frame = bytes(data)
            crc = crc16_lms_array(np.frombuffer(frame, _U8, n - 2))
            if crc == frame[-2] | (frame[-1] << 8):
                self._base += n
                self._quiet = max(0, self._quiet - n)
                self._awaiting = 1
                return [self._telegram(frame)]
        events: list[Event] = []
        buf += data
        n = len(buf)
        pos = 0
        awaiting = 1
        while pos < n:
            if buf[pos] != STX:
                nxt = buf.find(_STX_BYTES, pos)
                end = n if nxt < 0 else nxt
                self._garbage(buf, pos, end, events)
                pos = end
                continue
            verdict = self._header(buf, pos, n)
            if verdict is None:
                awaiting = HEADER_BYTES + 1 - (n - pos)
                break  # header not complete yet
            if isinstance(verdict, str):
                echo = self._echo_length(buf, pos, n) if verdict == "address" else 0
                if echo:
                    # a whole frame of the other direction (our own request echoed by a
                    # half-duplex adapter): skip it, its CRC bytes are not ACK/NAK
                    self._count_discard(echo, "echo")
                    events.append(Discarded(echo, "echo"))
                    pos += echo
                    continue
                # Only the STX is proven false: what follows is hunted again (it may be an ACK).
                self._count_discard(1, verdict)
                events.append(Discarded(1, verdict))
                pos += 1
                continue
            total = verdict
            if pos + total <= n:
                frame = bytes(buf[pos : pos + total])
                crc = crc16_lms_array(np.frombuffer(frame, _U8, total - 2))
                if crc == frame[-2] | (frame[-1] << 8):
                    events.append(self._telegram(frame))
                    pos += total
                else:
                    self.stats.crc_failures += 1
                    self._quiet = max(self._quiet, pos + total)
                    pos = self._drop_candidate(buf, pos, n, "crc", events)
                continue
            inner = self._look_ahead(buf, pos, n)
            if inner is None:
                awaiting = self._awaiting_frame(pos + total, n)
                break
            self._count_discard(inner - pos, "cut short")
            events.append(Discarded(inner - pos, "cut short"))
            pos = inner
        if pos:
            del buf[:pos]
            self._base += pos
            self._quiet = max(0, self._quiet - pos)
        self._awaiting = max(1, awaiting)
        return events

    def whole_frames(self, chunks: NDArray[np.uint8]) -> NDArray[np.bool_]:
        """Which rows of ``chunks`` (chunks of one length, e.g. a recording's, read ahead) are
        each exactly one frame of this role's direction with a good CRC: those :meth:`feed`
        takes whole, when nothing is held, as one Telegram (its common case; the same header
        checks). Pure: the codec's state is neither read nor changed."""
        k, n = chunks.shape
        length = n - FRAME_OVERHEAD_BYTES
        if n <= HEADER_BYTES or not self._min_len <= length <= MAX_LEN_FIELD:
            return np.zeros(k, np.bool_)
        ok: NDArray[np.bool_] = (
            (chunks[:, 0] == STX)
            & ((chunks[:, 1] >= REPLY_FLAG) == self._host)
            & ((chunks[:, 2] | (chunks[:, 3].astype(np.int64) << 8)) == length)
            & ((chunks[:, 4] >= REPLY_FLAG) == self._host)
        )
        crc = crc16_lms_rows(chunks[:, : n - 2])
        ok &= crc == (chunks[:, n - 2] | (chunks[:, n - 1].astype(np.int64) << 8))
        return ok

    def take_whole_frame(self, n: int) -> bool:
        """:meth:`feed` of an ``n``-byte chunk that :meth:`whole_frames` accepted, without
        checking it again or building its Telegram (the caller has decoded it already): the
        same state change and count, when nothing is held. False, nothing done, when bytes of
        an earlier chunk are held: feed the chunk then (the general path judges it)."""
        if self._buf:
            return False
        self.stats.telegrams += 1
        self._base += n
        if self._quiet:  # (never below 0: at 0, as it nearly always is, it stays 0)
            self._quiet = max(0, self._quiet - n)
        self._awaiting = 1
        return True

    # -- internals ---------------------------------------------------------------------------
    def _awaiting_frame(self, end: int, n: int) -> int:
        """Bytes until the head frame (ending at buffer index ``end``) or an inner candidate
        could complete, or an inner STX still waiting for its header could be judged."""
        base = self._base
        if self._la_scan - base < n:
            # an STX among the last bytes: its header completes within HEADER_BYTES + 1
            end = min(end, self._la_scan - base + HEADER_BYTES + 1)
        if self._la_heap:
            end = min(end, self._la_heap[0][0] - base)
        return end - n

    def _header(self, buf: bytes | bytearray, p: int, n: int) -> int | str | None:
        """Total frame length of the candidate at ``p``, a reason to reject it, or None (wait)."""
        have = n - p
        if have >= 2:
            addr_is_reply = buf[p + 1] >= REPLY_FLAG
            if addr_is_reply != self._host:
                return "address"
        if have >= HEADER_BYTES:
            length = buf[p + 2] | (buf[p + 3] << 8)
            if length < self._min_len or length > MAX_LEN_FIELD:
                return "length"
        if have < HEADER_BYTES + 1:
            return None
        if (buf[p + 4] >= REPLY_FLAG) != self._host:
            return "command"
        return length + FRAME_OVERHEAD_BYTES

    def _echo_length(self, buf: bytearray, p: int, n: int) -> int:
        """Length of a complete, CRC-good frame of the other role at ``p``, else 0."""
        if n - p < HEADER_BYTES + 1 or (buf[p + 4] >= REPLY_FLAG) == self._host:
            return 0
        length = buf[p + 2] | (buf[p + 3] << 8)
        total = length + FRAME_OVERHEAD_BYTES
        if length < 1 or length > MAX_LEN_FIELD or p + total > n:
            return 0
        frame = bytes(buf[p : p + total])
        crc = crc16_lms_array(np.frombuffer(frame, _U8, total - 2))
        return total if crc == frame[-2] | (frame[-1] << 8) else 0

    def _telegram(self, frame: bytes) -> Telegram:
        self.stats.telegrams += 1
        if self._host:
            return Telegram(frame[1], frame[4], frame[5:-3], frame[-3])
        return Telegram(frame[1], frame[4], frame[5:-2], None)

    def _drop_candidate(
        self, buf: bytearray, p: int, n: int, reason: str, events: list[Event]
    ) -> int:
        """Drop the failed candidate at ``p`` up to the next STX after it; return that index."""
        nxt = buf.find(_STX_BYTES, p + 1, n)
        end = n if nxt < 0 else nxt
        self._count_discard(end - p, reason)
        events.append(Discarded(end - p, reason))
        return end

    def _garbage(self, buf: bytearray, a: int, b: int, events: list[Event]) -> None:
        """Report bytes between frames: ACK/NAK (host role, outside a failed frame's span) and
        runs of other bytes."""
        quiet_end = min(b, self._quiet)
        if quiet_end > a:
            self._count_discard(quiet_end - a, "garbage")
            events.append(Discarded(quiet_end - a, "garbage"))
            a = quiet_end
            if a == b:
                return
        chunk = bytes(buf[a:b])
        if not self._host or not any(x in chunk for x in _ACK_NAK):
            self._count_discard(len(chunk), "garbage")
            events.append(Discarded(len(chunk), "garbage"))
            return
        run = 0
        for x in chunk:
            if x in (ACK, NAK):
                if run:
                    self._count_discard(run, "garbage")
                    events.append(Discarded(run, "garbage"))
                    run = 0
                if x == ACK:
                    self.stats.acks += 1
                    events.append(Ack())
                else:
                    self.stats.naks += 1
                    events.append(Nak())
            else:
                run += 1
        if run:
            self._count_discard(run, "garbage")
            events.append(Discarded(run, "garbage"))

    def _count_discard(self, count: int, reason: str) -> None:
        self.stats.discarded_bytes += count
        by = self.stats.discarded_by_reason
        by[reason] = by.get(reason, 0) + count

    def _la_reset(self) -> None:
        self._la_scan = self._base
        self._la_heap = []

    def _look_ahead(self, buf: bytearray, head: int, n: int) -> int | None:
        """Start of a complete good frame inside the waiting candidate at ``head``, if any.

        Each STX is header-checked once as an inner candidate and CRC-checked once when its frame
        is complete, however the bytes arrive and however often the head moves on.
        """
        base = self._base
        head_abs = base + head
        p = max(self._la_scan - base, head + 1)
        while True:
            p = buf.find(_STX_BYTES, p, n)
            if p < 0:
                p = n
                break
            verdict = self._header(buf, p, n)
            if verdict is None:
                break  # its header is not complete yet: look again on the next feed
            if isinstance(verdict, int):
                heapq.heappush(self._la_heap, (base + p + verdict, base + p))
            p += 1
        self._la_scan = base + p
        good: list[tuple[int, int]] = []
        heap = self._la_heap
        while heap and heap[0][0] <= base + n:
            end_abs, start_abs = heapq.heappop(heap)
            if start_abs <= head_abs:
                continue  # behind the head: the main loop has judged it already
            a, b = start_abs - base, end_abs - base
            frame = bytes(buf[a:b])
            crc = crc16_lms_array(np.frombuffer(frame, _U8, b - a - 2))
            if crc == frame[-2] | (frame[-1] << 8):
                good.append((end_abs, start_abs))
        if not good:
            return None
        first = min(good, key=lambda e: e[1])
        for entry in good:
            if entry is not first:
                heapq.heappush(heap, entry)  # still an inner candidate of a later head
        return first[1] - base
