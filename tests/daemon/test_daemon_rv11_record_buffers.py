"""Review (round 11) of the record bytes kernel writing into pooled buffers (5402d25): records of
every size around the reused buffer's 4096 bytes (many tracks, long strings), the rounding
path's second call, and threads sharing the pool, all give msgpack.packb of the record."""

from __future__ import annotations

import threading

import msgpack
import numpy as np

from companion.daemon import pipeline as pl
from companion.daemon.pipeline import Decision, ScanPipeline, _record_msgpack
from companion.daemon.policy import Verdict
from companion.perception.snapshot import PerceptionSnapshot, PerceptionStatus, StackedTracks
from companion.types import PoseSample

PACK = msgpack.Packer().pack


def _decision(k: int, reason: str = "r", scan_s: float = 1.0, seed: int = 0) -> Decision:
    rng = np.random.default_rng(seed)
    rel, state = rng.normal(0.0, 10.0, (k, 6)), rng.normal(0.0, 10.0, (k, 6))
    tracks = StackedTracks(
        list(range(100, 100 + k)), state, rel, np.zeros((k, 6, 6)),
        np.ones((k, 2), dtype=np.bool_), rng.uniform(0.1, 3.0, k).tolist(), 5.0,
        [(0.0, 5.0, 9)] * k,
    )  # fmt: skip
    verdict = Verdict(True, False, (1.0, 2.0, 3.0), reason, 1.0, 2.0, 3.0, 4.0, None)
    snap = PerceptionSnapshot(2.0, PerceptionStatus.OK, "", tracks, np.zeros(3), np.zeros(3))
    pose = PoseSample(0.5, np.array([1.0, 2.0, 3.5]), np.array([0.25, 0.5, 0.75]), 0.0, 0.0, 0.0)
    return Decision(
        7, "front", scan_s, 2.0, True, ("p" * 50,), True, 12, snap, verdict, [], "none", False,
        None, "m", pose, 4,
    )  # fmt: skip


def _check(d: Decision) -> None:
    got = _record_msgpack(d, PACK)
    assert got is not None
    assert got == msgpack.packb(ScanPipeline.record(d))


def test_every_size_around_the_buffer() -> None:
    for k in (0, 1, 24, 25, 26, 27, 28, 30, 60, 300):
        _check(_decision(k, seed=k))
    for n in (1000, 3500, 3900, 4000, 4096, 5000, 70000):  # a long reason: the items' bytes
        _check(_decision(3, reason="x" * n))
        _check(_decision(30, reason="\u00e9\u4e2d" * (n // 5)))  # (unicode: more bytes)
    # small after large after small: the grown buffer kept, the small ones still right
    for k in (2, 400, 2, 0, 400, 1):
        _check(_decision(k, seed=k + 7))


def test_the_rounding_path_with_many_tracks() -> None:
    """A stamp the one-pass rounding declines (huge) takes the second call, rounded=True."""
    for k in (3, 40):
        for scan_s in (1e17, 123456789.123456789, -1e300):
            _check(_decision(k, scan_s=scan_s, seed=k))


def test_threads_share_the_buffers() -> None:
    decisions = [_decision(k, seed=k) for k in (0, 5, 30, 80)]
    want = [msgpack.packb(ScanPipeline.record(d)) for d in decisions]
    errors: list[str] = []

    def work(w: int) -> None:
        for i in range(300):
            j = (i + w) % len(decisions)
            if _record_msgpack(decisions[j], PACK) != want[j]:
                errors.append(f"thread {w} record {j}")

    threads = [threading.Thread(target=work, args=(w,)) for w in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    assert not errors, errors[:5]
    assert len(pl._RECORD_BUFFERS) <= 4 + 1  # (one a thread at most, kept)
