"""The autopilot's own telemetry times (time_boot_ms), read against the companion's clock.

UDP may reorder or duplicate datagrams, and a router or a radio may hold telemetry back and
deliver it in a burst. Stamped on arrival alone, an older LOCAL_POSITION_NED would replace a
newer one, and a backlog of second-old attitude would count as fresh. So, per message stream:

- a message whose time_boot_ms is not newer than the stream's last accepted one is dropped
  (reordered or duplicated), unless the time went back more than :data:`RESTART_JUMP_S`: the
  autopilot restarted (or its millisecond counter wrapped), and the stream starts again;
- the stream's offset between the two clocks is estimated as the running minimum of
  (arrival - time_boot_ms): the least delay seen, allowed to creep up by
  :data:`CLOCK_DRIFT_ALLOWANCE` so that clocks running at slightly different rates are
  followed. A message arriving more than :data:`LATE_BOUND_S` after that (held back) is stamped
  as if it had arrived then: the pose's age is its real age (less that bound), and late data
  does not count as fresh. On time, a message keeps its arrival time, as before.

Pure arithmetic on the times given: replay feeds the same bytes at the same times and gets the
same stamps.
"""

from __future__ import annotations

import logging

log = logging.getLogger(__name__)

RESTART_JUMP_S = 5.0
"""A stream's time going back more than this (s) is a restarted autopilot, not reordering: no
datagram is held that long, and a restart resets time_boot_ms to about zero."""

LATE_BOUND_S = 0.1
"""A message delayed more than this (s) beyond the least delay its stream has shown is late:
stamped with its (mapped) source time plus this bound. Above a link's usual jitter (a few ms on
UDP, tens on a busy serial link), below the attitude staleness limit (0.3 s by default)."""

CLOCK_DRIFT_ALLOWANCE = 0.1
"""How fast (s per s) the offset estimate may rise. Two crystal clocks differ by well under 100
ppm, but a simulated autopilot's clock (PX4 SITL in Gazebo, ArduPilot SITL) runs at the
simulation's real-time factor, often 0.9-0.99 of the wall clock the companion reads: its
telemetry would look later and later, and after a few seconds stale. So the offset may rise by
up to 0.1 s a second (a real-time factor down to 0.9 is followed). A burst held back through a
stall of T seconds still shows its age less 0.1 T (1 s: 0.9 s late, far beyond the attitude's
0.3 s limit)."""


class _Stream:
    __slots__ = ("last_ms", "offset_at_s", "offset_s")

    def __init__(self, time_boot_ms: int, arrival_s: float) -> None:
        self.last_ms = time_boot_ms
        # the least (arrival - source time) seen, and when it was last updated
        self.offset_s = arrival_s - time_boot_ms * 1e-3
        self.offset_at_s = arrival_s


class TelemetryTimes:
    """Orders one autopilot's telemetry streams by their time_boot_ms and maps that onto the
    companion's clock (see the module docstring). ``reset`` when another vehicle is followed."""

    def __init__(self) -> None:
        self._streams: dict[int, _Stream] = {}
        self.restarts = 0  # streams started again after their time went back (restarts)

    def reset(self) -> None:
        self._streams.clear()

    def stamp(self, msg_id: int, time_boot_ms: int, arrival_s: float) -> float | None:
        """The companion time to stamp the message with (its arrival time, or earlier when it
        is late), or None: not newer than the last one accepted of its stream (drop it)."""
        stream = self._streams.get(msg_id)
        if stream is None:
            self._streams[msg_id] = _Stream(time_boot_ms, arrival_s)
            return arrival_s
        last_ms = stream.last_ms
        if time_boot_ms <= last_ms:
            if last_ms - time_boot_ms <= RESTART_JUMP_S * 1000.0:
                return None  # reordered or duplicated: older than what we already have
            self.restarts += 1
            log.info(
                "autopilot clock of message %d went back %.1f s (restarted?): stream reset",
                msg_id,
                (last_ms - time_boot_ms) * 1e-3,
            )
            # (the offset too: a restarted clock counts from about zero again)
            self._streams[msg_id] = _Stream(time_boot_ms, arrival_s)
            return arrival_s
        stream.last_ms = time_boot_ms
        source_s = time_boot_ms * 1e-3
        offset_s = min(
            stream.offset_s + CLOCK_DRIFT_ALLOWANCE * (arrival_s - stream.offset_at_s),
            arrival_s - source_s,
        )
        stream.offset_s = offset_s
        stream.offset_at_s = arrival_s
        latest_on_time_s = source_s + offset_s + LATE_BOUND_S
        return latest_on_time_s if arrival_s > latest_on_time_s else arrival_s
