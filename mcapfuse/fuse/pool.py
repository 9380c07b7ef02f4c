"""The worker processes that fuse frames, and the frames in flight to them.

`FramePool` submits `FrameTask`s to a pool of processes (or fuses them in this
process with one worker) and hands the results back in submission order, at most
`2 * workers` frames in flight. A frame's image bytes and scan go to the worker
through shared memory when there is room (mcapfuse.transfer), and its serialised
messages come back the same way; otherwise through the pool's pipe.

The pool's first worker takes a second or more to start (the forkserver imports the
fusion modules first: ~1.3 s of CPU), and the pass would wait for it with a core idle:
a thread starts the workers instead, and until one has started the pool fuses the
frames in this process, as with one worker (the same bytes, whichever process fuses).
"""

from __future__ import annotations

import itertools
import multiprocessing
import os
import threading
from collections import deque
from collections.abc import Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass, replace
from typing import Any, Generic, TypeVar

import numpy as np

from ..errors import McapfuseError
from ..fusion.frame import FrameResult, FrameTask, fuse_frame
from ..memory import TRIM_EVERY, keep_freed_memory, release_free_memory
from ..transfer import PayloadSlots, SharedPayload, give_back, take
from ..types import PointCloud

__all__ = ["FramePool"]

TagT = TypeVar("TagT")


def _init_worker() -> None:
    import cv2
    from threadpoolctl import threadpool_limits

    # One process per core already: OpenCV or BLAS threads would only oversubscribe.
    cv2.setNumThreads(1)
    threadpool_limits(1)
    keep_freed_memory()
    _exit_with_parent()


def _exit_with_parent() -> None:
    """End this worker when the main process ends, however it ends (kill -9, the OOM
    killer): the pool's queues would keep it waiting for work forever, and with it the
    shared-memory slots, which the resource tracker removes once the workers are gone."""
    parent = multiprocessing.parent_process()
    if parent is None:  # pragma: no cover - always set in a pool's worker
        return

    def watch() -> None:
        parent.join()  # returns when the parent's end of its sentinel pipe closes
        os._exit(1)

    threading.Thread(target=watch, name="watch-parent", daemon=True).start()


_frames_done = itertools.count(1)  # in this process


def _started() -> None:
    """Do nothing, in a worker: the task that tells the pool a worker has started."""


def _fuse_or_skip(task: FrameTask) -> FrameResult | str:
    """Run fuse_frame; return the reason instead when the frame's data is bad.

    Every TRIM_EVERY frames this process gives its freed memory back (see
    mcapfuse.memory), whether it is a worker or the main process fusing in place.
    """
    try:
        return fuse_frame(task)
    except McapfuseError as err:
        return str(err)
    finally:
        if next(_frames_done) % TRIM_EVERY == 0:
            release_free_memory()


@dataclass(frozen=True)
class _SharedResult:
    """A FrameResult whose serialised messages (of these lengths) are in its slot."""

    result: FrameResult
    lengths: tuple[int, ...]


def _fuse_shared(
    task: FrameTask, payload: SharedPayload, scans: tuple[PointCloud, ...]
) -> FrameResult | _SharedResult | str:
    """In a worker: fill in a task's image bytes and the points of its `scans` (all sent
    empty) from shared memory, fuse, and put the serialised messages back there when they
    fit."""
    data, clouds = take(payload)
    lidars = []
    for lidar, scan, cloud in zip(task.scans, scans, clouds, strict=True):
        full = replace(scan, data=cloud)
        lidars.append(
            replace(lidar, xyz=full.xyz, intensity=full.field("intensity"), ring=full.field("ring"))
        )
    image = replace(task.image, data=data)
    result = _fuse_or_skip(replace(task, image=image, scans=tuple(lidars)))
    if isinstance(result, str):
        return result
    lengths = give_back(payload, [result.overlay, result.depth, result.panel, result.points])
    if lengths is None:
        return result
    bare = replace(result, overlay=b"", depth=b"", panel=b"", points=b"")
    return _SharedResult(bare, lengths)


_NO_POINTS = np.zeros((0, 3), np.float32)  # what a task sent through shared memory holds


