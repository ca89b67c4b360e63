"""What perception hands to the protection: tracked obstacles at one instant, and a status.

The solver (companion/protection) reads ``p_rel_ned_m`` (obstacle centre minus vehicle),
``v_obstacle_ned_m_s``, ``v_rel_ned_m_s`` (obstacle minus vehicle) and ``radius_m``. A snapshot
whose status is UNKNOWN must not be taken as "nothing there": ``reason`` says what is missing.

``Perception.snapshot`` hands its tracks over as :class:`StackedTracks`: a sequence of
:class:`TrackEstimate` whose objects are built only when a reader asks for one; the daemon's
solver stage and decision record read its stacked rows instead (one array per field).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from enum import Enum
from typing import overload

import numpy as np
from numpy.typing import NDArray

from .slots import slot_setters

F64 = NDArray[np.float64]


class PerceptionStatus(Enum):
    OK = "ok"
    UNKNOWN = "unknown"


@dataclass(frozen=True, slots=True)
class TrackEstimate:
    """One confirmed, fresh track predicted to the snapshot's time."""

    track_id: int
    position_ned_m: F64  # obstacle centre, local NED
    p_rel_ned_m: F64  # centre minus vehicle position
    v_obstacle_ned_m_s: F64  # over ground
    v_rel_ned_m_s: F64  # obstacle minus vehicle
    radius_m: float
    position_cov_m2: F64  # (3, 3)
    velocity_cov_m2_s2: F64  # (3, 3)
    covariance: F64  # (6, 6) full state [p, v]
    age_s: float  # since the track was born
    since_update_s: float
    updates: int
    confident: bool  # small position uncertainty and recently updated
    static: bool  # speed over ground below the configured threshold

    @property
    def range_m(self) -> float:
        return float(np.linalg.norm(self.p_rel_ned_m))


# Perception.snapshot makes a TrackEstimate per fresh track per scan: a frozen dataclass's
# __init__ sets each field through object.__setattr__; the slots' own setters cost a third of
# that (as segmentation._new_measurement). The instances are the same (frozen to their users).
_FIELDS = (
    "track_id",
    "position_ned_m",
    "p_rel_ned_m",
    "v_obstacle_ned_m_s",
    "v_rel_ned_m_s",
    "radius_m",
    "position_cov_m2",
    "velocity_cov_m2_s2",
    "covariance",
    "age_s",
    "since_update_s",
    "updates",
    "confident",
    "static",
)
_SET = slot_setters(TrackEstimate, _FIELDS)  # ImportError if the fields are not these
_NEW = object.__new__


def new_track_estimate(
    track_id: int,
    position_ned_m: F64,
    p_rel_ned_m: F64,
    v_obstacle_ned_m_s: F64,
    v_rel_ned_m_s: F64,
    radius_m: float,
    position_cov_m2: F64,
    velocity_cov_m2_s2: F64,
    covariance: F64,
    age_s: float,
    since_update_s: float,
    updates: int,
    confident: bool,
    static: bool,
) -> TrackEstimate:
    """``TrackEstimate(*fields)`` (positional, in field order) without the frozen __init__."""
    e: TrackEstimate = _NEW(TrackEstimate)
    _SET[0](e, track_id)
    _SET[1](e, position_ned_m)
    _SET[2](e, p_rel_ned_m)
    _SET[3](e, v_obstacle_ned_m_s)
    _SET[4](e, v_rel_ned_m_s)
    _SET[5](e, radius_m)
    _SET[6](e, position_cov_m2)
    _SET[7](e, velocity_cov_m2_s2)
    _SET[8](e, covariance)
    _SET[9](e, age_s)
    _SET[10](e, since_update_s)
    _SET[11](e, updates)
    _SET[12](e, confident)
    _SET[13](e, static)
    return e


