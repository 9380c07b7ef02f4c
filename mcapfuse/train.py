"""`mcapfuse train`: fit an anomaly model on the metrics of clean fused recordings."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from .anomaly import (
    DEFAULT_CONTAMINATION,
    DEFAULT_DEVIATION,
    FEATURE_SETS,
    AnomalyModel,
    CameraModels,
    feature_table,
    fit_model,
    lidar_features,
    save_model,
)
from .console import warn
from .errors import UsageError
from .recording.writer import check_output
from .reference import DriveSummary, allocate, pooled, sample_indices, summarise
from .report import CameraFrames, read_fused
from .storage import Location, Url, location
from .validate import check_anomaly, check_choice, check_flag, fail

__all__ = [
    "CameraTable",
    "TrainOptions",
    "camera_tables",
    "fit_reference",
    "fit_sampled",
    "sample_counts",
    "train",
]


@dataclass(frozen=True, kw_only=True)
class TrainOptions:
    """Options of `mcapfuse train`: the feature set, the Isolation Forest's seed, the
    rule (flag beyond `deviation` robust SDs, or a fixed share `contamination`), and
    whether an existing model file is overwritten."""

    features: str = "all"
    seed: int = 0
    contamination: float | str | None = DEFAULT_CONTAMINATION
    deviation: float = DEFAULT_DEVIATION
    force: bool = False

    def __post_init__(self) -> None:
        """Refuse a bad value (UsageError naming the option) before any file is opened."""
        check_choice("--features", self.features, FEATURE_SETS)
        check_flag("--force", self.force)
        check_anomaly(seed=self.seed, contamination=self.contamination, deviation=self.deviation)


@dataclass(frozen=True)
class CameraTable:
    """The feature table of one fused camera of one recording (rows: frames in order)."""

    recording: str
    camera: str
    table: npt.NDArray[np.float64]


def camera_tables(
    recording: str,
    cameras: Sequence[CameraFrames],
    feature_set: str,
    lidars: Sequence[str] = (),
) -> list[CameraTable]:
    """Return the feature tables of a recording's fused cameras (as `read_fused` gives them):
    the features of `feature_set`, then the per-LiDAR features `lidars` (see
    `anomaly.lidar_features`).

    Frame-to-frame features are taken within each camera, so no change is computed
    across two cameras or two drives.
    """
    features = (*FEATURE_SETS[feature_set], *lidars)
    return [
        CameraTable(recording, cam.camera, feature_table(cam.metrics, features))
        for cam in cameras
        if cam.metrics
    ]


def fit_reference(
    tables: Sequence[CameraTable],
    *,
    feature_set: str = "all",
    seed: int = 0,
    contamination: float | str | None = DEFAULT_CONTAMINATION,
    deviation: float = DEFAULT_DEVIATION,
    summary: dict[str, Any] | None = None,
    lidars: Sequence[str] = (),
) -> CameraModels:
    """Fit one normal per camera name on the frames of its tables (what `train` writes);
    `lidars` are the per-LiDAR features the tables end with.

    Each table (one drive's frames of a camera) is measured from its own per-feature
    median first, so a normal is the spread of frames within their drives, whatever
    place each drive is in; `location` keeps the reference frames' own median, for the
    drive-level figure. `fuse --model` judges another drive's frames the same way
    (`AnomalyModel.score_drive`). The centre and scale are those of every frame, the
    forest is fitted on a bounded sample of them (`mcapfuse.reference`). `summary` is
    added to the model's training summary. Raises UsageError when a camera has fewer
    than 2 frames, or there are no frames.
    """
    used = [t for t in tables if len(t.table)]
    summaries = [summarise(t.recording, t.camera, t.table) for t in used]
    counts = sample_counts(summaries)
    rows = [t.table[sample_indices(len(t.table), n)] for t, n in zip(used, counts, strict=True)]
    return fit_sampled(
        summaries,
        rows,
        feature_set=feature_set,
        seed=seed,
        contamination=contamination,
        deviation=deviation,
        summary=summary,
        lidars=lidars,
    )


def sample_counts(summaries: Sequence[DriveSummary]) -> list[int]:
    """Return how many rows each summarised drive gives its camera's forest (`allocate`
    over the drives of each camera, in the order given)."""
    by_camera: dict[str, list[int]] = {}
    for i, s in enumerate(summaries):
        by_camera.setdefault(s.camera, []).append(i)
    counts = [0] * len(summaries)
    for indices in by_camera.values():
        for i, n in zip(indices, allocate([summaries[i].frames for i in indices]), strict=True):
            counts[i] = n
    return counts


def fit_sampled(
    summaries: Sequence[DriveSummary],
    rows: Sequence[npt.NDArray[np.float64]],
    *,
    feature_set: str = "all",
    seed: int = 0,
    contamination: float | str | None = DEFAULT_CONTAMINATION,
    deviation: float = DEFAULT_DEVIATION,
    summary: dict[str, Any] | None = None,
    lidars: Sequence[str] = (),
) -> CameraModels:
    """Fit one normal per camera from its drives' summaries and sampled rows (whose
    columns are the features of `feature_set`, then the per-LiDAR features `lidars`).

    rows[i] are the frames of drive i that `sample_counts` and `sample_indices` pick
    (not yet measured from its median). What `fit_reference` does after sampling, and
    what a fleet does with what its workers send.
    """
    features = (*FEATURE_SETS[feature_set], *lidars)
    by_camera: dict[str, list[tuple[DriveSummary, npt.NDArray[np.float64]]]] = {}
    for s, r in zip(summaries, rows, strict=True):
        by_camera.setdefault(s.camera, []).append((s, r))
    if not by_camera:
        raise UsageError("training needs at least 2 fused frames; the inputs hold 0")
    normals = {
        camera: _fit_camera(
            camera,
            group,
            feature_set=feature_set,
            features=features,
            seed=seed,
            contamination=contamination,
            deviation=deviation,
        )
        for camera, group in sorted(by_camera.items())
    }
    sources = [
        {"recording": s.recording, "camera": s.camera, "frames": s.frames} for s in summaries
    ]
    frames = sum(s.frames for s in summaries)
    return CameraModels(normals, {"frames": frames, "sources": sources, **(summary or {})})


def _fit_camera(
    camera: str,
    group: Sequence[tuple[DriveSummary, npt.NDArray[np.float64]]],
    *,
    feature_set: str,
    features: Sequence[str],
    seed: int,
    contamination: float | str | None,
    deviation: float,
) -> AnomalyModel:
    """Fit the normal of one camera on its drives' sampled rows, each measured from its
    drive's median; with every frame sampled, the centre and scale are the rows' own."""
    frames = sum(s.frames for s, _ in group)
    if frames < 2:
        raise UsageError(
            f"camera {camera}: training needs at least 2 fused frames of it; the inputs hold "
            f"{frames}"
        )
    complete = all(len(r) == s.frames for s, r in group)
    centred = np.vstack([r - s.median for s, r in group])
    if complete:
        standardise, location = None, np.median(np.vstack([r for _, r in group]), axis=0)
    else:
        center, scale, location = pooled([s for s, _ in group])
        standardise = (center, scale)
    model = fit_model(
        centred,
        feature_set=feature_set,
        features=features,
        seed=seed,
        contamination=contamination,
        deviation_threshold=deviation,
        summary={"frames": frames, "recordings": len(group)},
        standardise=standardise,
    )
    model = replace(model, location=location)
    flagged = [model.score(r - s.median).is_anomaly for s, r in group]
    # Of a sample, the share flagged stands for the drive's (exact with every frame).
    model.summary["training_anomalous_frames"] = sum(
        round(int(f.sum()) * s.frames / len(r)) for (s, r), f in zip(group, flagged, strict=True)
    )
    if model.rule == "deviation":  # a fixed share flags some frames of any reference
        _warn_unlike_sources(group, flagged, model.deviation_threshold)
    model.summary["sampled_frames"] = len(centred)
    model.summary["forest_frames"] = len(model.training)
    model.summary["threshold"] = model.score(centred[:1]).threshold
    return model


def train(
    inputs: Sequence[Location | str], out: Location | str, options: TrainOptions = TrainOptions()
) -> CameraModels:
    """Fit a normal per camera on every fused camera of every input; write them to `out`.

    Raises UsageError for no input or an existing `out` without force, RecordingError
    for an input that is not a fused file; nothing is written then.
    """
    if isinstance(inputs, str | Path | Url) or not inputs:
        fail("inputs", "a non-empty sequence of fused .mcap files", inputs)
    out = location(out)
    paths = [location(p) for p in inputs]
    check_output(out, force=options.force, inputs=tuple(paths))
    fused = [(path.name, read_fused(path).cameras) for path in paths]
    # Rigs of several LiDARs: each one's own features, the same columns for every input.
    lidars = lidar_features([r for _, cameras in fused for c in cameras for r in c.metrics])
    tables = [
        t for name, cameras in fused for t in camera_tables(name, cameras, options.features, lidars)
    ]
    model = fit_reference(
        tables,
        feature_set=options.features,
        seed=options.seed,
        contamination=options.contamination,
        deviation=options.deviation,
        lidars=lidars,
    )
    save_model(model, out)
    return model


def _warn_unlike_sources(
    group: Sequence[tuple[DriveSummary, npt.NDArray[np.float64]]],
    flagged: Sequence[npt.NDArray[np.bool_]],
    threshold: float,
) -> None:
    """Warn of each training drive of a camera most of whose (sampled) frames its
    normal flags.

    Measured from its own median, a drive has most of its frames flagged only when they
    vary far more than the other drives' (or a degraded stretch covers most of it): its
    frames would then be flagged wherever it is scored, so the user should look at it.
    """
    for (s, r), f in zip(group, flagged, strict=True):
        n = int(f.sum())
        if 2 * n > len(r):
            of = f"{len(r)}" if len(r) == s.frames else f"{len(r)} sampled of {s.frames}"
            warn(
                f"{s.recording}: {n} of {of} training frames of {s.camera} lie "
                f"more than {threshold:g} robust SDs from its drive's median: they vary far "
                "more than the other drives of this camera trained on; check the recording"
            )
