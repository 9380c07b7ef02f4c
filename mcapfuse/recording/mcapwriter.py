"""An MCAP writer that can also copy another file's data section as it is.

The layout is that of the `mcap` library's Writer (its record classes serialise every
record): chunked messages with a message index per chunk and channel; a summary of
schemas, channels, statistics, chunk, attachment and metadata indexes and summary
offsets; a footer with the summary's CRC. What the library's Writer cannot do is take
records it did not build: `copy_data_section` appends the chunks, message indexes and
every other data record of an input file byte for byte (found by their record headers
and copied by the kernel, os.copy_file_range, where it can), keeping its schema and
channel ids, so a full-copy output needs neither to decompress nor to recompress the
input (zstd at its default level compresses ~180 MB/s: as long as decoding the images).
Messages outside any chunk (an unchunked input) are the exception: no chunk index would
lead a reader to them, so they are put into chunks of this writer's own.
"""

from __future__ import annotations

import io
import os
import struct
import threading
import zlib
from collections import defaultdict, deque
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import BinaryIO, NamedTuple

import lz4.frame
import zstandard
from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Message,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.stream_reader import breakup_chunk
from mcap.summary import Summary

__all__ = ["ChunkedWriter"]

MCAP0_MAGIC = b"\x89MCAP0\r\n"  # the file's first and last 8 bytes (MCAP spec)
# A message this large of the other kind (compressed already or not) than a chunk's
# large messages starts a new chunk: a KITTI PNG is ~700 KB, a scan ~1.9 MB, a fused
# JPEG ~150 KB, while transforms, calibrations and metrics are under 2 KB.
SWITCH_BYTES = 64 * 1024
_COPY_BLOCK = 1 << 20  # bytes a read when the kernel cannot copy
# A message record's header: opcode, record length, channel id, sequence, log and
# publish time (MCAP spec); the record's length counts the 22 bytes after the first 9.
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")
# A chunk record's fields before its compression's name, and the length of its data.
_CHUNK_HEAD = struct.Struct("<BQQQQII")
_U64 = struct.Struct("<Q")
# A part of a message's data, or of a chunk's records.
_Bytes = bytes | bytearray | memoryview


@dataclass
class _OpenChunk:
    """The records of a chunk being built, with its message index entries and times.

    The records are kept as the list of their parts, in order (`size` bytes in all):
    a message's payload is one part as it was given, never copied into a buffer, so
    a chunk stored uncompressed is written from its payloads themselves.
    """

    parts: list[_Bytes] = field(default_factory=list)
    size: int = 0
    messages: dict[int, list[tuple[int, int]]] = field(default_factory=dict)
    times: tuple[int, int] | None = None
    # Message bytes of payloads compressed already, and of the others.
    precompressed: int = 0
    compressible: int = 0


class _Packed(NamedTuple):
    """A chunk's records as stored: their CRC-32, and the parts of its data (compressed
    or not)."""

    crc: int
    data: list[_Bytes]


@dataclass
class _PendingChunk:
    """A finished chunk whose compressed bytes are being made (or are ready)."""

    compression: str
    size: int  # of its records, uncompressed
    packed: Future[_Packed] | _Packed
    times: tuple[int, int]
    messages: dict[int, list[tuple[int, int]]]


