"""The anomaly verdicts of a fused pass: fit (or apply) a model per camera, write them.

A pass reads its input once, so the verdicts are written after the frames, each at its
frame's own log time (indexed readers return them in log-time order). `write_scores`
finishes a pass run with its scores deferred (fleet: the model is fitted on every
recording's frames first).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np
from foxglove_schemas_protobuf.Log_pb2 import Log

from ..anomaly import (
    FEATURE_SETS,
    CameraModels,
    Scores,
    check_features,
    feature_table,
    fit_model,
    lidar_feature,
    load_model,
    lost_lidars,
    with_lidars,
)
from ..console import warn
from ..errors import UsageError
from ..messages import AnomalyScore, FusionMetrics
from ..recording.build import timestamp
from ..recording.read import open_binary, read_summary
from ..recording.sink import Sink
from ..recording.writer import McapOutput, check_output
from ..report import CameraFrames, message_fields, summarise
from ..storage import Location
from .contract import EVENTS_TOPIC, ZSTD_LEVEL, output_topics
from .results import CameraSummary, FusedFrame, FuseOptions, FuseSummary, Unscored

__all__ = [
    "MIN_DRIVE_FRAMES",
    "MIN_FRAMES_TO_FIT",
    "load_checked",
    "run_records",
    "score_anomalies",
    "summary_tables",
    "write_scores",
]

# Fewer frames than this give an Isolation Forest nothing to learn "normal" from.
MIN_FRAMES_TO_FIT = 8
# Fewer frames of a camera than this, scored by a model, have no median a frame unlike
# the others stands out from (of 2, both lie equally far from theirs).
MIN_DRIVE_FRAMES = 3


def load_checked(path: Location, cameras: Sequence[str], *, strict: bool = False) -> CameraModels:
    """Load a model file; check that it has a normal for each of `cameras` and that the
    fused metrics have its features (ModelError otherwise)."""
    model = load_model(path, strict=strict)
    check_features(model, list(FusionMetrics.DESCRIPTOR.fields_by_name), path)
    for camera in cameras:
        model.normal(camera, path)
    return model


def score_anomalies(
    writer: Sink,
    unscored: Unscored,
    options: FuseOptions,
    model: CameraModels | None,
    summary: dict[str, CameraSummary],
) -> dict[str, list[dict[str, Any]]]:
    """Fit (or apply) the anomaly model per camera and write its verdict on each frame;
    count each camera's anomalies in `summary` and return its verdict rows.

    With a model, each camera's frames are scored by the model's normal of that camera,
    measured from their own median (`AnomalyModel.score_drive`). The pass reads its
    input once, so the verdicts are written after the frames, at each frame's own log
    time; indexed readers return them in log-time order.
    """
    o = options
    scored: dict[str, list[dict[str, Any]]] = {}
    for camera, frames in unscored.frames.items():
        if not frames:
            continue
        if model is None and len(frames) < MIN_FRAMES_TO_FIT:
            warn(
                f"camera {camera}: {len(frames)} frames are too few to fit an anomaly model "
                f"(at least {MIN_FRAMES_TO_FIT}); no anomaly scores (see --model)"
            )
            continue
        rows = [f.row for f in frames]
        features = (
            model.features if model is not None else with_lidars(FEATURE_SETS[o.features], rows)
        )
        table = feature_table(rows, features)
        if model is None:
            fitted = fit_model(
                table,
                feature_set=o.features,
                features=features,
                seed=o.seed,
                contamination=o.contamination,
                deviation_threshold=o.deviation,
            )
            scores, normal = fitted.score(table), ""
        else:
            assert o.model is not None
            fitted = model.normal(camera, o.model)
            scores, normal = fitted.score_drive(table), camera
            if len(frames) < MIN_DRIVE_FRAMES:
                warn(
                    f"camera {camera}: {len(frames)} frames: each is judged against the "
                    f"median of only {len(frames)} (at least {MIN_DRIVE_FRAMES} tell a "
                    "frame unlike the others apart)"
                )
        name = o.model.name if o.model is not None else "self"
        own = np.median(table, axis=0)
        drive_reasons = scores.drive_reasons(features, own)
        topic = output_topics(camera)["anomaly"]
        for i, f in enumerate(frames):
            stamp = timestamp(f.row["timestamp_ns"])
            frame_index = f.row["frame_index"]
            lost = lost_lidars(f.row)
            anomalous = bool(scores.is_anomaly[i]) or bool(lost)
            reasons = _reasons(scores, i, features, table, lost) if anomalous else []
            verdict = AnomalyScore(
                timestamp=stamp,
                frame_index=frame_index,
                camera_topic=unscored.image_topics[camera],
                score=float(scores.score[i]),
                is_anomaly=anomalous,
                threshold=scores.threshold,
                feature_set=fitted.feature_set,
                model=name,
                reasons=reasons,
                deviation=float(scores.deviation[i]),
                deviation_threshold=scores.deviation_threshold,
                rule=scores.rule,
                normal=normal,
                drive_deviation=scores.drive_deviation,
                drive_reasons=drive_reasons,
                drive_frames=scores.drive_frames,
                lost_lidars=lost,
            )
            writer.write(topic, verdict, f.key[0])
            scored.setdefault(camera, []).append(message_fields(verdict))
            if anomalous:
                summary[camera].anomalies += 1
                text = (
                    f"{camera} frame {frame_index}: anomalous, {_why(scores, i, features, lost)}; "
                    f"furthest from normal: {', '.join(reasons)}"
                )
                writer.write(
                    EVENTS_TOPIC,
                    Log(
                        timestamp=stamp,
                        level=Log.WARNING,
                        message=text,
                        name="mcapfuse.anomaly",
                    ),
                    f.key[0],
                )
    return scored


def _reasons(
    scores: Scores,
    i: int,
    features: tuple[str, ...],
    table: Any,
    lost: list[str],
    top: int = 3,
) -> list[str]:
    """Return the reasons of anomalous frame i: each LiDAR lost from it first (its point
    count, as a feature where the model has it), then the features furthest from normal
    (`top` in all, at least one per lost LiDAR)."""
    out = []
    for topic in lost:
        name = lidar_feature(topic, "n_total")
        if name in features:
            out.append(scores.reason(i, features.index(name), features, table))
        else:
            out.append(f"lidar {topic} n_total=0 (no points)")
    for reason in scores.reasons(i, features, table, top=top):
        if len(out) < top and reason not in out:
            out.append(reason)
    return out


def _why(scores: Scores, i: int, features: tuple[str, ...], lost: list[str]) -> str:
    """Return why frame i is anomalous under its rule, for its Log message."""
    if lost:
        return f"no points from {', '.join(f'lidar {t}' for t in lost)}"
    if scores.rule == "deviation":
        worst = features[int(np.argmax(np.abs(scores.z[i])))]
        return (
            f"{worst} {scores.deviation[i]:.1f} robust standard deviations from normal "
            f"(> {scores.deviation_threshold:g})"
        )
    return f"score {scores.score[i]:.3f} > {scores.threshold:.3f} (fixed share)"


def write_scores(
    partial: Location,
    unscored: Unscored,
    summary: FuseSummary,
    out: Location,
    options: FuseOptions,
    *,
    metadata: dict[str, dict[str, str]] | None = None,
) -> FuseSummary:
    """Finish a pass run with `fuse(..., defer_scores=True)` into `partial`: write `out`,
    the partial file's records as they are (copied, not decoded) then the verdicts of
    `options.model` and the summary records, which is what a pass with the model gives
    message for message. `metadata` records are added last. `partial` is left as it is.
    """
    if options.model is None:
        raise UsageError("scoring a deferred pass needs a model file")
    cameras = [camera for camera, frames in unscored.frames.items() if frames]
    model = load_checked(options.model, cameras, strict=options.strict)
    check_output(out, force=options.force, inputs=(partial,))
    cams = {name: replace(c, anomalies=0) for name, c in summary.cameras.items()}
    with open_binary(partial) as f:
        records = read_summary(f, partial)
    with McapOutput(out, compression=options.compression, zstd_level=ZSTD_LEVEL) as writer:
        writer.copy_recording(partial, records)
        scored = score_anomalies(writer, unscored, options, model, cams)
        tables = {**summary_tables(unscored.frames, scored), **unscored.lidars}
        for name, record in run_records(tables, unscored.run, metadata).items():
            writer.metadata(name, record)
    return replace(summary, output=out, cameras=cams, tables=tables, unscored=None)


def run_records(
    tables: dict[str, Any],
    run: dict[str, str],
    metadata: dict[str, dict[str, str]] | None,
) -> dict[str, dict[str, str]]:
    """Return the metadata records a fused file ends with, in order: the summary
    (`tables`), the run, then those of `metadata`."""
    summary = {k: json.dumps(v, sort_keys=True) for k, v in tables.items()}
    return {"mcapfuse.summary": summary, "mcapfuse.run": run, **(metadata or {})}


def summary_tables(
    fused: dict[str, list[FusedFrame]], scored: dict[str, list[dict[str, Any]]]
) -> dict[str, Any]:
    """Return Tables 2 and 3 per camera from the rows just written."""
    cams = [
        CameraFrames(camera, [f.row for f in frames], scored.get(camera, []))
        for camera, frames in fused.items()
    ]
    return summarise(cams)
