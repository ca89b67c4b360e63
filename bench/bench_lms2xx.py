"""LMS2xx codec: CRC speed, B0h decode throughput (CRC included), and loss on a corrupted stream.

Targets (issue): >= 50,000 361-value B0h telegrams/s decoded on one core, CRC checked; a
corrupted frame costs about its own bytes and no valid frame is lost.
"""

from __future__ import annotations

import random
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from drivers.lms2xx.codec import Discarded, Lms2xxCodec, Role, Telegram, encode_frame
from drivers.lms2xx.crc import crc16_lms, crc16_lms_reference
from drivers.lms2xx.measured import encode_range_words
from drivers.lms2xx.replies import (
    MeasuredValues,
    decode_reply,
    encode_measured_values,
    encode_mode_change_reply,
)

TARGET_TELEGRAMS_S = 50_000
CHUNK_BYTES = 4096  # a typical serial/TCP read
CAPTURE = Path(__file__).resolve().parents[1] / "tests" / "data" / "lms2xx_b0_361_mm_capture.hex"


def _best_rate(n: int, fn: Callable[[], object], repeats: int = 5) -> float:
    """Items per second of the best of ``repeats`` runs (other work shares these cores)."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return n / best


def _scan_frames(n: int, seed: int = 1) -> list[bytes]:
    """``n`` distinct 361-value mm telegrams (random ranges, some special values)."""
    rng = np.random.default_rng(seed)
    frames = []
    for _ in range(n):
        range_m = rng.uniform(0.2, 8.5, 361)  # past 8.18 m: ABOVE_MAX_RANGE
        range_m[rng.random(361) < 0.05] = np.nan  # no echo
        words = encode_range_words(range_m, unit="mm", measuring_mode=0x00)
        frames.append(encode_measured_values(words, unit="mm"))
    return frames


def _feed(codec: Lms2xxCodec, stream: bytes, chunk: int) -> list[object]:
    events: list[object] = []
    for i in range(0, len(stream), chunk):
        events += codec.feed(stream[i : i + chunk])
    return events


def _matched_in_order(expected: list[bytes], got: list[bytes]) -> int:
    """How many of ``expected`` appear in ``got``, in order."""
    it = iter(got)
    return sum(1 for want in expected if any(want == g for g in it))


def bench_crc() -> None:
    frame = bytes.fromhex(CAPTURE.read_text())[:-2]
    n_ref, n_fast = 2_000, 50_000
    ref = _best_rate(n_ref, lambda: [crc16_lms_reference(frame) for _ in range(n_ref)])
    fast = _best_rate(n_fast, lambda: [crc16_lms(frame) for _ in range(n_fast)])
    print(f"CRC of a {len(frame)}-byte frame: reference loop {1e6 / ref:7.1f} us ({ref:9,.0f}/s)")
    print(f"                            compiled loop  {1e6 / fast:7.1f} us ({fast:9,.0f}/s)")


def bench_decode() -> None:
    n = 20_000
    frames = _scan_frames(200)
    stream = b"".join(frames[i % len(frames)] for i in range(n))

    def frame_only() -> None:
        assert sum(isinstance(e, Telegram) for e in _feed(Lms2xxCodec(), stream, CHUNK_BYTES)) == n

    def frame_and_decode() -> None:
        count = 0
        for e in _feed(Lms2xxCodec(), stream, CHUNK_BYTES):
            if isinstance(e, Telegram) and isinstance(decode_reply(e), MeasuredValues):
                count += 1
        assert count == n

    def frame_decode_scan() -> None:
        count = 0
        for e in _feed(Lms2xxCodec(), stream, CHUNK_BYTES):
            if isinstance(e, Telegram):
                mv = decode_reply(e)
                assert isinstance(mv, MeasuredValues)
                count += mv.to_scan(0.0).ranges_m.shape[0] == 361
        assert count == n

    print(f"361-value B0h telegrams, fed in {CHUNK_BYTES}-byte reads, one core:")
    for name, fn in (
        ("frame + CRC", frame_only),
        ("frame + CRC + decode_reply", frame_and_decode),
        ("frame + CRC + decode + to_scan", frame_decode_scan),
    ):
        rate = _best_rate(n, fn)
        verdict = "ok" if rate >= TARGET_TELEGRAMS_S else "BELOW TARGET"
        print(f"  {name:32s} {rate:9,.0f} telegrams/s  (target {TARGET_TELEGRAMS_S:,}: {verdict})")


def bench_corruption() -> None:
    rng = random.Random(7)
    frames = _scan_frames(100, seed=2)
    n, every = 2_000, 10
    for kind in ("bit flip", "cut short"):
        parts, intact = [], []
        corrupted = 0
        for i in range(n):
            frame = frames[i % len(frames)]
            if i % every == every - 1:
                corrupted += 1
                if kind == "bit flip":
                    j = rng.randrange(len(frame))
                    frame = frame[:j] + bytes([frame[j] ^ (1 << rng.randrange(8))]) + frame[j + 1 :]
                else:
                    frame = frame[: rng.randrange(1, len(frame))]
            else:
                intact.append(frame)
            parts.append(frame)
        stream = b"".join(parts)
        for chunk in (CHUNK_BYTES, 64):
            codec = Lms2xxCodec()
            events = _feed(codec, stream, chunk)
            got = [
                encode_frame(e.command, e.data, address=e.address, status=e.status)
                for e in events
                if isinstance(e, Telegram)
            ]
            assert all(g in stream for g in got), "a telegram that was not on the wire"
            recovered = _matched_in_order(intact, got)
            discarded = sum(e.count for e in events if isinstance(e, Discarded))
            lost = len(intact) - recovered
            print(
                f"{kind:9s} every {every}th of {n} frames, {chunk:4d}-byte reads: "
                f"{discarded / corrupted:6.1f} bytes discarded per corrupted frame, "
                f"{recovered} of {len(intact)} valid frames recovered, {lost} lost, "
                f"{codec.stats.crc_failures} CRC failures"
            )


def bench_abort_and_flood() -> None:
    """A request aborting a scan in flight, and the worst case for the look-ahead."""
    scan = _scan_frames(1)[0]
    reply = encode_mode_change_reply()
    stream = b"".join(scan[: 100 + 5 * i] + b"\x06" + reply for i in range(100))
    codec = Lms2xxCodec()
    events = _feed(codec, stream, 16)
    replies = sum(isinstance(e, Telegram) for e in events)
    print(
        f"scan cut short by a request, then ACK + A0h (x100, 16-byte reads): {replies}/100 "
        f"replies recovered, {codec.buffered} bytes left waiting"
    )
    floods: tuple[tuple[Role, bytes], ...] = (
        ("sensor", b"\x02" * 20_000),
        ("host", b"\x02\x80\x02\x02\xb0" * 4_000),
    )
    for role, flood in floods:

        def run(role: Role = role, flood: bytes = flood) -> None:
            _feed(Lms2xxCodec(role), flood, 1)

        rate = _best_rate(len(flood), run, 1)
        print(
            f"STX flood ({role} role, every byte a plausible header), fed byte by byte: "
            f"{1e6 / rate:.1f} us/byte"
        )


def main() -> None:
    bench_crc()
    bench_decode()
    bench_corruption()
    bench_abort_and_flood()


if __name__ == "__main__":
    main()
