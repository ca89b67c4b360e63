"""The service's settings as MAVLink parameters of its own component (the parameter protocol).

Sans-I/O: ``handle_*`` take a decoded request and return the PARAM_VALUE replies to send (as
``ParamValue`` records); the link encodes them. Values travel as MAV_PARAM_TYPE_REAL32 (9), so no
ground station has to guess between PX4's byte-wise and ArduPilot's C-cast integer encodings.
A PARAM_SET that is out of range, not finite, or not an integer where one is needed is refused:
the reply carries the old value (that is how the protocol says "no") and the refusal is logged.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

log = logging.getLogger(__name__)

MAV_PARAM_TYPE_REAL32 = 9
NAME_LEN = 16


@dataclass(frozen=True, slots=True)
class ParamSpec:
    name: str  # <= 16 characters
    default: float
    min_value: float
    max_value: float
    integer: bool = False
    description: str = ""

    def __post_init__(self) -> None:
        if not 0 < len(self.name) <= NAME_LEN or not self.name.isascii():
            raise ValueError(f"parameter name {self.name!r} must be 1-16 ASCII characters")
        if not self.min_value <= self.default <= self.max_value:
            raise ValueError(f"parameter {self.name}: default {self.default} outside its range")

    def check(self, value: float) -> str | None:
        """Why ``value`` is not acceptable, or None."""
        if not math.isfinite(value):
            return "not a finite number"
        if self.integer and value != round(value):
            return "must be a whole number"
        if not self.min_value <= value <= self.max_value:
            return f"outside [{self.min_value:g}, {self.max_value:g}]"
        return None


DEFAULT_PARAMETERS: tuple[ParamSpec, ...] = (
    ParamSpec("SP_ENABLE", 1.0, 0.0, 1.0, integer=True, description="0 off, 1 self-protection on"),
    ParamSpec("SP_RADIUS_M", 2.0, 0.3, 50.0, description="safety sphere radius, m"),
    ParamSpec("SP_MARGIN_M", 1.0, 0.0, 20.0, description="extra margin on the radius, m"),
    ParamSpec("SP_ACC_MAX", 4.0, 0.1, 20.0, description="acceleration limit, m/s^2"),
    ParamSpec("SP_HORIZON_S", 3.0, 0.1, 30.0, description="collision look-ahead, s"),
)


@dataclass(frozen=True, slots=True)
class ParamValue:
    """One PARAM_VALUE to send."""

    name: str
    value: float
    index: int
    count: int
    param_type: int = MAV_PARAM_TYPE_REAL32


ChangeCallback = Callable[[str, float], None]


class ParameterStore:
    """Named float settings with ranges; notifies ``on_change(name, value)`` after a valid set."""

    def __init__(self, specs: Sequence[ParamSpec] = DEFAULT_PARAMETERS) -> None:
        names = [s.name for s in specs]
        if len(set(names)) != len(names):
            raise ValueError(f"duplicate parameter names in {names}")
        self._specs = list(specs)
        self._index = {s.name: i for i, s in enumerate(self._specs)}
        self._values = [s.default for s in self._specs]
        self._callbacks: list[ChangeCallback] = []
        self.refused_count = 0
        # Counts the changes of any value (only :meth:`set` changes one): what is derived from
        # the values may be kept while it stays the same (the session's capped limits).
        self.version = 0

    def __contains__(self, name: object) -> bool:
        return name in self._index

    def __getitem__(self, name: str) -> float:
        return self._values[self._index[name]]

    def get(self, name: str) -> float | None:
        """The value, or None when there is no such parameter (one call: every setpoint asks)."""
        i = self._index.get(name)
        return None if i is None else self._values[i]

    def names(self) -> list[str]:
        return [s.name for s in self._specs]

    def spec(self, name: str) -> ParamSpec:
        return self._specs[self._index[name]]

    def as_dict(self) -> dict[str, float]:
        return {s.name: v for s, v in zip(self._specs, self._values, strict=True)}

    def subscribe(self, callback: ChangeCallback) -> None:
        self._callbacks.append(callback)

    def set(self, name: str, value: float) -> str | None:
        """Set a value locally (config, the daemon). Returns the refusal reason, or None."""
        i = self._index.get(name)
        if i is None:
            return "no such parameter"
        reason = self._specs[i].check(float(value))
        if reason is not None:
            return reason
        changed = self._values[i] != float(value)
        self._values[i] = float(value)
        if changed:
            self.version += 1
            for cb in self._callbacks:
                cb(name, float(value))
        return None

    def load(self, values: Iterable[tuple[str, float]]) -> None:
        """Initial values (from the config file); a bad one raises ValueError naming it."""
        for name, value in values:
            reason = self.set(name, value)
            if reason is not None:
                raise ValueError(f"parameter {name} = {value!r}: {reason}")

    # -- the protocol --------------------------------------------------------------------------
    def _value(self, i: int) -> ParamValue:
        return ParamValue(self._specs[i].name, self._values[i], i, len(self._specs))

    def handle_request_list(self) -> list[ParamValue]:
        return [self._value(i) for i in range(len(self._specs))]

    def handle_request_read(self, name: str, index: int) -> list[ParamValue]:
        """By index when ``index`` >= 0, else by name; unknown: no reply (as autopilots do)."""
        if 0 <= index < len(self._specs):
            return [self._value(index)]
        i = self._index.get(name)
        return [] if i is None else [self._value(i)]

    def handle_set(self, name: str, value: float) -> list[ParamValue]:
        i = self._index.get(name)
        if i is None:
            log.warning("PARAM_SET for unknown parameter %r ignored", name)
            return []
        reason = self.set(name, value)
        if reason is not None:
            self.refused_count += 1
            log.warning(
                "PARAM_SET %s = %r refused (%s); keeping %g", name, value, reason, self._values[i]
            )
        return [self._value(i)]


def decode_param_id(raw: bytes | str) -> str:
    """PARAM_* param_id: 16 bytes, NUL-padded unless all 16 are used."""
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return raw.split("\x00", 1)[0]
