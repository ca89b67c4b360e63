"""JSON's number grammar for the recording's compiled readers (replay's batches of /poses and of
/decisions): one scanner, two readers, each applying its own rule to what it finds. The
/decisions pass (:mod:`companion.recording.packed`) takes it inlined (:data:`scan_number`: a
call a number cost a sixth of that pass)."""

from __future__ import annotations

import math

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


# 5**q for q in [-_Q_MAX, _Q_MAX] as T * 2**e (T: 128 bits, its top bit set, the high and low
# words; e: _FIVE_EXP), T within 1 of the exact value (floor of it; 5**q itself where it fits):
# what decimal_to_double multiplies by. Every /poses number is within 1e-40..1e40.
_Q_MAX = 40


def _powers_of_five() -> tuple[NDArray[np.uint64], NDArray[np.int64]]:
    words, exps = [], []
    for q in range(-_Q_MAX, _Q_MAX + 1):
        p = 5 ** abs(q)
        size = p.bit_length()
        if q >= 0:  # p * 2**(128 - size) or p >> (size - 128): the exact value, or its floor
            t = p << (128 - size) if size <= 128 else p >> (size - 128)
            e = size - 128
        else:  # floor(2**b / 5**-q), b making it 128 bits (5**-q is no power of two)
            b = 127 + size
            t, e = (1 << b) // p, -b
        assert 1 << 127 <= t < 1 << 128
        words.append((t >> 64, t & (2**64 - 1)))
        exps.append(e)
    table = np.array(words, np.uint64)
    exponents = np.array(exps, np.int64)
    table.setflags(write=False)
    exponents.setflags(write=False)
    return table, exponents


_FIVE_128, _FIVE_EXP = _powers_of_five()
_LOW32 = np.uint64(0xFFFFFFFF)
_TOP_BIT = np.uint64(1 << 63)


@numba.njit(inline="always")
def _mul_64x64(a: np.uint64, b: np.uint64) -> tuple[np.uint64, np.uint64]:
    """The 128-bit product of two uint64: (high word, low word)."""
    s32 = np.uint64(32)
    a0, a1, b0, b1 = a & _LOW32, a >> s32, b & _LOW32, b >> s32
    p00, p01, p10, p11 = a0 * b0, a0 * b1, a1 * b0, a1 * b1
    mid = (p00 >> s32) + (p01 & _LOW32) + (p10 & _LOW32)  # (below 3 * 2**32)
    return p11 + (p01 >> s32) + (p10 >> s32) + (mid >> s32), (p00 & _LOW32) | (mid << s32)


def _decimal_to_double(w: int, q: int) -> float:
    """w * 10**q correctly rounded to a double (what ``float`` gives for that decimal), for
    0 < w < 2**63 and |q| <= ``_Q_MAX``; NaN when it cannot be promised here (``w`` or ``q``
    out of that range, or the value within a hair of halfway between two doubles, as an exact
    tie is): read it another way then.

    Why it is exact (Lemire's method, with a margin instead of his proof's table): with w
    shifted left until its top bit is set (W = w * 2**lz) and 5**q = (T + d) * 2**e, 0 <= d < 1,
    the exact X = W * (T + d) is within [P, P + 2**64) of the integer P = W * T; its top 128
    bits, computed exactly from two 64x64 products, are within 2 of X / 2**64. The double
    nearest to X * 2**(q + e - lz) is its top 53 bits rounded by the bits below: unless those
    are within 2 of exactly half (then NaN), the approximation rounds the same way as X. A
    carry to 2**53 is still that double (ldexp of it is exact): no special case."""
    if w <= 0 or q < -_Q_MAX or q > _Q_MAX:
        return np.nan
    wn = np.uint64(w)
    lz = 0
    while wn < _TOP_BIT:
        wn = wn << np.uint64(1)
        lz += 1
    i = q + _Q_MAX
    a, b = _mul_64x64(wn, _FIVE_128[i, 0])
    c, _ = _mul_64x64(wn, _FIVE_128[i, 1])
    lo = b + c
    hi = a + np.uint64(1) if lo < c else a  # (the carry)
    shift = (hi >> np.uint64(63)) + np.uint64(9)  # 54 bits left: 53 and the rounding bit
    m54 = hi >> shift
    half = np.uint64(1) << shift
    # the bits below the 53: the rounding bit and the rest of hi (then lo), against half
    rest = ((m54 & np.uint64(1)) << shift) | (hi & (half - np.uint64(1)))
    if (rest == half and lo <= np.uint64(2)) or (
        rest == half - np.uint64(1) and lo >= np.uint64(0xFFFFFFFFFFFFFFFD)
    ):
        return np.nan
    m53 = m54 >> np.uint64(1)
    if rest >= half:
        m53 = m53 + np.uint64(1)
    return math.ldexp(float(m53), int(shift) + 129 + q + int(_FIVE_EXP[i]) - lz)


decimal_to_double = numba.njit(inline="always")(_decimal_to_double)
