"""What the link knows about the vehicle: the latest state and a pose history.

Every time here is on the companion's clock (monotonic, or simulated in --fast runs): when the
message arrived, or, for telemetry held back on the way, the time it would have arrived at on
time (the session maps the autopilot's time_boot_ms onto our clock: telemetry_time.py).
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from itertools import islice
from operator import attrgetter
from typing import NoReturn

import numpy as np
from numpy.typing import NDArray

from companion.autopilot.modes import AutopilotKind, FlightMode
from companion.types import PoseSample


@dataclass(frozen=True, slots=True)
class VehicleState:
    """The autopilot as its last HEARTBEAT (and telemetry) showed it.

    ``heartbeat_s`` is when that heartbeat arrived; ``age_s(now_s)`` how old it is. ``pose`` is the
    latest PoseSample (None until both LOCAL_POSITION_NED and ATTITUDE have arrived).
    """

    system_id: int
    component_id: int
    kind: AutopilotKind
    mode: FlightMode
    armed: bool
    system_status: int
    heartbeat_s: float
    pose: PoseSample | None = None

    def age_s(self, now_s: float) -> float:
        return now_s - self.heartbeat_s

    @property
    def mode_name(self) -> str:
        return self.mode.name


class PoseHistory:
    """A ring buffer of PoseSample, in arrival order, that can be interpolated at any time.

    Perception asks for the pose at a beam's time: linear interpolation of position and velocity,
    shortest-arc interpolation of each Euler angle. Outside the held span the nearest sample is
    returned (no extrapolation), and None when empty or further than ``max_gap_s`` from any
    sample, so stale attitude cannot silently rotate a scan.
    """

    def __init__(self, capacity: int = 512) -> None:
        if capacity < 2:
            raise ValueError(f"pose history capacity must be >= 2, got {capacity}")
        self._capacity = capacity
        self._samples: deque[PoseSample] = deque(maxlen=capacity)
        # For :meth:`recent` the same-time duplicates are dropped as the samples arrive.
        # ``_distinct`` is what :func:`recent_poses` makes of every sample accepted so far (the
        # part older than the held samples is cut off now and then); ``_slots`` holds each held
        # sample's entry in it, counted from the first sample ever (``_distinct_base`` is the
        # count of ``_distinct[0]``). recent_poses' loop only ever looks at its last entry, so
        # recent_poses of the held samples from any one on is ``_distinct`` from its slot.
        self._distinct: list[PoseSample] = []
        self._distinct_base = 0  # the slot of _distinct[0]
        # ``_times[i]`` is ``_distinct[i].time_s`` (the same object): :meth:`recent` bisects
        # the times themselves, not the samples through a key (a compare of two floats a
        # step, no attribute lookup); ``_start_slot`` is the slot of the window it last
        # handed out, where the next one (of a later scan) usually starts too.
        self._times: list[float] = []
        self._start_slot = 0
        self._slots: deque[int] = deque(maxlen=capacity)
        # ``_rows[i]`` is ``_distinct[i]`` as a row (:data:`POSE_ROW_COLUMNS`) for i below
        # ``_rows_ok``, so a window's rows are one slice (perception reads those, not the
        # objects). Rows are made when a window is asked for, not as the samples arrive: a
        # sample superseded by one of the same time before then (half of them on a simulated
        # clock) is never converted. Room for twice what is held, grown by doubling.
        self._rows = np.empty((2 * capacity + 2, POSE_ROW_WIDTH))
        self._rows_ok = 0
        # Samples accepted so far; while fewer than ``_unsorted_until``, a NaN time may be
        # held (and around it samples out of order: the one after it is compared with it, so
        # never dropped): then :meth:`recent` bisects the held samples themselves, else
        # ``_distinct`` (a list, cheaper to bisect than the deque).
        self._count = 0
        self._unsorted_until = 0

    def __len__(self) -> int:
        return len(self._samples)

    def append(self, sample: PoseSample) -> None:
        t = sample.time_s
        # The last sample accepted is both the last held and the last distinct one, its time
        # ``_times[-1]`` (held samples are never all cut from ``_distinct``).
        times = self._times
        # Out-of-order samples (a late UDP datagram) would break bisection: drop them.
        if times and t < times[-1]:
            return
        self._count += 1
        if t != t:  # (NaN)
            self._unsorted_until = self._count + self._capacity  # held until then
        self._samples.append(sample)
        distinct = self._distinct
        n = len(distinct)
        if n and t <= times[-1]:  # recent_poses' test, as it runs
            distinct[-1] = sample
            times[-1] = t
            if self._rows_ok == n:
                self._rows_ok = n - 1  # (that row is made again)
        else:
            distinct.append(sample)
            times.append(t)
            n += 1
        slots = self._slots
        base = self._distinct_base
        slots.append(base + n - 1)
        drop = slots[0] - base  # entries before the oldest held sample's slot
        if drop > len(slots):  # (now and then: the cut copies what is left)
            del distinct[:drop]
            del times[:drop]
            ok = self._rows_ok
            rows = self._rows
            if ok > drop:
                rows[: ok - drop] = rows[drop:ok]  # (numpy copies overlapping slices safely)
            self._rows_ok = max(ok - drop, 0)
            self._distinct_base += drop

    def made_row(self, sample: PoseSample, row: NDArray[np.float64]) -> None:
        """``row`` is :func:`pose_row` of ``sample``, just appended (the caller's word: replay
        has the row each recorded sample was decoded from): kept as its row, so :meth:`recent`
        need not make it. Only when the sample is the last distinct entry and every row before
        it is made (as :meth:`recent` leaves them); else nothing: made when asked for."""
        distinct = self._distinct
        n = len(distinct)
        if not n or distinct[-1] is not sample or self._rows_ok != n - 1:
            return
        rows = self._rows
        if n > rows.shape[0]:  # (_room's test, without its call: every recorded sample)
            rows = self._room(n)
        rows[n - 1] = row
        self._rows_ok = n

    def _room(self, n: int) -> NDArray[np.float64]:
        """The rows array, grown to hold ``n`` rows (doubled: the cut in append keeps
        _distinct within 2 capacities)."""
        rows = self._rows
        if n > rows.shape[0]:
            rows = self._rows = np.concatenate((rows, np.empty_like(rows)))
        return rows

    def latest(self) -> PoseSample | None:
        return self._samples[-1] if self._samples else None

    def samples(self) -> list[PoseSample]:
        return list(self._samples)

    def recent(self, since_s: float) -> PoseWindow:
        """:func:`recent_poses` of the held samples, with their rows (one bisection and two
        slices: the duplicates were dropped as the samples arrived; the rows not yet made are
        made now). The window's rows are its own copy."""
        s = self._samples
        if not s:
            return pose_window(())
        a = self._window_start(since_s)
        distinct = self._distinct
        n = len(distinct)
        rows = self._rows
        if self._rows_ok < n:
            rows = self._room(n)
            for j in range(self._rows_ok, n):
                rows[j] = pose_row(distinct[j])
            self._rows_ok = n
        w = PoseWindow(distinct[a:])
        # (a copy, a few dozen rows: the last row is made again when a sample of the same
        # time supersedes it, and a window handed out must keep what it was given)
        w.rows = rows[a:n].copy()
        return w

    def recent_without_rows(self, since_s: float) -> PoseWindow:
        """:meth:`recent`'s samples, without their rows (none made: for a reader that does not
        interpolate them, such as replay's parent process when perception runs in another)."""
        if not self._samples:
            return pose_window(())
        return PoseWindow(self._distinct[self._window_start(since_s) :])

    def _window_start(self, since_s: float) -> int:
        """The index in ``_distinct`` of :meth:`recent`'s first sample (noted for the next)."""
        s = self._samples
        base = self._distinct_base
        if self._count >= self._unsorted_until:
            # The held samples are sorted and their stamps distinct in ``_distinct`` from the
            # oldest's slot on: the last before since_s is the entry before the first entry
            # not before it (or the first). The same entry as the bisection below finds.
            h0 = self._slots[0] - base
            times = self._times
            # The last window's start, when still held and before since_s, is a lower bound
            # of that first entry not before it (the times from h0 on are sorted): the
            # bisection from there finds the same entry in a few steps.
            lo = self._start_slot - base
            if lo <= h0 or lo >= len(times) or not times[lo] < since_s:
                lo = h0
            a = max(bisect.bisect_left(times, since_s, lo=lo) - 1, h0)
        else:
            i = bisect.bisect_left(s, since_s, key=_time_s)
            a = self._slots[max(0, i - 1)] - base
        self._start_slot = base + a
        return a

    def at(self, time_s: float, max_gap_s: float = 0.5) -> PoseSample | None:
        """The pose at ``time_s`` (see the class docstring)."""
        s = self._samples
        if not s:
            return None
        if time_s <= s[0].time_s:
            return s[0] if s[0].time_s - time_s <= max_gap_s else None
        if time_s >= s[-1].time_s:
            return s[-1] if time_s - s[-1].time_s <= max_gap_s else None
        lo, hi = 0, len(s) - 1
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if s[mid].time_s <= time_s:
                lo = mid
            else:
                hi = mid
        a, b = s[lo], s[hi]
        if min(time_s - a.time_s, b.time_s - time_s) > max_gap_s:
            return None
        return interpolate_pose(a, b, time_s)


