"""Sensor -> host replies: typed decoders (host side) and encoders (the mock's side).

:func:`decode_reply` turns a reply :class:`Telegram` (host-role codec) into one of the reply
types (defined in :mod:`drivers.lms2xx.reply_types`, re-exported here). It raises
RemoteProtocolError with a message naming what is wrong when the reply is malformed; the codec
itself never raises. :func:`encode_reply` is its inverse, and the ``encode_*`` helpers build each
reply from plain values for the mock LMS291.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, assert_never

import numpy as np
from numpy.typing import NDArray

from companion.errors import LocalUsageError, RemoteProtocolError

from .codec import Telegram, encode_frame
from .constants import (
    COUNT_INTERLACED_BIT,
    COUNT_N_MASK,
    COUNT_PARTIAL_MASK,
    COUNT_PARTIAL_SHIFT,
    COUNT_UNIT_SHIFT,
    MEASURING_MODE_DEFAULT,
    MODE_CHANGE_OK,
    REPLY_ADDRESS,
    RPL_INVALID_COMMAND,
    RPL_MEASURED,
    RPL_MODE_CHANGE,
    RPL_POWER_ON,
    RPL_READ_CONFIG,
    RPL_RESET_ACK,
    RPL_STATUS,
    RPL_TYPE,
    RPL_VARIANT,
    RPL_WRITE_CONFIG,
    STATUS_OK,
    UNIT_CODES,
    UNIT_TO_CODE,
)
from .lms_config import LmsConfig
from .measured import decode_range_words, default_angles_rad
from .reply_types import (
    ConfigReply,
    ConfigWriteReply,
    InvalidCommand,
    MeasuredValues,
    ModeChangeReply,
    PowerOn,
    Reply,
    ResetAck,
    TypeReply,
    VariantReply,
    measured_to_scan,
    new_scan,
)
from .scan import Scan
from .status_block import StatusReply, decode_status_data, encode_status_data

__all__ = [
    "ConfigReply",
    "ConfigWriteReply",
    "InvalidCommand",
    "MeasuredValues",
    "ModeChangeReply",
    "PowerOn",
    "Reply",
    "ResetAck",
    "StatusReply",
    "TypeReply",
    "VariantReply",
    "decode_measured",
    "decode_reply",
    "encode_config_reply",
    "encode_config_write_reply",
    "encode_invalid_command",
    "encode_measured_values",
    "encode_mode_change_reply",
    "encode_power_on",
    "encode_reply",
    "encode_reset_ack",
    "encode_status_reply",
    "encode_type_reply",
    "encode_variant_reply",
    "frames_measured_scans",
    "measured_scan",
]

_U16 = np.dtype("<u2")
_UNSEEN: Any = object()  # a count word frames_measured_scans has not met yet
# a B0h reply frame's bytes besides its data: STX ADDR LEN LEN CMD ... STATUS CRC CRC
_MEASURED_FRAME_OVERHEAD = 8


# -- decoding --------------------------------------------------------------------------------------


def _ascii(text: str, what: str) -> bytes:
    try:
        return text.encode("ascii")
    except UnicodeEncodeError as exc:
        raise LocalUsageError(f"{what} must be ASCII, got {text!r}") from exc


def _text(data: bytes) -> str:
    return data.decode("ascii", errors="replace").rstrip("\x00")


def _need(data: bytes, n: int, what: str) -> None:
    if len(data) != n:
        raise RemoteProtocolError(f"{what} carries {n} data bytes, got {len(data)}")


def decode_measured(data: bytes, status: int = STATUS_OK) -> MeasuredValues:
    """B0h data (count word, values, optional indices) -> MeasuredValues."""
    return MeasuredValues(*_measured_fields(data), status)


def measured_scan(
    t: Telegram, received_s: float, measuring_mode: int = MEASURING_MODE_DEFAULT
) -> Scan:
    """``decode_reply(t).to_scan(received_s, measuring_mode=measuring_mode)`` for a B0h reply
    telegram, without the MeasuredValues in between: the same scan, the same errors
    (RemoteProtocolError for a malformed reply). The client's and replay's path. The status
    byte is kept in the scan, not judged here: whether the scan may be used is the caller's
    decision (:mod:`drivers.lms2xx.status_byte`)."""
    if t.status is None or t.command != RPL_MEASURED:
        raise LocalUsageError(
            "measured_scan needs a B0h reply telegram from a host-role codec, got command "
            f"{t.command:02X}h{'' if t.status is not None else ' without a status byte'}"
        )
    return measured_to_scan(*_measured_fields(t.data), t.status, received_s, measuring_mode)


def frames_measured_scans(
    frames: NDArray[np.uint8],
    received_s: Sequence[float],
    measuring_mode: int = MEASURING_MODE_DEFAULT,
) -> list[Scan | None]:
    """:func:`measured_scan` of the reply telegram in each row of ``frames`` (whole reply frames
    of one length with a good CRC: :meth:`Lms2xxCodec.whole_frames`), received at
    ``received_s[i]``, for many at once (a recording's, read ahead): the same scans, their
    ranges decoded in one call (each scan's arrays are rows of one array). None for a row that
    is not a B0h reply, that :func:`measured_scan` would refuse (call it on that telegram: its
    error), or whose value count or unit differs from the first B0h row's."""
    k, size = frames.shape
    out: list[Scan | None] = [None] * k
    data_bytes = size - _MEASURED_FRAME_OVERHEAD  # the B0h data: count word, values, indices
    if data_bytes < 2:
        return out
    count = frames[:, 5].astype(np.int64) | (frames[:, 6].astype(np.int64) << 8)
    n = count & COUNT_N_MASK
    extra = data_bytes - 2 - 2 * n
    unit_code = count >> COUNT_UNIT_SHIFT
    ok = (frames[:, 4] == RPL_MEASURED) & ((extra == 0) | (extra == 2))
    ok &= np.isin(unit_code, list(UNIT_CODES))
    idx = np.flatnonzero(ok)
    if not idx.size:
        return out
    first = idx[0]
    idx = idx[(n[idx] == n[first]) & (unit_code[idx] == unit_code[first])]
    n_values, unit = int(n[first]), UNIT_CODES[int(unit_code[first])]
    words = np.ascontiguousarray(frames[idx, 7 : 7 + 2 * n_values]).view(_U16).reshape(-1)
    try:
        range_m, codes = decode_range_words(words, unit=unit, measuring_mode=measuring_mode)
    except LocalUsageError:  # a measuring mode the decoder does not know: measured_scan says so
        return out
    range_m = range_m.reshape(idx.size, n_values)
    codes = codes.reshape(idx.size, n_values)
    status = frames[idx, size - 3].tolist()
    if extra[first]:  # the real-time indices (every taken row has them, or none does)
        scan_index, telegram_index = frames[idx, size - 5].tolist(), frames[idx, size - 4].tolist()
    else:
        scan_index = telegram_index = [None] * idx.size
    # by count word (it fixes the variant): its partial scan, interlacing and beam angles
    variants: dict[int, tuple[int, bool, NDArray[np.float64]] | None] = {}
    # each scan's arrays are row views of the batch's, made in one call each (list(...))
    rows = zip(
        idx.tolist(),
        count[idx].tolist(),
        list(range_m),
        list(codes),
        status,
        scan_index,
        telegram_index,
        strict=True,
    )
    for i, c, range_row, code_row, status_byte, scan_i, telegram_i in rows:
        variant = variants.get(c, _UNSEEN)
        if variant is _UNSEEN:
            partial_scan = (c >> COUNT_PARTIAL_SHIFT) & COUNT_PARTIAL_MASK
            interlaced = bool(c & COUNT_INTERLACED_BIT)
            try:
                angles_rad = default_angles_rad(
                    n_values, partial_scan=partial_scan, interlaced=interlaced
                )
                variant = (partial_scan, interlaced, angles_rad)
            except RemoteProtocolError:  # a count no variant sends
                variant = None
            variants[c] = variant
        if variant is None:
            continue
        partial_scan, interlaced, angles_rad = variant
        out[i] = new_scan(
            range_row,
            code_row,
            angles_rad,
            unit,
            status_byte,
            received_s[i],
            partial_scan,
            interlaced,
            scan_i,
            telegram_i,
        )
    return out


def _measured_fields(
    data: bytes,
) -> tuple[NDArray[np.uint16], str, int, bool, int | None, int | None]:
    """B0h data -> MeasuredValues' fields but the status, in its order; RemoteProtocolError."""
    if len(data) < 2:
        raise RemoteProtocolError("B0h reply too short to hold its count word")
    count = data[0] | (data[1] << 8)
    n = count & COUNT_N_MASK
    extra = len(data) - 2 - 2 * n
    if extra not in (0, 2):
        raise RemoteProtocolError(
            f"B0h count word says {n} values ({2 + 2 * n} bytes, or 2 more with real-time "
            f"indices) but the reply carries {len(data)} data bytes"
        )
    unit_code = count >> COUNT_UNIT_SHIFT
    unit = UNIT_CODES.get(unit_code)
    if unit is None:
        raise RemoteProtocolError(f"B0h unit bits {unit_code:02b} are neither cm (00) nor mm (01)")
    # frombuffer(buffer, dtype, count, offset), positional: numpy parses keywords at a cost
    # that shows at 75 telegrams a second
    words: NDArray[np.uint16] = np.frombuffer(data, _U16, n, 2)
    return (
        words,
        unit,
        (count >> COUNT_PARTIAL_SHIFT) & COUNT_PARTIAL_MASK,
        bool(count & COUNT_INTERLACED_BIT),
        data[-2] if extra else None,
        data[-1] if extra else None,
    )


def decode_reply(t: Telegram) -> Reply:
    """A reply telegram as its typed reply; RemoteProtocolError if it is malformed."""
    if t.status is None:
        raise LocalUsageError(
            "decode_reply needs a reply telegram from a host-role codec (it has a status byte)"
        )
    cmd, data, status = t.command, t.data, t.status
    if cmd == RPL_MEASURED:
        return decode_measured(data, status)
    if cmd == RPL_MODE_CHANGE:
        _need(data, 1, "A0h (mode change reply)")
        return ModeChangeReply(data[0] == MODE_CHANGE_OK, data[0], status)
    if cmd == RPL_STATUS:
        return decode_status_data(data, status)
    if cmd == RPL_TYPE:
        return TypeReply(_text(data), status)
    if cmd == RPL_VARIANT:
        _need(data, 5, "BBh (variant reply)")
        angle, res = data[1] | (data[2] << 8), data[3] | (data[4] << 8)
        return VariantReply(data[0] == 0x01, angle, res, status)
    if cmd == RPL_READ_CONFIG:
        return ConfigReply(LmsConfig.from_bytes(data), status)
    if cmd == RPL_WRITE_CONFIG:
        if not data:
            raise RemoteProtocolError("F7h (configuration write reply) has no result byte")
        cfg = LmsConfig.from_bytes(data[1:]) if len(data) > 1 else None
        return ConfigWriteReply(data[0] == 0x01, cfg, status)
    if cmd == RPL_POWER_ON:
        return PowerOn(_text(data), status)
    if cmd == RPL_RESET_ACK:
        _need(data, 0, "91h (reset acknowledge)")
        return ResetAck(status)
    if cmd == RPL_INVALID_COMMAND:
        return InvalidCommand(data, status)
    raise RemoteProtocolError(
        f"reply command {cmd:02X}h is not one the LMS2xx sends (expected 90h-92h, A0h, B0h, "
        f"B1h, BAh, BBh, F4h or F7h): wrong device on this port?"
    )


# -- encoding (sensor side) ------------------------------------------------------------------------


def encode_measured_values(
    words: NDArray[np.uint16],
    *,
    unit: str,
    status: int = STATUS_OK,
    partial: int = 0,
    interlaced: bool = False,
    indices: tuple[int, int] | None = None,
    address: int = REPLY_ADDRESS,
) -> bytes:
    """A B0h telegram from raw value words (see measured.encode_range_words for metres)."""
    n = int(words.shape[0])
    if n > COUNT_N_MASK:
        raise LocalUsageError(f"a B0h telegram holds at most {COUNT_N_MASK} values, got {n}")
    if unit not in UNIT_TO_CODE:
        raise LocalUsageError(f"LMS2xx unit must be 'cm' or 'mm', got {unit!r}")
    if not 0 <= partial <= COUNT_PARTIAL_MASK:
        raise LocalUsageError(f"partial-scan number must be 0..3, got {partial}")
    count = (
        n
        | (partial << COUNT_PARTIAL_SHIFT)
        | (COUNT_INTERLACED_BIT if interlaced else 0)
        | (UNIT_TO_CODE[unit] << COUNT_UNIT_SHIFT)
    )
    data = count.to_bytes(2, "little") + np.asarray(words, dtype=_U16).tobytes()
    if indices is not None:
        if not all(0 <= i <= 0xFF for i in indices):
            raise LocalUsageError(f"real-time indices are bytes (modulo 256), got {indices}")
        data += bytes(indices)
    return encode_frame(RPL_MEASURED, data, address=address, status=status)


def encode_mode_change_reply(
    result: int = MODE_CHANGE_OK, *, status: int = STATUS_OK, address: int = REPLY_ADDRESS
) -> bytes:
    return encode_frame(RPL_MODE_CHANGE, bytes([result]), address=address, status=status)


def encode_type_reply(text: str, *, status: int = STATUS_OK, address: int = REPLY_ADDRESS) -> bytes:
    return encode_frame(RPL_TYPE, _ascii(text, "type string"), address=address, status=status)


def encode_variant_reply(
    ok: bool,
    angle_deg: int,
    resolution_cdeg: int,
    *,
    status: int = STATUS_OK,
    address: int = REPLY_ADDRESS,
) -> bytes:
    data = (
        bytes([0x01 if ok else 0x00])
        + angle_deg.to_bytes(2, "little")
        + resolution_cdeg.to_bytes(2, "little")
    )
    return encode_frame(RPL_VARIANT, data, address=address, status=status)


def encode_config_reply(
    config: LmsConfig, *, status: int = STATUS_OK, address: int = REPLY_ADDRESS
) -> bytes:
    return encode_frame(RPL_READ_CONFIG, config.to_bytes(), address=address, status=status)


def encode_config_write_reply(
    ok: bool,
    config: LmsConfig | None = None,
    *,
    status: int = STATUS_OK,
    address: int = REPLY_ADDRESS,
) -> bytes:
    data = bytes([0x01 if ok else 0x00]) + (config.to_bytes() if config is not None else b"")
    return encode_frame(RPL_WRITE_CONFIG, data, address=address, status=status)


def encode_power_on(
    text: str = "LMS291;S05 power on", *, status: int = STATUS_OK, address: int = REPLY_ADDRESS
) -> bytes:
    return encode_frame(
        RPL_POWER_ON, _ascii(text, "power-on string"), address=address, status=status
    )


def encode_reset_ack(*, status: int = STATUS_OK, address: int = REPLY_ADDRESS) -> bytes:
    return encode_frame(RPL_RESET_ACK, address=address, status=status)


def encode_invalid_command(
    data: bytes = b"", *, status: int = STATUS_OK, address: int = REPLY_ADDRESS
) -> bytes:
    return encode_frame(RPL_INVALID_COMMAND, data, address=address, status=status)


def encode_status_reply(reply: StatusReply, *, address: int = REPLY_ADDRESS) -> bytes:
    return encode_frame(RPL_STATUS, encode_status_data(reply), address=address, status=reply.status)


def encode_reply(reply: Reply, *, address: int = REPLY_ADDRESS) -> bytes:
    """The frame for any typed reply (the inverse of :func:`decode_reply`)."""
    match reply:
        case MeasuredValues():
            return encode_measured_values(
                reply.words,
                unit=reply.unit,
                status=reply.status,
                partial=reply.partial_scan,
                interlaced=reply.interlaced,
                indices=(
                    None
                    if reply.scan_index is None or reply.telegram_index is None
                    else (reply.scan_index, reply.telegram_index)
                ),
                address=address,
            )
        case ModeChangeReply():
            return encode_mode_change_reply(reply.result, status=reply.status, address=address)
        case StatusReply():
            return encode_status_reply(reply, address=address)
        case TypeReply():
            return encode_type_reply(reply.text, status=reply.status, address=address)
        case VariantReply():
            return encode_variant_reply(
                reply.ok,
                reply.angle_deg,
                reply.resolution_cdeg,
                status=reply.status,
                address=address,
            )
        case ConfigReply():
            return encode_config_reply(reply.config, status=reply.status, address=address)
        case ConfigWriteReply():
            return encode_config_write_reply(
                reply.ok, reply.config, status=reply.status, address=address
            )
        case PowerOn():
            return encode_power_on(reply.text, status=reply.status, address=address)
        case ResetAck():
            return encode_reset_ack(status=reply.status, address=address)
        case InvalidCommand():
            return encode_invalid_command(reply.data, status=reply.status, address=address)
        case _:
            assert_never(reply)
