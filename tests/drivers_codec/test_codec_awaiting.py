"""``Lms2xxCodec.awaiting``: holding bytes until it is met gives the same events, and on a stream
of well-formed frames gives each with the chunk that completes it."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from drivers.lms2xx.codec import Discarded, Event, Lms2xxCodec, Telegram, encode_frame

_STX = 0x02


def _frames_with_noise() -> st.SearchStrategy[bytes]:
    frame = st.builds(
        lambda cmd, data, status: encode_frame(cmd, data, address=0x80, status=status),
        st.sampled_from([0xB0, 0xA0, 0xF5]),
        st.binary(min_size=0, max_size=60).map(lambda b: b.replace(b"\x10", b"\x02")),
        st.integers(0, 255),
    )
    noise = st.binary(max_size=8).map(lambda b: b.replace(b"\x00", bytes([_STX])))
    parts = st.lists(st.one_of(frame, noise, frame.map(lambda f: f[: len(f) // 2])), max_size=8)
    return parts.map(b"".join)


def _kept(events: list[Event]) -> list[Event]:
    """The events that carry meaning (discards are split differently by different chunking)."""
    return [e for e in events if not isinstance(e, Discarded)]


def _discarded(events: list[Event]) -> int:
    return sum(e.count for e in events if isinstance(e, Discarded))


def _feed_held(stream: bytes, chunk: int) -> tuple[list[Event], list[tuple[int, int]]]:
    """Feed ``stream`` in ``chunk``-byte pieces, but only once ``awaiting`` bytes are held (as
    a reader taking the hint does); returns the events and, per feed, (offset, count of
    telegrams, ACKs and NAKs)."""
    codec = Lms2xxCodec("host")
    events: list[Event] = []
    feeds: list[tuple[int, int]] = []
    held = 0
    fed = 0
    for end in range(chunk, len(stream) + chunk, chunk):
        end = min(end, len(stream))
        held = end - fed
        if held >= codec.awaiting or end == len(stream):
            got = codec.feed(stream[fed:end])
            events += got
            feeds.append((end, len(_kept(got))))
            fed = end
    return events, feeds


def _good_frames() -> st.SearchStrategy[bytes]:
    frame = st.builds(
        lambda cmd, data, status: encode_frame(cmd, data, address=0x80, status=status),
        st.sampled_from([0xB0, 0xA0, 0xF5]),
        st.binary(min_size=0, max_size=60).map(lambda b: b.replace(b"\x10", b"\x02")),
        st.integers(0, 255),
    )
    return st.lists(frame, max_size=8).map(b"".join)


def _telegrams(events: list[Event]) -> list[Event]:
    return [e for e in events if isinstance(e, Telegram)]


@given(_frames_with_noise(), st.integers(1, 40))
def test_holding_to_awaiting_gives_the_same_telegrams(stream: bytes, chunk: int) -> None:
    # Telegrams only: an ACK/NAK right after a frame that fails its CRC is told apart from the
    # frame's bytes only when it arrives in a later chunk (the codec's rule, with or without
    # holding), so merged chunks may count it as discarded instead.
    per_byte = Lms2xxCodec("host")
    every: list[Event] = []
    for i in range(len(stream)):
        every += _telegrams(per_byte.feed(stream[i : i + 1]))
    held_events, _ = _feed_held(stream, chunk)
    assert _telegrams(held_events) == every


@given(_good_frames(), st.integers(1, 40))
def test_well_formed_frames_come_out_with_the_chunk_that_completes_them(
    stream: bytes, chunk: int
) -> None:
    per_byte = Lms2xxCodec("host")
    first_seen: list[int] = []  # stream offset at which the k-th event appeared, feeding bytewise
    every: list[Event] = []
    for i in range(len(stream)):
        got = _kept(per_byte.feed(stream[i : i + 1]))
        every += got
        first_seen += [i + 1] * len(got)
    held_events, feeds = _feed_held(stream, chunk)
    assert _kept(held_events) == every
    assert _discarded(held_events) == len(stream) - per_byte.buffered - sum(
        len(encode_frame(e.command, e.data, address=e.address, status=e.status))
        for e in every
        if isinstance(e, Telegram)
    ) - sum(1 for e in every if not isinstance(e, Telegram))
    # every event came out at the first chunk boundary at or after the byte that completed it
    k = 0
    for end, count in feeds:
        for _ in range(count):
            assert first_seen[k] <= end
            assert first_seen[k] > end - chunk  # not held past the chunk that completed it
            k += 1
    assert k == len(every)


def test_awaiting_names_the_rest_of_a_frame() -> None:
    codec = Lms2xxCodec("host")
    frame = encode_frame(0xB0, bytes(range(3, 103)), address=0x80, status=0x10)
    assert codec.awaiting == 1
    codec.feed(frame[:2])
    assert codec.awaiting == 5 - 2  # the header (STX ADR LEN LEN CMD) is not complete
    codec.feed(frame[2:30])
    assert codec.awaiting == len(frame) - 30
    assert codec.feed(frame[30:])
    assert codec.awaiting == 1
