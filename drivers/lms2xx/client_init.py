"""The LMS2xx initialisation sequence, over one :class:`Lms2xxLink` (PROTOCOL.md).

1. find the baud rate: a status request (31h) at each rate, the first valid B1h wins;
2. stop streaming if the sensor streams (20h 25h); read the type (3Ah);
3. set the variant (3Bh) if it differs;
4. read the configuration (74h); refuse one whose measuring mode the driver cannot decode
   unless the options name a mode to write instead; write it (installation mode, 77h) only
   when the unit or the measuring mode differ: an EEPROM write costs;
5. switch to the target rate: the reply comes at the OLD rate, then the port follows, then a
   status request at the new rate proves it.

Starting continuous output (20h 24h) is left to the caller.
"""

from __future__ import annotations

import dataclasses
import logging

from companion.errors import (
    ConfigError,
    LocalUsageError,
    RemoteProtocolError,
    SensorError,
    SensorRejectedError,
    SensorTimeoutError,
)

from . import requests
from .client_link import Lms2xxLink
from .constants import (
    MEASURING_MODE_DEFAULT,
    MEASURING_MODES,
    MODE_INSTALLATION,
    MODE_ON_REQUEST,
    RPL_READ_CONFIG,
    RPL_TYPE,
    RPL_VARIANT,
    RPL_WRITE_CONFIG,
    baud_to_mode,
)
from .lms_config import LmsConfig
from .replies import ConfigReply, ConfigWriteReply, TypeReply, VariantReply
from .status_block import StatusReply

log = logging.getLogger(__name__)

_PROBE_ATTEMPTS = 2  # per rate: one miss must not skip the right rate


@dataclasses.dataclass(frozen=True, slots=True)
class SensorInfo:
    """What initialisation found and set."""

    device_type: str
    found_baud: int | None  # the rate the sensor answered at first
    baud: int | None  # the rate it streams at
    angle_deg: int
    resolution_cdeg: int
    unit: str
    measuring_mode: int
    config_written: bool


async def initialise(link: Lms2xxLink) -> SensorInfo:
    """Run steps 1-5 on ``link``; typed errors from companion.errors on failure."""
    status = await find_baud(link)
    found_baud = link.sensor_baud
    if status.operating_mode != MODE_ON_REQUEST:
        await link.stop_streaming()
    type_reply = await link.request(
        requests.request_type(), RPL_TYPE, "type request (3Ah)", link.reply_timeout_s()
    )
    device_type = type_reply.text if isinstance(type_reply, TypeReply) else "unknown"
    link.health.device_type = device_type
    angle, resolution = await set_variant(link, status)
    config, written = await set_config(link)
    link.measuring_mode = config.measuring_mode
    await switch_baud(link)
    info = SensorInfo(
        device_type=device_type,
        found_baud=found_baud,
        baud=link.sensor_baud,
        angle_deg=angle,
        resolution_cdeg=resolution,
        unit=config.unit,
        measuring_mode=config.measuring_mode,
        config_written=written,
    )
    log.info("%s: initialised %s", link.description, info)
    return info


async def find_baud(link: Lms2xxLink) -> StatusReply:
    """The sensor's status at its current rate, trying the four rates when the port can."""
    transport = link.transport
    if not transport.can_set_baud:
        try:
            status = await link.status()
        except SensorTimeoutError as exc:
            raise SensorTimeoutError(
                f"no answer on {transport.description}: check the scanner's power, the "
                "converter's serial rate (the scanner starts at 9600 baud) and its wiring"
            ) from exc
        link.sensor_baud = status.baud or link.sensor_baud
        link.health.baud = link.sensor_baud
        return status
    candidates: list[int] = []
    for baud in (link.sensor_baud, *link.options.probe_order):
        if baud is not None and baud not in candidates:
            candidates.append(baud)
    last: SensorError | None = None
    for baud in candidates:
        await transport.set_baud(baud)
        await transport.discard_input()
        link.codec.reset()
        link.drain_replies()
        try:
            status = await link.status(
                attempts=_PROBE_ATTEMPTS, what=f"status request (31h) at {baud} baud"
            )
        except SensorTimeoutError as exc:
            last = exc
            continue
        link.sensor_baud = baud
        link.health.baud = baud
        log.info("%s: scanner answers at %d baud", transport.description, baud)
        return status
    rates = "/".join(str(b) for b in candidates)
    raise SensorTimeoutError(
        f"no answer at {rates} baud on {transport.description}: check power, cable, "
        "RS-232 vs RS-422 for 500 kBd"
    ) from last


async def set_variant(link: Lms2xxLink, status: StatusReply) -> tuple[int, int]:
    """3Bh when the status shows another angle/resolution; the active (angle, resolution)."""
    o = link.options
    if (status.angle_deg, status.resolution_cdeg) == (o.angle_deg, o.resolution_cdeg):
        return o.angle_deg, o.resolution_cdeg
    what = f"variant {o.angle_deg} deg / {o.resolution_cdeg / 100:g} deg (3Bh)"
    try:
        request = requests.set_variant(o.angle_deg, o.resolution_cdeg)
    except LocalUsageError as exc:
        raise ConfigError(str(exc)) from exc
    reply = await link.request(
        request, RPL_VARIANT, what, link.reply_timeout_s(o.mode_change_timeout_s)
    )
    if not isinstance(reply, VariantReply) or not reply.ok:
        raise SensorRejectedError(
            f"{link.description}: the scanner rejected {what}; it supports 100 or 180 deg "
            "at 1, 0.5 or 0.25 deg (0.25 deg only with 100 deg)"
        )
    return reply.angle_deg, reply.resolution_cdeg


