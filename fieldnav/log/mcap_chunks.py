"""An MCAP writer whose per-message path is one ``struct`` call: the trial log's hot loop.

The ``mcap`` library's :class:`mcap.writer.Writer` spends about 5 µs of Python on every message
(a ``Message`` dataclass, six small writes through a ``BytesIO``, a back-patched length,
statistics; ``benchmarks/log_writer.py``, ``add_message_us``), which at the ~600 messages a
simulated second of a trial was the largest single cost of the trial log. This writer packs a
Message record's fixed part with one precompiled struct into the chunk's ``bytearray`` and
keeps only the chunk's message index and the per-channel counts: every other statistic (time
spans, record counts) is derived from them when a chunk or the file ends.

Everything else is the library's own but the message indexes (one pack per channel and chunk,
tens of thousands of records a trial): every other record (header, schemas, channels,
metadata, chunks, chunk indexes, statistics, data end, summary offsets, footer) is built by its
record classes, in the order and with the options of ``Writer(stream, chunk_size,
compression=CompressionType.ZSTD)`` with its defaults (all indexes, repeated schemas and
channels, statistics, summary offsets, summary CRC). For the same calls and the same zstd level
the file is byte for byte the one that ``Writer`` writes (tested with random call sequences),
and the library's reader reads it.

Chunks are compressed at zstd level 1 (:data:`ZSTD_LEVEL`), not the library's 3: on a simulated
trial's real records that takes about a third less time for 1.6 % more bytes
(``benchmarks/log_writer.py``, ``zstd_levels``), and the chunk compression is most of what a
trial log's flush costs, once per second.
"""

from __future__ import annotations

import struct
import zlib
from typing import IO, Any, cast

import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.writer import MCAP0_MAGIC

# opcode, record length, channel id, sequence, log time, publish time (the data follows)
_MESSAGE = struct.Struct("<BQHIQQ")
_MESSAGE_FIXED = _MESSAGE.size - 9  # the record's length without its data
_FOOTER_HEAD = struct.Struct("<BQQQ")  # what the summary CRC covers of the footer
# a MessageIndex record: opcode, length, channel id, byte length of its (time, offset) pairs
_INDEX_HEAD = struct.Struct("<BQHI")
ZSTD_LEVEL = 1  # see the module docstring


def _end(builder: RecordBuilder) -> bytes:
    """The builder's records so far (and it starts afresh); typed, as the library's is not."""
    return cast(bytes, builder.end())  # type: ignore[no-untyped-call]


