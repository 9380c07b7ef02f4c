"""The fuse pass's share of the 3D boxes: held by stamp, paired with images, moved into
the LiDAR frame, and their counts made a metrics message.

A camera image is paired with each box channel's message stamped nearest the image's
stamp within max_sync (ties: the earlier stamp), among those received by the time the
image is fused (its scan is paired): a boxes message logged later is not used for it.
Each box is moved into the scan's frame through the transform tree at the image's
stamp; a box whose frame has no transform to the scan's is left out, and said once per
channel and frame (`notes`).
"""

from __future__ import annotations

from collections import deque
from dataclasses import replace

import numpy as np

from ..errors import CalibrationError
from ..fusion.objects import BoxCount
from ..geometry import TransformTree
from ..messages import ObjectCount, ObjectMetrics, timestamp
from ..types import Box3D, Boxes

__all__ = ["HELD", "BoxHistory", "object_metrics"]

#: Box messages held per channel: at 10 Hz, 6.4 s, beyond any max_sync.
HELD = 64


class BoxHistory:
    """The recent box messages of each box channel, and what could not be used."""

    def __init__(self, topics: list[str], max_sync_ns: int) -> None:
        self.topics = list(topics)
        self.max_sync_ns = max_sync_ns
        self.held: dict[str, deque[Boxes]] = {t: deque(maxlen=HELD) for t in self.topics}
        # (channel, frame) -> the first reason its boxes were left out, and how many were.
        self.notes: dict[tuple[str, str], str] = {}
        self.left_out: dict[tuple[str, str], int] = {}

    def add(self, topic: str, boxes: Boxes) -> None:
        """Hold a decoded boxes message of channel `topic`."""
        self.held[topic].append(boxes)

    def _nearest(self, topic: str, stamp_ns: int) -> Boxes | None:
        best: Boxes | None = None
        for b in self.held[topic]:
            gap = abs(b.timestamp_ns - stamp_ns)
            if gap <= self.max_sync_ns and (
                best is None or gap < abs(best.timestamp_ns - stamp_ns)
            ):
                best = b
        return best

    def for_image(self, stamp_ns: int, lidar_frame: str, tree: TransformTree) -> tuple[Box3D, ...]:
        """Return the boxes paired with an image stamped `stamp_ns`, posed in `lidar_frame`."""
        out: list[Box3D] = []
        for topic in self.topics:
            paired = self._nearest(topic, stamp_ns)
            for box in paired.boxes if paired is not None else ():
                try:
                    T = tree.lookup(lidar_frame, box.frame_id, stamp_ns)
                except CalibrationError as err:
                    key = (topic, box.frame_id)
                    self.left_out[key] = self.left_out.get(key, 0) + 1
                    self.notes.setdefault(key, str(err))
                    continue
                pose = T @ np.asarray(box.pose, np.float64)
                out.append(replace(box, frame_id=lidar_frame, pose=pose))
        return tuple(out)

    def warnings(self) -> list[str]:
        """Return one line per channel and frame whose boxes were left out."""
        lines = []
        for (topic, frame), reason in sorted(self.notes.items()):
            n = self.left_out[(topic, frame)]
            lines.append(f"{topic}: {n} boxes in frame {frame!r} left out: {reason}")
        return lines


def object_metrics(
    timestamp_ns: int,
    frame_index: int,
    camera_topic: str,
    lidar_topic: str,
    boxes_topic: str,
    objects: tuple[BoxCount, ...],
) -> ObjectMetrics:
    """Return the ObjectMetrics message of one fused frame's boxes in view."""
    return ObjectMetrics(
        timestamp=timestamp(timestamp_ns),
        frame_index=frame_index,
        camera_topic=camera_topic,
        lidar_topic=lidar_topic,
        boxes_topic=boxes_topic,
        objects=[
            ObjectCount(
                id=o.id,
                label=o.label,
                points_in_box=o.points_in_box,
                points_in_camera=o.points_in_camera,
                distance_m=o.distance_m,
            )
            for o in objects
        ],
    )