_time_s = attrgetter("time_s")

# A pose as a row of floats, as perception computes with them (perception.geometry.pose_rows
# lays its rows out the same way): time (companion clock, s), position NED (m), velocity NED
# (m/s), roll, pitch, yaw (rad).
POSE_ROW_COLUMNS = (
    "time_s", "north_m", "east_m", "down_m", "vn_m_s", "ve_m_s", "vd_m_s",
    "roll_rad", "pitch_rad", "yaw_rad",
)  # fmt: skip
POSE_ROW_WIDTH = len(POSE_ROW_COLUMNS)


def pose_row(s: PoseSample) -> tuple[float, ...]:
    """One sample's row (:data:`POSE_ROW_COLUMNS`), each value as float() makes it."""
    p, v = s.position_ned_m, s.velocity_ned_m_s
    # (an array's tolist() gives Python floats at once; unpacking it gives numpy scalars)
    return (
        float(s.time_s),
        *(p.tolist() if isinstance(p, np.ndarray) else p),
        *(v.tolist() if isinstance(v, np.ndarray) else v),
        float(s.roll_rad),
        float(s.pitch_rad),
        float(s.yaw_rad),
    )


class PoseWindow(list[PoseSample]):
    """A time-sorted run of pose samples (as :meth:`PoseHistory.recent` gives it) that also
    carries them as ``rows``: an (n, :data:`POSE_ROW_WIDTH`) float64 array, row i sample i's
    :func:`pose_row`. Perception interpolates the rows instead of reading n objects every scan;
    any other sequence of samples works as before (converted when used). The list the history
    used to return, read-only (its methods that would change it raise TypeError: the rows
    would no longer be its samples'), the rows this window's own copy."""

    __slots__ = ("rows",)
    rows: NDArray[np.float64]

    def _read_only(self, *args: object, **kwargs: object) -> NoReturn:
        raise TypeError("a PoseWindow is read-only (its rows are its samples'): copy it first")

    __setitem__ = __delitem__ = __iadd__ = __imul__ = _read_only  # type: ignore[assignment]
    append = extend = insert = pop = remove = clear = sort = reverse = _read_only  # type: ignore[assignment]

    def __reduce__(self) -> tuple[type[list[PoseSample]], tuple[list[PoseSample]]]:
        return (list, (list(self),))  # (copies and pickles are plain lists of the samples)

    def __repr__(self) -> str:
        return f"PoseWindow({list(self)!r})"


