"""Small parts of the core: the pose window handed to perception, the byte tap, the virtual loop."""

from __future__ import annotations

import asyncio
import itertools

import numpy as np
import pytest

from companion.autopilot.state import recent_poses
from companion.daemon.taps import TappedTransport
from companion.daemon.virtual_time import SimClock, VirtualTimeDeadlockError, run_virtual
from companion.types import PoseSample
from drivers.lms2xx.transport import memory_pair


def _pose(t: float, north: float = 0.0) -> PoseSample:
    z = np.zeros(3)
    return PoseSample(t, np.array([north, 0.0, -10.0]), z, 0.0, 0.0, 0.0)


def test_recent_poses_keeps_the_window_and_drops_same_time_duplicates() -> None:
    samples = [_pose(0.01 * i) for i in range(100)]
    samples.insert(50, _pose(samples[49].time_s, north=7.0))  # attitude + position at one instant
    out = recent_poses(samples, since_s=0.455)
    times = [p.time_s for p in out]
    assert times[0] <= 0.455 < times[1]  # one sample before the window, for interpolation
    assert all(b > a for a, b in itertools.pairwise(times))  # strictly increasing
    assert out[-1].time_s == samples[-1].time_s
    same = [p for p in out if p.time_s == samples[49].time_s]
    assert len(same) == 1 and same[0].position_ned_m[0] == 7.0  # the later sample wins
    assert recent_poses([], 1.0) == []


async def test_tapped_transport_reports_both_directions() -> None:
    host, device = memory_pair(garble_on_baud_mismatch=False)
    seen: list[tuple[str, bytes, float]] = []
    tapped = TappedTransport(host, lambda d, b, t: seen.append((d, b, t)), clock=lambda: 42.0)
    await tapped.open()
    await device.open()
    await tapped.write(b"\x02\x00ping")
    assert await device.read() == b"\x02\x00ping"
    device.write_nowait(b"pong")
    assert await tapped.read() == b"pong"
    assert seen == [("tx", b"\x02\x00ping", 42.0), ("rx", b"pong", 42.0)]
    assert tapped.baud == host.baud and tapped.is_open


def test_virtual_time_runs_sleeps_without_waiting() -> None:
    clock = SimClock(100.0)

    async def main() -> float:
        await asyncio.sleep(3600.0)
        await asyncio.wait_for(asyncio.sleep(1.0), timeout=5.0)
        return clock()

    assert run_virtual(main(), clock) == pytest.approx(3701.0)


def test_virtual_time_reports_a_deadlock() -> None:
    clock = SimClock()

    async def stuck() -> None:
        await asyncio.Event().wait()  # nothing will ever set it, and no timer is scheduled

    with pytest.raises(VirtualTimeDeadlockError):
        run_virtual(stuck(), clock)


def test_a_scan_the_pipeline_cannot_process_does_not_stop_the_service() -> None:
    from companion.autopilot.mavlink_link import PymavlinkLink
    from companion.autopilot.settings import LinkSettings
    from companion.config import config_from_mapping
    from companion.daemon.core import DaemonCore
    from companion.daemon.stages import build_stages
    from companion.recording.replay import _NullTransport
    from drivers.lms2xx.scan import Scan

    cfg = config_from_mapping({"scanner": [{"name": "front", "tcp": "127.0.0.1:1"}]})
    stages = build_stages(cfg)
    now = [1.0]
    link = PymavlinkLink(LinkSettings(), transport=_NullTransport(), clock=lambda: now[0],
                         run_timer=False)  # fmt: skip
    core = DaemonCore(pipeline=stages.pipeline, health=stages.health, link=link,
                      clock=lambda: now[0], geometry=stages.geometry)  # fmt: skip
    n = 181
    scan = Scan(np.full(n, 5.0), np.zeros(n, np.uint8), np.linspace(0, np.pi, n), "cm", 0x10, 0.99)
    assert core.on_scan("ghost", scan) is None  # perception knows no scanner "ghost"
    assert core.stats.errors == 1
    result = core.on_scan("front", scan)  # the next good scan is processed as usual
    assert result is not None and result.record["status"] == "unknown"  # no pose yet
    assert result.actions == [] or all(type(a).__name__ == "Announce" for a in result.actions)
