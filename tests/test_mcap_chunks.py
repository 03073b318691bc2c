"""The trial log's MCAP writer: the mcap library's Writer's bytes, for any sequence of calls."""

from __future__ import annotations

import io
from typing import Any
from unittest import mock

import zstandard
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from fieldnav.log.mcap_chunks import ZSTD_LEVEL, ChunkedMcapWriter

_u64 = st.integers(0, 2**64 - 1)
_small_time = st.integers(0, 10**6)
_call = st.one_of(
    st.tuples(st.just("schema"), st.text(max_size=8), st.binary(max_size=40)),
    st.tuples(st.just("channel"), st.text(max_size=8),
              st.dictionaries(st.text(max_size=4), st.text(max_size=4), max_size=2)),
    st.tuples(st.just("message"), st.integers(0, 5), st.one_of(_small_time, _u64),
              st.binary(max_size=300), st.one_of(_small_time, _u64), st.integers(0, 2**32 - 1)),
    st.tuples(st.just("flush")),
    st.tuples(st.just("metadata"), st.text(max_size=6),
              st.dictionaries(st.text(max_size=4), st.text(max_size=8), max_size=3)),
)


def _run(writer: Any, calls: list[tuple[Any, ...]], profile: str, library: str) -> None:
    writer.start(profile=profile, library=library)
    schemas: list[int] = [0]  # schema 0: none
    channels: list[int] = []
    for call in calls:
        kind = call[0]
        if kind == "schema":
            schemas.append(writer.register_schema(name=call[1], encoding="jsonschema",
                                                  data=call[2]))
        elif kind == "channel":
            channels.append(writer.register_channel(
                topic=call[1], message_encoding="json", schema_id=schemas[-1],
                metadata=call[2]))
        elif kind == "message" and channels:
            writer.add_message(channels[call[1] % len(channels)], call[2], call[3], call[4],
                               sequence=call[5])
        elif kind == "flush":
            writer.flush()
        elif kind == "metadata":
            writer.add_metadata(call[1], call[2])
    writer.finish()


@settings(max_examples=150, deadline=None)
@given(st.lists(_call, max_size=80), st.sampled_from([64, 300, 4096, 1 << 20]),
       st.text(max_size=5), st.text(max_size=12))
def test_same_bytes_as_the_mcap_library_writer(calls: list[tuple[Any, ...]], chunk_size: int,
                                               profile: str, library: str) -> None:
    """Random schemas, channels (with metadata), messages (any times, out of order too),
    flushes that end chunks early, metadata, chunk sizes from tiny to large: the same file."""
    ours, theirs = io.BytesIO(), io.BytesIO()
    _run(ChunkedMcapWriter(ours, chunk_size=chunk_size), calls, profile, library)
    with mock.patch("mcap.writer.zstandard.compress", _library_at_our_level):
        _run(Writer(theirs, chunk_size=chunk_size, compression=CompressionType.ZSTD), calls,
             profile, library)
    assert ours.getvalue() == theirs.getvalue()


_zstd_compress = zstandard.compress


def _library_at_our_level(data: bytes) -> bytes:
    """The library compresses at zstd's default level; ours is ZSTD_LEVEL."""
    return _zstd_compress(data, ZSTD_LEVEL)


def test_chunks_are_compressed_at_our_level() -> None:
    """The level is a choice (speed against size), so it is checked, not assumed: the chunk's
    bytes are zstd at ZSTD_LEVEL, and differ from the default level's on compressible data."""
    buf = io.BytesIO()
    w = ChunkedMcapWriter(buf, chunk_size=1 << 20)
    w.start()
    ch = w.register_channel("/a", "json", w.register_schema("s", "jsonschema", b"{}"))
    for i in range(2000):
        w.add_message(ch, i, b'{"ranges": [%d.25, %d.5, 3.125]}' % (i % 7, i % 11), i)
    w.finish()
    chunk = next(r for r in StreamReader(io.BytesIO(buf.getvalue()), emit_chunks=True).records
                 if isinstance(r, Chunk))
    raw = zstandard.decompress(chunk.data, max_output_size=chunk.uncompressed_size)
    assert chunk.data == zstandard.compress(raw, ZSTD_LEVEL)
    assert chunk.data != zstandard.compress(raw)


def test_the_library_reads_it_back_with_its_summary() -> None:
    """Messages on two channels over several chunks: every message, in order, with the
    summary's statistics and one chunk index per chunk."""
    buf = io.BytesIO()
    w = ChunkedMcapWriter(buf, chunk_size=2000)
    w.start(library="test")
    s = w.register_schema(name="s", encoding="jsonschema", data=b"{}")
    a = w.register_channel(topic="/a", message_encoding="json", schema_id=s)
    b = w.register_channel(topic="/b", message_encoding="json", schema_id=s)
    sent = []
    for i in range(300):
        ch = a if i % 3 else b
        data = b'{"i": %d}' % i
        w.add_message(ch, 1000 + i, data, 2000 + i, sequence=i)
        sent.append((ch, 1000 + i, data, 2000 + i, i))
        if i == 150:
            w.flush()
    w.finish()
    buf.seek(0)
    reader = make_reader(buf)
    got = [(m.channel_id, m.log_time, m.data, m.publish_time, m.sequence)
           for _, _, m in reader.iter_messages(log_time_order=False)]
    assert got == sent
    summary = reader.get_summary()
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == 300
    assert summary.statistics.channel_message_counts == {b: 100, a: 200}
    assert summary.statistics.chunk_count == len(summary.chunk_indexes) > 2
    assert [c.topic for c in summary.channels.values()] == ["/a", "/b"]
