"""Typed options and link-health counters of the LMS2xx client.

The timing defaults are the manual's (PROTOCOL.md, "Handshake and timing"); ``host_latency_s`` is
added to each so a USB adapter's latency timer or a busy host does not turn a good answer into a
timeout.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from companion.errors import ConfigError
from drivers.lms2xx.transport import SUPPORTED_BAUDS, check_baud

LARGEST_REPLY_BYTES = 812
"""The longest telegram an LMS2xx sends (401 values at 0.25 deg); bounds every reply's wire time."""

BITS_PER_BYTE = 10  # 8N1: start + 8 data + stop


def wire_time_s(n_bytes: int, baud: int) -> float:
    """Seconds ``n_bytes`` take on an 8N1 line at ``baud``."""
    return n_bytes * BITS_PER_BYTE / baud


@dataclass(frozen=True, slots=True)
class Lms2xxOptions:
    """What the client sets up on the sensor, and how patient it is.

    ``baud``: the sensor's current rate if known (tried first); None searches all four.
    ``target_baud``: the rate to stream at (None keeps the current one).
    ``angle_deg``/``resolution_cdeg``: the variant (100 or 180 deg; 100/50/25 hundredths of a
    degree; 180 deg with 0.25 deg is not allowed). ``unit``: mm (8 m range) or cm (80 m).
    ``measuring_mode``: configuration byte D (None leaves it as the sensor has it).
    ``tcp_baud_policy``: on a transport that cannot change its own rate (TCP converter), "skip"
    never asks the sensor to change rate; "send" asks it anyway (the converter must follow).
    """

    baud: int | None = None
    target_baud: int | None = 38400
    angle_deg: int = 180
    resolution_cdeg: int = 50
    unit: Literal["mm", "cm"] | None = "cm"  # None: keep the sensor's unit
    measuring_mode: int | None = None
    tcp_baud_policy: Literal["skip", "send"] = "skip"
    password: bytes = b"SICK_LMS"
    # -- timing (manual values) ---------------------------------------------------------------
    ack_timeout_s: float = 0.060
    reply_timeout_s: float = 0.060
    mode_change_timeout_s: float = 3.0
    unit_change_timeout_s: float = 7.0
    nak_wait_s: float = 0.030
    attempts: int = 5  # the open drivers retry 3 to 7 times
    host_latency_s: float = 0.050
    # -- streaming and recovery ---------------------------------------------------------------
    scan_timeout_s: float | None = None  # None: derived from the line rate
    scan_queue_size: int = 64
    reconnect_initial_s: float = 0.25
    reconnect_max_s: float = 8.0
    max_reconnect_attempts: int | None = None  # None: keep trying
    probe_order: tuple[int, ...] = field(default=SUPPORTED_BAUDS)

    def __post_init__(self) -> None:
        if self.baud is not None:
            check_baud(self.baud)
        if self.target_baud is not None:
            check_baud(self.target_baud)
        for b in self.probe_order:
            check_baud(b)
        if self.angle_deg not in (100, 180):
            raise ConfigError(f"scan angle {self.angle_deg} deg: an LMS2xx offers 100 or 180")
        if self.resolution_cdeg not in (25, 50, 100):
            raise ConfigError(
                f"resolution {self.resolution_cdeg / 100} deg: an LMS2xx offers 0.25, 0.5 or 1"
            )
        if self.angle_deg == 180 and self.resolution_cdeg == 25:
            raise ConfigError("180 deg at 0.25 deg is not a variant the LMS2xx allows: use 100 deg")
        if self.unit not in ("mm", "cm", None):
            raise ConfigError(f"unit {self.unit!r}: use 'mm' or 'cm'")
        if self.attempts < 1:
            raise ConfigError("attempts must be at least 1")
        if self.nak_wait_s < 0.030:
            raise ConfigError("nak_wait_s below 30 ms: the manual asks for at least 30 ms")


@dataclass(slots=True)
class LinkHealth:
    """Counters the daemon's health supervisor reads (copy from :attr:`Lms2xxClient.health`)."""

    connected: bool = False
    streaming: bool = False
    baud: int | None = None
    device_type: str | None = None
    last_scan_s: float | None = None
    scans: int = 0
    telegrams: int = 0  # frames with a good CRC (replies and scans)
    crc_failures: int = 0
    discarded_bytes: int = 0
    reconnects: int = 0
    naks: int = 0
    timeouts: int = 0
    unexpected_replies: int = 0
    dropped_scans: int = 0  # the consumer fell behind and the oldest scans were dropped
    stray_scans: int = 0  # B0h telegrams received while not streaming (a stream left running)
    # scans the scanner's status byte calls erroneous, fatal or implausible: never delivered
    withheld_scans: int = 0
    withheld_in_a_row: int = 0  # since the last scan delivered (a scanner flagging them all now)
    # scans delivered although their status warns (pollution, restart bit, warning severity)
    warned_scans: int = 0
    last_flagged_status: int | None = None  # the status byte of the last withheld/warned scan
    skipped_telegrams: int = 0  # measured-values telegrams that could not be decoded
    last_error: str | None = None
