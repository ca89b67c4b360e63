"""The service's configuration: one TOML file, validated at start.

Every key is declared once, as a field of a frozen dataclass below; the loader walks the TOML
table against those declarations, so an unknown key, a wrong type or a value out of range gives a
:class:`~companion.errors.ConfigError` naming the key (``scanner[0].baud``) and the problem, with a
did-you-mean for misspelt keys. The solver's and perception's own settings live in
``[protection]`` and ``[perception]``; they are handed verbatim to those packages' validators
(``ProtectionConfig.from_mapping`` and the perception config), which name their own keys.

The annotated example is deploy/selfprotect.toml; ``load_config`` and ``config_from_mapping`` are
the entry points, ``apply_overrides`` merges command-line options over the file.
"""

from __future__ import annotations

import dataclasses
import difflib
import ipaddress
import math
import os
import tomllib
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, get_args, get_origin

from companion.errors import ConfigError

if TYPE_CHECKING:
    from companion.protection.config import ProtectionConfig

Mode = Literal["monitor", "protect"]
Backend = Literal["pymavlink", "mavsdk"]
CanInterface = Literal["socketcan", "udp_multicast", "virtual"]


@dataclass(frozen=True, slots=True)
class NodConfig:
    """A nodding mount's tilt profile, used when no encoder is configured (and by the simulator)."""

    amplitude_deg: float = 0.0
    period_s: float = 1.0
    center_deg: float = 0.0
    phase_deg: float = 0.0
    shape: Literal["sinusoid", "triangle"] = "sinusoid"


@dataclass(frozen=True, slots=True)
class ScannerConfig:
    """One LMS291: where it is on the vehicle and how to reach it (a serial port or TCP)."""

    name: str = "front"
    port: str | None = None  # serial device, e.g. /dev/lms291 (the udev symlink)
    tcp: str | None = None  # HOST:PORT of a serial-to-Ethernet converter (or the mock)
    baud: int | None = None  # the sensor's current rate; None: search 9600/19200/38400/500000
    target_baud: int = 500000  # rate to stream at
    # over TCP: "skip" never asks the sensor to change rate (a converter keeps its own);
    # "send" asks anyway (the converter, or the mock scanner, follows)
    tcp_baud_policy: Literal["skip", "send"] = "skip"
    unit: Literal["mm", "cm"] = "cm"
    # configuration block D, written at connect when the sensor has another; None keeps the
    # sensor's (refused at connect if the driver cannot decode it)
    measuring_mode: int | None = None
    angle_deg: Literal[100, 180] = 180
    resolution_deg: float = 0.5
    position_body_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # FRD
    orientation_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)  # frame S -> body
    nod: NodConfig | None = None
    stale_after_s: float = 0.25  # no complete scan for this long: "stale scans"

    def endpoint(self) -> str:
        """A human-readable name of where this scanner is reached."""
        return self.port if self.port is not None else f"tcp:{self.tcp}"


@dataclass(frozen=True, slots=True)
class EncoderConfig:
    """The nodding mount's tilt encoder on a CAN bus (python-can interface and channel).

    The frame layout keys are drivers.encoder.EncoderFrameFormat's.
    """

    interface: CanInterface = "socketcan"
    channel: str = "can0"
    port: int | None = None  # udp_multicast only: the UDP port (python-can's default 43113)
    scanner: str | None = None  # the scanner whose mount it measures (default: the first)
    arbitration_id: int = 0x181
    is_extended_id: bool = False
    offset_byte: int = 0
    bits: Literal[16, 32] = 16
    signed: bool = True
    byte_order: Literal["little", "big"] = "little"
    scale_deg_per_count: float = 0.01
    zero_offset_counts: int = 0
    counter_byte: int | None = None
    dlc: int = 8
    silent_after_s: float = 0.1  # no frame for this long: "encoder silent"

    def frame_format_mapping(self) -> dict[str, Any]:
        """The keys of drivers.encoder.EncoderFrameFormat."""
        skip = {"interface", "channel", "port", "scanner", "silent_after_s"}
        return {
            f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name not in skip
        }


@dataclass(frozen=True, slots=True)
class AutopilotConfig:
    """The MAVLink link to the flight controller."""

    url: str = "udpin:0.0.0.0:14540"  # udpin:/udpout:/tcp:/serial:DEV:BAUD
    backend: Backend = "pymavlink"
    system_id: int = 1  # our own MAVLink system id (the autopilot's, as companions do)
    component_id: int = 196  # MAV_COMP_ID_OBSTACLE_AVOIDANCE
    signing_key_file: str | None = None
    require_signed: bool = False  # drop unsigned or badly signed incoming messages (needs a key)
    heartbeat_timeout_s: float = 2.0  # lost heartbeat after this long: no commands
    attitude_timeout_s: float = 0.3  # attitude older than this: "stale attitude"
    setpoint_rate_hz: float = 20.0
    accel_max_m_s2: float = 6.0  # hard per-command bound, whatever the solver asks
    takeover_holdoff_s: float = 5.0  # after a pilot's mode change, no new takeover for this long


