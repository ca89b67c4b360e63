"""Output arrays a result hands out, taken back for a later result once nothing refers to them.

Perception makes a few small arrays every scan and every snapshot (points, segments, the tracks'
predicted rows) and hands them out as views inside its results. Allocating them is a measurable
part of a scan's Python; the results, though, are mostly dropped before the next scan (the
daemon keeps a decision's numbers, not its ScanResult) or a few snapshots later. A set of arrays
is carved out of one block (:func:`carve`) and written again only when nothing outside the pool
refers to that block: a numpy view refers to the array owning its memory (NumPy collapses views
of views onto that owner), so no view of the set is alive either and no reader can see its
contents change. A result kept by anyone (a record, a test, a tool) keeps its arrays out of
reuse for as long as it is kept.
"""

from __future__ import annotations

from collections.abc import Callable
from sys import getrefcount
from typing import Any, Generic, TypeVar

import numpy as np
from numpy.typing import NDArray

S = TypeVar("S", bound=tuple[NDArray[Any], ...])

_ALIGN = 16  # (bytes: every view starts on a multiple, as numpy's own allocations do)


def carve(*specs: tuple[tuple[int, ...], type[np.generic]]) -> tuple[NDArray[Any], ...]:
    """(block, view, view, ...): one new uint8 block and a C-contiguous view of it for each
    (shape, dtype) of ``specs``, in order, not overlapping (uninitialised, as np.empty). Each
    view's base is the block."""
    sizes = [int(np.prod(shape)) * np.dtype(dtype).itemsize for shape, dtype in specs]
    starts = []
    end = 0
    for size in sizes:
        starts.append(end)
        end += -(-size // _ALIGN) * _ALIGN
    block = np.empty(end + _ALIGN, dtype=np.uint8)
    skip = -block.ctypes.data % _ALIGN  # (numpy aligns to 16 already; this makes sure)
    views: list[NDArray[Any]] = [block]
    for (shape, dtype), start, size in zip(specs, starts, sizes, strict=True):
        a = skip + start
        views.append(block[a : a + size].view(dtype).reshape(shape))
    return tuple(views)


class ArrayPool(Generic[S]):
    """Up to ``size`` sets of arrays (tuples: the block, then its views; see :func:`carve`),
    each with the key its shapes were made for (what the user needs them to fit), newest
    last. A user hands out new views of a set's arrays only (a slice, even ``a[:]``), never
    the set's own view objects: a reader could keep one of those without the block counting
    it. Not shared between threads: each user (a Perception) owns its pools."""

    __slots__ = ("_entries", "_size")

    def __init__(self, size: int) -> None:
        if size < 1:
            raise ValueError(f"an ArrayPool holds at least one set, not {size}")
        self._entries: list[tuple[object, S, int]] = []
        self._size = size

    def take(self, key: object) -> S | None:
        """A set made for ``key`` whose block nothing outside the pool refers to (its
        contents may be written over), else None."""
        for made_for, arrays, free in self._entries:
            if made_for == key and getrefcount(arrays[0]) == free:
                return arrays
        return None

    def make(self, key: object, factory: Callable[[], S]) -> S:
        """A new set ``factory()`` for ``key`` (handed out next), kept in the pool, the oldest
        set dropped when it is full. Its block's reference count with nothing outside
        referring to it is measured now, by the expression take compares it with: the factory
        has returned, so only the set and its views refer to the block (a factory keeps no
        other reference)."""
        arrays = factory()
        entries = self._entries
        if len(entries) >= self._size:
            del entries[0]
        entries.append((key, arrays, getrefcount(arrays[0])))
        return arrays

    @property
    def keys(self) -> list[object]:
        """The sets' keys, oldest first (for tests and tools)."""
        return [e[0] for e in self._entries]
