"""The daemon's configuration for flying a scenario (`selfprotect sim`, real time and --fast).

The daemon is told only what a real installation would know: where its scanners sit on the
vehicle and how they are set up, how to reach them and the autopilot, its own radius and
acceleration limit. It learns nothing else about the scenario (obstacles, their motion).
"""

from __future__ import annotations

from typing import Any

from companion.config import Config, config_from_mapping
from sitl_mock.scenario import Scenario

SIM_BAUD = 500000


def daemon_table(
    scenario: Scenario,
    *,
    protect: bool,
    autopilot_url: str,
    scanner_endpoints: dict[str, dict[str, str]],
    encoder: dict[str, Any] | None = None,
    record_dir: str | None = None,
    extra_protection: dict[str, Any] | None = None,
    backend: str = "pymavlink",
) -> dict[str, Any]:
    """A config table (as TOML would give it) for the daemon flying ``scenario``.

    ``scanner_endpoints`` maps scanner name -> {"tcp": "H:P"} or {"port": "/dev/pts/N"}.
    ``encoder`` is an [encoder] table (interface, channel, ...) when the simulator publishes the
    nodding mount's tilt on CAN; without it a nodding scanner uses its profile open loop.
    """
    scanners = []
    for sc in scenario.scanners:
        if sc.name not in scanner_endpoints:
            continue
        entry: dict[str, Any] = {
            "name": sc.name,
            "position_body_m": list(sc.position_body_m),
            "orientation_rpy_deg": list(sc.orientation_rpy_deg),
            "angle_deg": sc.angle_deg,
            "resolution_deg": sc.resolution_deg,
            "unit": sc.unit,
            "target_baud": SIM_BAUD,
            "tcp_baud_policy": "send",
            **scanner_endpoints[sc.name],
        }
        if sc.nod is not None and encoder is None:
            entry["nod"] = {
                "amplitude_deg": sc.nod.amplitude_deg,
                "period_s": sc.nod.period_s,
                "center_deg": sc.nod.center_deg,
                "phase_deg": sc.nod.phase_deg,
                "shape": sc.nod.shape,
            }
        scanners.append(entry)
    v = scenario.vehicle
    protection: dict[str, Any] = {
        "robot_radius_m": v.radius_m,
        "accel_max_m_s2": v.max_accel_m_s2,
        "speed_max_m_s": v.max_speed_m_s,
    }
    protection.update(extra_protection or {})
    table: dict[str, Any] = {
        "mode": "protect" if protect else "monitor",
        "log_level": "info",
        "autopilot": {
            "url": autopilot_url,
            "backend": backend,
            "accel_max_m_s2": v.max_accel_m_s2,
            # the simulated pilot never intervenes: keep the hold-off short for repeat threats
            "takeover_holdoff_s": 2.0,
        },
        "scanner": scanners,
        "recording": {"enabled": record_dir is not None, "dir": record_dir or "/tmp"},
        "protection": protection,
        "perception": {
            "timing": {"baud": SIM_BAUD},
            "segmentation": {"ground_down_m": scenario.world.ground_down_m or 0.0},
        },
    }
    if encoder is not None:
        table["encoder"] = encoder
    if protection.get("escapes") == "3d":
        # (asked for by name, `sim --escapes 3d`: the comparison the README's table makes; the
        # daemon still warns when no scanner observes heights)
        table["allow_3d_escapes_with_fixed_scanners"] = True
    return table


def daemon_config(scenario: Scenario, **kwargs: Any) -> Config:
    """:func:`daemon_table`, validated."""
    return config_from_mapping(daemon_table(scenario, **kwargs))


def toml_text(table: dict[str, Any]) -> str:
    """A small TOML writer for config tables (what `sim` hands to the daemon process)."""
    lines: list[str] = []

    def value(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, int | float):
            return repr(v)
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, list | tuple):
            return "[" + ", ".join(value(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {value(x)}" for k, x in v.items()) + " }"
        raise TypeError(f"cannot write {type(v).__name__} as TOML")

    def table_body(t: dict[str, Any], prefix: str) -> None:
        scalars = {k: v for k, v in t.items() if not isinstance(v, dict) and not _is_aot(v)}
        for k, v in scalars.items():
            lines.append(f"{k} = {value(v)}")
        for k, v in t.items():
            name = f"{prefix}{k}"
            if isinstance(v, dict):
                lines.append(f"\n[{name}]")
                table_body(v, name + ".")
            elif _is_aot(v):
                for item in v:
                    lines.append(f"\n[[{name}]]")
                    table_body(item, name + ".")

    table_body(table, "")
    return "\n".join(lines) + "\n"


def _is_aot(v: Any) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)
