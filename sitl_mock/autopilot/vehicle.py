"""The mock vehicle: a sans-I/O MAVLink 2 autopilot (PX4 or ArduCopter) over point-mass dynamics.

Bytes in (:meth:`MockVehicle.receive`), bytes out (:meth:`MockVehicle.data_to_send`), time moves
only in :meth:`MockVehicle.step`. Each named link (an onboard API link, a ground station link, ...)
has its own parser, sequence numbers and stream intervals, as each PX4 MAVLink instance has.
Messages are handled at the vehicle's current time, the end of the last step. Every message
received is recorded with how it was treated (:attr:`MockVehicle.log`).

The firmware rules are those of /work/shared/mavlink/NOTES.md; where the mock simplifies, the
docstring of the handler says so.
"""

from __future__ import annotations

import logging
import math
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.autopilot.session import frame_v2
from sitl_mock.autopilot import telemetry
from sitl_mock.autopilot.control import Targets
from sitl_mock.autopilot.fast_pack import pack_message
from sitl_mock.autopilot.flight import (
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    MAV_MODE_FLAG_SAFETY_ARMED,
    STREAM_MIN_RATE_HZ,
    Flight,
    MissionLeg,
    SigningConfig,
    VehicleConfig,
    VehicleEvent,
)
from sitl_mock.autopilot.personality import Behaviour, decode_param_value, encode_param_value
from sitl_mock.autopilot.record import ACCEPTED, REFUSED, MessageLog, MessageRecord
from sitl_mock.autopilot.setpoints import (
    SetpointDecision,
    SetpointFields,
    VehicleView,
    ardupilot_setpoint,
    px4_setpoint,
)

log = logging.getLogger(__name__)

Handled = tuple[str, str]  # (treatment, reason)

__all__ = ["MissionLeg", "MockVehicle", "SigningConfig", "VehicleConfig", "VehicleEvent"]

SIGNING_EPOCH_UNIX_S = 1_420_070_400  # 2015-01-01 00:00 UTC


@dataclass(slots=True)
class _Link:
    name: str
    mav: mavlink.MAVLink
    outbox: list[bytes] = field(default_factory=list)  # packed messages, in order
    intervals_s: dict[int, float] = field(default_factory=dict)  # msgid -> interval; <= 0 off
    next_due_s: dict[int, float] = field(default_factory=dict)
    # the earliest next_due_s of a stream that is on (-inf: not known, look at every stream)
    first_due_s: float = -math.inf
    bad_data: int = 0


