"""An asyncio event loop on simulated time, for ``sim --fast``.

The loop's ``time()`` is a :class:`SimClock`; when no callback is ready, instead of blocking until
the next timer the selector moves the clock forward to it. ``asyncio.sleep``, ``wait_for`` and
every injected ``sleep``/``clock`` of the drivers then run in simulated time, as fast as the CPU
allows, with unchanged code. Real file descriptors are still polled (without waiting), so the
loop's own self-pipe works; nothing here may wait on a real socket for data, and a loop with no
timer and nothing ready is a deadlock (reported, not hung).
"""

from __future__ import annotations

import asyncio
import selectors
from collections.abc import Mapping
from typing import Any

CLOCK_RESOLUTION_S = 1e-9
"""Simulated time moves in whole nanoseconds: the resolution of a recording's timestamps."""


class SimClock:
    """Simulated seconds; callable, so it can be injected wherever a ``clock`` is wanted.

    The time is always a whole number of nanoseconds (the nearest double to it): a recording
    stores times in nanoseconds, and a stamp like 0.56 + 0.005 = 0.5650000000000001 that the
    recording can only give back as 0.565 would let replay decide differently at a threshold
    the live run met exactly (a track confirmed one scan later).
    """

    def __init__(self, start_s: float = 0.0) -> None:
        self.now_s = round(start_s, 9)

    def __call__(self) -> float:
        return self.now_s

    def advance(self, dt_s: float) -> None:
        if dt_s > 0:
            self.now_s = round(self.now_s + dt_s, 9)


class VirtualTimeDeadlockError(RuntimeError):
    """Every task waits and no timer is scheduled: simulated time cannot move on."""


class _VirtualSelector(selectors.BaseSelector):
    def __init__(self, clock: SimClock) -> None:
        self._real = selectors.DefaultSelector()
        self._clock = clock

    def register(self, fileobj: Any, events: int, data: Any = None) -> selectors.SelectorKey:
        return self._real.register(fileobj, events, data)

    def unregister(self, fileobj: Any) -> selectors.SelectorKey:
        return self._real.unregister(fileobj)

    def modify(self, fileobj: Any, events: int, data: Any = None) -> selectors.SelectorKey:
        return self._real.modify(fileobj, events, data)

    def select(self, timeout: float | None = None) -> list[tuple[selectors.SelectorKey, int]]:
        if timeout == 0:
            # callbacks are ready and run now anyway: real descriptors (the loop's self-pipe, a
            # thread's result) are looked at before simulated time next moves, one system call
            # fewer per turn of the loop
            return []
        ready = self._real.select(0)
        if ready:
            return ready
        if timeout is None:
            raise VirtualTimeDeadlockError(
                "simulated time is stuck: every task waits and no timer is scheduled"
            )
        self._clock.advance(timeout)
        return []

    def get_map(self) -> Mapping[Any, selectors.SelectorKey]:
        return self._real.get_map()

    def close(self) -> None:
        self._real.close()


class VirtualTimeLoop(asyncio.SelectorEventLoop):
    """A selector event loop whose time is ``clock``'s (see the module docstring)."""

    def __init__(self, clock: SimClock) -> None:
        super().__init__(selector=_VirtualSelector(clock))
        self.sim_clock = clock
        self._clock_resolution = CLOCK_RESOLUTION_S  # timers within a nanosecond are due

    def time(self) -> float:
        return self.sim_clock.now_s


def run_virtual(main: Any, clock: SimClock) -> Any:
    """``asyncio.run`` for a coroutine on a :class:`VirtualTimeLoop`."""
    loop = VirtualTimeLoop(clock)
    try:
        asyncio.set_event_loop(loop)
        return loop.run_until_complete(main)
    finally:
        try:
            pending = asyncio.all_tasks(loop)
            for task in pending:
                task.cancel()
            if pending:
                loop.run_until_complete(asyncio.gather(*pending, return_exceptions=True))
            loop.run_until_complete(loop.shutdown_asyncgens())
        finally:
            asyncio.set_event_loop(None)
            loop.close()
