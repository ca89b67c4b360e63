"""The tracker's state as stacked arrays, and the views readers see of it.

The tracks are rows of stacked arrays (_Rows): x and P, the per-track scalars (times, radius,
band, status, update count, the M-of-N opportunities as a bit ring: the column constants
below), each track's radius window as a ring of (time, radius) entries (_radius_kernel) and its
height band's two deques (_bands_kernel). ``Track`` objects are views of their rows, for
readers; the tracker's kernels never read them. ``_TrackList`` is ``Tracker.tracks``: a list
that notes being changed by its users. companion.perception.tracker works on these rows (and
re-exports the names its users import from it).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from enum import Enum
from typing import Any, overload

import numpy as np
from numpy.typing import NDArray

from companion.jit import kernel

from .kalman import predict

F64 = NDArray[np.float64]


class TrackStatus(Enum):
    TENTATIVE = "tentative"
    CONFIRMED = "confirmed"


# The height band's deques: (time, down) entries per track and deque (0: the rising deque of
# lows, 1: the falling deque of highs), live from band_idx[2 d] to band_idx[2 d + 1]. A full
# deque is grown (_Rows.grow_bands) before the entry that would not fit.
_BAND_CAPACITY = 32
_BAND_VAR_A_M2 = 0.03**2  # the band middle's variance terms (as height_band always added)
_BAND_VAR_B_M2 = 0.05**2


@kernel(
    "int64(float64[:, :, :, :], int64[:, :], int64[:], int64[:], float64[:], float64[:], "
    "float64[:], float64[:], float64, float64, int64, float64[:, :])"
)
def _bands_kernel(
    band: F64,
    band_idx: NDArray[np.int64],
    ti: NDArray[np.int64],
    mj: NDArray[np.int64],
    m_time_s: F64,
    m_down_min_m: F64,
    m_down_max_m: F64,
    born_s: F64,
    window_s: float,
    two: float,
    first: int,
    out: F64,
) -> int:
    """The height band of each pair u >= ``first`` (track ti[u], measurement mj[u]): the
    lowest and highest NED down (m) over the last ``window_s`` of the track's returns, as two
    monotonic deques (sliding-window minimum and maximum, O(1) per measurement): the
    measurement's (time, down_min) pushed onto the rising deque of lows after dropping the
    entries not below it, (time, down_max) onto the falling deque of highs likewise, then
    the front entries older than time - window dropped (the newest always kept). ``band``
    (T, 2, C, 2), ``band_idx`` (T, 4): the deques (see _BAND_CAPACITY), updated in place.
    ``out[u]`` = (middle, variance = half-span^2 / 3 + 0.03^2 + 0.05^2, span = high - low,
    born_s[ti[u]], low, high). Returns the pairs done: less than all when pair u's deque is
    full (grow C, call again from u; nothing of pair u was changed). ``two`` is 2.0: the
    half-span is squared as Python's ``half**2`` squares it, by libm's pow, which differs from
    half * half in the last bit about once in a thousand (a constant exponent would be folded
    into that multiplication)."""
    cap = band.shape[2]
    for u in range(first, ti.shape[0]):
        t = ti[u]
        if band_idx[t, 1] - band_idx[t, 0] >= cap or band_idx[t, 3] - band_idx[t, 2] >= cap:
            return u
        j = mj[u]
        time_s = m_time_s[j]
        cutoff = time_s - window_s
        for d in range(2):
            s = band_idx[t, 2 * d]
            e = band_idx[t, 2 * d + 1]
            v = m_down_min_m[j] if d == 0 else m_down_max_m[j]
            if d == 0:
                while e > s and band[t, 0, e - 1, 1] >= v:
                    e -= 1
            else:
                while e > s and band[t, 1, e - 1, 1] <= v:
                    e -= 1
            if e == cap:  # room at the back: the live entries moved to the front
                for i in range(e - s):
                    band[t, d, i, 0] = band[t, d, s + i, 0]
                    band[t, d, i, 1] = band[t, d, s + i, 1]
                e -= s
                s = 0
            band[t, d, e, 0] = time_s
            band[t, d, e, 1] = v
            e += 1
            while e - s > 1 and band[t, d, s, 0] < cutoff:
                s += 1
            band_idx[t, 2 * d] = s
            band_idx[t, 2 * d + 1] = e
        lo = band[t, 0, band_idx[t, 0], 1]
        hi = band[t, 1, band_idx[t, 2], 1]
        half = 0.5 * (hi - lo)
        out[u, 0] = 0.5 * (lo + hi)
        out[u, 1] = math.pow(half, two) / 3.0 + _BAND_VAR_A_M2 + _BAND_VAR_B_M2
        out[u, 2] = hi - lo
        out[u, 3] = born_s[t]
        out[u, 4] = lo
        out[u, 5] = hi
    return int(ti.shape[0])


# The tracks' state as stacked arrays (_Rows): row i is track i. The per-track scalars are
# columns of F (float64) and IC (int64); kernels index them with these constants.
_T = 0  # time of x and P (s)
_BORN = 1  # born_s
_LAST = 2  # last_update_s
_RAD = 3  # the radius window's largest cross-section (m)
_LO = 4  # band_lo_m
_HI = 5  # band_hi_m
_TENT = 6  # 1.0 while tentative, 0.0 once confirmed
_CONF = 7  # confirmed_s (NaN: not confirmed)
_NF = 8
_ID = 0  # track_id
_UPD = 1  # updates
_OPP = 2  # the M-of-N opportunities, newest in bit 0 (1: seen), the last _OPP_MAX of them
_NOPP = 3  # how many opportunities the bits hold (at most _OPP_MAX)
_NI = 4
_OPP_MAX = 32  # (the deque(maxlen=32) the tracks kept)
_OPP_MASK = (1 << _OPP_MAX) - 1
_ROWS_CAPACITY = 16  # rows of a new tracker's arrays (doubled when full)
_RADII_CAPACITY = 128  # (time, radius) entries of a track's radius window (doubled when full)
_ROW_ARRAYS = ("XF", "P", "IX", "B", "RR")  # (_Rows' base arrays)
_COMPACTED_IN_PLACE = ("B", "RR")  # (by _Rows.keep: see there)
_I64 = NDArray[np.int64]
_RowArrays = tuple[F64, F64, _I64, F64, F64]


class _Rows:
    """Every track's state, row i for track i, the first ``n`` rows live: x (X, (C, 6)), P
    (C, 6, 6), the scalars (F, IC: the column constants above), the radius window as a ring of
    (time, radius) entries (RR (C, RC, 2), live from RI[i, 0] to RI[i, 1]) and the height
    band's two deques (B (C, 2, BC, 2), BI (C, 4): see _bands_kernel). ``version`` changes
    whenever the live rows' arrays are other objects, x or P was handed a new array or a
    track's scalar was set by hand (Tracker.stacked_state's views are made again,
    Tracker.prune tests again).

    X and F are column views of one array (XF (C, 6 + _NF)), IC, BI and RI of another (IX (C,
    _NI + 6)): _scan_kernel takes the five base arrays (``arrays``, _ROW_ARRAYS), since each
    argument of a compiled call costs as much as a small kernel's arithmetic."""

    __slots__ = (
        "B", "BI", "F", "IC", "IX", "P", "RI", "RR", "X", "XF", "arrays", "n", "version",
    )  # fmt: skip

    def __init__(self, capacity: int, band_capacity: int, radii_capacity: int) -> None:
        self.n = 0
        self.version = 0
        self.XF: F64 = np.zeros((capacity, 6 + _NF))
        self.P: F64 = np.zeros((capacity, 6, 6))
        self.IX: NDArray[np.int64] = np.zeros((capacity, _NI + 6), dtype=np.int64)
        self.RR: F64 = np.zeros((capacity, radii_capacity, 2))
        self.B: F64 = np.zeros((capacity, 2, band_capacity, 2))
        self.arrays: _RowArrays = self._stacked()

    def _stacked(self) -> _RowArrays:
        """``arrays``: the base arrays in _ROW_ARRAYS' order (_scan_kernel's first arguments),
        and the views of XF and IX made again."""
        XF, IX = self.XF, self.IX
        self.X, self.F = XF[:, 0:6], XF[:, 6:]
        self.IC, self.BI, self.RI = IX[:, 0:_NI], IX[:, _NI : _NI + 4], IX[:, _NI + 4 :]
        self.arrays = (XF, self.P, IX, self.B, self.RR)
        return self.arrays

    def reserve(self, capacity: int) -> None:
        """Room for ``capacity`` rows: the arrays doubled until they have it (new arrays, the
        live rows copied; the version changed)."""
        c = self.XF.shape[0]
        if capacity <= c:
            return
        while c < capacity:
            c *= 2
        n = self.n
        for name in _ROW_ARRAYS:
            a = getattr(self, name)
            grown = np.zeros((c, *a.shape[1:]), dtype=a.dtype)
            grown[:n] = a[:n]
            setattr(self, name, grown)
        self._stacked()
        self.version += 1

    def grow_bands(self) -> None:
        """Twice the height deques' capacity (the live entries keep their places)."""
        B = np.zeros((self.B.shape[0], 2, 2 * self.B.shape[2], 2))
        B[:, :, : self.B.shape[2]] = self.B
        self.B = B
        self._stacked()

    def grow_radii(self) -> None:
        """Twice the radius windows' capacity (the live entries keep their places)."""
        RR = np.zeros((self.RR.shape[0], 2 * self.RR.shape[1], 2))
        RR[:, : self.RR.shape[1]] = self.RR
        self.RR = RR
        self._stacked()

    def keep(self, idx: NDArray[np.intp]) -> None:
        """Only the rows ``idx`` (ascending), moved to the front in that order (only on a scan
        that deletes a track), the rows after them zeroed. The state readers see (x, P, the
        scalars) in new arrays: an array a reader took from a track (``x``, ``P``) keeps that
        track's last state instead of becoming another track's row. The radius rings and
        height deques in place: with grown rings they are 100 KB or more each, and new ones
        cost fresh pages, ~0.2 ms a deletion here; readers get copies of the rings, and a
        track's ``band`` is a view of its row until the next deletion."""
        k, n = idx.shape[0], self.n
        for name in _ROW_ARRAYS:
            a = getattr(self, name)
            if name in _COMPACTED_IN_PLACE:
                a[:k] = a[idx]  # (a[idx] is a copy: no overlap)
                a[k:n] = 0.0  # (rows from n on are zero already)
            else:
                kept = np.zeros_like(a)
                kept[:k] = a[idx]
                setattr(self, name, kept)
        self._stacked()
        self.n = k
        self.version += 1

    def copy_row(self, i: int) -> _Rows:
        """A one-row store holding row i's state."""
        one = _Rows(1, self.B.shape[2], self.RR.shape[1])
        for mine, its in zip(self.arrays, one.arrays, strict=True):
            its[0] = mine[i]
        one.n = 1
        return one


