"""JSON's number grammar for the recording's compiled readers (replay's batches of /poses and of
/decisions): one scanner, two readers, each applying its own rule to what it finds. The
/decisions pass (:mod:`companion.recording.packed`) takes it inlined (:data:`scan_number`: a
call a number cost a sixth of that pass)."""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray

from companion.jit import kernel


def _scan_number(
    text: NDArray[np.uint8], pos: int, end: int
) -> tuple[int, bool, bool, int, int, int, int, bool]:
    """The number -?(0|[1-9][0-9]*)(\\.[0-9]+)?([eE][-+]?[0-9]+)? at text[pos:end], as
    (the position after it, whether one is there, negative, the mantissa of its first 18
    significant digits (an int64 holds them all), how many significant digits it has, how many
    fraction digits the mantissa holds, the exponent (its size capped near 10**5: far outside
    any exact double), whether it has a fraction or an exponent). Its value is
    mantissa * 10**(exponent - fraction digits) when it has at most 18 significant digits."""
    negative = pos < end and text[pos] == 45  # -
    if negative:
        pos += 1
    if pos >= end or not 48 <= text[pos] <= 57:
        return pos, False, negative, 0, 0, 0, 0, False
    mantissa = 0
    significant = 0  # digits from the first non-zero one
    shift = 0  # fraction digits in the mantissa
    if text[pos] == 48:  # a leading 0 stands alone
        pos += 1
    else:
        while pos < end and 48 <= text[pos] <= 57:
            if significant < 18:
                mantissa = mantissa * 10 + (text[pos] - 48)
            significant += 1
            pos += 1
    fraction_or_exponent = False
    if pos < end and text[pos] == 46:  # .
        pos += 1
        digits = pos
        while pos < end and 48 <= text[pos] <= 57:
            if significant < 18:
                mantissa = mantissa * 10 + (text[pos] - 48)
                shift += 1
            if mantissa:
                significant += 1
            pos += 1
        if pos == digits:
            return pos, False, negative, 0, 0, 0, 0, False
        fraction_or_exponent = True
    exponent = 0
    if pos < end and (text[pos] == 69 or text[pos] == 101):  # E e
        pos += 1
        exponent_negative = pos < end and text[pos] == 45
        if pos < end and (text[pos] == 43 or text[pos] == 45):  # + -
            pos += 1
        digits = pos
        while pos < end and 48 <= text[pos] <= 57:
            if exponent < 100000:
                exponent = exponent * 10 + (text[pos] - 48)
            pos += 1
        if pos == digits:
            return pos, False, negative, 0, 0, 0, 0, False
        if exponent_negative:
            exponent = -exponent
        fraction_or_exponent = True
    return pos, True, negative, mantissa, significant, shift, exponent, fraction_or_exponent


# (the same function twice: a kernel of its own for the /poses reader, and numba's inlined form
# for the /decisions pass, which compiles it into its own loop)
_scan_number_kernel = kernel(
    "Tuple((int64, boolean, boolean, int64, int64, int64, int64, boolean))"
    "(Array(uint8, 1, 'C', readonly=True), int64, int64)"
)(_scan_number)
scan_number = numba.njit(inline="always")(_scan_number)
