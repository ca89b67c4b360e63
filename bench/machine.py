"""How fast this machine runs Python right now, printed with the figures that depend on it.

This VM's speed moves by up to 2x within minutes (measured: the same replay 46x in one phase,
87-92x in another), and the replay and sim --fast figures move with it; a figure is read
against the reference printed beside it."""

from __future__ import annotations

import time


class _Point:
    __slots__ = ("x", "y")

    def __init__(self, x: float, y: float) -> None:
        self.x, self.y = x, y


def _step(p: _Point, k: float) -> _Point:
    return _Point(p.x * 0.5 + k, p.y - p.x * 0.25)


def reference_ms() -> float:
    """The CPU time of a fixed pure-Python workload (calls, attribute reads, small objects,
    float arithmetic: what the replay's time is mostly made of), best of five, in ms."""
    best = float("inf")
    for _ in range(5):
        t0 = time.process_time()
        p = _Point(1.0, 2.0)
        for i in range(100_000):
            p = _step(p, float(i & 7))
        best = min(best, time.process_time() - t0)
    return 1e3 * best


def stolen() -> tuple[int, int]:
    """(steal, all) jiffies of every CPU so far (Linux /proc/stat; (0, 0) elsewhere)."""
    try:
        with open("/proc/stat") as f:
            fields = [int(x) for x in f.readline().split()[1:]]
    except (OSError, ValueError):
        return 0, 0
    return (fields[7] if len(fields) > 7 else 0), sum(fields[:8])


def machine_line(when: str, since: tuple[int, int] | None = None) -> str:
    """One line: the reference workload's time now, and the share of CPU time the hypervisor
    took since ``since`` (a :func:`stolen` reading)."""
    line = f"machine ({when}): reference Python workload {reference_ms():.1f} ms of CPU"
    now = stolen()
    if since is not None and now[1] > since[1]:
        share = 100 * (now[0] - since[0]) / (now[1] - since[1])
        line += f"; CPU time stolen by the hypervisor since the start {share:.1f} %"
    return line
