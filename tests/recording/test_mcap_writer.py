"""McapWriter writes what mcap.writer.Writer writes, byte for byte."""

from __future__ import annotations

import io
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.exceptions import EndOfFile
from mcap.reader import NonSeekingReader, make_reader
from mcap.writer import CompressionType, Writer

from companion.recording.mcap_writer import McapWriter

# one call: ("schema",) | ("channel", schema choice) | ("message", channel choice, time, data)
# | ("metadata", value) | ("flush",)
_calls = st.lists(
    st.one_of(
        st.tuples(st.just("schema"), st.binary(max_size=40)),
        st.tuples(st.just("channel"), st.integers(0, 5)),
        st.tuples(
            st.just("message"),
            st.integers(0, 7),
            st.integers(0, 2**40),
            st.binary(max_size=300),
        ),
        st.tuples(st.just("metadata"), st.text(max_size=20)),
        st.tuples(st.just("flush")),
    ),
    max_size=80,
)


def _play(writer: Any, calls: list[tuple[Any, ...]], *, reference: bool) -> None:
    writer.start(profile="", library="selfprotect")
    schemas: list[int] = []
    channels: list[int] = []
    sequence = 0
    for call in calls:
        kind = call[0]
        if kind == "schema":
            schemas.append(
                writer.register_schema(name=f"s{len(schemas)}", encoding="jsonschema", data=call[1])
            )
        elif kind == "channel":
            schema_id = schemas[call[1] % len(schemas)] if schemas and call[1] else 0
            channels.append(writer.register_channel(f"/t{len(channels)}", "json", schema_id))
        elif kind == "message" and channels:
            channel_id = channels[call[1] % len(channels)]
            sequence += 1
            if reference:
                writer.add_message(
                    channel_id, log_time=call[2], data=call[3], publish_time=call[2],
                    sequence=sequence,
                )  # fmt: skip
            else:
                writer.add_message(channel_id, call[2], call[3], sequence)
        elif kind == "metadata":
            writer.add_metadata("selfprotect", {"k": call[1], "other": "x"})
        elif kind == "flush":
            writer.flush()
    writer.finish()


@pytest.mark.parametrize("zstd", [True, False])
@settings(max_examples=150, deadline=None)
@given(calls=_calls, chunk_size=st.sampled_from([1, 64, 500, 4096, 1 << 20]))
def test_same_bytes_as_mcap_writer(
    zstd: bool, calls: list[tuple[Any, ...]], chunk_size: int
) -> None:
    expected, got = io.BytesIO(), io.BytesIO()
    kind = CompressionType.ZSTD if zstd else CompressionType.NONE
    _play(Writer(expected, chunk_size=chunk_size, compression=kind), calls, reference=True)
    _play(McapWriter(got, chunk_size=chunk_size, zstd=zstd), calls, reference=False)
    assert got.getvalue() == expected.getvalue()


def test_mcap_reads_it_indexed_and_cut_short() -> None:
    out = io.BytesIO()
    writer = McapWriter(out, chunk_size=200, zstd=True)
    writer.start(profile="", library="selfprotect")
    channel = writer.register_channel("/raw", "application/octet-stream", 0)
    for i in range(50):
        writer.add_message(channel, 1000 + i, bytes([i]) * 30, i + 1)
        if i == 24:
            writer.flush()
            cut = out.getvalue()  # what a killed process leaves: the flushed chunks
    writer.finish()
    messages = [m for _, _, m in make_reader(io.BytesIO(out.getvalue())).iter_messages()]
    assert [m.log_time for m in messages] == [1000 + i for i in range(50)]
    assert [m.data for m in messages] == [bytes([i]) * 30 for i in range(50)]
    summary = make_reader(io.BytesIO(out.getvalue())).get_summary()
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == 50
    early = []
    with pytest.raises(EndOfFile):  # (the summary and the footer are missing)
        for _, _, m in NonSeekingReader(io.BytesIO(cut)).iter_messages(log_time_order=False):
            early.append(m.sequence)
    assert early == list(range(1, 26))
