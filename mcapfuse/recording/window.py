"""Time windows of a recording: parse `--start`/`--end`, and read a window with the state
in force at its start.

A window is a span of log time, both ends included, as `mcap filter` cuts. Reading one
(`windowed_messages`) yields, in log-time order:

1. the messages of the `margin` topics (the LiDAR) up to `margin_ns` before the start, so
   an image at the start can be paired with a scan logged just before it;
2. the state in force at the start, each message's log time set to the start (its
   publish time and bytes as recorded), as `mcap filter --latched-topic-regex` pulls it
   to the start of the cut: the last message before the start of every `latched` channel
   (calibrations, transient-local ROS 2 channels) and, on each `transforms` channel
   (/tf, /tf_static), the last message holding each child frame;
3. the messages in the window;
4. the `margin` topics' messages up to `margin_ns` after the end.
"""

from __future__ import annotations

import re
import struct
from collections.abc import Collection, Iterator, Sequence
from dataclasses import dataclass, replace
from datetime import UTC, datetime
from decimal import Decimal, InvalidOperation
from typing import BinaryIO

from mcap.records import Channel, Message, Schema
from mcap.summary import Summary

from ..errors import RecordingError, UsageError
from ..storage import Location
from ..types import Transform
from .decode import decode_message
from .read import messages_in_order

__all__ = [
    "TimeWindow",
    "WindowRead",
    "check_time",
    "is_latched",
    "messages_before",
    "recording_span",
    "resolve_window",
    "windowed_messages",
]

_RFC3339 = re.compile(
    r"(\d{4}-\d{2}-\d{2}[Tt ]\d{2}:\d{2}:\d{2})(?:\.(\d{1,9}))?([Zz]|[+-]\d{2}:\d{2})"
)
_SECONDS = re.compile(r"\+?\d+(?:\.\d{1,9})?")
_EXPECTED = "an RFC 3339 time such as 2011-09-26T13:02:25.5Z, or seconds from the start (1.5)"

Message3 = tuple[Schema | None, Channel, Message]


@dataclass(frozen=True)
class TimeWindow:
    """A span of log time, nanoseconds since the epoch, both ends included."""

    start_ns: int
    end_ns: int

    def __contains__(self, log_time_ns: object) -> bool:
        return isinstance(log_time_ns, int) and self.start_ns <= log_time_ns <= self.end_ns


def _absolute_ns(text: str) -> int | None:
    """Return an RFC 3339 time as nanoseconds since the epoch (None: not one)."""
    m = _RFC3339.fullmatch(text.strip())
    if m is None:
        return None
    base, fraction, zone = m.groups()
    zone = "+00:00" if zone in "Zz" else zone
    try:
        moment = datetime.fromisoformat(base.replace("t", "T").replace(" ", "T") + zone)
    except ValueError:  # e.g. month 13
        return None
    whole = int(moment.timestamp())  # exact: no fraction in `base`
    return whole * 1_000_000_000 + int((fraction or "").ljust(9, "0"))


def _relative_ns(text: str) -> int | None:
    """Return seconds from the start (1.5, +1.5) as nanoseconds (None: not that)."""
    if _SECONDS.fullmatch(text.strip()) is None:
        return None
    try:
        return int(Decimal(text.strip()) * 1_000_000_000)
    except InvalidOperation:  # pragma: no cover - the pattern admits only decimals
        return None


def check_time(option: str, value: object) -> None:
    """Refuse a `--start`/`--end` value that is neither an RFC 3339 time nor seconds from
    the start (UsageError naming `option`); None is no bound."""
    if value is None:
        return
    if isinstance(value, bool) or not isinstance(value, str | int | float):
        raise UsageError(f"{option}: expected {_EXPECTED}, got {value!r}")
    if isinstance(value, int | float):
        if not value >= 0:
            raise UsageError(f"{option}: expected {_EXPECTED}, got {value!r}")
        return
    if _absolute_ns(value) is None and _relative_ns(value) is None:
        raise UsageError(f"{option}: expected {_EXPECTED}, got {value!r}")


def _time_ns(value: str | float, origin_ns: int) -> int:
    """Return a checked `--start`/`--end` value as log time (relative ones from `origin_ns`)."""
    if isinstance(value, int | float):
        return origin_ns + int(Decimal(repr(value)) * 1_000_000_000)
    absolute = _absolute_ns(value)
    if absolute is not None:
        return absolute
    relative = _relative_ns(value)
    assert relative is not None  # check_time refused anything else
    return origin_ns + relative


def recording_span(summary: Summary) -> tuple[int, int] | None:
    """Return the log times of a recording's first and last messages (None: no message)."""
    stats = summary.statistics
    if stats is not None and stats.message_count:
        return stats.message_start_time, stats.message_end_time
    chunks = [c for c in summary.chunk_indexes if c.message_end_time >= c.message_start_time]
    if not chunks:
        return None
    return min(c.message_start_time for c in chunks), max(c.message_end_time for c in chunks)


def _iso(ns: int) -> str:
    seconds, rest = divmod(ns, 1_000_000_000)
    stamp = datetime.fromtimestamp(seconds, tz=UTC)
    return stamp.strftime("%Y-%m-%dT%H:%M:%S") + f".{rest:09d}".rstrip("0").rstrip(".") + "Z"


