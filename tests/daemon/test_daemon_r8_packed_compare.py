"""Replay compares a recorded decision with the new record without decoding it (msgpack bytes of
both, ``Replayer._replay_packed``): the same results as decoding every one, and a changed
decision still reported field by field."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import pytest

from companion.daemon.sim_fast import FastRun, fly_fast
from companion.recording import replay as replay_mod
from companion.recording import topics
from companion.recording.reader import RecordedMessage
from companion.recording.recorder import decision_payload
from companion.recording.replay import RecordedDecisions, Replayer, ReplayResult
from sitl_mock.scenario import load_scenario

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module")
def head_on(tmp_path_factory: pytest.TempPathFactory) -> Path:
    record = tmp_path_factory.mktemp("head_on") / "head_on.mcap"
    out = fly_fast(FastRun(load_scenario("head_on"), record_file=record, duration_s=6.0))
    assert out.decisions > 100
    return record


def _decoding(replayer: Replayer, monkeypatch: pytest.MonkeyPatch) -> ReplayResult:
    """The replay with the msgpack read declined: every decision decoded and compared."""
    with monkeypatch.context() as m:
        m.setattr(replay_mod, "json_as_msgpack", lambda p: [None] * len(p))
        return replayer.run()


def _edit(replayer: Replayer, index: int, edit: Any) -> int:
    """Edit the ``index``-th recorded decision, written back as the recorder writes it."""
    msgs = replayer.recording.messages
    at = [i for i, m in enumerate(msgs) if m.topic == topics.DECISIONS][index]
    rec = msgs[at].json()
    edit(rec)
    msgs[at] = dataclasses.replace(msgs[at], data=decision_payload(rec))
    return int(rec["seq"])


def _packed_calls(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    calls: list[int] = []
    original = Replayer._replay_packed

    def counted(self: Replayer, packed: Any, result: ReplayResult) -> None:
        calls.append(1)
        original(self, packed, result)

    monkeypatch.setattr(Replayer, "_replay_packed", counted)
    return calls


def test_the_packed_comparison_gives_what_decoding_gives(
    head_on: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    seen: list[tuple[dict[str, Any], dict[str, Any] | None]] = []
    fast = Replayer(head_on, on_decision=lambda d, rec: seen.append((d, rec)))
    slow = Replayer(head_on)
    b = _decoding(slow, monkeypatch)
    calls = _packed_calls(monkeypatch)
    a = fast.run()
    assert a.reproduced and b.reproduced
    assert len(calls) == len(a.decisions) == len(b.decisions)  # every one compared packed
    assert a.decisions == b.decisions and a.recorded == b.recorded
    assert isinstance(a.recorded, RecordedDecisions)
    assert [rec for _, rec in seen] == list(b.recorded)  # the callback gets the records


def test_a_record_left_undecoded_is_read_when_used(
    head_on: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    result = Replayer(head_on).run()
    recorded = result.recorded
    assert isinstance(recorded, RecordedDecisions)
    items = recorded._items
    assert all(isinstance(x, RecordedMessage) for x in items)  # none needed as a dict
    want = [m.json() for m in Replayer(head_on).recording.topic(topics.DECISIONS)]
    assert len(recorded) == len(want) and bool(recorded)
    assert recorded[-1] == want[-1] and recorded[0] == want[0]
    assert isinstance(items[-1], dict) and isinstance(items[1], RecordedMessage)  # kept once read
    assert recorded[2:5] == want[2:5]
    assert recorded == want and list(recorded) == want
    assert recorded != want[:-1] and recorded != "not a list"
    assert all(d["scan_s"] == w["scan_s"] for d, w in zip(recorded, want, strict=True))


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        (lambda r: r.update(n_points=r["n_points"] + 1), "n_points"),
        (lambda r: r.update(accel_ned_m_s2=[v + 1e-6 for v in r["accel_ned_m_s2"]]), "accel"),
        (lambda r: r.update(engaged=not r["engaged"]), "engaged"),
        (lambda r: r.update(problems=["edited"]), "problems"),
    ],
)
def test_a_changed_decision_is_reported_as_decoding_reports_it(
    head_on: Path, monkeypatch: pytest.MonkeyPatch, edit: Any, field: str
) -> None:
    fast, slow = Replayer(head_on), Replayer(head_on)
    seq = _edit(fast, 40, edit)
    assert _edit(slow, 40, edit) == seq
    b = _decoding(slow, monkeypatch)
    calls = _packed_calls(monkeypatch)
    a = fast.run()
    assert len(calls) == len(a.decisions)  # the edited one was still read packed
    assert not a.reproduced
    assert [m[0] for m in a.mismatches] == [seq]
    assert a.mismatches == b.mismatches


def test_a_changed_track_float_by_one_ulp_is_reported(head_on: Path) -> None:
    replayer = Replayer(head_on)
    msgs = replayer.recording.messages
    decisions = [i for i, m in enumerate(msgs) if m.topic == topics.DECISIONS]
    at = next(i for i in decisions if msgs[i].json()["tracks"])
    rec = msgs[at].json()
    rec["tracks"][0]["radius_m"] = math.nextafter(rec["tracks"][0]["radius_m"], math.inf)
    msgs[at] = dataclasses.replace(msgs[at], data=decision_payload(rec))
    result = replayer.run()
    assert [m[0] for m in result.mismatches] == [rec["seq"]]
    assert result.mismatches[0][1]["tracks"] == rec["tracks"]


def test_a_changed_non_compared_field_is_not_a_mismatch(head_on: Path) -> None:
    replayer = Replayer(head_on)
    _edit(replayer, 40, lambda r: r.update(reason="edited by hand"))
    result = replayer.run()
    assert result.mismatches == [] and result.reproduced


def test_a_record_msgpack_cannot_pack_is_compared_by_decoding(
    head_on: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    replayer = Replayer(head_on)

    def refuse(obj: Any) -> bytes:
        raise TypeError("can not serialize")

    replayer._pack = refuse
    replayer.core.pipeline._pack = refuse  # (the record's own bytes: the dict form then)
    result = replayer.run()
    assert result.reproduced
    items = result.recorded
    assert isinstance(items, RecordedDecisions)
    assert all(isinstance(x, dict) for x in items._items)  # each decoded to be compared


def test_a_decision_outside_the_plain_form_goes_the_decoding_way(head_on: Path) -> None:
    replayer = Replayer(head_on)
    msgs = replayer.recording.messages
    at = [i for i, m in enumerate(msgs) if m.topic == topics.DECISIONS][10]
    rec = msgs[at].json()
    msgs[at] = dataclasses.replace(msgs[at], data=json.dumps(rec).encode())  # with spaces
    result = replayer.run()
    assert result.reproduced
    assert isinstance(result.recorded, RecordedDecisions)
    assert isinstance(result.recorded._items[10], dict)


def test_the_replayed_link_builds_no_packet_bytes_and_decides_the_same(head_on: Path) -> None:
    built, skipped = Replayer(head_on), Replayer(head_on)
    assert skipped.link.session.discard_output  # replay's own setting
    built.link.session.discard_output = False
    a, b = built.run(), skipped.run()
    assert a.reproduced and b.reproduced and a.decisions == b.decisions
    sa, sb = built.link.session, skipped.link.session
    assert sa.stats == sb.stats and sa.stats.setpoints_sent > 50
    assert sa.codec.mav.seq == sb.codec.mav.seq
    assert built.link.transport.bytes_out > skipped.link.transport.bytes_out
    # with a tap (a recorder) the bytes are built whatever the setting says
    seen: list[bytes] = []
    tapped = Replayer(head_on)
    tapped.link.session.add_tap(lambda d, t, data: seen.append(data) if d == "out" else None)
    tapped.run()
    assert tapped.link.transport.bytes_out == built.link.transport.bytes_out
    assert sum(map(len, seen)) == tapped.link.transport.bytes_out