@dataclass(frozen=True, slots=True)
class RecordingConfig:
    """Where and how each run is recorded (MCAP)."""

    enabled: bool = True
    dir: str = "/var/lib/selfprotect/recordings"
    chunk_size_bytes: int = 65536
    flush_interval_s: float = 0.5  # a killed process loses at most this much
    compression: Literal["zstd", "none"] = "zstd"
    keep_files: int = 200  # oldest recordings beyond this many are removed at start
    max_total_mb: float = 20000.0  # ... and the oldest while all of them take more than this
    min_free_mb: float = 1000.0  # ... and the oldest while the disk has less free than this


@dataclass(frozen=True, slots=True)
class HealthConfig:
    """The supervisor: what counts as healthy, and how long one command may hold."""

    # a setpoint older than this is never repeated; at most 0.5 s and at most every staleness
    # limit (scanner stale_after_s, attitude_timeout_s, encoder silent_after_s)
    command_hold_s: float = 0.1
    clear_hold_s: float = 1.0  # threat gone for this long before handing back
    obstacle_distance_rate_hz: float = 10.0
    status_rate_s: float = 1.0  # systemd STATUS= and log summary interval


@dataclass(frozen=True, slots=True)
class Config:
    """The whole service configuration."""

    mode: Mode = "monitor"
    log_level: Literal["debug", "info", "warning", "error"] = "info"
    # the override of :func:`escapes_refusal` (a circuit breaker, as PX4's CBRK_ parameters):
    # protect mode with 3D escapes that no scanner can observe, knowingly
    allow_3d_escapes_with_fixed_scanners: bool = False
    autopilot: AutopilotConfig = field(default_factory=AutopilotConfig)
    scanner: tuple[ScannerConfig, ...] = (ScannerConfig(),)
    encoder: EncoderConfig | None = None
    recording: RecordingConfig = field(default_factory=RecordingConfig)
    health: HealthConfig = field(default_factory=HealthConfig)
    protection: Mapping[str, Any] = field(default_factory=dict)  # companion.protection's keys
    perception: Mapping[str, Any] = field(default_factory=dict)  # companion.perception's keys


# -- validation ----------------------------------------------------------------------------------
_POSITIVE = {
    "period_s",
    "stale_after_s",
    "silent_after_s",
    "heartbeat_timeout_s",
    "attitude_timeout_s",
    "setpoint_rate_hz",
    "accel_max_m_s2",
    "chunk_size_bytes",
    "flush_interval_s",
    "command_hold_s",
    "obstacle_distance_rate_hz",
    "status_rate_s",
}
_NON_NEGATIVE = {
    "takeover_holdoff_s",
    "clear_hold_s",
    "keep_files",
    "amplitude_deg",
    "offset_byte",
    "max_total_mb",
    "min_free_mb",
}


@dataclass(frozen=True, slots=True)
class _Range:
    lo: float
    hi: float
    why: str = ""
    lo_open: bool = True  # lo itself is not allowed


def _closed(lo: float, hi: float, why: str = "") -> _Range:
    return _Range(lo, hi, why, lo_open=False)


