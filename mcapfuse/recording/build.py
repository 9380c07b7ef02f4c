"""Pure builders of Foxglove protobuf messages from our own types and numbers."""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3

from ..messages import timestamp
from ..types import FloatArray, Transform

__all__ = [
    "XYZI_FIELDS",
    "camera_calibration",
    "compressed_image",
    "frame_transforms",
    "point_cloud",
    "quaternion",
    "timestamp",
    "vector3",
]

# x, y, z, intensity as float32, 16 bytes a point: the layout of KITTI's .bin files.
XYZI_FIELDS = ("x", "y", "z", "intensity")


def point_cloud(
    time_ns: int, frame_id: str, data: bytes, fields: Sequence[str] = XYZI_FIELDS
) -> PointCloud:
    """Return a PointCloud of packed float32 fields, with `data` passed through unparsed."""
    return PointCloud(
        timestamp=timestamp(time_ns),
        frame_id=frame_id,
        pose=Pose(position=Vector3(), orientation=Quaternion(w=1.0)),  # points are in frame_id
        point_stride=4 * len(fields),
        fields=[
            PackedElementField(name=name, offset=4 * i, type=PackedElementField.FLOAT32)
            for i, name in enumerate(fields)
        ],
        data=data,
    )


def compressed_image(time_ns: int, frame_id: str, data: bytes, fmt: str) -> CompressedImage:
    """Return a CompressedImage ("png" or "jpeg") with the encoded bytes as they are."""
    return CompressedImage(timestamp=timestamp(time_ns), frame_id=frame_id, data=data, format=fmt)


def camera_calibration(
    time_ns: int, frame_id: str, width: int, height: int, K: FloatArray
) -> CameraCalibration:
    """Return the calibration of a rectified camera whose frame is at its optical centre.

    D is zero, R identity and P = [K | 0], so Foxglove projects with K alone.
    """
    P = np.hstack([K, np.zeros((3, 1))])
    return CameraCalibration(
        timestamp=timestamp(time_ns),
        frame_id=frame_id,
        width=width,
        height=height,
        distortion_model="plumb_bob",
        D=[0.0] * 5,
        K=[float(v) for v in K.reshape(-1)],
        R=[float(v) for v in np.eye(3).reshape(-1)],
        P=[float(v) for v in P.reshape(-1)],
    )


def vector3(v: FloatArray) -> Vector3:
    """Return a foxglove Vector3 of a 3-vector."""
    return Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2]))


def quaternion(q: FloatArray) -> Quaternion:
    """Return a foxglove Quaternion of (x, y, z, w)."""
    return Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))


def frame_transforms(transforms: Iterable[Transform]) -> FrameTransforms:
    """Return a FrameTransforms message holding each transform with its own time."""
    out = FrameTransforms()
    for tf in transforms:
        t, q = tf.translation, tf.rotation
        out.transforms.append(
            FrameTransform(
                timestamp=timestamp(tf.timestamp_ns),
                parent_frame_id=tf.parent_frame_id,
                child_frame_id=tf.child_frame_id,
                translation=vector3(t),
                rotation=quaternion(q),
            )
        )
    return out
