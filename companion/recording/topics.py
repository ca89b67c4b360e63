"""The channels of a recording: one topic per byte stream and per kind of decision.

Raw byte channels carry exactly the bytes that crossed the wire, one MCAP message per read or
write, ``log_time`` = the companion-clock time (ns) at which they arrived or left; their message
encoding is ``application/octet-stream`` with no schema. Scanner ``rx`` reads that complete no
telegram are joined to the next read that does (one message per telegram, roughly, stamped with
the arrival of its last byte: the stamp the live reader gave it; see
:mod:`companion.daemon.taps`); older recordings have one message per read, and both replay the
same way. Encoder frames use a small binary layout
(:func:`companion.recording.recorder.encode_can_frame`). Decisions and events are JSON with a JSON
schema, so log viewers show them as fields.
"""

from __future__ import annotations

RAW_ENCODING = "application/octet-stream"
CAN_ENCODING = "application/x-selfprotect-can"

MAVLINK_RX = "/mavlink/rx"  # autopilot -> companion
MAVLINK_TX = "/mavlink/tx"  # companion -> autopilot
ENCODER_FRAMES = "/encoder/frames"  # CAN frames from the tilt encoder
DECISIONS = "/decisions"  # one JSON object per processed scan
EVENTS = "/events"  # health transitions, takeovers, hand-backs, mode changes
POSES = "/poses"  # the pose samples the live link used (replay feeds these, any backend)
TIMERS = "/timers"  # when the link's timer and the daemon's tick ran (replay runs them then)

# Metadata ("selfprotect" record): "1" when each /mavlink/rx message held whole frames (a UDP
# link), "0" for a byte stream cut at read boundaries (serial, TCP); replay parses them the same
# way. Recordings without it came from UDP or in-memory links.
MAVLINK_DATAGRAMS_KEY = "mavlink_datagrams"


def scanner_rx(name: str) -> str:
    """Bytes the scanner ``name`` sent to us."""
    return f"/scanner/{name}/rx"


def scanner_tx(name: str) -> str:
    """Bytes we sent to the scanner ``name`` (initialisation requests)."""
    return f"/scanner/{name}/tx"


def scanner_name(topic: str) -> str | None:
    """The scanner name of a scanner byte topic, else None."""
    parts = topic.split("/")
    if len(parts) == 4 and parts[1] == "scanner" and parts[3] in ("rx", "tx"):
        return parts[2]
    return None