class StackedTracks(Sequence[TrackEstimate]):
    """A snapshot's fresh tracks, nearest first, as stacked rows (row n is the n-th track).

    A ``Sequence[TrackEstimate]``: indexing or iterating builds every track's TrackEstimate
    (views of these rows) once, on first use. The per-scan readers (the solver stage, the
    decision record) read the rows themselves, so a scan builds no per-track object for them.
    Everything is captured when the snapshot is made (the tracks move on; this does not); the
    arrays are the snapshot's own and must not be written to.
    """

    __slots__ = (
        "_built",
        "_cov",
        "_flags",
        "_held",
        "_history",
        "_k",
        "_now_s",
        "radius_m",
        "rel_ned",
        "state_ned",
        "track_ids",
    )

    def __init__(
        self,
        track_ids: list[int],
        state_ned: F64,
        rel_ned: F64,
        covariance: F64,
        flags: NDArray[np.bool_],
        radius_m: Sequence[float],
        now_s: float,
        history: list[tuple[float, float, int]],
    ) -> None:
        """``state_ned`` (k, 6) [position m, velocity over ground m/s] NED at ``now_s``;
        ``rel_ned`` (k, 6) the same minus the vehicle's; ``covariance`` (k, 6, 6); ``flags``
        (k, 2) [confident, static]; ``history`` per track (born_s, last_update_s, updates)."""
        self.track_ids = track_ids
        self.state_ned = state_ned
        self.rel_ned = rel_ned
        self._cov = covariance
        self._flags = flags
        self._k = -1  # (covariance and flags as given)
        self._held: object = None
        self.radius_m: Sequence[float] | F64 = radius_m
        self._now_s = now_s
        self._history: list[tuple[float, float, int]] | F64 = history
        self._built: tuple[TrackEstimate, ...] | None = None

    @classmethod
    def of_pool_rows(
        cls,
        track_ids: list[int],
        state_ned: F64,
        rel_ned: F64,
        covariance: F64,
        flags: NDArray[np.bool_],
        history: F64,
        k: int,
        now_s: float,
    ) -> StackedTracks:
        """As the constructor, from the first ``k`` rows of each array (k = len(track_ids)),
        with the scalars as one (k, 4) array ``history`` [radius_m, born_s, last_update_s,
        updates] (``radius_m`` is its first column: a float64 array; the per-track tuples are
        made only with the TrackEstimate objects). The arrays may be a reuse.ArrayPool set's
        own views, or rows of exactly k: ``state_ned``, ``rel_ned`` and ``radius_m``
        (read every scan) become new views of their first k rows now; ``covariance`` and
        ``flags`` (read only to build TrackEstimate objects) when read. The pool sees the set
        in use while this object lives: it keeps its new view of ``state_ned`` (a reference
        to the set's block) for as long, whatever is later assigned to its attributes."""
        tracks = cls.__new__(cls)
        tracks.track_ids = track_ids
        held = state_ned[:k]
        tracks.state_ned = held
        tracks._held = held
        tracks.rel_ned = rel_ned[:k]
        tracks._cov = covariance
        tracks._flags = flags
        tracks._k = k
        tracks.radius_m = history[:k, 0]
        tracks._now_s = now_s
        tracks._history = history
        tracks._built = None
        return tracks

    @property
    def covariance(self) -> F64:
        """(k, 6, 6): each track's state covariance (of pool rows: a new view when read)."""
        k = self._k
        return self._cov if k < 0 else self._cov[:k]

    @property
    def flags(self) -> NDArray[np.bool_]:
        """(k, 2): each track's [confident, static] (of pool rows: a new view when read)."""
        k = self._k
        return self._flags if k < 0 else self._flags[:k]

    def scalar_rows(self) -> F64:
        """(k, 4): each track's [radius_m, born_s, last_update_s, updates], as of_pool_rows
        takes them (of pool rows: a new view; otherwise made from the per-track values)."""
        h = self._history
        if isinstance(h, np.ndarray):
            return h if self._k < 0 else h[: self._k]
        radius, history = self._scalars()
        out = np.empty((len(radius), 4))
        for i, (r, (born_s, last_s, updates)) in enumerate(zip(radius, history, strict=True)):
            out[i] = (r, born_s, last_s, updates)
        return out

    def _scalars(self) -> tuple[list[float], list[tuple[float, float, int]]]:
        """The radii (Python floats) and (born_s, last_update_s, updates) per track."""
        h = self._history
        if isinstance(h, np.ndarray):
            radius, born, last, updates = (h if self._k < 0 else h[: self._k]).T.tolist()
            return radius, list(zip(born, last, [int(u) for u in updates], strict=True))
        r = self.radius_m
        return (r.tolist() if isinstance(r, np.ndarray) else list(r)), h

    @property
    def p_rel_ned_m(self) -> F64:
        """(k, 3): each obstacle centre minus the vehicle's position."""
        return self.rel_ned[:, 0:3]

    @property
    def v_obstacle_ned_m_s(self) -> F64:
        """(k, 3): each obstacle's velocity over ground."""
        return self.state_ned[:, 3:6]

    def estimates(self) -> tuple[TrackEstimate, ...]:
        """The TrackEstimate objects, built on the first call."""
        built = self._built
        if built is None:
            now_s = self._now_s
            X, rel, P = self.state_ned, self.rel_ned, self.covariance
            radii, history = self._scalars()
            # Row views by iterating the stacked arrays (no index per track and field);
            # positional, in TrackEstimate's field order, without the frozen __init__.
            built = tuple(
                new_track_estimate(
                    track_id,
                    pos,
                    p_rel,
                    vel,
                    v_rel,
                    radius,
                    pos_cov,
                    vel_cov,
                    cov,
                    now_s - born_s,
                    now_s - last_update_s,
                    updates,
                    confident,
                    static,
                )
                for (
                    track_id,
                    radius,
                    (born_s, last_update_s, updates),
                    pos,
                    p_rel,
                    vel,
                    v_rel,
                    pos_cov,
                    vel_cov,
                    cov,
                    (confident, static),
                ) in zip(
                    self.track_ids,
                    radii,
                    history,
                    X[:, 0:3],
                    rel[:, 0:3],
                    X[:, 3:6],
                    rel[:, 3:6],
                    P[:, 0:3, 0:3],
                    P[:, 3:6, 3:6],
                    P,
                    self.flags.tolist(),
                    strict=True,
                )
            )
            self._built = built
        return built

    def __len__(self) -> int:
        return len(self.track_ids)

    @overload
    def __getitem__(self, i: int) -> TrackEstimate: ...

    @overload
    def __getitem__(self, i: slice) -> tuple[TrackEstimate, ...]: ...

    def __getitem__(self, i: int | slice) -> TrackEstimate | tuple[TrackEstimate, ...]:
        return self.estimates()[i]

    def __iter__(self) -> Iterator[TrackEstimate]:
        return iter(self.estimates())

    def __repr__(self) -> str:
        return f"StackedTracks({self.estimates()!r})"


