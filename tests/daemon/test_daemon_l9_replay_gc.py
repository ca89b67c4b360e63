"""An unpaced replay raises the collector's thresholds to the live service's while it runs and
puts the caller's back after; a paced one leaves them alone."""

from __future__ import annotations

import gc
from pathlib import Path

import pytest

from companion.daemon.service import GC_THRESHOLDS
from companion.daemon.sim_fast import FastRun, fly_fast
from companion.recording.replay import REPLAY_GC_THRESHOLDS, Replayer
from sitl_mock.scenario import load_scenario

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    record = tmp_path_factory.mktemp("l9_gc") / "static_box.mcap"
    out = fly_fast(FastRun(load_scenario("static_box"), record_file=record))
    assert out.decisions > 100
    return record


def test_replay_thresholds_are_the_services() -> None:
    assert REPLAY_GC_THRESHOLDS == GC_THRESHOLDS


@pytest.mark.parametrize("before", [(700, 10, 10), (30_000, 5, 200)])
def test_unpaced_replay_raises_the_thresholds_only_while_it_runs(
    recording: Path, before: tuple[int, int, int]
) -> None:
    saved = gc.get_threshold()
    gc.set_threshold(*before)
    try:
        seen: list[tuple[int, int, int]] = []
        rp = Replayer(recording, on_decision=lambda new, rec: seen.append(gc.get_threshold()))
        assert rp.run().reproduced
        want = tuple(max(a, b) for a, b in zip(before, GC_THRESHOLDS, strict=True))
        assert set(seen) == {want}  # at least the service's, a higher one of the caller's kept
        assert gc.get_threshold() == before  # the caller's back
        seen.clear()
        paced = Replayer(recording, on_decision=lambda new, rec: seen.append(gc.get_threshold()))
        assert paced.run(speed=1e9).reproduced
        assert set(seen) == {before}
        assert gc.get_threshold() == before
    finally:
        gc.set_threshold(*saved)


def test_a_caller_who_turned_automatic_collection_off_keeps_it_off(recording: Path) -> None:
    saved = gc.get_threshold()
    gc.set_threshold(0, 10, 10)  # threshold 0: no automatic collection
    try:
        seen: list[tuple[int, int, int]] = []
        rp = Replayer(recording, on_decision=lambda new, rec: seen.append(gc.get_threshold()))
        assert rp.run().reproduced
        assert set(seen) == {(0, 10, 10)}
        assert gc.get_threshold() == (0, 10, 10)
    finally:
        gc.set_threshold(*saved)
