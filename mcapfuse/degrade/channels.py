"""The options of `mcapfuse degrade`, checked, and the channels a pass degrades.

`select` chooses, from the summary alone, the LiDARs (--lidar's, else every point
cloud channel), the cameras (the first given, or the one with most messages, is the
frame clock), the transforms, and each camera's calibration topic as fuse matches
them; it raises for a condition that needs a sensor the recording lacks.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

from mcap.summary import Summary

from ..errors import RecordingError, UsageError
from ..recording.decode import decoder_for, kind_of
from ..recording.discover import FUSED_PREFIX, match_calibration
from ..recording.writer import COMPRESSIONS, Compression
from ..storage import Location
from ..validate import (
    check_choice,
    check_flag,
    check_frames,
    check_int,
    check_optional_int,
    check_positive,
    check_text,
    check_topics,
    fail,
)
from .conditions import CONDITIONS, ConditionSpec, parse_condition

__all__ = [
    "Channels",
    "DegradeOptions",
    "DegradeSummary",
    "check_options",
    "select",
    "specs_of",
]


@dataclass(frozen=True, kw_only=True)
class DegradeOptions:
    """Options of `mcapfuse degrade`.

    `conditions` are ConditionSpec (or their text, "dust:0.5"); `frames` (A, B) frame
    indices of the frame clock, A included, B excluded, None for the recording's ends;
    `ramp` grows each severity linearly from 0 at A to its value at B-1; `cameras` the
    image topics to degrade (default all; the first given is the frame clock, else the
    one with most messages); `lidar` the one point cloud topic to degrade (default:
    every one);
    `workers` the threads that degrade a frame's messages (default: usable cores, at
    most 4; the output is the same for any number).
    """

    conditions: tuple[ConditionSpec | str, ...]
    frames: tuple[int | None, int | None] = (None, None)
    ramp: bool = False
    seed: int = 0
    lidar: str | None = None
    cameras: tuple[str, ...] | None = None
    max_sync_ms: float = 50.0
    workers: int | None = None
    jpeg_quality: int = 95
    compression: Compression = "zstd"
    force: bool = False

    def __post_init__(self) -> None:
        """Refuse a bad value (UsageError naming the option) before any file is opened."""
        specs_of(self)
        check_options(self)


@dataclass
class DegradeSummary:
    """What a degrade pass did."""

    output: Location
    frame_clock: str
    lidar_topics: tuple[str, ...]
    camera_topics: tuple[str, ...]
    frames: int = 0
    degraded_frames: int = 0
    changed: dict[str, int] = field(default_factory=dict)
    dropped: dict[str, int] = field(default_factory=dict)
    copied: int = 0
    unpaired_images: int = 0
    seconds: float = 0.0


def specs_of(options: DegradeOptions) -> tuple[ConditionSpec, ...]:
    expected = "a tuple of ConditionSpec or their text (dust:0.5)"
    if not isinstance(options.conditions, tuple):
        fail("--condition (conditions)", expected, options.conditions)
    for c in options.conditions:
        if not isinstance(c, str | ConditionSpec):
            fail("--condition (conditions)", expected, c)
    specs = tuple(parse_condition(c) if isinstance(c, str) else c for c in options.conditions)
    if not specs:
        raise UsageError(f"degrade needs at least one --condition (known: {', '.join(CONDITIONS)})")
    seen: set[str] = set()
    for spec in specs:
        if spec.name in seen:
            raise UsageError(f"condition {spec.name} is given twice; give it once")
        seen.add(spec.name)
    return specs


def check_options(options: DegradeOptions) -> None:
    check_frames("--frames", options.frames)
    check_int("--seed", options.seed, 0)
    check_text("--lidar", options.lidar)
    check_topics("--camera (cameras)", options.cameras)
    check_positive("--max-sync-ms", options.max_sync_ms)
    check_optional_int("--workers", options.workers, 1)
    check_int("--jpeg-quality", options.jpeg_quality, 1, 100)
    check_choice("--compression", options.compression, COMPRESSIONS)
    check_flag("--force", options.force)


@dataclass(frozen=True)
class Channels:
    """What a pass degrades: its LiDARs (in channel order; none, or one of them, at
    least) and cameras, the frame clock's topic, the transform topics, message counts."""

    lidars: tuple[str, ...]
    cameras: tuple[str, ...]
    clock: str
    transforms: tuple[str, ...]
    counts: dict[str, int]
    # Each camera's calibration topic (as fuse matches them); None: by frame_id.
    calibrations: dict[str, str | None] = field(default_factory=dict)
    # Every channel whose schema is a calibration's (decoded for the pairing).
    calibration_topics: set[str] = field(default_factory=set)


