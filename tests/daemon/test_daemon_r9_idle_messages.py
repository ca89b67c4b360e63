"""Replay leaves out the messages nothing reads whose timers the next message runs anyway:
the same replay (decisions, the link's sends and sequence numbers), and the ones that are
out of time order, or last, are kept."""

from __future__ import annotations

from pathlib import Path

import pytest

from companion.daemon.sim_fast import FastRun, fly_fast
from companion.recording import replay as replay_mod
from companion.recording.reader import RecordedMessage
from companion.recording.replay import (
    _K_DECISIONS,
    _K_OTHER,
    Replayer,
    _ScannerDecoder,
    _without_idle,
)
from sitl_mock.scenario import load_scenario

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module")
def head_on(tmp_path_factory: pytest.TempPathFactory) -> Path:
    record = tmp_path_factory.mktemp("head_on") / "head_on.mcap"
    out = fly_fast(FastRun(load_scenario("head_on"), record_file=record))
    assert out.decisions > 100
    return record


Kinds = list[tuple[int, str, _ScannerDecoder | None]]


def _msgs(spec: list[tuple[int, float]]) -> tuple[list[RecordedMessage], Kinds]:
    msgs = [RecordedMessage("/x", t, b"", "raw") for _, t in spec]
    kinds: Kinds = [(k, "", None) for k, _ in spec]
    return msgs, kinds


def _times(spec: list[tuple[int, float]]) -> list[float]:
    msgs, kinds = _msgs(spec)
    kept, kept_kinds = _without_idle(msgs, kinds)
    assert len(kept) == len(kept_kinds)
    return [m.time_s for m in kept]


def test_which_are_left_out() -> None:
    o, d = _K_OTHER, _K_DECISIONS
    assert _times([]) == []
    assert _times([(o, 1.0)]) == [1.0]  # the last: its timers are due
    assert _times([(o, 1.0), (d, 2.0)]) == [2.0]
    assert _times([(o, 2.0), (d, 2.0)]) == [2.0]  # the same time: the next one runs them
    assert _times([(o, 3.0), (d, 2.0)]) == [3.0, 2.0]  # later than the next: kept
    assert _times([(o, 1.0), (o, 3.0), (d, 2.0), (o, 2.5)]) == [3.0, 2.0, 2.5]
    assert _times([(d, 1.0), (o, 1.5), (o, 1.7), (d, 2.0)]) == [1.0, 2.0]


def test_same_replay_as_with_every_message(head_on: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    lean = Replayer(head_on)
    a = lean.run()
    full = Replayer(head_on)
    with monkeypatch.context() as m:
        m.setattr(replay_mod, "_without_idle", lambda msgs, kinds: (msgs, kinds))
        b = full.run()
    msgs = lean.recording.messages
    kinds = [lean._kind(msg.topic) for msg in msgs]
    assert len(_without_idle(msgs, kinds)[0]) < len(msgs)  # some are left out
    assert a.reproduced and b.reproduced
    assert a.decisions == b.decisions and a.vehicle_modes == b.vehicle_modes
    sa, sb = lean.link.session, full.link.session
    assert sa.stats == sb.stats and sa.codec.mav.seq == sb.codec.mav.seq
    assert (lean.now_s, lean._next_link_s, lean._next_tick_s) == (
        full.now_s, full._next_link_s, full._next_tick_s,
    )  # fmt: skip