# Safety limits: a value outside these would switch a protection off in all but name (a staleness
# limit of an hour, a command held for a minute, 1000 m/s^2), or is nonsense that would pass
# silently (a pose timeout of 30 years for a 75 Hz scanner). Keyed by (table class, key) since
# key names repeat across tables ([perception]'s tables are the perception dataclasses: this
# bounds what a configuration file may set, not what code and tests may construct).
_RANGES: dict[tuple[str, str], _Range] = {
    ("ScannerConfig", "stale_after_s"): _Range(0.0, 1.0, "scans older than this are not data"),
    ("NodConfig", "period_s"): _closed(
        0.2,
        60.0,
        "a mount nodding faster than 5 Hz is not a mount; slower than a minute, a fixed one",
    ),
    ("AutopilotConfig", "attitude_timeout_s"): _Range(0.0, 1.0, "an attitude this old is unknown"),
    ("AutopilotConfig", "heartbeat_timeout_s"): _Range(0.0, 5.0, "a link this quiet is lost"),
    # Below 0.05 g no command turns a vehicle at cruise speed away from an obstacle within the
    # solver's horizon (5 m/s through 90 degrees at 0.5 m/s^2 takes 14 s): protection in name only.
    ("AutopilotConfig", "accel_max_m_s2"): _closed(
        0.5, 20.0, "below 0.5 m/s^2 no escape turns in time; about 2 g is a multirotor's limit"
    ),
    ("AutopilotConfig", "setpoint_rate_hz"): _Range(
        2.0, 100.0, "PX4 needs >= 2 Hz offboard setpoints", lo_open=False
    ),
    ("AutopilotConfig", "takeover_holdoff_s"): _Range(
        0.0, 600.0, "a pilot's hold-off", lo_open=False
    ),
    ("EncoderConfig", "silent_after_s"): _Range(0.0, 0.5, "the tilt is unknown after this"),
    ("EncoderConfig", "port"): _closed(1, 65535, "a UDP port"),
    ("EncoderConfig", "zero_offset_counts"): _closed(-(2**32), 2**32, "a 32-bit encoder's counts"),
    ("RecordingConfig", "flush_interval_s"): _Range(0.0, 1.0, "a crash loses at most 1 s"),
    ("RecordingConfig", "chunk_size_bytes"): _Range(
        512.0, 16.0 * 1024 * 1024, "small chunks keep a killed recording readable", lo_open=False
    ),
    ("HealthConfig", "command_hold_s"): _Range(0.0, 0.5, "a command outliving its data"),
    ("HealthConfig", "clear_hold_s"): _closed(
        0.0, 60.0, "a threat gone for a minute is gone: longer keeps the vehicle from its pilot"
    ),
    # [perception]: the LMS291 scans at 75 Hz (a scan every 13-53 ms): timeouts of seconds are
    # already generous, of minutes nonsense; windows and deletions of more than a minute keep
    # obstacles that have long gone.
    ("PerceptionConfig", "scan_timeout_s"): _Range(0.0, 2.0, "no scan for this long: unknown"),
    ("PerceptionConfig", "pose_timeout_s"): _Range(0.0, 1.0, "a pose this old is unknown"),
    ("PerceptionConfig", "max_pose_extrapolation_s"): _closed(
        0.0, 0.5, "a pose extrapolated further is a guess"
    ),
    ("BeamTimingModel", "baud"): _closed(9600, 500000, "the LMS291's line rates"),
    ("BeamTimingModel", "fixed_latency_s"): _closed(0.0, 1.0),
    ("BeamTimingModel", "mirror_period_s"): _Range(0.0, 0.1, "the LMS291's mirror: 1/75 s"),
    ("BeamTimingModel", "turns_per_scan"): _closed(1, 4, "1 to 4 interleaved mirror turns"),
    ("SegmentationConfig", "ground_down_m"): _closed(-10000.0, 10000.0),
    ("SegmentationConfig", "ground_band_m"): _closed(0.0, 10.0),
    ("SegmentationConfig", "gap_m"): _Range(0.0, 10.0),
    ("SegmentationConfig", "gap_beams"): _closed(0.0, 100.0),
    ("SegmentationConfig", "min_points"): _closed(
        1, 50, "a 1 m obstacle 10 m away gives about 11 returns at 0.5 deg"
    ),
    ("SegmentationConfig", "max_segment_m"): _Range(0.0, 100.0),
    ("SegmentationConfig", "range_sigma_m"): _Range(
        0.0, 1.0, "the LMS291's range noise is 1-3 cm; 0 makes every cut exact"
    ),
    ("TrackerConfig", "accel_noise_m2_s3"): _Range(0.0, 1000.0),
    ("TrackerConfig", "gate_chi2"): _Range(0.0, 1000.0),
    ("TrackerConfig", "height_gate_m"): _closed(0.0, 100.0),
    ("TrackerConfig", "init_velocity_sigma_m_s"): _Range(0.0, 100.0),
    # the tracker remembers the last 32 opportunities (perception.track_rows._OPP_MAX): a longer
    # window would be counted over 32, and more hits than 32 never confirm (protection off)
    ("TrackerConfig", "confirm_hits"): _closed(1, 32, "the tracker remembers the last 32 scans"),
    ("TrackerConfig", "confirm_window"): _closed(1, 32, "the tracker remembers the last 32 scans"),
    ("TrackerConfig", "confirm_min_span_s"): _closed(0.0, 10.0),
    ("TrackerConfig", "delete_after_s"): _Range(0.0, 60.0),
    ("TrackerConfig", "tentative_delete_after_s"): _Range(0.0, 60.0),
    ("TrackerConfig", "stale_after_s"): _Range(0.0, 10.0),
    ("TrackerConfig", "out_of_view_keep_s"): _closed(0.0, 60.0),
    ("TrackerConfig", "spawn_separation_m"): _closed(0.0, 10.0),
    ("TrackerConfig", "radius_window_s"): _Range(0.0, 60.0),
    ("TrackerConfig", "height_window_s"): _Range(0.0, 60.0),
    ("TrackerConfig", "sphere_min_span_fraction"): _closed(0.0, 2.0),
    ("TrackerConfig", "tall_margin_m"): _closed(0.0, 100.0),
    ("TrackerConfig", "tall_speed_allowance_m_s"): _closed(0.0, 100.0),
    ("TrackerConfig", "band_fit_fraction"): _closed(0.0, 1.0),
    ("TrackerConfig", "sphere_gate_chi2"): _Range(0.0, 1000.0),
    ("TrackerConfig", "max_range_m"): _Range(0.0, 200.0, "the LMS291 measures to 80 m"),
    ("TrackerConfig", "confident_position_sigma_m"): _Range(0.0, 100.0),
    ("TrackerConfig", "static_speed_m_s"): _closed(0.0, 100.0),
}

# Integers beyond 64 bits overflow the compiled kernels' arrays (an OverflowError, not a
# message): every integer key is at least this small, whatever its own range.
_INT_LIMIT = 2**63


