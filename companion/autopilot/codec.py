"""The MAVLink 2 codec: pymavlink's generated dialect used sans-I/O (bytes in, messages out).

Only the generated ``MAVLink`` class is used (``parse_buffer`` / ``msg.pack``), never mavutil.
Bad input (CRC, length, signature) never raises: it is counted and skipped.
"""

from __future__ import annotations

import binascii
import hashlib
import hmac
import logging
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.jit import kernel

log = logging.getLogger(__name__)

# MAVLink signing timestamps count 10 us units since 2015-01-01 00:00 UTC.
SIGNING_EPOCH_UNIX_S = 1420070400.0
_MARKERS = (0xFD, 0xFE)
_MIN_FRAME = 8  # pymavlink's HEADER_LEN_V1 + 2: what it expects before a header is seen
_V2_OVERHEAD = 12  # STX LEN INCOMPAT COMPAT SEQ SYS COMP MSGID(3) + CRC(2)
_V2_SIGNATURE = 13
_V1_OVERHEAD = 8  # STX LEN SEQ SYS COMP MSGID + CRC(2)
# A stream (link id, system, component) first heard with a signing timestamp this far (10 us
# units: one minute) behind ours is refused, as pymavlink and the C library refuse it.
_NEW_STREAM_MAX_BEHIND = 6_000_000


_REV8 = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))


def mcrf4xx_crc(data: bytes, crc: int = 0xFFFF) -> int:
    """MAVLink's X.25 checksum (CRC-16/MCRF4XX), in C speed.

    CRC-16/MCRF4XX is the bit-reflected form of binascii's CRC-CCITT (poly 0x1021): running
    ``crc_hqx`` over bit-reversed bytes from the bit-reversed start value and reversing the
    result gives the same value as pymavlink's byte loop, ~20x faster.
    """
    rev = (_REV8[crc & 0xFF] << 8) | _REV8[crc >> 8]
    c = binascii.crc_hqx(data.translate(_REV8), rev)
    return (_REV8[c & 0xFF] << 8) | _REV8[c >> 8]


# The telemetry that streams at tens of Hz: decoded here (C-speed CRC, one struct unpack) into
# the same pymavlink message objects, rather than through pymavlink's byte-wise Python parser.
_FAST_TYPES: dict[int, Any] = {
    cls.id: cls
    for cls in (mavlink.MAVLink_attitude_message, mavlink.MAVLink_local_position_ned_message)
}


# Each message's crc_extra as the byte the frame CRC ends with (one CRC call over header,
# payload and this byte gives the same value as accumulating the byte separately).
_CRC_EXTRA_BYTE: dict[int, bytes] = {
    msg_id: bytes((cls.crc_extra,)) for msg_id, cls in mavlink.mavlink_map.items()
}


# The same bytes bit-reversed: with the datagram bit-reversed once (``translate``), each frame's
# CRC is ``crc_hqx`` over a slice of it and this byte, compared with its reversed CRC bytes.
_CRC_EXTRA_REV: dict[int, bytes] = {
    msg_id: bytes((_REV8[cls.crc_extra],)) for msg_id, cls in mavlink.mavlink_map.items()
}
_CRC_INIT_REV = (_REV8[0xFF] << 8) | _REV8[0xFF]

# Each message id's crc_extra, -1 for the ids outside the dialect (for the compiled walk).
_CRC_EXTRA_TABLE = np.full(max(mavlink.mavlink_map) + 1, -1, np.int16)
for _msg_id, _cls in mavlink.mavlink_map.items():
    _CRC_EXTRA_TABLE[_msg_id] = _cls.crc_extra
_CRC_EXTRA_TABLE.flags.writeable = False  # (the kernel's signature takes it read-only)


