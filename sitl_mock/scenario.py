"""Scenario files: the vehicle, its scanners, the world and its obstacles, in one TOML file.

The mock autopilot, the mock LMS291, the simulator and ``selfprotect sim`` all read the same
:class:`Scenario` (typed, frozen), loaded with :func:`load_scenario` from a path or the name of a
built-in file in ``sitl_mock/scenarios/`` (``head_on`` is the default). Every value is checked;
a bad one raises :class:`ConfigError` naming the key and the problem, e.g.
``obstacle[1].radius_m must be > 0, got -2``. Unknown keys are errors too (typos must not be
silently ignored). Frames: NED metres for the world, FRD metres for the body, time in seconds from
the scenario's start.

Keys (defaults in brackets)::

    name = "head-on"                  # required, a short id
    description = "..."               # [""]
    duration_s = 14.0                 # [14.0], > 0: how long the simulator flies it
    autopilot = "px4"                 # ["px4"] | "ardupilot": the mock autopilot's personality
    seed = 1                          # [0]: every random draw (noise, dropouts, faults) from it

    [vehicle]
    start_ned_m = [0.0, 0.0, -10.0]   # [[0, 0, -10]] position at t = 0
    yaw_deg = 0.0                     # [0] heading, degrees from north towards east
    cruise_velocity_ned_m_s = [5.0, 0.0, 0.0]  # [[0, 0, 0]] the mission leg flown in AUTO
    radius_m = 0.5                    # [0.5], > 0: the vehicle's bounding sphere
    max_accel_m_s2 = 6.0              # [6.0], > 0: acceleration limit of the mock vehicle
    max_speed_m_s = 12.0              # [12.0], > 0: speed limit of the mock vehicle

    [[scanner]]                       # zero or more; none = one default "front" scanner
    name = "front"                    # ["front" for the first, "scanner<i>" after], unique
    position_body_m = [0.2, 0.0, 0.05]        # [[0, 0, 0]] FRD
    orientation_rpy_deg = [0.0, 0.0, 0.0]     # [[0, 0, 0]] scanner frame S -> body, ZYX
    angle_deg = 180                   # [180] | 100: the variant at power-on
    resolution_deg = 0.5              # [0.5] | 1.0 | 0.25 (not with 180)
    unit = "cm"                       # ["cm"] | "mm": the unit at power-on
    nod = { amplitude_deg = 15.0, period_s = 1.0, center_deg = 0.0, phase_deg = 0.0,
            shape = "sinusoid" }      # optional nodding mount (drivers.encoder SweepProfile)
    range_sigma_m = 0.01              # [0.01 mm mode, 0.01 cm mode] statistical error, 1 sigma
    systematic_m = 0.035              # [0.035 mm mode, 0.05 cm mode] bound of the bias

    [world]
    ground_down_m = 0.0               # [0.0] NED down of the ground; ground = false: none
    ground = true                     # [true]
    ground_reflectivity = 0.3         # [0.3], (0, 1]
    max_range_m = 80.0                # [80.0], > 0: the optical reach at full reflectivity
    dropout_rate = 0.002              # [0.0], [0, 1): chance a beam returns no echo

    [[obstacle]]                      # zero or more
    name = "ball"                     # ["obstacle<i>"], unique
    shape = "sphere"                  # required: "sphere" | "box"
    radius_m = 0.6                    # sphere only, > 0
    size_m = [2.0, 2.0, 2.0]          # box only, full sizes along n, e, d before yaw, each > 0
    yaw_deg = 0.0                     # box only [0]
    reflectivity = 0.8                # [0.8], (0, 1]; 10 % is seen to about 30 m
    start_ned_m = [60.0, 0.0, -10.0]  # position at t = 0 (required without waypoints)
    velocity_ned_m_s = [-5.0, 0.0, 0.0]       # [[0, 0, 0]] constant velocity
    waypoints = [[0.0, 60, 0, -10], [8.0, 20, 0, -10]]  # or: rows [t_s, n, e, d], times rising
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from companion.errors import ConfigError
from drivers.encoder.profile import SweepProfile
from sitl_mock.world import (
    Box,
    Motion,
    Obstacle,
    ScannerMount,
    Sphere,
    VehiclePoseFn,
    World,
    cruise_vehicle,
)

FloatArray = NDArray[np.float64]

SCENARIO_DIR = Path(__file__).parent / "scenarios"
DEFAULT_SCENARIO = "head_on"

Autopilot = Literal["px4", "ardupilot"]
Unit = Literal["cm", "mm"]


@dataclass(frozen=True, slots=True)
class VehicleConfig:
    start_ned_m: tuple[float, float, float] = (0.0, 0.0, -10.0)
    yaw_deg: float = 0.0
    cruise_velocity_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    radius_m: float = 0.5
    max_accel_m_s2: float = 6.0
    max_speed_m_s: float = 12.0


@dataclass(frozen=True, slots=True)
class ScannerConfig:
    name: str = "front"
    position_body_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    orientation_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    angle_deg: int = 180
    resolution_deg: float = 0.5
    unit: Unit = "cm"
    nod: SweepProfile | None = None
    range_sigma_m: float | None = None  # None: the datasheet value for the unit
    systematic_m: float | None = None

    @property
    def mount(self) -> ScannerMount:
        return ScannerMount.from_rpy_deg(self.position_body_m, self.orientation_rpy_deg)


@dataclass(frozen=True, slots=True)
class WorldConfig:
    ground_down_m: float | None = 0.0
    ground_reflectivity: float = 0.3
    max_range_m: float = 80.0
    dropout_rate: float = 0.0


@dataclass(frozen=True, slots=True)
class ObstacleConfig:
    name: str
    shape: Literal["sphere", "box"]
    start_ned_m: tuple[float, float, float]
    velocity_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    waypoints: tuple[tuple[float, float, float, float], ...] | None = None
    radius_m: float | None = None
    size_m: tuple[float, float, float] | None = None
    yaw_deg: float = 0.0
    reflectivity: float = 0.8

    def build(self) -> Obstacle:
        if self.waypoints is not None:
            motion = Motion.waypoints(self.waypoints)
        else:
            motion = Motion.constant(self.start_ned_m, self.velocity_ned_m_s)
        if self.shape == "sphere":
            assert self.radius_m is not None
            return Sphere(self.name, self.radius_m, motion, self.reflectivity)
        assert self.size_m is not None
        half = np.asarray(self.size_m, dtype=np.float64) / 2.0
        return Box(self.name, half, motion, math.radians(self.yaw_deg), self.reflectivity)


@dataclass(frozen=True, slots=True)
class Scenario:
    name: str
    description: str = ""
    duration_s: float = 14.0
    autopilot: Autopilot = "px4"
    seed: int = 0
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    scanners: tuple[ScannerConfig, ...] = (ScannerConfig(),)
    world: WorldConfig = field(default_factory=WorldConfig)
    obstacles: tuple[ObstacleConfig, ...] = ()
    source: str = "<memory>"

    def build_world(self) -> World:
        """The :class:`World` this scenario describes (ground, obstacles, reach)."""
        return World(
            obstacles=tuple(o.build() for o in self.obstacles),
            ground_down_m=self.world.ground_down_m,
            ground_reflectivity=self.world.ground_reflectivity,
            max_range_m=self.world.max_range_m,
        )

    def cruise_vehicle(self, static: bool = False) -> VehiclePoseFn:
        """The vehicle without avoidance: flies its cruise velocity from its start (or hovers)."""
        v = (0.0, 0.0, 0.0) if static else self.vehicle.cruise_velocity_ned_m_s
        return cruise_vehicle(self.vehicle.start_ned_m, v, math.radians(self.vehicle.yaw_deg))

    def scanner(self, name: str | None = None) -> ScannerConfig:
        """The scanner called ``name`` (the first one when None)."""
        if name is None:
            return self.scanners[0]
        for s in self.scanners:
            if s.name == name:
                return s
        names = ", ".join(s.name for s in self.scanners)
        raise ConfigError(f"scenario {self.name!r} has no scanner {name!r}; it has: {names}")


# -- loading -------------------------------------------------------------------------------------
def builtin_scenario_names() -> list[str]:
    """Names of the scenario files shipped in ``sitl_mock/scenarios/`` (without .toml)."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def scenario_path(name_or_path: str | Path) -> Path:
    """A path as given if it exists, else the built-in scenario of that name."""
    p = Path(name_or_path)
    if p.is_file():
        return p
    stem = p.name.removesuffix(".toml").replace("-", "_")  # "head-on" finds head_on.toml
    builtin = SCENARIO_DIR / f"{stem}.toml"
    if p.parent == Path(".") and builtin.is_file():
        return builtin
    if p.is_dir():
        raise ConfigError(
            f"scenario {str(name_or_path)!r} is a directory, not a scenario file "
            "(to fly every *.toml in it: selfprotect sim --suite DIR)"
        )
    raise ConfigError(
        f"scenario {str(name_or_path)!r} is neither a file nor a built-in scenario; built-ins: "
        f"{', '.join(builtin_scenario_names())}"
    )