# [protection] in a configuration file: the solver's bound is the command's too (a 1e-300 m/s^2
# bound commands nothing; see autopilot.accel_max_m_s2), and a horizon of years, a time constant
# of hours, a speed of 1000 m/s or a radius of 1e300 m (every obstacle a threat, its square
# infinite) are no vehicle's. The radius and margin as the SP_RADIUS_M / SP_MARGIN_M parameters
# allow them from a ground station. (Bounds of a file: code and tests may build other solvers.)
_PROTECTION_RANGES: dict[str, _Range] = {
    "robot_radius_m": _closed(0.0, 50.0, "a vehicle's bounding sphere, as SP_RADIUS_M"),
    "margin_m": _closed(0.0, 20.0, "a safety margin, as SP_MARGIN_M"),
    "floor_m": _closed(0.0, 1000.0, "a minimum height above ground"),
    "ceiling_m": _Range(0.0, 10000.0, "a maximum height above ground"),
    "accel_max_m_s2": _closed(
        0.5, 20.0, "below 0.5 m/s^2 no escape turns in time; about 2 g is a multirotor's limit"
    ),
    "horizon_s": _Range(0.0, 60.0),
    "time_constant_s": _closed(0.001, 10.0),
    "speed_max_m_s": _Range(0.0, 100.0),
}


def _check_range(cls: Any, key: str, full: str, value: Any) -> None:
    rng = _RANGES.get((cls.__name__, key))
    if rng is not None:
        _check_range_value(rng, full, value)


def _check_range_value(rng: _Range, full: str, value: Any) -> None:
    if not isinstance(value, int | float) or isinstance(value, bool):
        return
    low_bad = value <= rng.lo if rng.lo_open else value < rng.lo
    if low_bad or value > rng.hi:
        lo = f"> {rng.lo:g}" if rng.lo_open else f">= {rng.lo:g}"
        why = f" ({rng.why})" if rng.why else ""
        raise ConfigError(f"{full} must be {lo} and <= {rng.hi:g}{why}, got {value!r}")


def _is_port(text: str) -> bool:
    """ASCII decimal digits only: str.isdigit() also takes '²' and other digits int() refuses."""
    return text.isascii() and text.isdigit()


def _bad_host(host: str) -> bool:
    """A blank host, or one with whitespace: no resolver takes it, so the start would fail."""
    return not host.strip() or any(c.isspace() for c in host)


_BAUDS = (9600, 19200, 38400, 500000)


def _did_you_mean(key: str, known: list[str]) -> str:
    close = difflib.get_close_matches(key, known, n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _type_name(tp: Any) -> str:
    origin = get_origin(tp)
    if origin is Literal:
        return " or ".join(repr(a) for a in get_args(tp))
    if origin is tuple:
        args = get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return "a list of tables"
        return f"a list of {len(args)} numbers"
    if origin in (types.UnionType, typing.Union):
        return " or ".join(_type_name(a) for a in get_args(tp) if a is not type(None))
    if dataclasses.is_dataclass(tp):
        return "a table"
    return {float: "a number", int: "an integer", str: "a string", bool: "true or false"}.get(
        tp, str(tp)
    )


def _convert(value: Any, tp: Any, key: str) -> Any:
    origin = get_origin(tp)
    if origin in (types.UnionType, typing.Union):
        options = [a for a in get_args(tp) if a is not type(None)]
        errors: list[ConfigError] = []
        for option in options:
            try:
                return _convert(value, option, key)
            except ConfigError as exc:
                errors.append(exc)
        if len(errors) == 1:
            raise errors[0]
        raise ConfigError(f"{key} must be {_type_name(tp)}, got {value!r}")
    if origin is Literal:
        allowed = get_args(tp)
        if value in allowed and type(value) is type(allowed[0]):
            return value
        raise ConfigError(f"{key} must be {_type_name(tp)}, got {value!r}")
    if origin is tuple:
        args = get_args(tp)
        if not isinstance(value, list):
            raise ConfigError(f"{key} must be {_type_name(tp)}, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{key}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{key} must be {_type_name(tp)}, got {len(value)} values")
        return tuple(
            _convert(v, a, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, args, strict=True))
        )
    if origin is Mapping or tp is Mapping:
        if not isinstance(value, dict):
            raise ConfigError(f"{key} must be a table, got {value!r}")
        return dict(value)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{key} must be a table, got {value!r}")
        return _build(tp, value, key)
    if tp is bool:
        if isinstance(value, bool):
            return value
    elif tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            if not -_INT_LIMIT <= value < _INT_LIMIT:
                raise ConfigError(f"{key} must be a 64-bit integer, got {value}")
            return value
    elif tp is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            if not math.isfinite(float(value)):
                raise ConfigError(f"{key} must be a finite number, got {value!r}")
            return float(value)
    elif tp is str and isinstance(value, str):
        return value
    raise ConfigError(f"{key} must be {_type_name(tp)}, got {value!r}")


