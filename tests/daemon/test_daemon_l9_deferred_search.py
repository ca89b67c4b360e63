"""Replay runs the solver's deferred global search where the live daemon does: in
DaemonCore.on_scan's idle moment after acting and recording (pipeline.idle), never inside the
next solve call through the solver stage's fallback."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from companion.daemon import stages as stages_mod
from companion.daemon.sim_fast import FastRun, fly_fast
from companion.recording.replay import Replayer
from sitl_mock.scenario import load_scenario

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module")
def head_on(tmp_path_factory: pytest.TempPathFactory) -> Path:
    record = tmp_path_factory.mktemp("head_on_deferred") / "head_on.mcap"
    # the 3D solver: the deferred global search is its warm start's (a horizontal escape, what
    # "auto" resolves to for head_on's fixed scanner, has no warm start to defer); a 2 m margin
    # for a longer avoidance: a search is deferred only after 32 warm scans or when the threats
    # change, and the default's avoidance at the kept speed is over before either
    out = fly_fast(
        FastRun(
            load_scenario("head_on"), record_file=record,
            protection={"escapes": "3d", "margin_m": 2.0},
        )
    )  # fmt: skip
    assert out.decisions > 100
    return record


def test_the_deferred_search_runs_in_the_idle_moment(
    head_on: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    rp = Replayer(head_on)
    solver = rp.core.pipeline.solve
    assert isinstance(solver, stages_mod.Solver)
    idle = rp.core.pipeline.idle
    assert idle is not None
    counts = {"real_calls": 0, "pending_at_call": 0, "idle_calls": 0, "searches_in_idle": 0}
    solve = stages_mod.Solver.__call__

    def counted_solve(self: stages_mod.Solver, *args: Any) -> Any:
        if len(args) < 3 or args[2] is None:  # a real decision, not a "what if" check
            counts["real_calls"] += 1
            counts["pending_at_call"] += self._due is not None
        return solve(self, *args)

    def counted_idle() -> None:
        counts["idle_calls"] += 1
        counts["searches_in_idle"] += solver._due is not None
        idle()
        assert solver._due is None

    # (the class's __call__ is looked up at each call; the core reads pipeline.idle each scan)
    monkeypatch.setattr(stages_mod.Solver, "__call__", counted_solve)
    rp.core.pipeline.idle = counted_idle
    result = rp.run()
    assert result.reproduced
    assert counts["real_calls"] > 100
    assert counts["idle_calls"] == len(result.decisions)  # once after every scan processed
    assert counts["searches_in_idle"] >= 1  # the deferred searches ran there ...
    assert counts["pending_at_call"] == 0  # ... and none was left for the next solve call
