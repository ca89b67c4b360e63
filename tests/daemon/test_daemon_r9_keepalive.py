"""The core syncs the PX4 keep-alive with the health once a scan, and again after acting only
when the scan cleared a processing error: the keep-alive ends each scan as the health says."""

from __future__ import annotations

from typing import Any

import numpy as np

from companion.autopilot.mavlink_link import PymavlinkLink
from companion.autopilot.settings import LinkSettings
from companion.config import config_from_mapping
from companion.daemon.core import DaemonCore
from companion.daemon.stages import build_stages
from companion.recording.replay import _NullTransport
from drivers.lms2xx.scan import Scan


class _Link(PymavlinkLink):
    def __init__(self, clock: Any) -> None:
        super().__init__(LinkSettings(), transport=_NullTransport(), clock=clock, run_timer=False)
        self.keepalive_calls: list[bool] = []

    def set_keepalive(self, enabled: bool) -> None:
        self.keepalive_calls.append(enabled)
        super().set_keepalive(enabled)


def _scan(received_s: float) -> Scan:
    n = 181
    return Scan(
        np.full(n, 5.0), np.zeros(n, np.uint8), np.linspace(0, np.pi, n), "cm", 0x10, received_s
    )


def _core() -> tuple[DaemonCore, _Link, list[float]]:
    cfg = config_from_mapping({"mode": "protect", "scanner": [{"name": "front", "tcp": "x:1"}]})
    stages = build_stages(cfg)
    now = [1.0]
    link = _Link(lambda: now[0])
    core = DaemonCore(
        pipeline=stages.pipeline,
        health=stages.health,
        link=link,
        clock=lambda: now[0],
        geometry=stages.geometry,
    )
    # every input fresh: the supervisor alone would say healthy
    core.health._lost.clear()
    core.health.update = lambda *a, **k: []  # type: ignore[method-assign]
    return core, link, now


def _boom(*_a: object, **_k: object) -> Any:
    raise FloatingPointError("odd data")


def test_a_scan_that_recovers_turns_the_keepalive_on_at_once() -> None:
    core, link, now = _core()
    assert core.on_scan("front", _scan(0.99)) is not None
    assert link.keepalive_enabled is True
    good = core.pipeline.perception.process_scan
    core.pipeline.perception.process_scan = _boom  # type: ignore[method-assign]
    now[0] = 1.02
    assert core.on_scan("front", _scan(1.01)) is None
    assert link.keepalive_enabled is False  # a processing error: no keep-alive
    core.pipeline.perception.process_scan = good  # type: ignore[method-assign]
    now[0] = 1.04
    assert core.on_scan("front", _scan(1.03)) is not None
    # on again by the end of the scan that recovered, not only at the next tick or scan
    assert link.keepalive_enabled is True
    assert link.keepalive_calls == [False, True, False, True]


def test_steady_scans_do_not_touch_the_keepalive() -> None:
    core, link, now = _core()
    for i in range(5):
        now[0] = 1.0 + 0.02 * i
        assert core.on_scan("front", _scan(now[0] - 0.01)) is not None
    assert link.keepalive_calls == [False, True]
    core.pipeline.policy.mode = "monitor"
    now[0] = 2.0
    assert core.on_scan("front", _scan(1.99)) is not None
    assert link.keepalive_enabled is False
