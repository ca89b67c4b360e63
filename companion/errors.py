"""The one error tree of selfprotect.

Every error the service raises on purpose derives from :class:`SelfProtectError`, so a caller can
catch the whole family, and each branch says who is at fault: the peer on the wire
(:class:`RemoteProtocolError`), our own misuse (:class:`LocalUsageError`), a configuration value
(:class:`ConfigError`), or a device/link that misbehaves at run time. Errors are chained with
``raise ... from`` so the original cause stays in the traceback.

Messages are written for a person on the flight line: name what is wrong and what to check.
"""

from __future__ import annotations


class SelfProtectError(Exception):
    """Root of every selfprotect error."""

    exit_code = 1  # the command line's status when it ends a command (companion.cli.main)


# -- configuration -------------------------------------------------------------------------------
class ConfigError(SelfProtectError):
    """A configuration file, key or value is wrong. The message names the key and the problem."""


EX_CONFIG = 78  # sysexits.h; systemd shows it as status=78/CONFIG


class StartConfigError(ConfigError):
    """The service's configuration stopped it before it started (`selfprotect run`): the same
    configuration stops every start, so the unit's ``RestartPreventExitStatus=78`` does not
    restart it. (Errors once running, a device or a link, keep status 1: restarted.)"""

    exit_code = EX_CONFIG


# -- protocol ------------------------------------------------------------------------------------
class ProtocolError(SelfProtectError):
    """A protocol was broken, by the peer or by us."""


class RemoteProtocolError(ProtocolError):
    """The peer sent something the protocol does not allow (bad reply, wrong command, ...)."""


class LocalUsageError(ProtocolError):
    """We asked a protocol object for something it cannot do (an invalid request, a bad value)."""


# -- devices and links ---------------------------------------------------------------------------
class DeviceError(SelfProtectError):
    """A device or link failed at run time."""


class TransportError(DeviceError):
    """A byte transport (serial port, TCP socket, UDP socket) could not be opened or failed."""


class TransportClosedError(TransportError):
    """The transport was closed by the peer or by us while it was in use."""


class SensorError(DeviceError):
    """The laser scanner did not behave as its manual says."""


class SensorTimeoutError(SensorError):
    """The scanner did not answer within the time its manual allows."""


class SensorRejectedError(SensorError):
    """The scanner answered, but refused the request (NAK, 'rejected' status, wrong password)."""


class EncoderError(DeviceError):
    """The mount's tilt encoder is silent, jumps, or its frames cannot be read."""


class AutopilotError(DeviceError):
    """The autopilot link failed or the autopilot refused what we asked."""


class AutopilotTimeoutError(AutopilotError):
    """The autopilot did not answer (no heartbeat, no COMMAND_ACK) in time."""


class CommandRejectedError(AutopilotError):
    """The autopilot answered a command with a result other than ACCEPTED."""


# -- recording -----------------------------------------------------------------------------------
class RecordingError(SelfProtectError):
    """A recording could not be written, or a file given for replay cannot be read."""
