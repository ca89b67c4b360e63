"""Replay's timers (the link's step, the daemon's tick) run in the order they fall due, so that
advancing in several steps runs them as one advance does: replay may leave out messages nothing
reads (_without_idle) only because of that."""

from __future__ import annotations

import itertools
import random
from types import SimpleNamespace

from companion.recording import replay as replay_mod
from companion.recording.replay import Replayer


def _timers(
    calls: list[tuple[str, float]],
    polls: list[float] | None = None,
    ticks: list[float] | None = None,
) -> Replayer:
    """A replayer with only its timers; ``polls`` and ``ticks``: the recorded times (a
    recording's /timers), none: the regular grid from 0."""
    r = Replayer.__new__(Replayer)
    r.now_s = 0.0
    r._link_times = replay_mod._TimerRuns(list(polls or []), replay_mod.LINK_STEP_S)
    r._tick_times = replay_mod._TimerRuns(list(ticks or []), replay_mod.TICK_S)
    r._next_link_s, r._next_tick_s = r._link_times.first(0.0), r._tick_times.first(0.0)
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


def _irregular(rng: random.Random, period_s: float, end_s: float) -> list[float]:
    """A live timer's run times: its period, each run late by what the loop was doing."""
    out, t = [], rng.uniform(0.0, period_s)
    while t < end_s:
        out.append(t)
        t += period_s + rng.expovariate(1.0 / (0.2 * period_s))
    return out


def test_recorded_times_are_run_in_order_then_the_grid_after_the_last() -> None:
    rng = random.Random(11)
    polls = _irregular(rng, replay_mod.LINK_STEP_S, 1.0)
    ticks = _irregular(rng, replay_mod.TICK_S, 1.0)
    calls: list[tuple[str, float]] = []
    _timers(calls, polls, ticks)._advance(1.5)
    links = [t for name, t in calls if name == "link"]
    tick_times = [t for name, t in calls if name == "tick"]
    assert links[: len(polls)] == polls  # every recorded run, at its time, none in between
    assert tick_times[: len(ticks)] == ticks
    # past the last recorded run, the live period (a recording cut short loses its tail)
    after = links[len(polls) :]
    assert after and after[0] == polls[-1] + replay_mod.LINK_STEP_S
    assert all(abs(b - a - replay_mod.LINK_STEP_S) < 1e-9 for a, b in itertools.pairwise(after))
    times = [t for _, t in calls]
    assert times == sorted(times)


def test_advancing_in_steps_runs_recorded_timers_as_one_advance() -> None:
    rng = random.Random(5)
    for _ in range(100):
        polls = _irregular(rng, replay_mod.LINK_STEP_S, 2.0)
        ticks = _irregular(rng, replay_mod.TICK_S, 2.0)
        end = rng.uniform(0.0, 2.5)
        cuts = sorted(rng.uniform(0.0, end) for _ in range(rng.randrange(1, 8)))
        once: list[tuple[str, float]] = []
        _timers(once, polls, ticks)._advance(end)
        stepped: list[tuple[str, float]] = []
        r = _timers(stepped, polls, ticks)
        for t in itertools.chain(cuts, [end]):
            r._advance(t)
        assert stepped == once
