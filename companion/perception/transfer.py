"""Perception snapshots as rows of plain arrays and back: what replay's perception process hands
over (companion.recording.ahead).

A batch of snapshots becomes, per snapshot, a head of Python values (time, status, reason,
counts, track ids), and, for the whole batch, one array per field: the vehicle's position and
velocity (one (2, 3) row a snapshot), then, one row a track, the tracks' states (6), their
states minus the vehicle's (6), their covariances (6, 6), their scalars [radius, born, last
update, updates] (4) and their [confident, static] flags (bools). :class:`SnapshotPacker` fills
them; :class:`SnapshotRows` gives each snapshot back from them. Every value is copied bit for
bit, so the snapshot given back is the one :meth:`Perception.snapshot` made, to the last bit: a
:class:`StackedTracks` (``of_pool_rows``) over C-contiguous, writable views of exactly k rows,
the vehicle's position and velocity views of one (2, 3) row, as there. No I/O here: the caller
moves the arrays' bytes (in :meth:`SnapshotPacker.take`'s order).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from .snapshot import PerceptionSnapshot, PerceptionStatus, StackedTracks, new_snapshot

F64 = NDArray[np.float64]

SnapshotHead = tuple[float, PerceptionStatus, str, int, int, list[int]]
"""(time_s, status, reason, coasting, tentative, track ids): a snapshot's values that are not
rows (the ids nearest first; k, the number of tracks, is their count)."""

# (each field's row shape and dtype: the vehicle's a snapshot, the others' a track)
VEHICLE_ROW = ((2, 3), np.float64)
TRACK_ROWS = (((6,), np.float64), ((6,), np.float64), ((6, 6), np.float64), ((4,), np.float64),
              ((2,), np.bool_))  # fmt: skip


def _grown(a: NDArray[Any], need: int) -> NDArray[Any]:
    """``a`` with room for at least ``need`` rows, its rows kept."""
    if a.shape[0] >= need:
        return a
    out = np.empty((max(need, 2 * a.shape[0]), *a.shape[1:]), dtype=a.dtype)
    out[: a.shape[0]] = a
    return out


class SnapshotPacker:
    """Snapshots copied into one array per field, batch after batch (the sending side)."""

    def __init__(self, tracks_hint: int = 1024, snapshots_hint: int = 64) -> None:
        self._vehicle = np.empty((snapshots_hint, 2, 3))
        self._rows = [np.empty((tracks_hint, *shape), dtype=dt) for shape, dt in TRACK_ROWS]
        self.snapshots = 0  # in this batch
        self.tracks = 0

    def add(self, snap: PerceptionSnapshot) -> SnapshotHead:
        """Copy ``snap``'s rows in; its head. TypeError for tracks that are neither
        :class:`StackedTracks` nor empty (what Perception.snapshot hands over: one or ``()``)
        or rows of other shapes: such a snapshot is not sent, nothing of it copied."""
        tracks = snap.tracks
        s, a = self.snapshots, self.tracks
        ids: list[int]
        rows: tuple[NDArray[Any], ...]
        if not tracks:
            ids, rows = [], ()
        elif type(tracks) is StackedTracks:
            ids = list(tracks.track_ids)
            rows = (tracks.state_ned, tracks.rel_ned, tracks.covariance, tracks.scalar_rows(),
                    tracks.flags)  # fmt: skip
            k = len(ids)
            for got, (shape, dt) in zip(rows, TRACK_ROWS, strict=True):
                if got.shape != (k, *shape) or got.dtype != dt:
                    raise TypeError(
                        f"stacked tracks' rows of {got.dtype} {got.shape}, not {shape} {dt}"
                    )
            if type(tracks.radius_m) is not np.ndarray:
                # (made by the constructor, not of perception's rows: given back as an array,
                # a reader could take another path)
                raise TypeError("stacked tracks whose radii are not an array are not sent")
        else:
            raise TypeError(f"snapshot tracks of type {type(tracks).__name__} are not sent")
        pos = np.asarray(snap.vehicle_position_ned_m, dtype=np.float64)
        vel = np.asarray(snap.vehicle_velocity_ned_m_s, dtype=np.float64)
        if pos.shape != (3,) or vel.shape != (3,):
            raise TypeError(f"a vehicle position and velocity of shapes {pos.shape}, {vel.shape}")
        vehicle = self._vehicle = _grown(self._vehicle, s + 1)
        vehicle[s, 0] = pos
        vehicle[s, 1] = vel
        if rows:
            b = a + len(ids)
            out = self._rows
            for i, row in enumerate(rows):
                dest = out[i] = _grown(out[i], b)
                dest[a:b] = row
            self.tracks = b
        self.snapshots = s + 1
        return (
            float(snap.time_s), snap.status, snap.reason, int(snap.coasting), int(snap.tentative),
            ids,
        )  # fmt: skip

    def take(self) -> list[NDArray[Any]]:
        """The batch's arrays (vehicle, then the track fields, in order; C-contiguous views of
        the packer's own, valid until the next :meth:`add`), and a new batch begun."""
        s, a = self.snapshots, self.tracks
        self.snapshots = self.tracks = 0
        return [self._vehicle[:s], *(r[:a] for r in self._rows)]


