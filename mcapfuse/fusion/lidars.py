"""The scans of several LiDARs in one frame: each LiDAR's scan as a frame task holds it,
the union of their projections and LiDAR quality, and what each contributes.

With one LiDAR the union is that LiDAR's own (the same objects), so a one-LiDAR frame is
fused exactly as before several were.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ..geometry import Projection
from ..types import FloatArray
from .metrics import LidarQuality, frame_metrics, lidar_quality
from .motion import ScanMotion

__all__ = [
    "LidarContribution",
    "LidarScan",
    "contributions",
    "union_points",
    "union_projection",
    "union_quality",
]


@dataclass(frozen=True, eq=False)
class LidarScan:
    """One LiDAR's scan paired with a camera image.

    xyz (N, 3) float32 points in the LiDAR's own frame, intensity (N,) or None, ring (N,)
    the points' laser numbers (a PointCloud2 "ring" field) or None; T_cam_lidar 4x4 (the
    LiDAR's frame to the camera's) at the image's time; sync_offset_ms the image's stamp
    minus the scan's; frame_id the scan's frame; motion, when set, how its points move to
    the image's stamp (mcapfuse.fusion.motion).
    """

    topic: str
    xyz: npt.NDArray[np.float32]
    intensity: npt.NDArray[np.float32] | None
    T_cam_lidar: FloatArray
    sync_offset_ms: float
    ring: npt.NDArray[np.float32] | None = None
    frame_id: str = ""
    motion: ScanMotion | None = None


@dataclass(frozen=True)
class LidarContribution:
    """What one LiDAR contributes to a fused frame; the fields of the LidarContribution
    message (counts 0 when it is not paired, see FusionMetrics.lidars)."""

    lidar_topic: str
    paired: bool
    n_total: int
    n_valid: int
    coverage_pct: float
    n_nonfinite: int
    sync_offset_ms: float
    intensity_mean: float
    near_return_fraction: float
    returns_near_fraction: float
    returns_mid_fraction: float
    returns_far_fraction: float


def union_projection(projections: list[Projection], sizes: list[int]) -> Projection:
    """Return the projection of the scans' points taken together, in scan order: indices
    count through the scans (sizes: their point counts)."""
    if len(projections) == 1:
        return projections[0]
    starts = np.cumsum([0, *sizes[:-1]])
    return Projection(
        index=np.concatenate([p.index + s for p, s in zip(projections, starts, strict=True)]),
        uv=np.concatenate([p.uv for p in projections]),
        depth_m=np.concatenate([p.depth_m for p in projections]),
        front=np.concatenate([p.front + s for p, s in zip(projections, starts, strict=True)]),
    )


def union_points(scans: tuple[LidarScan, ...]) -> npt.NDArray[np.float32]:
    """Return the scans' points taken together (in scan order, as `union_projection`
    counts them), each expressed in the first scan's frame: (N, 3) float32.

    Through the camera: a point p of scan s is inv(T_cam_first) @ T_cam_s @ p, both at the
    image's time, so the points of every LiDAR land where that LiDAR's projection put them.
    """
    first = scans[0]
    if len(scans) == 1:
        return first.xyz
    to_first = np.linalg.inv(first.T_cam_lidar)
    parts = []
    for s in scans:
        M = to_first @ s.T_cam_lidar
        parts.append((s.xyz @ M[:3, :3].T + M[:3, 3]).astype(np.float32))
    return np.concatenate(parts)


def union_quality(scans: tuple[LidarScan, ...]) -> LidarQuality:
    """Return the LiDAR quality of the scans' points taken together, each point's range
    from its own LiDAR (the intensities of a scan without any count as missing)."""
    if len(scans) == 1:
        return lidar_quality(scans[0].xyz, scans[0].intensity)
    xyz = np.concatenate([s.xyz for s in scans])
    intensity = None
    if any(s.intensity is not None for s in scans):
        intensity = np.concatenate(
            [
                np.full(len(s.xyz), np.nan, np.float32) if s.intensity is None else s.intensity
                for s in scans
            ]
        )
    return lidar_quality(xyz, intensity)


def contributions(
    lidar_topics: tuple[str, ...],
    scans: tuple[LidarScan, ...],
    projections: list[Projection],
    nonfinite: list[int],
) -> tuple[LidarContribution, ...]:
    """Return what each LiDAR of `lidar_topics` contributes to a frame of `scans` (their
    projections and non-finite counts, in scan order); none with fewer than two LiDARs.
    A LiDAR without a scan contributes 0 points, unpaired."""
    if len(lidar_topics) < 2:
        return ()
    by_topic = {s.topic: i for i, s in enumerate(scans)}
    out = []
    for topic in lidar_topics:
        i = by_topic.get(topic)
        if i is None:
            out.append(LidarContribution(topic, False, 0, 0, 0.0, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
            continue
        scan = scans[i]
        m = frame_metrics(len(scan.xyz), projections[i], n_nonfinite=nonfinite[i])
        q = lidar_quality(scan.xyz, scan.intensity)
        out.append(
            LidarContribution(
                lidar_topic=topic,
                paired=True,
                n_total=m.n_total,
                n_valid=m.n_valid,
                coverage_pct=m.coverage_pct,
                n_nonfinite=m.n_nonfinite,
                sync_offset_ms=scan.sync_offset_ms,
                intensity_mean=q.intensity_mean,
                near_return_fraction=q.near_return_fraction,
                returns_near_fraction=q.returns_near_fraction,
                returns_mid_fraction=q.returns_mid_fraction,
                returns_far_fraction=q.returns_far_fraction,
            )
        )
    return tuple(out)
