"""Building the pipeline's stages from the configuration (shared by run, sim --fast and replay).

Everything here is construction: mounts and perception from ``[[scanner]]``/``[perception]``, the
solver from ``[protection]``, the command policy from ``mode``/``[health]``/``[autopilot]``. The
same function builds the same pipeline wherever it runs, which is what makes replay exact.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Mapping, Sequence

import numpy as np

from companion.autopilot.parameters import ParameterStore
from companion.config import (
    Config,
    ScannerConfig,
    heights_observable,
    perception_config,
    protection_config,
)
from companion.daemon.core import ScannerGeometry
from companion.daemon.health import HealthLimits, HealthSupervisor
from companion.daemon.pipeline import ScanPipeline
from companion.daemon.policy import CommandPolicy, Verdict, bound_norm
from companion.errors import ConfigError, LocalUsageError
from companion.perception import (
    EncoderTilt,
    FixedTilt,
    Perception,
    PerceptionConfig,
    PerceptionSnapshot,
    ProfileTilt,
    ScannerMount,
    StackedTracks,
    TiltSource,
)
from companion.perception.slots import slot_setters
from companion.protection.assess import Assessment
from companion.protection.config import ProtectionConfig
from companion.protection.solver import (
    GLOBAL_EVERY_SCANS,
    Hint,
    ObstacleArrays,
    ObstacleEstimate,
    decide_assessed,
    decide_fields,
    decide_rows,
    threatened,
    threatened_assessed,
)
from companion.types import PoseSample, Vec3
from drivers.encoder.history import TiltHistory
from drivers.encoder.profile import SweepProfile

log = logging.getLogger(__name__)

_ZERO = (0.0, 0.0, 0.0)
# the answers that carry no numbers, made once (verdicts are immutable)
_NO_OBSTACLES = Verdict(False, True, (0.0, 0.0, 0.0), reason="no obstacles")
_WHAT_IF_CLEAR = Verdict(False, True, (0.0, 0.0, 0.0), reason="what-if check only")
_WHAT_IF_THREAT = Verdict(True, True, (0.0, 0.0, 0.0), reason="what-if check only")


class Solver:
    """companion.protection's ``decide`` on a perception snapshot, reduced to a :class:`Verdict`."""

    def __init__(
        self,
        config: ProtectionConfig,
        *,
        ground_down_m: float = 0.0,
        vertical_velocity_observable: bool = True,
    ) -> None:
        self.config = config
        self.ground_down_m = ground_down_m
        # False when every scanner is fixed (config.heights_observable): one plane's cuts do not
        # show how an obstacle moves vertically, and the tracker's estimate of it (the sphere-cut
        # height as the vehicle pitches) swings by +-1 m/s from scan to scan. Believed, it
        # predicted balls on a collision course passing metres above or below, the course
        # "clear", a hand-back into the ball (a random crossing, session 25). So the solver takes
        # such obstacles at the height they were seen, moving vertically with the vehicle.
        self.vertical_velocity_observable = vertical_velocity_observable
        self.refused = 0
        # The last scan's answer: the solver refines around it (verified, and a global search
        # at least every GLOBAL_EVERY_SCANS scans), which bounds its time per scan at 75 Hz.
        self.hint: Hint | None = None
        # the last real decision's inputs when its hint is due a global search (see idle())
        self._due: (
            tuple[Vec3 | tuple[float, float, float], PerceptionSnapshot, float | None] | None
        ) = None
        self._clear_scans = 0  # scans without a threat since the hint was made
        self._snapshot_obstacles: tuple[PerceptionSnapshot, Sequence[ObstacleEstimate]] | None = (
            None
        )
        # the last real decision's snapshot, configuration and assessment of its obstacles:
        # the scan's "what if" check asks about the same obstacles (only the velocity differs)
        self._assessed: tuple[PerceptionSnapshot, ProtectionConfig, Assessment] | None = None

    def idle(self) -> None:
        """After the setpoint left: the global search the last decision deferred (its threats
        changed, or the periodic check was due, and a verified warm answer was sent instead).
        Same inputs, no hint; its hint is the next scan's, so the next answer is refined around
        the global one. The search's time is off the scan -> setpoint path; it runs as often."""
        due, self._due = self._due, None
        if due is None:
            return
        try:
            d = decide_fields(due[0], self._obstacles(due[1]), due[2], self.config)
        except LocalUsageError:  # the same inputs passed a moment ago; keep the warm hint
            return
        if d.hint is not None:
            self.hint = d.hint

    def _obstacles(self, snapshot: PerceptionSnapshot) -> Sequence[ObstacleEstimate]:
        """The snapshot's tracks as the solver's obstacles, built once per snapshot, where the
        rows alone do not do (the deferred search, the "what if" check without the decision's
        assessment, tracks that are not perception's rows or rows the solver cannot use)."""
        kept = self._snapshot_obstacles
        if kept is not None and kept[0] is snapshot:
            return kept[1]
        tracks = snapshot.tracks
        obstacles: Sequence[ObstacleEstimate] | None = None
        if isinstance(tracks, StackedTracks):
            # perception's: its rows as they are (views, not copied: the snapshot's own arrays,
            # never written again; the solver only reads them), no object per track
            obstacles = ObstacleArrays.from_rows(
                tracks.p_rel_ned_m,
                self._velocities(tracks.v_obstacle_ned_m_s, snapshot),
                tracks.radius_m,
                tracks.track_ids,
            )
        if obstacles is None:
            obstacles = [
                ObstacleEstimate(
                    t.p_rel_ned_m,
                    self._velocities(t.v_obstacle_ned_m_s, snapshot),
                    t.radius_m,
                    t.track_id,
                )
                for t in tracks
            ]
        self._snapshot_obstacles = (snapshot, obstacles)
        return obstacles

    def _velocities(self, v_obstacle_ned_m_s: Vec3, snapshot: PerceptionSnapshot) -> Vec3:
        """The obstacles' velocities (one, or rows of them) as the solver takes them: as
        tracked, or with the vehicle's vertical velocity where that is not observable."""
        if self.vertical_velocity_observable:
            return v_obstacle_ned_m_s
        v = np.array(v_obstacle_ned_m_s, dtype=np.float64)  # (a copy: the snapshot's stay)
        v[..., 2] = float(snapshot.vehicle_velocity_ned_m_s[2])
        return v

    def __call__(
        self,
        snapshot: PerceptionSnapshot,
        pose: PoseSample | None,
        velocity_ned_m_s: Vec3 | None = None,
        keep_speed_m_s: float | None = None,
    ) -> Verdict:
        """The verdict for the vehicle's velocity (or ``velocity_ned_m_s``: "what if we flew
        this?", used to check that the mission's course is clear before handing back; that
        verdict says only whether it is threatened, with no answer solved for).

        ``keep_speed_m_s`` (while in control: the speed flown before the takeover): in the
        paper's mode the answer keeps this speed rather than the vehicle's present one, and a
        verdict without a threat carries the acceleration that brings the speed back to it
        along the present course (see :func:`speed_kept`)."""
        what_if = velocity_ned_m_s is not None
        if not what_if and self._due is not None:
            self.idle()  # a caller that did not run the deferred search: run it before deciding
        tracks = snapshot.tracks
        v_flown = snapshot.vehicle_velocity_ned_m_s
        v: Vec3 | tuple[float, float, float] = v_flown
        flown: Sequence[float] = _ZERO  # (v_flown's floats, read only when v is not v_flown)
        if keep_speed_m_s is not None and not what_if and self.config.mode == "paper":
            # speed_kept's velocity as three floats (the solver validates a tuple as it is,
            # and the command below reads v_flown's floats again: one tolist() for both)
            flown = v_flown.tolist()
            fx, fy, fz = flown
            v_kept = _kept_xyz(fx, fy, fz, keep_speed_m_s, self.config.speed_max_m_s)
            if v_kept is not None:
                v = v_kept
        # (perception's stacked tracks: their id list's emptiness, no __len__ call)
        if not (tracks.track_ids if type(tracks) is StackedTracks else tracks):
            if not what_if:
                self.hint, self._due = None, None
            if v is not v_flown:
                return Verdict(
                    False, True, self._command(v, flown), reason="no obstacles"
                )  # fmt: skip
            return _NO_OBSTACLES
        altitude_m = None
        try:
            if velocity_ned_m_s is not None:
                # the "what if" check neither uses nor replaces the hint of the real decision
                # (nor reads the altitude). Of the snapshot the decision assessed, with the
                # same configuration: its assessment (the obstacles validated and their safety
                # radii), the threat test alone for this velocity; else the whole way.
                kept = self._assessed
                if kept is not None and kept[0] is snapshot and kept[1] is self.config:
                    threat = threatened_assessed(velocity_ned_m_s, kept[2], self.config)
                else:
                    threat = threatened(velocity_ned_m_s, self._obstacles(snapshot), self.config)
                return _WHAT_IF_THREAT if threat else _WHAT_IF_CLEAR
            self._assessed = None
            if pose is not None:
                altitude_m = self.ground_down_m - float(snapshot.vehicle_position_ned_m[2])
            cfg = self.config
            got = None
            if type(tracks) is StackedTracks:
                # perception's rows as they are (views, not copied: the snapshot's own arrays,
                # never written again; the solver only reads them), no obstacle object built:
                # decide_assessed's answer on ObstacleArrays.from_rows of them
                got = decide_rows(
                    v, tracks.p_rel_ned_m, self._velocities(tracks.v_obstacle_ned_m_s, snapshot),
                    tracks.radius_m, tracks.track_ids, altitude_m, cfg, self.hint, True,
                )  # fmt: skip
            if got is None:  # other tracks, or rows the solver cannot use: the general way
                got = decide_assessed(
                    v, self._obstacles(snapshot), altitude_m, cfg, hint=self.hint,
                    defer_global=True,
                )  # fmt: skip
            d, found = got
            self._assessed = (snapshot, cfg, found)
        except LocalUsageError as exc:
            # Perception handed over something the solver cannot use: say so, command nothing.
            if not what_if:
                self.hint, self._due = None, None
            self.refused += 1
            log.warning("solver refused the snapshot: %s", exc)
            return Verdict(False, False, (0.0, 0.0, 0.0), reason=f"solver refused: {exc}")
        if d.threat or self.hint is None or not self.hint.feasible:
            self.hint, self._clear_scans = d.hint, 0
        else:
            # a threat flickering off and on (a track at the edge of its safety cone): keep
            # the last answer as the next threat's start for a while, due a global search so
            # that the next threat scan's warm answer is checked by one right after it
            self._clear_scans += 1
            if self._clear_scans == 1:
                self.hint = dataclasses.replace(self.hint, scans_since_global=GLOBAL_EVERY_SCANS)
            elif self._clear_scans >= GLOBAL_EVERY_SCANS:
                self.hint = None
        # (the obstacles of the deferred search made from the snapshot only then)
        self._due = (v, snapshot, altitude_m) if d.global_due else None
        t_cpa, d_cpa, d_new, rotation = d.t_cpa_s, d.d_cpa_m, d.d_cpa_new_m, d.rotation_deg
        accel = d.accel_ned_m_s2
        if v is not v_flown:
            # eq. (13) from the velocity flown, to the answer (a threat) or the kept speed
            accel = self._command(d.v_new_ned_m_s if d.threat else v, flown)
        # (x - x is 0.0 exactly when x is finite: NaN for NaN and for either infinity)
        return _verdict(
            d.threat,
            d.feasible,
            accel,
            d.reason,
            t_cpa if t_cpa - t_cpa == 0.0 else None,
            d_cpa if d_cpa - d_cpa == 0.0 else None,
            d_new if d_new - d_new == 0.0 else None,
            rotation if rotation - rotation == 0.0 and rotation else 0.0,
            d.drivers[0] if d.drivers else None,
        )

    def _command(
        self, v_target: Vec3 | Sequence[float], v_flown: Sequence[float]
    ) -> tuple[float, float, float]:
        """Eq. (13)'s command for the velocity change from ``v_flown`` (three floats) to
        ``v_target``: the change over the time constant, bounded to accel_max_m_s2 (as the
        solver bounds it)."""
        tc, top = self.config.time_constant_s, self.config.accel_max_m_s2
        tx, ty, tz = v_target
        fx, fy, fz = v_flown
        return bound_norm(
            (float(tx) - fx) / tc, (float(ty) - fy) / tc, (float(tz) - fz) / tc, top
        )  # fmt: skip


