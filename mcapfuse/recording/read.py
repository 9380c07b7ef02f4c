"""Find and open the MCAP file a user names, and read it in log-time order."""

from __future__ import annotations

import os
import queue
import threading
from collections.abc import Generator, Iterable, Iterator, Sequence
from pathlib import Path
from typing import BinaryIO, TypeVar, overload

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema
from mcap.summary import Summary

from ..errors import RecordingError
from ..storage import READ_BLOCK, Location, Url, location, open_read
from .mcapwriter import MCAP0_MAGIC

__all__ = ["messages_in_order", "open_binary", "prefetch", "read_summary", "resolve_input"]

T = TypeVar("T")

# Bytes the look at a URL's first bytes (its magic) fetches: not a whole read-ahead block.
HEAD_BLOCK = 64 * 1024


@overload
def resolve_input(path: Path) -> Path: ...
@overload
def resolve_input(path: Url) -> Url: ...
@overload
def resolve_input(path: Location | str) -> Location: ...
def resolve_input(path: Location | str) -> Location:
    """Return the MCAP file of `path` (a local path or a URL): the file itself, or the
    one .mcap in a ROS 2 bag folder.

    Raises RecordingError saying what to do with a folder that holds no MCAP (a sqlite3
    bag) or a ROS 1 .bag file; StorageError when a URL cannot be reached.
    """
    path = location(path)
    if not path.exists():
        raise RecordingError(f"{path} does not exist; expected an MCAP recording")
    if path.is_dir():
        mcaps: list[Location] = sorted(path.glob("*.mcap"), key=str)
        if len(mcaps) == 1:
            return mcaps[0]
        if mcaps:
            names = ", ".join(p.name for p in mcaps)
            raise RecordingError(f"{path} holds several MCAP files ({names}); name one")
        if list(path.glob("*.db3")):
            raise RecordingError(
                f"{path} is a ROS 2 bag in sqlite3 storage; convert it to MCAP first "
                "(ros2 bag convert, or rosbags-convert --dst-storage mcap)"
            )
        raise RecordingError(f"{path} is a folder with no .mcap file; expected an MCAP recording")
    with open_binary(path, block_size=HEAD_BLOCK) as f:
        head = f.read(13)
    if head.startswith(b"#ROSBAG V2.0"):
        raise RecordingError(
            f"{path} is a ROS 1 bag; convert it to MCAP first (mcap convert {path.name} out.mcap)"
        )
    if head[:8] != MCAP0_MAGIC:
        raise RecordingError(f"{path} is not an MCAP file (it does not start with the MCAP magic)")
    return path


def open_binary(path: Location, *, block_size: int = READ_BLOCK) -> BinaryIO:
    """Open a file for reading: a path, or a URL read by range requests with a read-ahead
    of `block_size` bytes (bounded memory). RecordingError or StorageError when it
    cannot be read."""
    if isinstance(path, Path):
        try:
            return path.open("rb")
        except OSError as err:
            raise RecordingError(f"cannot read {path}: {err.strerror}") from err
    return open_read(path, block_size=block_size)


def read_summary(f: BinaryIO, path: Location) -> Summary:
    """Return the summary section of the indexed MCAP file open as `f` (rewound after).

    Raises RecordingError naming the file when it ends early (without the closing
    magic: cut short, or still being written), is otherwise unreadable, or has no
    summary section.
    """
    size = f.seek(0, os.SEEK_END)
    f.seek(max(0, size - len(MCAP0_MAGIC)))
    complete = size >= 2 * len(MCAP0_MAGIC) and f.read(len(MCAP0_MAGIC)) == MCAP0_MAGIC
    f.seek(0)
    if not complete:
        raise RecordingError(
            f"{path}: the file ends early ({size:,} bytes, without the MCAP footer: cut short, "
            "or still being written); `mcap recover` (the mcap CLI) rebuilds a complete file "
            "from what is readable"
        )
    try:
        summary = make_reader(f).get_summary()
    except Exception as err:  # mcap raises several unrelated types on a damaged file
        raise RecordingError(f"{path}: not a readable MCAP file ({err})") from err
    finally:
        f.seek(0)
    if summary is None:
        raise RecordingError(f"{path}: MCAP file has no summary section; expected an indexed file")
    return summary


def messages_in_order(
    f: BinaryIO,
    path: Location,
    *,
    topics: Sequence[str] | None = None,
    start_ns: int | None = None,
    end_ns: int | None = None,
) -> Iterator[tuple[Schema | None, Channel, Message]]:
    """Yield the messages of an indexed MCAP file (of `topics`, or all) in log-time order,
    from log time `start_ns` (included; None: the first) to `end_ns` (included; None: the
    last).

    Raises RecordingError naming the file when it turns out damaged or truncated.
    """
    f.seek(0)  # wherever an earlier read left it: the reader starts at the magic
    reader = make_reader(f)
    try:
        yield from reader.iter_messages(
            topics=topics, starting_at=start_ns, ending_at=end_ns, log_time_order=True
        )
    except (McapError, ValueError, EOFError, OSError) as err:
        raise RecordingError(f"{path}: the recording is damaged or truncated ({err})") from err


class _End:
    """What the producing thread puts after its last item."""


class _Failure:
    def __init__(self, error: BaseException) -> None:
        self.error = error


def prefetch(items: Iterable[T], *, depth: int) -> Generator[T, None, None]:
    """Yield `items`, produced by a background thread at most `depth` items ahead.

    What makes items (file reads, zstd decompression, numpy copies) mostly runs without
    the GIL, so it overlaps the caller's work. An exception in the thread is raised
    here, after the items before it; closing the generator early stops the thread.
    """
    ready: queue.Queue[T | _Failure | _End] = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def put(item: T | _Failure | _End) -> bool:
        while not stop.is_set():
            try:
                ready.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def produce() -> None:
        try:
            for item in items:
                if not put(item):
                    return
        except BaseException as err:  # handed to the consumer
            put(_Failure(err))
            return
        put(_End())

    thread = threading.Thread(target=produce, name="mcap-reader", daemon=True)
    thread.start()
    try:
        while not isinstance(item := ready.get(), _End):
            if isinstance(item, _Failure):
                raise item.error
            yield item
    finally:
        stop.set()
        thread.join()
