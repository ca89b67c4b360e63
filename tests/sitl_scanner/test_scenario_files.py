"""The scenario format: every built-in file loads, collides without avoidance, and is seen early;
bad values are rejected with messages naming the key."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from companion.errors import ConfigError
from sitl_mock.lms291.optics import Variant, cast_scan
from sitl_mock.scenario import (
    DEFAULT_SCENARIO,
    SCENARIO_DIR,
    builtin_scenario_names,
    load_scenario,
    parse_scenario,
)

REQUIRED = {
    "head_on",
    "crossing",
    "static_box",
    "two_crossing",
    "head_on_ardupilot",
    "crossing_ardupilot",
}


def _first_contact_s(name: str) -> float:
    s = load_scenario(name)
    w, veh = s.build_world(), s.cruise_vehicle()
    for t in np.arange(0.0, s.duration_s, 0.005):
        if w.min_separation(veh(float(t)).position_ned_m, s.vehicle.radius_m, float(t)) < 0:
            return float(t)
    return math.inf


def test_required_scenarios_ship() -> None:
    names = set(builtin_scenario_names())
    assert names >= REQUIRED
    assert {"from_above", "overtaking"} & names
    assert DEFAULT_SCENARIO == "head_on"
    assert load_scenario("head_on_ardupilot").autopilot == "ardupilot"
    assert load_scenario("crossing_ardupilot").autopilot == "ardupilot"
    assert load_scenario("head_on").autopilot == "px4"


@pytest.mark.parametrize("name", builtin_scenario_names())
def test_builtin_collides_without_avoidance(name: str) -> None:
    t = _first_contact_s(name)
    s = load_scenario(name)
    assert 3.0 < t < s.duration_s - 3.0, f"{name}: first contact at {t}"


@pytest.mark.parametrize("name", builtin_scenario_names())
def test_builtin_obstacle_seen_early(name: str) -> None:
    """The scanner (noise-free ray cast) hits an obstacle in the second before contact - 3 s."""
    s = load_scenario(name)
    t_contact = _first_contact_s(name)
    sc = s.scanner()
    world = s.build_world()
    pose_at = sc.mount.pose_fn(s.cruise_vehicle())
    tilt_at = sc.nod.tilt_rad if sc.nod is not None else None
    variant = Variant(sc.angle_deg, round(sc.resolution_deg * 100))
    seen = 0
    for start in np.arange(t_contact - 4.0, t_contact - 3.0, variant.scan_period_s):
        hits, _ = cast_scan(world, variant, float(start), pose_at, tilt_at)
        obstacle_hits = (hits.object_index >= 0) & (hits.object_index < len(world.obstacles))
        seen += int(np.any(obstacle_hits))
    assert seen >= 2, f"{name}: obstacle in {seen} scans between contact-4 s and contact-3 s"


def test_load_by_path_and_dashed_name(tmp_path: Path) -> None:
    assert load_scenario("head-on").name == "head-on"
    p = tmp_path / "mine.toml"
    p.write_text((SCENARIO_DIR / "crossing.toml").read_text())
    s = load_scenario(p)
    assert s.name == "crossing" and s.source == str(p)


def test_parsed_values() -> None:
    s = load_scenario("head_on")
    assert s.duration_s == 14.0 and s.seed == 1
    assert s.vehicle.cruise_velocity_ned_m_s == (5.0, 0.0, 0.0)
    sc = s.scanner("front")
    assert sc.angle_deg == 180 and sc.resolution_deg == 0.5 and sc.unit == "cm"
    assert sc.position_body_m == (0.2, 0.0, 0.05)
    assert s.world.dropout_rate == 0.002
    (ball,) = s.obstacles
    assert ball.shape == "sphere" and ball.radius_m == 0.6
    fa = load_scenario("from_above").scanner()
    assert fa.nod is not None and fa.nod.amplitude_deg == 15.0 and fa.nod.center_deg == 5.0


def test_defaults_fill_in() -> None:
    s = parse_scenario({"name": "bare"})
    assert s.autopilot == "px4" and len(s.scanners) == 1 and s.obstacles == ()
    assert s.build_world().ground_down_m == 0.0


def test_waypoint_obstacle() -> None:
    s = parse_scenario(
        {
            "name": "wp",
            "obstacle": [
                {"shape": "sphere", "radius_m": 1.0, "waypoints": [[0, 10, 0, -5], [2, 20, 0, -5]]}
            ],
        }
    )
    w = s.build_world()
    np.testing.assert_allclose(w.obstacle_states(1.0)[0].center_ned_m, [15.0, 0.0, -5.0])


def _base() -> dict[str, object]:
    with (SCENARIO_DIR / "two_crossing.toml").open("rb") as f:
        return tomllib.load(f)


@pytest.mark.parametrize(
    ("patch", "message"),
    [
        (
            lambda d: d["obstacle"][1].update(radius_m=-2),
            "obstacle[1].radius_m must be > 0, got -2",
        ),
        (lambda d: d.update(autopilot="betaflight"), "autopilot must be one of"),
        (lambda d: d.update(duration_s=0), "duration_s must be > 0"),
        (
            lambda d: d["vehicle"].update(start_ned_m=[1, 2]),
            "vehicle.start_ned_m must be a list of 3",
        ),
        (lambda d: d["scanner"][0].update(resolution_deg=0.25), "scanner[0].resolution_deg 0.25"),
        (lambda d: d["scanner"][0].update(unit="inch"), "scanner[0].unit must be one of"),
        (lambda d: d["scanner"][0].update(nod={"period_s": -1}), "scanner[0].nod.period_s"),
        (lambda d: d["world"].update(dropout_rate=1.5), "world.dropout_rate must be in [0, 1)"),
        (lambda d: d["obstacle"][0].update(shape="cone"), "obstacle[0].shape must be one of"),
        (lambda d: d["obstacle"][0].pop("radius_m"), "obstacle[0].radius_m is required"),
        (lambda d: d["obstacle"][0].update(size_m=[1, 1, 1]), "obstacle[0].size_m is for boxes"),
        (lambda d: d["obstacle"][0].update(colour="red"), "unknown key(s) in obstacle[0]: colour"),
        (lambda d: d.update(sede=3), "unknown key(s) in the top level: sede"),
        (lambda d: d["obstacle"][1].update(name="right"), "obstacle[1].name 'right' is used twice"),
        (
            lambda d: d["obstacle"][0].update(waypoints=[[0, 1, 2, 3], [1, 1, 2, 3]]),
            "cannot be combined with waypoints",
        ),
        (lambda d: d["obstacle"][0].update(reflectivity=2.0), "reflectivity must be in (0, 1]"),
        (lambda d: d["vehicle"].update(radius_m="big"), "vehicle.radius_m must be a finite number"),
        (lambda d: d.pop("name"), "name is required"),
        (lambda d: d["obstacle"][0].update(yaw_deg=30), "obstacle[0].yaw_deg is for boxes"),
        (
            lambda d: d["vehicle"].update(max_speed_m_s=3.0),
            "vehicle.cruise_velocity_ned_m_s (5 m/s) must not exceed max_speed_m_s (3)",
        ),
    ],
)
def test_bad_values_name_the_key(patch, message: str) -> None:  # type: ignore[no-untyped-def]
    data = _base()
    patch(data)
    with pytest.raises(ConfigError) as info:
        parse_scenario(data)
    assert message in str(info.value)


def test_bad_waypoint_times() -> None:
    data = _base()
    ob = data["obstacle"][0]  # type: ignore[index]
    ob.pop("start_ned_m")
    ob.pop("velocity_ned_m_s")
    ob["waypoints"] = [[0, 1, 2, 3], [0, 1, 2, 3]]
    with pytest.raises(ConfigError, match=r"obstacle\[0\]\.waypoints\[1\] time 0.0 must be later"):
        parse_scenario(data)


def test_unknown_scenario_and_bad_toml(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="neither a file nor a built-in"):
        load_scenario("no_such_scenario")
    bad = tmp_path / "bad.toml"
    bad.write_text("name = [unclosed")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_scenario(bad)


def test_a_bad_value_names_its_file_and_a_directory_is_said_so(tmp_path: Path) -> None:
    bad = tmp_path / "typo.toml"
    bad.write_text('description = "no name"\n')
    with pytest.raises(ConfigError, match=r"scenario file .*typo\.toml: name is required"):
        load_scenario(bad)
    with pytest.raises(ConfigError, match=r"is a directory, not a scenario file .*--suite DIR"):
        load_scenario(tmp_path)


def test_unknown_scanner_name() -> None:
    with pytest.raises(ConfigError, match="has no scanner 'rear'"):
        load_scenario("head_on").scanner("rear")
