"""Find the LiDARs, the cameras with their calibrations, and the transforms of a recording.

Discovery reads only the summary (channels, schemas, statistics), so it costs nothing
on a large file. Each choice is recorded with the reason it was made, for `--list`.
"""

from __future__ import annotations

from collections.abc import Sequence, Set
from dataclasses import dataclass, field

from mcap.records import Channel, Schema, Statistics
from mcap.summary import Summary

from ..errors import RecordingError
from .decode import decoder_for, kind_of

__all__ = [
    "FUSED_PREFIX",
    "CameraChannels",
    "ChannelInfo",
    "Discovery",
    "camera_name",
    "discover",
    "match_calibration",
]

# Leaf names that say "this is the image" rather than which camera it is.
_IMAGE_LEAVES = {
    "image",
    "image_raw",
    "image_rect",
    "image_rect_color",
    "image_color",
    "image_mono",
    "compressed",
    "raw",
    "rgb",
    "color",
}
#: The topics of fuse's own channels (fuse/contract.py).
FUSED_PREFIX = "/fusion/"


@dataclass(frozen=True)
class ChannelInfo:
    """One channel of the input as the summary describes it."""

    topic: str
    schema: str
    message_encoding: str
    count: int
    kind: str | None
    decodable: bool


@dataclass(frozen=True)
class CameraChannels:
    """One camera to fuse: its image topic, name C, and calibration topic (and why)."""

    name: str
    image_topic: str
    calibration_topic: str | None
    how: str


@dataclass(frozen=True)
class Discovery:
    """What the fuse pass will read: every LiDAR (point cloud topics, sorted unless
    chosen) is fused with every camera."""

    lidar_topics: tuple[str, ...]
    cameras: list[CameraChannels]
    transform_topics: list[str]
    channels: list[ChannelInfo] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    # Channels of 3D boxes (SceneUpdate, Detection3DArray), drawn in every fused camera.
    box_topics: list[str] = field(default_factory=list)

    @property
    def lidar_label(self) -> str:
        """Return the LiDAR topics as FusionMetrics.lidar_topic names them: joined by ", "."""
        return ", ".join(self.lidar_topics)

    def describe(self) -> str:
        """Return a human-readable account of the channels and the choices made."""
        lines = ["channels:"]
        for c in self.channels:
            kind = c.kind or ("-" if c.decodable else "not decoded")
            count = "?" if c.count < 0 else str(c.count)
            lines.append(f"  {c.topic}  {c.schema} ({c.message_encoding})  {count} msgs  [{kind}]")
        lines.extend(f"lidar: {topic}" for topic in self.lidar_topics)
        for cam in self.cameras:
            calib = cam.calibration_topic or "matched by frame_id at run time"
            lines.append(f"camera {cam.name}: {cam.image_topic}  calibration: {calib}  ({cam.how})")
        lines.append(f"transforms: {', '.join(self.transform_topics) or 'none'}")
        if self.box_topics:
            lines.append(f"boxes: {', '.join(self.box_topics)}")
        lines.extend(f"note: {n}" for n in self.notes)
        return "\n".join(lines)


def _namespace(topic: str) -> list[str]:
    parts = [p for p in topic.split("/") if p]
    while len(parts) > 1 and parts[-1] in _IMAGE_LEAVES:
        parts.pop()
    return parts


def camera_name(image_topic: str, taken: Set[str] = frozenset()) -> str:
    """Return the camera name C of an image topic: its last segment that is not a leaf.

    "/kitti/camera_color_left/image" -> "camera_color_left"; "/cam/left/image_raw" ->
    "left", or "cam_left" when "left" is taken.
    """
    parts = _namespace(image_topic) or ["camera"]
    for n in range(1, len(parts) + 1):
        name = "_".join(parts[-n:])
        if name not in taken:
            return name
    i = 2
    while f"{parts[-1]}_{i}" in taken:
        i += 1
    return f"{parts[-1]}_{i}"


