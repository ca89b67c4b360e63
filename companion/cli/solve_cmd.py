"""`selfprotect solve`: encounters as JSON lines on stdin, one JSON decision a line on stdout."""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Iterable, Mapping
from typing import Any, TextIO

from companion.errors import ConfigError, LocalUsageError
from companion.protection.assess import MAX_POSITION_M, MAX_SPEED_M_S
from companion.protection.config import ProtectionConfig
from companion.protection.solver import Decision, ObstacleEstimate, decide

HELP = "solve encounters given as JSON lines on stdin (or draw Fig. 4 with --plot)"

# In `solve`, radius_m is the whole safety radius: the robot radius and margin default to zero.
CLI_DEFAULTS: dict[str, Any] = {"robot_radius_m": 0.0, "margin_m": 0.0}
_LINE_KEYS = {
    "p_rel_m",
    "v_robot_m_s",
    "v_obstacle_m_s",
    "radius_m",
    "obstacles",
    "horizon_s",
    "mode",
    "tangent",
    "altitude_m",
    "floor_m",
    "ceiling_m",
    "accel_max_m_s2",
    "speed_min_m_s",
    "speed_max_m_s",
    "time_constant_s",
    "escapes",
}
_OBSTACLE_KEYS = {"p_rel_m", "v_obstacle_m_s", "radius_m"}
_OVERRIDES = (
    "horizon_s",
    "mode",
    "tangent",
    "floor_m",
    "ceiling_m",
    "accel_max_m_s2",
    "speed_min_m_s",
    "speed_max_m_s",
    "time_constant_s",
    "escapes",
)


