"""The random encounter generator (sitl_mock/encounters.py) and `selfprotect encounters`.

What a suite of generated files promises: each is a collision course (without protection the
surfaces meet), the ball is in the scan from the start, the families draw what they say, the
same arguments write the same files, and the files read back as the numbers drawn. The last
tests fly one encounter of each family through the whole stack (`fly_fast`).
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion.cli.main import main
from companion.cli.sim_cmd import _by_family, _smallest
from companion.errors import ConfigError
from sitl_mock.autopilot.flight import Flight
from sitl_mock.autopilot.from_scenario import vehicle_config_from_scenario
from sitl_mock.encounters import (
    FAMILIES,
    MAX_BEARING_DEG,
    MISS_OF_CONTACT,
    VEHICLE_RADIUS_M,
    Encounter,
    cruise_pitch_deg,
    generate,
    scenario_toml,
)
from sitl_mock.scenario import Scenario, parse_scenario

ROUNDING_M = 0.005  # the files hold positions to 1 mm and velocities to 0.1 mm/s


def _parsed(enc: Encounter) -> Scenario:
    return parse_scenario(tomllib.loads(scenario_toml(enc, "test")), enc.name)


def _straight(s: Scenario, times_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(the ball's position relative to the vehicle (T, 3), the distance of the centres (T,))
    when neither turns."""
    o = s.obstacles[0]
    rel = (
        np.asarray(o.start_ned_m)
        - np.asarray(s.vehicle.start_ned_m)
        + np.outer(times_s, np.subtract(o.velocity_ned_m_s, s.vehicle.cruise_velocity_ned_m_s))
    )
    return rel, np.linalg.norm(rel, axis=1)


def test_every_file_reads_back_as_the_numbers_drawn() -> None:
    encs = generate(40, seed=7)
    assert [e.family for e in encs[:5]] == list(FAMILIES)
    for i, e in enumerate(encs):
        s = _parsed(e)
        assert s.name == e.name == f"{e.family}-{i:03d}"
        assert s.autopilot == ("px4" if i % 2 == 0 else "ardupilot")
        assert s.seed == 7 * 100_000 + i  # each flight its own noise
        assert s.vehicle.cruise_velocity_ned_m_s == pytest.approx((e.cruise_m_s, 0, 0), abs=1e-3)
        ball = s.obstacles[0]
        assert ball.shape == "sphere"
        assert ball.radius_m == pytest.approx(e.ball_radius_m, abs=1e-3)
        assert math.hypot(*ball.velocity_ned_m_s) == pytest.approx(e.ball_speed_m_s, abs=2e-3)
        assert s.duration_s == pytest.approx(e.meet_s + 5.0, abs=0.06)
        # the dict the file was made from is what the file says
        data = dict(e.data)
        assert tomllib.loads(scenario_toml(e)) == data


def test_each_is_a_collision_course_in_the_scan_from_the_start() -> None:
    for e in generate(250, seed=3):
        s = _parsed(e)
        contact = VEHICLE_RADIUS_M + s.obstacles[0].radius_m  # type: ignore[operator]
        t = np.linspace(0.0, s.duration_s, 40_001)
        rel, dist = _straight(s, t)
        k = int(np.argmin(dist))
        # without protection the surfaces overlap by at least half the contact radius
        assert dist[k] <= MISS_OF_CONTACT * contact + ROUNDING_M, e.name
        assert dist[k] == pytest.approx(abs(e.miss_m), abs=ROUNDING_M)
        assert t[k] == pytest.approx(e.meet_s, abs=0.01)
        # far apart at the start: the tracker has time to see it coming
        assert dist[0] > contact + 10.0, e.name
        # in front of the nose at t = 0, and inside the 180-degree scan until just before
        # contact (the bearing of a collision course stays put)
        bearing = np.degrees(np.arctan2(rel[:, 1], rel[:, 0]))
        assert abs(bearing[0]) <= MAX_BEARING_DEG + 0.1
        assert bearing[0] == pytest.approx(e.bearing_deg, abs=0.1)
        before = dist > contact + 2.0
        assert np.all(np.abs(bearing[before & (t < e.meet_s)]) < 90.0), e.name
        # at the vehicle's altitude: a level plane cuts it
        assert s.obstacles[0].start_ned_m[2] == s.vehicle.start_ned_m[2]
        assert s.obstacles[0].velocity_ned_m_s[2] == 0.0


