"""Output arrays a result hands out, taken back for a later result once nothing refers to them.

Perception makes a few small arrays every scan and every snapshot (points, segments, the tracks'
predicted rows) and hands them out as views inside its results. Allocating them is a measurable
part of a scan's Python; the results, though, are mostly dropped before the next scan (the
daemon keeps a decision's numbers, not its ScanResult) or a few snapshots later. A set of arrays
is written again only when nothing outside the pool refers to any array of it: a numpy view
refers to the array owning its memory (NumPy collapses views of views onto that owner), so no
view of the set is alive either and no reader can see its contents change. A result kept by
anyone (a record, a test, a tool) keeps its arrays out of reuse for as long as it is kept.
"""

from __future__ import annotations

from sys import getrefcount
from typing import Generic, TypeVar

import numpy as np
from numpy.typing import NDArray

S = TypeVar("S", bound=tuple[NDArray[np.generic], ...])


def _refs_when_free(arrays: tuple[NDArray[np.generic], ...]) -> list[int]:
    """Each array's reference count as ArrayPool.take sees it (the same expression)."""
    return [getrefcount(a) for a in arrays]


class ArrayPool(Generic[S]):
    """Up to ``size`` sets of arrays (tuples), each with the key its shapes were made for
    (what the user needs them to fit), newest last. Not shared between threads: each user (a
    Perception) owns its pools."""

    __slots__ = ("_keys", "_sets", "_size")

    def __init__(self, size: int) -> None:
        if size < 1:
            raise ValueError(f"an ArrayPool holds at least one set, not {size}")
        self._keys: list[object] = []
        self._sets: list[S] = []
        self._size = size

    def take(self, key: object) -> S | None:
        """A set made for ``key`` none of whose arrays is referred to from outside the pool
        (its contents may be written over), else None."""
        for i, k in enumerate(self._keys):
            if k == key:
                arrays = self._sets[i]
                if _refs_when_free(arrays) == _FREE[len(arrays)]:
                    return arrays
        return None

    def keep(self, key: object, arrays: S) -> S:
        """``arrays`` (just made for ``key``, handed out next) into the pool, the oldest set
        dropped when it is full; returns them."""
        if len(self._sets) >= self._size:
            del self._sets[0], self._keys[0]
        self._keys.append(key)
        self._sets.append(arrays)
        return arrays


def _calibrate(width: int) -> list[int]:
    """The counts _refs_when_free gives for a set held by a pool only (the interpreter's own
    references included: measured, not assumed)."""
    pool: ArrayPool[tuple[NDArray[np.generic], ...]] = ArrayPool(1)
    pool.keep(0, tuple(np.empty(1) for _ in range(width)))
    return _refs_when_free(pool._sets[0])


_FREE = {w: _calibrate(w) for w in range(1, 9)}  # (the widths the pools' sets have)
