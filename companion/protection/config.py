"""Solver settings: one frozen dataclass, validated once, named keys in every error."""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any, Literal

from companion.errors import ConfigError

Mode = Literal["paper", "speed"]
Tangent = Literal["min_rotation", "plane"]
MODES: tuple[str, ...] = ("paper", "speed")
TANGENTS: tuple[str, ...] = ("min_rotation", "plane")
Escapes = Literal["3d", "horizontal"]
ESCAPES: tuple[str, ...] = ("3d", "horizontal")
# command = dv / time_constant_s: with speeds bounded (assess.MAX_SPEED_M_S) this keeps it finite
MIN_TIME_CONSTANT_S = 0.001


@dataclass(frozen=True, slots=True)
class ProtectionConfig:
    """How the self-protection solver decides.

    mode
        ``paper`` (default): the paper's method, the robot keeps its speed and only turns its
        velocity. ``speed``: hover-capable, the speed may also change within
        [speed_min_m_s, speed_max_m_s] when that needs a smaller velocity change.
    tangent
        ``min_rotation`` (default): of all tangent directions of the safety cone, the one that
        needs the least rotation of the robot's velocity ("the fast way"). ``plane``: the literal
        paper construction, the tangent in the plane of p and w (Fig. 3, line OP).
    robot_radius_m, margin_m
        Added to each obstacle's estimated radius to give its safety radius.
    horizon_s
        An obstacle is a threat when its closest approach within this time is inside the safety
        radius (or the robot already is inside); it also bounds floor/ceiling checks.
    accel_max_m_s2, time_constant_s
        Eq. (13) is a velocity change dv; the command is dv / time_constant_s, bounded to
        accel_max_m_s2 in magnitude.
    floor_m, ceiling_m
        Minimum (and optional maximum) altitude above ground that no escape may cross within the
        horizon; they apply only when an altitude is given to ``decide``.
    escapes
        ``3d`` (default): the paper's least rotation in space (it may climb or descend).
        ``horizontal``: every answer, the escape too, keeps the robot's vertical velocity (the
        turn is about the vertical only), for a scanner that cannot observe heights; the floor
        and ceiling limits still win (then the nearest vertical speed they allow is kept).
        Needs ``tangent = "min_rotation"``.
    """

    mode: Mode = "paper"
    tangent: Tangent = "min_rotation"
    robot_radius_m: float = 0.5
    margin_m: float = 1.0
    horizon_s: float = 5.0
    accel_max_m_s2: float = 6.0
    time_constant_s: float = 0.1
    speed_min_m_s: float = 0.0
    speed_max_m_s: float = 12.0
    floor_m: float = 1.0
    ceiling_m: float | None = None
    escapes: Escapes = "3d"

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ConfigError(f"mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        if self.tangent not in TANGENTS:
            raise ConfigError(f"tangent must be one of {', '.join(TANGENTS)}, got {self.tangent!r}")
        if self.escapes not in ESCAPES:
            raise ConfigError(f"escapes must be one of {', '.join(ESCAPES)}, got {self.escapes!r}")
        if self.escapes == "horizontal" and self.tangent != "min_rotation":
            # the plane tangent is the paper's 3D construction, it has no horizontal form
            raise ConfigError(
                f"escapes = 'horizontal' needs tangent = 'min_rotation', got {self.tangent!r}"
            )
        for name in ("robot_radius_m", "margin_m", "speed_min_m_s", "floor_m"):
            _check_number(name, getattr(self, name), minimum=0.0, strict=False)
        for name in ("horizon_s", "accel_max_m_s2", "time_constant_s", "speed_max_m_s"):
            _check_number(name, getattr(self, name), minimum=0.0, strict=True)
        if self.time_constant_s < MIN_TIME_CONSTANT_S:
            # dv / time_constant_s overflowed for tiny constants (1e-300: inf, whose bounded
            # norm came out as a zero command on a threat); below one 1 kHz tick it means nothing
            raise ConfigError(
                f"time_constant_s must be >= {MIN_TIME_CONSTANT_S}, got {self.time_constant_s}"
            )
        if self.speed_min_m_s > self.speed_max_m_s:
            raise ConfigError(
                f"speed_min_m_s ({self.speed_min_m_s}) must not exceed "
                f"speed_max_m_s ({self.speed_max_m_s})"
            )
        if self.ceiling_m is not None:
            _check_number("ceiling_m", self.ceiling_m, minimum=0.0, strict=True)
            if self.ceiling_m <= self.floor_m:
                raise ConfigError(
                    f"ceiling_m ({self.ceiling_m}) must be above floor_m ({self.floor_m})"
                )

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any]) -> ProtectionConfig:
        """Build from a dict (a TOML table); unknown keys and bad values raise ConfigError."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(
                f"unknown protection setting(s) {', '.join(unknown)}; "
                f"known: {', '.join(sorted(known))}"
            )
        kwargs: dict[str, Any] = {}
        for key, value in data.items():
            if key in ("mode", "tangent", "escapes"):
                if not isinstance(value, str):
                    raise ConfigError(f"{key} must be a string, got {value!r}")
                kwargs[key] = value
            elif key == "ceiling_m" and value is None:
                kwargs[key] = None
            else:
                if isinstance(value, bool) or not isinstance(value, int | float):
                    raise ConfigError(f"{key} must be a number, got {value!r}")
                kwargs[key] = float(value)
        return cls(**kwargs)

    @classmethod
    def from_toml_file(
        cls,
        path: str | Path,
        defaults: Mapping[str, Any] | None = None,
        *,
        auto_escapes: Escapes | None = None,
    ) -> ProtectionConfig:
        """Read a TOML file: keys at the top level or in a ``[protection]`` table.

        ``defaults`` are used for keys the file does not set. ``auto_escapes``: what
        ``escapes = "auto"`` (the daemon's setting, resolved from its scanners) means here;
        None refuses it.
        """
        try:
            with open(path, "rb") as fh:
                data = tomllib.load(fh)
        except OSError as exc:
            raise ConfigError(f"cannot read solver config {path}: {exc.strerror}") from exc
        except UnicodeDecodeError as exc:
            raise ConfigError(f"solver config {path} is not UTF-8 text, as TOML must be") from exc
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"solver config {path} is not valid TOML: {exc}") from exc
        table = data.get("protection", data)
        if not isinstance(table, dict):
            raise ConfigError(f"[protection] in {path} must be a table")
        merged = dict(defaults or {})
        merged.update(table)
        if auto_escapes is not None and merged.get("escapes") == "auto":
            merged["escapes"] = auto_escapes
        try:
            return cls.from_mapping(merged)
        except ConfigError as exc:
            raise ConfigError(f"{path}: {exc}") from exc

    def with_changes(self, **changes: Any) -> ProtectionConfig:
        """A copy with some settings changed (validated again)."""
        return replace(self, **changes)


def _check_number(name: str, value: float, *, minimum: float, strict: bool) -> None:
    if not isinstance(value, int | float) or isinstance(value, bool) or not math.isfinite(value):
        raise ConfigError(f"{name} must be a finite number, got {value!r}")
    if value < minimum or (strict and value <= minimum):
        rel = ">" if strict else ">="
        raise ConfigError(f"{name} must be {rel} {minimum}, got {value}")
