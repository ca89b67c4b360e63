"""The solver stage's "what if" check after its decision on the same snapshot (the decision's
assessment reused) answers what it answers on its own (a fresh stage: the whole way), for
snapshots of stacked tracks and of estimates, after a parameter change, and after a refusal."""

from __future__ import annotations

import numpy as np
import pytest

from companion.daemon.stages import Solver
from companion.perception.snapshot import PerceptionSnapshot, PerceptionStatus, StackedTracks
from companion.protection.config import ProtectionConfig
from companion.types import PoseSample

POSITION = np.array([0.0, 0.0, -20.0])
POSE = PoseSample(0.0, POSITION, np.zeros(3), 0.0, 0.0, 0.0)


def _snapshot(
    rng: np.random.Generator, m: int, stacked: bool, v_r: np.ndarray
) -> PerceptionSnapshot:
    p = rng.uniform(-25.0, 25.0, (m, 3))
    vo = rng.uniform(-6.0, 6.0, (m, 3))
    state = np.empty((m, 6))
    state[:, 0:3], state[:, 3:6] = POSITION + p, vo
    rel = np.empty((m, 6))
    rel[:, 0:3], rel[:, 3:6] = p, vo - v_r
    cov = np.broadcast_to(0.01 * np.eye(6), (m, 6, 6)).copy()
    tracks = StackedTracks(
        list(range(m)), state, rel, cov, np.ones((m, 2), dtype=np.bool_),
        rng.uniform(0.1, 1.5, m).tolist(), 5.0, [(0.0, 5.0, 100)] * m,
    )  # fmt: skip
    seq = tracks if stacked else tuple(tracks.estimates())
    return PerceptionSnapshot(0.0, PerceptionStatus.OK, "", seq, POSITION, v_r)


@pytest.mark.parametrize("stacked", [True, False])
def test_whatif_after_the_decision_is_the_fresh_answer(stacked: bool) -> None:
    rng = np.random.default_rng(11 if stacked else 12)
    stage = Solver(ProtectionConfig())
    threats = set()
    for _ in range(120):
        v_r = rng.uniform(-5.0, 5.0, 3)
        snap = _snapshot(rng, int(rng.integers(1, 11)), stacked, v_r)
        stage(snap, POSE)
        for _ in range(5):
            v = rng.uniform(-7.0, 7.0, 3)
            got = stage(snap, POSE, v)
            assert got == Solver(stage.config)(snap, POSE, v)
            threats.add(got.threat)
        if rng.random() < 0.3:  # a parameter changed between the decision and the check
            stage.config = stage.config.with_changes(margin_m=stage.config.margin_m + 2.0)
            v = rng.uniform(-7.0, 7.0, 3)
            assert stage(snap, POSE, v) == Solver(stage.config)(snap, POSE, v)
    assert threats == {True, False}


def test_whatif_after_a_refused_decision_is_refused_too() -> None:
    rng = np.random.default_rng(5)
    snap = _snapshot(rng, 3, True, np.array([1e4, 0.0, 0.0]))  # a vehicle speed beyond bounds
    stage = Solver(ProtectionConfig())
    first = stage(snap, POSE)
    assert not first.feasible and first.reason.startswith("solver refused")
    # the obstacles are fine: the check of a valid velocity answers as a fresh stage's does
    v = np.array([2.0, 0.0, 0.0])
    assert stage(snap, POSE, v) == Solver(stage.config)(snap, POSE, v)
    bad = stage(snap, POSE, np.array([np.nan, 0.0, 0.0]))
    assert bad.reason.startswith("solver refused") and stage.refused == 2
