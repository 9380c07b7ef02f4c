"""Write MCAP files atomically (mcapfuse.atomic: a temporary file beside the target, renamed)."""

from __future__ import annotations

import os
import queue
import threading
from collections.abc import Callable, Collection, Sequence
from typing import Any, BinaryIO, Literal

from mcap.reader import make_reader
from mcap.records import Schema
from mcap.summary import Summary
from mcap_protobuf.schema import build_file_descriptor_set

from .. import __version__
from ..atomic import staged
from ..errors import UsageError
from ..storage import Location, check_folder, location, open_read
from .mcapwriter import ChunkedWriter
from .sink import Sink, SinkContext

__all__ = [
    "COMPRESSIONS",
    "Compression",
    "McapOutput",
    "check_output",
    "serialise_with_bytes",
    "usable_cores",
]

Compression = Literal["zstd", "lz4", "none"]
# Operations the writer thread may lag behind: a few frames, so memory stays bounded.
QUEUE_DEPTH = 64
# The chunk compression of each --compression choice, as MCAP names it.
COMPRESSIONS: dict[str, str] = {"zstd": "zstd", "lz4": "lz4", "none": ""}
# Schemas whose payload is compressed already (PNG, JPEG, video): their chunks are
# stored uncompressed (zstd makes PNG 0.97 of its size, at the cost of compressing it).
PRECOMPRESSED_SCHEMAS = frozenset(
    {
        "foxglove.CompressedImage",
        "foxglove.CompressedVideo",
        "sensor_msgs/msg/CompressedImage",
        "sensor_msgs/CompressedImage",
    }
)


