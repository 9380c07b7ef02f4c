"""Write every output file the same way: a temporary file beside it, renamed when complete.

A reader of the target sees the old file or the whole new one, never a part: the bytes
go to a file of a unique name (mkstemp) in the target's folder, are flushed and
fsynced, and the file is renamed onto the target (atomic on one file system); the
folder is fsynced so the rename survives a crash. On any failure, before or during the
rename, the temporary file is removed and the target is left as it was.

A URL (mcapfuse.storage.Url) is written the same way for its readers: `staged` gives
a storage.Upload, which writes to a local temporary file and uploads it whole.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any, BinaryIO

from .storage import Location, StagedFile, Upload

__all__ = ["AtomicFile", "atomic_output", "save_figure", "staged", "write_atomic"]

# Permission bits of a finished output: what open() would give under the usual umask
# (mkstemp's own are 0600, for a file nobody else should read while it is written).
_MODE = 0o644


class AtomicFile(StagedFile):
    """A binary file written beside `path` and renamed onto it by `commit`.

    Used as a context manager: committed when the block ends normally, aborted (the
    temporary file removed) when it raises.
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        fd, tmp = tempfile.mkstemp(
            prefix=f".{self.path.name}.", suffix=".tmp", dir=self.path.parent
        )
        self.tmp = Path(tmp)
        self.file: BinaryIO = os.fdopen(fd, "wb")

    def commit(self) -> None:
        """Flush, fsync, close and rename the file onto its target; abort on any failure."""
        try:
            self.file.flush()
            os.fsync(self.file.fileno())
            self.file.close()
            os.chmod(self.tmp, _MODE)
            os.replace(self.tmp, self.path)
        except BaseException:
            self.abort()
            raise
        _fsync_folder(self.path.parent)

    def abort(self) -> None:
        """Close and remove the temporary file; the target is left as it was."""
        self.file.close()
        self.tmp.unlink(missing_ok=True)


def staged(path: Location) -> StagedFile:
    """Return the file that becomes `path` on commit: an AtomicFile beside a local
    path, a storage.Upload for a URL."""
    if isinstance(path, Path):
        return AtomicFile(path)
    return Upload(path)


@contextlib.contextmanager
def atomic_output(path: Location) -> Iterator[BinaryIO]:
    """Yield a binary file that becomes `path` when the block completes (see `staged`)."""
    with staged(path) as f:
        yield f


def write_atomic(path: Location, data: bytes | str) -> None:
    """Write `data` (text is encoded as UTF-8) to `path` atomically."""
    with atomic_output(path) as f:
        f.write(data.encode("utf-8") if isinstance(data, str) else data)


def save_figure(figure: Any, path: Location) -> None:
    """Save a matplotlib figure to `path` atomically, in the format its suffix names
    (PNG when it has none), deterministically (no software stamp, 110 dpi)."""
    fmt = path.suffix.lstrip(".").lower() or "png"
    with atomic_output(path) as f:
        figure.savefig(f, format=fmt, dpi=110, metadata={"Software": None})


def _fsync_folder(folder: Path) -> None:
    """Make a rename in `folder` durable (where the platform can open a folder)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # pragma: no cover - e.g. Windows
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover - some file systems refuse a folder's fsync
        pass
    finally:
        os.close(fd)