def load_scenario(name_or_path: str | Path = DEFAULT_SCENARIO) -> Scenario:
    """Read and validate a scenario TOML file (a path, or a built-in name such as "crossing")."""
    path = scenario_path(name_or_path)
    try:
        with path.open("rb") as f:
            data = tomllib.load(f)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"scenario file {path} is not valid TOML: {exc}") from exc
    except UnicodeDecodeError as exc:
        # (tomllib.load decodes the bytes itself and lets this through, not as TOMLDecodeError)
        raise ConfigError(
            f"scenario file {path} is not UTF-8 text, as TOML must be (byte {exc.start})"
        ) from exc
    except OSError as exc:
        raise ConfigError(f"cannot read scenario file {path}: {exc}") from exc
    try:
        return parse_scenario(data, source=str(path))
    except ConfigError as exc:
        # The key alone ("name is required") does not say which file, in a --suite of seven.
        raise ConfigError(f"scenario file {path}: {exc}") from exc


def parse_scenario(data: Mapping[str, Any], source: str = "<memory>") -> Scenario:
    """Validate a scenario already parsed from TOML (a dict)."""
    r = _Reader(data, "")
    name = r.string("name")
    description = r.string("description", "")
    duration_s = r.number("duration_s", 14.0, positive=True)
    autopilot = r.choice("autopilot", ("px4", "ardupilot"), "px4")
    seed = r.integer("seed", 0)
    if seed < 0:
        raise ConfigError(f"seed must be >= 0, got {seed}")
    vehicle = _vehicle(_Reader(r.table("vehicle"), "vehicle."))
    scanner_tables = r.tables("scanner")
    scanners = tuple(
        _scanner(_Reader(t, f"scanner[{i}]."), "front" if i == 0 else f"scanner{i}")
        for i, t in enumerate(scanner_tables)
    ) or (ScannerConfig(),)
    world = _world(_Reader(r.table("world"), "world."))
    obstacles = tuple(
        _obstacle(_Reader(t, f"obstacle[{i}]."), i) for i, t in enumerate(r.tables("obstacle"))
    )
    r.done()
    _unique("scanner", [s.name for s in scanners])
    _unique("obstacle", [o.name for o in obstacles])
    return Scenario(
        name=name,
        description=description,
        duration_s=duration_s,
        autopilot=autopilot,  # type: ignore[arg-type]
        seed=seed,
        vehicle=vehicle,
        scanners=scanners,
        world=world,
        obstacles=obstacles,
        source=source,
    )