def _build(cls: Any, table: Mapping[str, Any], prefix: str) -> Any:
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    kwargs: dict[str, Any] = {}
    for key, value in table.items():
        full = f"{prefix}.{key}" if prefix else key
        if key not in names:
            raise ConfigError(f"unknown key {full!r}{_did_you_mean(key, names)}")
        converted = _convert(value, hints[key], full)
        if key in _POSITIVE and isinstance(converted, int | float) and converted <= 0:
            raise ConfigError(f"{full} must be > 0, got {converted!r}")
        if key in _NON_NEGATIVE and isinstance(converted, int | float) and converted < 0:
            raise ConfigError(f"{full} must be >= 0, got {converted!r}")
        _check_range(cls, key, full, converted)
        kwargs[key] = converted
    return cls(**kwargs)


def _check(config: Config) -> None:
    """Cross-field checks that the type declarations cannot express."""
    if not config.scanner:
        raise ConfigError("scanner: at least one [[scanner]] table is needed")
    seen: set[str] = set()
    endpoints: dict[str, str] = {}  # where each scanner is reached -> the key that says so
    for i, sc in enumerate(config.scanner):
        key = f"scanner[{i}]"
        if (sc.port is None) == (sc.tcp is None):
            raise ConfigError(f"{key}: set exactly one of 'port' (serial device) or 'tcp'")
        if sc.port is not None:
            _check_serial_port(sc.port, f"{key}.port")
            where = os.path.normpath(sc.port)
        if sc.tcp is not None:
            host, sep, port = sc.tcp.rpartition(":")
            if not sep or _bad_host(host) or not _is_port(port) or not 0 < int(port) < 65536:
                raise ConfigError(f"{key}.tcp must be HOST:PORT, got {sc.tcp!r}")
            where = f"tcp:{host.lower()}:{int(port)}"
        if where in endpoints:
            # a serial port is opened exclusive, and a converter serves one client: the second
            # scanner would never connect
            raise ConfigError(
                f"{key} is reached at {sc.endpoint()}, as {endpoints[where]} is: each scanner "
                "needs its own port or TCP endpoint"
            )
        endpoints[where] = key
        if sc.baud is not None and sc.baud not in _BAUDS:
            raise ConfigError(f"{key}.baud must be one of {_BAUDS} or absent, got {sc.baud}")
        if sc.target_baud not in _BAUDS:
            raise ConfigError(f"{key}.target_baud must be one of {_BAUDS}, got {sc.target_baud}")
        if sc.resolution_deg not in (0.25, 0.5, 1.0):
            raise ConfigError(
                f"{key}.resolution_deg must be 0.25, 0.5 or 1, got {sc.resolution_deg}"
            )
        if sc.measuring_mode is not None:
            from drivers.lms2xx.constants import MEASURING_MODES

            if sc.measuring_mode not in MEASURING_MODES:
                modes = ", ".join(f"0x{m:02X}" for m in MEASURING_MODES)
                raise ConfigError(
                    f"{key}.measuring_mode must be one of {modes} or absent, got "
                    f"0x{sc.measuring_mode:02X}"
                )
        if sc.angle_deg == 180 and sc.resolution_deg == 0.25:
            raise ConfigError(f"{key}: the LMS291 has no 180-degree variant at 0.25 deg resolution")
        if not sc.name.strip():
            raise ConfigError(f"{key}.name must not be empty (it names the scanner in logs)")
        if sc.name in seen:
            raise ConfigError(f"{key}.name {sc.name!r} is used twice")
        seen.add(sc.name)
        if sc.nod is not None:
            _check_nod(sc.nod, f"{key}.nod")
        slow = stream_rate_problem(sc, i, configured_stream_baud(sc))
        if slow is not None:
            raise ConfigError(slow)
    _check_url(config.autopilot.url)
    _check_signing(config.autopilot)
    _check_hold(config)
    if not 1 <= config.autopilot.system_id <= 255:
        raise ConfigError(f"autopilot.system_id must be 1..255, got {config.autopilot.system_id}")
    if not 1 <= config.autopilot.component_id <= 255:
        raise ConfigError(
            f"autopilot.component_id must be 1..255, got {config.autopilot.component_id}"
        )
    if config.encoder is not None:
        from drivers.encoder.frame import EncoderFrameFormat

        EncoderFrameFormat.from_mapping(config.encoder.frame_format_mapping())
        _check_encoder_channel(config.encoder)
        names = [s.name for s in config.scanner]
        if config.encoder.scanner is not None and config.encoder.scanner not in names:
            raise ConfigError(
                f"encoder.scanner {config.encoder.scanner!r} is not a configured scanner "
                f"({', '.join(names)}){_did_you_mean(config.encoder.scanner, names)}"
            )
    from companion.protection.config import ProtectionConfig

    known = [f.name for f in dataclasses.fields(ProtectionConfig)]
    for key in config.protection:
        if key not in known:
            raise ConfigError(f"unknown key 'protection.{key}'{_did_you_mean(key, known)}")
    resolved_escapes(config)  # (its own message, naming protection.escapes)
    try:
        solver = protection_config(config)
    except ConfigError as exc:
        # (the solver's messages start with the key's name: "margin_m must be >= 0.0, ...")
        msg = str(exc)
        raise ConfigError(
            f"protection.{msg}" if msg.split(" ", 1)[0] in known else f"protection: {msg}"
        ) from exc
    for key, rng in _PROTECTION_RANGES.items():
        # (bounds of a file's solver settings; the solver's own checks stay those code needs)
        _check_range_value(rng, f"protection.{key}", getattr(solver, key))
    perception_config(config)


