"""`mcapfuse rescore`: new verdicts for a fused file from its stored metrics, not fusing again.

A fused file holds every fused frame's metrics (/fusion/C/metrics), which are what the
anomaly step scores (fuse.scoring). Rescoring reads them back, scores them with another
model (or the recording's own fit, with the options the file was fused with) through the
same `score_anomalies`, and writes a copy of the file without its verdicts
(/fusion/C/anomaly), events (/fusion/events) and summary records (mcapfuse.summary,
mcapfuse.run and the records after it), chunks copied as they are where they hold none of
those; then the new verdicts and records. The result equals `fuse IN --model M` message
for message.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

from mcap.reader import make_reader

from ..errors import RecordingError
from ..messages import FusionMetrics
from ..recording.read import messages_in_order, open_binary, read_summary, resolve_input
from ..recording.writer import McapOutput, check_output
from ..report import lidar_entries, message_fields
from ..storage import Location, location
from .contract import EVENTS_TOPIC, ZSTD_LEVEL, output_topics
from .results import CameraSummary, FusedFrame, FuseOptions, Unscored
from .scoring import load_checked, run_records, score_anomalies, summary_tables

__all__ = ["RescoreSummary", "rescore", "rescore_in_place"]

# The records of a fused file that rescoring writes again (the run's own and those after it).
SUMMARY_RECORD = "mcapfuse.summary"
RUN_RECORD = "mcapfuse.run"


@dataclass(frozen=True)
class RescoreSummary:
    """What `rescore` wrote: per camera, its frames scored and anomalies."""

    output: Location
    frames: dict[str, int]
    anomalies: dict[str, int]


def _records(
    f: Any, path: Location
) -> tuple[dict[str, str], dict[str, dict[str, str]], int, dict[str, str]]:
    """Return a fused file's mcapfuse.run record, the records after it (a fleet's), in
    order, how many records come before its mcapfuse.summary (the input's own, which
    may hold a run record of `convert`), and that summary record; RecordingError when it
    is not a fused output."""
    f.seek(0)
    records = [(r.name, dict(r.metadata)) for r in make_reader(f).iter_metadata()]
    f.seek(0)
    runs = [i for i, (name, record) in enumerate(records) if name == RUN_RECORD]
    if not runs or records[runs[-1]][1].get("command") != "fuse" or runs[-1] == 0:
        raise RecordingError(
            f"{path} is not a fused output (no {RUN_RECORD} record of `mcapfuse fuse`); "
            "rescore reads the metrics a fuse pass stored"
        )
    at = runs[-1]
    if records[at - 1][0] != SUMMARY_RECORD:
        raise RecordingError(f"{path}: its {RUN_RECORD} record does not follow its summary")
    return records[at][1], dict(records[at + 1 :]), at - 1, records[at - 1][1]


def _options(
    run: dict[str, str], path: Location, model: Location | None, strict: bool
) -> FuseOptions:
    """Return the scoring options the file was fused with, with `model` (None: own fit)."""
    try:
        o = json.loads(run["options"])
        return FuseOptions(
            features=o["features"],
            seed=o["seed"],
            contamination=o["contamination"],
            deviation=o["deviation"],
            compression=o["compression"],
            model=model,
            strict=strict,
        )
    except (KeyError, TypeError, ValueError) as err:
        raise RecordingError(
            f"{path}: its {RUN_RECORD} record has no readable fuse options ({err})"
        ) from err


def _frames(f: Any, path: Location, cameras: dict[str, str]) -> dict[str, list[FusedFrame]]:
    """Return each camera's fused frames as its stored metrics messages say, in order."""
    topics = {output_topics(camera)["metrics"]: camera for camera in cameras}
    frames: dict[str, list[FusedFrame]] = {camera: [] for camera in cameras}
    for _, channel, message in messages_in_order(f, path, topics=sorted(topics)):
        try:
            metrics = FusionMetrics.FromString(message.data)
        except Exception as err:  # protobuf raises its DecodeError, or others
            raise RecordingError(
                f"{path}: a malformed metrics message on {channel.topic} at log time "
                f"{message.log_time} ({err})"
            ) from err
        frames[topics[channel.topic]].append(
            FusedFrame((message.log_time, 0), message_fields(metrics))
        )
    return frames


def rescore(
    fused: Location,
    out: Location,
    *,
    model: Location | None = None,
    strict: bool = False,
    force: bool = False,
) -> RescoreSummary:
    """Write `out`: the fused file `fused` with the verdicts, events and summary records of
    `model` (None: a model fitted on its own frames, as the file was fused with).

    Raises RecordingError (not a fused file), ModelError (a model without a normal of
    one of its cameras) or UsageError (an output not to be written) before anything is
    written.
    """
    path = resolve_input(location(fused))
    out = location(out)
    check_output(out, force=force, inputs=(path,))
    return _rescore(path, out, model=model, strict=strict)


def rescore_in_place(
    fused: Location, *, model: Location | None = None, strict: bool = False
) -> RescoreSummary:
    """Rescore the fused file `fused` onto itself (replaced once the new file is complete;
    see `rescore`)."""
    path = resolve_input(location(fused))
    return _rescore(path, path, model=model, strict=strict)


def _rescore(
    path: Location, out: Location, *, model: Location | None, strict: bool
) -> RescoreSummary:
    """Rescore `path` into `out` (which may be `path`: the new file replaces it)."""
    with open_binary(path) as f:
        summary = read_summary(f, path)
        run, after, kept, old = _records(f, path)
        lidars = lidar_entries(old, path)  # the pass's, kept: rescoring moves no point
        try:
            cameras: dict[str, str] = json.loads(run["cameras"])
        except ValueError as err:
            raise RecordingError(f"{path}: its {RUN_RECORD} record's cameras are not JSON") from err
        options = _options(run, path, model, strict)
        loaded = None if model is None else load_checked(model, list(cameras), strict=strict)
        frames = _frames(f, path, cameras)
    opts = json.loads(run["options"])
    opts.update(model=None if model is None else location(model).name, strict=strict)
    run = {**run, "options": json.dumps(opts, sort_keys=True)}
    cams = {camera: CameraSummary(camera, topic) for camera, topic in cameras.items()}
    drop = [EVENTS_TOPIC, *(output_topics(camera)["anomaly"] for camera in cameras)]
    with McapOutput(out, compression=options.compression, zstd_level=ZSTD_LEVEL) as writer:
        writer.copy_recording(path, summary, drop_topics=drop, keep_metadata=kept)
        unscored = Unscored(frames, cameras, run)
        scored = score_anomalies(writer, unscored, options, loaded, cams)
        tables = {**summary_tables(frames, scored), **lidars}
        for name, record in run_records(tables, run, after).items():
            writer.metadata(name, record)
    return RescoreSummary(
        out,
        {camera: len(f) for camera, f in frames.items()},
        {camera: c.anomalies for camera, c in cams.items()},
    )
