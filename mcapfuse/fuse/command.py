"""`mcapfuse fuse`: the command, a `FusePass` (fuse.fusepass) on the streaming engine.

`fuse` opens the input (mcapfuse.recording.pipeline), chooses the channels (discover),
declares the fused channels on the sink, runs the pass, scores the frames (fuse.scoring)
and ends the file with the summary and run records. The full copy of the input is the
writer's: the input's chunks as they are (or, for an input without a summary's
statistics or with a live sink beside the file, every message through the pass's
ordered output); `--sidecar` writes the fused channels alone.
"""

from __future__ import annotations

import json
from dataclasses import asdict, replace
from typing import Any

from foxglove_schemas_protobuf.Log_pb2 import Log
from mcap.summary import Summary

from .. import __version__
from ..anomaly import import_in_background
from ..console import warn
from ..errors import RecordingError, UsageError
from ..memory import keep_freed_memory
from ..recording.discover import Discovery, discover
from ..recording.pipeline import finish_output, open_output, open_recording, run
from ..recording.read import open_binary, read_summary, resolve_input
from ..recording.sink import Sink, Tee
from ..recording.window import (
    TimeWindow,
    WindowRead,
    is_latched,
    messages_before,
    resolve_window,
)
from ..storage import Location, location
from .contract import EVENTS_TOPIC, OUTPUT_TYPES, ZSTD_LEVEL, output_topics
from .fusepass import FusePass
from .results import FuseOptions, FuseSummary
from .scoring import run_records, summary_tables

__all__ = ["fuse", "list_channels"]


def list_channels(path: Location, options: FuseOptions = FuseOptions()) -> str:
    """Return what `fuse --list` prints: the channels and how they were matched."""
    path = resolve_input(path)
    with open_binary(path) as f:
        return _discover(read_summary(f, path), path, options).describe()


def _discover(summary: Summary, path: Location, options: FuseOptions) -> Discovery:
    return discover(
        summary,
        lidars=list(options.lidars) if options.lidars else None,
        cameras=list(options.cameras) if options.cameras else None,
        calibration=options.calibration,
        path=str(path),
    )


def fuse(
    input_path: Location | str,
    out: Location | str,
    options: FuseOptions = FuseOptions(),
    *,
    sink: Sink | None = None,
    defer_scores: bool = False,
    metadata: dict[str, dict[str, str]] | None = None,
) -> FuseSummary:
    """Fuse a recording into `out` (full copy, or only the new channels with sidecar).

    With `defer_scores`, `out` gets neither verdicts nor summary records and the
    returned summary's `unscored` says what `write_scores` needs to finish it with the
    model `options.model` names (not read now). `metadata` records are added last (by
    `write_scores`, with deferred scores).
    `sink` (such as a LiveSink) gets every message `out` does, as it is written, the fused
    channels declared first; the input is then copied message by message, not as chunks.
    Raises McapfuseError subclasses on bad input; nothing is written then. Tunes this
    process's allocator (glibc) for the pass, see `mcapfuse.memory.keep_freed_memory`.
    """
    out = location(out)
    with open_recording(input_path, out, force=options.force) as rec:
        keep_freed_memory()  # this process's allocator, for the pass (see mcapfuse.memory)
        disc = _discover(rec.summary, rec.path, options)
        for note in disc.notes:
            warn(note)
        _check_not_fused(rec.path, disc, options)
        _check_topics(rec.path, rec.summary, options.topics)
        window = resolve_window(rec.summary, rec.path, options.start, options.end)
        # A full copy takes the input's chunks as they are when its summary counts its
        # messages and it is copied whole; otherwise (no statistics, another sink to feed,
        # a window or some topics) message by message.
        verbatim = (
            not options.sidecar
            and sink is None
            and rec.summary.statistics is not None
            and not options.cut
        )
        copy_messages = not options.sidecar and not verbatim
        with open_output(
            rec, out, compression=options.compression, zstd_level=ZSTD_LEVEL, verbatim=verbatim
        ) as writer:
            if copy_messages and options.cut:  # each input channel, with messages or not
                writer.declare_channels(rec.summary, options.topics)
            out_sink: Sink = writer if sink is None else Tee(writer, sink)
            _declare(out_sink, disc, options)
            fuser = FusePass(
                disc,
                options,
                out_sink,
                copy_messages=copy_messages,
                load_model=not defer_scores,
                window=window,
            )
            if window is not None:  # frame indexes count on from the images before it
                for cam in disc.cameras:
                    fuser.frame_counter[cam.name] = messages_before(
                        rec.file, rec.path, rec.summary, cam.image_topic, window.start_ns
                    )
            if fuser.frames.parallel:
                # The main process mostly waits for the workers: it has time for the
                # anomaly model's import now (with no pool, the import would slow the
                # fusion in this process by as much as it saves).
                import_in_background()
            run(rec, fuser, desc="fuse", window=_window_read(rec.summary, disc, options, window))
            if not defer_scores:
                fuser.score_anomalies()
            if not any(c.fused for c in fuser.summary.values()):
                raise RecordingError(_nothing_fused(rec.path, disc, fuser))
            run_record = _run_metadata(rec.path, options, disc)
            tables: dict[str, Any] = {}
            records: dict[str, dict[str, str]] = {}
            if not defer_scores:  # else write_scores writes the records, in the same order
                tables = summary_tables(fuser.fused, fuser.scored)
                tables.update(fuser.deskew.records(disc.lidar_topics))
                records = run_records(tables, run_record, metadata)
            finish_output(writer, rec, records, copy_records=copy_messages)
    _warn_about(rec.path, fuser, options)
    unscored = fuser.unscored(run_record) if defer_scores else None
    return FuseSummary(out, disc.lidar_topics, fuser.summary, fuser.scan_count, tables, unscored)