def _check_serial_port(port: str, key: str) -> None:
    """A serial device path: not blank, not a directory (the service would retry it forever).
    A path that does not exist yet is `run --check`'s warning (the adapter may be unplugged)."""
    if not port.strip():
        raise ConfigError(f"{key} must name a serial device (e.g. /dev/lms291), got {port!r}")
    if os.path.isdir(port):
        raise ConfigError(f"{key} {port!r} is a directory, not a serial device")


def _check_nod(nod: NodConfig, key: str) -> None:
    """The profile's own checks (|amplitude| + |centre| below 90 degrees, ...) with the scanner's
    key: built later, at start, its message said only "nod"."""
    from drivers.encoder.profile import SweepProfile

    try:
        SweepProfile(nod.amplitude_deg, nod.period_s, nod.center_deg, nod.phase_deg, nod.shape)
    except ConfigError as exc:
        msg = str(exc)
        # "nod.period_s must ..." / "nod: |amplitude_deg| ..."
        rest = msg[len("nod") :] if msg.startswith("nod") else f": {msg}"
        raise ConfigError(f"{key}{rest}") from exc


def _check_encoder_channel(enc: EncoderConfig) -> None:
    """udp_multicast's channel is the multicast group: anything else fails only at start."""
    if enc.interface != "udp_multicast":
        return
    try:
        group = ipaddress.ip_address(enc.channel)
    except ValueError:
        group = None
    if group is None or not group.is_multicast:
        raise ConfigError(
            "encoder.channel must be a multicast group address with interface = "
            f"'udp_multicast' (e.g. 239.74.163.2), got {enc.channel!r}"
        )


def configured_stream_baud(sc: ScannerConfig) -> int | None:
    """The rate this scanner will stream at as far as the configuration says, or None when the
    sensor decides: over TCP with ``tcp_baud_policy = "skip"`` it stays at the rate found at
    connect (``baud`` when given)."""
    if sc.tcp is not None and sc.tcp_baud_policy == "skip":
        return sc.baud
    return sc.target_baud


def stream_rate_problem(sc: ScannerConfig, index: int, baud: int | None) -> str | None:
    """Why this scanner's scans will always be stale at the rate it streams at, or None.

    At 9600 baud a 180-degree, 0.5-degree scan takes 0.76 s on the line: with the default
    ``stale_after_s`` (0.25 s) every scan is stale before the next one, the service flaps between
    "stale scans" and "recovered" and never commands. Over TCP with ``tcp_baud_policy = "skip"``
    (the default) the sensor stays at the rate it was found at. Checked with the configured rate
    when the configuration is read (:func:`configured_stream_baud`) and with the rate found at
    connect."""
    from drivers.lms2xx.scan import streaming_interval_s

    if baud is None:
        return None
    interval_s = streaming_interval_s(baud, sc.angle_deg, round(sc.resolution_deg * 100))
    if interval_s <= sc.stale_after_s:
        return None
    if sc.tcp is not None and sc.tcp_baud_policy == "skip":
        fix = (
            f"set the converter's serial side and scanner[{index}].target_baud to a faster rate "
            f'with tcp_baud_policy = "send", or raise stale_after_s'
        )
    elif baud == sc.target_baud:
        fix = f"set scanner[{index}].target_baud to a faster rate, or raise stale_after_s"
    else:
        fix = (
            f"check scanner[{index}].target_baud (the switch did not happen) or raise stale_after_s"
        )
    return (
        f"scanner {sc.name} streams at {baud} baud: one {sc.angle_deg}-degree / "
        f"{sc.resolution_deg:g}-degree scan every {interval_s:.2f} s at best, longer than "
        f"scanner[{index}].stale_after_s ({sc.stale_after_s:g} s): every scan will be stale "
        f"before the next and nothing will be commanded; {fix}"
    )


def _check_url(url: str) -> None:
    """udpin:/udpout:/udp:/tcp:HOST:PORT or serial:DEVICE:BAUD. (``memory:``, the in-process
    test pipe, is not reachable from a configuration: only code builds it.)"""
    scheme, sep, rest = url.partition(":")
    if not sep or scheme not in ("udpin", "udpout", "udp", "tcp", "serial"):
        raise ConfigError(
            f"autopilot.url must start with udpin:, udpout:, tcp: or serial:, got {url!r}"
        )
    where, sep, num = rest.rpartition(":")
    if scheme == "serial":
        if not sep or not where.strip() or not _is_port(num) or int(num) <= 0:
            raise ConfigError(
                f"autopilot.url must be serial:DEVICE:BAUD (e.g. serial:/dev/ttyAMA0:921600), "
                f"got {url!r}"
            )
        return
    lowest = 0 if scheme == "udpin" else 1  # udpin:HOST:0 listens on an ephemeral port
    if not sep or _bad_host(where) or not _is_port(num) or not lowest <= int(num) < 65536:
        raise ConfigError(
            f"autopilot.url must be {scheme}:HOST:PORT with a port {lowest}..65535 "
            f"(e.g. {scheme}:0.0.0.0:14540), got {url!r}"
        )