KEEP_SPEED_MIN_M_S = 0.5  # below this (a hover, a stop) the course has no direction to keep


def speed_kept(v_flown: Vec3, keep_speed_m_s: float, speed_max_m_s: float) -> Vec3:
    """The velocity the paper's mode keeps while in control: the present course at the speed
    flown before the takeover (at most ``speed_max_m_s``); ``v_flown`` itself (the same
    object) when either speed is below KEEP_SPEED_MIN_M_S or not finite.

    Why: an autopilot fed acceleration setpoints only (PX4 offboard, ArduPilot guided) does
    not hold a speed against air drag. The least rotation keeps the present speed, so every
    scan of an avoidance would take the speed drag left: several metres a second lost over a
    long avoidance, which turns a pass ahead of a crossing obstacle into a collision."""
    x, y, z = v_flown.tolist()
    kept = _kept_xyz(x, y, z, keep_speed_m_s, speed_max_m_s)
    return v_flown if kept is None else np.array(kept)


def _kept_xyz(
    x: float, y: float, z: float, keep_speed_m_s: float, speed_max_m_s: float
) -> tuple[float, float, float] | None:
    """:func:`speed_kept` of the velocity (x, y, z) as three floats, None where it keeps
    ``v_flown`` itself (the solver stage's form: once a scan in control)."""
    n = math.sqrt(x * x + y * y + z * z)
    keep = min(keep_speed_m_s, speed_max_m_s)
    if not (math.isfinite(n) and math.isfinite(keep)) or min(n, keep) < KEEP_SPEED_MIN_M_S:
        return None
    s = keep / n
    return (x * s, y * s, z * s)