@dataclass(frozen=True, slots=True)
class PerceptionSnapshot:
    time_s: float
    status: PerceptionStatus
    reason: str  # "" when OK; otherwise what is missing, e.g. "no scan from 'front' for 0.52 s"
    # nearest first; from Perception.snapshot a StackedTracks (or () without fresh tracks)
    tracks: Sequence[TrackEstimate]
    vehicle_position_ned_m: F64
    vehicle_velocity_ned_m_s: F64
    coasting: int = 0  # confirmed tracks not updated recently (not in ``tracks``)
    tentative: int = 0

    @property
    def ok(self) -> bool:
        return self.status is PerceptionStatus.OK


# PerceptionSnapshot(...) without the frozen __init__ (one a scan: Perception.snapshot's, and
# replay's hand-over in companion.perception.transfer): its slots' setters, unrolled below
(
    _snap_time, _snap_status, _snap_reason, _snap_tracks, _snap_position, _snap_velocity,
    _snap_coasting, _snap_tentative,
) = slot_setters(
    PerceptionSnapshot,
    (
        "time_s", "status", "reason", "tracks", "vehicle_position_ned_m",
        "vehicle_velocity_ned_m_s", "coasting", "tentative",
    ),
)  # fmt: skip


def new_snapshot(
    time_s: float,
    status: PerceptionStatus,
    reason: str,
    tracks: Sequence[TrackEstimate],
    vehicle_position_ned_m: F64,
    vehicle_velocity_ned_m_s: F64,
    coasting: int,
    tentative: int,
) -> PerceptionSnapshot:
    """``PerceptionSnapshot(*fields)`` (positional, in field order) without the frozen
    __init__: the same object."""
    snap: PerceptionSnapshot = _NEW(PerceptionSnapshot)
    _snap_time(snap, time_s)
    _snap_status(snap, status)
    _snap_reason(snap, reason)
    _snap_tracks(snap, tracks)
    _snap_position(snap, vehicle_position_ned_m)
    _snap_velocity(snap, vehicle_velocity_ned_m_s)
    _snap_coasting(snap, coasting)
    _snap_tentative(snap, tentative)
    return snap
