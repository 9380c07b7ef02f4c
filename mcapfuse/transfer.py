"""Frame payloads handed to the worker processes through shared memory.

Each fused frame sends a worker its image (~0.7 MB of PNG for KITTI) and its scan
(~1.9 MB), and gets back ~1.6 MB of serialised messages. Pickled through the process
pool's pipes, both ways cost the main process ~5 ms of CPU a frame (KITTI, two
workers); through shared memory, a memcpy on each side. The pass keeps a slot (a
shared-memory segment) per frame in flight, reuses it once that frame's result is
back, and replaces it with a larger one when a frame does not fit. The worker copies
the payload out before fusing, so it never holds a view of a segment the main process
may reuse or remove, and writes the frame's serialised messages back into the same
slot (`give_back`), which the main process reads them from (`PayloadSlots.take_back`)
before it frees the slot.

Where shared memory is missing or short (a container's small /dev/shm, where a write
past its end would kill the process with SIGBUS), `PayloadSlots.put` returns None and
the frame goes through the pipe as before; a segment's memory is reserved when it is
made (posix_fallocate), so what fits then cannot fault later.
"""

from __future__ import annotations

import contextlib
import os
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass
from multiprocessing.shared_memory import SharedMemory

import numpy as np
import numpy.typing as npt

__all__ = ["PayloadSlots", "SharedPayload", "give_back", "take"]

#: The smallest segment made, and the headroom a new one gets over the frame that needed it.
MIN_SEGMENT = 2**20
GROWTH = 1.25
#: Segments a worker keeps mapped, the least recently used unmapped first: more than the
#: slots of a pool of 63 workers (2 per worker and one), so only replaced ones go.
WORKER_MAPPINGS = 128
_ALIGN = 64  # the scan starts on a cache line
_SHM_DIR = "/dev/shm"


@dataclass(frozen=True)
class SharedPayload:
    """Where a frame's image bytes and scans are: a segment, the image's length first,
    then each (N, k) float32 scan (one per LiDAR) at the next multiple of 64 bytes."""

    segment: str
    image_bytes: int
    cloud_shapes: tuple[tuple[int, int], ...]

    @property
    def cloud_offset(self) -> int:
        """Return where the first scan starts."""
        return self.cloud_offsets[0]

    @property
    def cloud_offsets(self) -> tuple[int, ...]:
        """Return where each scan starts."""
        return _cloud_offsets(self.image_bytes, self.cloud_shapes)[0]