# Verdict(...) by position through its slots' setters: the solver stage makes one a scan, and a
# frozen dataclass's __init__ costs twice as much (ImportError if its fields are not these)
_VERDICT_SETTERS = slot_setters(
    Verdict,
    ("threat", "feasible", "accel_ned_m_s2", "reason", "t_cpa_s", "d_cpa_m", "d_cpa_new_m",
     "rotation_deg", "obstacle"),
)  # fmt: skip


def _verdict(
    threat: bool, feasible: bool, accel_ned_m_s2: tuple[float, float, float], reason: str,
    t_cpa_s: float | None, d_cpa_m: float | None, d_cpa_new_m: float | None,
    rotation_deg: float, obstacle: int | None,
) -> Verdict:  # fmt: skip
    """``Verdict(threat, feasible, ...)``, every field by position."""
    s0, s1, s2, s3, s4, s5, s6, s7, s8 = _VERDICT_SETTERS
    v: Verdict = object.__new__(Verdict)
    s0(v, threat)
    s1(v, feasible)
    s2(v, accel_ned_m_s2)
    s3(v, reason)
    s4(v, t_cpa_s)
    s5(v, d_cpa_m)
    s6(v, d_cpa_new_m)
    s7(v, rotation_deg)
    s8(v, obstacle)
    return v