def usable_cores() -> int:
    """Return the cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def _skip_varint(data: bytes, pos: int) -> int:
    """Return the position after the varint at `pos` of `data`."""
    while data[pos] & 0x80:
        pos += 1
    return pos + 1


def _read_varint(data: bytes, pos: int) -> tuple[int, int]:
    """Return the varint at `pos` of `data` and the position after it."""
    value = shift = 0
    while True:
        byte = data[pos]
        value |= (byte & 0x7F) << shift
        pos += 1
        if not byte & 0x80:
            return value, pos
        shift += 7


def _fields_before(data: bytes, number: int) -> int:
    """Return the length of the leading top-level fields of the protobuf encoding
    `data` whose numbers are below `number` (raise ValueError on a group)."""
    pos = 0
    while pos < len(data):
        tag, after = _read_varint(data, pos)
        if tag >> 3 >= number:
            return pos
        wire = tag & 7
        if wire == 0:
            pos = _skip_varint(data, after)
        elif wire == 1:
            pos = after + 8
        elif wire == 2:
            length, after = _read_varint(data, after)
            pos = after + length
        elif wire == 5:
            pos = after + 4
        else:
            raise ValueError(f"protobuf wire type {wire} (a group) is not supported")
    return pos


def _varint(value: int) -> bytes:
    out = bytearray()
    while value > 0x7F:
        out.append(value & 0x7F | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


def serialise_with_bytes(message: Any, field: str, data: bytes) -> list[bytes]:
    """Return the serialisation of `message` with its bytes field `field` set to
    `data`, as parts whose concatenation is what SerializeToString would give; `data`
    is one of the parts, not copied.

    Serialisers emit known fields in the order of their numbers, so the field's tag,
    length and `data` go between the fields numbered below it and those above it.
    Raises ValueError if `field` is set already.
    """
    descriptor = message.DESCRIPTOR.fields_by_name[field]
    if getattr(message, field):
        raise ValueError(f"{message.DESCRIPTOR.full_name}.{field} is set already")
    rest = message.SerializeToString()
    if not data:  # an empty bytes field is not serialised at all
        return [rest]
    cut = _fields_before(rest, descriptor.number)
    head = rest[:cut] + _varint(descriptor.number << 3 | 2) + _varint(len(data))
    return [head, data, rest[cut:]] if cut < len(rest) else [head, data]


def check_output(path: Location, *, force: bool, inputs: tuple[Location, ...] = ()) -> None:
    """Refuse an output that exists (without force), is a folder, or is one of the
    inputs, or whose folder (bucket) does not exist or is read-only."""
    path = location(path)
    check_folder(path.parent)
    if path.is_dir():
        raise UsageError(f"output {path} is a folder; expected a file name such as out.mcap")
    there = path.exists()
    for src in inputs:
        if there and src.exists() and path.resolve() == src.resolve():
            raise UsageError(f"output {path} is the input; the input is never modified")
    if there and not force:
        raise UsageError(f"output {path} exists; pass --force to overwrite it")


class McapOutput(SinkContext, Sink):
    """An MCAP writer for protobuf messages and for records copied from another file.

    Registers a schema and a channel the first time a topic is written and refuses a
    topic whose message type changes. A `Sink` (mcapfuse.recording.sink). Used as a
    context manager (or closed, or aborted): on success the temporary file is renamed
    onto `path`; on an exception it is deleted, so no half-written output is ever left.

    All work on the file (serialising, chunk compression, writing) runs in one writer
    thread fed in order through a bounded queue, so it overlaps with the caller's
    reading and decoding (zstd and file writes release the GIL); the bytes are the same
    as writing in the caller's thread. An error in the writer thread is raised by the
    next call. Chunks are compressed by `threads` threads (None: one a usable core; the
    bytes do not depend on how many); messages of `PRECOMPRESSED_SCHEMAS` go in chunks
    of their own, stored uncompressed.
    """

    def __init__(
        self,
        path: Location,
        *,
        compression: Compression = "zstd",
        chunk_size: int = 1024 * 1024,
        zstd_level: int = 3,
        zstd_min_match: int | None = None,
        profile: str = "",
        threads: int | None = 1,
    ) -> None:
        self.path = location(path)
        self._output = staged(self.path)
        self._file = self._output.file
        self._writer = ChunkedWriter(
            self._file,
            chunk_size=chunk_size,
            compression=COMPRESSIONS[compression],
            zstd_level=zstd_level,
            zstd_min_match=zstd_min_match,
            threads=usable_cores() if threads is None else threads,
        )
        self._writer.start(profile=profile, library=f"mcapfuse {__version__}")
        self._schemas: dict[tuple[str, str, bytes] | str, int] = {}
        self._channels: dict[str, tuple[int, str]] = {}
        self._queue: queue.Queue[Callable[[], None] | None] = queue.Queue(maxsize=QUEUE_DEPTH)
        self._error: BaseException | None = None
        self._done = False  # closed or aborted
        self._thread = threading.Thread(target=self._run, name="mcap-writer", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while (op := self._queue.get()) is not None:
            if self._error is None:
                try:
                    op()
                except BaseException as err:  # handed to the caller's thread
                    self._error = err

    def _submit(self, op: Callable[[], None]) -> None:
        if self._error is not None:
            raise self._error
        self._queue.put(op)

    def _channel(self, topic: str, schema_key: str, make: Any) -> int:
        known = self._channels.get(topic)
        if known is not None:
            if known[1] != schema_key:
                raise ValueError(f"topic {topic} has type {known[1]}, cannot write {schema_key}")
            return known[0]
        channel_id, _ = make()
        self._channels[topic] = (channel_id, schema_key)
        return int(channel_id)

    def write(
        self, topic: str, message: Any, log_time_ns: int, *, publish_time_ns: int | None = None
    ) -> None:
        """Write one protobuf message on `topic` at `log_time_ns` (serialised in the thread)."""
        self._submit(
            lambda: self._write(
                topic, type(message), message.SerializeToString(), log_time_ns, publish_time_ns
            )
        )

    def write_serialised(
        self,
        topic: str,
        message_type: type,
        data: bytes,
        log_time_ns: int,
        *,
        publish_time_ns: int | None = None,
    ) -> None:
        """Write one protobuf message of class `message_type` already serialised as `data`."""
        self._submit(lambda: self._write(topic, message_type, data, log_time_ns, publish_time_ns))

    def write_with_bytes(
        self,
        topic: str,
        message: Any,
        field: str,
        data: bytes,
        log_time_ns: int,
        *,
        publish_time_ns: int | None = None,
    ) -> None:
        """Write `message` with its empty bytes field `field` set to `data` (a scan, an
        image): the bytes written are those of the message with the field set, but
        `data` is never copied into a message or a chunk buffer (serialise_with_bytes)."""
        self._submit(
            lambda: self._write(
                topic,
                type(message),
                serialise_with_bytes(message, field, data),
                log_time_ns,
                publish_time_ns,
            )
        )

    def _write(
        self,
        topic: str,
        cls: Any,
        data: bytes | Sequence[bytes],
        log_time_ns: int,
        publish_time_ns: int | None,
    ) -> None:
        name = cls.DESCRIPTOR.full_name

        def make() -> tuple[int, None]:
            if name not in self._schemas:
                data = build_file_descriptor_set(cls).SerializeToString()
                self._schemas[name] = self._writer.register_schema(name, "protobuf", data)
            cid = self._writer.register_channel(
                topic,
                "protobuf",
                self._schemas[name],
                {},
                compress=name not in PRECOMPRESSED_SCHEMAS,
            )
            return cid, None

        channel_id = self._channel(topic, name, make)
        self._writer.add_message(
            channel_id=channel_id,
            log_time=log_time_ns,
            publish_time=log_time_ns if publish_time_ns is None else publish_time_ns,
            data=data,
        )

    def write_raw(
        self,
        topic: str,
        message_encoding: str,
        schema: Schema | None,
        data: bytes,
        log_time_ns: int,
        publish_time_ns: int,
        *,
        metadata: dict[str, str] | None = None,
        sequence: int = 0,
    ) -> None:
        """Copy a message of another file byte for byte, with its schema and channel."""
        self._submit(
            lambda: self._write_raw(
                topic,
                message_encoding,
                schema,
                data,
                log_time_ns,
                publish_time_ns,
                metadata,
                sequence,
            )
        )

    def _write_raw(
        self,
        topic: str,
        message_encoding: str,
        schema: Schema | None,
        data: bytes,
        log_time_ns: int,
        publish_time_ns: int,
        metadata: dict[str, str] | None,
        sequence: int,
    ) -> None:
        channel_id = self._raw_channel(topic, message_encoding, schema, metadata)
        self._writer.add_message(
            channel_id=channel_id,
            log_time=log_time_ns,
            publish_time=publish_time_ns,
            data=data,
            sequence=sequence,
        )

    def _raw_channel(
        self,
        topic: str,
        message_encoding: str,
        schema: Schema | None,
        metadata: dict[str, str] | None,
    ) -> int:
        """Return the channel of `topic` for messages of another file, registered (with
        its schema) the first time."""
        key = schema.name if schema is not None else ""

        def make() -> tuple[int, None]:
            schema_id = 0
            if schema is not None:
                skey = (schema.name, schema.encoding, bytes(schema.data))
                if skey not in self._schemas:
                    self._schemas[skey] = self._writer.register_schema(
                        schema.name, schema.encoding, schema.data
                    )
                schema_id = self._schemas[skey]
            cid = self._writer.register_channel(
                topic,
                message_encoding,
                schema_id,
                metadata or {},
                compress=key not in PRECOMPRESSED_SCHEMAS,
            )
            return cid, None

        return self._channel(topic, key, make)

    def declare_channels(self, summary: Summary, topics: Collection[str] | None = None) -> None:
        """Register the channels of another file's `summary` (of `topics`; None: all), in
        its order, so each is in this file's summary even if no message of it is copied."""

        def register() -> None:
            for channel in sorted(summary.channels.values(), key=lambda c: c.id):
                if topics is None or channel.topic in topics:
                    schema = summary.schemas.get(channel.schema_id)
                    self._raw_channel(
                        channel.topic, channel.message_encoding, schema, dict(channel.metadata)
                    )

        self._submit(register)

    def attach(
        self,
        name: str,
        data: bytes,
        log_time_ns: int,
        media_type: str = "text/plain",
        *,
        create_time_ns: int = 0,
    ) -> None:
        """Add an attachment (create time 0, unknown, unless given: output stays deterministic)."""
        self._submit(
            lambda: self._writer.add_attachment(create_time_ns, log_time_ns, name, media_type, data)
        )

    def copy_recording(
        self,
        path: Location,
        summary: Summary,
        *,
        drop_topics: Collection[str] = (),
        keep_metadata: int | None = None,
    ) -> None:
        """Copy the whole MCAP file at `path` as it is: chunks, indexes, attachments, metadata;
        but the messages of `drop_topics` (their channels stay: a write on one of those
        topics goes on to it) and the metadata records after the first `keep_metadata`.

        `summary` is the file's summary section (with its statistics). Must come before
        any write: the file's schema and channel ids are kept, this output's own channels
        come after them. The file is read (in the writer thread) through its own handle:
        the kernel copies a local file's chunks, a URL's are read and written in blocks.
        Chunks holding messages to drop are re-written, the others copied as they are.
        """
        drop_ids = frozenset(c.id for c in summary.channels.values() if c.topic in drop_topics)

        def copy() -> None:
            with open_read(path) as src:
                self._writer.copy_data_section(  # refuses to come after a write
                    src, summary, drop_channels=drop_ids, keep_metadata=keep_metadata
                )
            # The copy's topics are taken: a write on one of them with another type fails.
            for channel in summary.channels.values():
                schema = summary.schemas.get(channel.schema_id)
                self._channels[channel.topic] = (channel.id, schema.name if schema else "")

        self._submit(copy)

    def copy_records(self, f: BinaryIO) -> None:
        """Copy the attachments and metadata records of the MCAP file `f`, as they are."""
        f.seek(0)
        reader = make_reader(f)
        for att in reader.iter_attachments():
            self.attach(
                att.name, att.data, att.log_time, att.media_type, create_time_ns=att.create_time
            )
        for meta in reader.iter_metadata():
            self.metadata(meta.name, dict(meta.metadata))

    def metadata(self, name: str, data: dict[str, str]) -> None:
        """Add a metadata record."""
        self._submit(lambda: self._writer.add_metadata(name, dict(data)))

    def declare(self, topic: str, message_type: type) -> None:
        """Do nothing: a file registers a channel with its first message (see Sink.declare)."""

    def close(self) -> None:
        """Finish the file and rename it onto `path`; on an error, delete it and raise.

        Once closed or aborted, closing and aborting do nothing (a Tee may have closed it).
        """
        if self._done:
            return
        self._done = True
        try:
            self._stop()
            if self._error is not None:
                raise self._error
            self._writer.finish()
        except BaseException:
            self._discard()
            raise
        self._output.commit()

    def abort(self) -> None:
        """Delete what was written: nothing is left at `path` (after a failed pass)."""
        if self._done:
            return
        self._done = True
        try:
            self._stop()
        finally:
            self._discard()

    def _stop(self) -> None:
        """End the writer thread once it has done every operation queued."""
        self._queue.put(None)
        self._thread.join()

    def _discard(self) -> None:
        self._writer.close()
        self._output.abort()
