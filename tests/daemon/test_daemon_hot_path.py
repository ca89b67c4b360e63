"""The scan -> setpoint path: send first, record after; the recorder stays off the path."""

from __future__ import annotations

import io
import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from companion.autopilot.mavlink_link import PymavlinkLink
from companion.autopilot.settings import LinkSettings
from companion.config import config_from_mapping
from companion.daemon.core import DaemonCore
from companion.daemon.pipeline import Decision, ScanPipeline, _vec
from companion.daemon.policy import Accelerate
from companion.daemon.stages import build_stages
from companion.recording import Recorder, topics
from companion.recording.replay import _NullTransport
from companion.types import PoseSample
from drivers.lms2xx.scan import Scan

CFG = {"mode": "protect", "scanner": [{"name": "front", "tcp": "127.0.0.1:1"}]}


def _scan(received_s: float) -> Scan:
    n = 181
    return Scan(
        np.full(n, 5.0), np.zeros(n, np.uint8), np.linspace(0, np.pi, n), "cm", 0x10, received_s
    )


def _pose(t: float) -> PoseSample:
    return PoseSample(t, np.array([0.0, 0.0, -10.0]), np.array([1.0, 0.0, 0.0]), 0.0, 0.0, 0.0)


class OrderLink(PymavlinkLink):
    def __init__(self, clock: Any, log: list[str]) -> None:
        super().__init__(LinkSettings(), transport=_NullTransport(), clock=clock, run_timer=False)
        self.log = log

    def send_acceleration(self, accel_ned_m_s2: ArrayLike) -> bool:
        self.log.append("send")
        return True


class OrderRecorder(Recorder):
    def __init__(self, log: list[str]) -> None:
        super().__init__(io.BytesIO(), clock=lambda: 0.0)
        self.log = log

    def json_bytes(self, topic: str, payload: bytes, time_s: float) -> None:
        self.log.append(topic)  # every JSON message (decisions, poses) passes here
        super().json_bytes(topic, payload, time_s)

    def tick(self, now_s: float | None = None, *, idle: bool = False) -> None:
        self.log.append("tick idle" if idle else "tick")
        super().tick(now_s, idle=idle)


class CommandingPipeline(ScanPipeline):
    """The real pipeline, every decision made an acceleration command."""

    def decide(self, *a: Any, **k: Any) -> Decision:
        d = super().decide(*a, **k)
        d.actions = [Accelerate((1.0, 0.0, 0.0), k["now_s"] + 0.1)]
        d.command = "accel"
        return d


def _core(log: list[str]) -> tuple[DaemonCore, Any]:
    stages = build_stages(config_from_mapping(CFG))
    p = stages.pipeline
    pipeline = CommandingPipeline(perception=p.perception, solve=p.solve, policy=p.policy)
    now = [1.0]
    link = OrderLink(lambda: now[0], log)
    core = DaemonCore(
        pipeline=pipeline,
        health=stages.health,
        link=link,
        clock=lambda: now[0],
        geometry=stages.geometry,
        recorder=OrderRecorder(log),
    )
    return core, link


def test_the_setpoint_leaves_before_poses_and_decision_are_recorded() -> None:
    log: list[str] = []
    core, link = _core(log)
    link.session.poses.append(_pose(0.95))
    link.session.poses.append(_pose(0.98))
    result = core.on_scan("front", _scan(0.99))
    assert result is not None and result.record["command"] == "accel"
    sent = log.index("send")
    assert log[sent + 1 :] == [topics.POSES, topics.POSES, topics.DECISIONS, "tick idle"]
    assert all(entry not in (topics.POSES, topics.DECISIONS) for entry in log[:sent])


def test_only_new_poses_are_recorded_per_scan() -> None:
    log: list[str] = []
    core, link = _core(log)
    link.session.poses.append(_pose(0.95))
    core.on_scan("front", _scan(0.99))
    log.clear()
    core.on_scan("front", _scan(1.0))  # no new pose: none recorded again
    assert topics.POSES not in log and topics.DECISIONS in log
    link.session.poses.append(_pose(1.0))
    log.clear()
    core.on_scan("front", _scan(1.01))
    assert log.count(topics.POSES) == 1


def test_stage_clock_stamps_every_stage_in_order() -> None:
    log: list[str] = []
    core, _ = _core(log)
    ticks = iter(range(100))
    clock = lambda: float(next(ticks))  # noqa: E731
    core.stage_clock = clock
    core.pipeline.stage_clock = clock
    core.on_scan("front", _scan(0.99))
    st, ps = core.last_stages, core.pipeline.stages
    stamps = [st["entry"], ps.start_s, ps.perception_s, ps.solver_s, st["sent"], st["recorded"]]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
    assert st["end"] > st["recorded"]


def test_decide_then_record_is_on_scan() -> None:
    # Two identical pipelines, the same scans: the split path gives the very same records.
    a = build_stages(config_from_mapping(CFG)).pipeline
    b = build_stages(config_from_mapping(CFG)).pipeline
    poses = [_pose(0.9), _pose(0.95)]
    for i in range(3):
        kw: dict[str, Any] = {"now_s": 1.0 + i, "poses": poses, "healthy": True}
        one = a.on_scan("front", _scan(0.99 + i), **kw).record
        two = b.record(b.decide("front", _scan(0.99 + i), **kw))
        assert one == two


def test_vec_rounds_like_before() -> None:
    old = [round(float(c), 4) if math.isfinite(float(c)) else None for c in (1, 2.123456, np.nan)]
    assert _vec(np.array([1, 2.123456, np.nan]), 4) == old
    assert _vec(np.array([1, 2], dtype=np.int64), 4) == [1.0, 2.0]
    assert all(isinstance(x, float) for x in _vec(np.array([1, 2], dtype=np.int64)))
    assert _vec((0.1234567, float("inf"), -2.0)) == [0.123457, None, -2.0]


def test_tune_gc_freezes_and_raises_thresholds() -> None:
    import gc

    from companion.daemon.service import GC_THRESHOLDS, tune_gc

    before = gc.get_threshold()
    try:
        tune_gc()
        assert gc.get_threshold() == GC_THRESHOLDS
        assert gc.get_freeze_count() > 0
    finally:
        gc.unfreeze()  # this test process is not a service: put everything back
        gc.set_threshold(*before)
    assert gc.get_freeze_count() == 0
