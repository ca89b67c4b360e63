"""The mock vehicle's flight stack: modes, controller, failsafes and dynamics, without MAVLink.

:class:`Flight` is what the firmware does; :class:`sitl_mock.autopilot.vehicle.MockVehicle` adds
the MAVLink face (links, parsing, telemetry, parameters on the wire). Commands are methods that
take COMMAND_LONG's seven parameters and return (MAV_RESULT, reason), following the rules of
/work/shared/mavlink/NOTES.md for each personality. Time moves only in :meth:`Flight.step`.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.types import PoseSample
from sitl_mock.autopilot.control import ControllerGains, Targets, accel_command_ned_m_s2
from sitl_mock.autopilot.dynamics import (
    DynamicsParams,
    Vec3,
    VehicleState,
    attitude_from_accel,
    clip_norm,
    drag_accel_ned_m_s2,
    norm3,
    step_dynamics,
)
from sitl_mock.autopilot.personality import (
    PX4_OFFBOARD_LOSS_ACTIONS,
    Behaviour,
    Mode,
    Personality,
    px4_custom_mode,
)

MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128
ARM_FORCE_MAGIC = 21196
STREAM_MIN_RATE_HZ = 2.0  # PX4: OFFBOARD needs setpoints at >= 2 Hz ...
STREAM_MIN_AGE_S = 1.0  # ... for about a second before the switch
LAND_SPEED_M_S = 0.7
RTL_SPEED_M_S = 5.0
YAW_RATE_LIMIT_RAD_S = math.radians(90.0)
HOLD_CAPTURE_SPEED_M_S = 0.3
POSE_HISTORY_LEN = 1000
_RECENT_STEPS = 8  # Flight.pose_at: steps searched back from the newest before bisecting


@dataclass(frozen=True, slots=True)
class MissionLeg:
    """Fly at ``velocity_ned_m_s`` for ``duration_s`` (None: until the mode changes)."""

    velocity_ned_m_s: tuple[float, float, float]
    duration_s: float | None = None


@dataclass(frozen=True, slots=True)
class SigningConfig:
    """MAVLink 2 signing on every link (NOTES.md, "Signing and topology").

    ``unix_time_s`` is the wall-clock time at the vehicle's start (the edge passes time.time()):
    signature timestamps count 10 us units since 2015-01-01 from there, so a peer that checks
    them against its own clock accepts ours.
    """

    key: bytes
    require_signed: bool = True
    unix_time_s: float = 0.0
    link_id: int = 0


@dataclass(frozen=True, slots=True)
class VehicleConfig:
    personality: Personality
    system_id: int = 1
    component_id: int = 1
    dynamics: DynamicsParams = field(default_factory=DynamicsParams)
    gains: ControllerGains = field(default_factory=ControllerGains)
    mission: tuple[MissionLeg, ...] = (MissionLeg((5.0, 0.0, 0.0)),)
    home_lat_deg: float = 47.397742
    home_lon_deg: float = 8.545594
    home_alt_m: float = 488.0
    # start in the air, armed, flying the mission (as a simulator does "after takeoff")
    armed_in_mission: bool = False
    start_position_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    start_yaw_rad: float = 0.0
    signing: SigningConfig | None = None


@dataclass(frozen=True, slots=True)
class VehicleEvent:
    time_s: float
    kind: str  # "mode", "arm", "disarm", "failsafe", "guided_timeout", "statustext", ...
    text: str


def _exact_mode_number(value: float) -> int | None:
    """``value`` as a PX4 main/sub mode number (a whole number 0..255), else None.

    Raises ValueError for NaN and OverflowError for infinities, as ``int()`` does (the command
    handler answers those DENIED: "bad parameter").
    """
    number = int(value)
    if number != value or not 0 <= number <= 0xFF:
        return None
    return number


class Flight:
    """One simulated multicopter: the firmware's behaviour, on an explicit clock."""

    def __init__(
        self,
        config: VehicleConfig,
        *,
        start_time_s: float = 0.0,
    ) -> None:
        self.config = config
        self.personality = config.personality
        self._boot_s = start_time_s
        self._now_s = start_time_s
        self.params: dict[str, float] = {
            p.name: float(p.default) for p in config.personality.params
        }
        self._param_types = {p.name: p.param_type for p in config.personality.params}
        self.events: list[VehicleEvent] = []
        self.mode_history: list[tuple[float, str]] = []
        self.armed = False
        self.terminated = False
        self._state = VehicleState(
            position_ned_m=np.array(config.start_position_ned_m, dtype=np.float64),
            yaw_rad=config.start_yaw_rad,
            on_ground=config.start_position_ned_m[2] >= 0.0,
        )
        self._roll_rad = 0.0
        self._pitch_rad = 0.0
        self._rates = (0.0, 0.0, 0.0)
        self._pose_history: deque[PoseSample] = deque(maxlen=POSE_HISTORY_LEN)
        # mode-specific state
        self._hold_position: Vec3 | None = None
        self._altitude_hold_m = 0.0
        self._takeoff_altitude_m = 2.5
        self._mission_elapsed_s = 0.0
        # the current mission leg's targets, made once per leg (they are read, never changed)
        self._leg_targets: tuple[tuple[float, float, float], Targets] | None = None
        self._dt_s = 0.0
        self._rtl_landing = False
        self._ext_targets: Targets | None = None  # OFFBOARD / GUIDED targets in use
        self._guided_submode = ""
        self._guided_takeoff = False
        self._last_ext_setpoint_s = -math.inf
        self._stream_start_s = -math.inf
        self._last_stream_s = -math.inf
        self._guided_timed_out = False
        self._yaw_target_rad = config.start_yaw_rad
        boot = self.personality.mission_mode if config.armed_in_mission else None
        self._mode = self.personality.mode_by_name(boot or self.personality.boot_mode)
        self._record_mode()
        if config.armed_in_mission:
            self._start_in_mission()
        self._remember_pose()

    # -- public state ----------------------------------------------------------------------------
    @property
    def now_s(self) -> float:
        return self._now_s

    @property
    def mode(self) -> Mode:
        return self._mode

    @property
    def state(self) -> VehicleState:
        return self._state

    @property
    def system_id(self) -> int:
        return self.config.system_id

    def pose(self) -> PoseSample:
        return PoseSample(
            time_s=self._now_s,
            position_ned_m=self._state.position_ned_m.copy(),
            velocity_ned_m_s=self._state.velocity_ned_m_s.copy(),
            roll_rad=self._roll_rad,
            pitch_rad=self._pitch_rad,
            yaw_rad=self._state.yaw_rad,
        )

    def last_pose(self) -> PoseSample:
        """The pose at the end of the last step, as :meth:`pose` gives it, without a new copy:
        the sample the history keeps (read it, do not change its arrays)."""
        return self._pose_history[-1]

    def pose_at(self, time_s: float) -> PoseSample:
        """The truth pose at ``time_s``, interpolated between steps (extrapolated past the ends)."""
        a, b = self._bracket(time_s)
        if b is None:
            return _extrapolate(a, time_s)
        w = (time_s - a.time_s) / (b.time_s - a.time_s)
        # a + w (b - a) element by element in plain floats: the IEEE operations numpy's
        # expressions on the 3-vectors did, without their per-call cost (the mock LMS291 asks
        # for three poses a scan)
        pa, pb = a.position_ned_m.tolist(), b.position_ned_m.tolist()
        va, vb = a.velocity_ned_m_s.tolist(), b.velocity_ned_m_s.tolist()
        return PoseSample(
            time_s=time_s,
            position_ned_m=np.array([x + w * (y - x) for x, y in zip(pa, pb, strict=True)]),
            velocity_ned_m_s=np.array([x + w * (y - x) for x, y in zip(va, vb, strict=True)]),
            roll_rad=a.roll_rad + w * (b.roll_rad - a.roll_rad),
            pitch_rad=a.pitch_rad + w * (b.pitch_rad - a.pitch_rad),
            yaw_rad=a.yaw_rad + w * _wrap(b.yaw_rad - a.yaw_rad),
        )

    def position_attitude_at(
        self, time_s: float
    ) -> tuple[float, float, float, float, float, float]:
        """(north, east, down, roll, pitch, yaw) of :meth:`pose_at` as plain floats (the same
        operations), without the sample's arrays: what a scanner's pose is made of."""
        a, b = self._bracket(time_s)
        px, py, pz = a.position_ned_m.tolist()
        if b is None:
            dt = time_s - a.time_s
            vx, vy, vz = a.velocity_ned_m_s.tolist()
            return (
                px + vx * dt, py + vy * dt, pz + vz * dt, a.roll_rad, a.pitch_rad, a.yaw_rad
            )  # fmt: skip
        w = (time_s - a.time_s) / (b.time_s - a.time_s)
        qx, qy, qz = b.position_ned_m.tolist()
        return (
            px + w * (qx - px),
            py + w * (qy - py),
            pz + w * (qz - pz),
            a.roll_rad + w * (b.roll_rad - a.roll_rad),
            a.pitch_rad + w * (b.pitch_rad - a.pitch_rad),
            a.yaw_rad + w * _wrap(b.yaw_rad - a.yaw_rad),
        )

    def _bracket(self, time_s: float) -> tuple[PoseSample, PoseSample | None]:
        """The remembered poses either side of ``time_s``; (end, None) past either end."""
        history = self._pose_history
        if time_s >= history[-1].time_s or len(history) == 1:
            return history[-1], None
        if time_s <= history[0].time_s:
            return history[0], None
        # the mock LMS291 asks for times within the last few steps: look there first
        hi = len(history) - 1
        for _ in range(_RECENT_STEPS):
            if history[hi - 1].time_s <= time_s:
                break
            hi -= 1
        lo = hi - 1 if history[hi - 1].time_s <= time_s else 0
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if history[mid].time_s <= time_s:
                lo = mid
            else:
                hi = mid
        return history[lo], history[hi]

    def set_mode(self, name: str) -> None:
        self._enter_mode(self.personality.mode_by_name(name))

    def set_param(self, name: str, value: float) -> None:
        self.params[name] = float(value)

    # -- time ------------------------------------------------------------------------------------
    def step(self, dt_s: float) -> None:
        """Advance time by ``dt_s``: failsafes, controller, dynamics, telemetry."""
        if dt_s <= 0.0:
            return
        # rounded to the nanosecond so that 100 steps of 0.01 s make exactly 1 s
        self._now_s = round(self._now_s + dt_s, 9)
        self._dt_s = dt_s
        self._check_failsafes()
        accel_cmd, yaw_target = self._controller()
        yaw = self._slew_yaw(yaw_target, dt_s)
        prev_roll, prev_pitch, prev_yaw = self._roll_rad, self._pitch_rad, self._state.yaw_rad
        thrust_on = self.armed and not self.terminated
        self._state = step_dynamics(
            self._state,
            accel_cmd,
            dt_s,
            self.config.dynamics,
            thrust_on=thrust_on,
            yaw_rad=yaw,
        )
        if thrust_on:
            roll, pitch = attitude_from_accel(self._state.accel_ned_m_s2, self._state.yaw_rad)
            limit = self.config.dynamics.max_tilt_rad
            self._roll_rad = max(-limit, min(limit, roll))
            self._pitch_rad = max(-limit, min(limit, pitch))
        else:
            self._roll_rad = self._pitch_rad = 0.0
        self._rates = (
            (self._roll_rad - prev_roll) / dt_s,
            (self._pitch_rad - prev_pitch) / dt_s,
            _wrap(self._state.yaw_rad - prev_yaw) / dt_s,
        )
        self._after_motion()
        self._remember_pose()
        self._after_step()

    # -- internals: modes ------------------------------------------------------------------------
    def _record_mode(self) -> None:
        self.mode_history.append((self._now_s, self._mode.name))

    def _event(self, kind: str, text: str) -> None:
        self.events.append(VehicleEvent(self._now_s, kind, text))

    def _statustext(self, severity: int, text: str) -> None:
        self._event("statustext", text)
        self._broadcast_statustext(severity, text)

    # hooks for the MAVLink face (MockVehicle)
    def _broadcast_statustext(self, severity: int, text: str) -> None:
        """Send a STATUSTEXT to every link (nothing here: no links)."""

    def _after_step(self) -> None:
        """Runs at the end of every step (telemetry goes out here)."""

    def _enter_mode(self, mode: Mode) -> None:
        if mode == self._mode:
            return
        self._mode = mode
        self._hold_position = None
        self._rtl_landing = False
        behaviour = mode.behaviour
        if behaviour is Behaviour.ALTITUDE:
            self._altitude_hold_m = float(self._state.position_ned_m[2])
        if behaviour in (Behaviour.OFFBOARD, Behaviour.GUIDED):
            # until a setpoint arrives (PX4) / guided init (ArduCopter): stop and hold
            self._ext_targets = None
            self._guided_submode = ""
            self._guided_takeoff = False
            self._guided_timed_out = False
        self._record_mode()
        self._event("mode", mode.name)

    def _start_in_mission(self) -> None:
        self.armed = True
        velocity = np.array(self._mission_leg_velocity() or (0.0, 0.0, 0.0), dtype=np.float64)
        self._state = VehicleState(
            position_ned_m=np.array(self.config.start_position_ned_m, dtype=np.float64),
            velocity_ned_m_s=velocity,
            # already cruising: the controller is holding the drag off
            accel_ned_m_s2=-drag_accel_ned_m_s2(velocity, self.config.dynamics),
            yaw_rad=self.config.start_yaw_rad,
            on_ground=False,
        )

    def _mission_leg_velocity(self) -> tuple[float, float, float] | None:
        elapsed = self._mission_elapsed_s
        for leg in self.config.mission:
            if leg.duration_s is None or elapsed < leg.duration_s:
                return leg.velocity_ned_m_s
            elapsed -= leg.duration_s
        return None

    # -- internals: control ----------------------------------------------------------------------
    def _hold_targets(self) -> Targets:
        """Brake to a stop, then hold the position where the vehicle stopped."""
        speed = norm3(self._state.velocity_ned_m_s)
        if self._hold_position is None and speed < HOLD_CAPTURE_SPEED_M_S:
            self._hold_position = self._state.position_ned_m.copy()
        if self._hold_position is None:
            return Targets(velocity_ned_m_s=np.zeros(3))
        return Targets(position_ned_m=self._hold_position.copy())

    def _controller(self) -> tuple[Vec3, float]:
        """(acceleration command, yaw target) for the current mode."""
        s = self._state
        behaviour = self._mode.behaviour
        yaw_target = self._yaw_target_rad
        targets: Targets
        if behaviour is Behaviour.MANUAL:
            targets = Targets(accel_ned_m_s2=np.zeros(3))
        elif behaviour is Behaviour.ALTITUDE:
            targets = Targets(
                position_ned_m=np.array([math.nan, math.nan, self._altitude_hold_m]),
                accel_ned_m_s2=np.array([0.0, 0.0, math.nan]),
            )
        elif behaviour is Behaviour.HOLD:
            targets = self._hold_targets()
        elif behaviour is Behaviour.TAKEOFF:
            if self._hold_position is None:
                self._hold_position = s.position_ned_m.copy()
            pos = self._hold_position.copy()
            pos[2] = -self._takeoff_altitude_m
            targets = Targets(position_ned_m=pos)
        elif behaviour is Behaviour.MISSION:
            leg = self._mission_leg_velocity()
            if leg is None:
                targets = self._hold_targets()
            else:
                cached = self._leg_targets
                if cached is None or cached[0] != leg:
                    cached = (leg, Targets(velocity_ned_m_s=np.array(leg, dtype=np.float64)))
                    self._leg_targets = cached
                targets = cached[1]
        elif behaviour is Behaviour.RTL:
            targets = self._rtl_targets()
        elif behaviour is Behaviour.LAND:
            targets = self._land_targets()
        else:  # OFFBOARD / GUIDED
            if self.personality.is_px4 or not s.on_ground or self._guided_takeoff:
                targets = (
                    self._ext_targets if self._ext_targets is not None else self._hold_targets()
                )
            else:
                # ArduCopter does not take off on setpoints: landed, it stays landed
                return np.zeros(3), yaw_target
            if math.isfinite(targets.yaw_rad):
                yaw_target = targets.yaw_rad
        accel = accel_command_ned_m_s2(
            s.position_ned_m, s.velocity_ned_m_s, targets, self.config.gains, self.config.dynamics
        )
        if (
            behaviour in (Behaviour.OFFBOARD, Behaviour.GUIDED)
            and self._ext_targets is not None
            and math.isfinite(self._ext_targets.yaw_rate_rad_s)
            and not math.isfinite(self._ext_targets.yaw_rad)
        ):
            yaw_target = math.nan  # rate control: handled by _slew_yaw
        return accel, yaw_target

    def _rtl_targets(self) -> Targets:
        s = self._state
        offset = -s.position_ned_m[:2]
        if not self._rtl_landing and float(np.linalg.norm(offset)) < 0.5:
            self._rtl_landing = True
            self._hold_position = np.array([0.0, 0.0, 0.0])
        if self._rtl_landing:
            return self._land_targets()
        velocity = np.zeros(3)
        velocity[:2] = clip_norm(self.config.gains.position_p_per_s * offset, RTL_SPEED_M_S)
        return Targets(velocity_ned_m_s=velocity)

    def _land_targets(self) -> Targets:
        s = self._state
        if self._hold_position is None:
            self._hold_position = s.position_ned_m.copy()
        pos = np.array([self._hold_position[0], self._hold_position[1], math.nan])
        return Targets(
            position_ned_m=pos, velocity_ned_m_s=np.array([math.nan, math.nan, LAND_SPEED_M_S])
        )

    def _slew_yaw(self, yaw_target: float, dt_s: float) -> float:
        yaw = self._state.yaw_rad
        ext = self._ext_targets
        if math.isnan(yaw_target):
            rate = ext.yaw_rate_rad_s if ext is not None else 0.0
            rate = rate if math.isfinite(rate) else 0.0
            rate = max(-YAW_RATE_LIMIT_RAD_S, min(YAW_RATE_LIMIT_RAD_S, rate))
            new_yaw = _wrap(yaw + rate * dt_s)
            self._yaw_target_rad = new_yaw
            return new_yaw
        self._yaw_target_rad = yaw_target
        error = _wrap(yaw_target - yaw)
        limit = YAW_RATE_LIMIT_RAD_S * dt_s
        return _wrap(yaw + max(-limit, min(limit, error)))

    def _after_motion(self) -> None:
        """Mode transitions that follow from where the vehicle got to."""
        s = self._state
        behaviour = self._mode.behaviour
        if (
            behaviour is Behaviour.TAKEOFF
            and abs(s.position_ned_m[2] + self._takeoff_altitude_m) < 0.2
        ):
            self._enter_mode(self.personality.mode_by_name(self.personality.hold_mode))
        if behaviour is Behaviour.MISSION and self.armed:
            self._advance_mission()
        landing = behaviour is Behaviour.LAND or (behaviour is Behaviour.RTL and self._rtl_landing)
        if landing and s.on_ground and self.armed:
            self.armed = False
            self._event("disarm", "landed")
            self._statustext(mavlink.MAV_SEVERITY_INFO, "Landing detected, disarmed")
        if self._guided_takeoff and abs(s.position_ned_m[2] + self._takeoff_altitude_m) < 0.2:
            self._guided_takeoff = False

    def _advance_mission(self) -> None:
        before = self._mission_leg_velocity()
        self._mission_elapsed_s += self._dt_s
        if before is not None and self._mission_leg_velocity() is None:
            self._statustext(mavlink.MAV_SEVERITY_INFO, "Mission finished")
            if self.personality.is_px4:
                self._enter_mode(self.personality.mode_by_name(self.personality.hold_mode))

    def _check_failsafes(self) -> None:
        behaviour = self._mode.behaviour
        if behaviour is Behaviour.OFFBOARD and self.personality.is_px4:
            loss_s = self.params.get("COM_OF_LOSS_T", 1.0)
            if self._now_s - self._last_stream_s > loss_s:
                self._offboard_lost()
        elif (
            behaviour is Behaviour.GUIDED
            and not self._guided_timed_out
            and self._guided_submode in ("velaccel", "accel", "posvelaccel")
            and self._ext_targets is not None
        ):
            timeout_s = self.params.get("GUID_TIMEOUT", 3.0)
            if self._now_s - self._last_ext_setpoint_s > timeout_s:
                # ArduCopter: velocity and acceleration zeroed, brake, hover, stay in GUIDED
                t = self._ext_targets
                self._ext_targets = Targets(
                    position_ned_m=t.position_ned_m,
                    velocity_ned_m_s=np.zeros(3),
                    accel_ned_m_s2=np.zeros(3),
                    yaw_rad=math.nan,
                    yaw_rate_rad_s=math.nan,
                )
                self._guided_timed_out = True
                self._event("guided_timeout", f"no setpoint for {timeout_s:g} s: targets zeroed")

    def _offboard_lost(self) -> None:
        action = int(self.params.get("COM_OBL_RC_ACT", 0))
        self._event("failsafe", f"offboard signal lost, COM_OBL_RC_ACT = {action}")
        if action in PX4_OFFBOARD_LOSS_ACTIONS:
            target = PX4_OFFBOARD_LOSS_ACTIONS[action]
            self._statustext(
                mavlink.MAV_SEVERITY_CRITICAL,
                f"Failsafe: no offboard signal, switching to {target}",
            )
            self._enter_mode(self.personality.mode_by_name(target))
            return
        # 6 Terminate, 7 Lockdown: motors off
        self._statustext(mavlink.MAV_SEVERITY_EMERGENCY, "Failsafe: no offboard signal, motors off")
        self.armed = False
        self.terminated = action == 6
        self._enter_mode(self.personality.mode_by_name(self.personality.hold_mode))

    def _remember_pose(self) -> None:
        self._pose_history.append(self.pose())

    def _cmd_arm(self, p: list[float]) -> tuple[int, str]:
        force = int(p[1]) == ARM_FORCE_MAGIC if math.isfinite(p[1]) else False
        refuse = mavlink.MAV_RESULT_DENIED if self.personality.is_px4 else mavlink.MAV_RESULT_FAILED
        if p[0] >= 0.5:
            if self.armed:
                return mavlink.MAV_RESULT_ACCEPTED, "already armed"
            if not force and self._mode.behaviour in (Behaviour.RTL, Behaviour.LAND):
                return refuse, f"mode {self._mode.name} not armable"
            if (
                not force
                and self.personality.is_px4
                and self._mode.behaviour is Behaviour.OFFBOARD
                and not self._stream_alive()
            ):
                return refuse, "arming in OFFBOARD needs a setpoint stream"
            self.armed = True
            self.terminated = False
            self._event("arm", "forced" if force else "")
            return mavlink.MAV_RESULT_ACCEPTED, ""
        if not self.armed:
            return mavlink.MAV_RESULT_ACCEPTED, "already disarmed"
        if not self._state.on_ground and not force:
            return refuse, "disarming denied: not landed"
        self.armed = False
        self._event("disarm", "forced" if force else "")
        return mavlink.MAV_RESULT_ACCEPTED, ""

    def _stream_alive(self) -> bool:
        fresh = self._now_s - self._last_stream_s <= 1.0 / STREAM_MIN_RATE_HZ
        old_enough = self._now_s - self._stream_start_s >= STREAM_MIN_AGE_S
        return fresh and old_enough

    def _cmd_set_mode(self, p: list[float]) -> tuple[int, str]:
        base_mode = int(p[0])
        if not base_mode & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return mavlink.MAV_RESULT_UNSUPPORTED, "base mode without CUSTOM_MODE_ENABLED"
        if self.personality.is_px4:
            main = _exact_mode_number(p[1])
            # PX4 ignores param3 outside AUTO
            sub = 0 if main in (1, 2, 3, 6, 7) else _exact_mode_number(p[2])
            if main is None or sub is None:
                # Not a main/sub mode number (e.g. 262, or the packed heartbeat word): PX4 finds
                # no mode for it; masking it to a byte would turn 262 into OFFBOARD.
                return (
                    mavlink.MAV_RESULT_ACCEPTED,
                    f"no PX4 mode main={p[1]:g} sub={p[2]:g}: not a mode number",
                )
            main_mode, sub_mode = main, sub
            if main_mode == 4 and sub_mode == 0:
                sub_mode = 4  # PX4: AUTO with no sub mode means MISSION
            custom = px4_custom_mode(main_mode, sub_mode)
            mode = self.personality.mode_by_custom(custom)
            if mode is None:
                # PX4 acknowledges a main mode it does not know, and changes nothing
                return mavlink.MAV_RESULT_ACCEPTED, f"no PX4 mode main={main_mode} sub={sub_mode}"
            if mode.behaviour is Behaviour.OFFBOARD and not self._stream_alive():
                self._statustext(
                    mavlink.MAV_SEVERITY_CRITICAL,
                    "Switching to Offboard is currently not available",
                )
                return mavlink.MAV_RESULT_TEMPORARILY_REJECTED, "no offboard setpoint stream"
        else:
            mode = self.personality.mode_by_custom(int(p[1]))
            if mode is None:
                return mavlink.MAV_RESULT_FAILED, f"no ArduCopter mode {int(p[1])}"
            if mode.behaviour is Behaviour.MISSION and self._state.on_ground and self.armed:
                return mavlink.MAV_RESULT_FAILED, "Auto: Missing Takeoff Cmd"
        self._enter_mode(mode)
        return mavlink.MAV_RESULT_ACCEPTED, ""

    def _cmd_takeoff(self, p: list[float]) -> tuple[int, str]:
        altitude_param = p[6]
        if self.personality.is_px4:
            # PX4's param7 is AMSL; NaN means "use MIS_TAKEOFF_ALT"
            if math.isfinite(altitude_param):
                relative = altitude_param - self.config.home_alt_m
            else:
                relative = self.params.get("MIS_TAKEOFF_ALT", 2.5)
            self._takeoff_altitude_m = max(relative, 1.0)
            self._enter_mode(self.personality.mode_by_name("AUTO.TAKEOFF"))
            return mavlink.MAV_RESULT_ACCEPTED, ""
        if self._mode.behaviour is not Behaviour.GUIDED:
            return mavlink.MAV_RESULT_FAILED, "takeoff needs GUIDED"
        if not self.armed:
            return mavlink.MAV_RESULT_FAILED, "takeoff needs the vehicle armed"
        if not self._state.on_ground:
            return mavlink.MAV_RESULT_FAILED, "already flying"
        relative = altitude_param if math.isfinite(altitude_param) else 2.5
        self._takeoff_altitude_m = max(relative, 1.0)
        pos = self._state.position_ned_m.copy()
        pos[2] = -self._takeoff_altitude_m
        self._ext_targets = Targets(position_ned_m=pos)
        self._guided_submode = "pos"
        self._guided_takeoff = True
        return mavlink.MAV_RESULT_ACCEPTED, ""

    def _cmd_land(self, p: list[float]) -> tuple[int, str]:
        self._enter_mode(self.personality.mode_by_name(self.personality.land_mode))
        return mavlink.MAV_RESULT_ACCEPTED, ""

    def _cmd_rtl(self, p: list[float]) -> tuple[int, str]:
        name = "AUTO.RTL" if self.personality.is_px4 else "RTL"
        self._enter_mode(self.personality.mode_by_name(name))
        return mavlink.MAV_RESULT_ACCEPTED, ""

    def _cmd_mission_start(self, p: list[float]) -> tuple[int, str]:
        if not self.armed:
            return mavlink.MAV_RESULT_DENIED, "mission start needs the vehicle armed"
        self._mission_elapsed_s = 0.0
        self._enter_mode(self.personality.mode_by_name(self.personality.mission_mode))
        return mavlink.MAV_RESULT_ACCEPTED, ""


def _wrap(angle_rad: float) -> float:
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def _extrapolate(sample: PoseSample, time_s: float) -> PoseSample:
    dt = time_s - sample.time_s
    return PoseSample(
        time_s=time_s,
        position_ned_m=sample.position_ned_m + sample.velocity_ned_m_s * dt,
        velocity_ned_m_s=sample.velocity_ned_m_s.copy(),
        roll_rad=sample.roll_rad,
        pitch_rad=sample.pitch_rad,
        yaw_rad=sample.yaw_rad,
    )
