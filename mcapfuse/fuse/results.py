"""The options of `mcapfuse fuse` and what a pass reports: per camera, per frame, per run."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

from ..anomaly import DEFAULT_CONTAMINATION, DEFAULT_DEVIATION, FEATURE_SETS
from ..errors import UsageError
from ..fusion.frame import RenderOptions
from ..fusion.motion import DESKEW_MODES
from ..recording.window import check_time
from ..recording.writer import COMPRESSIONS, Compression
from ..storage import Location, Url
from ..validate import (
    check_anomaly,
    check_choice,
    check_flag,
    check_optional_int,
    check_positive,
    check_text,
    check_topics,
    fail,
)

__all__ = ["CameraSummary", "FuseOptions", "FuseSummary", "FusedFrame", "Unscored"]


@dataclass(frozen=True, kw_only=True)
class FuseOptions:
    """Options of `mcapfuse fuse`."""

    lidars: tuple[str, ...] | None = None
    cameras: tuple[str, ...] | None = None
    calibration: str | None = None
    max_sync_ms: float = 50.0
    workers: int | None = None
    sidecar: bool = False
    render: RenderOptions = field(default_factory=RenderOptions)
    compression: Compression = "zstd"
    force: bool = False
    features: str = "all"
    seed: int = 0
    contamination: float | str | None = DEFAULT_CONTAMINATION
    deviation: float = DEFAULT_DEVIATION
    model: Location | None = None
    strict: bool = False
    # The window of log time fused and copied (see mcapfuse.recording.window): RFC 3339
    # times, or seconds from the recording's first message; None: from the first, to the last.
    start: str | float | None = None
    end: str | float | None = None
    # The input topics the full copy keeps (None: all); the fused ones are chosen by
    # lidar and cameras, whether they are kept or not.
    topics: tuple[str, ...] | None = None
    deskew: str = "auto"

    def __post_init__(self) -> None:
        """Refuse a bad value (UsageError naming the option) before any file is opened."""
        check_topics("--lidar (lidars)", self.lidars)
        check_text("--calibration", self.calibration)
        check_topics("--camera (cameras)", self.cameras)
        check_positive("--max-sync-ms", self.max_sync_ms)
        check_optional_int("--workers", self.workers, 1)
        if not isinstance(self.render, RenderOptions):
            fail("render", "a RenderOptions", self.render)
        check_choice("--compression", self.compression, COMPRESSIONS)
        check_flag("--force", self.force)
        check_choice("--features", self.features, FEATURE_SETS)
        check_choice("--deskew", self.deskew, DESKEW_MODES)
        check_anomaly(seed=self.seed, contamination=self.contamination, deviation=self.deviation)
        if self.model is not None and not isinstance(self.model, str | os.PathLike | Url):
            fail("--model", "None or the path of a model file", self.model)
        check_time("--start", self.start)
        check_time("--end", self.end)
        check_topics("--topics", self.topics)
        if self.topics is not None and self.sidecar:
            raise UsageError("--topics chooses what the full copy keeps; --sidecar has no copy")

    @property
    def cut(self) -> bool:
        """Whether the copy is a part of the input (a window or some topics), not all of it."""
        return self.start is not None or self.end is not None or self.topics is not None


@dataclass
class CameraSummary:
    """How one camera's frames went."""

    name: str
    image_topic: str
    images: int = 0
    fused: int = 0
    unpaired: int = 0
    skipped: int = 0
    nearest_unpaired_ms: float | None = None
    clock_off: int = 0  # images stamped after they were logged (by more than max_sync)
    skip_reasons: list[str] = field(default_factory=list)
    anomalies: int = 0
    # With several LiDARs: the frames fused without a LiDAR, by topic, and why (the
    # first reason of each: no scan within max_sync, no transform to the camera).
    lidar_missing: dict[str, int] = field(default_factory=dict)
    lidar_reasons: dict[str, str] = field(default_factory=dict)

    def lidar_missed(self, topic: str, reason: str) -> None:
        """Count a frame fused without LiDAR `topic`, for `reason`."""
        self.lidar_missing[topic] = self.lidar_missing.get(topic, 0) + 1
        self.lidar_reasons.setdefault(topic, reason)


@dataclass
class FusedFrame:
    """What the anomaly step needs of a fused frame, kept for the whole pass (small)."""

    key: tuple[int, int]
    row: dict[str, Any]  # the metrics message's fields, as `mcapfuse report` reads them


@dataclass
class Unscored:
    """What `write_scores` needs to finish a pass run with `fuse(defer_scores=True)`.

    `frames` are each camera's fused frames in order, `image_topics` each camera's
    image topic, `run` the mcapfuse.run record the finished file gets, `lidars` the
    summary record's entry of each LiDAR (by topic: its de-skew). Picklable, so the pass
    and the scoring may run in different processes.
    """

    frames: dict[str, list[FusedFrame]]
    image_topics: dict[str, str]
    run: dict[str, str]
    lidars: dict[str, Any] = field(default_factory=dict)


@dataclass
class FuseSummary:
    """What a fuse pass did; `tables` is the mcapfuse.summary record (Tables 2 and 3 by
    camera name, each LiDAR's entry by its topic).

    `unscored` is set by a pass with deferred scores (and `tables` is empty then).
    """

    output: Location
    lidar_topics: tuple[str, ...]
    cameras: dict[str, CameraSummary]
    scans: int = 0
    tables: dict[str, Any] = field(default_factory=dict)
    unscored: Unscored | None = None
