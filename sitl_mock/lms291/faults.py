"""Fault injection for the mock LMS291: seeded, optional, and every fault counted.

Faults the emulator applies itself (sans-I/O): a telegram sent with a corrupt CRC, a telegram
with one byte lost on the way, a NAK instead of the ACK for a good request (the request is then
ignored, as a sensor that missed it), every scan from ``status_after_s`` on (the emulator's clock)
flagged by its status byte (``status_byte``: 0x13, error, unless set; the host must withhold
them). Faults the edges apply: a disconnect (TCP close, pty
hang-up) once after ``disconnect_after_s`` and/or at random at ``disconnect_rate_hz``.

Spec strings (``--faults`` of ``selfprotect mock-scanner``): comma-separated ``key=value`` with
keys ``crc`` (chance per telegram), ``drop`` (chance per telegram), ``nak`` (chance per request),
``disconnect_after`` (seconds), ``disconnect_rate`` (per second), ``status_after`` (seconds),
``status_byte`` (the flagged scans' status byte, decimal or 0x..), e.g.
``crc=0.02,drop=0.01,nak=0.05,disconnect_after=5`` or ``status_after=5,status_byte=0x54``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from companion.errors import ConfigError

_SPEC_KEYS = {
    "crc": "crc_error_rate",
    "drop": "drop_byte_rate",
    "nak": "nak_rate",
    "disconnect_after": "disconnect_after_s",
    "disconnect_rate": "disconnect_rate_hz",
    "status_after": "status_after_s",
    "status_byte": "status_byte",
}
STATUS_ERROR = 0x13  # an LMS type 6's status byte with severity 3 (error)


@dataclass(frozen=True, slots=True)
class FaultConfig:
    """Rates of each fault; all zero (no faults) by default."""

    crc_error_rate: float = 0.0  # chance a telegram goes out with a corrupt CRC
    drop_byte_rate: float = 0.0  # chance a telegram loses one of its bytes on the way
    nak_rate: float = 0.0  # chance a good request is answered NAK and ignored
    disconnect_after_s: float | None = None  # the edge hangs up once, this long after start
    disconnect_rate_hz: float = 0.0  # random hang-ups (Poisson rate)
    status_after_s: float | None = None  # every scan from then on flagged by its status byte
    status_byte: int = STATUS_ERROR  # ... with this status byte

    def __post_init__(self) -> None:
        for name in ("crc_error_rate", "drop_byte_rate", "nak_rate"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v <= 1.0):
                raise ConfigError(f"fault {name} must be a probability in [0, 1], got {v}")
        if self.disconnect_after_s is not None and not self.disconnect_after_s > 0:
            raise ConfigError(
                f"fault disconnect_after_s must be > 0, got {self.disconnect_after_s}"
            )
        if not (math.isfinite(self.disconnect_rate_hz) and self.disconnect_rate_hz >= 0):
            raise ConfigError(
                f"fault disconnect_rate_hz must be >= 0, got {self.disconnect_rate_hz}"
            )
        if self.status_after_s is not None and not (
            math.isfinite(self.status_after_s) and self.status_after_s >= 0
        ):
            raise ConfigError(f"fault status_after_s must be >= 0, got {self.status_after_s}")
        if type(self.status_byte) is not int or not 0 <= self.status_byte <= 0xFF:
            raise ConfigError(f"fault status_byte must be a byte (0..255), got {self.status_byte}")

    @property
    def any(self) -> bool:
        # (status_byte alone flags nothing: it is the byte status_after_s flags scans with)
        rated = (f.name for f in fields(self) if f.name != "status_byte")
        return any(getattr(self, name) not in (0.0, None) for name in rated)


def parse_faults(spec: str) -> FaultConfig:
    """``"crc=0.02,nak=0.05"`` -> FaultConfig; ConfigError naming a bad key or value."""
    values: dict[str, float] = {}
    for part in (p.strip() for p in spec.split(",")):
        if not part:
            continue
        key, sep, raw = part.partition("=")
        key = key.strip()
        if not sep or key not in _SPEC_KEYS:
            raise ConfigError(
                f"--faults: {part!r} is not key=value with a key among {', '.join(_SPEC_KEYS)}"
            )
        try:
            if key == "status_byte":
                values[_SPEC_KEYS[key]] = int(raw.strip(), 0)
            else:
                values[_SPEC_KEYS[key]] = float(raw)
        except ValueError as exc:
            what = "a byte (decimal or 0x..)" if key == "status_byte" else "a number"
            raise ConfigError(f"--faults: {key} needs {what}, got {raw!r}") from exc
    return FaultConfig(**values)  # type: ignore[arg-type]


@dataclass(slots=True)
class FaultCounters:
    """How many of each fault were injected (tests compare these with what the host saw)."""

    crc_corrupted: int = 0
    bytes_dropped: int = 0
    naks_injected: int = 0
    disconnects: int = 0
    scans_flagged: int = 0


class FaultInjector:
    """Applies a FaultConfig with draws from a seeded Generator and counts what it did."""

    def __init__(self, config: FaultConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.rng = rng
        self.counters = FaultCounters()
        self._next_random_disconnect_s: float | None = None

    def damage_telegram(self, frame: bytes) -> tuple[bytes, bool]:
        """The frame as it goes on the wire, and whether a fault spoiled it."""
        c = self.config
        damaged = False
        out = frame
        if c.crc_error_rate and self.rng.random() < c.crc_error_rate:
            out = out[:-1] + bytes([out[-1] ^ 0xA5])
            self.counters.crc_corrupted += 1
            damaged = True
        if c.drop_byte_rate and self.rng.random() < c.drop_byte_rate:
            i = int(self.rng.integers(0, len(out)))
            out = out[:i] + out[i + 1 :]
            self.counters.bytes_dropped += 1
            damaged = True
        return out, damaged

    def scan_status(self, start_s: float, ok: int) -> int:
        """The status byte of the scan that starts at ``start_s`` (``ok`` unless flagged)."""
        after = self.config.status_after_s
        if after is None or start_s < after:
            return ok
        self.counters.scans_flagged += 1
        return self.config.status_byte

    def inject_nak(self) -> bool:
        if self.config.nak_rate and self.rng.random() < self.config.nak_rate:
            self.counters.naks_injected += 1
            return True
        return False

    def disconnect_due(self, elapsed_s: float, disconnects_so_far: int) -> bool:
        """Whether the edge should hang up now (``elapsed_s`` since the edge started)."""
        c = self.config
        first_due = c.disconnect_after_s is not None and elapsed_s >= c.disconnect_after_s
        if first_due and disconnects_so_far == 0:
            return True
        if c.disconnect_rate_hz > 0:
            if self._next_random_disconnect_s is None:
                gap = float(self.rng.exponential(1.0 / c.disconnect_rate_hz))
                self._next_random_disconnect_s = elapsed_s + gap
            if elapsed_s >= self._next_random_disconnect_s:
                self._next_random_disconnect_s = None
                return True
        return False

    def count_disconnect(self) -> None:
        self.counters.disconnects += 1
