"""Replay decodes recorded poses, decisions and encoder frames a batch at a time: the same
results as one by one, and a payload that cannot be read still fails where it is used."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import pytest

from companion.daemon.sim_fast import FastRun, fly_fast
from companion.errors import RecordingError
from companion.recording import replay as replay_mod
from companion.recording import topics
from companion.recording.recorder import encode_can_frame
from companion.recording.replay import Replayer, ReplayResult
from sitl_mock.scenario import load_scenario

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module")
def from_above(tmp_path_factory: pytest.TempPathFactory) -> Path:
    record = tmp_path_factory.mktemp("from_above") / "from_above.mcap"
    out = fly_fast(FastRun(load_scenario("from_above"), record_file=record))
    assert out.decisions > 100
    return record


def _one_by_one(replayer: Replayer, monkeypatch: pytest.MonkeyPatch) -> ReplayResult:
    """The replay with every batch declined: each payload decoded at its turn."""
    with monkeypatch.context() as m:
        m.setattr(replay_mod, "poses_from_json", lambda p: [None] * len(p))
        m.setattr(replay_mod, "_json_objects", lambda p: [replay_mod._UNREAD] * len(p))
        # decisions too: none read as msgpack, so each goes the decoding path
        m.setattr(replay_mod, "json_as_msgpack", lambda p: [None] * len(p))
        m.setattr(Replayer, "_tilts", lambda self, p: [replay_mod._UNREAD] * len(p))
        return replayer.run()


def _frames(replayer: Replayer) -> list[int]:
    return [
        i for i, m in enumerate(replayer.recording.messages) if m.topic == topics.ENCODER_FRAMES
    ]


def test_batches_give_what_one_by_one_gives(
    from_above: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    batched, single = Replayer(from_above), Replayer(from_above)
    a = batched.run()
    b = _one_by_one(single, monkeypatch)
    assert a.reproduced and b.reproduced
    assert a.decisions == b.decisions and a.recorded == b.recorded
    assert (a.scans_decoded, a.vehicle_modes) == (b.scans_decoded, b.vehicle_modes)
    assert batched._encoder is not None and single._encoder is not None
    assert batched._encoder.counters == single._encoder.counters
    assert batched._encoder.counters.decoded > 1000
    ha, hb = (next(iter(r._histories.values())) for r in (batched, single))
    assert (ha.last, ha.jumps, len(ha)) == (hb.last, hb.jumps, len(hb))


def test_foreign_and_short_encoder_frames_are_handled_as_one_by_one(
    from_above: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    results = []
    for batch in (True, False):
        replayer = Replayer(from_above)
        msgs = replayer.recording.messages
        frames = _frames(replayer)
        # another device's frame, then a frame too short for the angle: that batch one by one
        msgs[frames[3]] = dataclasses.replace(
            msgs[frames[3]], data=encode_can_frame(0x7FF, bytes(8), is_extended_id=False)
        )
        msgs[frames[5]] = dataclasses.replace(msgs[frames[5]], data=msgs[frames[5]].data[:6])
        results.append(replayer.run() if batch else _one_by_one(replayer, monkeypatch))
        assert replayer._encoder is not None
        assert replayer._encoder.counters.other_ids == 1
        assert replayer._encoder.counters.too_short == 1
    assert results[0].decisions == results[1].decisions
    assert results[0].mismatches == results[1].mismatches


def test_an_unreadable_decision_fails_at_its_turn(from_above: Path) -> None:
    seen: list[dict[str, Any]] = []
    replayer = Replayer(from_above, on_decision=lambda d, rec: seen.append(d))
    msgs = replayer.recording.messages
    at = [i for i, m in enumerate(msgs) if m.topic == topics.DECISIONS][40]
    msgs[at] = dataclasses.replace(msgs[at], data=msgs[at].data[:-5])
    with pytest.raises(RecordingError, match=r"the /decisions message at [0-9.]+ s is not JSON"):
        replayer.run()
    assert len(seen) == 40  # the forty before it were replayed and reported


def test_an_unreadable_pose_fails_at_its_turn(from_above: Path) -> None:
    seen: list[dict[str, Any]] = []
    replayer = Replayer(from_above, on_decision=lambda d, rec: seen.append(d))
    msgs = replayer.recording.messages
    poses = [i for i, m in enumerate(msgs) if m.topic == topics.POSES]
    at = poses[100]
    msgs[at] = dataclasses.replace(msgs[at], data=b'{"time_s":1.0}')
    before = sum(1 for m in msgs[:at] if m.topic == topics.DECISIONS)
    with pytest.raises(Exception, match="malformed /poses record"):
        replayer.run()
    assert len(seen) == before > 0


def test_batches_start_small_and_grow() -> None:
    """16 items first, twice as many each batch after, up to _BATCH; every item once, in
    order, and nothing decoded before the first item is asked for."""
    for n in (0, 1, 16, 17, 600, 2000):
        sizes: list[int] = []
        items = replay_mod._in_batches(
            list(range(n)), lambda b, sizes=sizes: sizes.append(len(b)) or b
        )
        assert sizes == []
        assert list(items) == list(range(n))
        expected, left, size = [], n, replay_mod._FIRST_BATCH
        while left > 0:
            expected.append(min(size, left))
            left -= size
            size = min(replay_mod._BATCH, 2 * size)
        assert sizes == expected
    assert replay_mod._FIRST_BATCH == 16 and replay_mod._BATCH == 256