class FramePool(Generic[TagT]):
    """Frames being fused, each with a tag (what the pass needs back with its result).

    With `workers` > 1 a forkserver process pool fuses them (once a worker has started;
    the frames before, this process fuses); with 1, `submit` fuses in this process.
    `close` shuts the pool down and removes the shared memory.
    """

    def __init__(self, workers: int) -> None:
        self.pool: ProcessPoolExecutor | None = None
        self.slots = PayloadSlots()
        self.window = 2 * workers
        # Frames submitted, in order: the tag, its job, its shared-memory slot if any.
        self.inflight: deque[tuple[TagT, Future[Any] | FrameResult | str, int | None]] = deque()
        # Set once a worker has started, or the pool could not start one (`_start_error`).
        self.started = threading.Event()
        self._start_error: BaseException | None = None
        self._starter: threading.Thread | None = None
        if workers > 1:
            ctx = multiprocessing.get_context("forkserver")
            ctx.set_forkserver_preload(["mcapfuse.fusion.frame"])
            self.pool = ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker)
            self._starter = threading.Thread(target=self._start, name="pool-start", daemon=True)
            self._starter.start()

    def _start(self) -> None:
        """Start a worker and wait until it runs a task (in a thread: see the module's
        docstring); then set `started`. Pools start their workers on the first submit,
        which waits for the forkserver's imports."""
        assert self.pool is not None
        try:
            self.pool.submit(_started).result()
        except BaseException as err:  # raised by the next submit, in the pass's thread
            self._start_error = err
        finally:
            self.started.set()

    @property
    def parallel(self) -> bool:
        """Whether frames are fused in worker processes (not in this one)."""
        return self.pool is not None

    def close(self) -> None:
        """Stop the workers (dropping frames not started) and remove the shared memory."""
        if self.pool is not None:
            self.pool.shutdown(wait=True, cancel_futures=True)
        if self._starter is not None:
            self._starter.join()
        self.slots.close()

    def submit(self, tag: TagT, task: FrameTask, scans: tuple[PointCloud, ...]) -> None:
        """Start fusing `task`, whose points are those of `scans` (one per LiDAR scan of
        the task, sent through shared memory when there is room for them and the image's
        bytes); in this process while no worker has started yet."""
        job: Future[Any] | FrameResult | str  # Future of what _fuse_shared or _fuse_or_skip return
        slot = None
        if self._start_error is not None:
            raise self._start_error
        if self.pool is None or not self.started.is_set():
            job = _fuse_or_skip(task)
        elif (shared := self.slots.put(task.image.data, *(s.data for s in scans))) is not None:
            slot, payload = shared
            bare_scans = tuple(
                replace(lidar, xyz=_NO_POINTS, intensity=None, ring=None) for lidar in task.scans
            )
            bare = replace(task, image=replace(task.image, data=b""), scans=bare_scans)
            empty = tuple(
                replace(s, data=np.zeros((0, s.data.shape[1]), np.float32), times_ns=None)
                for s in scans
            )
            job = self.pool.submit(_fuse_shared, bare, payload, empty)
        else:  # no shared memory to spare: through the pool's pipe
            job = self.pool.submit(_fuse_or_skip, task)
        self.inflight.append((tag, job, slot))

    def full(self) -> bool:
        """Whether more frames are in flight than the pool should hold."""
        return len(self.inflight) > self.window

    def tags(self) -> Iterator[TagT]:
        """Yield the tags of the frames in flight, oldest first."""
        return (tag for tag, _, _ in self.inflight)

    def results(
        self, *, block: bool, one: bool = False
    ) -> Iterator[tuple[TagT, FrameResult | str]]:
        """Yield the frames done, in submission order, with their result or the reason
        they were skipped: up to the first still running (`block`: wait for each), or
        only the oldest (`one`)."""
        while self.inflight:
            tag, job, slot = self.inflight[0]
            if isinstance(job, Future):
                if not block and not job.done():
                    return
                result = job.result()
            else:
                result = job
            self.inflight.popleft()
            if isinstance(result, _SharedResult):
                assert slot is not None
                overlay, depth, panel, points = self.slots.take_back(slot, result.lengths)
                result = replace(
                    result.result, overlay=overlay, depth=depth, panel=panel, points=points
                )
            if slot is not None:
                self.slots.release(slot)
            yield tag, result
            if one:
                return