class ChunkedMcapWriter:
    """``Writer(stream, chunk_size, compression=ZSTD)``'s calls and bytes, faster messages."""

    def __init__(self, stream: IO[bytes], chunk_size: int = 1024 * 1024) -> None:
        self._stream = stream
        self._chunk_size = chunk_size
        self._records = RecordBuilder()  # records on their way to the stream
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._metadata_indexes: list[MetadataIndex] = []
        self._chunk_indexes: list[ChunkIndex] = []
        # the open chunk: its records and their (log time, offset) by channel, in order of
        # first message (empty: no message yet)
        self._chunk = bytearray()
        self._chunk_index: dict[int, list[tuple[int, int]]] = {}
        self._counts: dict[int, int] = {}  # the file's messages by channel, in the same order

    # -- the data section -----------------------------------------------------------------------
    def start(self, profile: str = "", library: str = "") -> None:
        self._stream.write(MCAP0_MAGIC)
        Header(profile, library).write(self._records)
        self._flush_records()

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema_id = len(self._schemas) + 1
        schema = Schema(id=schema_id, data=data, encoding=encoding, name=name)
        self._schemas[schema_id] = schema
        self._to_chunk(schema)
        return schema_id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: dict[str, str] | None = None) -> int:
        channel_id = len(self._channels) + 1
        channel = Channel(id=channel_id, topic=topic, message_encoding=message_encoding,
                          schema_id=schema_id, metadata=dict(metadata or {}))
        self._channels[channel_id] = channel
        self._to_chunk(channel)
        return channel_id

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._flush_records()
        offset = self._stream.tell()
        Metadata(name=name, metadata=data).write(self._records)
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=self._records.count,
                                                    name=name))
        self._flush_records()

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int,
                    sequence: int = 0) -> None:
        """The hot path: the channel's count, the chunk's index entry, one packed record."""
        counts = self._counts
        counts[channel_id] = counts.get(channel_id, 0) + 1
        chunk = self._chunk
        index = self._chunk_index.get(channel_id)
        if index is None:
            index = self._chunk_index[channel_id] = []
        index.append((log_time, len(chunk)))
        chunk += _MESSAGE.pack(Opcode.MESSAGE, _MESSAGE_FIXED + len(data), channel_id,
                               sequence, log_time, publish_time)
        chunk += data
        if len(chunk) > self._chunk_size:
            self._finish_chunk()

    def flush(self) -> None:
        """End the open chunk (if it holds a message), write everything, flush the stream."""
        self._finish_chunk()
        self._flush_records()
        self._stream.flush()

    # -- the summary ----------------------------------------------------------------------------
    def finish(self) -> None:
        """Data end, the summary (schemas, channels, statistics, indexes, offsets), footer."""
        self._finish_chunk()
        DataEnd(0).write(self._records)
        self._flush_records()
        summary_start = self._stream.tell()
        summary = RecordBuilder()
        offsets: list[SummaryOffset] = []

        def group(opcode: Opcode, records: list[Any]) -> None:
            start = summary.count
            for rec in records:
                rec.write(summary)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + start,
                                         group_length=summary.count - start))

        group(Opcode.SCHEMA, list(self._schemas.values()))
        group(Opcode.CHANNEL, list(self._channels.values()))
        group(Opcode.STATISTICS, [Statistics(
            message_count=sum(self._counts.values()), schema_count=len(self._schemas),
            channel_count=len(self._channels), attachment_count=0,
            metadata_count=len(self._metadata_indexes), chunk_count=len(self._chunk_indexes),
            message_start_time=min((c.message_start_time for c in self._chunk_indexes),
                                   default=0),
            message_end_time=max((c.message_end_time for c in self._chunk_indexes), default=0),
            channel_message_counts=dict(self._counts))])
        group(Opcode.CHUNK_INDEX, list(self._chunk_indexes))
        group(Opcode.ATTACHMENT_INDEX, [])
        group(Opcode.METADATA_INDEX, list(self._metadata_indexes))
        offset_start = summary_start + summary.count
        for off in offsets:
            off.write(summary)
        data = _end(summary)
        start = summary_start if data else 0
        crc = zlib.crc32(_FOOTER_HEAD.pack(Opcode.FOOTER, 20, start, offset_start),
                         zlib.crc32(data))
        self._stream.write(data)
        Footer(summary_start=start, summary_offset_start=offset_start,
               summary_crc=crc).write(self._records)
        self._flush_records()
        self._stream.write(MCAP0_MAGIC)

    # -- internals ------------------------------------------------------------------------------
    def _to_chunk(self, record: Schema | Channel) -> None:
        builder = RecordBuilder()
        record.write(builder)
        self._chunk += _end(builder)
        if len(self._chunk) > self._chunk_size:
            self._finish_chunk()

    def _flush_records(self) -> None:
        self._stream.write(_end(self._records))

    def _finish_chunk(self) -> None:
        """Write the open chunk (compressed) and its message indexes; a chunk holding no
        message stays open (its schema and channel records go out with the next one)."""
        if not self._chunk_index:
            return
        times = [t for records in self._chunk_index.values() for t, _ in records]
        first, last = min(times), max(times)
        raw = self._chunk  # compressed and summed where it is (a copy is 0.5 ms a chunk)
        packed = zstandard.compress(raw, ZSTD_LEVEL)
        chunk = Chunk(compression="zstd", data=packed, message_start_time=first,
                      message_end_time=last, uncompressed_crc=zlib.crc32(raw),
                      uncompressed_size=len(raw))
        self._flush_records()
        chunk_offset = self._stream.tell()
        chunk.write(self._records)
        chunk_length = self._records.count
        self._flush_records()
        index_start = self._stream.tell()
        index_offsets: dict[int, int] = {}
        indexes = bytearray()  # MessageIndex records, packed whole (tens of thousands a trial)
        for channel_id, records in self._chunk_index.items():
            index_offsets[channel_id] = index_start + len(indexes)
            n = len(records)
            indexes += _INDEX_HEAD.pack(Opcode.MESSAGE_INDEX, 6 + 16 * n, channel_id, 16 * n)
            indexes += struct.pack(f"<{2 * n}Q", *(v for rec in records for v in rec))
        self._records.write(bytes(indexes))
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=first, message_end_time=last,
            chunk_start_offset=chunk_offset, chunk_length=chunk_length,
            message_index_offsets=index_offsets, message_index_length=self._records.count,
            compression="zstd", compressed_size=len(packed), uncompressed_size=len(raw)))
        self._flush_records()
        self._chunk = bytearray()
        self._chunk_index = {}