class MockVehicle(Flight):
    """One simulated multicopter with a PX4 or ArduCopter MAVLink face."""

    def __init__(
        self,
        config: VehicleConfig,
        *,
        start_time_s: float = 0.0,
        message_log: MessageLog | None = None,
    ) -> None:
        self.log = message_log if message_log is not None else MessageLog()
        self._links: dict[str, _Link] = {}
        self._signing = config.signing
        super().__init__(config, start_time_s=start_time_s)

    # -- signing ---------------------------------------------------------------------------------
    def _signing_timestamp(self) -> int:
        assert self._signing is not None
        unix_s = self._signing.unix_time_s + (self._now_s - self._boot_s)
        return max(0, int((unix_s - SIGNING_EPOCH_UNIX_S) * 1e5))

    def _install_signing(self, lk: _Link) -> None:
        signing = self._signing
        if signing is None:
            return
        s = lk.mav.signing
        s.secret_key = signing.key
        s.link_id = signing.link_id & 0xFF
        s.sign_outgoing = True
        s.timestamp = max(int(s.timestamp or 0), self._signing_timestamp())
        accept_unsigned = not signing.require_signed
        s.allow_unsigned_callback = lambda _mav, _msgid: accept_unsigned

    def signature_rejects(self, link: str) -> int:
        """Messages on ``link`` dropped for a missing or bad signature."""
        s = self._links[link].mav.signing
        return int(s.reject_count)  # pymavlink counts unsigned and bad signatures here

    def _broadcast_statustext(self, severity: int, text: str) -> None:
        for lk in self._links.values():
            msg = lk.mav.statustext_encode(severity, text.encode()[:50])
            lk.outbox.append(pack_message(lk.mav, msg))

    def _after_step(self) -> None:
        if self._signing is not None:
            now_ts = self._signing_timestamp()
            for lk in self._links.values():
                lk.mav.signing.timestamp = max(int(lk.mav.signing.timestamp), now_ts)
        self._emit_streams()

    # -- links -----------------------------------------------------------------------------------
    def add_link(self, name: str) -> None:
        if name in self._links:
            return
        mav = mavlink.MAVLink(None, self.config.system_id, self.config.component_id)
        mav.robust_parsing = True
        link = _Link(name=name, mav=mav)
        for msgid, (_, interval, on) in telemetry.STREAMS.items():
            link.intervals_s[msgid] = interval if on else -1.0
            link.next_due_s[msgid] = self._now_s
        self._links[name] = link
        self._install_signing(link)

    @property
    def link_names(self) -> list[str]:
        return list(self._links)

    def bad_data_count(self, link: str) -> int:
        return self._links[link].bad_data

    def message_interval_s(self, link: str, msgid: int) -> float:
        """The interval a stream runs at on ``link`` (<= 0: off)."""
        return self._links[link].intervals_s.get(msgid, -1.0)

    def receive(self, link: str, data: bytes, *, datagram: bool = True) -> None:
        """Feed bytes that arrived on ``link``; bad bytes are counted and skipped.

        With ``datagram`` (UDP: one datagram holds whole messages) a truncated or corrupt tail is
        dropped, so it cannot swallow the start of the next datagram.
        """
        if link not in self._links:
            self.add_link(link)
        lk = self._links[link]
        try:
            messages = lk.mav.parse_buffer(data) or []
        except Exception as exc:  # pymavlink raises its own MAVError on broken input
            lk.bad_data += 1
            log.debug("link %s: unparseable input skipped: %s", link, exc)
            return
        if datagram and lk.mav.buf_len() > 0:
            lk.bad_data += 1
            lk.mav.buf = bytearray()
            lk.mav.buf_index = 0
            lk.mav.expected_length = mavlink.HEADER_LEN_V1 + 2
        for msg in messages:
            if msg.get_type() == "BAD_DATA":
                lk.bad_data += 1
                continue
            self._dispatch(lk, msg)

    def data_to_send(self, link: str) -> bytes:
        """Everything queued for ``link``, as one byte string."""
        return b"".join(self.messages_to_send(link))

    def messages_to_send(self, link: str) -> list[bytes]:
        """Everything queued for ``link``, one packed MAVLink message per item."""
        lk = self._links[link]
        out = lk.outbox
        lk.outbox = []
        return out

    # -- in-process controls (simulator, tests) --------------------------------------------------
    # -- internals: telemetry --------------------------------------------------------------------
    def _snapshot(self) -> telemetry.Snapshot:
        s = self._state
        base_mode = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
            MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0
        )
        if self.terminated:
            status = mavlink.MAV_STATE_FLIGHT_TERMINATION
        else:
            status = mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY
        if s.on_ground:
            landed = mavlink.MAV_LANDED_STATE_ON_GROUND
        elif self._mode.behaviour is Behaviour.TAKEOFF:
            landed = mavlink.MAV_LANDED_STATE_TAKEOFF
        elif self._mode.behaviour is Behaviour.LAND or self._rtl_landing:
            landed = mavlink.MAV_LANDED_STATE_LANDING
        else:
            landed = mavlink.MAV_LANDED_STATE_IN_AIR
        return telemetry.Snapshot(
            time_s=self._now_s - self._boot_s,
            position_ned_m=s.position_ned_m,
            velocity_ned_m_s=s.velocity_ned_m_s,
            accel_ned_m_s2=s.accel_ned_m_s2,
            roll_rad=self._roll_rad,
            pitch_rad=self._pitch_rad,
            yaw_rad=s.yaw_rad,
            rates_rad_s=self._rates,
            autopilot=self.personality.autopilot,
            base_mode=base_mode,
            custom_mode=self._mode.custom_mode,
            system_status=status,
            landed_state=landed,
            home_lat_deg=self.config.home_lat_deg,
            home_lon_deg=self.config.home_lon_deg,
            home_alt_m=self.config.home_alt_m,
        )

    def _emit_streams(self) -> None:
        snap: telemetry.Snapshot | None = None
        for lk in self._links.values():
            if self._now_s + 1e-9 < lk.first_due_s:
                continue  # no stream due on this link (most steps: the fastest runs at 50 Hz)
            mav = lk.mav
            signed = mav.signing.sign_outgoing
            first_due = math.inf
            for msgid, interval in lk.intervals_s.items():
                if interval <= 0.0:
                    continue
                if self._now_s + 1e-9 < lk.next_due_s[msgid]:
                    first_due = min(first_due, lk.next_due_s[msgid])
                    continue
                snap = snap or self._snapshot()
                fast = None if signed else telemetry.FAST_PAYLOADS.get(msgid)
                if fast is not None:  # what pack_message makes of the encoder's message
                    payload, crc_extra = fast
                    lk.outbox.append(
                        frame_v2(
                            msgid,
                            crc_extra,
                            payload(snap),
                            seq=mav.seq,
                            system_id=mav.srcSystem,
                            component_id=mav.srcComponent,
                        )
                    )
                else:
                    lk.outbox.append(pack_message(mav, telemetry.STREAMS[msgid][0](mav, snap)))
                # keep the phase, but do not burst to catch up after a long step
                due = lk.next_due_s[msgid] + interval
                lk.next_due_s[msgid] = due if due > self._now_s else self._now_s + interval
                first_due = min(first_due, lk.next_due_s[msgid])
            lk.first_due_s = first_due

    def _send(self, lk: _Link, msg: Any) -> None:
        lk.outbox.append(pack_message(lk.mav, msg))

    # -- internals: message handling -------------------------------------------------------------
    def _dispatch(self, lk: _Link, msg: Any) -> None:
        name = msg.get_type()
        handler = _HANDLERS.get(name)
        if handler is None:
            treatment, reason = REFUSED, "message not handled by the mock"
        else:
            try:
                treatment, reason = handler(self, lk, msg)
            except (ValueError, TypeError, OverflowError) as exc:
                # a field the firmware could not use (NaN where an int belongs, ...)
                treatment, reason = REFUSED, f"bad field value: {exc}"
            except Exception as exc:  # input from the wire must never take the vehicle down
                log.warning("link %s: %s not handled: %r", lk.name, name, exc, exc_info=True)
                treatment, reason = REFUSED, f"mock error: {exc!r}"
        fields = {k: v for k, v in msg.to_dict().items() if k != "mavpackettype"}
        self.log.add(
            MessageRecord(
                time_s=self._now_s,
                link=lk.name,
                src_system=msg.get_srcSystem(),
                src_component=msg.get_srcComponent(),
                msgid=msg.get_msgId(),
                name=name,
                fields=fields,
                treatment=treatment,
                reason=reason,
            )
        )

    def _for_us(self, target_system: int, target_component: int) -> bool:
        return target_system in (0, self.config.system_id) and target_component in (
            0,
            self.config.component_id,
        )

    def _on_heartbeat(self, lk: _Link, msg: Any) -> Handled:
        return ACCEPTED, ""

    def _on_setpoint(self, lk: _Link, msg: Any) -> Handled:
        fields = SetpointFields.from_message(msg)
        view = VehicleView(
            system_id=self.config.system_id,
            component_id=self.config.component_id,
            position_ned_m=self._state.position_ned_m,
            roll_rad=self._roll_rad,
            pitch_rad=self._pitch_rad,
            yaw_rad=self._state.yaw_rad,
        )
        behaviour = self._mode.behaviour
        decision: SetpointDecision
        if self.personality.is_px4:
            decision = px4_setpoint(fields, view, self.params.get("MAV_FWDEXTSP", 1) == 1)
            if decision.stream:
                if self._now_s - self._last_stream_s > 1.0 / STREAM_MIN_RATE_HZ:
                    self._stream_start_s = self._now_s
                self._last_stream_s = self._now_s
            if decision.targets is None:
                return REFUSED, decision.reason
            if behaviour is not Behaviour.OFFBOARD:
                return REFUSED, "not in OFFBOARD: counted for the offboard stream only"
            self._ext_targets = decision.targets
            self._last_ext_setpoint_s = self._now_s
            return ACCEPTED, ""
        decision = ardupilot_setpoint(fields, view, behaviour is Behaviour.GUIDED)
        if decision.stop:
            self._ext_targets = Targets(velocity_ned_m_s=np.zeros(3))
            self._guided_submode = ""
            self._event("guided_stop", decision.reason)
            return REFUSED, decision.reason
        if decision.targets is None:
            return REFUSED, decision.reason
        self._ext_targets = decision.targets
        self._guided_submode = decision.submode
        self._guided_timed_out = False
        self._last_ext_setpoint_s = self._now_s
        return ACCEPTED, ""

    def _on_command_long(self, lk: _Link, msg: Any) -> Handled:
        if not self._for_us(msg.target_system, msg.target_component):
            return REFUSED, "addressed to another system/component"
        params = (
            msg.param1,
            msg.param2,
            msg.param3,
            msg.param4,
            msg.param5,
            msg.param6,
            msg.param7,
        )
        return self._command(lk, msg, int(msg.command), [float(p) for p in params])

    def _on_command_int(self, lk: _Link, msg: Any) -> Handled:
        if not self._for_us(msg.target_system, msg.target_component):
            return REFUSED, "addressed to another system/component"
        params = [msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z]
        return self._command(lk, msg, int(msg.command), [float(p) for p in params])

    def _command(self, lk: _Link, msg: Any, command: int, p: list[float]) -> Handled:
        handler = _COMMANDS.get(command)
        if handler is None:
            result, reason = mavlink.MAV_RESULT_UNSUPPORTED, "command not supported"
        else:
            try:
                result, reason = handler(self, lk, p)
            except (ValueError, OverflowError, struct.error) as exc:
                # NaN, inf or out-of-range numbers where the command needs an id or a count
                result, reason = mavlink.MAV_RESULT_DENIED, f"bad parameter: {exc}"
            except Exception as exc:  # a mock bug must not leave the sender without its ACK
                log.warning("link %s: command %d failed: %r", lk.name, command, exc, exc_info=True)
                result, reason = mavlink.MAV_RESULT_FAILED, f"mock error: {exc!r}"
        ack = lk.mav.command_ack_encode(
            command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )
        self._send(lk, ack)
        if result == mavlink.MAV_RESULT_ACCEPTED:
            return ACCEPTED, reason
        return REFUSED, reason or f"MAV_RESULT {result}"

    # commands: each returns (MAV_RESULT, reason)
    def _cmd_set_message_interval(self, lk: _Link, p: list[float]) -> tuple[int, str]:
        msgid, interval_us = int(p[0]), p[1]
        if msgid not in telemetry.STREAMS:
            return mavlink.MAV_RESULT_DENIED, f"message {msgid} cannot be streamed"
        if interval_us < 0:
            lk.intervals_s[msgid] = -1.0
        elif interval_us == 0:
            lk.intervals_s[msgid] = telemetry.STREAMS[msgid][1]
        else:
            lk.intervals_s[msgid] = interval_us / 1e6
        lk.next_due_s[msgid] = self._now_s
        lk.first_due_s = -math.inf
        return mavlink.MAV_RESULT_ACCEPTED, ""

    def _cmd_get_message_interval(self, lk: _Link, p: list[float]) -> tuple[int, str]:
        msgid = int(p[0])
        interval = lk.intervals_s.get(msgid)
        interval_us = 0 if interval is None else (-1 if interval <= 0 else int(interval * 1e6))
        self._send(lk, lk.mav.message_interval_encode(msgid, interval_us))
        return mavlink.MAV_RESULT_ACCEPTED, ""

    def _cmd_request_message(self, lk: _Link, p: list[float]) -> tuple[int, str]:
        msgid = int(p[0])
        if msgid == telemetry.MSG_AUTOPILOT_VERSION:
            self._send(lk, self._autopilot_version(lk))
        elif msgid in telemetry.STREAMS:
            self._send(lk, telemetry.STREAMS[msgid][0](lk.mav, self._snapshot()))
        else:
            return mavlink.MAV_RESULT_DENIED, f"message {msgid} cannot be requested"
        return mavlink.MAV_RESULT_ACCEPTED, ""

    def _cmd_autopilot_capabilities(self, lk: _Link, p: list[float]) -> tuple[int, str]:
        self._send(lk, self._autopilot_version(lk))
        return mavlink.MAV_RESULT_ACCEPTED, ""

    def _cmd_get_home(self, lk: _Link, p: list[float]) -> tuple[int, str]:
        self._send(lk, telemetry.home_position(lk.mav, self._snapshot()))
        return mavlink.MAV_RESULT_ACCEPTED, ""

    def _autopilot_version(self, lk: _Link) -> Any:
        caps = (
            mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
            | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
            | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
            | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        )
        if self.personality.bytewise_params:
            caps |= mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
            version = (1 << 24) | (15 << 16) | (0 << 8) | 255  # 1.15.0 release
        else:
            caps |= mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
            version = (4 << 24) | (5 << 16) | (0 << 8) | 255  # 4.5.0 official
        zeros8 = [0] * 8
        return lk.mav.autopilot_version_encode(
            caps, version, 0, 0, 0, zeros8, zeros8, zeros8, 0, 0, 0x5EED0000 + self.config.system_id
        )

    # parameters
    def _param_value(self, lk: _Link, name: str) -> Any:
        names = list(self.params)
        ptype = self._param_types.get(name, 9)
        wire = encode_param_value(self.params[name], ptype, self.personality.bytewise_params)
        return lk.mav.param_value_encode(name.encode(), wire, ptype, len(names), names.index(name))

    def _on_param_request_list(self, lk: _Link, msg: Any) -> Handled:
        if not self._for_us(msg.target_system, msg.target_component):
            return REFUSED, "addressed to another system/component"
        for name in self.params:
            self._send(lk, self._param_value(lk, name))
        return ACCEPTED, ""

    def _on_param_request_read(self, lk: _Link, msg: Any) -> Handled:
        if not self._for_us(msg.target_system, msg.target_component):
            return REFUSED, "addressed to another system/component"
        names = list(self.params)
        if msg.param_index >= 0:
            if msg.param_index >= len(names):
                return REFUSED, f"no parameter at index {msg.param_index}"
            name = names[msg.param_index]
        else:
            name = str(msg.param_id)
            if name not in self.params:
                return REFUSED, f"no parameter {name!r}"
        self._send(lk, self._param_value(lk, name))
        return ACCEPTED, ""

    def _on_param_set(self, lk: _Link, msg: Any) -> Handled:
        if not self._for_us(msg.target_system, msg.target_component):
            return REFUSED, "addressed to another system/component"
        name = str(msg.param_id)
        if name not in self.params:
            return REFUSED, f"no parameter {name!r}"
        ptype = self._param_types[name]
        value = decode_param_value(float(msg.param_value), ptype, self.personality.bytewise_params)
        spec = next(s for s in self.personality.params if s.name == name)
        if not math.isfinite(value) or not spec.min_value <= value <= spec.max_value:
            # the value is refused; the reply carries the unchanged value
            self._send(lk, self._param_value(lk, name))
            return REFUSED, f"{name} = {value:g} outside [{spec.min_value:g}, {spec.max_value:g}]"
        self.params[name] = value
        self._send(lk, self._param_value(lk, name))
        return ACCEPTED, ""

    def _on_ping(self, lk: _Link, msg: Any) -> Handled:
        if msg.target_system != 0:
            return ACCEPTED, "ping response noted"
        reply = lk.mav.ping_encode(
            msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()
        )
        self._send(lk, reply)
        return ACCEPTED, ""

    def _on_timesync(self, lk: _Link, msg: Any) -> Handled:
        if msg.tc1 != 0:
            return ACCEPTED, "timesync response noted"
        now_ns = int((self._now_s - self._boot_s) * 1e9)
        self._send(lk, lk.mav.timesync_encode(now_ns, msg.ts1))
        return ACCEPTED, ""

    def _on_setup_signing(self, lk: _Link, msg: Any) -> Handled:
        """SETUP_SIGNING (256): install the key on every link; an all-zero key turns signing off."""
        if not self._for_us(msg.target_system, msg.target_component):
            return REFUSED, "addressed to another system/component"
        key = bytes(msg.secret_key)
        if not any(key):
            self._signing = None
            for other in self._links.values():
                other.mav.signing.secret_key = None
                other.mav.signing.sign_outgoing = False
            return ACCEPTED, "signing disabled"
        unix_s = SIGNING_EPOCH_UNIX_S + int(msg.initial_timestamp) / 1e5
        require = self._signing.require_signed if self._signing is not None else True
        self._signing = SigningConfig(
            key=key,
            require_signed=require,
            unix_time_s=unix_s - (self._now_s - self._boot_s),
            link_id=0,
        )
        for other in self._links.values():
            self._install_signing(other)
        return ACCEPTED, ""

    def _on_set_mode(self, lk: _Link, msg: Any) -> Handled:
        """SET_MODE (11), deprecated but still sent by some tools: same rules as DO_SET_MODE."""
        if msg.target_system not in (0, self.config.system_id):
            return REFUSED, "addressed to another system"
        if self.personality.is_px4:
            main_mode = (msg.custom_mode >> 16) & 0xFF
            sub_mode = (msg.custom_mode >> 24) & 0xFF
            p = [float(msg.base_mode), float(main_mode), float(sub_mode), 0.0, 0.0, 0.0, 0.0]
        else:
            p = [float(msg.base_mode), float(msg.custom_mode), 0.0, 0.0, 0.0, 0.0, 0.0]
        result, reason = self._cmd_set_mode(p)
        return (ACCEPTED, reason) if result == mavlink.MAV_RESULT_ACCEPTED else (REFUSED, reason)


