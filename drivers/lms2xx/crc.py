"""The LMS2xx telegram CRC (PROTOCOL.md, "CRC"): a reference loop and a fast table version.

The register update is a shift/xor with zero initial value and the input word ``b | prev << 8``,
so the CRC is linear over GF(2): the CRC of a frame is the XOR of the contributions of its bytes,
each taken alone. The contribution of byte ``b`` depends only on its distance ``d`` from the end
of the frame:

    d = 0:   b                                   (the last byte only enters as the low byte)
    d >= 1:  shift^(d-1)(shift(b) ^ (b << 8))    (enters low at its step, high at the next)

so one table ``T[d, b]`` serves every frame length, and a CRC is one gather plus one XOR
reduction in numpy instead of a Python loop per byte (about 5x faster on a 732-byte telegram).

The codec's per-telegram CRC is the listing's loop compiled (:mod:`companion.jit`): at one
register shift per byte it takes about half the numpy version's time on a 732-byte telegram
(which is mostly numpy's per-call overhead: an index array, a gather, a reduction). The table
version stays for arrays the kernel's one signature does not take (another dtype, a strided
view).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.jit import kernel

_POLY = 0x8005
# Frames are at most 814 bytes (a 401-value scan with real-time indices); longer inputs (only
# ever seen in tests) grow the table up to this size, beyond it the reference loop is used.
_TABLE_LIMIT = 4096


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


def _shift(state: NDArray[np.uint32]) -> NDArray[np.uint32]:
    """One register shift of the CRC, vectorised (the xor with the input word is separate)."""
    top = (state >> np.uint32(15)) & np.uint32(1)
    out: NDArray[np.uint32] = ((state << np.uint32(1)) & np.uint32(0xFFFF)) ^ (
        top * np.uint32(_POLY)
    )
    return out


def _build_table(rows: int) -> NDArray[np.uint16]:
    """``T[d, b]`` for distances ``0 <= d < rows``, flattened row-major (index ``d * 256 + b``)."""
    table = np.empty((rows, 256), dtype=np.uint16)
    b = np.arange(256, dtype=np.uint32)
    table[0] = b
    if rows > 1:
        state = _shift(b) ^ (b << np.uint32(8))
        for d in range(1, rows):
            table[d] = state
            state = _shift(state)
    return table.reshape(-1)


_flat: NDArray[np.uint16] = _build_table(1024)
_rows = 1024
_offsets: dict[int, NDArray[np.intp]] = {}
_xor_reduce = np.bitwise_xor.reduce


def _offsets_for(length: int) -> NDArray[np.intp]:
    """Gather offsets ``d * 256`` for each byte of a ``length``-byte frame (cached per length)."""
    global _flat, _rows
    if length > _rows:
        # Grow in steps so a run of ever longer test inputs does not rebuild per byte.
        _rows = min(_TABLE_LIMIT, max(length, 2 * _rows))
        _flat = _build_table(_rows)
    off = np.arange(length - 1, -1, -1, dtype=np.intp) * 256
    _offsets[length] = off
    return off


# Read-only in the signature so that views of ``bytes`` (np.frombuffer) match; numba passes
# writable arrays to it as well.
@kernel("int64(Array(uint8, 1, 'C', readonly=True))")
def _crc16_lms_kernel(frame: Any) -> int:  # pragma: no cover (compiled; tested against both)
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
    """The CRC of a uint8 array (no copy); what the codec calls on its receive buffer."""
    try:
        return int(_crc16_lms_kernel(frame))
    except TypeError:  # not a contiguous uint8 array: the table version takes any integers
        return crc16_lms_table(frame)


def crc16_lms_table(frame: NDArray[np.uint8]) -> int:
    """:func:`crc16_lms_array` by the table ``T[d, b]`` (numpy; any integer array of bytes)."""
    length = frame.shape[0]
    off = _offsets.get(length)
    if off is None:
        if length == 0:
            return 0
        if length > _TABLE_LIMIT:
            return crc16_lms_reference(frame.tobytes())
        off = _offsets_for(length)
    return int(_xor_reduce(_flat[off + frame]))


def crc16_lms(data: bytes | bytearray | memoryview) -> int:
    """The CRC of a whole frame without its two CRC bytes (STX through the last data byte)."""
    return crc16_lms_array(np.frombuffer(data, dtype=np.uint8))
