"""3D boxes: foxglove.SceneUpdate cubes and ROS 2 vision_msgs Detection3DArray."""

from __future__ import annotations

from typing import Any

import numpy as np

from ...geometry import homogeneous, rotation_from_quaternion
from ...types import Box3D, Boxes
from .common import (
    foxglove_time_ns,
    or_log_time,
    ros_frame,
    ros_time_ns,
    topic_error,
    unit_quaternion,
)

__all__ = ["LABEL_KEYS", "foxglove_scene_update", "ros_detection3d_array"]

#: SceneEntity metadata keys read as a box's class, in this order (convert writes "label");
#: without one, the entity id up to its last "-" ("Car-3": "Car").
LABEL_KEYS = ("label", "class", "category")


def _pose(topic: str, pose: Any) -> np.ndarray:
    """Return the 4x4 matrix of a geometry Pose (Foxglove or ROS)."""
    p, q = pose.position, pose.orientation
    R = rotation_from_quaternion(unit_quaternion(topic, q.x, q.y, q.z, q.w))
    T = homogeneous(R, [p.x, p.y, p.z])
    if not np.all(np.isfinite(T)):
        raise topic_error(topic, f"expected a finite box pose, found {T[:3, 3].tolist()}")
    return T


def _size(topic: str, v: Any) -> np.ndarray:
    size = np.array([v.x, v.y, v.z], dtype=np.float64)
    if not (np.all(np.isfinite(size)) and np.all(size >= 0)):
        raise topic_error(
            topic, f"expected a box size of three finite metres >= 0, found {size.tolist()}"
        )
    return size


def _entity_label(entity: Any) -> str:
    meta = {str(kv.key): str(kv.value) for kv in entity.metadata}
    for key in LABEL_KEYS:
        if meta.get(key):
            return meta[key]
    ident = str(entity.id)
    return ident.rsplit("-", 1)[0] if "-" in ident else ident


def foxglove_scene_update(msg: Any, topic: str, log_time_ns: int) -> Boxes:
    """Convert a foxglove.SceneUpdate's cubes to Boxes (each cube's pose composed with
    its entity's frame; stamped with the first entity's timestamp, else the log time)."""
    boxes = []
    stamp = 0
    for entity in msg.entities:
        stamp = stamp or foxglove_time_ns(entity.timestamp)
        label = _entity_label(entity)
        for k, cube in enumerate(entity.cubes):
            c = cube.color
            boxes.append(
                Box3D(
                    id=str(entity.id) if len(entity.cubes) == 1 else f"{entity.id}/{k}",
                    label=label,
                    frame_id=str(entity.frame_id),
                    pose=_pose(topic, cube.pose),
                    size=_size(topic, cube.size),
                    colour=(float(c.r), float(c.g), float(c.b)) if cube.HasField("color") else None,
                )
            )
    return Boxes(or_log_time(stamp, log_time_ns), tuple(boxes))


def _hypothesis_class(result: Any) -> str:
    # vision_msgs 3 and later (ROS 2 Galactic on): results[i].hypothesis.class_id; before:
    # results[i].id.
    hypothesis = getattr(result, "hypothesis", None)
    return str(hypothesis.class_id if hypothesis is not None else result.id)


def ros_detection3d_array(msg: Any, topic: str, log_time_ns: int) -> Boxes:
    """Convert a vision_msgs Detection3DArray to Boxes: each detection's bbox (centre pose,
    size) in its header's frame (the array's when empty), labelled by its first
    hypothesis's class."""
    frame = ros_frame(msg.header.frame_id)
    boxes = []
    for i, det in enumerate(msg.detections):
        label = _hypothesis_class(det.results[0]) if det.results else ""
        ident = str(getattr(det, "id", "") or f"{label or 'object'}-{i}")
        boxes.append(
            Box3D(
                id=ident,
                label=label,
                frame_id=ros_frame(det.header.frame_id) or frame,
                pose=_pose(topic, det.bbox.center),
                size=_size(topic, det.bbox.size),
            )
        )
    return Boxes(or_log_time(ros_time_ns(msg.header.stamp), log_time_ns), tuple(boxes))