def _flight(
    method: Callable[[Flight, list[float]], tuple[int, str]],
) -> Callable[[MockVehicle, _Link, list[float]], tuple[int, str]]:
    """A flight-stack command as a MAVLink command handler (the link does not matter to it)."""
    return lambda vehicle, lk, p: method(vehicle, p)


_HANDLERS: dict[str, Callable[[MockVehicle, _Link, Any], Handled]] = {
    "HEARTBEAT": MockVehicle._on_heartbeat,
    "SET_POSITION_TARGET_LOCAL_NED": MockVehicle._on_setpoint,
    "COMMAND_LONG": MockVehicle._on_command_long,
    "COMMAND_INT": MockVehicle._on_command_int,
    "PARAM_REQUEST_LIST": MockVehicle._on_param_request_list,
    "PARAM_REQUEST_READ": MockVehicle._on_param_request_read,
    "PARAM_SET": MockVehicle._on_param_set,
    "PING": MockVehicle._on_ping,
    "TIMESYNC": MockVehicle._on_timesync,
    "SET_MODE": MockVehicle._on_set_mode,
    "SETUP_SIGNING": MockVehicle._on_setup_signing,
}

_COMMANDS: dict[int, Callable[[MockVehicle, _Link, list[float]], tuple[int, str]]] = {
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM: _flight(Flight._cmd_arm),
    mavlink.MAV_CMD_DO_SET_MODE: _flight(Flight._cmd_set_mode),
    mavlink.MAV_CMD_NAV_TAKEOFF: _flight(Flight._cmd_takeoff),
    mavlink.MAV_CMD_NAV_LAND: _flight(Flight._cmd_land),
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: _flight(Flight._cmd_rtl),
    mavlink.MAV_CMD_MISSION_START: _flight(Flight._cmd_mission_start),
    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: MockVehicle._cmd_set_message_interval,
    mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: MockVehicle._cmd_get_message_interval,
    mavlink.MAV_CMD_REQUEST_MESSAGE: MockVehicle._cmd_request_message,
    mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: MockVehicle._cmd_autopilot_capabilities,
    mavlink.MAV_CMD_GET_HOME_POSITION: MockVehicle._cmd_get_home,
}
