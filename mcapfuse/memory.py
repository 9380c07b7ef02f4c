"""Give freed heap memory back to the operating system, so long passes stay flat.

A fuse pass allocates and frees megabytes per frame (decompressed chunks, images,
scans). glibc keeps freed blocks in its heap for reuse, and with blocks of changing sizes
that heap fragments and grows by ~70 KB a frame, although Python's own state grows by
~5 KB. `malloc_trim(0)` returns the free pages, at the heap's top and inside it, in a
millisecond or two; every `TRIM_EVERY` frames keeps a 4541-frame drive flat. Elsewhere
(macOS, musl) this does nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
from collections.abc import Callable

__all__ = ["TRIM_EVERY", "release_free_memory"]

#: Frames between two trims: ~1 ms each, against ~30 ms a frame.
TRIM_EVERY = 32


def _malloc_trim() -> Callable[[int], int] | None:
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        trim: Callable[[int], int] = libc.malloc_trim
    except (OSError, AttributeError):
        return None
    return trim


_TRIM = _malloc_trim()


def release_free_memory() -> None:
    """Return the allocator's free memory to the system (glibc); elsewhere do nothing."""
    if _TRIM is not None:
        _TRIM(0)
