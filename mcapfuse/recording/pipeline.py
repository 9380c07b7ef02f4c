"""The one streaming engine of `fuse`, `fuse --live` and `degrade`.

A pass (`StreamingPass`) says which topics it reads and which of them it wants decoded,
takes each message in log-time order, and pushes what it makes into an `OrderedOutput`
under a key (log time, arrival, ...), which releases it to the sink in key order up to
the pass's watermark. The engine does the rest, the same for every pass:

- `open_recording`: find the input (a file, or a ROS 2 bag folder), check the output
  may be written (not the input, not existing without --force), open the input and read
  its summary;
- `open_output`: the MCAP file, which starts as a verbatim copy of the input's chunks
  when the pass does not copy the messages itself;
- `run`: read the messages in log-time order (or those of a time window, with the state
  in force at its start first: mcapfuse.recording.window) on a background thread (decoding those the
  pass wants there too, a few messages ahead), feed them to the pass with a progress
  bar, finish it, close it;
- `finish_output`: the input's attachments and metadata when its messages were copied
  one by one, then the pass's own metadata records.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, BinaryIO, Generic, Protocol, TypeVar

from mcap.records import Channel, Message, Schema
from mcap.summary import Summary

from ..console import progress
from ..errors import RecordingError
from ..storage import Location, location
from ..sync import Decision, Pairing, ReorderBuffer
from ..types import Calibration
from .decode import decode_message
from .read import messages_in_order, open_binary, prefetch, read_summary, resolve_input
from .sink import Sink
from .window import WindowRead, windowed_messages
from .writer import Compression, McapOutput, check_output

__all__ = [
    "PREFETCH_MESSAGES",
    "Built",
    "CalibrationKeys",
    "Copied",
    "OrderedOutput",
    "Output",
    "Recording",
    "Serialised",
    "StreamingPass",
    "calibration_key",
    "finish_output",
    "open_output",
    "open_recording",
    "run",
]

# Messages the reading thread may decode ahead of the pass (a few frames' worth).
PREFETCH_MESSAGES = 8

KeyT = TypeVar("KeyT", bound=tuple[int, ...])
ImageT = TypeVar("ImageT")
ScanT = TypeVar("ScanT")
CalibT = TypeVar("CalibT")


@dataclass(frozen=True)
class Recording:
    """An input open for one pass: its MCAP file, the open file and its summary."""

    path: Location
    file: BinaryIO
    summary: Summary


class StreamingPass(Protocol):
    """One streaming pass over a recording, run by `run`."""

    def read_topics(self) -> Sequence[str] | None:
        """Return the topics the pass reads (None: every message of the recording)."""

    def decoded_topics(self) -> set[str]:
        """Return the topics whose messages `feed` gets decoded."""

    def feed(self, schema: Schema | None, channel: Channel, message: Message, decoded: Any) -> None:
        """Take the next message in log-time order: `decoded` is `decode_message` of it
        for a topic of `decoded_topics` (the RecordingError for a malformed one), else None."""

    def finish(self) -> None:
        """The last message was fed: write everything still held."""

    def close(self) -> None:
        """Release the pass's workers, whether it finished or failed."""


@contextmanager
def open_recording(
    input_path: Location | str, out: Location | str, *, force: bool
) -> Iterator[Recording]:
    """Resolve `input_path`, check that `out` may be written, and open the input with its
    summary read (each a local path or a URL). Raises RecordingError, StorageError or
    UsageError (nothing written then)."""
    path = resolve_input(input_path)
    check_output(location(out), force=force, inputs=(path,))
    with open_binary(path) as f:
        yield Recording(path, f, read_summary(f, path))


@contextmanager
def open_output(
    rec: Recording,
    out: Location,
    *,
    compression: Compression,
    zstd_level: int = 3,
    verbatim: bool = False,
) -> Iterator[McapOutput]:
    """Open the output file (kept only if the block succeeds); with `verbatim` it starts
    as a copy of the input's chunks and records, as they are."""
    with McapOutput(out, compression=compression, zstd_level=zstd_level) as writer:
        if verbatim:
            writer.copy_recording(rec.path, rec.summary)
        yield writer


def _decode_in_order(
    rec: Recording, topics: Sequence[str] | None, decode: set[str], window: WindowRead | None
) -> Iterator[tuple[Schema | None, Channel, Message, Any]]:
    """Yield the messages of `topics` (None: all) in log-time order (of `window` only, see
    windowed_messages), with those of `decode` decoded (None for the others; the
    RecordingError for a malformed one)."""
    messages = (
        messages_in_order(rec.file, rec.path, topics=topics)
        if window is None
        else windowed_messages(rec.file, rec.path, topics, window)
    )
    for schema, channel, message in messages:
        decoded: Any = None
        if channel.topic in decode:
            try:
                decoded = decode_message(schema, channel, message)
            except RecordingError as err:
                decoded = err
        yield schema, channel, message, decoded