def _vehicle(r: _Reader) -> VehicleConfig:
    out = VehicleConfig(
        start_ned_m=r.vec3("start_ned_m", (0.0, 0.0, -10.0)),
        yaw_deg=r.number("yaw_deg", 0.0),
        cruise_velocity_ned_m_s=r.vec3("cruise_velocity_ned_m_s", (0.0, 0.0, 0.0)),
        radius_m=r.number("radius_m", 0.5, positive=True),
        max_accel_m_s2=r.number("max_accel_m_s2", 6.0, positive=True),
        max_speed_m_s=r.number("max_speed_m_s", 12.0, positive=True),
    )
    r.done()
    cruise_m_s = math.hypot(*out.cruise_velocity_ned_m_s)
    if cruise_m_s > out.max_speed_m_s:
        # the mock vehicle caps its speed: it would fly another leg than the file says (and
        # the cruise line the path deviation is measured from)
        raise ConfigError(
            f"{r.prefix}cruise_velocity_ned_m_s ({cruise_m_s:g} m/s) must not exceed "
            f"max_speed_m_s ({out.max_speed_m_s:g})"
        )
    return out


def _scanner(r: _Reader, default_name: str) -> ScannerConfig:
    angle = int(r.choice("angle_deg", (180, 100), 180))
    resolution = float(r.choice("resolution_deg", (1.0, 0.5, 0.25), 0.5))
    if angle == 180 and resolution == 0.25:
        raise ConfigError(
            f"{r.prefix}resolution_deg 0.25 is not allowed with angle_deg 180 (the LMS291 has no "
            "such variant); use 0.5, or angle_deg = 100"
        )
    nod_table = r.optional_table("nod")
    nod = None
    if nod_table is not None:
        try:
            nod = SweepProfile.from_mapping(nod_table)
        except ConfigError as exc:
            raise ConfigError(f"{r.prefix}{exc}") from exc
    sigma = r.optional_number("range_sigma_m", nonnegative=True)
    systematic = r.optional_number("systematic_m", nonnegative=True)
    out = ScannerConfig(
        name=r.string("name", default_name),
        position_body_m=r.vec3("position_body_m", (0.0, 0.0, 0.0)),
        orientation_rpy_deg=r.vec3("orientation_rpy_deg", (0.0, 0.0, 0.0)),
        angle_deg=angle,
        resolution_deg=resolution,
        unit=r.choice("unit", ("cm", "mm"), "cm"),  # type: ignore[arg-type]
        nod=nod,
        range_sigma_m=sigma,
        systematic_m=systematic,
    )
    r.done()
    return out


