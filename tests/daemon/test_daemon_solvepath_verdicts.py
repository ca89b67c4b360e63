"""The solver stage's verdicts, built from decide_fields() on perception's stacked rows, against
verdicts built the general way: decide() on ObstacleEstimate objects, reduced field by field
(numpy arrays to floats, non-finite numbers to None). Bit for bit (json keeps -0.0 apart), over
ten-obstacle sequences with the hint chain and the deferred searches, the "what if" check and
scans without tracks.
"""

from __future__ import annotations

import json
import math

import numpy as np

from companion.daemon.policy import Verdict
from companion.daemon.stages import Solver
from companion.perception.snapshot import PerceptionSnapshot, PerceptionStatus, StackedTracks
from companion.protection.config import ProtectionConfig
from companion.protection.scenarios import ten_obstacle_sequences
from companion.protection.solver import Decision, Hint, ObstacleEstimate, decide, threatened
from companion.types import PoseSample

CFG = ProtectionConfig()
POSITION = np.array([0.0, 0.0, -20.0])  # 20 m above the ground (ground_down_m 0)


def _snapshot(v_r: np.ndarray, obs: list[ObstacleEstimate], first_id: int) -> PerceptionSnapshot:
    k = len(obs)
    p = np.array([ob.p_rel_ned_m for ob in obs]).reshape(k, 3)
    v = np.array([ob.v_obstacle_ned_m_s for ob in obs]).reshape(k, 3)
    state = np.hstack([POSITION + p, v])
    rel = np.hstack([p, v - v_r])
    tracks = StackedTracks(
        [first_id + i for i in range(k)], state, rel, np.tile(0.01 * np.eye(6), (k, 1, 1)),
        np.ones((k, 2), dtype=np.bool_), [ob.radius_m for ob in obs], 0.0,
        [(-5.0, 0.0, 100)] * k,
    )  # fmt: skip
    return PerceptionSnapshot(0.0, PerceptionStatus.OK, "", tracks, POSITION, v_r)


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _verdict(d: Decision) -> Verdict:
    """Decision -> Verdict the general way (as the stage did before decide_fields)."""
    a = np.asarray(d.accel_ned_m_s2, dtype=np.float64).reshape(3)
    return Verdict(
        bool(d.threat), bool(d.feasible), (float(a[0]), float(a[1]), float(a[2])), d.reason,
        _finite(d.t_cpa_s), _finite(d.d_cpa_m), _finite(d.d_cpa_new_m),
        _finite(d.rotation_deg) or 0.0, d.drivers[0] if d.drivers else None,
    )  # fmt: skip


def _json(v: Verdict) -> str:
    return json.dumps([getattr(v, f) for f in Verdict.__slots__])


def test_stage_verdicts_are_the_general_ones_bit_for_bit() -> None:
    seqs = ten_obstacle_sequences(
        6, 40, 77, CFG, radius_offset_m=-1.5, filler_range_m=(6.0, 30.0),
        filler_radius_m=(0.2, 1.0),
    )  # fmt: skip
    threats = deferred = 0
    for seq in seqs:
        solver = Solver(CFG)
        hint: Hint | None = None
        for k, (v_r, obs) in enumerate(seq):
            first_id = 1 + 100 * (k // 10)
            snap = _snapshot(v_r, obs, first_id)
            pose = PoseSample(0.0, POSITION, v_r, 0.0, 0.0, 0.0)
            assert solver.hint == hint  # the stage carries the hint as the general loop does
            got = solver(snap, pose)
            tracked = [
                ObstacleEstimate(ob.p_rel_ned_m, ob.v_obstacle_ned_m_s, ob.radius_m, first_id + i)
                for i, ob in enumerate(obs)
            ]
            d = decide(v_r, tracked, 20.0, CFG, hint=hint, defer_global=True)
            assert _json(got) == _json(_verdict(d))
            threats += got.threat
            # the "what if" check: a constant verdict, the threat of the general check
            what_if = solver(snap, pose, np.array([0.0, 4.0, 0.0]))
            assert what_if.threat == threatened((0.0, 4.0, 0.0), tracked, CFG)
            assert what_if.reason == "what-if check only" and what_if.accel_ned_m_s2 == (0, 0, 0)
            # the hint the general loop hands on (the stage's own bookkeeping for clear scans
            # is not exercised: every scan here is a threat)
            if d.global_due:
                deferred += 1
                solver.idle()
                hint = decide(v_r, tracked, 20.0, CFG).hint
            else:
                solver.idle()
                hint = d.hint
    assert threats > 100 and deferred > 0, (threats, deferred)
    # no tracks: the constant verdict, hint dropped
    empty = PerceptionSnapshot(0.0, PerceptionStatus.OK, "", (), POSITION, np.ones(3))
    none = Solver(CFG)(empty, None)
    assert (none.threat, none.feasible, none.reason) == (False, True, "no obstacles")
