"""Measured-value words of B0h telegrams <-> ranges in metres, vectorised (no loop per value).

A value word carries the range in its low bits (the mask depends on the configured measuring
mode, PROTOCOL.md "Measured values reply B0h") and flag bits above them. The top few values of
each range width are special codes (no echo, dazzled, ...), kept as
:class:`drivers.lms2xx.scan.SpecialValue` codes with the range set to NaN.
"""

from __future__ import annotations

from functools import cache

import numpy as np
from numpy.typing import NDArray

from companion.errors import LocalUsageError, RemoteProtocolError
from companion.jit import kernel

from .constants import UNIT_SCALE_M, special_values, value_mask
from .scan import SpecialValue

# values in the 100-degree variants cover 40..140 deg of the sensor frame
_ANGLE_TABLE_DEG: dict[int, tuple[float, float]] = {
    181: (0.0, 1.0),
    361: (0.0, 0.5),
    101: (40.0, 1.0),
    201: (40.0, 0.5),
    401: (40.0, 0.25),
}
INTERLACE_STEP_DEG = 0.25
"""Offset of partial scan k (x.00/.25/.50/.75) in interlaced output: k * 0.25 deg."""


def _unit_scale_m(unit: str) -> float:
    try:
        return UNIT_SCALE_M[unit]
    except KeyError:
        raise LocalUsageError(f"LMS2xx unit must be 'cm' or 'mm', got {unit!r}") from None


@cache
def _code_lut(measuring_mode: int) -> NDArray[np.uint8]:
    """masked value -> SpecialValue code (0 for a real range)."""
    mask = value_mask(measuring_mode)
    lut = np.zeros(mask + 1, dtype=np.uint8)
    for raw, code in special_values(measuring_mode).items():
        lut[raw] = code
    lut.flags.writeable = False
    return lut


@kernel(
    "void(Array(uint16, 1, 'A', readonly=True), int64, float64, "
    "Array(uint8, 1, 'C', readonly=True), float64[:], uint8[:])"
)
def _decode_words_kernel(
    words: NDArray[np.uint16],
    mask: int,
    scale_m: float,
    code_lut: NDArray[np.uint8],
    range_m: NDArray[np.float64],
    codes: NDArray[np.uint8],
) -> None:  # pragma: no cover (compiled; tested against the same maths in numpy)
    """Per word: the range bits (``word & mask``), their SpecialValue code from ``code_lut``
    and the range in metres (the masked value times ``scale_m``: the same product numpy makes;
    NaN at a special value). One pass over the scan and a small LUT, instead of two gathers
    from 64 Ki-entry tables (cold in cache by the next scan)."""
    for i in range(words.shape[0]):
        v = words[i] & mask
        c = code_lut[v]
        codes[i] = c
        range_m[i] = v * scale_m if c == 0 else np.nan


@cache
def _decode_params(measuring_mode: int, unit: str) -> tuple[int, float, NDArray[np.uint8]]:
    """(range mask, metres per count, code LUT) of a mode and unit, checked once."""
    return value_mask(measuring_mode), _unit_scale_m(unit), _code_lut(measuring_mode)


def decode_range_words(
    words: NDArray[np.uint16], *, unit: str, measuring_mode: int
) -> tuple[NDArray[np.float64], NDArray[np.uint8]]:
    """Raw B0h value words -> (range_m with NaN at special values, SpecialValue codes).

    ``words`` of another integer dtype or shape (a test's, a big-endian view) are masked and
    made native uint16 first: the same kernel decodes them."""
    mask, scale_m, code_lut = _decode_params(measuring_mode, unit)
    if words.dtype == np.uint16 and words.ndim == 1:  # what decode_measured makes
        n = words.shape[0]
        range_m = np.empty(n, np.float64)
        codes = np.empty(n, np.uint8)
        _decode_words_kernel(words, mask, scale_m, code_lut, range_m, codes)
        return range_m, codes
    shape = words.shape
    # (np.uint16: a Python int mask would not fit an int8/uint8 array under numpy 2 promotion)
    flat = (np.asarray(words) & np.uint16(mask)).astype(np.uint16).reshape(-1)
    range_m, codes = decode_range_words(flat, unit=unit, measuring_mode=measuring_mode)
    return range_m.reshape(shape), codes.reshape(shape)


def flag_bits(words: NDArray[np.uint16], *, measuring_mode: int) -> NDArray[np.uint16]:
    """The bits above the range mask (field A/B/dazzle or reflector flags, by mode)."""
    out: NDArray[np.uint16] = words & np.uint16(~value_mask(measuring_mode) & 0xFFFF)
    return out


