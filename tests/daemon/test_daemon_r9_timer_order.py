"""Replay's timers (the link's step, the daemon's tick) run in the order they fall due, so that
advancing in several steps runs them as one advance does: replay may leave out messages nothing
reads (_without_idle) only because of that."""

from __future__ import annotations

import itertools
import random
from types import SimpleNamespace

from companion.recording import replay as replay_mod
from companion.recording.replay import Replayer


def _timers(calls: list[tuple[str, float]]) -> Replayer:
    r = Replayer.__new__(Replayer)
    r.now_s = 0.0
    r._next_link_s, r._next_tick_s = 0.0, 0.0
    r.link = SimpleNamespace(step=lambda now_s: calls.append(("link", now_s)))  # type: ignore[assignment]
    r.core = SimpleNamespace(tick=lambda: calls.append(("tick", r.now_s)))  # type: ignore[assignment]
    return r


def test_the_timers_run_by_due_time_the_links_first_on_a_tie() -> None:
    calls: list[tuple[str, float]] = []
    r = _timers(calls)
    r._advance(3 * replay_mod.TICK_S + 1e-9)
    times = [t for _, t in calls]
    assert times == sorted(times)
    assert calls[0] == ("link", 0.0) and calls[1] == ("tick", 0.0)
    assert {name for name, _ in calls} == {"link", "tick"}


def test_advancing_in_steps_runs_the_timers_as_one_advance() -> None:
    rng = random.Random(7)
    for _ in range(200):
        end = rng.uniform(0.0, 2.0)
        cuts = sorted(rng.uniform(0.0, end) for _ in range(rng.randrange(1, 8)))
        once: list[tuple[str, float]] = []
        _timers(once)._advance(end)
        stepped: list[tuple[str, float]] = []
        r = _timers(stepped)
        for t in itertools.chain(cuts, [end]):
            r._advance(t)
        assert stepped == once
        assert r.now_s == end
