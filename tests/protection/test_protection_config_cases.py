"""ProtectionConfig validation: every bad value names its key."""

from __future__ import annotations

from pathlib import Path

import pytest

from companion.errors import ConfigError, LocalUsageError
from companion.protection.config import ProtectionConfig
from companion.protection.solver import ObstacleEstimate, decide


def test_defaults_are_the_papers_mode() -> None:
    cfg = ProtectionConfig()
    assert cfg.mode == "paper" and cfg.tangent == "min_rotation" and cfg.ceiling_m is None


@pytest.mark.parametrize(
    ("data", "key"),
    [
        ({"mode": "hover"}, "mode"),
        ({"tangent": 3}, "tangent"),
        ({"horizon_s": 0}, "horizon_s"),
        ({"accel_max_m_s2": -1}, "accel_max_m_s2"),
        ({"margin_m": float("nan")}, "margin_m"),
        ({"speed_min_m_s": 5, "speed_max_m_s": 4}, "speed_min_m_s"),
        ({"floor_m": 10, "ceiling_m": 5}, "ceiling_m"),
        ({"robot_radius_m": "big"}, "robot_radius_m"),
        ({"radius": 1}, "radius"),
        ({"time_constant_s": True}, "time_constant_s"),
        ({"time_constant_s": 1e-200}, "time_constant_s must be >= 0.001"),
    ],
)
def test_bad_values_name_the_key(data: dict[str, object], key: str) -> None:
    with pytest.raises(ConfigError, match=key):
        ProtectionConfig.from_mapping(data)


def test_toml_file(tmp_path: Path) -> None:
    f = tmp_path / "solver.toml"
    f.write_text('[protection]\nmode = "speed"\nceiling_m = 120\nfloor_m = 2.5\n')
    cfg = ProtectionConfig.from_toml_file(f, defaults={"margin_m": 0.0})
    assert cfg.mode == "speed" and cfg.ceiling_m == 120.0 and cfg.margin_m == 0.0
    bad = tmp_path / "bad.toml"
    bad.write_text("mode = ")
    with pytest.raises(ConfigError, match="not valid TOML"):
        ProtectionConfig.from_toml_file(bad)
    with pytest.raises(ConfigError, match="cannot read"):
        ProtectionConfig.from_toml_file(tmp_path / "missing.toml")


def test_decide_rejects_non_finite_input() -> None:
    with pytest.raises(LocalUsageError, match="v_robot_ned_m_s"):
        decide((float("nan"), 0.0, 0.0), [], None, ProtectionConfig())
    ob = ObstacleEstimate((1.0, 2.0), (0.0, 0.0, 0.0), 1.0)  # type: ignore[arg-type]
    with pytest.raises(LocalUsageError, match=r"obstacles\[0\].p_rel_ned_m"):
        decide((1.0, 0.0, 0.0), [ob], None, ProtectionConfig())
