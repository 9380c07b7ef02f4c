"""What a Dask task runs: fuse (or convert) one recording in its worker's process.

A task fuses in its worker with `workers=1` (no process pool: Dask's worker
processes are daemonic and may not start one), so a cluster gets its parallelism
from one single-threaded Dask worker process per core. Bad input is a result (a
`Failure` with its one-line reason), not an exception: it is the same every time, so
Dask does not retry it; an exception (a bug, a full disk) is retried.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import numpy.typing as npt

from .. import __version__
from ..anomaly.features import lidar_features
from ..console import set_quiet
from ..convert import ConvertOptions, convert
from ..errors import McapfuseError
from ..fuse import FuseOptions, FuseSummary, Unscored, fuse, write_scores
from ..recording.read import open_binary, read_summary, resolve_input
from ..reference import DriveSummary, sample_indices, summarise
from ..report import CameraFrames
from ..storage import Location, location, stat
from ..train import CameraTable, camera_tables

__all__ = [
    "FLEET_RECORD",
    "ConvertJob",
    "Done",
    "Failure",
    "FuseJob",
    "Pending",
    "brief",
    "convert_recording",
    "fingerprint",
    "fuse_recording",
    "lidars_of",
    "model_digest",
    "options_digest",
    "recorded",
    "sampled_rows",
    "score_recording",
    "summaries_of",
    "tables_of",
]

# The metadata record of a fleet output: what it was made from (see `recorded`).
FLEET_RECORD = "mcapfuse.fleet"


@dataclass(frozen=True)
class FuseJob:
    """One recording to fuse into `output`; `record` is the FLEET_RECORD it gets.

    With `defer`, the pass writes `partial` without verdicts (the fleet's model is
    fitted after it) and `score_recording` finishes it.
    """

    name: str
    input: Location
    output: Location
    options: FuseOptions
    record: dict[str, str]
    defer: bool = False

    @property
    def partial(self) -> Location:
        """Return the hidden file a deferred pass writes beside the output."""
        return self.output.with_name(f".{self.output.stem}.partial.mcap")


@dataclass(frozen=True)
class ConvertJob:
    """One KITTI folder to convert into `output`."""

    name: str
    input: Path
    output: Location
    options: ConvertOptions


@dataclass(frozen=True)
class Done:
    """A recording done: frames fused (or converted), seconds it took, its warnings."""

    name: str
    frames: int
    seconds: float
    log: tuple[str, ...] = ()


@dataclass(frozen=True)
class Pending(Done):
    """A deferred pass done: `summary.unscored` is what scoring it needs."""

    summary: FuseSummary | None = None


@dataclass(frozen=True)
class Failure:
    """A recording that could not be done, with its one-line reason."""

    name: str
    error: str
    log: tuple[str, ...] = ()


@contextlib.contextmanager
def _task() -> Iterator[list[str]]:
    """Run a task's work single-threaded and quiet; collect its warnings into the list."""
    import cv2
    from threadpoolctl import threadpool_limits

    cv2.setNumThreads(1)  # one worker process per core already
    threadpool_limits(1)
    set_quiet(True)
    lines: list[str] = []
    buffer = io.StringIO()
    try:
        with contextlib.redirect_stderr(buffer):
            yield lines
    finally:
        lines.extend(line for line in buffer.getvalue().splitlines() if line.strip())


def fuse_recording(job: FuseJob) -> Done | Failure:
    """Fuse one recording (into `job.partial` when deferred); bad input is a Failure."""
    start = time.perf_counter()
    with _task() as log:
        try:
            if job.defer:
                summary = fuse(job.input, job.partial, job.options, defer_scores=True)
            else:
                summary = fuse(
                    job.input, job.output, job.options, metadata={FLEET_RECORD: job.record}
                )
        except McapfuseError as err:
            result: Done | Failure = Failure(job.name, str(err))
        else:
            frames = sum(c.fused for c in summary.cameras.values())
            seconds = time.perf_counter() - start
            if job.defer:
                result = Pending(job.name, frames, seconds, summary=summary)
            else:
                result = Done(job.name, frames, seconds)
    return replace(result, log=tuple(log))


def brief(result: Done | Failure) -> Done | Failure:
    """Return a result without a deferred pass's frames (what the client needs to know)."""
    return (
        Done(result.name, result.frames, result.seconds, result.log)
        if isinstance(result, Pending)
        else result
    )


def _deferred(result: Done) -> tuple[FuseSummary, Unscored]:
    """Return a deferred pass's summary and what scoring it needs.

    Only `fuse_recording` of a deferred job makes the results passed here: a Pending
    whose summary holds the unscored frames (fuse's `defer_scores` sets them).
    """
    summary = result.summary if isinstance(result, Pending) else None
    if summary is None or summary.unscored is None:
        raise TypeError(f"recording {result.name}: not the result of a deferred fuse pass")
    return summary, summary.unscored


