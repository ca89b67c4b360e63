"""Typed options of the autopilot link (both backends), with an adapter from the config file."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

from companion.autopilot.setpoints import AccelLimits
from companion.autopilot.takeover import TakeoverTimings
from companion.autopilot.transports import url_delivers_datagrams
from companion.errors import ConfigError

if TYPE_CHECKING:
    from companion.config import AutopilotConfig, HealthConfig

Backend = Literal["pymavlink", "mavsdk"]

# A held protection command is repeated at most this long (s): longer, and a stale command (the
# scanner or the solver stopped) would keep flying the vehicle after the daemon has noticed.
MAX_COMMAND_HOLD_S = 0.5


@dataclass(frozen=True, slots=True)
class LinkSettings:
    url: str = "udpin:0.0.0.0:14540"  # udpin:/udpout:/tcp:/serial:DEV:BAUD (or memory)
    backend: Backend = "pymavlink"
    extra_urls: tuple[str, ...] = ()  # more endpoints (a ground station): all get our output
    system_id: int = 1  # ours; companions use the autopilot's system id
    component_id: int = 196  # MAV_COMP_ID_OBSTACLE_AVOIDANCE
    target_system: int | None = None  # None: follow the first autopilot heard
    signing_key_file: str | None = None  # 32 raw bytes, or 64 hex digits
    require_signed: bool = False  # drop unsigned/badly signed incoming messages
    signing_link_id: int = 0
    heartbeat_interval_s: float = 1.0
    heartbeat_timeout_s: float = 2.0  # no autopilot heartbeat this long: stop all setpoints
    setpoint_rate_hz: float = 20.0  # repeat rate of a held command (and the PX4 keep-alive)
    command_hold_s: float = 0.3  # a protection command older than this is never re-sent (<= 0.5)
    # Zero setpoints outside OFFBOARD so OFFBOARD can be entered at once: the initial value of
    # AutopilotLink.set_keepalive (suspended anyway while SP_ENABLE = 0).
    px4_keepalive: bool = True
    accel_limits: AccelLimits = field(default_factory=AccelLimits)
    position_rate_hz: float = 50.0  # LOCAL_POSITION_NED asked for at this rate
    attitude_rate_hz: float = 50.0  # ATTITUDE asked for at this rate
    command_retry_s: float = 0.5  # COMMAND_LONG re-sent after this long without COMMAND_ACK
    command_attempts: int = 4
    takeover: TakeoverTimings = field(default_factory=TakeoverTimings)
    pose_history: int = 512

    def __post_init__(self) -> None:
        for name in (
            "heartbeat_interval_s",
            "heartbeat_timeout_s",
            "setpoint_rate_hz",
            "command_hold_s",
            "position_rate_hz",
            "attitude_rate_hz",
            "command_retry_s",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ConfigError(f"autopilot.{name} must be a positive number, got {value!r}")
        if self.command_hold_s > MAX_COMMAND_HOLD_S:
            raise ConfigError(
                f"command_hold_s ([health] in the service config) must be at most "
                f"{MAX_COMMAND_HOLD_S} s: a command is repeated that long after the protection "
                f"last gave one; got {self.command_hold_s!r}"
            )
        if not 1 <= self.system_id <= 255 or not 1 <= self.component_id <= 255:
            raise ConfigError(
                f"autopilot system_id/component_id must be 1..255, got "
                f"{self.system_id}/{self.component_id}"
            )
        if self.command_attempts < 1:
            raise ConfigError(f"autopilot.command_attempts must be >= 1: {self.command_attempts}")

    @property
    def delivers_datagrams(self) -> bool:
        """Whether the configured transports deliver whole frames per read (UDP) rather than a
        byte stream (serial, TCP): all endpoints must."""
        return all(url_delivers_datagrams(u) for u in (self.url, *self.extra_urls))

    @classmethod
    def from_config(
        cls, cfg: AutopilotConfig, health: HealthConfig | None = None, **overrides: object
    ) -> LinkSettings:
        """From the service's [autopilot] (and [health]) tables in companion.config."""
        a = cfg.accel_max_m_s2
        kwargs: dict[str, object] = {
            "url": cfg.url,
            "backend": cfg.backend,
            "system_id": cfg.system_id,
            "component_id": cfg.component_id,
            "signing_key_file": cfg.signing_key_file,
            "require_signed": cfg.require_signed,
            "heartbeat_timeout_s": cfg.heartbeat_timeout_s,
            "setpoint_rate_hz": cfg.setpoint_rate_hz,
            "accel_limits": AccelLimits(a, a, a, a),
            "takeover": TakeoverTimings(holdoff_s=cfg.takeover_holdoff_s),
        }
        if health is not None:
            kwargs["command_hold_s"] = health.command_hold_s
        kwargs.update(overrides)
        return cls(**kwargs)  # type: ignore[arg-type]


def load_signing_key(path: str) -> bytes:
    """A MAVLink 2 signing key: a file of exactly 32 bytes, or of 64 hex digits (one line)."""
    try:
        with open(path, "rb") as f:
            raw = f.read()
    except OSError as exc:
        raise ConfigError(f"cannot read signing key file {path}: {exc.strerror}") from exc
    if len(raw) == 32:
        return raw
    text = raw.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError) as exc:
            raise ConfigError(f"signing key file {path}: 64 characters but not hex") from exc
    raise ConfigError(
        f"signing key file {path} must hold 32 bytes or 64 hex digits, it has {len(raw)} bytes"
    )
