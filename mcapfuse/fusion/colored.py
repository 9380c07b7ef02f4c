"""The LiDAR points a camera sees, coloured by the camera's pixel there (the fusion in 3D).

A point projected to (u, v) takes the colour of the pixel whose area holds it, column
floor(u), row floor(v): the pixel it is drawn on in the overlay (fusion.render's
convention, pixel centres at half-integers), of the decoded image (grey images
replicated into red, green and blue). Alpha is 255.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3

from ..geometry import Projection
from ..messages import timestamp

__all__ = ["COLORED_DTYPE", "colored_points_bytes", "pixel_colours"]

#: One point of the channel: x, y, z float32 metres in the LiDAR's frame, then the
#: camera's red, green, blue and alpha, uint8 (16 bytes, little-endian).
COLORED_DTYPE = np.dtype(
    [
        ("x", "<f4"),
        ("y", "<f4"),
        ("z", "<f4"),
        ("red", "u1"),
        ("green", "u1"),
        ("blue", "u1"),
        ("alpha", "u1"),
    ]
)
_TYPES = {"<f4": PackedElementField.FLOAT32, "|u1": PackedElementField.UINT8}


def _offsets() -> list[tuple[str, int]]:
    """Return each field of COLORED_DTYPE with its byte offset, in order."""
    fields = COLORED_DTYPE.fields
    assert fields is not None  # a structured dtype
    return [(name, int(fields[name][1])) for name in fields]


_OFFSETS = _offsets()


def pixel_colours(
    image_bgr: npt.NDArray[np.uint8], uv: npt.NDArray[np.floating]
) -> npt.NDArray[np.uint8]:
    """Return the (M, 3) BGR pixel of a (H, W, 3) image at each (M, 2) pixel (u, v) inside it."""
    col = np.floor(uv[:, 0]).astype(np.intp)
    row = np.floor(uv[:, 1]).astype(np.intp)
    colours: npt.NDArray[np.uint8] = image_bgr[row, col]
    return colours


def colored_points_bytes(
    timestamp_ns: int,
    frame_id: str,
    xyz: npt.NDArray[np.float32],
    proj: Projection,
    image_bgr: npt.NDArray[np.uint8],
) -> bytes:
    """Return the serialised foxglove.PointCloud of the points in the image (`proj.index`
    of the (N, 3) scan, in its order), each with the colour of its pixel (COLORED_DTYPE)."""
    bgr = pixel_colours(image_bgr, proj.uv)
    points = np.empty(len(proj.index), dtype=COLORED_DTYPE)
    pts = xyz[proj.index]
    points["x"], points["y"], points["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
    points["red"], points["green"], points["blue"] = bgr[:, 2], bgr[:, 1], bgr[:, 0]
    points["alpha"] = 255
    fields = [
        PackedElementField(name=name, offset=offset, type=_TYPES[COLORED_DTYPE[name].str])
        for name, offset in _OFFSETS
    ]
    message = PointCloud(
        timestamp=timestamp(timestamp_ns),
        frame_id=frame_id,
        pose=Pose(position=Vector3(), orientation=Quaternion(w=1.0)),  # points are in frame_id
        point_stride=COLORED_DTYPE.itemsize,
        fields=fields,
        data=points.tobytes(),
    )
    return bytes(message.SerializeToString())