def _cameras(result: Done) -> list[CameraFrames]:
    """Return a deferred pass's frames by camera, as `train` reads a fused file's."""
    _, unscored = _deferred(result)
    return [
        CameraFrames(camera, sorted((f.row for f in frames), key=lambda r: r["frame_index"]))
        for camera, frames in sorted(unscored.frames.items())
    ]


def lidars_of(result: Done | Failure) -> list[str] | Failure:
    """Return the per-LiDAR features of a deferred pass's frames (none with one LiDAR;
    `lidar_features`): what the client joins over the references before the tables."""
    if isinstance(result, Failure):
        return result
    return list(lidar_features([r for c in _cameras(result) for r in c.metrics]))


def tables_of(
    result: Done | Failure, feature_set: str, lidars: tuple[str, ...] = ()
) -> list[CameraTable] | Failure:
    """Return the feature tables of a deferred pass's frames, as `train` reads them:
    the features of `feature_set`, then the per-LiDAR features `lidars`."""
    if isinstance(result, Failure):
        return result
    return camera_tables(result.name, _cameras(result), feature_set, lidars)


def summaries_of(tables: list[CameraTable] | Failure) -> list[DriveSummary] | Failure:
    """Return what a recording's feature tables give their normals' centre and scale
    (a few hundred rows a camera: what the client gathers first)."""
    if isinstance(tables, Failure):
        return tables
    return [summarise(t.recording, t.camera, t.table) for t in tables if len(t.table)]


def sampled_rows(
    tables: list[CameraTable] | Failure, counts: list[int]
) -> list[npt.NDArray[np.float64]] | Failure:
    """Return the rows of a recording's non-empty tables its normals' forests are fitted
    on: counts[i] of table i, evenly spaced (`sample_indices`), as `fit_reference` picks."""
    if isinstance(tables, Failure):
        return tables
    used = [t for t in tables if len(t.table)]
    return [t.table[sample_indices(len(t.table), n)] for t, n in zip(used, counts, strict=True)]


def score_recording(result: Done | Failure, job: FuseJob) -> Done | Failure:
    """Write a deferred pass's output with the verdicts of `job.options.model`."""
    if isinstance(result, Failure):
        return result
    summary, unscored = _deferred(result)
    start = time.perf_counter()
    with _task() as log:
        if not job.partial.exists() and recorded(job.output) == job.record:
            return Done(job.name, 0, 0.0)  # done already: this task is a rerun of a lost one
        try:
            write_scores(
                job.partial,
                unscored,
                summary,
                job.output,
                job.options,
                metadata={FLEET_RECORD: job.record},
            )
        except McapfuseError as err:
            return Failure(job.name, str(err), tuple(log))
        job.partial.unlink(missing_ok=True)
    return Done(job.name, 0, time.perf_counter() - start, tuple(log))


def convert_recording(job: ConvertJob) -> Done | Failure:
    """Convert one KITTI folder; bad input is a Failure."""
    start = time.perf_counter()
    with _task() as log:
        try:
            summary = convert(job.input, job.output, job.options)
        except McapfuseError as err:
            return Failure(job.name, str(err), tuple(log))
    return Done(job.name, summary.frames, time.perf_counter() - start, tuple(log))


def fingerprint(recording: Location) -> dict[str, str]:
    """Return what identifies a recording's MCAP file: its path (URL), size and change
    time, and an object's ETag."""
    path = resolve_input(recording)
    st = stat(path)
    record = {"input": str(path.resolve()), "size": str(st.size), "mtime_ns": str(st.mtime_ns)}
    return record if isinstance(path, Path) else {**record, "etag": st.etag}


def options_digest(options: FuseOptions) -> str:
    """Return a digest of the options that change a fused file (and of this version)."""
    opts = asdict(replace(options, workers=None, force=False, model=None))
    text = json.dumps({"version": __version__, "options": opts}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def model_digest(path: Location) -> str:
    """Return a digest of a model file's bytes."""
    return hashlib.sha256(location(path).read_bytes()).hexdigest()[:16]


def recorded(output: Location, name: str = FLEET_RECORD) -> dict[str, str] | None:
    """Return the `name` metadata record of a complete MCAP file, or None (no such
    record, no file, or a file cut short)."""
    if not output.is_file():
        return None
    try:
        from mcap.reader import make_reader

        with open_binary(output) as f:
            read_summary(f, output)
            for record in make_reader(f).iter_metadata():
                if record.name == name:
                    return dict(record.metadata)
    except Exception:  # unreadable: not done, whatever the reason
        return None
    return None