class _FloatColumn:
    """A Track's float scalar: column ``col`` of its row of F."""

    __slots__ = ("col",)

    def __init__(self, col: int) -> None:
        self.col = col

    @overload
    def __get__(self, obj: None, owner: type | None = None) -> _FloatColumn: ...

    @overload
    def __get__(self, obj: Track, owner: type | None = None) -> float: ...

    def __get__(self, obj: Track | None, owner: type | None = None) -> float | _FloatColumn:
        if obj is None:
            return self
        return float(obj._s.F[obj._i, self.col])

    def __set__(self, obj: Track, value: float) -> None:
        obj._s.F[obj._i, self.col] = value
        obj._s.version += 1


class Track:
    """One track: a view of its row of the tracker's stacked state (_Rows), so the tracker's
    kernels update every track at once and a reader still sees one object per track.

    Made by hand (tests, tools), a track holds a one-row state of its own, taken into the
    tracker's arrays when it is put into ``Tracker.tracks``. A track the tracker deletes keeps
    a copy of its last state. ``opportunities`` and ``radii`` are copies (read-only):
    the tracker keeps them as a bit ring and a ring of entries."""

    __slots__ = ("_i", "_s")

    def __init__(
        self,
        track_id: int,
        x: F64,
        P: F64,
        time_s: float,
        born_s: float,
        last_update_s: float,
        status: TrackStatus = TrackStatus.TENTATIVE,
        confirmed_s: float | None = None,
        updates: int = 1,
        opportunities: Sequence[bool] = (),
        radii: Sequence[tuple[float, float]] = (),
        band: F64 | None = None,
        band_idx: NDArray[np.int64] | None = None,
        band_lo_m: float = 0.0,
        band_hi_m: float = 0.0,
    ) -> None:
        radii = list(radii)  # (a deque, as Track.radii gives, cannot be sliced)
        band_capacity = _BAND_CAPACITY if band is None else int(band.shape[1])
        radii_capacity = max(_RADII_CAPACITY, 2 * len(radii))
        s = _Rows(1, band_capacity, radii_capacity)
        s.n = 1
        self._s, self._i = s, 0
        s.X[0], s.P[0] = x, P
        s.F[0] = (time_s, born_s, last_update_s, 0.0, band_lo_m, band_hi_m, 0.0, math.nan)
        self.status = status
        if confirmed_s is not None:
            s.F[0, _CONF] = confirmed_s
        s.IC[0, _ID], s.IC[0, _UPD] = track_id, updates
        opp = list(opportunities)[-_OPP_MAX:]
        for seen in opp:
            s.IC[0, _OPP] = ((int(s.IC[0, _OPP]) << 1) | bool(seen)) & _OPP_MASK
        s.IC[0, _NOPP] = len(opp)
        if radii:
            s.RR[0, : len(radii)] = radii
            s.RI[0, 1] = len(radii)
            radius = radii[0][1]
            for _, r in radii[1:]:
                radius = max(radius, r)
            s.F[0, _RAD] = radius
        if band is not None:
            s.B[0] = band
        if band_idx is not None:
            s.BI[0] = band_idx

    @classmethod
    def _view(cls, rows: _Rows, i: int) -> Track:
        tr = cls.__new__(cls)
        tr._s, tr._i = rows, i
        return tr

    def _detach(self) -> None:
        """Hold a copy of the row (the tracker's rows move on without this track)."""
        self._s, self._i = self._s.copy_row(self._i), 0

    time_s = _FloatColumn(_T)  # time of x and P
    born_s = _FloatColumn(_BORN)
    last_update_s = _FloatColumn(_LAST)
    band_lo_m = _FloatColumn(_LO)  # the band of heights over the window (set by the tracker)
    band_hi_m = _FloatColumn(_HI)

    @property
    def track_id(self) -> int:
        return int(self._s.IC[self._i, _ID])

    @property
    def updates(self) -> int:
        return int(self._s.IC[self._i, _UPD])

    @updates.setter
    def updates(self, value: int) -> None:
        self._s.IC[self._i, _UPD] = value
        self._s.version += 1

    @property
    def x(self) -> F64:
        """[n, e, d, vn, ve, vd] NED: a live view of the row (writes go into the tracker's
        state; the tracker's next update changes it): copy it to keep it."""
        x: F64 = self._s.X[self._i]
        return x

    @x.setter
    def x(self, value: F64) -> None:
        self._s.X[self._i] = value
        self._s.version += 1

    @property
    def P(self) -> F64:  # noqa: N802
        """(6, 6): a live view of the row, as :attr:`x`."""
        P: F64 = self._s.P[self._i]
        return P

    @P.setter
    def P(self, value: F64) -> None:  # noqa: N802
        self._s.P[self._i] = value
        self._s.version += 1

    @property
    def status(self) -> TrackStatus:
        tentative = self._s.F[self._i, _TENT] != 0.0
        return TrackStatus.TENTATIVE if tentative else TrackStatus.CONFIRMED

    @status.setter
    def status(self, value: TrackStatus) -> None:
        self._s.F[self._i, _TENT] = 1.0 if value is TrackStatus.TENTATIVE else 0.0
        self._s.version += 1

    @property
    def confirmed_s(self) -> float | None:
        t = float(self._s.F[self._i, _CONF])
        return None if math.isnan(t) else t

    @confirmed_s.setter
    def confirmed_s(self, value: float | None) -> None:
        self._s.F[self._i, _CONF] = math.nan if value is None else value
        self._s.version += 1

    @property
    def opportunities(self) -> tuple[bool, ...]:
        """The last opportunities (up to 32), oldest first: True where the track was seen (a
        copy: the tracker keeps them as bits)."""
        bits, n = int(self._s.IC[self._i, _OPP]), int(self._s.IC[self._i, _NOPP])
        return tuple(bool(bits >> k & 1) for k in range(n - 1, -1, -1))

    @property
    def radii(self) -> tuple[tuple[float, float], ...]:
        """The radius window's (time, cross-section radius) entries, oldest first (a copy:
        add_radius and expire_radii change the window)."""
        s, e = self._s.RI[self._i].tolist()
        return tuple((float(t), float(r)) for t, r in self._s.RR[self._i, s:e])

    @property
    def band(self) -> F64:
        """The height band's deques (2, capacity, 2): a view of the row (until the tracker
        next deletes a track, which compacts the rows in place: copy it to keep it)."""
        band: F64 = self._s.B[self._i]
        return band

    @property
    def band_idx(self) -> NDArray[np.int64]:
        idx: NDArray[np.int64] = self._s.BI[self._i]
        return idx

    def add_radius(self, time_s: float, radius_m: float, window_s: float) -> None:
        """A cross-section into the radius window, then the entries older than the window
        dropped (_radius_kernel)."""
        s = self._s
        if s.RI[self._i, 1] - s.RI[self._i, 0] >= s.RR.shape[1]:
            s.grow_radii()
        _radius_kernel(s.RR, s.RI, s.F, self._i, True, time_s, radius_m, time_s - window_s)

    def expire_radii(self, before_s: float) -> float:
        """Drop the cross-sections seen before ``before_s`` (the newest always kept); returns
        :meth:`radius_m` after."""
        s = self._s
        return float(_radius_kernel(s.RR, s.RI, s.F, self._i, False, 0.0, 0.0, before_s))

    def radius_m(self) -> float:
        """The largest cross-section seen over the radius window (the last one if none since)."""
        return float(self._s.F[self._i, _RAD])

    def at(self, time_s: float, q: float) -> tuple[F64, F64]:
        return predict(self.x, self.P, time_s - self.time_s, q)

    def __repr__(self) -> str:
        return (
            f"Track(track_id={self.track_id}, status={self.status.value}, x={self.x.tolist()}, "
            f"time_s={self.time_s}, updates={self.updates}, radius_m={self.radius_m()})"
        )