def build_mount(sc: ScannerConfig, tilt: TiltSource | None) -> ScannerMount:
    """A scanner's mount; the tilt source: the encoder's history, else the nod profile, else 0."""
    if tilt is None:
        if sc.nod is not None:
            profile = SweepProfile(
                amplitude_deg=sc.nod.amplitude_deg,
                period_s=sc.nod.period_s,
                center_deg=sc.nod.center_deg,
                phase_deg=sc.nod.phase_deg,
                shape=sc.nod.shape,
            )
            tilt = ProfileTilt(profile)
        else:
            tilt = FixedTilt()
    return ScannerMount(
        name=sc.name,
        position_body_m=sc.position_body_m,
        orientation_rpy_deg=sc.orientation_rpy_deg,
        tilt=tilt,
    )


def _perception_config(config: Config) -> PerceptionConfig:
    pc: PerceptionConfig = perception_config(config)
    timing_keys = config.perception.get("timing", {})
    if isinstance(timing_keys, Mapping) and "baud" not in timing_keys:
        # The telegram's wire time depends on the line rate the first scanner streams at.
        sc = config.scanner[0]
        baud: int | None = sc.target_baud
        if sc.tcp is not None and sc.tcp_baud_policy == "skip":
            baud = sc.baud
        pc = dataclasses.replace(pc, timing=dataclasses.replace(pc.timing, baud=baud))
    return pc


@dataclasses.dataclass(slots=True)
class Stages:
    """The pure parts of a run, built from one Config."""

    pipeline: ScanPipeline
    health: HealthSupervisor
    geometry: dict[str, ScannerGeometry]
    tilt_histories: dict[str, TiltHistory]