class ChunkedWriter:
    """Write an MCAP file to a binary stream; see the module's docstring.

    `compression` is "zstd" (at `zstd_level`, 3 being zstd's and the mcap library's
    default, and with matches of at least `zstd_min_match` bytes when given: 4 finds
    the repeated float32 values of point clouds), "lz4" or "" (none) for the chunks
    this writer builds; copied chunks keep their own. Chunk compression is where it
    pays: a channel registered with `compress=False` has payloads compressed already
    (PNG, JPEG), and a chunk holding mostly such bytes is stored uncompressed. So that
    one kind dominates each chunk, a large message (`SWITCH_BYTES`) of the other kind
    than the chunk's large messages starts a new chunk; small ones join the chunk being
    built, so messages stay stored in the order written. Chunks are compressed by
    `threads` threads (zstd, lz4 and the CRC release the GIL), each on its own, and
    written in the order they were finished, so the bytes do not depend on `threads`.
    A message's data may be given as parts (`add_message`), stored one after the other.
    """

    def __init__(
        self,
        stream: BinaryIO,
        *,
        compression: str,
        chunk_size: int,
        zstd_level: int = 3,
        zstd_min_match: int | None = None,
        threads: int = 1,
    ) -> None:
        if compression not in _COMPRESSORS:
            raise ValueError(f"unknown chunk compression {compression!r}")
        self._stream = stream
        self._compression = compression
        extra = {} if zstd_min_match is None else {"min_match": zstd_min_match}
        self._zstd_params = zstandard.ZstdCompressionParameters.from_level(zstd_level, **extra)
        self._local = threading.local()  # a zstd compressor per thread: they are not shared
        self._chunk_size = chunk_size
        self._pool = ThreadPoolExecutor(threads, "mcap-chunk") if threads > 1 else None
        self._in_flight = 2 * threads  # chunks compressed ahead of the file: memory bounded
        self._pending: deque[_PendingChunk] = deque()
        self._chunk = _OpenChunk()
        self._precompressed: set[int] = set()  # channels whose payloads are compressed
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._chunk_indexes: list[ChunkIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._stats = Statistics(
            message_count=0,
            schema_count=0,
            channel_count=0,
            attachment_count=0,
            metadata_count=0,
            chunk_count=0,
            message_start_time=0,
            message_end_time=0,
            channel_message_counts=defaultdict(int),
        )
        self._out = RecordBuilder()

    # -- records of this writer's own

    def start(self, *, profile: str, library: str) -> None:
        self._stream.write(MCAP0_MAGIC)
        self._emit(Header(profile=profile, library=library))

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema = Schema(id=self._next_id(self._schemas), name=name, encoding=encoding, data=data)
        self._schemas[schema.id] = schema
        self._stats.schema_count += 1
        self._chunk_record(schema)
        return int(schema.id)

    def register_channel(
        self,
        topic: str,
        message_encoding: str,
        schema_id: int,
        metadata: dict[str, str],
        *,
        compress: bool = True,
    ) -> int:
        """Register a channel (its schema registered before); `compress=False` for
        payloads that are compressed already (see the class's docstring)."""
        channel = Channel(
            id=self._next_id(self._channels),
            topic=topic,
            message_encoding=message_encoding,
            schema_id=schema_id,
            metadata=dict(metadata),
        )
        self._channels[channel.id] = channel
        if not compress:
            self._precompressed.add(channel.id)
        self._stats.channel_count += 1
        # Counted from 0, so a channel that gets no message says so in the statistics
        # (a window's copy declares every input channel).
        self._stats.channel_message_counts[channel.id] += 0
        self._chunk_record(channel)
        return int(channel.id)

    def add_message(
        self,
        channel_id: int,
        log_time: int,
        data: _Bytes | Sequence[_Bytes],
        publish_time: int,
        sequence: int = 0,
    ) -> None:
        """Add a message; `data` is its bytes, or parts of them (bytes objects) in order:
        the parts are stored one after the other, not joined first."""
        parts = (data,) if isinstance(data, _Bytes) else data
        self._count_message(channel_id, log_time, log_time)
        self._chunk_message(channel_id, log_time, publish_time, sequence, parts)

    def _chunk_record(self, record: McapRecord) -> None:
        """Add a schema or channel record to the chunk being built."""
        record.write(self._out)
        data = self._out.end()
        self._chunk.parts.append(data)
        self._chunk.size += len(data)

    def _chunk_message(
        self,
        channel_id: int,
        log_time: int,
        publish_time: int,
        sequence: int,
        parts: Sequence[_Bytes],
    ) -> None:
        """Add a message (counted already) of data `parts` to the chunk being built."""
        size = sum(len(p) for p in parts)
        precompressed = channel_id in self._precompressed
        chunk = self._chunk
        other = chunk.compressible if precompressed else chunk.precompressed
        if size >= SWITCH_BYTES and other >= SWITCH_BYTES:
            self._close_chunk()
            self._write_pending(self._in_flight)
            chunk = self._chunk
        if precompressed:
            chunk.precompressed += size
        else:
            chunk.compressible += size
        chunk.messages.setdefault(channel_id, []).append((log_time, chunk.size))
        t = chunk.times
        chunk.times = (
            (log_time, log_time) if t is None else (min(t[0], log_time), max(t[1], log_time))
        )
        chunk.parts.append(
            _MESSAGE_HEAD.pack(
                Opcode.MESSAGE, 22 + size, channel_id, sequence, log_time, publish_time
            )
        )
        chunk.parts.extend(parts)
        chunk.size += _MESSAGE_HEAD.size + size
        if chunk.size > self._chunk_size:
            self._close_chunk()
            self._write_pending(self._in_flight)

    def add_attachment(
        self, create_time: int, log_time: int, name: str, media_type: str, data: bytes
    ) -> None:
        self._add_attachment(
            Attachment(
                create_time=create_time,
                log_time=log_time,
                name=name,
                media_type=media_type,
                data=data,
            )
        )

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._add_metadata(Metadata(name=name, metadata=dict(data)))

    # -- another file's records, as they are

    def copy_data_section(
        self,
        source: BinaryIO,
        summary: Summary,
        *,
        drop_channels: frozenset[int] = frozenset(),
        keep_metadata: int | None = None,
    ) -> None:
        """Append every data-section record of the MCAP file `source` unchanged, but the
        messages of `drop_channels` (ids) and the metadata records after the first
        `keep_metadata` (None: all kept).

        Must come before this writer registers a schema or channel: the source's keep
        their ids (from `summary`, the source's summary section), and this writer's
        own take the next ones. Statistics add up the source's (`summary.statistics`,
        required) and this writer's. A chunk without a message to drop is copied as it
        is; one with some has its other records re-written into this writer's chunks.
        """
        if self._schemas or self._channels:
            raise ValueError("copy_data_section must come before any schema or channel")
        stats = summary.statistics
        if stats is None:
            raise ValueError("the source has no statistics record to count its messages")
        self._finish_chunk()
        self._schemas.update(summary.schemas)
        self._channels.update(summary.channels)
        s = self._stats
        s.schema_count += len(summary.schemas)
        s.channel_count += len(summary.channels)
        dropped = 0
        for channel_id, count in stats.channel_message_counts.items():
            if channel_id in drop_channels:
                dropped += count
            else:
                s.channel_message_counts[channel_id] += count
        if stats.message_count > dropped:  # before counting them: the first times set the span
            self._count_times(stats.message_start_time, stats.message_end_time)
        s.message_count += stats.message_count - dropped
        mixed = {  # offsets of the chunks that hold messages to drop
            c.chunk_start_offset
            for c in summary.chunk_indexes
            if drop_channels & set(c.message_index_offsets)
        }
        chunk: ChunkIndex | None = None
        rewritten = False  # the last chunk was re-written: its message indexes are not copied
        metadata_seen = 0
        for opcode, start, length in _data_records(source):
            if opcode == Opcode.CHUNK and start in mixed:
                chunk, rewritten = None, True
                self._rewrite_chunk(source, start, length, drop_channels)
            elif opcode == Opcode.MESSAGE_INDEX and rewritten:
                continue
            elif opcode == Opcode.CHUNK:
                rewritten = False
                self._finish_chunk()  # a chunk's message indexes come right after it
                head = _chunk_head(source, start)
                chunk = ChunkIndex(
                    message_start_time=head.message_start_time,
                    message_end_time=head.message_end_time,
                    chunk_start_offset=self._tell(),
                    chunk_length=length,
                    message_index_offsets={},
                    message_index_length=0,
                    compression=head.compression,
                    compressed_size=head.compressed_size,
                    uncompressed_size=head.uncompressed_size,
                )
                self._copy(source, start, length)
                self._chunk_indexes.append(chunk)
                s.chunk_count += 1
            elif opcode == Opcode.MESSAGE_INDEX and chunk is not None:
                source.seek(start + 9)
                (channel_id,) = struct.unpack("<H", source.read(2))
                chunk.message_index_offsets[channel_id] = self._tell()
                chunk.message_index_length += length
                self._copy(source, start, length)
            elif opcode in (Opcode.ATTACHMENT, Opcode.METADATA, Opcode.MESSAGE):
                chunk, rewritten = None, False
                source.seek(start + 9)
                body = ReadDataStream(io.BytesIO(source.read(length - 9)))
                if opcode == Opcode.ATTACHMENT:
                    self._add_attachment(Attachment.read(body))
                elif opcode == Opcode.METADATA:
                    metadata_seen += 1
                    if keep_metadata is None or metadata_seen <= keep_metadata:
                        self._add_metadata(Metadata.read(body))
                else:
                    # A message outside any chunk (an unchunked file) is in no chunk
                    # index, so no indexed reader would find it: it goes into a chunk
                    # of this writer's (counted above, with the source's statistics).
                    m = Message.read(body, length - 9)
                    if m.channel_id not in drop_channels:
                        self._chunk_message(
                            m.channel_id, m.log_time, m.publish_time, m.sequence, (m.data,)
                        )
            else:  # schemas and channels (in the summary too)
                chunk, rewritten = None, False
                self._copy(source, start, length)
        self._finish_chunk()

    def _rewrite_chunk(
        self, source: BinaryIO, start: int, length: int, drop_channels: frozenset[int]
    ) -> None:
        """Add the records of the chunk at `start` to this writer's chunks, but the
        messages of `drop_channels`: its schemas and channels (so a streaming reader
        still meets them before their messages) and its other messages, counted already."""
        source.seek(start + 9)
        chunk = Chunk.read(ReadDataStream(io.BytesIO(source.read(length - 9))))
        for record in breakup_chunk(chunk, validate_crc=True):
            if isinstance(record, Message):
                if record.channel_id not in drop_channels:
                    self._chunk_message(
                        record.channel_id,
                        record.log_time,
                        record.publish_time,
                        record.sequence,
                        (record.data,),
                    )
            elif isinstance(record, Schema | Channel):
                self._chunk_record(record)

    # -- the end

    def finish(self) -> None:
        """Write the last chunk, the summary and the footer (the stream stays open)."""
        self._finish_chunk()
        self._emit(DataEnd(data_section_crc=0))
        start = self._stream.tell()
        summary = RecordBuilder()
        offsets: list[SummaryOffset] = []

        def group(opcode: Opcode, records: Iterable[McapRecord]) -> None:
            begin = summary.count
            for r in records:
                r.write(summary)
            offsets.append(
                SummaryOffset(
                    group_opcode=opcode,
                    group_start=start + begin,
                    group_length=summary.count - begin,
                )
            )

        group(Opcode.SCHEMA, self._schemas.values())
        group(Opcode.CHANNEL, self._channels.values())
        group(Opcode.STATISTICS, [self._stats])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, self._attachment_indexes)
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        offset_start = start + summary.count
        for o in offsets:
            o.write(summary)
        data = summary.end()
        # The footer's CRC covers the summary and the footer's fields before the CRC.
        crc = zlib.crc32(
            struct.pack("<BQQQ", Opcode.FOOTER, 20, start, offset_start), zlib.crc32(data)
        )
        self._stream.write(data)
        self._emit(Footer(summary_start=start, summary_offset_start=offset_start, summary_crc=crc))
        self._stream.write(MCAP0_MAGIC)
        self.close()

    def close(self) -> None:
        """Stop the compression threads (finish does; call it when abandoning a file)."""
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)

    # -- helpers

    @staticmethod
    def _next_id(taken: Mapping[int, object]) -> int:
        return max(taken, default=0) + 1

    def _tell(self) -> int:
        return int(self._stream.tell())

    def _copy(self, source: BinaryIO, start: int, length: int) -> None:
        """Append `length` bytes of `source` from `start`: in the kernel where it can
        (os.copy_file_range, no copy through Python), else read and written in blocks."""
        self._stream.flush()
        try:
            src, dst = source.fileno(), self._stream.fileno()
        except (AttributeError, OSError, io.UnsupportedOperation):
            src = dst = -1
        done = 0
        if src >= 0 and hasattr(os, "copy_file_range"):
            try:
                while done < length:
                    n = os.copy_file_range(src, dst, length - done, start + done)
                    if n == 0:
                        raise EOFError(f"the source ends {length - done} bytes early")
                    done += n
            except OSError:  # e.g. a file system that cannot: copy the rest by hand
                pass
            self._stream.seek(0, os.SEEK_END)  # the buffer's position after the kernel's
        source.seek(start + done)
        while done < length:
            block = source.read(min(_COPY_BLOCK, length - done))
            if not block:
                raise EOFError(f"the source ends {length - done} bytes early")
            self._stream.write(block)
            done += len(block)

    def _emit(self, record: McapRecord) -> int:
        """Write one record to the stream; return its length in bytes."""
        record.write(self._out)
        data = self._out.end()
        self._stream.write(data)
        return len(data)

    def _count_times(self, start: int, end: int) -> None:
        s = self._stats
        if s.message_count == 0:
            s.message_start_time, s.message_end_time = start, end
        else:
            s.message_start_time = min(s.message_start_time, start)
            s.message_end_time = max(s.message_end_time, end)

    def _count_message(self, channel_id: int, start: int, end: int) -> None:
        self._count_times(start, end)
        self._stats.message_count += 1
        self._stats.channel_message_counts[channel_id] += 1

    def _add_attachment(self, a: Attachment) -> None:
        self._finish_chunk()
        offset = self._stream.tell()
        length = self._emit(a)
        self._stats.attachment_count += 1
        self._attachment_indexes.append(
            AttachmentIndex(
                offset=offset,
                length=length,
                create_time=a.create_time,
                log_time=a.log_time,
                data_size=len(a.data),
                name=a.name,
                media_type=a.media_type,
            )
        )

    def _add_metadata(self, m: Metadata) -> None:
        self._finish_chunk()
        offset = self._stream.tell()
        length = self._emit(m)
        self._stats.metadata_count += 1
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=length, name=m.name))

    def _finish_chunk(self) -> None:
        """Write the chunks being built, with their message indexes, and every chunk
        still being compressed: what comes next is written after them."""
        self._close_chunk()
        self._write_pending(0)

    def _close_chunk(self) -> None:
        """Hand the chunk being built to compression (and its CRC), in order, and start
        the next."""
        chunk = self._chunk
        if chunk.times is None:
            return  # no message yet; schemas and channels wait for one
        compression = "" if chunk.precompressed > chunk.compressible else self._compression
        packed: Future[_Packed] | _Packed
        if self._pool is None:
            packed = self._pack(compression, chunk.parts)
        else:  # also a chunk stored as it is: its CRC is worked out in the pool
            packed = self._pool.submit(self._pack, compression, chunk.parts)
        self._pending.append(
            _PendingChunk(compression, chunk.size, packed, chunk.times, chunk.messages)
        )
        self._chunk = _OpenChunk()

    def _pack(self, compression: str, parts: list[_Bytes]) -> _Packed:
        """Return the CRC-32 of a chunk's records (`parts`) and its data as stored."""
        if not compression:
            crc = 0
            for part in parts:
                crc = zlib.crc32(part, crc)
            return _Packed(crc, parts)
        records = b"".join(parts)
        return _Packed(zlib.crc32(records), [_COMPRESSORS[compression](self, records)])

    def _zstd(self, records: bytes) -> bytes:
        compressor = getattr(self._local, "zstd", None)
        if compressor is None:
            compressor = zstandard.ZstdCompressor(compression_params=self._zstd_params)
            self._local.zstd = compressor
        return bytes(compressor.compress(records))

    def _write_pending(self, keep: int) -> None:
        """Write the oldest finished chunks until at most `keep` are left in flight."""
        while len(self._pending) > keep:
            p = self._pending.popleft()
            packed = p.packed.result() if isinstance(p.packed, Future) else p.packed
            begin, end = p.times
            index = ChunkIndex(
                message_start_time=begin,
                message_end_time=end,
                chunk_start_offset=self._stream.tell(),
                chunk_length=0,
                message_index_offsets={},
                message_index_length=0,
                compression=p.compression,
                compressed_size=sum(len(d) for d in packed.data),
                uncompressed_size=p.size,
            )
            index.chunk_length = self._write_chunk(p, packed, index.compressed_size)
            for channel_id, entries in p.messages.items():
                index.message_index_offsets[channel_id] = self._stream.tell()
                index.message_index_length += self._emit(
                    MessageIndex(channel_id=channel_id, records=entries)
                )
            self._chunk_indexes.append(index)
            self._stats.chunk_count += 1

    def _write_chunk(self, p: _PendingChunk, packed: _Packed, data_size: int) -> int:
        """Write a chunk record, its data from its parts; return its length in bytes.

        The bytes of mcap's Chunk.write, without first copying the data into a buffer.
        """
        name = p.compression.encode()
        body = _CHUNK_HEAD.size - 9 + len(name) + _U64.size + data_size
        begin, end = p.times
        self._stream.write(
            _CHUNK_HEAD.pack(Opcode.CHUNK, body, begin, end, p.size, packed.crc, len(name))
            + name
            + _U64.pack(data_size)
        )
        for part in packed.data:
            self._stream.write(part)
        return 9 + body