def _check_signing(ap: AutopilotConfig) -> None:
    """Signing needs a key, and the pymavlink backend (MAVSDK 4 cannot sign)."""
    if ap.require_signed and ap.signing_key_file is None:
        raise ConfigError(
            "autopilot.require_signed = true needs autopilot.signing_key_file (the shared key)"
        )
    if ap.backend == "mavsdk" and (ap.signing_key_file is not None or ap.require_signed):
        key = "signing_key_file" if ap.signing_key_file is not None else "require_signed"
        raise ConfigError(
            f"autopilot.{key} needs autopilot.backend = 'pymavlink': the mavsdk backend "
            "(MAVSDK 4) cannot sign MAVLink"
        )


def _check_hold(config: Config) -> None:
    """A held command must not outlive the staleness limits of the data it was decided on."""
    hold = config.health.command_hold_s
    limits = [
        (f"scanner[{i}].stale_after_s", s.stale_after_s) for i, s in enumerate(config.scanner)
    ]
    limits.append(("autopilot.attitude_timeout_s", config.autopilot.attitude_timeout_s))
    if config.encoder is not None:
        limits.append(("encoder.silent_after_s", config.encoder.silent_after_s))
    for key, limit in limits:
        if hold > limit:
            raise ConfigError(
                f"health.command_hold_s ({hold:g} s) must be <= {key} ({limit:g} s): a command "
                f"must not be repeated after the data it was decided on has gone stale"
            )


ESCAPE_SETTINGS = ("auto", "3d", "horizontal")


def heights_observable(config: Config) -> bool:
    """Whether some scanner can observe obstacle heights: one that nods (a ``nod`` profile, or
    the tilt from the ``[encoder]``). A fixed scanner sees one plane, whatever its
    orientation is configured to be."""
    return config.encoder is not None or any(sc.nod is not None for sc in config.scanner)


def escapes_warning(config: Config) -> str | None:
    """What is unsafe about the configured escapes, else None: the 3D least rotation with no
    scanner that observes heights (its climbs and descents leave a fixed scanner's plane, and
    a track's height and vertical velocity are then the plane's, not the obstacle's)."""
    if resolved_escapes(config)[0] != "3d" or heights_observable(config):
        return None
    return (
        'protection.escapes = "3d" with only fixed scanners: a fixed scanner cannot observe '
        "obstacle heights, and a 3D escape that climbs or descends leaves its plane (the sim's "
        'crossing scenario collides so); "auto" or "horizontal" keeps the vertical speed'
    )


def escapes_refusal(config: Config) -> str | None:
    """Why the service must not start, else None: protect mode with the unsafe escapes of
    :func:`escapes_warning` (they collide in the shipped crossing scenario), unless
    ``allow_3d_escapes_with_fixed_scanners`` says so. Monitor mode never commands: a warning
    there. Checked where the service starts (and by `run --check`), not when a configuration is
    read, so that a recording made with it still replays."""
    unsafe = escapes_warning(config)
    if unsafe is None or config.mode != "protect" or config.allow_3d_escapes_with_fixed_scanners:
        return None
    return (
        f'{unsafe}. Refusing to start in protect mode: set protection.escapes to "auto" or '
        '"horizontal", or allow_3d_escapes_with_fixed_scanners = true to fly it knowingly'
    )


def refuse_unsafe_escapes(config: Config) -> None:
    """ConfigError with :func:`escapes_refusal`'s reason, if it has one (the service's start
    and `run --check`)."""
    refusal = escapes_refusal(config)
    if refusal is not None:
        raise ConfigError(refusal)


def resolved_escapes(config: Config) -> tuple[str, str]:
    """(``protection.escapes`` as the solver takes it, why): ``auto`` (the default) is
    ``horizontal`` when no scanner can observe heights (:func:`heights_observable`): the
    solver's 3D escape climbs or descends out of a fixed scanner's plane and loses the track."""
    value = config.protection.get("escapes", "auto")
    if not isinstance(value, str) or value not in ESCAPE_SETTINGS:
        raise ConfigError(
            f"protection.escapes must be one of {', '.join(ESCAPE_SETTINGS)}, got {value!r}"
        )
    if value != "auto":
        return value, "set"
    if heights_observable(config):
        return "3d", "auto: a nodding scanner observes heights"
    return "horizontal", "auto: every scanner is fixed, heights are not observable"


def protection_config(config: Config) -> ProtectionConfig:
    """The [protection] table as companion.protection.ProtectionConfig (validated), with
    ``escapes`` resolved (:func:`resolved_escapes`)."""
    from companion.protection.config import ProtectionConfig

    table = dict(config.protection)
    table["escapes"] = resolved_escapes(config)[0]
    return ProtectionConfig.from_mapping(table)