def build_stages(
    config: Config, *, tilt_histories: Mapping[str, TiltHistory] | None = None
) -> Stages:
    """Perception, solver, policy and health for ``config``.

    ``tilt_histories`` maps scanner name -> the encoder's TiltHistory for mounts read by an
    encoder (the service passes the live reader's; replay a fresh one it fills from the record).
    """
    histories = dict(tilt_histories or {})
    mounts = [
        build_mount(sc, EncoderTilt(histories[sc.name]) if sc.name in histories else None)
        for sc in config.scanner
    ]
    pc = _perception_config(config)
    perception = Perception(mounts, pc)
    ground = float(pc.segmentation.ground_down_m)
    solver = Solver(
        protection_config(config),
        ground_down_m=ground,
        vertical_velocity_observable=heights_observable(config),
    )
    policy = CommandPolicy(
        mode=config.mode,
        accel_max_m_s2=config.autopilot.accel_max_m_s2,
        command_hold_s=config.health.command_hold_s,
        clear_hold_s=config.health.clear_hold_s,
    )
    pipeline = ScanPipeline(
        perception=perception,
        solve=solver,
        policy=policy,
        ground_down_m=ground,
        idle=solver.idle,
    )
    enc_limit = config.encoder.silent_after_s if config.encoder is not None else 0.1
    health = HealthSupervisor(
        HealthLimits(
            scan_s=min(sc.stale_after_s for sc in config.scanner),
            attitude_s=config.autopilot.attitude_timeout_s,
            heartbeat_s=config.autopilot.heartbeat_timeout_s,
            encoder_s=enc_limit,
        ),
        scanners=tuple(sc.name for sc in config.scanner),
        encoder=bool(histories),
    )
    geometry = {
        m.name: ScannerGeometry(m.rotation_body_from_scanner, 80.0 if sc.unit == "cm" else 8.0)
        for m, sc in zip(mounts, config.scanner, strict=True)
    }
    return Stages(pipeline, health, geometry, histories)


def encoder_scanner(config: Config) -> str | None:
    """The scanner whose mount the encoder measures (None without an encoder)."""
    if config.encoder is None:
        return None
    return config.encoder.scanner or config.scanner[0].name


def bind_parameters(store: ParameterStore, stages: Stages, config: Config) -> None:
    """Publish the settings as the link's MAVLink parameters and follow a ground station's changes.

    SP_ENABLE is the mode (1 protect, 0 monitor), SP_RADIUS_M the robot's radius, SP_MARGIN_M,
    SP_ACC_MAX and SP_HORIZON_S the solver's margin, acceleration limit and horizon. A change
    takes effect with the next scan (and, being MAVLink in, is recorded and replayed).
    """
    pipeline = stages.pipeline
    solver = pipeline.solve
    if not isinstance(solver, Solver):
        return
    pc = solver.config
    initial = {
        "SP_ENABLE": 1.0 if config.mode == "protect" else 0.0,
        "SP_RADIUS_M": pc.robot_radius_m,
        "SP_MARGIN_M": pc.margin_m,
        "SP_ACC_MAX": min(pc.accel_max_m_s2, config.autopilot.accel_max_m_s2),
        "SP_HORIZON_S": pc.horizon_s,
    }
    for name, value in initial.items():
        if name in store:
            reason = store.set(name, value)
            if reason is not None:
                log.warning(
                    "parameter %s = %g from the config not published: %s", name, value, reason
                )

    fields = {"SP_RADIUS_M": "robot_radius_m", "SP_MARGIN_M": "margin_m",
              "SP_ACC_MAX": "accel_max_m_s2", "SP_HORIZON_S": "horizon_s"}  # fmt: skip

    def changed(name: str, value: float) -> None:
        if name == "SP_ENABLE":
            pipeline.policy.mode = "protect" if value >= 0.5 else "monitor"
            log.warning("SP_ENABLE = %g: mode is now %s", value, pipeline.policy.mode)
        elif name in fields:
            try:
                solver.config = solver.config.with_changes(**{fields[name]: value})
            except ConfigError as exc:
                log.warning("parameter %s = %g not applied: %s", name, value, exc)
                return
            if name == "SP_ACC_MAX":
                pipeline.policy.accel_max_m_s2 = value
            log.warning("parameter %s = %g applied", name, value)

    store.subscribe(changed)
