"""Output arrays a result hands out, taken back for a later result once nothing refers to them.

Perception makes a few small arrays every scan and every snapshot (points, segments, the tracks'
predicted rows) and hands them out as views inside its results. Allocating them is a measurable
part of a scan's Python; the results, though, are mostly dropped before the next scan (the
daemon keeps a decision's numbers, not its ScanResult) or a few snapshots later. A set of arrays
is written again only when nothing outside the pool refers to the arrays owning its memory: a
numpy view refers to the array owning its memory (NumPy collapses views of views onto that
owner), so no view of the set is alive either and no reader can see its contents change. A
result kept by anyone (a record, a test, a tool) keeps its arrays out of reuse for as long as it
is kept.
"""

from __future__ import annotations

from collections.abc import Callable
from sys import getrefcount
from typing import Generic, TypeVar

import numpy as np
from numpy.typing import NDArray

S = TypeVar("S", bound=tuple[NDArray[np.generic], ...])


def _counts(arrays: tuple[NDArray[np.generic], ...], owners: int) -> list[int]:
    """The reference counts of the set's first ``owners`` arrays (make measures them free and
    take compares: the same expression, so the same references of its own)."""
    return [getrefcount(a) for a in arrays[:owners]]


class ArrayPool(Generic[S]):
    """Up to ``size`` sets of arrays (tuples), each with the key its shapes were made for
    (what the user needs them to fit), newest last. A set's first ``owners`` arrays own its
    memory: the others are views of them (made once, with the set) or work arrays that are
    never handed out. Not shared between threads: each user (a Perception) owns its pools."""

    __slots__ = ("_entries", "_owners", "_size")

    def __init__(self, size: int, owners: int) -> None:
        if size < 1 or owners < 1:
            raise ValueError(f"an ArrayPool holds at least one set of one owner: {size, owners}")
        self._entries: list[tuple[object, S, list[int]]] = []
        self._size = size
        self._owners = owners

    def take(self, key: object) -> S | None:
        """A set made for ``key`` whose owning arrays nothing outside the pool refers to (its
        contents may be written over), else None."""
        for made_for, arrays, free in self._entries:
            if made_for == key and _counts(arrays, self._owners) == free:
                return arrays
        return None

    def make(self, key: object, factory: Callable[[], S]) -> S:
        """A new set ``factory()`` for ``key`` (handed out next), kept in the pool, the oldest
        set dropped when it is full. Its owners' counts with nothing outside referring to them
        are measured now: the factory has returned, so only the set and its views refer to
        them (a factory keeps no other reference)."""
        arrays = factory()
        entries = self._entries
        if len(entries) >= self._size:
            del entries[0]
        entries.append((key, arrays, _counts(arrays, self._owners)))
        return arrays

    @property
    def keys(self) -> list[object]:
        """The sets' keys, oldest first (for tests and tools)."""
        return [e[0] for e in self._entries]