_VEHICLE_ROW_BYTES = 6 * 8
_TRACK_ROW_BYTES = tuple(
    int(np.prod(shape)) * np.dtype(dt).itemsize for shape, dt in TRACK_ROWS
)  # (each field's bytes a track)
_TRACK_BYTES = sum(_TRACK_ROW_BYTES)


def batch_bytes(snapshots: int, tracks: int) -> list[int]:
    """The byte size of each array of a batch of ``snapshots`` with ``tracks`` tracks in all
    (:meth:`SnapshotPacker.take`'s order)."""
    return [snapshots * _VEHICLE_ROW_BYTES, *(tracks * b for b in _TRACK_ROW_BYTES)]


def batch_total_bytes(snapshots: int, tracks: int) -> int:
    """The sum of :func:`batch_bytes`."""
    return snapshots * _VEHICLE_ROW_BYTES + tracks * _TRACK_BYTES


class SnapshotRows:
    """A batch's arrays read back (the receiving side): ``body[offset:]`` holds them in
    :meth:`SnapshotPacker.take`'s order (a bytearray: the arrays are writable views of it;
    ``offset`` a multiple of 8, the float arrays then aligned). Each snapshot is then made
    from them in turn, in the order they were added (:meth:`next`)."""

    __slots__ = ("_a", "_cov", "_flags", "_rel", "_s", "_scalars", "_state", "_vehicle")

    def __init__(self, body: bytearray, offset: int, snapshots: int, tracks: int) -> None:
        sizes = batch_bytes(snapshots, tracks)
        at = offset
        arrays = []
        for size, (shape, dt), n in zip(
            sizes, (VEHICLE_ROW, *TRACK_ROWS), (snapshots, *[tracks] * 5), strict=True
        ):
            arrays.append(np.ndarray((n, *shape), dtype=dt, buffer=body, offset=at))
            at += size
        self._vehicle, self._state, self._rel, self._cov, self._scalars, self._flags = arrays
        self._s = 0
        self._a = 0

    def next(self, head: SnapshotHead) -> PerceptionSnapshot:
        """The next snapshot of the batch, with its ``head``."""
        time_s, status, reason, coasting, tentative, ids = head
        k = len(ids)
        vehicle = self._vehicle[self._s]
        self._s += 1
        tracks: StackedTracks | tuple[()]
        if k == 0:
            tracks = ()
        else:
            a = self._a
            b = self._a = a + k
            tracks = StackedTracks.of_pool_rows(
                ids, self._state[a:b], self._rel[a:b], self._cov[a:b], self._flags[a:b],
                self._scalars[a:b], k, time_s,
            )  # fmt: skip
        # (as Perception.snapshot makes it)
        return new_snapshot(
            time_s, status, reason, tracks, vehicle[0], vehicle[1], coasting, tentative
        )


def same_snapshot(a: PerceptionSnapshot, b: PerceptionSnapshot) -> bool:
    """Every value of the two snapshots the same, bit for bit (the tests' check)."""

    def parts(snap: PerceptionSnapshot) -> tuple[SnapshotHead, list[bytes]]:
        packer = SnapshotPacker(1, 1)
        head = packer.add(snap)
        return head, [x.tobytes() for x in packer.take()]

    return parts(a) == parts(b)
