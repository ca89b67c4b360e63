"""The typed replies of the LMS2xx (sensor -> host), one frozen dataclass per reply command.

Decoding and encoding live in :mod:`drivers.lms2xx.replies`, which re-exports these types.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import NDArray

from companion.errors import LocalUsageError

from .constants import (
    COUNT_INTERLACED_BIT,
    COUNT_PARTIAL_SHIFT,
    COUNT_UNIT_SHIFT,
    MEASURING_MODE_DEFAULT,
    MODE_CHANGE_OK,
    STATUS_OK,
    UNIT_TO_CODE,
)
from .lms_config import LmsConfig
from .measured import decode_range_words, default_angles_rad
from .scan import Scan
from .status_block import StatusReply

SCAN_FIELDS = (
    "ranges_m", "codes", "angles_rad", "unit", "status", "received_s", "partial_scan",
    "interlaced", "scan_index", "telegram_index",
)  # fmt: skip
""":class:`Scan`'s fields in their order: :func:`new_scan`'s arguments."""

if hasattr(Scan, "__post_init__"):  # new_scan would skip its checks
    raise ImportError("new_scan builds a Scan without its __post_init__: take Scan(...)")
if tuple(f.name for f in fields(Scan)) != SCAN_FIELDS:  # new_scan would fill the wrong fields
    raise ImportError(f"new_scan expects Scan's fields {SCAN_FIELDS}, it has {fields(Scan)}")
(
    _set_ranges_m, _set_codes, _set_angles_rad, _set_unit, _set_status, _set_received_s,
    _set_partial_scan, _set_interlaced, _set_scan_index, _set_telegram_index,
) = (Scan.__dict__[name].__set__ for name in SCAN_FIELDS)  # fmt: skip
_new = object.__new__


def new_scan(
    ranges_m: NDArray[np.float64],
    codes: NDArray[np.uint8],
    angles_rad: NDArray[np.float64],
    unit: str,
    status: int,
    received_s: float,
    partial_scan: int,
    interlaced: bool,
    scan_index: int | None,
    telegram_index: int | None,
) -> Scan:
    """``Scan(...)`` of every field, by position: the same instance at half the cost (a frozen
    dataclass's ``__init__`` sets each field through ``object.__setattr__``; the slots' own
    setters, called here, cost less). Every scan a scanner or a replay makes comes here."""
    scan: Scan = _new(Scan)
    _set_ranges_m(scan, ranges_m)
    _set_codes(scan, codes)
    _set_angles_rad(scan, angles_rad)
    _set_unit(scan, unit)
    _set_status(scan, status)
    _set_received_s(scan, received_s)
    _set_partial_scan(scan, partial_scan)
    _set_interlaced(scan, interlaced)
    _set_scan_index(scan, scan_index)
    _set_telegram_index(scan, telegram_index)
    return scan


@dataclass(frozen=True, slots=True)
class ModeChangeReply:
    """A0h: result 00h ok, 01h wrong password (other values: not possible)."""

    ok: bool
    result: int = MODE_CHANGE_OK
    status: int = STATUS_OK


@dataclass(frozen=True, slots=True, eq=False)
class MeasuredValues:
    """B0h: one scan's raw value words and the count word's fields.

    ``words`` are the raw little-endian words (flags included); :meth:`to_scan` masks them for
    the configured measuring mode and turns them into metres.
    """

    words: NDArray[np.uint16]
    unit: str  # "cm" or "mm", from count-word bits 14-15
    partial_scan: int = 0  # count-word bits 11-12
    interlaced: bool = False  # count-word bit 13
    scan_index: int | None = None  # real-time indices (configuration block C bit 1)
    telegram_index: int | None = None
    status: int = STATUS_OK

    @property
    def n_values(self) -> int:
        return int(self.words.shape[0])

    @property
    def count_word(self) -> int:
        return (
            self.n_values
            | (self.partial_scan << COUNT_PARTIAL_SHIFT)
            | (COUNT_INTERLACED_BIT if self.interlaced else 0)
            | (UNIT_TO_CODE[self.unit] << COUNT_UNIT_SHIFT)
        )

    def ranges_m(
        self, measuring_mode: int = MEASURING_MODE_DEFAULT
    ) -> tuple[NDArray[np.float64], NDArray[np.uint8]]:
        """(range_m with NaN at special values, SpecialValue codes) for ``measuring_mode``."""
        return decode_range_words(self.words, unit=self.unit, measuring_mode=measuring_mode)

    def to_scan(
        self,
        received_s: float,
        *,
        measuring_mode: int = MEASURING_MODE_DEFAULT,
        angles_rad: NDArray[np.float64] | None = None,
    ) -> Scan:
        """The scan perception uses. Angles default to the variant implied by the count
        (181/361 values: 0..180 deg; 101/201/401: 40..140 deg; interlaced partial scan k is
        offset by k * 0.25 deg); RemoteProtocolError for a count no variant sends."""
        return measured_to_scan(
            self.words,
            self.unit,
            self.partial_scan,
            self.interlaced,
            self.scan_index,
            self.telegram_index,
            self.status,
            received_s,
            measuring_mode,
            angles_rad,
        )


def measured_to_scan(
    words: NDArray[np.uint16],
    unit: str,
    partial_scan: int,
    interlaced: bool,
    scan_index: int | None,
    telegram_index: int | None,
    status: int,
    received_s: float,
    measuring_mode: int = MEASURING_MODE_DEFAULT,
    angles_rad: NDArray[np.float64] | None = None,
) -> Scan:
    """:meth:`MeasuredValues.to_scan` of the reply with these fields (in its field order), for
    a caller that has them without the reply object (:func:`drivers.lms2xx.replies.measured_scan`:
    the client's and replay's path, 75 telegrams a second)."""
    if angles_rad is None:
        angles_rad = default_angles_rad(
            words.shape[0], partial_scan=partial_scan, interlaced=interlaced
        )
    elif angles_rad.shape != words.shape:
        raise LocalUsageError(
            f"{angles_rad.shape[0]} angles given for a scan of {words.shape[0]} values"
        )
    range_m, codes = decode_range_words(words, unit=unit, measuring_mode=measuring_mode)
    return new_scan(
        range_m,
        codes,
        angles_rad,
        unit,
        status,
        received_s,
        partial_scan,
        interlaced,
        scan_index,
        telegram_index,
    )


@dataclass(frozen=True, slots=True)
class TypeReply:
    """BAh: the device type string, e.g. "LMS291;S05..."."""

    text: str
    status: int = STATUS_OK


@dataclass(frozen=True, slots=True)
class VariantReply:
    """BBh: 01h accepted / 00h rejected, then the active angle (deg) and resolution (1/100)."""

    ok: bool
    angle_deg: int
    resolution_cdeg: int
    status: int = STATUS_OK


@dataclass(frozen=True, slots=True)
class ConfigReply:
    """F4h: the configuration blocks."""

    config: LmsConfig
    status: int = STATUS_OK


@dataclass(frozen=True, slots=True)
class ConfigWriteReply:
    """F7h: 01h accepted / 00h rejected, then (on most firmware) the configuration echoed."""

    ok: bool
    config: LmsConfig | None = None
    status: int = STATUS_OK


@dataclass(frozen=True, slots=True)
class PowerOn:
    """90h: the power-on string, sent unprompted at 9600 baud and after a reset."""

    text: str
    status: int = STATUS_OK


@dataclass(frozen=True, slots=True)
class ResetAck:
    """91h: the reset was accepted; 90h follows when the sensor is up again."""

    status: int = STATUS_OK


@dataclass(frozen=True, slots=True)
class InvalidCommand:
    """92h: a valid frame with an illogical command."""

    data: bytes = b""
    status: int = STATUS_OK


Reply = (
    ModeChangeReply
    | MeasuredValues
    | StatusReply
    | TypeReply
    | VariantReply
    | ConfigReply
    | ConfigWriteReply
    | PowerOn
    | ResetAck
    | InvalidCommand
)
