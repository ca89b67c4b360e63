"""Safety rules of the daemon's core and policy, on explicit times (no sockets, no sim).

Each test pins one review finding: health loss cancels the link's command at once (1), a
pipeline error is a health problem (2, 5), SP_ENABLE=0 mid-avoidance hands back (3), a recording
failure never stops protection (4, 14), the PX4 keep-alive follows mode and health (7), the
pilot wins for the rest of a threat (9), inputs never seen are reported (10), and replay compares
pose_s/problems/engaged (11d).
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion.autopilot.mavlink_link import PymavlinkLink
from companion.autopilot.settings import LinkSettings
from companion.autopilot.statustext import Severity
from companion.config import config_from_mapping
from companion.daemon.core import (
    PROCESSING_ERROR,
    RECORDING_STOPPED_TEXT,
    DaemonCore,
    SafeRecorder,
)
from companion.daemon.health import HealthLimits, HealthSupervisor
from companion.daemon.pipeline import comparable
from companion.daemon.policy import (
    NO_THREAT,
    Accelerate,
    CommandPolicy,
    RequestHandBack,
    RequestTakeover,
    Verdict,
)
from companion.daemon.stages import build_stages
from companion.errors import RecordingError
from companion.recording import Recorder, read_recording, topics
from companion.recording.replay import _NullTransport
from drivers.lms2xx.scan import Scan

from .conftest import MakeRecordings  # type: ignore[import-not-found]

THREAT = Verdict(threat=True, feasible=True, accel_ned_m_s2=(0.0, 3.0, 0.0), reason="ball")


class SpyLink(PymavlinkLink):
    """The real pymavlink link on a null transport, noting what the core asks of it."""

    def __init__(self, clock: Any) -> None:
        super().__init__(LinkSettings(), transport=_NullTransport(), clock=clock, run_timer=False)
        self.cancels = 0
        self.texts: list[str] = []
        self.keepalive_calls: list[bool] = []

    def cancel_command(self) -> None:
        self.cancels += 1
        super().cancel_command()

    def status_text(self, text: str, severity: Severity = Severity.INFO) -> None:
        self.texts.append(text)
        super().status_text(text, severity)

    def set_keepalive(self, enabled: bool) -> None:
        self.keepalive_calls.append(enabled)
        super().set_keepalive(enabled)


class Harness:
    def __init__(self, *, mode: str = "protect", recorder: Recorder | None = None) -> None:
        cfg = config_from_mapping(
            {"mode": mode, "scanner": [{"name": "front", "tcp": "127.0.0.1:1"}]}
        )
        self.config = cfg
        self.stages = build_stages(cfg)
        self.now = 1.0
        self.link = SpyLink(lambda: self.now)
        self.core = DaemonCore(
            pipeline=self.stages.pipeline,
            health=self.stages.health,
            link=self.link,
            clock=lambda: self.now,
            geometry=self.stages.geometry,
            recorder=recorder,
        )


def _scan(received_s: float) -> Scan:
    n = 181
    return Scan(
        np.full(n, 5.0), np.zeros(n, np.uint8), np.linspace(0, np.pi, n), "cm", 0x10, received_s
    )


def _boom(*_a: object, **_k: object) -> Any:
    raise FloatingPointError("odd data")


# -- 1: health loss reaches the link ---------------------------------------------------------------
def test_health_loss_found_by_the_tick_cancels_the_command() -> None:
    h = Harness()
    h.core.last_scan_s["front"] = 1.0
    h.core.tick()  # the scan is fresh: first sighting, nothing to say
    assert h.link.cancels == 0
    h.now = 1.4  # older than stale_after_s, and no scan arrived: only the tick can notice
    h.core.tick()
    assert h.link.cancels == 1
    assert any(t.startswith("SP: stale scans front") for t in h.link.texts)


# -- 2 and 5: a pipeline error is a health problem ---------------------------------------------
def test_a_pipeline_error_cancels_announces_once_and_recovers(tmp_path: Path) -> None:
    path = tmp_path / "err.mcap"
    h = Harness(recorder=Recorder(path, clock=lambda: 0.0))
    good = h.core.pipeline.perception.process_scan
    h.core.pipeline.perception.process_scan = _boom  # type: ignore[method-assign]
    assert h.core.on_scan("front", _scan(0.99)) is None
    first = h.link.cancels
    assert first >= 1
    h.now = 1.02
    assert h.core.on_scan("front", _scan(1.01)) is None
    assert h.link.cancels > first  # every failed scan drops the command at once
    assert h.link.texts.count(f"SP: {PROCESSING_ERROR}") == 1  # one STATUSTEXT, not a flood
    assert not h.core.ok and PROCESSING_ERROR in h.core.problems
    assert PROCESSING_ERROR in h.core.status_line()
    h.core.pipeline.perception.process_scan = good  # type: ignore[method-assign]
    h.now = 1.04
    assert h.core.on_scan("front", _scan(1.03)) is not None
    assert h.core.processing_error is None
    assert f"SP: {PROCESSING_ERROR}: recovered" in h.link.texts
    assert h.core.recorder is not None
    h.core.recorder.close()
    events = [m.json() for m in read_recording(path).topic(topics.EVENTS)]
    errors = [e for e in events if e["kind"] == "pipeline_error"]
    # what replay needs to process those scans too: the scan's stamp and its number
    assert [(e["scan_s"], e["seq"]) for e in errors] == [(0.99, 1), (1.01, 2)]
    decisions = [m.json() for m in read_recording(path).topic(topics.DECISIONS)]
    assert [d["seq"] for d in decisions] == [3]


# -- 3: SP_ENABLE = 0 mid-avoidance --------------------------------------------------------------
def test_monitor_while_engaged_hands_back() -> None:
    p = CommandPolicy(mode="protect")
    p.step(THREAT, now_s=0.0, healthy=True, link_commanding=False)
    assert p.engaged
    p.mode = "monitor"  # what SP_ENABLE = 0 does
    acts, cmd = p.step(THREAT, now_s=0.1, healthy=True, link_commanding=True)
    assert [a for a in acts if isinstance(a, RequestHandBack)] == [RequestHandBack("SP disabled")]
    assert cmd == "hand_back" and not p.engaged
    acts, cmd = p.step(THREAT, now_s=0.2, healthy=True, link_commanding=False)
    assert cmd == "none" and not any(isinstance(a, RequestHandBack | Accelerate) for a in acts)


def test_monitor_while_engaged_and_unhealthy_hands_back_too() -> None:
    p = CommandPolicy(mode="protect")
    p.step(THREAT, now_s=0.0, healthy=True, link_commanding=False)
    p.mode = "monitor"
    acts, _ = p.step(THREAT, now_s=0.1, healthy=False, link_commanding=True)
    assert any(isinstance(a, RequestHandBack) for a in acts) and not p.engaged


def test_sp_enable_parameter_reaches_the_policy_and_the_keepalive() -> None:
    from companion.daemon.stages import bind_parameters

    h = Harness()
    bind_parameters(h.link.parameters, h.stages, h.config)
    assert h.link.parameters["SP_ENABLE"] == 1.0
    h.core.pipeline.policy.engaged = True
    assert h.link.parameters.set("SP_ENABLE", 0.0) is None
    assert h.core.pipeline.policy.mode == "monitor"
    h.core.tick()
    assert h.link.keepalive_enabled is False


# -- 9: the pilot wins for the rest of the threat -------------------------------------------------
def test_pilot_mode_change_mid_threat_drops_engagement_and_records_none() -> None:
    p = CommandPolicy(mode="protect")
    p.step(THREAT, now_s=0.0, healthy=True, link_commanding=False)
    p.step(THREAT, now_s=0.1, healthy=True, link_commanding=True)
    # the pilot switched modes: the link let go while the threat lasts
    for t in (0.2, 0.5, 1.5, 3.0):
        acts, cmd = p.step(THREAT, now_s=t, healthy=True, link_commanding=False)
        assert cmd == "none" and not p.engaged
        assert not any(isinstance(a, RequestTakeover | Accelerate) for a in acts)
    # that threat cleared; a new one is handled again
    p.step(NO_THREAT, now_s=4.0, healthy=True, link_commanding=False)
    acts, cmd = p.step(THREAT, now_s=4.1, healthy=True, link_commanding=False)
    assert cmd == "accel" and any(isinstance(a, RequestTakeover) for a in acts)


def test_a_pilot_who_takes_over_while_the_inputs_are_stale_keeps_the_vehicle() -> None:
    # A review finding: the unhealthy branch dropped the engagement but forgot the pilot, so when
    # the data came back with the threat still there, the policy asked for control again.
    p = CommandPolicy(mode="protect")
    p.step(THREAT, now_s=0.0, healthy=True, link_commanding=False)
    p.step(THREAT, now_s=0.1, healthy=True, link_commanding=True)
    assert p.engaged
    p.step(THREAT, now_s=0.2, healthy=False, link_commanding=True, problems=("stale attitude",))
    # the pilot switches modes while the service is blind
    acts, cmd = p.step(THREAT, now_s=0.4, healthy=False, link_commanding=False)
    assert cmd == "none" and not p.engaged and p.yielded
    # the data returns, the threat is still there: the pilot keeps the vehicle
    for t in (0.6, 1.0, 2.0, 6.0, 9.0):
        acts, cmd = p.step(THREAT, now_s=t, healthy=True, link_commanding=False)
        assert cmd == "none" and not p.engaged, t
        assert not any(isinstance(a, RequestTakeover | Accelerate) for a in acts)
    # blind again, then that threat seen cleared: a new threat is handled again
    p.step(THREAT, now_s=9.5, healthy=False, link_commanding=False)
    assert p.yielded  # not cleared by a scan that could not see
    p.step(NO_THREAT, now_s=10.0, healthy=True, link_commanding=False)
    acts, cmd = p.step(THREAT, now_s=10.1, healthy=True, link_commanding=False)
    assert cmd == "accel" and any(isinstance(a, RequestTakeover) for a in acts)


def test_blind_without_being_engaged_yields_nothing() -> None:
    p = CommandPolicy(mode="protect")
    p.step(THREAT, now_s=0.0, healthy=False, link_commanding=False)
    assert not p.yielded
    acts, cmd = p.step(THREAT, now_s=0.1, healthy=True, link_commanding=False)
    assert cmd == "accel" and any(isinstance(a, RequestTakeover) for a in acts)


# -- 7: the keep-alive --------------------------------------------------------------------------
def test_keepalive_is_off_while_unhealthy_and_in_monitor_mode() -> None:
    h = Harness()
    assert h.link.keepalive_enabled is False  # nothing seen yet: not healthy
    assert h.link.keepalive_calls == [False]
    m = Harness(mode="monitor")
    m.core.tick()
    assert m.link.keepalive_enabled is False
    h.core.pipeline.perception.process_scan = _boom  # type: ignore[method-assign]
    h.core.on_scan("front", _scan(0.99))
    assert h.link.keepalive_enabled is False


def test_keepalive_turns_on_only_in_protect_mode_when_healthy() -> None:
    h = Harness()
    # pretend every input is fresh: the supervisor alone decides health
    h.core.health._lost.clear()
    h.core.health.update = lambda *a, **k: []  # type: ignore[method-assign]
    h.core.tick()
    assert h.link.keepalive_enabled is True
    h.core.pipeline.policy.mode = "monitor"
    h.core.tick()
    assert h.link.keepalive_enabled is False
    h.core.pipeline.policy.mode = "protect"
    h.core.tick()
    assert h.link.keepalive_enabled is True
    h.core.shutdown()
    assert h.link.keepalive_enabled is False


# -- 10: inputs never seen ----------------------------------------------------------------------
def test_inputs_never_seen_are_reported_once_after_the_grace_period() -> None:
    hs = HealthSupervisor(HealthLimits(), scanners=("front",), encoder=False)
    times: dict[str, Any] = {"scans_s": {"front": None}, "attitude_s": None, "heartbeat_s": None}
    assert hs.update(0.0, **times) == []
    assert hs.update(4.9, **times) == []  # still in the grace period
    ev = hs.update(5.0, **times)
    assert {e.input for e in ev} == {"scan:front", "attitude", "heartbeat"}
    assert all(e.lost and "none since start" in e.text and len(e.text) <= 50 for e in ev)
    assert hs.update(6.0, **times) == []  # once each
    ev = hs.update(7.0, scans_s={"front": 7.0}, attitude_s=None, heartbeat_s=None)
    assert [(e.input, e.lost) for e in ev] == [("scan:front", False)]  # it showed up


def test_never_seen_reaches_the_link_as_statustext() -> None:
    h = Harness()
    h.core.tick()
    h.now = 7.0
    h.core.tick()
    assert any("stale scans front (none since start)" in t for t in h.link.texts)
    assert any("lost heartbeat (none since start)" in t for t in h.link.texts)


# -- 4 and 14: recording failures ----------------------------------------------------------------
class FailingFile(io.BytesIO):
    """A disk that fills up after ``room`` bytes."""

    def __init__(self, room: int) -> None:
        super().__init__()
        self.room = room
        self.fail = False

    def write(self, data: Any) -> int:
        if self.fail or self.tell() + len(data) > self.room:
            raise OSError(28, "No space left on device")
        return super().write(data)


def test_a_full_disk_mid_flight_stops_the_recording_not_the_protection() -> None:
    disk = FailingFile(room=10**9)
    rec = Recorder(disk, clock=lambda: 1.0, chunk_size_bytes=256, flush_interval_s=0.0)
    h = Harness(recorder=rec)
    disk.fail = True
    for i in range(5):
        h.now = 1.0 + 0.02 * i
        h.core.last_scan_s["front"] = h.now
        assert h.core.on_scan("front", _scan(h.now)) is not None  # every scan still decided
        h.core.tick()
    assert h.core.recorder is not None and not h.core.recorder.active
    assert h.link.texts.count(RECORDING_STOPPED_TEXT) == 1
    assert h.core.stats.scans == 5
    h.core.recorder.close()  # already failed: a no-op, never raises


def test_a_recording_that_fails_to_close_does_not_raise() -> None:
    disk = FailingFile(room=10**9)
    safe = SafeRecorder(Recorder(disk, clock=lambda: 0.0))
    safe.json(topics.EVENTS, {"time_s": 0.0, "kind": "x", "text": "y"}, 0.0)
    disk.fail = True
    safe.close()
    assert not safe.active and safe.failure is not None


def test_a_message_that_is_not_json_is_skipped_not_fatal() -> None:
    safe = SafeRecorder(Recorder(io.BytesIO(), clock=lambda: 0.0))
    safe.json(topics.EVENTS, {"time_s": float("nan")}, 0.0)  # NaN is not JSON
    safe.json(topics.EVENTS, {"time_s": 1.0}, 1.0)
    assert safe.active and safe.skipped == 1 and safe.recorder.messages == 1


def test_recorder_errors_raise_recording_error_the_guard_catches() -> None:
    calls: list[str] = []

    class Broken(Recorder):
        def raw(self, topic: str, data: bytes, time_s: float) -> None:
            raise RecordingError("writing the recording failed: disk full")

    safe = SafeRecorder(Broken(io.BytesIO(), clock=lambda: 0.0), on_failure=calls.append)
    safe.raw(topics.MAVLINK_RX, b"x", 0.0)
    safe.raw(topics.MAVLINK_RX, b"x", 0.0)
    assert calls == ["writing the recording failed: disk full"]  # once


# -- 11d: replay compares more ----------------------------------------------------------------
@pytest.mark.parametrize(
    ("key", "a", "b"), [("pose_s", 1.0, 1.01), ("problems", [], ["x"]), ("engaged", True, False)]
)
def test_comparable_includes_pose_problems_and_engaged(key: str, a: object, b: object) -> None:
    assert comparable({key: a}) != comparable({key: b})


# -- 4: the recordings folder is pruned by size too --------------------------------------------
def test_service_prunes_old_recordings_by_total_size(
    tmp_path: Path, make_recordings: MakeRecordings
) -> None:
    from companion.daemon.service import Service

    old = make_recordings(tmp_path, 3, 4000, "run-2026010{i}-000000.mcap")
    cfg = config_from_mapping(
        {
            "scanner": [{"name": "front", "tcp": "127.0.0.1:1"}],
            "recording": {
                "dir": str(tmp_path),
                "keep_files": 100,
                "max_total_mb": 0.009,
                "min_free_mb": 0.0,
            },
        }
    )
    service = Service(cfg, clock=lambda: 0.0)
    rec = service._open_recorder()
    assert rec is not None and service.recording_error is None
    rec.close()
    # 12 kB of old files against a 9 kB budget: the oldest one goes
    assert [f.exists() for f in old] == [False, True, True]


def test_service_keep_files_counts_the_recording_it_opens(
    tmp_path: Path, make_recordings: MakeRecordings
) -> None:
    """keep_files = 2: after start there are 2 recordings, the newest old one and this run's."""
    from companion.daemon.service import Service

    make_recordings(tmp_path, 3, 10, "run-2026010{i}-000000.mcap")
    cfg = config_from_mapping(
        {
            "scanner": [{"name": "front", "tcp": "127.0.0.1:1"}],
            "recording": {"dir": str(tmp_path), "keep_files": 2, "min_free_mb": 0.0},
        }
    )
    service = Service(cfg, clock=lambda: 0.0)
    rec = service._open_recorder()
    assert rec is not None and service.recording_error is None
    rec.close()
    names = sorted(f.name for f in tmp_path.glob("run-*.mcap"))
    assert len(names) == 2 and names[0] == "run-20260102-000000.mcap", names


def test_the_status_line_shows_telemetry_the_link_could_not_take_as_it_came() -> None:
    h = Harness()
    assert "telemetry" not in h.core.status_line()  # (none: not said)
    # (the link's own counters, as its telemetry ordering counts them: test_ap_wire_faults)
    h.link.session.stats.telemetry_late = 3
    assert h.core.status_line().endswith("; telemetry 3 late, 0 out of order")
    h.link.session.stats.telemetry_out_of_order = 2
    assert h.core.status_line().endswith("; telemetry 3 late, 2 out of order")
