"""What really happened in a simulated flight: the truth the simulator writes at the end.

Fed once per simulator step (:meth:`TruthTracker.update`); the separation is checked every step,
paths are sampled every ``sample_s``. :meth:`TruthTracker.summary` is the JSON document
(keys in the README of the simulator, sitl_mock/simulator.py).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from companion.errors import RecordingError
from companion.types import PoseSample
from sitl_mock.world import World

TRUTH_FORMAT = "selfprotect-truth/1"


def _r(x: float, nd: int = 4) -> float | None:
    return round(float(x), nd) if math.isfinite(x) else None


def _vec(v: Any, nd: int = 4) -> list[float | None]:
    # (tolist: the same floats as float() of each element, in one call)
    return [
        round(x, nd) if math.isfinite(x) else None for x in np.asarray(v, dtype=np.float64).tolist()
    ]


class TruthTracker:
    def __init__(
        self,
        world: World,
        vehicle_radius_m: float,
        *,
        start_ned_m: tuple[float, float, float],
        cruise_velocity_ned_m_s: tuple[float, float, float],
        sample_s: float = 0.05,
        judge_until_s: float = math.inf,
    ) -> None:
        # The outcome (separations, collisions, ground contact, deviation) is judged up to
        # judge_until_s, the scenario's end; the paths go on being sampled after it (a real-time
        # flight keeps flying while the daemon stops and hands back: that is shown, not judged,
        # so a real-time outcome covers what a --fast one covers).
        self.judge_until_s = judge_until_s
        self.world = world
        self.radius_m = vehicle_radius_m
        self.sample_s = sample_s
        self._start_l = tuple(
            float(x) for x in np.asarray(start_ned_m, dtype=np.float64).reshape(3)
        )
        self._cruise_l = tuple(
            float(x) for x in np.asarray(cruise_velocity_ned_m_s, dtype=np.float64).reshape(3)
        )
        cx, cy, cz = self._cruise_l
        speed = math.sqrt(cx * cx + cy * cy + cz * cz)
        self._cruise_dir = (cx / speed, cy / speed, cz / speed) if speed > 0.0 else (0.0, 0.0, 0.0)
        self.min_separation_m = math.inf
        self.min_separation_time_s: float | None = None
        self.min_separation_obstacle: str | None = None
        self.first_collision_s: float | None = None
        self.collided_with: list[str] = []
        self.ground_contact_s: float | None = None
        self.max_deviation_m = 0.0
        self.vehicle_path: list[dict[str, Any]] = []
        self.obstacle_paths: dict[str, list[dict[str, Any]]] = {
            ob.name: [] for ob in world.obstacles
        }
        self._next_sample_s = -math.inf
        self.last_time_s = 0.0
        self.judged_time_s = 0.0  # the last time judged (<= judge_until_s)
        self.start_time_s: float | None = None

    def update(self, pose: PoseSample, mode: str, on_ground: bool) -> None:
        t = pose.time_s
        if self.start_time_s is None:
            self.start_time_s = t
        self.last_time_s = t
        p = pose.position_ned_m
        if t > self.judge_until_s + 1e-9:
            self._sample(t, pose, mode)
            return
        self.judged_time_s = t
        if self.world.obstacles:
            seps = self.world.separations(p, self.radius_m, t)
            i = int(seps.argmin())
            sep = float(seps[i])
            if sep < self.min_separation_m:
                self.min_separation_m = sep
                self.min_separation_time_s = t
                self.min_separation_obstacle = self.world.obstacles[i].name
            if sep < 0.0:
                for j in np.flatnonzero(seps < 0.0):
                    name = self.world.obstacles[int(j)].name
                    if self.first_collision_s is None:
                        self.first_collision_s = t
                    if name not in self.collided_with:
                        self.collided_with.append(name)
        if on_ground and self.ground_contact_s is None:
            self.ground_contact_s = t
        # Distance from the cruise line (start + s * cruise, any s): a turn that keeps the speed
        # leaves the vehicle behind its schedule for the rest of the flight, and that lag is not
        # a deviation from the path (measured against the scheduled point, it grew with the
        # scenario's length). Without a cruise velocity the "line" is the start point. Plain
        # floats, once per step: numpy's per-call cost on 3-vectors was most of it.
        (px, py, pz), (sx, sy, sz), (ux, uy, uz) = p.tolist(), self._start_l, self._cruise_dir
        dx, dy, dz = px - sx, py - sy, pz - sz
        along = dx * ux + dy * uy + dz * uz
        dx, dy, dz = dx - along * ux, dy - along * uy, dz - along * uz
        deviation = math.sqrt(dx * dx + dy * dy + dz * dz)
        self.max_deviation_m = max(self.max_deviation_m, deviation)
        self._sample(t, pose, mode)

    def _sample(self, t: float, pose: PoseSample, mode: str) -> None:
        """The paths' sample at ``t``, every ``sample_s``."""
        p = pose.position_ned_m
        if t + 1e-9 >= self._next_sample_s:
            self._next_sample_s = t + self.sample_s
            self.vehicle_path.append(
                {
                    "t": _r(t),
                    "position_ned_m": _vec(p),
                    "velocity_ned_m_s": _vec(pose.velocity_ned_m_s),
                    "roll_rad": _r(pose.roll_rad),
                    "pitch_rad": _r(pose.pitch_rad),
                    "yaw_rad": _r(pose.yaw_rad),
                    "mode": mode,
                }
            )
            for state in self.world.obstacle_states(t):
                self.obstacle_paths[state.name].append(
                    {
                        "t": _r(t),
                        "center_ned_m": _vec(state.center_ned_m),
                        "velocity_ned_m_s": _vec(state.velocity_ned_m_s),
                    }
                )

    def summary(self, **extra: Any) -> dict[str, Any]:
        obstacles = []
        for ob in self.world.obstacles:
            state = next(s for s in self.world.obstacle_states(0.0) if s.name == ob.name)
            obstacles.append(
                {
                    "name": ob.name,
                    "shape": state.shape,
                    "radius_m": state.radius_m,
                    "half_extents_m": None
                    if state.half_extents_m is None
                    else _vec(state.half_extents_m),
                }
            )
        doc: dict[str, Any] = {
            "format": TRUTH_FORMAT,
            "collision": self.first_collision_s is not None,
            "first_collision_s": self.first_collision_s,
            "collided_with": self.collided_with,
            "min_separation_m": _r(self.min_separation_m),
            "min_separation_time_s": self.min_separation_time_s,
            "min_separation_obstacle": self.min_separation_obstacle,
            "ground_contact_s": self.ground_contact_s,
            "max_deviation_from_cruise_m": _r(self.max_deviation_m),
            "vehicle_radius_m": self.radius_m,
            "start_time_s": self.start_time_s,
            "end_time_s": _r(self.last_time_s),
            # the outcome above covers start_time_s .. judged_end_time_s (the scenario's end)
            "judged_end_time_s": _r(self.judged_time_s),
            "obstacles": obstacles,
            "vehicle_path": self.vehicle_path,
            "obstacle_paths": self.obstacle_paths,
        }
        doc.update(extra)
        return doc


def write_truth(path: Path, doc: dict[str, Any]) -> None:
    """Write atomically (a reader never sees half a file)."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n", encoding="utf-8")
        tmp.replace(path)
    except (OSError, ValueError) as exc:
        raise RecordingError(f"cannot write the truth summary to {path}: {exc}") from exc