@kernel(
    "void(Array(uint8, 1, 'C', readonly=True), int64[:], Array(int16, 1, 'C', readonly=True), "
    "boolean[:], int64[:])"
)
def _dropped_frames_kernel(
    data: NDArray[np.uint8],
    ends: NDArray[np.int64],
    crc_extra: NDArray[np.int16],
    kept: NDArray[np.bool_],
    out: NDArray[np.int64],
) -> None:  # pragma: no cover (compiled; tested against the Python walk)
    """For the datagrams ``data`` holds back to back (datagram j ends at ``ends[j]``), the
    number of frames in datagram j when it is nothing but frames :meth:`MavlinkCodec.feed_datagram`
    drops unparsed, else 0, into ``out[j]``: its walk from the datagram's start, frame by frame
    (a v2 or v1 start marker, a length that ends the datagram or is followed by a marker), up to
    the first frame that is ``kept`` (by id), signed, of an id outside the dialect
    (``crc_extra`` -1 or beyond it) or whose CRC (MAVLink's X.25, CRC-16/MCRF4XX, over the
    frame after its marker, then the id's crc_extra byte) is not its last two bytes."""
    start = 0
    for j in range(ends.shape[0]):
        end_j = ends[j]
        n = end_j - start
        i = np.int64(0)
        frames = 0
        while i + 10 <= n:
            at = start + i
            marker = data[at]
            if marker == 0xFD:
                msg_id = np.int64(data[at + 7]) | (np.int64(data[at + 8]) << 8)
                msg_id |= np.int64(data[at + 9]) << 16
                signed = (data[at + 2] & 1) != 0
                total = np.int64(data[at + 1]) + 12 + (13 if signed else 0)
            elif marker == 0xFE:
                msg_id = np.int64(data[at + 5])
                signed = False
                total = np.int64(data[at + 1]) + 8
            else:
                break
            end = i + total
            if end > n or (end < n and data[start + end] != 0xFD and data[start + end] != 0xFE):
                break
            if msg_id >= kept.shape[0] or kept[msg_id]:
                break
            if msg_id >= crc_extra.shape[0] or crc_extra[msg_id] < 0 or signed:
                break
            crc = np.int64(0xFFFF)
            for q in range(at + 1, start + end - 2):
                tmp = (np.int64(data[q]) ^ crc) & 0xFF
                tmp = (tmp ^ (tmp << 4)) & 0xFF
                crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
            tmp = (np.int64(crc_extra[msg_id]) ^ crc) & 0xFF
            tmp = (tmp ^ (tmp << 4)) & 0xFF
            crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
            wire = np.int64(data[start + end - 2]) | (np.int64(data[start + end - 1]) << 8)
            if crc != wire:
                break  # a corrupt length could swallow a frame we need: pymavlink resyncs
            frames += 1
            i = end
        out[j] = frames if i == n and frames else 0
        start = end_j


def signing_timestamp(unix_time_s: float) -> int:
    return max(0, int((unix_time_s - SIGNING_EPOCH_UNIX_S) * 100_000))


@dataclass(frozen=True, slots=True)
class SigningSetup:
    key: bytes  # 32 bytes
    unix_time_s: float  # wall-clock time at start: the first outgoing signature timestamp
    link_id: int = 0
    require_signed: bool = False