@pytest.mark.parametrize(
    ("family", "heading_deg", "speed_ratio"),
    [
        ("head_on", (160.0, 200.0), (0.3, 1.0)),
        ("crossing", (60.0, 120.0), (0.4, 1.2)),
        ("overtaking", (-15.0, 15.0), (0.0, 0.5)),
        ("faster", (60.0, 120.0), (1.2, 2.0)),
    ],
)
def test_the_families_draw_what_they_say(
    family: str, heading_deg: tuple[float, float], speed_ratio: tuple[float, float]
) -> None:
    encs = generate(60, seed=11, families=[family])
    sides = set()
    for e in encs:
        vn, ve, _ = e.data["obstacle"][0]["velocity_ned_m_s"]
        heading = math.degrees(math.atan2(ve, vn))
        if family == "head_on":
            heading %= 360.0
        if family in ("crossing", "faster"):
            sides.add(heading > 0)
            heading = abs(heading)
        assert heading_deg[0] - 0.1 <= heading <= heading_deg[1] + 0.1, e.name
        ratio = e.ball_speed_m_s / e.cruise_m_s
        assert speed_ratio[0] - 0.01 <= ratio <= speed_ratio[1] + 0.01, e.name
        assert 4.0 <= e.cruise_m_s <= 6.0 and 0.4 <= e.ball_radius_m <= 1.0
    if family in ("crossing", "faster"):
        assert sides == {True, False}  # from the left and from the right


def test_a_static_ball_stands_in_the_path() -> None:
    for e in generate(20, seed=2, families=["static"]):
        assert e.data["obstacle"][0]["velocity_ned_m_s"] == [0.0, 0.0, 0.0]
        assert e.ball_speed_m_s == 0.0


def test_the_same_arguments_give_the_same_encounters_and_more_extend_them() -> None:
    a = [scenario_toml(e) for e in generate(12, seed=5)]
    assert a == [scenario_toml(e) for e in generate(12, seed=5)]
    assert a[:4] == [scenario_toml(e) for e in generate(4, seed=5)]
    assert a != [scenario_toml(e) for e in generate(12, seed=6)]


def test_the_levelled_mount_cancels_the_mock_vehicles_cruise_pitch() -> None:
    enc = generate(1, seed=1, families=["static"])[0]
    s = _parsed(enc)
    flight = Flight(vehicle_config_from_scenario(s))
    for _ in range(300):  # 3 s of cruise: the thrust's lag has settled
        flight.step(0.01)
    pitch_deg = math.degrees(flight.pose().pitch_rad)
    assert pitch_deg < -1.0  # the mock vehicle leans into the drag
    assert pitch_deg == pytest.approx(cruise_pitch_deg(enc.cruise_m_s), abs=0.02)
    assert s.scanners[0].orientation_rpy_deg[1] == pytest.approx(-pitch_deg, abs=0.02)
    body = _parsed(generate(1, seed=1, families=["static"], mount="body")[0])
    assert body.scanners[0].orientation_rpy_deg == (0.0, 0.0, 0.0)


@pytest.mark.parametrize(
    ("kwargs", "says"),
    [
        ({"count": 0}, "count must be >= 1"),
        ({"count": 3, "seed": -1}, "seed must be >= 0"),
        ({"count": 3, "families": ["head_on", "diagonal"]}, "unknown family 'diagonal'"),
        ({"count": 3, "autopilots": ["inav"]}, "unknown autopilot 'inav'"),
        ({"count": 3, "families": []}, "at least one family"),
        ({"count": 3, "mount": "gimbal"}, "mount must be"),
    ],
)
def test_bad_arguments_are_named(kwargs: dict[str, Any], says: str) -> None:
    with pytest.raises(ConfigError, match=says):
        generate(**kwargs)


