"""Replay's comparison through the pipeline's msgpack bytes (no record dict built): a decision
reproduced is kept as its bytes, and a deliberately altered recorded decision (one float, one
string, one track more) is reported as a mismatch, field by field, as the decoded comparison
reports it."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import pytest

from companion.daemon.core import DaemonCore
from companion.daemon.pipeline import comparable
from companion.daemon.sim_fast import FastRun, fly_fast
from companion.recording import replay as replay_mod
from companion.recording import topics
from companion.recording.recorder import decision_payload
from companion.recording.replay import Replayer, ReplayResult
from sitl_mock.scenario import load_scenario


@pytest.fixture(scope="module")
def head_on(tmp_path_factory: pytest.TempPathFactory) -> Path:
    record = tmp_path_factory.mktemp("head_on_r9") / "head_on.mcap"
    out = fly_fast(FastRun(load_scenario("head_on"), record_file=record, duration_s=6.0))
    assert out.decisions > 100
    return record


def _edit(replayer: Replayer, edit: Any) -> int:
    """Edit the first recorded decision with a track, written back as the recorder writes it;
    its index among the decisions."""
    msgs = replayer.recording.messages
    decisions = [i for i, m in enumerate(msgs) if m.topic == topics.DECISIONS]
    n, at = next((n, i) for n, i in enumerate(decisions) if msgs[i].json()["tracks"])
    rec = msgs[at].json()
    edit(rec)
    msgs[at] = dataclasses.replace(msgs[at], data=decision_payload(rec))
    return n


def _decoding(replayer: Replayer, monkeypatch: pytest.MonkeyPatch) -> ReplayResult:
    """The replay with every decision decoded and compared as dicts."""
    with monkeypatch.context() as m:
        m.setattr(replay_mod, "json_as_msgpack", lambda p: [None] * len(p))
        return replayer.run()


def test_reproduced_decisions_stay_bytes(head_on: Path) -> None:
    result = Replayer(head_on).run()
    assert result.reproduced
    items = result.decisions._items
    assert all(type(x) is bytes for x in items)  # none built as a dict
    assert list(result.decisions) == list(result.recorded)  # and each reads as recorded


def _track_more(r: dict[str, Any]) -> None:
    r["tracks"].append(dict(r["tracks"][0], id=999))


@pytest.mark.parametrize(
    "edit",
    [
        lambda r: r["tracks"][0]["p_rel_ned_m"].__setitem__(
            0, math.nextafter(r["tracks"][0]["p_rel_ned_m"][0], math.inf)
        ),
        lambda r: r.update(command=r["command"] + "x"),
        _track_more,
    ],
    ids=["one float", "one string", "one track more"],
)
def test_an_altered_decision_is_a_mismatch(
    head_on: Path, monkeypatch: pytest.MonkeyPatch, edit: Any
) -> None:
    fast, slow = Replayer(head_on), Replayer(head_on)
    n = _edit(fast, edit)
    assert _edit(slow, edit) == n
    made: list[bool] = []
    original = DaemonCore.on_scan

    def seen(self: Any, name: str, scan: Any) -> Any:
        step = original(self, name, scan)
        made.append(step is not None and step.packed is not None)
        return step

    monkeypatch.setattr(DaemonCore, "on_scan", seen)
    a = fast.run()
    assert made and all(made)  # every decision made as bytes: the fast path
    b = _decoding(slow, monkeypatch)
    assert not a.reproduced
    assert len(a.mismatches) == 1 and a.mismatches == b.mismatches
    _, want, got = a.mismatches[0]
    assert want == comparable(a.recorded[n]) and want != got
    assert [k for k in want if want[k] != got[k]] == (
        ["command"] if want["command"] != got["command"] else ["tracks"]
    )
    # only the mismatched one was decoded into a dict
    assert [i for i, x in enumerate(a.decisions._items) if type(x) is not bytes] == [n]
    assert a.decisions == b.decisions
