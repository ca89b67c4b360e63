"""Replay also leaves out the messages nothing reads at whose time no timer is due
(_without_untimed): what the loop does with the rest (each message handled at its time, every
timer run at its time, in the same order, the replay's time at the end) is what it does with
every message; and a recording replays to the same result either way."""

from __future__ import annotations

import math
import random
from pathlib import Path
from types import SimpleNamespace

import pytest

from companion.daemon.sim_fast import FastRun, fly_fast
from companion.recording import replay as replay_mod
from companion.recording.reader import RecordedMessage
from companion.recording.replay import (
    _K_DECISIONS,
    _K_OTHER,
    LINK_STEP_S,
    TICK_S,
    Replayer,
    _ScannerDecoder,
    _timers_after,
    _without_idle,
    _without_untimed,
)
from sitl_mock.scenario import load_scenario

pytestmark = pytest.mark.timeout(120)

Kinds = list[tuple[int, str, _ScannerDecoder | None]]


def _msgs(spec: list[tuple[int, float]]) -> tuple[list[RecordedMessage], Kinds]:
    msgs = [RecordedMessage("/x", t, b"", "raw") for _, t in spec]
    kinds: Kinds = [(k, "", None) for k, _ in spec]
    return msgs, kinds


def _trace(spec: list[tuple[int, float]], start_s: float) -> list[tuple[str, float]]:
    """What the replay loop's timer and time handling does with these messages: each timer run
    and each message read (not ``_K_OTHER``) with the replay's time then; its time at the end."""
    msgs, kinds = _msgs(spec)
    calls: list[tuple[str, float]] = []
    r = Replayer.__new__(Replayer)
    r.now_s = start_s
    r._next_link_s, r._next_tick_s = start_s, start_s
    r.link = SimpleNamespace(step=lambda now_s: calls.append(("link", now_s)))  # type: ignore[assignment]
    r.core = SimpleNamespace(tick=lambda: calls.append(("tick", r.now_s)))  # type: ignore[assignment]
    due = min(r._next_link_s, r._next_tick_s)
    for m, kind in zip(msgs, kinds, strict=True):
        t = m.time_s
        if t < due:  # the loop's test, then _advance
            r.now_s = t
        else:
            r._advance(t)
            due = min(r._next_link_s, r._next_tick_s)
        if kind[0] != _K_OTHER:
            calls.append(("message", r.now_s))
    calls.append(("end", r.now_s))
    return calls


def _lean(spec: list[tuple[int, float]], start_s: float) -> list[tuple[int, float]]:
    msgs, kinds = _msgs(spec)
    kept, kept_kinds = _without_untimed(*_without_idle(msgs, kinds), start_s, start_s)
    assert len(kept) == len(kept_kinds)
    return [(k[0], m.time_s) for m, k in zip(kept, kept_kinds, strict=True)]


def test_timers_after_is_advances_schedule() -> None:
    rng = random.Random(3)
    for _ in range(300):
        start = rng.uniform(-1.0, 1.0)
        r = Replayer.__new__(Replayer)
        r._next_link_s, r._next_tick_s = start, start
        r.link = SimpleNamespace(step=lambda now_s: None)  # type: ignore[assignment]
        r.core = SimpleNamespace(tick=lambda: None)  # type: ignore[assignment]
        link_s, tick_s = start, start
        for t in sorted(rng.uniform(start, start + 1.0) for _ in range(5)):
            r._advance(t)
            link_s, tick_s = _timers_after(link_s, tick_s, t)
            assert (link_s, tick_s) == (r._next_link_s, r._next_tick_s)


def test_which_are_left_out() -> None:
    o, d = _K_OTHER, _K_DECISIONS
    step = LINK_STEP_S / 4
    assert _lean([], 0.0) == []
    assert _lean([(o, 0.0)], 0.0) == [(o, 0.0)]  # the last: kept
    # due at 0.0: the first is kept; then nothing until LINK_STEP_S, and the later one is
    assert _lean([(o, 0.0), (d, -1.0), (o, step), (d, -1.0), (o, LINK_STEP_S), (d, -1.0)],
                 0.0) == [(o, 0.0), (d, -1.0), (d, -1.0), (o, LINK_STEP_S), (d, -1.0)]  # fmt: skip
    # a time that is not finite ends the walk: what follows is kept
    assert _lean([(o, 0.0), (d, -1.0), (d, math.nan), (o, step), (d, -1.0)], 0.0) == [
        (o, 0.0), (d, -1.0), (d, math.nan), (o, step), (d, -1.0),
    ]  # fmt: skip


def test_the_loop_does_the_same_with_what_is_left() -> None:
    rng = random.Random(11)
    left_out = 0
    for _ in range(400):
        start = rng.choice([0.0, rng.uniform(-1.0, 1.0)])
        spec: list[tuple[int, float]] = []
        t = start
        for _ in range(rng.randrange(0, 30)):
            t += rng.choice([0.0, rng.uniform(0.0, 0.6 * TICK_S)])
            # times out of file order too (a setpoint stamped after the next chunk)
            late = rng.random() < 0.3
            spec.append((rng.choice([_K_OTHER, _K_DECISIONS]), t + (0.004 if late else 0.0)))
        lean = _lean(spec, start)
        left_out += len(spec) - len(lean)
        assert _trace(lean, start) == _trace(spec, start)
    assert left_out > 0


@pytest.fixture(scope="module")
def head_on(tmp_path_factory: pytest.TempPathFactory) -> Path:
    record = tmp_path_factory.mktemp("head_on_untimed") / "head_on.mcap"
    out = fly_fast(FastRun(load_scenario("head_on"), record_file=record))
    assert out.decisions > 100
    return record


def test_same_replay_as_with_every_message(head_on: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    lean = Replayer(head_on)
    a = lean.run()
    full = Replayer(head_on)
    with monkeypatch.context() as m:
        m.setattr(replay_mod, "_without_idle", lambda msgs, kinds: (msgs, kinds))
        m.setattr(replay_mod, "_without_untimed", lambda msgs, kinds, link_s, tick_s: (msgs, kinds))
        b = full.run()
    assert a.reproduced and b.reproduced
    assert a.decisions == b.decisions and a.vehicle_modes == b.vehicle_modes
    sa, sb = lean.link.session, full.link.session
    assert sa.stats == sb.stats and sa.codec.mav.seq == sb.codec.mav.seq
    assert (lean.now_s, lean._next_link_s, lean._next_tick_s) == (
        full.now_s, full._next_link_s, full._next_tick_s,
    )  # fmt: skip
