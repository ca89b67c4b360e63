"""What a simulated flight came to: the truth (from the simulator) and the commands (recorded).

:func:`outcome_from` joins the simulator's truth summary (collision, separation, paths, modes)
with the daemon's recording (every setpoint that left, every decision) into a :class:`SimOutcome`,
the same for real-time and ``--fast`` runs, printed as text or JSON by ``selfprotect sim``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from companion.recording import read_recording, topics

OFFBOARD_MODES = ("OFFBOARD", "GUIDED")
_MSG_SETPOINT = 84  # SET_POSITION_TARGET_LOCAL_NED


@dataclass(slots=True)
class SimOutcome:
    """One flown scenario. Times are scenario seconds (0 = simulator start)."""

    scenario: str
    autopilot: str
    protect: bool
    fast: bool
    collision: bool
    min_separation_m: float | None
    first_collision_s: float | None
    activations: int
    first_activation_s: float | None
    last_activation_end_s: float | None
    max_accel_m_s2: float
    path_deviation_m: float | None
    setpoints: int = 0
    decisions: int = 0
    threat_decisions: int = 0
    mode_history: list[tuple[float, str]] = field(default_factory=list)
    wall_s: float = 0.0
    sim_s: float = 0.0
    recording: str | None = None
    daemon_exit: int | None = None
    # when the daemon processed its first scan (None: never): a late start (a loaded machine,
    # kernels compiling) leaves it too little time, and a failed flight says so here
    first_decision_s: float | None = None
    truth: dict[str, Any] = field(default_factory=dict, repr=False)

    @property
    def speed_x(self) -> float:
        return self.sim_s / self.wall_s if self.wall_s > 0 else math.inf

    def to_json(self) -> dict[str, Any]:
        return {
            "scenario": self.scenario,
            "autopilot": self.autopilot,
            "protect": self.protect,
            "fast": self.fast,
            "collision": self.collision,
            "min_separation_m": self.min_separation_m,
            "first_collision_s": self.first_collision_s,
            "activations": self.activations,
            "first_activation_s": self.first_activation_s,
            "last_activation_end_s": self.last_activation_end_s,
            "max_accel_m_s2": round(self.max_accel_m_s2, 4),
            "path_deviation_m": self.path_deviation_m,
            "setpoints": self.setpoints,
            "decisions": self.decisions,
            "threat_decisions": self.threat_decisions,
            "mode_history": [[round(t, 3), m] for t, m in self.mode_history],
            "sim_s": round(self.sim_s, 3),
            "wall_s": round(self.wall_s, 3),
            "recording": self.recording,
            "daemon_exit": self.daemon_exit,
            "first_decision_s": _round3(self.first_decision_s),
        }


def _round3(x: float | None) -> float | None:
    return None if x is None else round(x, 3)


def _mode_history(truth: dict[str, Any]) -> list[tuple[float, str]]:
    start = float(truth.get("start_time_s") or 0.0)
    raw = truth.get("mode_history")
    out: list[tuple[float, str]] = []
    if isinstance(raw, list):
        for item in raw:
            if isinstance(item, dict):
                t, mode = item.get("t", item.get("time_s")), item.get("mode")
            elif isinstance(item, list | tuple) and len(item) >= 2:
                t, mode = item[0], item[1]
            else:
                continue
            if t is not None and mode is not None:
                out.append((float(t) - start, str(mode)))
    if not out:
        # Fall back to the sampled path's mode column.
        last = None
        for s in truth.get("vehicle_path", []):
            if s.get("mode") != last:
                last = s.get("mode")
                out.append((float(s["t"]) - start, str(last)))
    return out


def _is_offboard(mode: str) -> bool:
    return mode.upper() in OFFBOARD_MODES


def activations(history: list[tuple[float, str]]) -> tuple[int, float | None, float | None]:
    """(entries into OFFBOARD/GUIDED, first entry, first exit after the last entry)."""
    count = 0
    first: float | None = None
    end: float | None = None
    inside = False
    for t, mode in history:
        if _is_offboard(mode) and not inside:
            inside = True
            count += 1
            first = t if first is None else first
            end = None
        elif inside and not _is_offboard(mode):
            inside = False
            end = t
    return count, first, end


def _other_v2_packet(data: bytes) -> bool:
    """``data`` is exactly one unsigned MAVLink 2 packet, and not a setpoint."""
    if len(data) < 12 or data[0] != 0xFD or data[2] & 0x01:
        return False
    return len(data) == 12 + data[1] and int.from_bytes(data[7:10], "little") != _MSG_SETPOINT


def setpoint_stats(recording: Path | None) -> tuple[int, float, int, int]:
    """(setpoints sent, largest |a| sent, decisions, threat decisions) from a recording.

    Zero-acceleration keep-alive setpoints (PX4 outside OFFBOARD) count as setpoints with |a|=0.
    """
    return _recording_stats(recording)[:4]


def _recording_stats(
    recording: Path | None,
) -> tuple[int, float, int, int, float | None]:
    """:func:`setpoint_stats` and the first decision's ``time_s`` (the daemon's clock)."""
    if recording is None or not Path(recording).exists():
        return 0, 0.0, 0, 0, None
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    rec = read_recording(recording, topics=(topics.MAVLINK_TX, topics.DECISIONS))
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    n = 0
    amax = 0.0
    for m in rec.topic(topics.MAVLINK_TX):
        if _other_v2_packet(m.data):
            continue  # a heartbeat, OBSTACLE_DISTANCE, ...: not worth a parse
        try:
            msgs = parser.parse_buffer(m.data) or []
        except mavlink.MAVError:
            continue
        for msg in msgs:
            if msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
                n += 1
                amax = max(amax, math.sqrt(msg.afx**2 + msg.afy**2 + msg.afz**2))
    records = [d.json() for d in rec.topic(topics.DECISIONS)]
    threats = sum(1 for d in records if d.get("threat"))
    first = records[0].get("time_s") if records else None
    return n, amax, len(records), threats, first if isinstance(first, float | int) else None


def outcome_from(
    truth: dict[str, Any],
    *,
    scenario: str,
    autopilot: str,
    protect: bool,
    fast: bool,
    recording: Path | None,
    wall_s: float,
    daemon_exit: int | None = None,
    daemon_clock_at_start_s: float = 0.0,
) -> SimOutcome:
    """``daemon_clock_at_start_s``: the daemon's clock when the scenario's clock was 0 (a fast
    sim's daemon runs on the scenario's clock: 0)."""
    history = _mode_history(truth)
    count, first, end = activations(history)
    n_sp, amax, n_dec, n_threat, first_dec = _recording_stats(recording)
    start = float(truth.get("start_time_s") or 0.0)
    fc = truth.get("first_collision_s")
    # (the span judged: a real-time flight flies on while the daemon stops, unjudged)
    sim_s = float(truth.get("judged_end_time_s") or truth.get("end_time_s") or 0.0) - start
    return SimOutcome(
        scenario=scenario,
        autopilot=autopilot,
        protect=protect,
        fast=fast,
        collision=bool(truth.get("collision")),
        min_separation_m=truth.get("min_separation_m"),
        first_collision_s=None if fc is None else float(fc) - start,
        activations=count,
        first_activation_s=first,
        last_activation_end_s=end,
        max_accel_m_s2=amax,
        path_deviation_m=truth.get("max_deviation_from_cruise_m"),
        setpoints=n_sp,
        decisions=n_dec,
        threat_decisions=n_threat,
        mode_history=history,
        wall_s=wall_s,
        sim_s=sim_s,
        recording=None if recording is None else str(recording),
        daemon_exit=daemon_exit,
        first_decision_s=None if first_dec is None else first_dec - daemon_clock_at_start_s,
        truth=truth,
    )


def _fmt(x: float | None, unit: str = "", nd: int = 2) -> str:
    return "-" if x is None else f"{x:.{nd}f}{unit}"


def outcome_lines(o: SimOutcome) -> list[tuple[str, str]]:
    """(label, value) rows for the human summary."""
    return [
        ("scenario", f"{o.scenario} ({o.autopilot})"),
        ("self-protection", "on" if o.protect else "off"),
        ("collision", "YES" if o.collision else "no"),
        ("smallest separation", _fmt(o.min_separation_m, " m")),
        ("first contact", _fmt(o.first_collision_s, " s")),
        ("protection started", _fmt(o.first_activation_s, " s")),
        ("protection ended", _fmt(o.last_activation_end_s, " s")),
        ("activations", str(o.activations)),
        ("largest acceleration", _fmt(o.max_accel_m_s2, " m/s^2")),
        ("path deviation", _fmt(o.path_deviation_m, " m")),
        ("decisions (threat)", f"{o.decisions} ({o.threat_decisions})"),
        ("first decision", _fmt(o.first_decision_s, " s")),
        (
            "run",
            f"{o.sim_s:.1f} s simulated in {o.wall_s:.1f} s"
            + (f" ({o.speed_x:.0f}x)" if o.fast else ""),
        ),
    ]