def recorded_config(config: Config) -> dict[str, Any]:
    """:func:`config_to_mapping` with ``protection.escapes`` resolved (what a recording's
    metadata holds): a replay runs what flew, even if "auto" would resolve otherwise (or a
    recording lacks the key: made before it existed, with the 3D solver)."""
    table = config_to_mapping(config)
    table["protection"] = {**table.get("protection", {}), "escapes": resolved_escapes(config)[0]}
    return table


def perception_config(config: Config) -> Any:
    """The [perception] table as companion.perception.PerceptionConfig (validated)."""
    from companion.perception import PerceptionConfig

    try:
        return _build(PerceptionConfig, config.perception, "perception")
    except ConfigError as exc:
        msg = str(exc)
        if msg.split(".", 1)[0] in ("tracker", "timing", "segmentation"):
            # the perception classes' own checks name their key within [perception]
            msg = f"perception.{msg}"
        raise ConfigError(msg if "perception" in msg else f"perception: {msg}") from exc


def config_from_mapping(table: Mapping[str, Any]) -> Config:
    """Validate a parsed TOML table into a :class:`Config` (raises ConfigError naming the key)."""
    config: Config = _build(Config, table, "")
    _check(config)
    return config


def load_config(path: str | Path | None) -> Config:
    """Read and validate a TOML file; ``None`` gives the defaults (then overrides must add a
    scanner endpoint)."""
    if path is None:
        return Config()
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"cannot read config file {p}: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise ConfigError(
            f"{p} is not UTF-8 text, as a TOML file must be (byte {exc.start}): is it the "
            "configuration file?"
        ) from exc
    try:
        table = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p} is not valid TOML: {exc}") from exc
    try:
        return config_from_mapping(table)
    except ConfigError as exc:
        raise ConfigError(f"{p}: {exc}") from exc


def apply_overrides(config: Config, **overrides: Any) -> Config:
    """Return ``config`` with command-line overrides (None = not given) applied, re-validated.

    Known names: mode, autopilot_url, autopilot_backend, scanner_port, scanner_tcp, scanner_baud,
    record_dir, no_record, encoder_channel, encoder_interface.
    """
    o = {k: v for k, v in overrides.items() if v is not None and v is not False}
    c = config
    if "mode" in o:
        c = dataclasses.replace(c, mode=_convert(o.pop("mode"), Mode, "--mode"))
    ap = c.autopilot
    if "autopilot_url" in o:
        ap = dataclasses.replace(ap, url=str(o.pop("autopilot_url")))
    if "autopilot_backend" in o:
        backend = _convert(o.pop("autopilot_backend"), Backend, "--autopilot-backend")
        ap = dataclasses.replace(ap, backend=backend)
    c = dataclasses.replace(c, autopilot=ap)
    if "scanner_port" in o or "scanner_tcp" in o or "scanner_baud" in o:
        first = c.scanner[0]
        if "scanner_port" in o:
            first = dataclasses.replace(first, port=str(o.pop("scanner_port")), tcp=None)
        if "scanner_tcp" in o:
            first = dataclasses.replace(first, tcp=str(o.pop("scanner_tcp")), port=None)
        if "scanner_baud" in o:
            first = dataclasses.replace(first, baud=int(o.pop("scanner_baud")))
        c = dataclasses.replace(c, scanner=(first, *c.scanner[1:]))
    rec = c.recording
    if "record_dir" in o:
        rec = dataclasses.replace(rec, dir=str(o.pop("record_dir")), enabled=True)
    if o.pop("no_record", False):
        rec = dataclasses.replace(rec, enabled=False)
    c = dataclasses.replace(c, recording=rec)
    if "encoder_channel" in o or "encoder_interface" in o:
        enc = c.encoder or EncoderConfig()
        if "encoder_channel" in o:
            enc = dataclasses.replace(enc, channel=str(o.pop("encoder_channel")))
        if "encoder_interface" in o:
            interface = _convert(o.pop("encoder_interface"), CanInterface, "--encoder-interface")
            enc = dataclasses.replace(enc, interface=interface)
        c = dataclasses.replace(c, encoder=enc)
    if o:
        raise ConfigError(f"unknown override(s): {', '.join(sorted(o))}")
    _check(c)
    return c


def config_to_mapping(config: Config) -> dict[str, Any]:
    """The configuration as plain TOML-like data (recorded in each recording's metadata)."""

    def plain(value: Any) -> Any:
        # None means "not set" and TOML has no null: such keys are left out.
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            items = ((f.name, getattr(value, f.name)) for f in dataclasses.fields(value))
            return {k: plain(v) for k, v in items if v is not None}
        if isinstance(value, tuple | list):
            return [plain(v) for v in value]
        if isinstance(value, Mapping):
            return {str(k): plain(v) for k, v in value.items() if v is not None}
        return value

    result: dict[str, Any] = plain(config)
    return result