# -- the command ---------------------------------------------------------------------------------
def test_the_command_writes_the_files_and_says_how_to_fly_them(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "enc"
    assert main(["encounters", str(out), "--count", "7", "--seed", "9"]) == 0
    said = capsys.readouterr().out
    assert "wrote 7 encounters" in said and "2 head_on, 2 crossing, 1 overtaking" in said
    assert f"selfprotect sim --fast --suite {out}" in said
    files = sorted(p.name for p in out.glob("*.toml"))
    assert files == sorted(f"{e.name}.toml" for e in generate(7, seed=9))
    text = (out / "faster-004.toml").read_text()
    # the file says how to make it again
    assert "# made by: selfprotect encounters" in text and "--seed 9" in text
    assert parse_scenario(tomllib.loads(text)).name == "faster-004"


def test_the_command_does_not_overwrite_without_force(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "enc"
    assert main(["encounters", str(out), "--count", "3"]) == 0
    before = (out / "head_on-000.toml").read_text()
    capsys.readouterr()
    assert main(["encounters", str(out), "--count", "3", "--seed", "2"]) == 1
    err = capsys.readouterr().err
    assert "head_on-000.toml exists (3 of the 3 files do)" in err and "--force" in err
    assert (out / "head_on-000.toml").read_text() == before  # nothing written
    assert main(["encounters", str(out), "--count", "3", "--seed", "2", "--force"]) == 0
    assert (out / "head_on-000.toml").read_text() != before


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["--count", "0"], "--count must be >= 1, got 0"),
        (["--seed", "-3"], "--seed must be >= 0"),
        (["--families", "head_on,loop"], "--families: unknown 'loop'"),
        (["--families", ","], "give family names"),
    ],
)
def test_the_command_names_a_bad_option(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], says: str
) -> None:
    assert main(["encounters", str(tmp_path / "enc"), *args]) == 1
    assert says in capsys.readouterr().err
    assert not (tmp_path / "enc").exists()


def test_a_file_in_the_way_of_the_folder_is_named(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "f").write_text("")
    assert main(["encounters", str(tmp_path / "f")]) == 1
    assert "not a directory" in capsys.readouterr().err


def test_other_scenarios_in_the_folder_are_mentioned(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "mine.toml").write_text("")
    assert main(["encounters", str(tmp_path), "--count", "2", "--families", "static"]) == 0
    assert "also holds 1 other scenario file(s)" in capsys.readouterr().err


# -- the suite's counts by family ----------------------------------------------------------------
def _result(name: str, off: bool, on: bool | None, sep: float | None) -> dict[str, Any]:
    protected: dict[str, Any] = (
        {"error": "boom"} if on is None else {"collision": on, "min_separation_m": sep}
    )
    return {
        "scenario": f"/x/{name}.toml",
        "unprotected": {"collision": off},
        "protected": protected,
    }


def test_the_suite_counts_by_family_for_numbered_names() -> None:
    results = [
        _result("crossing-001", True, False, 1.2),
        _result("crossing-006", True, True, -0.1),
        _result("head_on-000", True, False, 0.9),
        _result("head_on-005", False, False, 2.0),
        _result("static-003", True, None, None),
        _result("my_test", True, False, 0.3),  # not numbered: in no family
    ]
    fam = _by_family(results)
    assert set(fam) == {"crossing", "head_on", "static"}
    assert fam["crossing"] == {
        "scenarios": 2,
        "collisions_without_protection": 2,
        "avoided": 1,
        "collisions_with_protection": 1,
        "min_separation_with_protection_m": -0.1,
    }
    assert fam["head_on"]["avoided"] == 1 and fam["head_on"]["collisions_without_protection"] == 1
    assert fam["static"]["min_separation_with_protection_m"] is None  # its flight failed
    assert _smallest(results) == -0.1
    assert _by_family([_result("head_on", True, False, 1.0)]) == {}


# -- whole flights -------------------------------------------------------------------------------
@pytest.mark.parametrize("family", FAMILIES)
def test_one_of_each_family_collides_without_protection_and_not_with_it(family: str) -> None:
    from companion.daemon.sim_fast import FastRun, fly_fast

    enc = generate(1, seed=21, families=[family])[0]
    s = _parsed(enc)
    off = fly_fast(FastRun(s, protect=False))
    on = fly_fast(FastRun(s, protect=True))
    assert off.collision, (enc.name, off.min_separation_m)
    assert not on.collision, (enc.name, on.min_separation_m)
    assert on.activations >= 1
