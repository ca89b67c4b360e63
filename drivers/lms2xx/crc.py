"""The LMS2xx telegram CRC (PROTOCOL.md, "CRC"): the listing's loop, and the same loop compiled.

``crc16_lms_reference`` is the register update exactly as the telegram listing prints it (a
Python loop per byte: the tests' reference). The codec's per-telegram CRC is that loop compiled
(:mod:`companion.jit`): about 1.8 us for a 732-byte telegram, where the earlier numpy form (one
table of each byte's contribution by its distance from the end: the CRC is linear over GF(2))
took 2.7 us, mostly numpy's per-call overhead.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.jit import kernel

_POLY = 0x8005


def crc16_lms_reference(data: bytes) -> int:
    """The CRC exactly as the telegram listing prints it (slow: a Python loop per byte)."""
    crc = 0
    prev = 0
    for b in data:
        if crc & 0x8000:  # noqa: SIM108 (kept in the listing's shape, for comparison)
            crc = ((crc & 0x7FFF) << 1) ^ _POLY
        else:
            crc = (crc << 1) & 0xFFFF
        crc ^= b | (prev << 8)
        prev = b
    return crc


# Read-only in the signature so that views of ``bytes`` (np.frombuffer) match; numba passes
# writable arrays to it as well.
@kernel("int64(Array(uint8, 1, 'C', readonly=True))")
def _crc16_lms_kernel(frame: Any) -> int:  # pragma: no cover (compiled; tested vs the listing)
    crc = 0
    prev = 0
    for i in range(frame.shape[0]):
        b = frame[i]
        if crc & 0x8000:  # noqa: SIM108 (the listing's shape, as above)
            crc = ((crc & 0x7FFF) << 1) ^ _POLY
        else:
            crc = (crc << 1) & 0xFFFF
        crc ^= b | (prev << 8)
        prev = b
    return crc


def crc16_lms_array(frame: NDArray[np.uint8]) -> int:
    """The CRC of a uint8 array; what the codec calls on its receive buffer (no copy when it is
    contiguous uint8, as the codec's buffers and ``np.frombuffer`` views are)."""
    return int(_crc16_lms_kernel(np.ascontiguousarray(frame, dtype=np.uint8)))


def crc16_lms(data: bytes | bytearray | memoryview) -> int:
    """The CRC of a whole frame without its two CRC bytes (STX through the last data byte)."""
    return crc16_lms_array(np.frombuffer(data, dtype=np.uint8))


@kernel("void(Array(uint8, 2, 'A', readonly=True), int64[:])")
def _crc16_lms_rows_kernel(frames: Any, out: Any) -> None:  # pragma: no cover (compiled)
    """The CRC of each row of ``frames`` into ``out`` (the loop of _crc16_lms_kernel per row).

    Four rows at a time, their registers updated side by side: each register's update waits
    for the one before (a chain of a few cycles a byte), and four independent chains run in
    the time of one. The rows left over (fewer than four) one at a time."""
    k, n = frames.shape
    r = 0
    while r + 4 <= k:
        c0 = c1 = c2 = c3 = 0
        p0 = p1 = p2 = p3 = 0
        for i in range(n):
            b0 = frames[r, i]
            b1 = frames[r + 1, i]
            b2 = frames[r + 2, i]
            b3 = frames[r + 3, i]
            # the listing's step: ((crc & 0x7FFF) << 1) ^ poly when bit 15 is set, else
            # (crc << 1) & 0xFFFF; both are (crc << 1) & 0xFFFF, the poly XORed in or not
            c0 = ((c0 << 1) & 0xFFFF) ^ (_POLY if c0 & 0x8000 else 0) ^ (b0 | (p0 << 8))
            c1 = ((c1 << 1) & 0xFFFF) ^ (_POLY if c1 & 0x8000 else 0) ^ (b1 | (p1 << 8))
            c2 = ((c2 << 1) & 0xFFFF) ^ (_POLY if c2 & 0x8000 else 0) ^ (b2 | (p2 << 8))
            c3 = ((c3 << 1) & 0xFFFF) ^ (_POLY if c3 & 0x8000 else 0) ^ (b3 | (p3 << 8))
            p0, p1, p2, p3 = b0, b1, b2, b3
        out[r] = c0
        out[r + 1] = c1
        out[r + 2] = c2
        out[r + 3] = c3
        r += 4
    while r < k:
        crc = 0
        prev = 0
        for i in range(n):
            b = frames[r, i]
            if crc & 0x8000:  # noqa: SIM108 (the listing's shape, as above)
                crc = ((crc & 0x7FFF) << 1) ^ _POLY
            else:
                crc = (crc << 1) & 0xFFFF
            crc ^= b | (prev << 8)
            prev = b
        out[r] = crc
        r += 1


def crc16_lms_rows(frames: NDArray[np.uint8]) -> NDArray[np.int64]:
    """The CRC of each row of a 2-D uint8 array (frames of one length without their CRC bytes,
    e.g. a recording's, checked together in one call)."""
    out = np.empty(frames.shape[0], np.int64)
    _crc16_lms_rows_kernel(np.asarray(frames, dtype=np.uint8), out)
    return out