def match_calibration(image_topic: str, calibrations: list[str]) -> tuple[str | None, str]:
    """Pair an image topic with the calibration topic of its namespace."""
    ns = _namespace(image_topic)
    best: tuple[int, str] | None = None
    for calib in calibrations:
        cparts = [p for p in calib.split("/") if p][:-1]  # drop the leaf (camera_info...)
        common = 0
        for a, b in zip(ns, cparts, strict=False):
            if a != b:
                break
            common += 1
        if common == len(cparts) and (best is None or common > best[0]):
            best = (common, calib)
    if best is not None and (best[0] > 0 or len(calibrations) == 1):
        return best[1], f"same namespace /{'/'.join(ns[: best[0]])}"
    if len(calibrations) == 1:
        return calibrations[0], "the only calibration channel"
    return None, "no calibration in its namespace; matched by frame_id"


def discover(
    summary: Summary,
    *,
    lidars: Sequence[str] | None = None,
    cameras: list[str] | None = None,
    calibration: str | None = None,
    path: str = "input",
) -> Discovery:
    """Classify the channels of an MCAP file (its `summary`, see `read_summary`) and
    choose what to fuse: the LiDARs `lidars` (default: every point cloud channel).

    Raises RecordingError listing the channels found when there is no LiDAR, no camera,
    no calibration, or a chosen topic does not exist or is of the wrong kind.
    """
    schemas: dict[int, Schema] = summary.schemas
    stats: Statistics | None = summary.statistics
    counts = dict(stats.channel_message_counts) if stats is not None else {}
    infos: list[ChannelInfo] = []
    by_kind: dict[str, list[str]] = {}
    chans: dict[str, Channel] = {}
    for cid, ch in sorted(summary.channels.items()):
        schema = schemas.get(ch.schema_id)
        name = schema.name if schema is not None else ""
        kind = kind_of(name)
        ok = (
            schema is not None
            and decoder_for(name, ch.message_encoding, schema.encoding) is not None
        )
        if not ok:
            kind = None
        infos.append(
            ChannelInfo(
                ch.topic,
                name or "(no schema)",
                ch.message_encoding,
                counts.get(cid, 0 if stats is not None else -1),
                kind,
                ok,
            )
        )
        chans[ch.topic] = ch
        if kind is not None:
            by_kind.setdefault(kind, []).append(ch.topic)

    def listing() -> str:
        return "; ".join(f"{c.topic} ({c.schema})" for c in infos) or "no channels"

    def need(topic: str, kind: str, option: str) -> str:
        if topic not in chans:
            raise RecordingError(f"{path}: {option} {topic}: no such topic (channels: {listing()})")
        if topic not in by_kind.get(kind, []):
            raise RecordingError(f"{path}: {option} {topic} is not a {kind} channel we decode")
        return topic

    notes: list[str] = []
    # fuse's coloured points (/fusion/C/colored_points) are a point cloud, not a LiDAR.
    clouds = sorted(t for t in by_kind.get("pointcloud", []) if not t.startswith(FUSED_PREFIX))
    if lidars:
        lidar_topics = tuple(dict.fromkeys(need(t, "pointcloud", "--lidar") for t in lidars))
    elif not clouds:
        raise RecordingError(f"{path}: no LiDAR point cloud channel (channels: {listing()})")
    else:
        lidar_topics = tuple(clouds)

    images = by_kind.get("image", [])
    image_topics = [need(t, "image", "--camera") for t in cameras] if cameras else images
    if not image_topics:
        raise RecordingError(f"{path}: no camera image channel (channels: {listing()})")
    calibs = by_kind.get("calibration", [])
    if calibration is not None:
        calibs = [need(calibration, "calibration", "--calibration")]
    if not calibs:
        raise RecordingError(
            f"{path}: no camera calibration channel (CameraCalibration or CameraInfo); "
            f"channels: {listing()}"
        )
    taken: set[str] = set()
    out = []
    for topic in image_topics:
        name = camera_name(topic, taken)
        taken.add(name)
        calib: str | None
        if calibration is not None:
            calib, how = calibration, "--calibration"
        else:
            calib, how = match_calibration(topic, calibs)
        out.append(CameraChannels(name, topic, calib, how))
    return Discovery(
        lidar_topics,
        out,
        by_kind.get("transforms", []),
        infos,
        notes,
        box_topics=by_kind.get("boxes", []),
    )
