"""The tilt encoder's CAN frame: a configurable layout, a sans-I/O decoder and an encoder.

Mount encoders differ in where the angle sits in the payload, its width, sign and byte order, so
the layout is data (:class:`EncoderFrameFormat`), not code. ``encode_tilt`` returns a
``can.Message``; :class:`EncoderDecoder` takes ``can.Message`` objects (or a recorded frame's
fields) and returns :class:`TiltSample` values or ``None``: a frame that cannot be read is counted,
never raised.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal, cast

import can
import numpy as np
from numpy.typing import NDArray

from companion.errors import ConfigError

_BYTE_ORDERS = ("little", "big")


@dataclass(frozen=True, slots=True)
class EncoderFrameFormat:
    """Where and how the tilt angle is packed in the encoder's CAN frame.

    tilt_deg = (raw_count - zero_offset_counts) * scale_deg_per_count.
    ``counter_byte`` (optional) is a rolling 0..255 sequence counter used to count lost frames.
    """

    arbitration_id: int = 0x181
    is_extended_id: bool = False
    offset_byte: int = 0
    bits: int = 16
    signed: bool = True
    byte_order: str = "little"
    scale_deg_per_count: float = 0.01
    zero_offset_counts: int = 0
    counter_byte: int | None = None
    dlc: int = 8

    def __post_init__(self) -> None:
        max_id = 0x1FFFFFFF if self.is_extended_id else 0x7FF
        if not 0 <= self.arbitration_id <= max_id:
            raise ConfigError(
                f"encoder.arbitration_id must be in 0..{max_id:#x} "
                f"(extended={self.is_extended_id}), got {self.arbitration_id:#x}"
            )
        if self.bits not in (16, 32):
            raise ConfigError(f"encoder.bits must be 16 or 32, got {self.bits}")
        if self.byte_order not in _BYTE_ORDERS:
            raise ConfigError(
                f"encoder.byte_order must be 'little' or 'big', got {self.byte_order!r}"
            )
        if not 1 <= self.dlc <= 8:
            raise ConfigError(f"encoder.dlc must be 1..8, got {self.dlc}")
        if self.offset_byte < 0 or self.offset_byte + self.bits // 8 > self.dlc:
            raise ConfigError(
                f"encoder.offset_byte {self.offset_byte} with {self.bits} bits does not fit in "
                f"a {self.dlc}-byte frame"
            )
        if self.counter_byte is not None:
            inside = self.offset_byte <= self.counter_byte < self.offset_byte + self.bits // 8
            if inside or not 0 <= self.counter_byte < self.dlc:
                raise ConfigError(
                    f"encoder.counter_byte {self.counter_byte} must be inside the frame and "
                    "must not overlap the angle field"
                )
        if not math.isfinite(self.scale_deg_per_count) or self.scale_deg_per_count == 0.0:
            raise ConfigError(
                f"encoder.scale_deg_per_count must be finite and non-zero, "
                f"got {self.scale_deg_per_count}"
            )

    @property
    def n_bytes(self) -> int:
        return self.bits // 8

    @property
    def count_range(self) -> tuple[int, int]:
        if self.signed:
            return -(1 << (self.bits - 1)), (1 << (self.bits - 1)) - 1
        return 0, (1 << self.bits) - 1

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any]) -> EncoderFrameFormat:
        """From a config table (e.g. ``[scanner.encoder]`` in TOML); unknown keys are errors."""
        known = set(cls.__dataclass_fields__)
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(
                f"encoder: unknown key(s) {', '.join(unknown)}; "
                f"known keys: {', '.join(sorted(known))}"
            )
        try:
            return cls(**dict(data))
        except TypeError as exc:
            raise ConfigError(f"encoder: bad value type: {exc}") from exc


@dataclass(frozen=True, slots=True)
class TiltSample:
    """One decoded tilt reading, stamped with the companion-clock receive time."""

    time_s: float
    tilt_rad: float
    counter: int | None = None


def _order(fmt: EncoderFrameFormat) -> Literal["little", "big"]:
    return cast(Literal["little", "big"], fmt.byte_order)


def encode_tilt(
    tilt_deg: float,
    fmt: EncoderFrameFormat,
    *,
    counter: int | None = None,
    timestamp_s: float = 0.0,
) -> can.Message:
    """The CAN frame an encoder of layout ``fmt`` sends for ``tilt_deg`` (clipped to its range)."""
    lo, hi = fmt.count_range
    raw = round(tilt_deg / fmt.scale_deg_per_count) + fmt.zero_offset_counts
    raw = max(lo, min(hi, raw))
    data = bytearray(fmt.dlc)
    data[fmt.offset_byte : fmt.offset_byte + fmt.n_bytes] = raw.to_bytes(
        fmt.n_bytes,
        _order(fmt),
        signed=fmt.signed,  # type: ignore[arg-type]
    )
    if fmt.counter_byte is not None:
        data[fmt.counter_byte] = (counter or 0) & 0xFF
    return can.Message(
        arbitration_id=fmt.arbitration_id,
        is_extended_id=fmt.is_extended_id,
        data=bytes(data),
        timestamp=timestamp_s,
    )


@dataclass(slots=True)
class DecoderCounters:
    """What the decoder saw and skipped (for health reports and tests)."""

    decoded: int = 0
    other_ids: int = 0
    too_short: int = 0
    error_frames: int = 0
    lost_frames: int = 0  # from counter gaps


@dataclass(slots=True)
class EncoderDecoder:
    """Sans-I/O decoder: ``decode(msg, received_s)`` -> :class:`TiltSample` or ``None``.

    Frames with another id are ignored (the bus is shared); short, remote or error frames are
    counted and skipped. ``received_s`` is the companion clock at receipt: the frame's own
    timestamp is on the bus driver's clock, which perception cannot compare with scan times.
    """

    fmt: EncoderFrameFormat
    counters: DecoderCounters = field(default_factory=DecoderCounters)
    _last_counter: int | None = None
    # the layout's slice, byte order and length check, worked out once (a frame every ~3 ms)
    _start: int = field(init=False, repr=False)
    _stop: int = field(init=False, repr=False)
    _need: int = field(init=False, repr=False)
    _order: Literal["little", "big"] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        fmt = self.fmt
        self._start = fmt.offset_byte
        self._stop = fmt.offset_byte + fmt.n_bytes
        counter_end = 0 if fmt.counter_byte is None else fmt.counter_byte + 1
        self._need = max(self._stop, counter_end)
        self._order = _order(fmt)

    def decode(self, msg: can.Message, received_s: float) -> TiltSample | None:
        fmt = self.fmt
        if msg.arbitration_id != fmt.arbitration_id or msg.is_extended_id != fmt.is_extended_id:
            self.counters.other_ids += 1
            return None
        if msg.is_error_frame or msg.is_remote_frame:
            self.counters.error_frames += 1
            return None
        return self.decode_frame(msg.arbitration_id, msg.is_extended_id, msg.data, received_s)

    def decode_frame(
        self, arbitration_id: int, is_extended_id: bool, data: bytes | bytearray, received_s: float
    ) -> TiltSample | None:
        """:meth:`decode` of a data frame given by its fields (a recorded frame: no
        ``can.Message`` needed); the same checks and counters."""
        fmt = self.fmt
        if arbitration_id != fmt.arbitration_id or is_extended_id != fmt.is_extended_id:
            self.counters.other_ids += 1
            return None
        if len(data) < self._need:
            self.counters.too_short += 1
            return None
        raw = int.from_bytes(data[self._start : self._stop], self._order, signed=fmt.signed)
        counter: int | None = None
        if fmt.counter_byte is not None:
            counter = data[fmt.counter_byte]
            if self._last_counter is not None:
                gap = (counter - self._last_counter - 1) & 0xFF
                self.counters.lost_frames += gap
            self._last_counter = counter
        self.counters.decoded += 1
        tilt_deg = (raw - fmt.zero_offset_counts) * fmt.scale_deg_per_count
        return TiltSample(received_s, math.radians(tilt_deg), counter)

    def decode_rows(
        self, arbitration_id: int, is_extended_id: bool, data: NDArray[np.uint8]
    ) -> NDArray[np.float64] | None:
        """:meth:`decode_frame` of many data frames of one id whose data are the rows of
        ``data`` (a recording's frames, read ahead), at once: their tilts in rad, the counters
        advanced as that many calls advance them. None, counting nothing, when they are not
        all decoded the common way (another id, too short, an offset too big for exact
        integer arithmetic in int64): call :meth:`decode_frame` on each then."""
        fmt = self.fmt
        if (
            arbitration_id != fmt.arbitration_id
            or is_extended_id != fmt.is_extended_id
            or data.ndim != 2
            or data.shape[1] < self._need
            or abs(fmt.zero_offset_counts) >= 2**52
        ):
            return None
        k = data.shape[0]
        # int.from_bytes of each row's field: the field's bytes viewed as one integer
        code = ("<" if self._order == "little" else ">") + ("i" if fmt.signed else "u")
        field_bytes = np.ascontiguousarray(data[:, self._start : self._stop])
        raw = field_bytes.view(np.dtype(f"{code}{fmt.n_bytes}")).reshape(k).astype(np.int64)
        if fmt.counter_byte is not None and k:
            counters = data[:, fmt.counter_byte].astype(np.int64)
            prev = np.empty(k, np.int64)
            prev[1:] = counters[:-1]
            if self._last_counter is None:
                prev[0] = counters[0] - 1  # the first frame ever: no gap to count
            else:
                prev[0] = self._last_counter
            self.counters.lost_frames += int(np.sum((counters - prev - 1) & 0xFF))
            self._last_counter = int(counters[-1])
        self.counters.decoded += k
        # (raw - zero) * scale then math.radians (x * (pi / 180)): the same float operations,
        # on integers exact in float64 (|raw - zero| < 2**53)
        tilt_deg = (raw - fmt.zero_offset_counts).astype(np.float64) * fmt.scale_deg_per_count
        tilt_rad: NDArray[np.float64] = tilt_deg * (math.pi / 180.0)
        return tilt_rad
