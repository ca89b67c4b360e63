"""Seeded random closed-loop encounters: scenario files for ``selfprotect sim --suite``.

The solver's Monte Carlo (:mod:`companion.protection.scenarios`) scores one decision against a
point mass; these are whole flights instead: the mock LMS291 must see the obstacle, the tracker
must estimate it, the autopilot must fly the turn. Each encounter is one ball on a collision
course with the vehicle, which cruises north at its altitude:

- the vehicle starts at (0, 0, -10) and flies north at ``cruise`` (4-6 m/s);
- the ball's centre would pass the vehicle's at ``meet_s`` (6-9 s) with a horizontal miss of at
  most half the contact radius (vehicle + ball), so the flight without protection collides;
- the ball flies at the vehicle's altitude: a fixed LMS291 sees one plane, and the heights of
  what it sees are not observable (see the README's Known limitations);
- at t = 0 the ball is within 80 degrees of the nose (the 180-degree scan sees +-90), and on a
  collision course the bearing stays put until the last second or so.

Families (the ball's velocity, relative to the vehicle's cruise direction):

- ``head_on``: towards the vehicle, within 20 degrees of straight at it, at 0.3-1.0 of its speed;
- ``crossing``: across its path from the left or the right, 60-120 degrees off its course, at
  0.4-1.2 of its speed;
- ``overtaking``: ahead, going the same way (within 15 degrees) at 0-0.5 of its speed;
- ``static``: standing in its path;
- ``faster``: across its path as ``crossing``, at 1.2-2.0 of its speed (the paper's hard case: an
  obstacle faster than the robot can have no safe tangent at the present speed).

``mount = "levelled"`` (the default) pitches the scanner up by the vehicle's cruise pitch (the
mock vehicle leans 1.6-2.8 degrees into the drag at 4-6 m/s), so the scan plane is level while
cruising and the ball is seen from afar; ``"body"`` mounts it level in the body, as the shipped
scenarios do, where the plane dips 0.04 m a metre ahead and a 0.6 m ball is first seen at ~13 m.

Pure: :func:`generate` returns :class:`Encounter` values; :func:`scenario_toml` gives a file's
text. Every file parses with :func:`sitl_mock.scenario.parse_scenario` into the same numbers.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from companion.errors import ConfigError
from sitl_mock.autopilot.dynamics import DynamicsParams, attitude_from_accel, drag_accel_ned_m_s2

FAMILIES: tuple[str, ...] = ("head_on", "crossing", "overtaking", "static", "faster")
AUTOPILOTS: tuple[str, ...] = ("px4", "ardupilot")
Mount = Literal["levelled", "body"]

START_NED_M = (0.0, 0.0, -10.0)
VEHICLE_RADIUS_M = 0.5
CRUISE_M_S = (4.0, 6.0)
BALL_RADIUS_M = (0.4, 1.0)
MEET_S = (6.0, 9.0)
MISS_OF_CONTACT = 0.5  # the largest horizontal miss, as a share of the contact radius
MAX_BEARING_DEG = 80.0  # of the ball at t = 0, from the nose
AFTER_MEET_S = 5.0  # flown after the meeting time: the avoidance's aftermath is judged too
SCANNER_POSITION_BODY_M = (0.2, 0.0, 0.05)  # as the shipped scenarios' "front"
_DRAWS = 100  # a family's draws for one encounter before giving up (never needed in practice)


@dataclass(frozen=True, slots=True)
class Encounter:
    """One generated scenario: its family, what was drawn, and the scenario as a mapping."""

    name: str
    family: str
    cruise_m_s: float
    ball_radius_m: float
    ball_speed_m_s: float
    meet_s: float
    miss_m: float  # signed horizontal miss of the centres had neither turned
    bearing_deg: float  # the ball from the nose at t = 0 (positive: to the right)
    data: Mapping[str, Any]  # what parse_scenario takes (and the TOML file says)


def cruise_pitch_deg(cruise_m_s: float, params: DynamicsParams | None = None) -> float:
    """The mock vehicle's pitch (degrees, negative: nose down) while cruising level at
    ``cruise_m_s``: the thrust holds off the drag (sitl_mock.autopilot.dynamics)."""
    p = DynamicsParams() if params is None else params
    hold = -drag_accel_ned_m_s2(np.array([cruise_m_s, 0.0, 0.0]), p)
    return math.degrees(attitude_from_accel(hold, 0.0)[1])


def _ball_heading_deg(family: str, rng: np.random.Generator) -> float:
    """Direction of the ball's travel, degrees from the vehicle's course (north)."""
    side = float(rng.choice([-1.0, 1.0]))
    if family == "head_on":
        return 180.0 + float(rng.uniform(-20.0, 20.0))
    if family in ("crossing", "faster"):
        # from the right (east) the ball flies west: -90 degrees
        return -side * float(rng.uniform(60.0, 120.0))
    if family == "overtaking":
        return float(rng.uniform(-15.0, 15.0))
    return 0.0  # static: no travel


def _ball_speed_ratio(family: str, rng: np.random.Generator) -> float:
    low, high = {
        "head_on": (0.3, 1.0),
        "crossing": (0.4, 1.2),
        "overtaking": (0.0, 0.5),
        "static": (0.0, 0.0),
        "faster": (1.2, 2.0),
    }[family]
    return float(rng.uniform(low, high)) if high > low else low


def _draw(family: str, rng: np.random.Generator) -> tuple[float, ...] | None:
    """(cruise, radius, ball velocity n, e, meet time, miss, ball start n, e, bearing), or None
    when the draw puts the ball outside the scan at t = 0."""
    cruise = float(rng.uniform(*CRUISE_M_S))
    radius = float(rng.uniform(*BALL_RADIUS_M))
    meet = float(rng.uniform(*MEET_S))
    speed = cruise * _ball_speed_ratio(family, rng)
    heading = math.radians(_ball_heading_deg(family, rng))
    vn, ve = speed * math.cos(heading), speed * math.sin(heading)
    contact = VEHICLE_RADIUS_M + radius
    miss = float(rng.uniform(-MISS_OF_CONTACT, MISS_OF_CONTACT)) * contact
    # the miss is across the relative velocity w = v_ball - v_vehicle (horizontal): the centres'
    # closest approach is |miss|, at the meeting time
    wn, we = vn - cruise, ve
    w = math.hypot(wn, we)
    across_n, across_e = -we / w, wn / w
    meet_n = START_NED_M[0] + cruise * meet + miss * across_n
    meet_e = START_NED_M[1] + miss * across_e
    start_n, start_e = meet_n - vn * meet, meet_e - ve * meet
    bearing = math.degrees(math.atan2(start_e - START_NED_M[1], start_n - START_NED_M[0]))
    if abs(bearing) > MAX_BEARING_DEG:
        return None
    return cruise, radius, vn, ve, meet, miss, start_n, start_e, bearing


def _round(x: float, digits: int = 3) -> float:
    return round(x, digits) + 0.0  # (never -0.0 in a file)


def generate(
    count: int,
    seed: int = 1,
    families: Sequence[str] = FAMILIES,
    autopilots: Sequence[str] = AUTOPILOTS,
    mount: Mount = "levelled",
) -> list[Encounter]:
    """``count`` encounters, the families and autopilots taken in turn (the i-th encounter is
    ``families[i % len]`` on ``autopilots[i % len]``), each drawn from ``seed`` and its index: the
    same arguments give the same encounters, and the first n of a longer list are the n of a
    shorter one."""
    if count < 1:
        raise ConfigError(f"count must be >= 1, got {count}")
    if seed < 0:
        raise ConfigError(f"seed must be >= 0, got {seed}")
    for f in families:
        if f not in FAMILIES:
            raise ConfigError(f"unknown family {f!r}; the families are {', '.join(FAMILIES)}")
    for a in autopilots:
        if a not in AUTOPILOTS:
            raise ConfigError(f"unknown autopilot {a!r}; give px4 or ardupilot")
    if not families or not autopilots:
        raise ConfigError("give at least one family and one autopilot")
    if mount not in ("levelled", "body"):
        raise ConfigError(f"mount must be 'levelled' or 'body', got {mount!r}")
    width = max(3, len(str(count - 1)))
    out: list[Encounter] = []
    for i in range(count):
        family = families[i % len(families)]
        autopilot = autopilots[i % len(autopilots)]
        rng = np.random.default_rng([seed, i])
        for _ in range(_DRAWS):
            drawn = _draw(family, rng)
            if drawn is not None:
                break
        else:  # pragma: no cover - every family's bearing is inside 80 degrees almost always
            raise ConfigError(f"no {family} encounter within {MAX_BEARING_DEG} degrees of the nose")
        cruise, radius, vn, ve, meet, miss, start_n, start_e, bearing = drawn
        name = f"{family}-{i:0{width}d}"
        out.append(
            Encounter(
                name=name,
                family=family,
                cruise_m_s=cruise,
                ball_radius_m=radius,
                ball_speed_m_s=math.hypot(vn, ve),
                meet_s=meet,
                miss_m=miss,
                bearing_deg=bearing,
                data=_scenario(
                    name, family, autopilot, seed * 100_000 + i, mount,
                    cruise, radius, (vn, ve), meet, miss, (start_n, start_e), bearing,
                ),
            )
        )  # fmt: skip
    return out


def _scenario(
    name: str,
    family: str,
    autopilot: str,
    scenario_seed: int,
    mount: Mount,
    cruise: float,
    radius: float,
    v_ne: tuple[float, float],
    meet: float,
    miss: float,
    start_ne: tuple[float, float],
    bearing: float,
) -> dict[str, Any]:
    pitch = 0.0 if mount == "body" else -cruise_pitch_deg(cruise)
    contact = VEHICLE_RADIUS_M + radius
    return {
        "name": name,
        "description": (
            f"{family}: a {radius:.2f} m ball at {math.hypot(*v_ne):.1f} m/s, {bearing:+.0f} deg "
            f"from the nose at t = 0, would meet the vehicle at {meet:.1f} s with the centres "
            f"{abs(miss):.2f} m apart (contact {contact:.2f} m)"
        ),
        "duration_s": _round(meet + AFTER_MEET_S, 1),
        "autopilot": autopilot,
        "seed": scenario_seed,
        "vehicle": {
            "start_ned_m": list(START_NED_M),
            "yaw_deg": 0.0,
            "cruise_velocity_ned_m_s": [_round(cruise, 4), 0.0, 0.0],
            "radius_m": VEHICLE_RADIUS_M,
            "max_accel_m_s2": 6.0,
            "max_speed_m_s": 12.0,
        },
        "scanner": [
            {
                "name": "front",
                "position_body_m": list(SCANNER_POSITION_BODY_M),
                "orientation_rpy_deg": [0.0, _round(pitch, 2), 0.0],
                "angle_deg": 180,
                "resolution_deg": 0.5,
                "unit": "cm",
            }
        ],
        "world": {"ground_down_m": 0.0, "dropout_rate": 0.002},
        "obstacle": [
            {
                "name": "ball",
                "shape": "sphere",
                "radius_m": _round(radius),
                "start_ned_m": [_round(start_ne[0]), _round(start_ne[1]), START_NED_M[2]],
                "velocity_ned_m_s": [_round(v_ne[0], 4), _round(v_ne[1], 4), 0.0],
            }
        ],
    }


# -- TOML ----------------------------------------------------------------------------------------
def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)  # the shortest text that reads back as the same float
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    raise TypeError(f"no TOML form for {type(v).__name__}")


def scenario_toml(enc: Encounter, command: str = "") -> str:
    """The scenario file's text: a comment saying where it came from, then the keys of
    ``enc.data`` (scalars, then each table, then each array of tables)."""
    lines = [f"# {enc.data['description']}"]
    if command:
        lines.append(f"# made by: {command}")
    tables: list[tuple[str, Mapping[str, Any]]] = []
    arrays: list[tuple[str, list[Mapping[str, Any]]]] = []
    for key, v in enc.data.items():
        if isinstance(v, Mapping):
            tables.append((key, v))
        elif isinstance(v, list) and v and isinstance(v[0], Mapping):
            arrays.append((key, v))
        else:
            lines.append(f"{key} = {_value(v)}")
    for key, t in tables:
        lines += ["", f"[{key}]", *(f"{k} = {_value(x)}" for k, x in t.items())]
    for key, rows in arrays:
        for t in rows:
            lines += ["", f"[[{key}]]", *(f"{k} = {_value(x)}" for k, x in t.items())]
    return "\n".join(lines) + "\n"