class LineError(Exception):
    """One input line is not a valid encounter; the message names the problem."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--config",
        metavar="FILE",
        help="TOML file with solver settings (top level or a [protection] table)",
    )
    parser.add_argument(
        "--plot",
        metavar="FILE.png",
        help="draw the paper's Fig. 4 (head-on, with and without protection) and exit",
    )


def _vec3(
    obj: Mapping[str, Any], key: str, where: str = "", limit: float = math.inf
) -> tuple[float, float, float]:
    if key not in obj:
        raise LineError(f"{where}{key} is missing")
    val = obj[key]
    if (
        not isinstance(val, list)
        or len(val) != 3
        or not all(isinstance(x, int | float) and not isinstance(x, bool) for x in val)
        or not all(math.isfinite(float(x)) for x in val)
    ):
        raise LineError(f"{where}{key} must be 3 finite numbers")
    if not all(abs(float(x)) <= limit for x in val):
        # the solver's own limit (assess.MAX_*), checked here so that the message names the
        # key of the input line, not the solver's field (p_rel_ned_m) nor obstacles[0]
        raise LineError(f"{where}{key} must be 3 numbers of magnitude at most {limit:g}, got {val}")
    return (float(val[0]), float(val[1]), float(val[2]))


def _number(
    obj: Mapping[str, Any],
    key: str,
    where: str = "",
    positive: bool = False,
    limit: float = math.inf,
) -> float:
    if key not in obj:
        raise LineError(f"{where}{key} is missing")
    val = obj[key]
    if isinstance(val, bool) or not isinstance(val, int | float) or not math.isfinite(val):
        raise LineError(f"{where}{key} must be a finite number, got {val!r}")
    if positive and not 0 < val <= limit:
        raise LineError(f"{where}{key} must be > 0 and at most {limit:g}, got {val!r}")
    return float(val)


def _obstacle(obj: Mapping[str, Any], where: str = "") -> ObstacleEstimate:
    return ObstacleEstimate(
        p_rel_ned_m=_vec3(obj, "p_rel_m", where, MAX_POSITION_M),  # type: ignore[arg-type]
        v_obstacle_ned_m_s=_vec3(obj, "v_obstacle_m_s", where, MAX_SPEED_M_S),  # type: ignore[arg-type]
        radius_m=_number(obj, "radius_m", where, positive=True, limit=MAX_POSITION_M),
    )


def parse_line(
    obj: Any, base: ProtectionConfig
) -> tuple[tuple[float, float, float], list[ObstacleEstimate], float | None, ProtectionConfig]:
    """Validate one decoded line: (v_robot, obstacles, altitude, config) or LineError."""
    if not isinstance(obj, dict):
        raise LineError("a line must be a JSON object")
    unknown = sorted(set(obj) - _LINE_KEYS)
    if unknown:
        raise LineError(f"unknown key(s) {', '.join(unknown)}")
    v_r = _vec3(obj, "v_robot_m_s", limit=MAX_SPEED_M_S)
    obstacles: list[ObstacleEstimate] = []
    if "obstacles" in obj:
        if any(k in obj for k in ("p_rel_m", "v_obstacle_m_s", "radius_m")):
            raise LineError("give either obstacles or p_rel_m/v_obstacle_m_s/radius_m, not both")
        obs = obj["obstacles"]
        if not isinstance(obs, list) or not obs:
            raise LineError("obstacles must be a non-empty list")
        for i, ob in enumerate(obs):
            where = f"obstacles[{i}]."
            if not isinstance(ob, dict):
                raise LineError(f"obstacles[{i}] must be an object")
            unknown = sorted(set(ob) - _OBSTACLE_KEYS)
            if unknown:  # a misspelt key must not pass silently, as at the top level
                raise LineError(f"unknown key(s) in obstacles[{i}]: {', '.join(unknown)}")
            obstacles.append(_obstacle(ob, where))
    else:
        obstacles.append(_obstacle(obj))
    altitude = None
    if obj.get("altitude_m") is not None:
        altitude = _number(obj, "altitude_m")
    changes: dict[str, Any] = {}
    for key in _OVERRIDES:
        if key in obj:
            if key in ("mode", "tangent", "escapes"):
                if not isinstance(obj[key], str):
                    raise LineError(f"{key} must be a string")
                # (no scanner here, nothing observes heights or not: "auto" is the solver's 3D)
                changes[key] = "3d" if key == "escapes" and obj[key] == "auto" else obj[key]
            elif key == "ceiling_m" and obj[key] is None:
                changes[key] = None
            else:
                changes[key] = _number(obj, key)
    try:
        cfg = base.with_changes(**changes) if changes else base
    except ConfigError as exc:
        raise LineError(str(exc)) from exc
    return v_r, obstacles, altitude, cfg


def decision_json(d: Decision) -> dict[str, Any]:
    """The output object for one decision (every number finite; t_contact_s may be null)."""
    return {
        "threat": d.threat,
        "feasible": d.feasible,
        "t_cpa_s": d.t_cpa_s,
        "d_cpa_m": d.d_cpa_m,
        "t_contact_s": d.t_contact_s,
        "v_new_m_s": [float(x) for x in d.v_new_ned_m_s],
        "accel_m_s2": [float(x) for x in d.accel_ned_m_s2],
        "rotation_deg": d.rotation_deg,
        "speed_change_m_s": d.speed_change_m_s,
        "d_cpa_new_m": d.d_cpa_new_m,
        "safety_radius_m": d.safety_radius_m,
        "drivers": list(d.drivers),
        "mode": d.mode,
        "reason": d.reason,
    }


def solve_stream(lines: Iterable[str], out: TextIO, base: ProtectionConfig) -> int:
    """Process every line; returns how many were invalid (each got an error object)."""
    bad = 0
    for number, raw in enumerate(lines, start=1):
        text = raw.strip()
        if not text:
            continue
        try:
            try:
                obj = json.loads(text)
            except json.JSONDecodeError as exc:
                raise LineError(f"not valid JSON: {exc.msg} at column {exc.colno}") from exc
            v_r, obstacles, altitude, cfg = parse_line(obj, base)
            try:
                d = decide(v_r, obstacles, altitude, cfg)
            except LocalUsageError as exc:
                raise LineError(str(exc)) from exc
            result = decision_json(d)
        except LineError as exc:
            bad += 1
            result = {"line": number, "error": str(exc)}
        out.write(json.dumps(result, allow_nan=False) + "\n")
        out.flush()
    return bad


def run(args: argparse.Namespace) -> int:
    if args.config:
        base = ProtectionConfig.from_toml_file(
            args.config, defaults=CLI_DEFAULTS, auto_escapes="3d"
        )
    else:
        base = ProtectionConfig.from_mapping(CLI_DEFAULTS)
    if args.plot:
        from companion.protection.plot import draw_fig4, png_path

        # Fig. 4 uses the service's radii (robot 0.5 m + margin 1 m) unless the file sets them
        cfg = base if args.config else ProtectionConfig()
        without, with_ = draw_fig4(args.plot, cfg)
        print(
            f"wrote {png_path(args.plot)}: closest approach {without:.2f} m without, "
            f"{with_:.2f} m with self-protection"
        )
        return 0
    bad = solve_stream(sys.stdin, sys.stdout, base)
    return 1 if bad else 0
