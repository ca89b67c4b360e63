"""Edited copies of recordings, as an analyst's tool would write them (the mcap package)."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path


def copy_recording(
    src: Path,
    dst: Path,
    keep: Callable[[str, int], bool] = lambda topic, i: True,
    metadata: Callable[[str, Mapping[str, str]], dict[str, str]] = lambda name, md: dict(md),
    edit: Callable[[str, int, int, bytes], tuple[int, bytes]] | None = None,
) -> Path:
    """``src`` written again to ``dst`` with the mcap package: the messages ``keep(topic, i)``
    takes (``i``: the message's index in its topic), every metadata record as
    ``metadata(name, record)`` makes it; ``edit(topic, i, log_time_ns, data)`` gives a kept
    message's (log_time_ns, data) (a damaged copy whose chunks are whole: an editing tool's)."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with open(src, "rb") as f, open(dst, "wb") as o:
        reader = make_reader(f)
        w = Writer(o)
        w.start(profile="", library="selfprotect")
        for md in reader.iter_metadata():
            w.add_metadata(md.name, metadata(md.name, md.metadata))
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        counts: dict[str, int] = {}
        for sch, ch, msg in reader.iter_messages(log_time_order=False):
            i = counts[ch.topic] = counts.get(ch.topic, -1) + 1
            if not keep(ch.topic, i):
                continue
            if ch.id not in channels:
                sid = 0
                if sch is not None:
                    if sch.id not in schemas:
                        schemas[sch.id] = w.register_schema(sch.name, sch.encoding, sch.data)
                    sid = schemas[sch.id]
                channels[ch.id] = w.register_channel(ch.topic, ch.message_encoding, sid)
            log_time, data = msg.log_time, msg.data
            if edit is not None:
                log_time, data = edit(ch.topic, i, log_time, data)
            w.add_message(channels[ch.id], log_time, data, msg.publish_time, msg.sequence)
        w.finish()  # type: ignore[no-untyped-call]
    return dst