def _world(r: _Reader) -> WorldConfig:
    ground = r.boolean("ground", True)
    ground_down = r.number("ground_down_m", 0.0)
    refl = r.number("ground_reflectivity", 0.3, positive=True)
    if refl > 1.0:
        raise ConfigError(f"world.ground_reflectivity must be in (0, 1], got {refl}")
    dropout = r.number("dropout_rate", 0.0, nonnegative=True)
    if dropout >= 1.0:
        raise ConfigError(f"world.dropout_rate must be in [0, 1), got {dropout}")
    out = WorldConfig(
        ground_down_m=ground_down if ground else None,
        ground_reflectivity=refl,
        max_range_m=r.number("max_range_m", 80.0, positive=True),
        dropout_rate=dropout,
    )
    r.done()
    return out


def _obstacle(r: _Reader, index: int) -> ObstacleConfig:
    name = r.string("name", f"obstacle{index}")
    shape = r.choice("shape", ("sphere", "box"))
    radius = r.optional_number("radius_m", positive=True)
    size = r.optional_vec3("size_m", positive=True)
    yaw = r.number("yaw_deg", 0.0)
    if shape == "sphere":
        if radius is None:
            raise ConfigError(f"{r.prefix}radius_m is required for a sphere")
        if size is not None:
            raise ConfigError(f"{r.prefix}size_m is for boxes; a sphere takes radius_m")
        if r.has("yaw_deg"):  # a sphere has no heading: the key would do nothing
            raise ConfigError(f"{r.prefix}yaw_deg is for boxes; a sphere has no heading")
    else:
        if size is None:
            raise ConfigError(f"{r.prefix}size_m = [n, e, d] is required for a box")
        if radius is not None:
            raise ConfigError(f"{r.prefix}radius_m is for spheres; a box takes size_m")
    refl = r.number("reflectivity", 0.8, positive=True)
    if refl > 1.0:
        raise ConfigError(f"{r.prefix}reflectivity must be in (0, 1], got {refl}")
    waypoints = r.waypoints("waypoints")
    if waypoints is not None:
        for key in ("start_ned_m", "velocity_ned_m_s"):
            if r.has(key):
                raise ConfigError(
                    f"{r.prefix}{key} cannot be combined with waypoints (the first waypoint is "
                    "the start)"
                )
        start = waypoints[0][1:]
        velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    else:
        if not r.has("start_ned_m"):
            raise ConfigError(f"{r.prefix}start_ned_m is required (or give waypoints)")
        start = r.vec3("start_ned_m", (0.0, 0.0, 0.0))
        velocity = r.vec3("velocity_ned_m_s", (0.0, 0.0, 0.0))
    r.done()
    return ObstacleConfig(
        name=name,
        shape=shape,  # type: ignore[arg-type]
        start_ned_m=(float(start[0]), float(start[1]), float(start[2])),
        velocity_ned_m_s=velocity,
        waypoints=waypoints,
        radius_m=radius,
        size_m=size,
        yaw_deg=yaw,
        reflectivity=refl,
    )


def _unique(kind: str, names: Sequence[str]) -> None:
    seen: set[str] = set()
    for i, n in enumerate(names):
        if n in seen:
            raise ConfigError(f"{kind}[{i}].name {n!r} is used twice; names must be unique")
        seen.add(n)


