"""The solver's obstacles: one at a time (:class:`ObstacleEstimate`) or one scan's stacked
(:class:`ObstacleArrays`).

:func:`companion.protection.solver.decide` takes a sequence of obstacle estimates. The daemon's
perception hands over a scan's tracks as stacked rows; :class:`ObstacleArrays` passes those rows
through as the arrays the assessment kernel reads (no object per obstacle, no repacking), and is
still a ``Sequence[ObstacleEstimate]`` for everything that reads obstacles one by one.

Frames and units: NED, metres and m/s; positions relative to the robot, velocities over ground.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any, overload

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
_NUMERIC = frozenset("fiub")  # dtype kinds numpy converts to float64 as float() does


@dataclass(frozen=True, slots=True)
class ObstacleEstimate:
    """One tracked obstacle as perception sees it (NED, relative to the robot where named).

    ``radius_m`` is the obstacle's estimated radius; the solver adds the robot's radius and the
    margin from the config to get the safety radius.
    """

    p_rel_ned_m: FloatArray  # obstacle position minus robot position
    v_obstacle_ned_m_s: FloatArray  # obstacle velocity over ground
    radius_m: float = 0.0
    track_id: int | None = None


class ObstacleArrays(Sequence[ObstacleEstimate]):
    """One scan's obstacles as stacked float64 rows (row i is obstacle i); build with
    :meth:`from_rows`.

    ``p_rel_ned_m`` and ``v_obstacle_ned_m_s`` (m, 3), ``radius_m`` (m,), ``track_ids``: the
    rows as given (float64 arrays are not copied: a scan's are perception's snapshot's own,
    never written to again), which the assessment reads as they are (checked there, as any
    obstacle is; it writes its own copy for the solver, never into these). As a sequence,
    item i is an :class:`ObstacleEstimate` of views of row i (built on first use): equal,
    field by field, to the estimates the rows were made from. Nothing here or in the solver
    writes to the arrays; the caller must not either while the obstacles are in use.
    """

    __slots__ = ("_built", "p_rel_ned_m", "radius_m", "track_ids", "v_obstacle_ned_m_s")

    def __init__(
        self,
        p_rel_ned_m: FloatArray,
        v_obstacle_ned_m_s: FloatArray,
        radius_m: FloatArray,
        track_ids: tuple[int | None, ...],
    ) -> None:
        self.p_rel_ned_m = p_rel_ned_m
        self.v_obstacle_ned_m_s = v_obstacle_ned_m_s
        self.radius_m = radius_m
        self.track_ids = track_ids
        self._built: tuple[ObstacleEstimate, ...] | None = None

    @classmethod
    def from_rows(
        cls,
        p_rel_ned_m: Any,
        v_obstacle_ned_m_s: Any,
        radius_m: Sequence[float] | NDArray[Any],
        track_ids: Sequence[int | None],
    ) -> ObstacleArrays | None:
        """The obstacles of (m, 3) position and velocity rows, m radii (float64 or Python
        floats) and m track ids; None unless all are numeric of those shapes (then build
        :class:`ObstacleEstimate` objects instead: their conversion and errors are the
        general ones). float64 arrays are kept as they are (views, any strides); other
        numeric rows are converted to float64 (a copy)."""
        m = len(track_ids)
        p, v, r = p_rel_ned_m, v_obstacle_ned_m_s, radius_m
        # (float64 arrays, perception's rows, as they are: _rows's first case, inline)
        if type(p) is not np.ndarray or p.dtype is not _F64:
            p = _rows(p)
        if type(v) is not np.ndarray or v.dtype is not _F64:
            v = _rows(v)
        # float64 radii only, as the estimates' assessment takes them (a float32 radius would
        # add in float32 in the element-by-element validation)
        if type(r) is not np.ndarray or r.dtype is not _F64:
            r = np.array(radius_m)
            if r.dtype.char != "d":
                return None
        if p is None or v is None or p.shape != (m, 3) or v.shape != (m, 3) or r.shape != (m,):
            return None
        return cls(p, v, r, tuple(track_ids))

    def estimates(self) -> tuple[ObstacleEstimate, ...]:
        """The obstacles one by one (views of the rows; radii as Python floats)."""
        built = self._built
        if built is None:
            rows = zip(
                self.p_rel_ned_m,
                self.v_obstacle_ned_m_s,
                self.radius_m.tolist(),
                self.track_ids,
                strict=True,
            )
            built = tuple(ObstacleEstimate(p, v, r, tid) for p, v, r, tid in rows)
            self._built = built
        return built

    def __len__(self) -> int:
        return len(self.track_ids)

    @overload
    def __getitem__(self, i: int) -> ObstacleEstimate: ...

    @overload
    def __getitem__(self, i: slice) -> tuple[ObstacleEstimate, ...]: ...

    def __getitem__(self, i: int | slice) -> ObstacleEstimate | tuple[ObstacleEstimate, ...]:
        return self.estimates()[i]

    def __iter__(self) -> Iterator[ObstacleEstimate]:
        return iter(self.estimates())

    def __repr__(self) -> str:
        return f"ObstacleArrays({self.estimates()!r})"


_F64 = np.dtype(np.float64)


def _rows(x: Any) -> FloatArray | None:
    """``x`` as a float64 array: itself when it is one (no copy), converted when it is
    numeric (as ``float()`` converts), None when it is not numbers."""
    if type(x) is np.ndarray and x.dtype is _F64:
        return x
    try:
        a = np.asarray(x)
    except (TypeError, ValueError):  # ragged
        return None
    if a.dtype.kind not in _NUMERIC:
        return None
    return a.astype(np.float64)
