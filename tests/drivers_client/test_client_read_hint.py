"""``read_at_least``: a transport holds a telegram's chunks until the codec can use them."""

from __future__ import annotations

import asyncio

import pytest

from companion.daemon.taps import TappedTransport
from companion.errors import TransportClosedError
from drivers.lms2xx.codec import Lms2xxCodec, encode_frame
from drivers.lms2xx.transport import TcpTransport

FRAME = encode_frame(0xB0, bytes(range(3, 203)), address=0x80, status=0x10)


async def _serve_in_pieces(pieces: list[bytes], then_close: bool) -> tuple[asyncio.Server, int]:
    async def handle(_reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        for piece in pieces:
            writer.write(piece)
            await writer.drain()
            await asyncio.sleep(0.01)  # separate TCP segments, as a converter sends them
        if then_close:
            writer.close()
        else:
            await asyncio.sleep(5.0)

    server = await asyncio.start_server(handle, "127.0.0.1", 0)
    return server, server.sockets[0].getsockname()[1]


def _pieces(data: bytes, n: int) -> list[bytes]:
    step = -(-len(data) // n)
    return [data[i : i + step] for i in range(0, len(data), step)]


@pytest.mark.timeout(20)
async def test_tcp_holds_the_chunks_of_a_telegram_until_it_is_complete() -> None:
    server, port = await _serve_in_pieces(_pieces(FRAME, 5), then_close=False)
    async with server, TcpTransport("127.0.0.1", port) as t:
        codec = Lms2xxCodec("host")
        first = await asyncio.wait_for(t.read(), 5)
        assert 0 < len(first) < len(FRAME)
        assert codec.feed(first) == []
        assert codec.awaiting == len(FRAME) - len(first)
        rest = await asyncio.wait_for(t.read_at_least(codec.awaiting), 5)
        assert first + rest == FRAME  # the other four pieces in one read
        (telegram,) = codec.feed(rest)
        assert telegram.data == FRAME[5:-3]


@pytest.mark.timeout(20)
async def test_the_end_of_the_link_hands_over_what_was_held_then_raises() -> None:
    server, port = await _serve_in_pieces([FRAME[:40], FRAME[40:90]], then_close=True)
    async with server, TcpTransport("127.0.0.1", port) as t:
        got = await asyncio.wait_for(t.read_at_least(len(FRAME)), 5)
        assert got == FRAME[:90]  # never the whole frame: the held bytes come out at the end
        with pytest.raises(TransportClosedError, match="closed by the converter"):
            await asyncio.wait_for(t.read_at_least(len(FRAME)), 5)


@pytest.mark.timeout(20)
async def test_the_recording_tap_sees_the_held_bytes_as_one_piece() -> None:
    server, port = await _serve_in_pieces(_pieces(FRAME, 4), then_close=False)
    tapped: list[tuple[str, bytes]] = []
    inner = TcpTransport("127.0.0.1", port)
    t = TappedTransport(inner, lambda d, data, _s: tapped.append((d, data)), lambda: 0.0)
    async with server, t:
        got = await asyncio.wait_for(t.read_at_least(len(FRAME)), 5)
        assert got == FRAME
    assert tapped == [("rx", FRAME)]


@pytest.mark.timeout(20)
async def test_release_hands_over_what_is_held_at_once() -> None:
    server, port = await _serve_in_pieces([FRAME[:40], b"\x06"], then_close=False)
    async with server, TcpTransport("127.0.0.1", port) as t:
        reader = asyncio.ensure_future(t.read_at_least(len(FRAME)))
        got = b""
        for _ in range(500):  # both pieces in, held: a request went out and waits for its ACK
            await asyncio.sleep(0.002)
            if not reader.done() and _held(t) == 41:
                break
        assert not reader.done()
        t.release_held()
        got = await asyncio.wait_for(reader, 5)
        assert got == FRAME[:40] + b"\x06"


def _held(t: TcpTransport) -> int:
    protocol = t._protocol
    return 0 if protocol is None else len(protocol.input._buf)


def _b0(n_values: int) -> bytes:
    data = n_values.to_bytes(2, "little") + b"".join(
        (1000 + i).to_bytes(2, "little") for i in range(n_values)
    )
    return encode_frame(0xB0, data, address=0x80, status=0x10)


@pytest.mark.timeout(20)
async def test_a_shorter_telegram_after_longer_ones_is_not_held() -> None:
    """Three 361-value scans, then a 181-value one and silence: every scan comes out at once
    (a reader that guessed "the next is as long as the last" held the short one for ever)."""
    import time

    from drivers.lms2xx.client_link import Lms2xxLink
    from drivers.lms2xx.client_options import LinkHealth, Lms2xxOptions
    from drivers.lms2xx.scan import Scan

    async def handle(_reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        for n in (361, 361, 361, 181):
            writer.write(_b0(n))
            await writer.drain()
            await asyncio.sleep(0.0133)
        await asyncio.sleep(5.0)
        writer.close()

    server = await asyncio.start_server(handle, "127.0.0.1", 0)
    port = server.sockets[0].getsockname()[1]
    async with server:
        tr = TcpTransport("127.0.0.1", port)
        await tr.open()
        link = Lms2xxLink(
            tr,
            Lms2xxOptions(),
            codec=Lms2xxCodec("host"),
            health=LinkHealth(),
            clock=time.monotonic,
            sleep=asyncio.sleep,
            sensor_baud=500000,
        )
        link.route_scans = True
        link.streaming = True
        link.start()
        try:
            counts = []
            for _ in range(4):
                scan = await link.next_scan(1.0)
                assert isinstance(scan, Scan), scan
                counts.append(len(scan.ranges_m))
            assert counts == [361, 361, 361, 181]
        finally:
            await link.close()
