"""The link's scan queue: a put wakes the reader directly; timeouts on either kind of sleep."""

from __future__ import annotations

import asyncio

import numpy as np

from drivers.lms2xx.client_link import _ScanQueue
from drivers.lms2xx.scan import Scan


def _scan(t: float) -> Scan:
    return Scan(np.ones(3), np.zeros(3, np.uint8), np.zeros(3), "cm", 0, t)


async def test_a_put_wakes_the_waiting_reader() -> None:
    q = _ScanQueue()
    reader = asyncio.ensure_future(q.get(5.0, asyncio.sleep))
    await asyncio.sleep(0)
    assert not reader.done()
    q.put_nowait(_scan(1.0))
    item = await asyncio.wait_for(reader, 1.0)
    assert isinstance(item, Scan) and item.received_s == 1.0
    assert q.empty()


async def test_queued_items_come_first_in_order() -> None:
    q = _ScanQueue()
    for t in (1.0, 2.0):
        q.put_nowait(_scan(t))
    assert q.qsize() == 2
    got = [await q.get(5.0, asyncio.sleep), await q.get(5.0, asyncio.sleep)]
    assert [s.received_s for s in got if isinstance(s, Scan)] == [1.0, 2.0]


async def test_timeout_with_the_stock_sleep() -> None:
    q = _ScanQueue()
    assert await asyncio.wait_for(q.get(0.01, asyncio.sleep), 2.0) is None
    q.put_nowait(_scan(3.0))  # a later put is kept for the next read
    assert q.qsize() == 1


async def test_timeout_with_an_injected_sleep() -> None:
    slept: list[float] = []

    async def fake_sleep(s: float) -> None:
        slept.append(s)
        await asyncio.sleep(0)

    q = _ScanQueue()
    assert await asyncio.wait_for(q.get(7.0, fake_sleep), 2.0) is None
    assert slept == [7.0]


async def test_a_cancelled_reader_leaves_the_queue_usable() -> None:
    q = _ScanQueue()
    reader = asyncio.ensure_future(q.get(5.0, asyncio.sleep))
    await asyncio.sleep(0)
    reader.cancel()
    await asyncio.gather(reader, return_exceptions=True)
    q.put_nowait(_scan(1.0))
    assert q.qsize() == 1
    item = await q.get(5.0, asyncio.sleep)
    assert isinstance(item, Scan)
