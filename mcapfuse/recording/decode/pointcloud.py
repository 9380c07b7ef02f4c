"""Point clouds: Foxglove PointCloud and ROS PointCloud2, unpacked to x, y, z, intensity,
and their per-point times (mcapfuse.recording.pointtime).

Also the fields' names and numeric type codes of each wire format, which the degrade
codec shares.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from ...geometry import rotation_from_quaternion
from ...types import PointCloud
from ..pointtime import CONVENTIONS, PointTimes, looks_like_time, point_times
from .common import (
    as_bytes,
    foxglove_time_ns,
    or_log_time,
    ros_frame,
    ros_time_ns,
    topic_error,
    unit_quaternion,
)

__all__ = [
    "FOXGLOVE_NUMERIC",
    "INTENSITY_NAMES",
    "ROS_DATATYPE",
    "foxglove_point_cloud",
    "ros_point_cloud2",
]

INTENSITY_NAMES = ("intensity", "reflectance", "i")

# numpy types of each wire format's numeric type codes
FOXGLOVE_NUMERIC = {1: "u1", 2: "i1", 3: "u2", 4: "i2", 5: "u4", 6: "i4", 7: "f4", 8: "f8"}
ROS_DATATYPE = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}


_F4 = np.dtype("<f4")


class _Field(NamedTuple):
    name: str
    offset: int
    dtype: np.dtype[Any] | None  # None: a type this decoder does not know


def _order_fields(topic: str, fields: list[_Field]) -> list[tuple[str, int, np.dtype[Any]]]:
    """Return (output name, offset, dtype): x, y, z, intensity, then the rest in recording
    order. Fields of unknown datatype are left out; x, y or z missing is an error."""
    known: dict[str, tuple[int, np.dtype[Any]]] = {}
    for f in fields:
        if f.dtype is not None:
            known.setdefault(f.name, (f.offset, f.dtype))
    missing = [axis for axis in ("x", "y", "z") if axis not in known]
    if missing:
        found = ", ".join(f.name for f in fields) or "none"
        raise topic_error(
            topic,
            f"point cloud lacks field(s) {', '.join(missing)} of a known datatype; found {found}",
        )
    names = ["x", "y", "z"]
    intensity = next((n for n in INTENSITY_NAMES if n in known), None)
    if intensity is not None:
        names.append(intensity)
    names += [n for n in known if n not in names]
    return [("intensity" if n == intensity else n, *known[n]) for n in names]


def _unpack_points(
    topic: str,
    data: bytes,
    fields: list[_Field],
    *,
    point_step: int,
    width: int,
    height: int,
    row_step: int,
) -> tuple[npt.NDArray[np.float32], tuple[str, ...]]:
    """Return the (height*width, k) float32 columns of packed points, and their names.

    The columns may be a read-only view of `data` (see below), never to be written.
    Each field is read as a strided view over `data` (no loop over points); rows start
    every `row_step` bytes, points every `point_step` bytes within a row.
    """
    chosen = _order_fields(topic, fields)
    n_points = width * height
    for name, offset, dtype in chosen if n_points else ():
        if offset < 0 or offset + dtype.itemsize > point_step:
            raise topic_error(
                topic,
                f"point cloud field {name!r} at offset {offset} ({dtype.itemsize} bytes) "
                f"does not fit in a point of {point_step} bytes",
            )
    if height > 1 and row_step < width * point_step:
        raise topic_error(
            topic,
            f"point cloud row_step is {row_step}, expected at least width*point_step = "
            f"{width}*{point_step} = {width * point_step}",
        )
    needed = (height - 1) * row_step + width * point_step if n_points else 0
    if len(data) < needed:
        raise topic_error(
            topic,
            f"point cloud data is {len(data)} bytes, expected at least {needed} "
            f"({height}x{width} points of {point_step} bytes)",
        )
    words = point_step // 4
    if (
        n_points
        and point_step % 4 == 0
        and (height == 1 or row_step == width * point_step)
        and all(dtype == _F4 and offset % 4 == 0 for _, offset, dtype in chosen)
    ):
        # Little-endian float32 fields on 4-byte boundaries (KITTI's x, y, z, intensity;
        # most drivers'): the points as rows of words, and the fields' columns taken in
        # one copy (2 to 4x faster than a strided copy per field), or none when every
        # word is a column (KITTI's): a read-only view of `data`, which is as large.
        cols = [offset // 4 for _, offset, _ in chosen]
        rows = np.frombuffer(data, _F4, count=n_points * words).reshape(n_points, words)
        columns = rows if cols == list(range(words)) else rows[:, cols]
        return columns.astype(np.float32, copy=False), tuple(name for name, _, _ in chosen)
    out = np.empty((height, width, len(chosen)), dtype=np.float32)
    if n_points:
        for j, (_, offset, dtype) in enumerate(chosen):
            out[:, :, j] = np.ndarray(
                (height, width),
                dtype=dtype,
                buffer=data,
                offset=offset,
                strides=(row_step if height > 1 else 0, point_step),
            )
    return out.reshape(n_points, len(chosen)), tuple(name for name, _, _ in chosen)


def _point_times(
    data: bytes,
    fields: list[_Field],
    stamp_ns: int,
    *,
    point_step: int,
    width: int,
    height: int,
    row_step: int,
) -> PointTimes:
    """Return the per-point times of the cloud's time field (see `pointtime`), read in
    its own datatype (not the float32 of the other columns); call after `_unpack_points`
    has checked the layout."""
    by_name: dict[str, _Field] = {}
    for f in fields:
        by_name.setdefault(f.name, f)
    name = next((n for n in CONVENTIONS if n in by_name), None)
    if name is None:
        name = next((f.name for f in fields if looks_like_time(f.name)), None)
        if name is None:
            return PointTimes(None)
    f = by_name[name]
    if f.dtype is None:
        return PointTimes(None, f"per-point time field '{name}' is of an unknown datatype")
    if width * height == 0:
        values = np.zeros(0, dtype=f.dtype)
    else:
        values = np.ndarray(
            (height, width),
            dtype=f.dtype,
            buffer=data,
            offset=f.offset,
            strides=(row_step if height > 1 else 0, point_step),
        ).reshape(-1)
    return point_times(name, values, stamp_ns)


def foxglove_point_cloud(msg: Any, topic: str, log_time_ns: int) -> PointCloud:
    """Convert a foxglove.PointCloud to a PointCloud."""
    data = as_bytes(msg.data)
    stride = int(msg.point_stride)
    if stride <= 0:
        if data:
            raise topic_error(topic, f"point cloud has {len(data)} bytes but point_stride {stride}")
        stride = 1  # an empty cloud
    if len(data) % stride:
        raise topic_error(
            topic,
            f"point cloud data is {len(data)} bytes, expected a multiple of point_stride {stride}",
        )
    fields = []
    for f in msg.fields:
        dtype = FOXGLOVE_NUMERIC.get(int(f.type))
        fields.append(_Field(str(f.name), int(f.offset), np.dtype("<" + dtype) if dtype else None))
    width = len(data) // stride
    points, names = _unpack_points(
        topic, data, fields, point_step=stride, width=width, height=1, row_step=len(data)
    )
    if msg.HasField("pose"):
        p, o = msg.pose.position, msg.pose.orientation
        q = unit_quaternion(topic, o.x, o.y, o.z, o.w)
        t = np.array([p.x, p.y, p.z], dtype=np.float64)
        if np.any(t != 0) or q[3] != 1.0:
            # The points are given in the pose's frame; move them into frame_id (in a
            # copy: `points` may be a read-only view of the message's bytes).
            xyz = points[:, :3].astype(np.float64)
            points = points.copy()
            points[:, :3] = xyz @ rotation_from_quaternion(q).T + t
    stamp_ns = or_log_time(foxglove_time_ns(msg.timestamp), log_time_ns)
    times = _point_times(
        data, fields, stamp_ns, point_step=stride, width=width, height=1, row_step=len(data)
    )
    return PointCloud(
        timestamp_ns=stamp_ns,
        frame_id=str(msg.frame_id),
        data=points,
        fields=names,
        times_ns=times.times_ns,
        time_problem=times.problem,
    )


def ros_point_cloud2(msg: Any, topic: str, log_time_ns: int) -> PointCloud:
    """Convert a sensor_msgs PointCloud2 to a PointCloud."""
    byte_order = ">" if msg.is_bigendian else "<"
    fields = []
    for f in msg.fields:
        dtype = ROS_DATATYPE.get(int(f.datatype))
        base = np.dtype(byte_order + dtype) if dtype else None
        count = int(f.count)
        if count <= 1:  # count 0 is written by some drivers and means one value
            fields.append(_Field(str(f.name), int(f.offset), base))
            continue
        size = base.itemsize if base is not None else 0
        fields.extend(_Field(f"{f.name}_{i}", int(f.offset) + i * size, base) for i in range(count))
    data = as_bytes(msg.data)
    layout = {
        "point_step": int(msg.point_step),
        "width": int(msg.width),
        "height": int(msg.height),
        "row_step": int(msg.row_step),
    }
    points, names = _unpack_points(topic, data, fields, **layout)
    stamp_ns = or_log_time(ros_time_ns(msg.header.stamp), log_time_ns)
    times = _point_times(data, fields, stamp_ns, **layout)
    return PointCloud(
        timestamp_ns=stamp_ns,
        frame_id=ros_frame(msg.header.frame_id),
        data=points,
        fields=names,
        times_ns=times.times_ns,
        time_problem=times.problem,
    )
