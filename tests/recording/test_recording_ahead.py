"""Replay with perception run ahead in a second process (``jobs=2``, companion.recording.ahead):
the same decisions as in one process, bit for bit, on shipped scenarios of both personalities
and the nodding scanner; the snapshots handed over are the ones perception made; a lost or
diverging perception process is noticed and the replay starts over in one process, telling
``on_decision`` each decision once; a perception failure reaches the pipeline as in one process.
"""

from __future__ import annotations

import logging
import os
import random
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion.daemon.sim_fast import FastRun, fly_fast
from companion.errors import ConfigError
from companion.perception import Perception, PerceptionSnapshot, StackedTracks
from companion.perception.transfer import SnapshotPacker, SnapshotRows, same_snapshot
from companion.recording import ahead
from companion.recording import replay as replay_mod
from companion.recording.replay import Replayer
from sitl_mock.scenario import load_scenario

pytestmark = pytest.mark.timeout(180)


def _flown(tmp: Path, name: str, duration_s: float) -> Path:
    record = tmp / f"{name}.mcap"
    out = fly_fast(FastRun(load_scenario(name), record_file=record, duration_s=duration_s))
    assert out.decisions > 20 * duration_s
    return record


@pytest.fixture(scope="module")
def flights(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("ahead")
    return {
        "head_on": _flown(tmp, "head_on", 7.0),
        "crossing_ardupilot": _flown(tmp, "crossing_ardupilot", 7.0),
        "from_above": _flown(tmp, "from_above", 7.0),
    }


def _decisions(result: Any) -> list[dict[str, Any]]:
    return list(result.decisions)


@pytest.mark.parametrize("name", ["head_on", "crossing_ardupilot", "from_above"])
def test_two_processes_make_the_same_decisions_as_one(flights: dict[str, Path], name: str) -> None:
    one = Replayer(flights[name]).run(jobs=1)
    two = Replayer(flights[name]).run(jobs=2)
    assert one.processes == 1 and two.processes == 2
    assert one.reproduced and two.reproduced
    assert _decisions(two) == _decisions(one)
    assert two.scans_decoded == one.scans_decoded and two.vehicle_modes == one.vehicle_modes
    assert two.ahead_cpu_s is not None and two.ahead_cpu_s > 0
    # a threat was met and avoided in these flights: the comparison saw real decisions
    assert any(d.get("threat") for d in _decisions(two))


def test_the_default_uses_two_processes_for_a_long_unpaced_replay(
    flights: dict[str, Path],
) -> None:
    cores = len(os.sched_getaffinity(0))
    result = Replayer(flights["head_on"]).run()
    assert result.processes == (2 if cores >= 2 else 1)
    assert result.reproduced


def test_a_short_or_paced_replay_stays_in_one_process(tmp_path: Path) -> None:
    short = _flown(tmp_path, "head_on", 3.0)
    assert Replayer(short).run().processes == 1  # (below AHEAD_MIN_S: the fork costs more)
    paced = Replayer(short).run(speed=1000.0, jobs=2)
    assert paced.processes == 1 and paced.reproduced


def test_jobs_other_than_one_or_two_are_refused(flights: dict[str, Path]) -> None:
    with pytest.raises(ConfigError, match="jobs must be 1 or 2"):
        Replayer(flights["head_on"]).run(jobs=3)


def _snapshots(record: Path) -> list[PerceptionSnapshot]:
    """Every snapshot perception makes in a one-process replay of ``record``."""
    replayer = Replayer(record)
    perception = replayer.core.pipeline.perception
    made: list[PerceptionSnapshot] = []
    inner = perception.snapshot

    def kept(now_s: float, poses: Any) -> PerceptionSnapshot:
        snap = inner(now_s, poses)
        made.append(snap)
        return snap

    perception.snapshot = kept  # type: ignore[method-assign]
    assert replayer.run(jobs=1).reproduced
    return made


def test_snapshots_come_back_bit_for_bit_in_batches_of_any_size(
    flights: dict[str, Path],
) -> None:
    made = _snapshots(flights["crossing_ardupilot"])
    assert any(isinstance(s.tracks, StackedTracks) and len(s.tracks) >= 2 for s in made)
    assert any(not s.tracks for s in made)
    rng = random.Random(7)
    packer = SnapshotPacker(tracks_hint=1, snapshots_hint=1)  # (made to grow)
    i = 0
    while i < len(made):
        batch = made[i : i + rng.randint(1, 80)]
        i += len(batch)
        heads = [packer.add(s) for s in batch]
        snapshots, tracks = packer.snapshots, packer.tracks
        body = bytearray(b"".join(a.tobytes() for a in packer.take()))
        rows = SnapshotRows(body, 0, snapshots, tracks)
        for head, snap in zip(heads, batch, strict=True):
            back = rows.next(head)
            assert same_snapshot(back, snap)
            assert back.ok == snap.ok and back.reason == snap.reason
            if snap.tracks:
                st, sb = snap.tracks, back.tracks
                assert isinstance(st, StackedTracks) and isinstance(sb, StackedTracks)
                for a, b in ((st.state_ned, sb.state_ned), (st.rel_ned, sb.rel_ned),
                             (st.covariance, sb.covariance), (st.flags, sb.flags)):  # fmt: skip
                    assert a.dtype == b.dtype and a.shape == b.shape
                    assert b.flags.c_contiguous and b.flags.writeable and b.flags.aligned
                    assert a.tobytes() == b.tobytes()
                assert np.asarray(sb.radius_m).tobytes() == np.asarray(st.radius_m).tobytes()
                assert [t.track_id for t in sb] == [t.track_id for t in st]
                assert [t.updates for t in sb] == [t.updates for t in st]


def test_tracks_that_are_not_stacked_are_not_sent(flights: dict[str, Path]) -> None:
    made = [s for s in _snapshots(flights["head_on"]) if s.tracks][:1]
    snap = made[0]
    listed = PerceptionSnapshot(
        snap.time_s, snap.status, snap.reason, tuple(snap.tracks),
        snap.vehicle_position_ned_m, snap.vehicle_velocity_ned_m_s,
    )  # fmt: skip
    packer = SnapshotPacker()
    with pytest.raises(TypeError, match="not sent"):
        packer.add(listed)
    assert packer.snapshots == 0 and packer.tracks == 0


def _dies_after(n: int) -> Any:
    """perceive_only whose child process dies, without a word, after ``n`` scans."""
    real = replay_mod.perceive_only

    def perceive_only(*args: Any) -> Any:
        on_scan = real(*args)
        count = [0]

        def dying(scanner: str, scan: Any) -> None:
            count[0] += 1
            if count[0] > n:
                os._exit(3)
            on_scan(scanner, scan)

        return dying

    return perceive_only


def test_a_lost_perception_process_means_one_process_from_the_start(
    flights: dict[str, Path], monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    monkeypatch.setattr(replay_mod, "perceive_only", _dies_after(150))
    told: list[int] = []
    replayer = Replayer(flights["head_on"], on_decision=lambda new, rec: told.append(new["seq"]))
    with caplog.at_level(logging.WARNING, logger="companion.recording.replay"):
        result = replayer.run(jobs=2)
    assert "perception process is lost" in caplog.text
    assert "stopped without saying so" in caplog.text
    assert result.processes == 1 and result.reproduced
    # each decision told once, in order, though the first 150 or so were made twice
    assert told == [d["seq"] for d in result.decisions]
    assert len(told) == len(set(told)) and len(told) > 150


def test_what_a_lost_attempt_said_is_not_said_again(
    flights: dict[str, Path], monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    """The replay in one process after a lost perception process makes the lost attempt's
    warnings again: each is said once, and a warning only the second replay reaches is said."""
    from companion.daemon import stages

    monkeypatch.setattr(replay_mod, "perceive_only", _dies_after(150))
    real = stages.Solver.__call__
    calls: dict[int, int] = {}  # Solver instance -> its calls (the retry builds a new one)
    core_log = logging.getLogger("companion.daemon.core")

    def counted(self: Any, *args: Any, **kwargs: Any) -> Any:
        n = calls[id(self)] = calls.get(id(self), 0) + 1
        if n in (10, 40):
            core_log.warning("solver call %d", n)  # (in both attempts)
        first = next(iter(calls.values()))
        if len(calls) == 2 and n == first + 10:
            core_log.warning("past the lost attempt's end")  # (in the retry only)
        return real(self, *args, **kwargs)

    monkeypatch.setattr(stages.Solver, "__call__", counted)
    # (its own level: an in-process `replay` CLI run before quiets companion.daemon)
    caplog.set_level(logging.WARNING, logger="companion.daemon.core")
    with caplog.at_level(logging.WARNING):
        result = Replayer(flights["head_on"]).run(jobs=2)
    assert result.processes == 1 and result.reproduced and len(calls) == 2
    said = [r.getMessage() for r in caplog.records]
    assert sum("perception process is lost" in m for m in said) == 1, said
    assert said.count("solver call 10") == 1 and said.count("solver call 40") == 1, said
    assert said.count("past the lost attempt's end") == 1, said
    # ... and the filter is gone: the same warning, said again after the replay, is said
    core_log.warning("solver call 40")
    assert [r.getMessage() for r in caplog.records].count("solver call 40") == 2


def test_an_outcome_of_another_call_is_never_used(
    flights: dict[str, Path], monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    """A child whose poses differ from the parent's (here: one pose fewer from scan 100 on)
    is caught by the key check, and the replay is right all the same."""
    real = ahead.StepWriter.scanned
    count = [0]

    def shifted(self: Any, scanner: str, scan: Any, poses: Any, result: Any) -> None:
        count[0] += 1
        real(self, scanner, scan, poses[1:] if count[0] > 100 else poses, result)

    monkeypatch.setattr(ahead.StepWriter, "scanned", shifted)
    with caplog.at_level(logging.WARNING, logger="companion.recording.replay"):
        result = Replayer(flights["head_on"]).run(jobs=2)
    assert "is not that of the scan asked for" in caplog.text
    assert result.processes == 1 and result.reproduced


class _BadScanError(RuntimeError):
    pass


def test_a_perception_failure_reaches_the_pipeline_as_in_one_process(
    flights: dict[str, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    real = Perception.process_scan
    calls = [0]

    def failing(self: Perception, *args: Any, **kwargs: Any) -> Any:
        calls[0] += 1
        if calls[0] == 120:
            raise _BadScanError("scan 120 is bad")
        return real(self, *args, **kwargs)

    monkeypatch.setattr(Perception, "process_scan", failing)
    one = Replayer(flights["head_on"]).run(jobs=1)
    calls[0] = 0  # (the child starts from this count too: it is forked after this)
    two = Replayer(flights["head_on"]).run(jobs=2)
    assert two.processes == 2
    # the live run did not fail there: both report that one decision as not made, the same way
    assert len(one.mismatches) == 1 and two.mismatches == one.mismatches
    assert _decisions(two) == _decisions(one)


def test_perception_ahead_checks_every_outcome() -> None:
    """PerceptionAhead on frames made in memory: an END before the replay's end, a BROKEN
    child, an unknown kind: each is AheadLost, never an outcome handed on."""
    for outcomes, what in (
        ([(ahead.END, 0.1)], "ended before"),
        ([(ahead.BROKEN, "RecordingError: bad")], "stopped: RecordingError"),
        ([(99, None)], "unknown kind"),
    ):
        frames = iter([(SnapshotRows(bytearray(), 0, 0, 0), outcomes)])
        proxy = ahead.PerceptionAhead(lambda frames=frames: next(frames))
        with pytest.raises(ahead.AheadLost, match=what):
            proxy.snapshot(1.0, [])


def test_the_parent_takes_the_scans_stamps_from_the_child() -> None:
    """PerceptionAhead.scans: stand-in scans holding the child's stamps (nothing else: any
    other field raises), and AheadLost for another scanner's chunk or an outcome of another
    kind."""
    sent: list[bytes] = []
    writer = ahead.StepWriter(sent.append)
    writer.scans("front", [])
    writer.scans("front", [_stamped(1.25), _stamped(1.5)])
    writer.scans("rear", [_stamped(2.0)])
    writer.end(0.1)
    data = sent[0]
    header = ahead.HEADER.unpack(data[: ahead.HEADER.size])
    frames = iter([ahead.frame_outcomes(bytearray(data[ahead.HEADER.size :]), header)])
    proxy = ahead.PerceptionAhead(lambda: next(frames))
    assert proxy.scans("front") == []
    two = proxy.scans("front")
    assert [s.received_s for s in two] == [1.25, 1.5]
    with pytest.raises(AttributeError):
        _ = two[0].ranges_m  # (perception's fields stay in the child)
    with pytest.raises(ahead.AheadLost, match="not the scans of 'front'"):
        proxy.scans("front")  # (the next chunk is the rear scanner's)
    for outcomes in ([(ahead.SNAPSHOT, 1.0, 3, None)], [(ahead.RECORD, b"", None)]):
        frames = iter([(SnapshotRows(bytearray(), 0, 0, 0), outcomes)])
        other = ahead.PerceptionAhead(lambda frames=frames: next(frames))
        with pytest.raises(ahead.AheadLost, match="is not the scans of"):
            other.scans("front")


def test_a_stretch_without_snapshots_is_sent_on() -> None:
    """Scanner chunks and recorded decisions with no scan decided (a gap, another scanner's
    decisions) fill a frame of OUTCOMES_MAX outcomes, sent without waiting for a snapshot."""
    sent: list[bytes] = []
    writer = ahead.StepWriter(sent.append)
    for i in range(ahead.OUTCOMES_MAX - 1):
        writer.scans("front", [_stamped(float(i))])
    assert sent == []
    records = writer.passing_records(iter([{"seq": 1}, {"seq": 2}]), object())
    assert next(records) == {"seq": 1} and len(sent) == 1
    header = ahead.HEADER.unpack(sent[0][: ahead.HEADER.size])
    _, outcomes = ahead.frame_outcomes(bytearray(sent[0][ahead.HEADER.size :]), header)
    assert header[0] == 0 and len(outcomes) == ahead.OUTCOMES_MAX
    assert outcomes[-1] == (ahead.RECORD_OTHER, {"seq": 1})
    assert next(records) == {"seq": 2} and len(sent) == 1  # (a new frame begun)


def _stamped(received_s: float) -> Any:
    from drivers.lms2xx.scan import Scan

    n = 3
    return Scan(np.zeros(n), np.zeros(n, np.uint8), np.zeros(n), "mm", 0, received_s)


def test_the_parent_decodes_no_scan_in_two_processes(
    flights: dict[str, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    """The scanner's bytes are decoded in the child only: the parent's decoders are never fed
    (counted in this process; the child's count is its own), and the replay is the same."""
    fed = [0]
    real = replay_mod._ScannerDecoder.feed

    def counted(self: Any, data: bytes, t: float) -> Any:
        fed[0] += 1
        return real(self, data, t)

    monkeypatch.setattr(replay_mod._ScannerDecoder, "feed", counted)
    one = Replayer(flights["crossing_ardupilot"]).run(jobs=1)
    in_one = fed[0]
    two = Replayer(flights["crossing_ardupilot"]).run(jobs=2)
    assert in_one > 100 and fed[0] == in_one  # (none more in the parent)
    assert two.processes == 2 and two.reproduced
    assert _decisions(two) == _decisions(one) and two.scans_decoded == one.scans_decoded


def test_the_first_frames_are_small_then_grow_to_a_batch(flights: dict[str, Path]) -> None:
    """The parent waits for the first frames (the child's slowest scans): 2 snapshots, then
    twice as many each frame, up to BATCH."""
    sent: list[bytes] = []
    writer = ahead.StepWriter(sent.append)
    made = _snapshots(flights["head_on"])[:200]
    assert len(made) == 200
    sizes = []
    for snap in made:
        writer.snapshot(snap.time_s, [], snap)
        if len(sent) > len(sizes):
            sizes.append(ahead.HEADER.unpack(sent[-1][: ahead.HEADER.size])[0])
    assert sizes[:6] == [2, 4, 8, 16, 32, 32]


def test_frames_round_trip() -> None:
    packer = SnapshotPacker()
    outcomes = [(ahead.RECORD, b"\x81\xa1a\x01", ("front", 1.0, 1.25)), (ahead.END, 0.5)]
    data = ahead.frame_bytes(0, 0, packer.take(), outcomes)
    header = ahead.HEADER.unpack(data[: ahead.HEADER.size])
    body = bytearray(data[ahead.HEADER.size :])
    assert len(body) == ahead.frame_body_bytes(header)
    _, back = ahead.frame_outcomes(body, header)
    assert back == outcomes


def _children() -> list[str]:
    """This process's child processes (Linux), zombies included: none may be left over."""
    pid = os.getpid()
    with open(f"/proc/{pid}/task/{pid}/children") as f:
        return f.read().split()


def test_replayed_starts_the_process_before_reading_with_the_same_decisions(
    flights: dict[str, Path],
) -> None:
    before = _children()
    one = Replayer(flights["from_above"]).run(jobs=1)
    replayer, early = replay_mod.replayed(flights["from_above"], jobs=2)
    assert early.processes == 2 and early.reproduced
    assert _decisions(early) == _decisions(one)
    assert replayer._early is None  # (taken by run)
    assert _children() == before


def test_replayed_with_one_job_or_a_bad_file_leaves_no_process(
    flights: dict[str, Path], tmp_path: Path
) -> None:
    before = _children()
    _, result = replay_mod.replayed(flights["head_on"], jobs=1)
    assert result.processes == 1 and _children() == before
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n" + os.urandom(300_000))  # (big enough to start one early)
    with pytest.raises(Exception) as one_process:
        Replayer(bad).run(jobs=1)
    with pytest.raises(type(one_process.value)):
        replay_mod.replayed(bad, jobs=2)
    assert _children() == before


def test_the_cli_says_how_many_processes(
    flights: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    import argparse
    import json

    from companion.cli import replay_cmd

    for jobs, processes in (("1", 1), ("2", 2)):
        parser = argparse.ArgumentParser()
        replay_cmd.add_arguments(parser)
        args = parser.parse_args([str(flights["head_on"]), "--json", "--quiet", "--jobs", jobs])
        assert replay_cmd.run(args) == 0
        summary = json.loads(capsys.readouterr().out.splitlines()[-1])["summary"]
        assert summary["processes"] == processes and summary["reproduced"] is True
        assert (summary["perception_process_cpu_s"] is None) == (processes == 1)


def test_a_replayer_changed_after_it_was_built_stays_in_one_process(
    flights: dict[str, Path], caplog: pytest.LogCaptureFixture
) -> None:
    """A replaced solver (as a test injecting a fault does) is not known to a perception
    process, and a restart would lose it: one process, said so when two were asked for."""
    replayer = Replayer(flights["head_on"])
    inner = replayer.core.pipeline.solve

    def wrapped(*args: Any, **kwargs: Any) -> Any:
        return inner(*args, **kwargs)

    replayer.core.pipeline.solve = wrapped
    with caplog.at_level(logging.WARNING, logger="companion.recording.replay"):
        result = replayer.run(jobs=2)
    assert result.processes == 1 and result.reproduced
    assert "were changed after they were built" in caplog.text


def test_poses_from_mavlink_replay_the_same_in_two_processes(flights: dict[str, Path]) -> None:
    """Without /poses the child follows the vehicle's MAVLink itself, timers included (the
    session's timer decides which system it follows)."""
    from companion.recording import topics

    def without_poses() -> Replayer:
        r = Replayer(flights["crossing_ardupilot"])
        r.recording.messages[:] = [m for m in r.recording.messages if m.topic != topics.POSES]
        r._set_up()  # (built again from the messages as they now are)
        return r

    one = without_poses().run(jobs=1)
    two = without_poses().run(jobs=2)
    assert not one.poses_recorded and not two.poses_recorded
    assert two.processes == 2
    assert _decisions(two) == _decisions(one) and one.mismatches == two.mismatches


def test_the_replayer_keeps_its_own_perception_after_two_processes(
    flights: dict[str, Path],
) -> None:
    replayer = Replayer(flights["head_on"])
    assert replayer.run(jobs=2).processes == 2
    assert isinstance(replayer.core.pipeline.perception, Perception)


def test_rows_of_another_dtype_are_not_sent(flights: dict[str, Path]) -> None:
    snap = next(s for s in _snapshots(flights["head_on"]) if s.tracks)
    tracks = snap.tracks
    assert isinstance(tracks, StackedTracks)
    k = len(tracks)
    odd = StackedTracks.of_pool_rows(
        list(tracks.track_ids), tracks.state_ned.astype(np.float32), tracks.rel_ned,
        tracks.covariance, tracks.flags, tracks.scalar_rows(), k, snap.time_s,
    )  # fmt: skip
    assert len(odd) == k
    changed = PerceptionSnapshot(
        snap.time_s, snap.status, snap.reason, odd, snap.vehicle_position_ned_m,
        snap.vehicle_velocity_ned_m_s,
    )  # fmt: skip
    with pytest.raises(TypeError, match="float32"):
        SnapshotPacker().add(changed)


# -- every field of the result the same in two processes, on recordings that take the
# replay's other paths (a second scanner, no /decisions, decisions or scanner chunks missing,
# damaged chunks, a scan the live pipeline failed on)


def _result_fields(result: Any) -> dict[str, Any]:
    return {
        "decisions": list(result.decisions), "recorded": list(result.recorded),
        "mismatches": result.mismatches, "scans_decoded": result.scans_decoded,
        "scans_unmatched": result.scans_unmatched, "vehicle_modes": result.vehicle_modes,
        "pipeline_errors": result.pipeline_errors, "errors_reproduced": result.errors_reproduced,
        "not_configured": result.not_configured, "without_scan": result.without_scan,
        "reproduced": result.reproduced, "duration_s": result.duration_s,
    }  # fmt: skip


def _both_ways(path: Path, edit: Any = None) -> tuple[Any, Any]:
    results = []
    for jobs in (1, 2):
        replayer = Replayer(path)
        if edit is not None:
            edit(replayer.recording.messages)
        results.append(replayer.run(jobs=jobs))
    one, two = results
    assert (one.processes, two.processes) == (1, 2)
    assert _result_fields(two) == _result_fields(one)
    return one, two


def _rx_chunks(msgs: list[Any]) -> list[int]:
    return [i for i, m in enumerate(msgs) if m.topic == "/scanner/front/rx" and len(m.data) > 700]


def _no_decisions(msgs: list[Any]) -> None:
    msgs[:] = [m for m in msgs if m.topic != "/decisions"]


def _some_decisions_dropped(msgs: list[Any]) -> None:
    at = [i for i, m in enumerate(msgs) if m.topic == "/decisions"]
    for i in reversed(at[50:400:7]):
        del msgs[i]


def _some_chunks_dropped(msgs: list[Any]) -> None:
    for i in reversed(_rx_chunks(msgs)[30:300:11]):
        del msgs[i]


def _some_chunks_damaged(msgs: list[Any]) -> None:
    for i in _rx_chunks(msgs)[20:200:13]:
        data = bytearray(msgs[i].data)
        data[len(data) // 2] ^= 0xFF
        msgs[i] = type(msgs[i])(msgs[i].topic, msgs[i].time_s, bytes(data), msgs[i].encoding)


@pytest.mark.parametrize(
    ("edit", "what"),
    [
        (_no_decisions, "decided at each scan's arrival"),
        (_some_decisions_dropped, "scans_unmatched"),
        (_some_chunks_dropped, "without_scan"),
        (_some_chunks_damaged, "damaged chunks"),
    ],
)
def test_other_paths_give_the_same_result_in_two_processes(
    flights: dict[str, Path], edit: Any, what: str
) -> None:
    one, _ = _both_ways(flights["head_on"], edit)
    if what == "decided at each scan's arrival":
        assert not one.compared and len(one.decisions) > 100
    elif what == "scans_unmatched":
        assert one.scans_unmatched > 10
    elif what == "without_scan":
        assert sum(map(len, one.without_scan.values())) > 10
    else:
        assert not one.reproduced and one.scans_decoded < len(one.recorded)


def test_two_scanners_give_the_same_result_in_two_processes(
    tmp_path: Path, two_scanner_scenario: Path
) -> None:
    record = tmp_path / "two.mcap"
    fly_fast(FastRun(load_scenario(str(two_scanner_scenario)), record_file=record, duration_s=7.0))
    one, _ = _both_ways(record)
    assert one.reproduced
    assert {d["scanner"] for d in one.decisions} == {"front", "rear"}


def test_a_scan_the_live_pipeline_failed_on_gives_the_same_result_in_two_processes(
    tmp_path: Path, fly_with_solver_fault: Any
) -> None:
    record = tmp_path / "err.mcap"
    fly_with_solver_fault(record, 7.0)
    one, _ = _both_ways(record)
    # replayed without the fault: decided where the live run failed, in both ways alike
    assert one.pipeline_errors == 1 and one.errors_reproduced == 0 and len(one.mismatches) == 1
