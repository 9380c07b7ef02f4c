"""Typed frames that cross module boundaries.

The KITTI reader, the ROS 2 decoder and the Foxglove decoder all produce these, so the
fusion code never sees a message type. Arrays are numpy; time is integer nanoseconds.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = ["Box3D", "Boxes", "Calibration", "CameraModel", "Image", "PointCloud", "Transform"]

FloatArray = npt.NDArray[np.floating[Any]]


@dataclass(frozen=True, eq=False)
class PointCloud:
    """A LiDAR scan: `data` is (N, k) float32, one column per name in `fields`.

    `fields` always starts with "x", "y", "z" (metres, in `frame_id`); further columns
    such as "intensity" follow in the recording's order. A "ring" column (a PointCloud2
    ring field's laser numbers, as float32) gives the calibration alignment its scan
    lines.

    `times_ns` (N,) int64 are the points' times in ns from `timestamp_ns`, read from a
    driver's per-point time field (mcapfuse.recording.pointtime), or None; float64 or
    int64, never float32, whose 24 bits would lose absolute times. `time_problem` says
    why a time field the cloud has was not read (a convention not known), else None.
    """

    timestamp_ns: int
    frame_id: str
    data: npt.NDArray[np.float32]
    fields: tuple[str, ...] = ("x", "y", "z", "intensity")
    times_ns: npt.NDArray[np.int64] | None = None
    time_problem: str | None = None

    @property
    def xyz(self) -> npt.NDArray[np.float32]:
        """Return the (N, 3) coordinates."""
        return self.data[:, :3]

    def field(self, name: str) -> npt.NDArray[np.float32] | None:
        """Return the column `name`, or None when the cloud has no such field."""
        if name not in self.fields:
            return None
        return self.data[:, self.fields.index(name)]

    def __len__(self) -> int:
        return int(self.data.shape[0])


@dataclass(frozen=True, eq=False)
class Image:
    """A camera image as recorded, not yet decoded (decoding belongs to the workers).

    `encoding` is "jpeg" or "png" for compressed images, else a raw pixel encoding
    ("rgb8", "bgr8", "mono8", "mono16", "32FC1", ...) with `width`, `height`, `step`.
    """

    timestamp_ns: int
    frame_id: str
    encoding: str
    data: bytes
    width: int = 0
    height: int = 0
    step: int = 0
    big_endian: bool = False

    @property
    def compressed(self) -> bool:
        return self.encoding in ("jpeg", "png", "jpg", "webp")


@dataclass(frozen=True, eq=False)
class CameraModel:
    """A pinhole camera with optional distortion (ROS CameraInfo conventions).

    K (3, 3) intrinsics, D distortion coefficients (empty or all zero: none), R (3, 3)
    rectification, P (3, 4) projection of the rectified image; pixels in [0, width).
    """

    frame_id: str
    width: int
    height: int
    K: FloatArray
    D: FloatArray = field(default_factory=lambda: np.zeros(0))
    distortion_model: str = ""
    R: FloatArray = field(default_factory=lambda: np.eye(3))
    P: FloatArray = field(default_factory=lambda: np.zeros((3, 4)))

    @property
    def distorted(self) -> bool:
        return bool(self.D.size) and bool(np.any(self.D != 0))


@dataclass(frozen=True, eq=False)
class Transform:
    """The pose of `child_frame_id` in `parent_frame_id`: p_parent = R(rotation) p_child + t.

    `rotation` is a unit quaternion (x, y, z, w); `translation` in metres.
    """

    timestamp_ns: int
    parent_frame_id: str
    child_frame_id: str
    translation: FloatArray
    rotation: FloatArray
    static: bool = False


@dataclass(frozen=True, eq=False)
class Calibration:
    """A calibration message as decoded: its camera model and its stamp (nanoseconds).

    The stamp is the message's own (CameraInfo's header stamp, CameraCalibration's
    timestamp; the log time when that is zero): each image is fused with the
    calibration its own stamp says (mcapfuse.sync), not the latest received.
    """

    timestamp_ns: int
    model: CameraModel


@dataclass(frozen=True, eq=False)
class Box3D:
    """A labelled 3D box: the box's pose in `frame_id` and its full extent along its axes.

    `pose` (4, 4) maps box coordinates (origin at the box's centre) to `frame_id`; `size`
    (3,) metres along the box's x, y, z; `colour` (r, g, b) in [0, 1], the recording's
    own colour for it where it gives one, else None.
    """

    id: str
    label: str
    frame_id: str
    pose: FloatArray
    size: FloatArray
    colour: tuple[float, float, float] | None = None


@dataclass(frozen=True, eq=False)
class Boxes:
    """The boxes of one message (a SceneUpdate, a Detection3DArray) and its stamp (ns)."""

    timestamp_ns: int
    boxes: tuple[Box3D, ...]