class MavlinkCodec:
    """Wraps one ``MAVLink`` object: our identity, sequence numbers and the signing state."""

    def __init__(
        self,
        system_id: int,
        component_id: int,
        signing: SigningSetup | None = None,
        *,
        keep_ids: frozenset[int] | None = None,
    ) -> None:
        self.mav: Any = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        self.bad_count = 0
        # Message ids the owner handles; with them, :meth:`feed_datagram` drops other frames
        # before pymavlink parses them (most telemetry: pymavlink costs ~50 us a message).
        self.keep_ids = keep_ids
        self.skipped_count = 0
        self._accept_unsigned = signing is None or not signing.require_signed
        if signing is not None:
            if len(signing.key) != 32:
                raise ValueError(f"signing key must be 32 bytes, got {len(signing.key)}")
            s = self.mav.signing
            s.secret_key = signing.key
            s.link_id = signing.link_id & 0xFF
            s.timestamp = signing_timestamp(signing.unix_time_s)
            s.sign_outgoing = True
            s.allow_unsigned_callback = self._allow_unsigned
            # pymavlink's own check stores a stream's timestamp before it verifies the
            # signature: one garbled (or forged, no key needed) frame stamped 0xFFFFFFFFFFFF
            # would make every later genuine frame "old" and lock the autopilot out. Its
            # decode calls ``self.check_signature``: this instance's attribute wins.
            self.mav.check_signature = self._check_signature
        # Why the last frame was refused for its signature (for the owner's throttled
        # warning), and why the frame being decoded failed its check (until pymavlink asks
        # :meth:`_allow_unsigned` about it, which it does next).
        self.last_refusal = ""
        self._check_failure = ""

    def _check_signature(self, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        """Whether a signed frame (CRC already good) carries a valid signature with a
        timestamp newer than its stream's last: the rules of pymavlink's ``check_signature``,
        but the stream's timestamp (and our outgoing one) advance only for a frame whose
        signature is verified, so bytes without the key can never change the signing state."""
        signing = self.mav.signing
        key: bytes = signing.secret_key
        link_id = msgbuf[-13]
        timestamp = int.from_bytes(msgbuf[-12:-6], "little")
        stream = (link_id, src_system, src_component)
        last = signing.stream_timestamps.get(stream)
        if last is not None and timestamp <= last:
            return self._signature_failed(f"old timestamp from {src_system}/{src_component}")
        if last is None and timestamp + _NEW_STREAM_MAX_BEHIND < signing.timestamp:
            return self._signature_failed(
                f"new stream {src_system}/{src_component} more than a minute behind our clock"
            )
        digest = hashlib.sha256(key + bytes(msgbuf[:-6])).digest()[:6]
        if not hmac.compare_digest(digest, bytes(msgbuf[-6:])):
            return self._signature_failed(f"bad signature from {src_system}/{src_component}")
        signing.stream_timestamps[stream] = timestamp
        # the next outgoing timestamp is never behind one a verified peer has used
        signing.timestamp = max(signing.timestamp, timestamp)
        return True

    def _signature_failed(self, why: str) -> bool:
        self._check_failure = why
        return False

    def _allow_unsigned(self, _mav: Any, msg_id: int) -> bool:
        """pymavlink's question for a frame without a valid signature: take it anyway?"""
        why, self._check_failure = self._check_failure, ""
        if not self._accept_unsigned:
            self.last_refusal = why or f"unsigned message {msg_id}"
        return self._accept_unsigned

    @property
    def rejected_count(self) -> int:
        """Messages dropped for a missing or bad signature."""
        return int(self.mav.signing.reject_count)

    def discard_partial(self) -> int:
        """Drop a partly received frame (a UDP datagram never continues the previous one)."""
        mav = self.mav
        if not mav.buf and mav.expected_length == _MIN_FRAME:
            return 0  # nothing held (every datagram but a cut one): nothing to reset
        left = len(mav.buf) - mav.buf_index
        if left:
            self.bad_count += 1
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = _MIN_FRAME
        return int(left)

    def feed(self, data: bytes) -> list[Any]:
        """Parse bytes; returns the complete, valid messages (bad ones are counted).

        pymavlink consumes a whole frame's claimed length when the frame turns out bad (or of
        an id outside the dialect, which it cannot check), so a stray 0xFD/0xFE in noise would
        swallow the good frames behind it; we resynchronise one byte after the false start
        marker instead.
        """
        out: list[Any] = []
        mav = self.mav
        try:
            m = mav.parse_char(data)
            while m is not None:
                kind = m.get_type()
                if kind == "BAD_DATA":
                    self.bad_count += 1
                    bad = bytes(m.data)
                    reason = str(m.reason)
                    if len(bad) > 1 and bad[0] in _MARKERS and "signature" not in reason:
                        mav.buf = bytearray(bad[1:]) + mav.buf[mav.buf_index :]
                        mav.buf_index = 0
                        mav.expected_length = _MIN_FRAME
                elif kind.startswith("UNKNOWN"):
                    # Outside our dialect: not ours to judge, but pymavlink takes its length on
                    # trust (no crc_extra, no CRC check), so a stray marker before bytes that
                    # read as an unknown id would swallow the real frames it covers. Look again
                    # one byte after its start (a real unknown frame is dropped either way).
                    mav.buf = bytearray(m.get_msgbuf()[1:]) + mav.buf[mav.buf_index :]
                    mav.buf_index = 0
                    mav.expected_length = _MIN_FRAME
                else:
                    out.append(m)
                m = mav.parse_char(b"")
        except Exception as exc:  # pymavlink raises MAVError (and worse) on some garbage
            self.bad_count += 1
            mav.buf = bytearray()
            mav.buf_index = 0
            mav.expected_length = _MIN_FRAME
            log.debug("undecodable MAVLink input skipped: %s", exc)
        return out

    def feed_whole(self, data: bytes) -> list[Any]:
        """:meth:`feed` for bytes that end where a frame must end (a UDP datagram: a frame
        never continues in the next one). A frame still incomplete at the end can never
        complete: its start marker was a stray 0xFD/0xFE, or its length byte was corrupted,
        and the frames it seemed to swallow are real. So its first byte is dropped (counted
        as bad) and the rest parsed again, until nothing is held: a real frame after a false
        start is found, as the C library would find it one byte later on a stream."""
        out = self.feed(data)
        mav = self.mav
        while mav.buf_index < len(mav.buf):
            held = bytes(mav.buf[mav.buf_index + 1 :])
            self.bad_count += 1
            mav.buf = bytearray()
            mav.buf_index = 0
            mav.expected_length = _MIN_FRAME
            out += self.feed(held)
        return out

    def feed_datagram(self, data: bytes) -> list[Any]:
        """:meth:`feed_whole` for one datagram, dropping the frames whose message id is not in
        ``keep_ids`` unparsed. A frame is dropped only when its length is plausible (the
        datagram ends, or a start marker follows, right after it); from the first byte that
        is not a frame start, the rest goes to pymavlink as it is. Only messages with an id
        in ``keep_ids`` are returned."""
        keep = self.keep_ids
        if keep is None:
            return self.feed_whole(data)
        n = len(data)
        i = 0
        kept: list[bytes] = []
        out: list[Any] = []
        start = 0  # of the bytes not yet dropped
        rev: bytes | None = None  # the datagram bit-reversed, made at the first CRC
        while i + 10 <= n:
            marker = data[i]
            if marker == 0xFD:
                msg_id = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
                total = data[i + 1] + _V2_OVERHEAD + (_V2_SIGNATURE if data[i + 2] & 1 else 0)
            elif marker == 0xFE:
                msg_id = data[i + 5]
                total = data[i + 1] + _V1_OVERHEAD
            else:
                break
            end = i + total
            if end > n or (end < n and data[end] not in _MARKERS):
                break
            if msg_id not in keep:
                if rev is None:
                    rev = data.translate(_REV8)
                if not _crc_ok_rev(rev, i, end, msg_id, signed=marker == 0xFD and data[i + 2] & 1):
                    # a corrupt length could swallow a frame we need: pymavlink resyncs
                    break
                if i > start:
                    kept.append(data[start:i])
                start = end
                self.skipped_count += 1
            elif (
                marker == 0xFD
                and msg_id in _FAST_TYPES
                and not data[i + 2] & 1
                and self.mav.signing.secret_key is None  # (signed links: pymavlink checks)
            ):
                msg = _decode_fast(_FAST_TYPES[msg_id], data, i, end)
                if msg is not None:
                    if i > start:  # in wire order: what came before it first
                        kept.append(data[start:i])
                    if kept:
                        out += self.feed_whole(b"".join(kept))
                        kept = []
                    out.append(msg)
                    start = end
            i = end
        if start == n and not kept:
            return out  # every frame handled here (the common case): nothing for pymavlink
        if start:
            kept.append(data[start:])
            data = b"".join(kept)
        if data:
            # what pymavlink parsed after a bail-out may hold other messages still
            out += [m for m in self.feed_whole(data) if m.get_msgId() in keep]
        return out

    def dropped_frames(self, datagrams: Sequence[bytes]) -> list[int]:
        """For each datagram, how many frames :meth:`feed_datagram` would drop unparsed when it
        drops every frame in it and so returns nothing (most telemetry, when the owner keeps few
        ids), else 0 (feed that one). The same walk and checks as :meth:`feed_datagram`, for
        many datagrams at once (a recording's, read ahead: one compiled pass over all of them,
        :func:`_dropped_frames_kernel`). Pure: only ``keep_ids`` is read, nothing changed;
        :meth:`drop_datagram` then makes the state change :meth:`feed_datagram` would have made
        for such a datagram."""
        keep = self.keep_ids
        k = len(datagrams)
        if keep is None or not k:
            return [0] * k
        data = np.frombuffer(b"".join(datagrams), np.uint8)
        ends = np.cumsum(np.fromiter(map(len, datagrams), np.int64, k))
        kept = np.zeros(_CRC_EXTRA_TABLE.shape[0], np.bool_)
        # (an id beyond the table is outside the dialect: such a frame is never dropped)
        kept[[i for i in keep if 0 <= i < kept.shape[0]]] = True
        out = np.zeros(k, np.int64)
        _dropped_frames_kernel(data, ends, _CRC_EXTRA_TABLE, kept, out)
        return out.tolist()  # type: ignore[no-any-return]

    def drop_datagram(self, frames: int) -> None:
        """:meth:`feed_datagram` of a datagram :meth:`dropped_frames` counted ``frames`` for
        (not zero), after :meth:`discard_partial` (as the session feeds a datagram): the same
        state change, without walking it again."""
        mav = self.mav
        if mav.buf or mav.expected_length != _MIN_FRAME:  # (discard_partial's own test)
            self.discard_partial()
        self.skipped_count += frames

    def encode(self, msg: Any) -> bytes:
        buf: bytes = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return buf


def _crc_ok(data: bytes, i: int, end: int, msg_id: int, *, signed: bool | int) -> bool:
    """Whether the frame ``data[i:end]`` of id ``msg_id`` passes its CRC (with the dialect's
    crc_extra). A frame is dropped unparsed only then: a length byte hit by noise must not
    make us skip the HEARTBEAT behind it. Ids outside the dialect and signed frames: False
    (pymavlink judges them)."""
    extra = _CRC_EXTRA_BYTE.get(msg_id)
    if extra is None or signed:
        return False
    crc = mcrf4xx_crc(data[i + 1 : end - 2] + extra)
    return bool(crc == data[end - 2] | (data[end - 1] << 8))


def _crc_ok_rev(rev: bytes, i: int, end: int, msg_id: int, *, signed: bool | int) -> bool:
    """:func:`_crc_ok` on the bit-reversed datagram ``rev`` (one translation a datagram):
    the reflected CRC of the reversed bytes is the reversed CRC, so it is compared with the
    frame's CRC bytes as they read in ``rev`` (high byte first)."""
    extra = _CRC_EXTRA_REV.get(msg_id)
    if extra is None or signed:
        return False
    c = binascii.crc_hqx(extra, binascii.crc_hqx(rev[i + 1 : end - 2], _CRC_INIT_REV))
    return c == (rev[end - 2] << 8) | rev[end - 1]


def _decode_fast(cls: Any, data: bytes, i: int, end: int) -> Any | None:
    """The unsigned MAVLink 2 frame ``data[i:end]`` of type ``cls`` as pymavlink's ``decode``
    makes it, or None when its CRC fails (pymavlink then judges and counts it)."""
    crc = mcrf4xx_crc(data[i + 1 : end - 2] + _CRC_EXTRA_BYTE[cls.id])
    if crc != data[end - 2] | (data[end - 1] << 8):
        return None
    size = cls.unpacker.size
    payload = data[i + 10 : end - 2]
    if len(payload) < size:
        payload += bytes(size - len(payload))  # MAVLink 2 drops trailing zero bytes
    msg = cls(*cls.unpacker.unpack(payload[:size]))
    msg._signed = False
    msgbuf = bytearray(data[i:end])
    msg._msgbuf = msgbuf
    msg._payload = msgbuf[6:-2]
    msg._crc = crc
    msg._header = mavlink.MAVLink_header(
        cls.id, data[i + 2], data[i + 3], data[i + 1], data[i + 4], data[i + 5], data[i + 6]
    )
    return msg