@kernel(
    "float64(float64[:, :, :], int64[:, :], float64[:, :], int64, boolean, float64, float64, "
    "float64)"
)
def _radius_kernel(
    RR: F64,
    RI: NDArray[np.int64],
    F: F64,
    i: int,
    push: bool,
    time_s: float,
    radius_m: float,
    before_s: float,
) -> float:
    """Track i's radius window (RR[i], live from RI[i, 0] to RI[i, 1]; F[i, _RAD] its largest
    radius): with ``push``, (time_s, radius_m) appended (the caller made room: fewer live
    entries than the ring holds) and the largest updated; then the entries older than
    ``before_s`` dropped, the newest always kept, and the largest found again among the rest
    when one of them was dropped. Returns the largest. Python's max: a later entry replaces
    the largest only when greater (so NaN as the deque of (time, radius) tuples had it)."""
    s, e = RI[i, 0], RI[i, 1]
    if push:
        if e == RR.shape[1]:  # room at the back: the live entries moved to the front
            for p in range(e - s):
                RR[i, p, 0] = RR[i, s + p, 0]
                RR[i, p, 1] = RR[i, s + p, 1]
            e -= s
            s = 0
        RR[i, e, 0] = time_s
        RR[i, e, 1] = radius_m
        e += 1
        if e - s == 1 or radius_m > F[i, _RAD]:
            F[i, _RAD] = radius_m
    largest = F[i, _RAD]
    dropped = False
    while e - s > 1 and RR[i, s, 0] < before_s:
        dropped = dropped or RR[i, s, 1] >= largest
        s += 1
    if dropped:
        largest = RR[i, s, 1]
        for p in range(s + 1, e):
            if RR[i, p, 1] > largest:
                largest = RR[i, p, 1]
        F[i, _RAD] = largest
    RI[i, 0] = s
    RI[i, 1] = e
    return float(largest)


class _TrackList(list[Track]):
    """``Tracker.tracks``: a list that notes being changed by its users (``dirty``), so the
    tracker takes its tracks into the stacked rows again before it next reads them."""

    __slots__ = ("dirty",)

    def __init__(self, tracks: Iterable[Track] = (), dirty: bool = False) -> None:
        super().__init__(tracks)
        self.dirty = dirty

    def _set(self, tracks: list[Track]) -> None:
        """The tracker's own change (the rows were changed with it)."""
        super().__setitem__(slice(None), tracks)

    def _add(self, tr: Track) -> None:
        super().append(tr)


def _noting(name: str) -> Callable[..., Any]:
    method = getattr(list, name)

    def changed(self: _TrackList, *args: Any, **kwargs: Any) -> Any:
        self.dirty = True
        return method(self, *args, **kwargs)

    changed.__name__ = name
    return changed


for _name in (
    "append", "extend", "insert", "remove", "pop", "clear", "sort", "reverse", "__setitem__",
    "__delitem__", "__iadd__", "__imul__",
):  # fmt: skip
    setattr(_TrackList, _name, _noting(_name))
