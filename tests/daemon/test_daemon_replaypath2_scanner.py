"""Replay reads the recorded scanner chunks ahead (whole frames become scans a batch at a time):
the same scans, codec counters and decisions as chunk by chunk through the codec, damaged and
mode-changing recordings included; and the decisions' batch JSON reading is m.json()'s."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import pytest

from companion.daemon.sim_fast import FastRun, fly_fast
from companion.recording import replay as replay_mod
from companion.recording import topics
from companion.recording.reader import RecordedMessage
from companion.recording.replay import Replayer, ReplayResult
from drivers.lms2xx.codec import Lms2xxCodec
from sitl_mock.scenario import load_scenario

pytestmark = pytest.mark.timeout(120)

_RX = "/scanner/front/rx"


@pytest.fixture(scope="module")
def head_on(tmp_path_factory: pytest.TempPathFactory) -> Path:
    record = tmp_path_factory.mktemp("head_on") / "head_on.mcap"
    out = fly_fast(FastRun(load_scenario("head_on"), record_file=record))
    assert out.decisions > 100
    return record


def _run(replayer: Replayer, monkeypatch: pytest.MonkeyPatch, ahead: bool) -> ReplayResult:
    """The replay with the scanner read-ahead on, or off (every chunk through the codec)."""
    with monkeypatch.context() as m:
        if not ahead:
            m.setattr(replay_mod._ScannerDecoder, "read_ahead", lambda self, chunks: None)
        return replayer.run(jobs=1)  # (the decoders are this process's then)


def _compare(
    edit: Any, monkeypatch: pytest.MonkeyPatch, path: Path
) -> tuple[ReplayResult, list[Replayer]]:
    results, replayers = [], []
    for ahead in (True, False):
        replayer = Replayer(path)
        edit(replayer.recording.messages)
        results.append(_run(replayer, monkeypatch, ahead))
        replayers.append(replayer)
    a, b = results
    assert a.decisions == b.decisions and a.recorded == b.recorded
    assert a.mismatches == b.mismatches
    assert (a.scans_decoded, a.scans_unmatched) == (b.scans_decoded, b.scans_unmatched)
    ca, cb = (r._scanners["front"].codec for r in replayers)
    assert ca.stats == cb.stats
    assert (ca.buffered, ca.awaiting, ca._base, ca._quiet) == (
        cb.buffered,
        cb.awaiting,
        cb._base,
        cb._quiet,
    )
    return a, replayers


def _chunks(msgs: list[RecordedMessage]) -> list[int]:
    return [i for i, m in enumerate(msgs) if m.topic == _RX and len(m.data) > 700]


def test_read_ahead_is_chunk_by_chunk(head_on: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    taken = [0]
    original = Lms2xxCodec.take_whole_frame

    def counting(self: Lms2xxCodec, n: int) -> bool:
        ok = original(self, n)
        taken[0] += ok
        return ok

    monkeypatch.setattr(Lms2xxCodec, "take_whole_frame", counting)
    result, _ = _compare(lambda msgs: None, monkeypatch, head_on)
    assert result.reproduced and result.scans_decoded > 100
    assert taken[0] >= len(result.decisions)  # every decided scan came from the read-ahead


def test_damaged_and_split_chunks(head_on: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def damage(msgs: list[RecordedMessage]) -> None:
        at = _chunks(msgs)
        bad = bytearray(msgs[at[20]].data)
        bad[100] ^= 0x40  # a CRC failure
        msgs[at[20]] = dataclasses.replace(msgs[at[20]], data=bytes(bad))
        # a telegram cut in two: its first half is held while the next chunk arrives
        i = at[40]
        whole = msgs[i]
        msgs[i : i + 1] = [
            dataclasses.replace(whole, data=whole.data[:300]),
            dataclasses.replace(whole, data=whole.data[300:]),
        ]
        # a chunk holding a telegram and the start of the next
        j, k = _chunks(msgs)[60:62]
        msgs[j] = dataclasses.replace(msgs[j], data=msgs[j].data + msgs[k].data[:10])

    declined = [0]
    original = Lms2xxCodec.take_whole_frame

    def counting(self: Lms2xxCodec, n: int) -> bool:
        ok = original(self, n)
        declined[0] += not ok
        return ok

    monkeypatch.setattr(Lms2xxCodec, "take_whole_frame", counting)
    result, replayers = _compare(damage, monkeypatch, head_on)
    assert declined[0] >= 1  # a whole frame read ahead while bytes were held: fed instead
    assert replayers[0]._scanners["front"].codec.stats.crc_failures >= 1
    assert not result.reproduced  # the damaged scan's decision cannot be found


def test_a_measuring_mode_change_mid_batch(head_on: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def change(msgs: list[RecordedMessage]) -> None:
        at = _chunks(msgs)[30]
        event = {"time_s": msgs[at].time_s, "kind": "scanner_streaming", "scanner": "front",
                 "measuring_mode": 3}  # fmt: skip
        msgs.insert(at, RecordedMessage(topics.EVENTS, msgs[at].time_s,
                                        json.dumps(event).encode(), "json"))  # fmt: skip

    result, replayers = _compare(change, monkeypatch, head_on)
    assert replayers[0]._scanners["front"].measuring_mode == 3
    assert result.scans_decoded > 100


def test_decision_json_batch_is_m_json() -> None:
    payloads = [
        b'{"a":1,"b":[1.5,-0.0,null],"c":"x"}',
        b' {"a":1}',  # leading space: m.json reads it, the batch leaves it
        b'{"a":1} ',
        b'{"a":1}{"b":2}',
        b'{"a":',
        b"[1,2]",
        b'{"\xc3\xa9":"\xe2\x82\xac"}',
        b'{"a":"\xff"}',
        b'{\x00"a":1}',
        b"",
    ]
    msgs = [RecordedMessage(topics.DECISIONS, 0.0, p, "json") for p in payloads]
    got = replay_mod._json_objects(msgs)
    assert len(got) == len(msgs)
    for m, obj in zip(msgs, got, strict=True):
        if obj is not replay_mod._UNREAD:
            assert obj == m.json() and json.dumps(obj) == json.dumps(m.json())
    taken = [obj is not replay_mod._UNREAD for obj in got]
    assert taken == [True, False, False, False, False, False, True, False, False, False]
    assert got[1] is replay_mod._UNREAD and msgs[1].json() == {"a": 1}


def test_replay_freezes_the_collector_only_while_it_runs_as_fast_as_it_goes(head_on: Path) -> None:
    import gc

    # gc.get_freeze_count() walks every frozen object (the whole test process's heap while the
    # fast replay runs: ~0.1 s a call late in a suite run), so it is read at every 25th
    # decision, the first included, not at each: replay freezes once before its first
    # decision and unfreezes once after its last, so any decision shows the same count.
    seen: list[int] = []
    calls = [0]

    def sample(new: object, rec: object) -> None:
        if calls[0] % 25 == 0:
            seen.append(gc.get_freeze_count())
        calls[0] += 1

    fast = Replayer(head_on, on_decision=sample)
    assert fast.run().reproduced
    assert len(seen) >= 4, len(seen)  # sampled all through the replay
    assert min(seen) > 0 and gc.get_freeze_count() == 0  # frozen while it ran, not after
    seen.clear()
    calls[0] = 0
    paced = Replayer(head_on, on_decision=sample)
    assert paced.run(speed=1e9).reproduced  # paced (minutes, at real time): never frozen
    assert len(seen) >= 4, len(seen)
    assert max(seen) == 0 and gc.get_freeze_count() == 0