def _check_not_fused(path: Location, disc: Discovery, options: FuseOptions) -> None:
    """Raise unless `options.sidecar`, when the input holds fused channels already:
    fusing into a copy of a fused file would put two passes on the same channels."""
    fused = sorted(
        {c.topic for c in disc.channels}
        & {t for cam in disc.cameras for t in output_topics(cam.name).values()}
    )
    if fused and not options.sidecar:
        raise UsageError(
            f"{path} already holds fused channels ({', '.join(fused[:3])}); "
            "fuse the original recording, or write --sidecar"
        )


def _check_topics(path: Location, summary: Summary, topics: tuple[str, ...] | None) -> None:
    """Refuse a `--topics` name the input has no channel of (UsageError)."""
    present = {c.topic for c in summary.channels.values()}
    missing = [t for t in topics or () if t not in present]
    if missing:
        raise UsageError(
            f"{path} has no topic {', '.join(missing)} (--topics); it has "
            f"{', '.join(sorted(present))}"
        )


def _window_read(
    summary: Summary, disc: Discovery, options: FuseOptions, window: TimeWindow | None
) -> WindowRead | None:
    """Return how the pass reads `window` (None: the whole recording): the calibrations
    and latched channels in force at its start (not the fused images and scans), the
    transforms per child frame, every LiDAR's scans within max_sync_ms outside it."""
    if window is None:
        return None
    sensors = {*disc.lidar_topics, *(c.image_topic for c in disc.cameras)}
    latched = {c.topic for c in disc.channels if c.kind == "calibration"}
    latched |= {c.topic for c in summary.channels.values() if is_latched(c)}
    transforms = frozenset(disc.transform_topics)
    return WindowRead(
        window,
        latched=frozenset(latched - transforms - sensors),
        transforms=transforms,
        margin=frozenset(disc.lidar_topics),
        margin_ns=int(options.max_sync_ms * 1e6),
    )


def _declare(sink: Sink, disc: Discovery, options: FuseOptions) -> None:
    """Declare the fused channels now, so live clients subscribe before the data."""
    kinds = (*options.render.views, "metrics", "anomaly")
    if disc.box_topics:
        kinds = (*kinds, "boxes", "objects")
    for cam in disc.cameras:
        for key in kinds:
            sink.declare(output_topics(cam.name)[key], OUTPUT_TYPES[key])
    sink.declare(EVENTS_TOPIC, Log)


def _warn_about(path: Location, fuser: FusePass, options: FuseOptions) -> None:
    """Warn about the messages left out and the frames not fused, per camera."""
    for topic, n in fuser.bad_messages.items():
        warn(f"{path}: {n} malformed messages on {topic} left out ({fuser.bad_reasons[topic]})")
    for line in fuser.boxes.warnings():
        warn(f"{path}: {line}")
    for topic, note in fuser.deskew.notes.items():
        warn(f"{path}: {topic}: {note}")
    for c in fuser.summary.values():
        if c.unpaired:
            near = (
                ""
                if c.nearest_unpaired_ms is None
                else f" (nearest scan {c.nearest_unpaired_ms:+.1f} ms)"
            )
            warn(
                f"camera {c.name}: {c.unpaired} of {c.images} images had no scan within "
                f"{options.max_sync_ms:g} ms{near}"
            )
        if c.clock_off:
            warn(f"camera {c.name}: {c.clock_off} of {c.images} images {_clock_off(options)}")
        if c.skipped:
            warn(f"camera {c.name}: {c.skipped} frames skipped: {'; '.join(c.skip_reasons)}")
        for topic, n in c.lidar_missing.items():
            warn(
                f"camera {c.name}: {n} of {c.fused} fused frames without LiDAR {topic} "
                f"({c.lidar_reasons[topic]})"
            )


def _clock_off(options: FuseOptions) -> str:
    return (
        f"stamped more than {options.max_sync_ms:g} ms after they were logged, not paired "
        "(is the camera's clock off?)"
    )


def _nothing_fused(path: Location, disc: Discovery, fuser: FusePass) -> str:
    parts = []
    for c in fuser.summary.values():
        why = []
        if c.unpaired:
            near = (
                ""
                if c.nearest_unpaired_ms is None
                else f", nearest {c.nearest_unpaired_ms:+.1f} ms"
            )
            why.append(f"{c.unpaired} without a scan within {fuser.options.max_sync_ms:g} ms{near}")
        if c.clock_off:
            why.append(f"{c.clock_off} {_clock_off(fuser.options)}")
        if c.skipped:
            why.append(f"{c.skipped} skipped ({c.skip_reasons[0]})")
        parts.append(f"{c.image_topic}: {c.images} images" + (f", {', '.join(why)}" if why else ""))
    bad = "".join(
        f"; {n} malformed on {t}: {fuser.bad_reasons[t]}"
        for t, n in fuser.bad_messages.items()
        if t not in fuser.image_topics  # those are among the skipped frames already
    )
    return (
        f"{path}: no frame could be fused ({fuser.scan_count} scans on "
        f"{', '.join(disc.lidar_topics)}; " + "; ".join(parts) + bad + ")"
    )


def _run_metadata(path: Location, options: FuseOptions, disc: Discovery) -> dict[str, str]:
    opts = asdict(replace(options, workers=None, force=False))
    opts["model"] = options.model.name if options.model is not None else None
    return {
        "command": "fuse",
        "version": __version__,
        "input": path.name,
        "lidar_topic": disc.lidar_label,
        "cameras": json.dumps({c.name: c.image_topic for c in disc.cameras}),
        "options": json.dumps(opts, sort_keys=True),
    }