def pose_window(samples: Sequence[PoseSample]) -> PoseWindow:
    """``samples`` (time-sorted, as :func:`recent_poses` returns them) as a :class:`PoseWindow`:
    its rows made here, once."""
    rows = np.empty((len(samples), POSE_ROW_WIDTH))
    for i, s in enumerate(samples):
        rows[i] = pose_row(s)
    w = PoseWindow(samples)
    w.rows = rows
    return w


def recent_poses(samples: Sequence[PoseSample], since_s: float) -> list[PoseSample]:
    """The time-sorted ``samples`` from the last one before ``since_s`` on.

    Of several samples with the same time (position and attitude handled at one instant, as on
    a simulated clock) only the last is kept: it supersedes the others, and interpolation wants
    strictly increasing times.
    """
    i = bisect.bisect_left(samples, since_s, key=_time_s)
    # the tail from i - 1 on, taken from the end (a deque's cheap side) in one C pass
    window = list(islice(reversed(samples), len(samples) - max(0, i - 1)))
    window.reverse()
    out: list[PoseSample] = []
    for s in window:
        if out and s.time_s <= out[-1].time_s:
            out[-1] = s
        else:
            out.append(s)
    return out


def interpolate_pose(a: PoseSample, b: PoseSample, time_s: float) -> PoseSample:
    """Linear interpolation between two samples (angles along the shorter arc)."""
    span = b.time_s - a.time_s
    f = 0.0 if span <= 0.0 else min(max((time_s - a.time_s) / span, 0.0), 1.0)

    def angle(x: float, y: float) -> float:
        d = math.remainder(y - x, 2.0 * math.pi)
        return math.remainder(x + f * d, 2.0 * math.pi)

    return PoseSample(
        time_s=time_s,
        position_ned_m=a.position_ned_m + f * (b.position_ned_m - a.position_ned_m),
        velocity_ned_m_s=a.velocity_ned_m_s + f * (b.velocity_ned_m_s - a.velocity_ned_m_s),
        roll_rad=angle(a.roll_rad, b.roll_rad),
        pitch_rad=angle(a.pitch_rad, b.pitch_rad),
        yaw_rad=angle(a.yaw_rad, b.yaw_rad),
    )


def pose_from_telemetry(
    time_s: float,
    position_ned_m: tuple[float, float, float],
    velocity_ned_m_s: tuple[float, float, float],
    roll_rad: float,
    pitch_rad: float,
    yaw_rad: float,
) -> PoseSample:
    return PoseSample(
        time_s=time_s,
        position_ned_m=np.array(position_ned_m, dtype=np.float64),
        velocity_ned_m_s=np.array(velocity_ned_m_s, dtype=np.float64),
        roll_rad=float(roll_rad),
        pitch_rad=float(pitch_rad),
        yaw_rad=float(yaw_rad),
    )