def wanted_config(current: LmsConfig, link: Lms2xxLink) -> LmsConfig:
    """``current`` with the unit and measuring mode the options ask for."""
    o = link.options
    wanted = current if o.unit is None else current.with_unit(o.unit)
    if o.measuring_mode is not None:
        try:
            wanted = wanted.with_measuring_mode(o.measuring_mode)
        except LocalUsageError as exc:
            raise ConfigError(str(exc)) from exc
    return wanted


def unsupported_measuring_mode(description: str, measuring_mode: int) -> str:
    """Why a sensor set to ``measuring_mode`` is refused, and how to fix it."""
    modes = ", ".join(f"{m:02X}h" for m in MEASURING_MODES)
    return (
        f"{description}: the scanner is set to measuring mode {measuring_mode:02X}h "
        f"(configuration block D), which is not an LMS2xx measuring mode ({modes}), so its "
        "measured values cannot be decoded; set measuring_mode in the scanner's configuration "
        f"(e.g. measuring_mode = {MEASURING_MODE_DEFAULT} for the LMS291's default 8/80 m mode, "
        "or `selfprotect scan --measuring-mode`) and the client writes that mode at connect"
    )


async def set_config(link: Lms2xxLink) -> tuple[LmsConfig, bool]:
    """Read the configuration; write it only when unit or measuring mode differ. SensorError
    for a measuring mode the driver cannot decode that the options do not replace."""
    o = link.options
    reply = await link.request(
        requests.read_config(), RPL_READ_CONFIG, "read configuration (74h)", link.reply_timeout_s()
    )
    if not isinstance(reply, ConfigReply):
        raise RemoteProtocolError(f"{link.description}: configuration reply is {reply!r}")
    current = reply.config
    wanted = wanted_config(current, link)
    if wanted.measuring_mode not in MEASURING_MODES:
        # Only the sensor's own mode can be unknown (options.measuring_mode is checked). Every
        # B0h telegram would then be undecodable: refuse here, once, saying what to do, rather
        # than stream telegrams that are all skipped.
        raise SensorError(unsupported_measuring_mode(link.description, wanted.measuring_mode))
    if wanted == current:
        return current, False
    log.warning(
        "%s: writing configuration (unit %s -> %s, measuring mode %02Xh -> %02Xh): an EEPROM write",
        link.description,
        current.unit,
        wanted.unit,
        current.measuring_mode,
        wanted.measuring_mode,
    )
    await link.mode_change(MODE_INSTALLATION, "installation mode (20h 00h)", password=o.password)
    unit_changes = wanted.unit != current.unit
    timeout_s = o.unit_change_timeout_s if unit_changes else o.mode_change_timeout_s
    written = await link.request(
        requests.write_config(wanted),
        RPL_WRITE_CONFIG,
        "write configuration (77h)",
        link.reply_timeout_s(timeout_s),
        attempts=min(o.attempts, 3),
    )
    if not isinstance(written, ConfigWriteReply) or not written.ok:
        raise SensorRejectedError(
            f"{link.description}: the scanner rejected the configuration write (77h); check "
            "the installation-mode password and the requested unit/measuring mode"
        )
    # Leave installation mode: the sensor waits in request mode until streaming starts.
    await link.stop_streaming()
    return wanted, True


async def switch_baud(link: Lms2xxLink) -> None:
    """20h 40h/41h/42h/48h to the target rate, then the port follows and a status proves it."""
    o = link.options
    transport = link.transport
    target = o.target_baud
    if target is None or target == link.sensor_baud:
        return
    if not transport.can_set_baud and o.tcp_baud_policy == "skip":
        log.info(
            "%s: not switching the scanner to %d baud (the transport cannot follow)",
            transport.description,
            target,
        )
        return
    old = link.sensor_baud
    mode = baud_to_mode(target)
    # The reply comes at the old rate (PROTOCOL.md); only then does the port follow.
    try:
        await link.mode_change(mode, f"baud switch to {target} (20h {mode:02X}h)")
    except SensorTimeoutError:
        # The sensor may have switched and only its reply was lost: look at the new rate.
        if not transport.can_set_baud:
            raise
        log.info("%s: no reply to the baud switch; trying %d baud", link.description, target)
    await transport.set_baud(target)
    link.codec.reset()
    link.sensor_baud = target
    try:
        await link.status()
    except SensorTimeoutError as exc:
        if transport.can_set_baud and old is not None:
            await transport.set_baud(old)
        link.sensor_baud = old
        raise SensorTimeoutError(
            f"{transport.description}: no answer at {target} baud after the switch: does the "
            "adapter support this rate (500 kBd needs RS-422)?"
        ) from exc
    link.health.baud = target