class _Reader:
    """Takes typed values out of one TOML table and remembers which keys were used."""

    def __init__(self, data: Mapping[str, Any], prefix: str) -> None:
        if not isinstance(data, Mapping):
            raise ConfigError(f"{prefix.rstrip('.') or 'scenario'} must be a table")
        self.data = data
        self.prefix = prefix
        self.used: set[str] = set()

    def has(self, key: str) -> bool:
        return key in self.data

    def _get(self, key: str) -> Any:
        self.used.add(key)
        return self.data[key]

    def done(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            where = self.prefix.rstrip(".") or "the top level"
            raise ConfigError(
                f"unknown key(s) in {where}: {', '.join(unknown)} (see sitl_mock/scenario.py "
                "for the keys)"
            )

    def string(self, key: str, default: str | None = None) -> str:
        if key not in self.data:
            if default is None:
                raise ConfigError(f"{self.prefix}{key} is required")
            return default
        v = self._get(key)
        if not isinstance(v, str) or (not v and default is None):
            raise ConfigError(f"{self.prefix}{key} must be a non-empty string, got {v!r}")
        return v

    def boolean(self, key: str, default: bool) -> bool:
        if key not in self.data:
            return default
        v = self._get(key)
        if not isinstance(v, bool):
            raise ConfigError(f"{self.prefix}{key} must be true or false, got {v!r}")
        return v

    def integer(self, key: str, default: int) -> int:
        if key not in self.data:
            return default
        v = self._get(key)
        if isinstance(v, bool) or not isinstance(v, int):
            raise ConfigError(f"{self.prefix}{key} must be an integer, got {v!r}")
        return v

    def _check_number(self, key: str, v: Any, positive: bool, nonnegative: bool) -> float:
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ConfigError(f"{self.prefix}{key} must be a finite number, got {v!r}")
        if positive and not v > 0:
            raise ConfigError(f"{self.prefix}{key} must be > 0, got {v}")
        if nonnegative and not v >= 0:
            raise ConfigError(f"{self.prefix}{key} must be >= 0, got {v}")
        return float(v)

    def number(
        self, key: str, default: float, positive: bool = False, nonnegative: bool = False
    ) -> float:
        if key not in self.data:
            return default
        return self._check_number(key, self._get(key), positive, nonnegative)

    def optional_number(
        self, key: str, positive: bool = False, nonnegative: bool = False
    ) -> float | None:
        if key not in self.data:
            return None
        return self._check_number(key, self._get(key), positive, nonnegative)

    def choice(self, key: str, options: Sequence[Any], default: Any = None) -> Any:
        if key not in self.data:
            if default is None:
                raise ConfigError(f"{self.prefix}{key} is required: one of {list(options)}")
            return default
        v = self._get(key)
        for o in options:
            if v == o and isinstance(v, str) == isinstance(o, str) and not isinstance(v, bool):
                return o
        raise ConfigError(f"{self.prefix}{key} must be one of {list(options)}, got {v!r}")

    def vec3(
        self, key: str, default: tuple[float, float, float], positive: bool = False
    ) -> tuple[float, float, float]:
        v = self.optional_vec3(key, positive)
        return default if v is None else v

    def optional_vec3(self, key: str, positive: bool = False) -> tuple[float, float, float] | None:
        if key not in self.data:
            return None
        v = self._get(key)
        if not isinstance(v, list) or len(v) != 3:
            raise ConfigError(f"{self.prefix}{key} must be a list of 3 numbers, got {v!r}")
        x = tuple(self._check_number(f"{key}[{i}]", e, positive, False) for i, e in enumerate(v))
        return (x[0], x[1], x[2])

    def waypoints(self, key: str) -> tuple[tuple[float, float, float, float], ...] | None:
        if key not in self.data:
            return None
        v = self._get(key)
        if not isinstance(v, list) or not v:
            raise ConfigError(f"{self.prefix}{key} must be a non-empty list of [t_s, n, e, d]")
        rows: list[tuple[float, float, float, float]] = []
        for i, row in enumerate(v):
            if not isinstance(row, list) or len(row) != 4:
                raise ConfigError(f"{self.prefix}{key}[{i}] must be [t_s, n, e, d], got {row!r}")
            t, n, e, d = (
                self._check_number(f"{key}[{i}][{j}]", x, False, False) for j, x in enumerate(row)
            )
            if rows and t <= rows[-1][0]:
                raise ConfigError(
                    f"{self.prefix}{key}[{i}] time {t} must be later than the previous "
                    f"waypoint's {rows[-1][0]}"
                )
            rows.append((t, n, e, d))
        return tuple(rows)

    def table(self, key: str) -> Mapping[str, Any]:
        t = self.optional_table(key)
        return {} if t is None else t

    def optional_table(self, key: str) -> Mapping[str, Any] | None:
        if key not in self.data:
            return None
        v = self._get(key)
        if not isinstance(v, Mapping):
            raise ConfigError(f"{self.prefix}{key} must be a table, got {v!r}")
        return v

    def tables(self, key: str) -> list[Mapping[str, Any]]:
        if key not in self.data:
            return []
        v = self._get(key)
        if isinstance(v, Mapping):
            v = [v]
        if not isinstance(v, list) or not all(isinstance(t, Mapping) for t in v):
            raise ConfigError(f"{self.prefix}{key} must be an array of tables ([[{key}]])")
        return list(v)