def max_valid_raw(measuring_mode: int) -> int:
    """The largest raw value that is a real range (just below the lowest special value)."""
    specials = special_values(measuring_mode)
    return (min(specials) if specials else value_mask(measuring_mode) + 1) - 1


def encode_range_words(
    range_m: NDArray[np.float64],
    codes: NDArray[np.uint8] | None = None,
    *,
    unit: str,
    measuring_mode: int,
    flags: NDArray[np.uint16] | None = None,
) -> NDArray[np.uint16]:
    """Ranges (and special codes) -> raw B0h words, as the sensor would send them.

    Where ``codes`` is not MEASURED the word is that special value. A NaN range with code
    MEASURED becomes NO_ECHO; a range beyond the largest representable value becomes
    ABOVE_MAX_RANGE (what the LMS291 reports past 81.83 m in cm mode). Ranges are rounded to
    the unit. ``flags`` are OR-ed in above the range mask.
    """
    scale = _unit_scale_m(unit)
    mask = value_mask(measuring_mode)
    r = np.asarray(range_m, dtype=np.float64)
    if np.any(r < 0):
        raise LocalUsageError("ranges must be >= 0 m to be encoded as LMS2xx values")
    code_arr = (
        np.zeros(r.shape, dtype=np.uint8) if codes is None else np.array(codes, dtype=np.uint8)
    )
    if code_arr.shape != r.shape:
        raise LocalUsageError(f"codes shape {code_arr.shape} does not match ranges {r.shape}")
    top = max_valid_raw(measuring_mode)
    raw_f = np.rint(r / scale)
    nan = np.isnan(raw_f)
    over = ~nan & (raw_f > top)
    out = np.where(nan | over, 0, raw_f).astype(np.uint16)
    measured = code_arr == SpecialValue.MEASURED
    raw_of_code = np.full(256, -1, dtype=np.int64)
    for raw_value, code in special_values(measuring_mode).items():
        raw_of_code[code] = raw_value
    if raw_of_code[SpecialValue.NO_ECHO] >= 0:
        code_arr[measured & nan] = SpecialValue.NO_ECHO
        code_arr[measured & over] = SpecialValue.ABOVE_MAX_RANGE
    else:  # modes without special values: saturate
        out[measured & (nan | over)] = np.uint16(top)
    special = code_arr != SpecialValue.MEASURED
    special_raw = raw_of_code[code_arr[special]]
    if np.any(special_raw < 0):
        raise LocalUsageError(
            f"a special-value code is not defined for measuring mode {measuring_mode:#04x}"
        )
    out[special] = special_raw.astype(np.uint16)
    if flags is not None:
        out |= flags.astype(np.uint16) & np.uint16(~mask & 0xFFFF)
    return out


def default_angles_rad(
    n_values: int, *, partial_scan: int = 0, interlaced: bool = False
) -> NDArray[np.float64]:
    """Beam angles of an N-value scan in the sensor frame (0 = right, pi/2 ahead, pi left).

    181/361 values cover 0..180 deg, 101/201/401 values cover 40..140 deg. RemoteProtocolError
    for any other count (the caller can pass its own angles instead). The array is shared and
    read-only (every scan of a variant has the same angles).
    """
    return _angles_rad(n_values, partial_scan if interlaced else 0, interlaced)


@cache
def _angles_rad(n_values: int, partial_scan: int, interlaced: bool) -> NDArray[np.float64]:
    try:
        start_deg, step_deg = _ANGLE_TABLE_DEG[n_values]
    except KeyError:
        raise RemoteProtocolError(
            f"no LMS2xx variant sends {n_values} values per scan (expected one of "
            f"{sorted(_ANGLE_TABLE_DEG)}); pass angles_rad explicitly if this is intended"
        ) from None
    if interlaced:
        start_deg += partial_scan * INTERLACE_STEP_DEG
    out: NDArray[np.float64] = np.deg2rad(start_deg + step_deg * np.arange(n_values))
    out.flags.writeable = False
    return out


def variant_for_count(n_values: int) -> tuple[int, int] | None:
    """(angle_deg, resolution_cdeg) of the variant that sends ``n_values`` values, if any."""
    entry = _ANGLE_TABLE_DEG.get(n_values)
    if entry is None:
        return None
    start_deg, step_deg = entry
    return round(180 - 2 * start_deg), round(step_deg * 100)


def count_for_variant(angle_deg: int, resolution_cdeg: int) -> int:
    """Values per scan for a variant: 180 deg at 0.5 deg -> 361, 100 deg at 0.25 deg -> 401."""
    return angle_deg * 100 // resolution_cdeg + 1