def _message_count(summary: Summary, topics: Sequence[str] | None) -> int:
    """Return how many messages of `topics` (None: all) the summary counts (0: unknown)."""
    stats = summary.statistics
    if stats is None:
        return 0
    wanted = None if topics is None else set(topics)
    return sum(
        n
        for cid, n in stats.channel_message_counts.items()
        if cid in summary.channels and (wanted is None or summary.channels[cid].topic in wanted)
    )


def run(
    rec: Recording, pass_: StreamingPass, *, desc: str, window: WindowRead | None = None
) -> None:
    """Feed `pass_` the messages it reads in log-time order (those `window` reads, with
    the state at its start first; None: all), decoded ahead on a reading thread, with a
    progress bar named `desc`; finish it; close it however it ends."""
    try:
        topics = pass_.read_topics()
        stream = _decode_in_order(rec, topics, pass_.decoded_topics(), window)
        total = _message_count(rec.summary, topics) if window is None else 0
        for schema, channel, message, decoded in progress(
            prefetch(stream, depth=PREFETCH_MESSAGES),
            total=total or None,
            desc=desc,
            unit="msg",
        ):
            pass_.feed(schema, channel, message, decoded)
        pass_.finish()
    finally:
        pass_.close()


def finish_output(
    writer: McapOutput,
    rec: Recording,
    records: dict[str, dict[str, str]],
    *,
    copy_records: bool,
) -> None:
    """End the output: with `copy_records`, the input's attachments and metadata (a pass
    that copied its messages one by one), then `records` (name: metadata), in order."""
    if copy_records:
        writer.copy_records(rec.file)
    for name, record in records.items():
        writer.metadata(name, record)


# ------------------------------------------------------------------ ordered output


@dataclass(frozen=True)
class Copied:
    """An input message as recorded, or re-encoded in its own schema and encoding."""

    topic: str
    encoding: str
    schema: Schema | None
    data: bytes
    log_time: int
    publish_time: int
    metadata: dict[str, str] = field(default_factory=dict)
    sequence: int = 0

    @classmethod
    def of(cls, schema: Schema | None, channel: Channel, message: Message) -> Copied:
        """Return the input message as it was recorded."""
        return cls(
            channel.topic,
            channel.message_encoding,
            schema,
            message.data,
            message.log_time,
            message.publish_time,
            dict(channel.metadata),
            message.sequence,
        )


@dataclass(frozen=True)
class Serialised:
    """A protobuf message of class `message_type` serialised already (by a worker)."""

    topic: str
    message_type: type
    data: bytes
    log_time: int


@dataclass(frozen=True)
class Built:
    """A protobuf message the pass made (serialised by the sink, if it needs the bytes)."""

    topic: str
    message: Any
    log_time: int


Output = Copied | Serialised | Built


class OrderedOutput(Generic[KeyT]):
    """What a pass writes, held in a ReorderBuffer and written to `sink` in key order."""

    def __init__(self, sink: Sink) -> None:
        self.sink = sink
        self.buffer: ReorderBuffer[KeyT, Output] = ReorderBuffer()

    def push(self, key: KeyT, item: Output) -> None:
        """Hold `item` until the watermark passes `key`."""
        self.buffer.push(key, item)

    def flush(self, mark: KeyT | None) -> None:
        """Write every item keyed below `mark` (None: every item), in key order."""
        for _, item in self.buffer.release(mark):
            if isinstance(item, Copied):
                self.sink.write_raw(
                    item.topic,
                    item.encoding,
                    item.schema,
                    item.data,
                    item.log_time,
                    item.publish_time,
                    metadata=item.metadata,
                    sequence=item.sequence,
                )
            elif isinstance(item, Serialised):
                self.sink.write_serialised(item.topic, item.message_type, item.data, item.log_time)
            else:
                self.sink.write(item.topic, item.message, item.log_time)


# ------------------------------------------------------------------ calibrations


def calibration_key(calibration_topic: str | None, frame_id: str) -> tuple[str, str]:
    """Return the pairing key of an image's calibration: its camera's calibration topic,
    or (a camera matched at run time) the image's frame_id."""
    if calibration_topic is not None:
        return ("topic", calibration_topic)
    return ("frame", frame_id)


@dataclass(frozen=True)
class CalibrationKeys:
    """The pairing keys cameras look calibrations up by: the calibration topics a camera
    names (`topics`), and frame_ids when a camera is matched by frame_id (`by_frame`)."""

    topics: frozenset[str]
    by_frame: bool

    def add(
        self,
        pairing: Pairing[ImageT, ScanT, tuple[Any, str]],
        calib: Calibration,
        topic: str,
        log_time: int,
    ) -> list[Decision[ImageT, ScanT, tuple[Any, str]]]:
        """Give a calibration that came on `topic` to the pairing core, paired as (model,
        topic), under each of its keys; return the decisions made."""
        keys = [("topic", topic)] if topic in self.topics else []
        if self.by_frame:
            keys.append(("frame", calib.model.frame_id))
        decisions: list[Decision[ImageT, ScanT, tuple[Any, str]]] = []
        for key in keys:
            calibration = (calib.model, topic)
            decisions += pairing.add_calibration(calibration, key, calib.timestamp_ns, log_time)
        return decisions