def _lidars(
    clouds: Sequence[str],
    path: Location,
    options: DegradeOptions,
    specs: Sequence[ConditionSpec],
    channels: str,
) -> tuple[str, ...]:
    """Return the LiDARs the pass degrades: --lidar's, else every point cloud channel.

    Raises RecordingError for a topic --lidar or a condition's sensor= names that is not
    a point cloud channel, UsageError for one --lidar leaves out.
    """
    named = [(options.lidar, "--lidar")] if options.lidar is not None else []
    named += [(t, f"condition {s.name}: sensor=") for s in specs for t in s.lidar_topics]
    for topic, option in named:
        if topic not in clouds:
            raise RecordingError(
                f"{path}: {option}{' ' if option.startswith('-') else ''}{topic} is not a "
                f"point cloud channel we decode (channels: {channels})"
            )
    if options.lidar is None:
        return tuple(clouds)
    for spec in specs:
        for topic in spec.lidar_topics:
            if topic != options.lidar:
                raise UsageError(
                    f"condition {spec.name}: sensor={topic} names a LiDAR --lidar "
                    f"{options.lidar} leaves out; drop --lidar to degrade several LiDARs"
                )
    return (options.lidar,)


def select(
    summary: Summary, path: Location, options: DegradeOptions, specs: Sequence[ConditionSpec]
) -> Channels:
    """Choose the LiDAR, cameras, transforms and frame clock from the summary alone."""
    stats = summary.statistics
    by_id = dict(stats.channel_message_counts) if stats is not None else {}
    kinds: dict[str, list[str]] = {}
    counts: dict[str, int] = {}
    calibration_topics: set[str] = set()
    listing = []
    for cid, ch in sorted(summary.channels.items()):
        schema = summary.schemas.get(ch.schema_id)
        name = schema.name if schema is not None else "(no schema)"
        listing.append(f"{ch.topic} ({name})")
        if kind_of(name) == "calibration":
            calibration_topics.add(ch.topic)
        counts[ch.topic] = counts.get(ch.topic, 0) + by_id.get(cid, 0)
        kind = kind_of(name)
        if schema is None or kind is None:
            continue
        if decoder_for(name, ch.message_encoding, schema.encoding) is not None:
            kinds.setdefault(kind, []).append(ch.topic)
    channels = "; ".join(listing) or "no channels"

    # fuse's coloured points (/fusion/C/colored_points) are a point cloud, not a LiDAR.
    clouds = [t for t in kinds.get("pointcloud", []) if not t.startswith(FUSED_PREFIX)]
    images = kinds.get("image", [])
    lidars = _lidars(clouds, path, options, specs, channels)
    if options.cameras:
        for topic in options.cameras:
            if topic not in images:
                raise RecordingError(
                    f"{path}: --camera {topic} is not an image channel we decode "
                    f"(channels: {channels})"
                )
        cameras = tuple(dict.fromkeys(options.cameras))
        clock = cameras[0]
    else:
        cameras = tuple(sorted(images))
        clock = min(cameras, key=lambda t: (-counts.get(t, 0), t)) if cameras else ""
    for spec in specs:
        need_camera, need_lidar = spec.condition.requires(spec.option_map)
        if need_camera and not cameras:
            raise RecordingError(
                f"condition {spec.name} needs a camera image channel; {path} has none "
                f"(channels: {channels})"
            )
        if need_lidar and not lidars:
            raise RecordingError(
                f"condition {spec.name} needs a LiDAR point cloud channel; {path} has none "
                f"(channels: {channels})"
            )
    transforms = tuple(kinds.get("transforms", []))
    if any(spec.name == "drift" for spec in specs) and not transforms:
        raise RecordingError(
            f"condition drift needs the LiDAR-to-camera transforms; {path} has no transform "
            f"channel (channels: {channels})"
        )
    if not clock:
        if not lidars:
            raise RecordingError(f"{path}: no camera or LiDAR channel to degrade ({channels})")
        clock = lidars[0]
    if stats is None:
        raise RecordingError(f"{path}: MCAP file has no statistics; expected an indexed file")
    calibs = kinds.get("calibration", [])
    matched = {t: match_calibration(t, calibs)[0] if calibs else None for t in cameras}
    return Channels(lidars, cameras, clock, transforms, counts, matched, calibration_topics)