def _align(offset: int) -> int:
    return -(-offset // _ALIGN) * _ALIGN


def _cloud_offsets(
    image_bytes: int, shapes: Sequence[tuple[int, int]]
) -> tuple[tuple[int, ...], int]:
    """Return the offset of each (N, k) float32 scan after an image, and the end of the last."""
    offsets, end = [], image_bytes
    for n, k in shapes:
        start = _align(end)
        offsets.append(start)
        end = start + 4 * n * k
    return tuple(offsets), end


class PayloadSlots:
    """The main process's shared-memory slots, one per frame in flight."""

    def __init__(self) -> None:
        self._segments: list[SharedMemory | None] = []  # by slot; None: none made yet
        self._free: list[int] = []

    def put(
        self, image: bytes, *clouds: npt.NDArray[np.float32]
    ) -> tuple[int, SharedPayload] | None:
        """Copy a frame's payload (its image, its scans) into a free slot; return the slot
        and where it lies, or None when no shared memory can hold it (send the frame by
        pipe then)."""
        arrays = [np.ascontiguousarray(c, dtype=np.float32) for c in clouds]
        if not arrays or any(c.ndim != 2 for c in arrays):
            return None
        shapes = tuple((int(c.shape[0]), int(c.shape[1])) for c in arrays)
        offsets, need = _cloud_offsets(len(image), shapes)
        if not self._free:
            self._free.append(len(self._segments))
            self._segments.append(None)
        slot = self._free.pop()
        segment = self._segments[slot]
        if segment is None or segment.size < need:
            if segment is not None:
                _remove(segment)
            segment = self._segments[slot] = _create(max(MIN_SEGMENT, int(need * GROWTH)))
            if segment is None:
                self._free.append(slot)
                return None
        buf = _buffer(segment)
        buf[: len(image)] = image
        for cloud, shape, offset in zip(arrays, shapes, offsets, strict=True):
            view = np.ndarray(shape, np.float32, buffer=buf, offset=offset)
            view[...] = cloud
            del view
        del buf  # no export left, so the segment can be closed
        return slot, SharedPayload(segment.name, len(image), shapes)

    def take_back(self, slot: int, lengths: Sequence[int]) -> list[bytes]:
        """Return the byte strings of `lengths` a worker wrote into a slot (`give_back`)."""
        segment = self._segments[slot]
        assert segment is not None  # the slot carried a frame
        buf = _buffer(segment)
        parts, start = [], 0
        for n in lengths:
            parts.append(bytes(buf[start : start + n]))
            start += n
        del buf
        return parts

    def release(self, slot: int) -> None:
        """Make a slot reusable (its frame's result is back)."""
        self._free.append(slot)

    def close(self) -> None:
        """Remove every segment (after the workers are done)."""
        for segment in self._segments:
            if segment is not None:
                _remove(segment)
        self._segments.clear()
        self._free.clear()


def _create(size: int) -> SharedMemory | None:
    """Return a new segment of `size` bytes whose memory is reserved, or None."""
    try:
        stat = os.statvfs(_SHM_DIR)
    except OSError:
        stat = None  # no /dev/shm (macOS): shm_open reports its own limits
    if stat is not None and stat.f_bavail * stat.f_frsize < 2 * size:
        return None
    try:
        segment = SharedMemory(create=True, size=size)
    except OSError:
        return None
    if stat is not None:
        # Reserve the pages now: tmpfs allocates them when first written, and a write
        # it has no room for (others may fill /dev/shm meanwhile) is a SIGBUS.
        try:
            fd = os.open(os.path.join(_SHM_DIR, segment.name), os.O_RDWR)
            try:
                os.posix_fallocate(fd, 0, size)
            finally:
                os.close(fd)
        except OSError:
            _remove(segment)
            return None
    return segment


def _buffer(segment: SharedMemory) -> memoryview:
    buf = segment.buf
    assert buf is not None  # None only once closed
    return buf


def _remove(segment: SharedMemory) -> None:
    segment.close()
    with contextlib.suppress(FileNotFoundError):  # removed by someone else already
        segment.unlink()


_mapped: OrderedDict[str, SharedMemory] = OrderedDict()  # in a worker: segment name -> map


def take(payload: SharedPayload) -> tuple[bytes, list[npt.NDArray[np.float32]]]:
    """In a worker: return copies of a frame's image bytes and (N, k) scans."""
    segment = _mapped.pop(payload.segment, None) or SharedMemory(name=payload.segment)
    _mapped[payload.segment] = segment  # most recent last
    while len(_mapped) > WORKER_MAPPINGS:
        _mapped.popitem(last=False)[1].close()
    buf = _buffer(segment)
    image = bytes(buf[: payload.image_bytes])
    clouds = [
        np.ndarray(shape, np.float32, buffer=buf, offset=offset).copy()
        for shape, offset in zip(payload.cloud_shapes, payload.cloud_offsets, strict=True)
    ]
    del buf
    return image, clouds


def give_back(payload: SharedPayload, parts: Sequence[bytes]) -> tuple[int, ...] | None:
    """In a worker, after `take`: write byte strings one after another into the frame's
    slot; return their lengths, or None when they do not fit (send them by pipe then)."""
    segment = _mapped.get(payload.segment)
    lengths = tuple(len(p) for p in parts)
    if segment is None or sum(lengths) > segment.size:
        return None
    buf = _buffer(segment)
    start = 0
    for part in parts:
        buf[start : start + len(part)] = part
        start += len(part)
    del buf
    return lengths