def resolve_window(
    summary: Summary, path: Location, start: str | float | None, end: str | float | None
) -> TimeWindow | None:
    """Return the window `start`..`end` of the recording (None: neither is given).

    Seconds count from the recording's first message. Raises UsageError naming `path`
    when the start comes after the end (checked first: both may lie outside the
    recording) or the window holds none of the recording.
    """
    if start is None and end is None:
        return None
    span = recording_span(summary)
    if span is None:
        raise RecordingError(f"{path}: the recording has no messages to cut a window from")
    first, last = span
    window = TimeWindow(
        first if start is None else _time_ns(start, first),
        last if end is None else _time_ns(end, first),
    )
    if start is not None and end is not None and window.start_ns > window.end_ns:
        raise UsageError(
            f"{path}: --start {start} ({_iso(window.start_ns)}) comes after --end {end} "
            f"({_iso(window.end_ns)})"
        )
    if window.end_ns < first or window.start_ns > last:
        given = [f"--start {start} ({_iso(window.start_ns)})"] if start is not None else []
        given += [f"--end {end} ({_iso(window.end_ns)})"] if end is not None else []
        raise UsageError(
            f"{path}: the window of {' and '.join(given)} holds none of the recording "
            f"({_iso(first)} to {_iso(last)}, {(last - first) / 1e9:.3f} s)"
        )
    return window


def is_latched(channel: Channel) -> bool:
    """Return whether a channel holds state that stays in force until replaced: /tf_static,
    or a ROS 2 channel offered with transient-local durability (1 in rosbag2's YAML)."""
    qos = channel.metadata.get("offered_qos_profiles", "")
    return (
        channel.topic == "/tf_static"
        or "transient_local" in qos
        or re.search(r"durability:\s*1\b", qos) is not None
    )


@dataclass(frozen=True)
class WindowRead:
    """How to read a window: see the module's docstring for each field's part."""

    window: TimeWindow
    latched: frozenset[str]
    transforms: frozenset[str]
    margin: frozenset[str]
    margin_ns: int


def _state_at_start(f: BinaryIO, path: Location, read: WindowRead) -> list[Message3]:
    """Return the messages in force at the window's start (step 2 of the module's
    docstring), in the order they were logged, each with log time the window's start."""
    start = read.window.start_ns
    last: dict[tuple[str, str], tuple[int, Message3]] = {}  # (topic, child or "") -> message
    topics = sorted(read.latched | read.transforms)
    if start == 0 or not topics:
        return []
    for n, item in enumerate(messages_in_order(f, path, topics=topics, end_ns=start - 1)):
        schema, channel, message = item
        if channel.topic not in read.transforms:
            last[(channel.topic, "")] = (n, item)
            continue
        try:
            transforms = decode_message(schema, channel, message)
        except RecordingError:  # malformed: it sets no frame (the pass reports the others)
            continue
        for tf in transforms if isinstance(transforms, list) else []:
            if isinstance(tf, Transform):
                last[(channel.topic, tf.child_frame_id)] = (n, item)
    kept = sorted({n: item for n, item in last.values()}.items())
    return [(s, c, replace(m, log_time=start)) for _, (s, c, m) in kept]


def messages_before(
    f: BinaryIO, path: Location, summary: Summary, topic: str, start_ns: int
) -> int:
    """Return how many messages of `topic` were logged before `start_ns`, from the
    message index records of the chunks (small; no chunk is decompressed), or by
    reading the messages when the file has no chunk index."""
    ids = {c.id for c in summary.channels.values() if c.topic == topic}
    if not summary.chunk_indexes:
        return sum(1 for _ in messages_in_order(f, path, topics=[topic], end_ns=start_ns - 1))
    count = 0
    for chunk in summary.chunk_indexes:
        if chunk.message_start_time >= start_ns:
            continue
        for channel_id, offset in chunk.message_index_offsets.items():
            if channel_id not in ids:
                continue
            f.seek(offset + 9 + 2)  # opcode, record length, channel id
            (length,) = struct.unpack("<I", f.read(4))
            if chunk.message_end_time < start_ns:  # every entry: (log time, offset) u64 pairs
                count += length // 16
                continue
            entries = f.read(length)
            count += sum(1 for i in range(0, length, 16) if _u64(entries, i) < start_ns)
    f.seek(0)
    return count


def _u64(data: bytes, at: int) -> int:
    return int(struct.unpack_from("<Q", data, at)[0])


def windowed_messages(
    f: BinaryIO, path: Location, topics: Sequence[str] | None, read: WindowRead
) -> Iterator[Message3]:
    """Yield the messages of `topics` (None: all) for reading `read.window`, in log-time
    order (the module's docstring says which)."""
    w = read.window
    wanted: Collection[str] | None = None if topics is None else set(topics)
    margin = sorted(t for t in read.margin if wanted is None or t in wanted)
    if margin and read.margin_ns > 0:
        before = max(0, w.start_ns - read.margin_ns)
        if w.start_ns > 0:
            yield from messages_in_order(
                f, path, topics=margin, start_ns=before, end_ns=w.start_ns - 1
            )
    yield from (
        item for item in _state_at_start(f, path, read) if wanted is None or item[1].topic in wanted
    )
    yield from messages_in_order(f, path, topics=topics, start_ns=w.start_ns, end_ns=w.end_ns)
    if margin and read.margin_ns > 0:
        yield from messages_in_order(
            f, path, topics=margin, start_ns=w.end_ns + 1, end_ns=w.end_ns + read.margin_ns
        )
