"""How an obstacle moves: constant velocity from a start, or piecewise-linear waypoints.

Time is the scenario's time in seconds (0 = scenario start). Both kinds evaluate vectorised over
an array of times, because one scan's beams are cast at their own instants.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True, eq=False)
class Motion:
    """Constant velocity (``waypoints_tned`` is None) or piecewise-linear waypoints.

    With waypoints (rows ``[t_s, n_m, e_m, d_m]``, times strictly increasing) the obstacle holds
    the first waypoint before its time and the last one after its time, at rest.
    """

    start_ned_m: FloatArray = field(default_factory=lambda: np.zeros(3))
    velocity_ned_m_s: FloatArray = field(default_factory=lambda: np.zeros(3))
    waypoints_tned: FloatArray | None = None

    @staticmethod
    def constant(start_ned_m: ArrayLike, velocity_ned_m_s: ArrayLike = (0.0, 0.0, 0.0)) -> Motion:
        return Motion(
            start_ned_m=np.asarray(start_ned_m, dtype=np.float64).reshape(3),
            velocity_ned_m_s=np.asarray(velocity_ned_m_s, dtype=np.float64).reshape(3),
        )

    @staticmethod
    def waypoints(rows_t_n_e_d: ArrayLike) -> Motion:
        wp = np.asarray(rows_t_n_e_d, dtype=np.float64)
        if wp.ndim != 2 or wp.shape[1] != 4 or wp.shape[0] < 1:
            raise ValueError(f"waypoints must be rows [t_s, n, e, d], got shape {wp.shape}")
        if np.any(np.diff(wp[:, 0]) <= 0.0):
            raise ValueError("waypoint times must be strictly increasing")
        return Motion(start_ned_m=wp[0, 1:].copy(), waypoints_tned=wp)

    @property
    def is_constant_velocity(self) -> bool:
        return self.waypoints_tned is None

    def position_ned_m(self, time_s: float | FloatArray) -> FloatArray:
        """Position at each time: shape (3,) for a scalar time, (N, 3) for N times."""
        if self.waypoints_tned is None and isinstance(time_s, float):
            # one instant (the truth, every step): the same products without the broadcast
            one: FloatArray = self.start_ned_m + time_s * self.velocity_ned_m_s
            return one
        t = np.asarray(time_s, dtype=np.float64)
        if self.waypoints_tned is None:
            out: FloatArray = self.start_ned_m + t[..., None] * self.velocity_ned_m_s
            return out
        wp = self.waypoints_tned
        cols = [np.interp(t, wp[:, 0], wp[:, i]) for i in (1, 2, 3)]
        return np.stack(cols, axis=-1)

    def velocity_at_ned_m_s(self, time_s: float | FloatArray) -> FloatArray:
        """Velocity at each time; on a waypoint the segment that starts there applies."""
        if self.waypoints_tned is None and isinstance(time_s, float):
            return self.velocity_ned_m_s.copy()
        t = np.asarray(time_s, dtype=np.float64)
        if self.waypoints_tned is None:
            return np.broadcast_to(self.velocity_ned_m_s, (*t.shape, 3)).copy()
        wp = self.waypoints_tned
        if wp.shape[0] < 2:
            return np.zeros((*t.shape, 3))
        seg_v = np.diff(wp[:, 1:], axis=0) / np.diff(wp[:, 0])[:, None]
        idx = np.searchsorted(wp[:, 0], t, side="right") - 1
        inside = (idx >= 0) & (idx < wp.shape[0] - 1)
        v = seg_v[np.clip(idx, 0, seg_v.shape[0] - 1)]
        out: FloatArray = np.where(inside[..., None], v, 0.0)
        return out
