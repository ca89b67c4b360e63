"""Self-protection: threat assessment and the paper's solver, corrected and generalised.

The daemon calls :func:`decide` once per scan with the tracked obstacles::

    from companion.protection import ObstacleEstimate, ProtectionConfig, decide

    cfg = ProtectionConfig.from_mapping({"mode": "paper", "accel_max_m_s2": 5.0})
    d = decide(v_robot_ned_m_s, [ObstacleEstimate(p_rel, v_obs, radius_m=0.4)], altitude_m, cfg)
    if d.threat:
        send_accel(d.accel_ned_m_s2)   # bounded by cfg.accel_max_m_s2

Modules: :mod:`threat` (closest approach, collision area, time to contact), :mod:`paper`
(equations (1)-(14) one by one, and the exact 3D rotation), :mod:`cone` (the least-rotation
tangent, "the fast way"), :mod:`general` (several obstacles, floor/ceiling, speed changes, best
escape), :mod:`assess` (every obstacle of a scan validated, assessed and checked against its
cone in compiled passes), :mod:`obstacles` (the obstacle types: one estimate, or one scan's
stacked rows as the daemon passes them), :mod:`solver` (:func:`decide`), :mod:`batch`
(arrays in, arrays out), :mod:`sim`, :mod:`scenarios`, :mod:`montecarlo` and :mod:`plot`
(Fig. 4).
"""

from __future__ import annotations

from companion.protection.batch import BatchDecisions, solve_batch
from companion.protection.config import ProtectionConfig
from companion.protection.obstacles import ObstacleArrays
from companion.protection.solver import (
    Decision,
    DecisionFields,
    ObstacleEstimate,
    decide,
    decide_fields,
    vertical_limits,
)

__all__ = [
    "BatchDecisions",
    "Decision",
    "DecisionFields",
    "ObstacleArrays",
    "ObstacleEstimate",
    "ProtectionConfig",
    "decide",
    "decide_fields",
    "solve_batch",
    "vertical_limits",
]