# Chunk compressions, as MCAP names them: each a function of the writer and the records.
_COMPRESSORS: dict[str, Callable[[ChunkedWriter, bytes], bytes]] = {
    "zstd": ChunkedWriter._zstd,
    "lz4": lambda _, records: bytes(lz4.frame.compress(records)),
    "": lambda _, records: records,
}


def _data_records(source: BinaryIO) -> Iterator[tuple[int, int, int]]:
    """Yield (opcode, start, length in bytes) of each record of an MCAP file's data
    section after the header, up to its DataEnd; the records themselves are not read."""
    source.seek(0)
    if source.read(len(MCAP0_MAGIC)) != MCAP0_MAGIC:
        raise ValueError("not an MCAP file: no magic at its start")
    start = len(MCAP0_MAGIC)
    while True:
        source.seek(start)
        prefix = source.read(9)
        if len(prefix) < 9:
            raise EOFError("the data section ends before its DataEnd record")
        opcode, body = struct.unpack("<BQ", prefix)
        if opcode == Opcode.DATA_END:
            return
        if opcode != Opcode.HEADER:
            yield opcode, start, 9 + body
        start += 9 + body


class _ChunkHead(NamedTuple):
    message_start_time: int
    message_end_time: int
    uncompressed_size: int
    compression: str
    compressed_size: int


def _chunk_head(source: BinaryIO, start: int) -> _ChunkHead:
    """Return the fields a chunk index needs of the chunk record at `start` (its data
    itself is not read)."""
    source.seek(start + 9)
    begin, end, size, _crc, name_length = struct.unpack("<QQQII", source.read(32))
    compression = source.read(name_length).decode()
    (data_length,) = struct.unpack("<Q", source.read(8))
    return _ChunkHead(begin, end, size, compression, data_length)
