"""Write a ROS 2 bag (MCAP storage) of KITTI frames with the rosbags library, for tests.

The layout a vehicle's recorder would produce: PointCloud2 in the LiDAR frame, camera
images (rgb8 Image or CompressedImage) with CameraInfo (P = [K | 0]) in the camera's
optical frame, and /tf_static hanging both off base_link.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np
import numpy.typing as npt
from conftest import imread
from kitti_reference import read_calib

if TYPE_CHECKING:
    from rosbags.typesys.store import MsgType


def quaternion(R: np.ndarray) -> tuple[float, float, float, float]:
    """Return (x, y, z, w) of a rotation matrix (plain formula, R near-orthonormal)."""
    U, _, Vt = np.linalg.svd(R)
    R = U @ Vt
    w = np.sqrt(max(0.0, 1 + R[0, 0] + R[1, 1] + R[2, 2])) / 2
    x = np.copysign(np.sqrt(max(0.0, 1 + R[0, 0] - R[1, 1] - R[2, 2])) / 2, R[2, 1] - R[1, 2])
    y = np.copysign(np.sqrt(max(0.0, 1 - R[0, 0] + R[1, 1] - R[2, 2])) / 2, R[0, 2] - R[2, 0])
    z = np.copysign(np.sqrt(max(0.0, 1 - R[0, 0] - R[1, 1] + R[2, 2])) / 2, R[1, 0] - R[0, 1])
    return float(x), float(y), float(z), float(w)


def kitti_camera_pose(date_dir: Path, cam: str = "02") -> tuple[np.ndarray, np.ndarray]:
    """Return (T_velo_cam, K) for KITTI camera `cam` with its frame at its optical centre."""
    c2c = read_calib(date_dir / "calib_cam_to_cam.txt")
    v2c = read_calib(date_dir / "calib_velo_to_cam.txt")
    P = c2c[f"P_rect_{cam}"].reshape(3, 4)
    K = P[:, :3]
    T_shift = np.eye(4)
    T_shift[:3, 3] = np.linalg.solve(K, P[:, 3])
    R_rect = np.eye(4)
    R_rect[:3, :3] = c2c["R_rect_00"].reshape(3, 3)
    Tr = np.eye(4)
    Tr[:3, :3], Tr[:3, 3] = v2c["R"].reshape(3, 3), v2c["T"]
    return np.linalg.inv(T_shift @ R_rect @ Tr), K


def kitti_rings(xyz: np.ndarray) -> np.ndarray:
    """Return each point's laser ring in a KITTI .bin as stored: ring after ring, each a
    counter-clockwise turn from the +x axis, so a ring starts where the azimuth (in
    [0, 2 pi)) drops by more than half a turn."""
    azimuth = np.arctan2(xyz[:, 1].astype(np.float64), xyz[:, 0])
    azimuth[azimuth < 0] += 2 * np.pi
    return np.concatenate([[0], np.cumsum(np.diff(azimuth) < -np.pi)])


class _Ros2:
    """rosbags' ROS 2 Humble types, and the messages both bag writers build from them."""

    def __init__(self) -> None:
        from rosbags.typesys import Stores, get_typestore

        self.store = get_typestore(Stores.ROS2_HUMBLE)
        self.T = self.store.types

    def cdr(self, msg: MsgType) -> bytes:
        return bytes(self.store.serialize_cdr(msg, msg.__msgtype__))

    def header(self, t: int, frame: str) -> MsgType:
        Time, Header = self.T["builtin_interfaces/msg/Time"], self.T["std_msgs/msg/Header"]
        return Header(stamp=Time(sec=t // 10**9, nanosec=t % 10**9), frame_id=frame)

    def transform(self, t: int, parent: str, child: str, M: np.ndarray) -> MsgType:
        """A TransformStamped of `child`'s pose M (4x4) in `parent`, stamped `t`."""
        T = self.T
        return T["geometry_msgs/msg/TransformStamped"](
            header=self.header(t, parent),
            child_frame_id=child,
            transform=T["geometry_msgs/msg/Transform"](
                translation=T["geometry_msgs/msg/Vector3"](x=M[0, 3], y=M[1, 3], z=M[2, 3]),
                rotation=T["geometry_msgs/msg/Quaternion"](*quaternion(M[:3, :3])),
            ),
        )

    def xyzi_fields(self) -> list[MsgType]:
        """PointFields x, y, z, intensity: float32 at offsets 0, 4, 8, 12."""
        PointField = self.T["sensor_msgs/msg/PointField"]
        return [
            PointField(name=n, offset=4 * i, datatype=7, count=1)
            for i, n in enumerate(("x", "y", "z", "intensity"))
        ]

    def camera_info(
        self, t: int, size: tuple[int, int], K: np.ndarray, model: str, D: np.ndarray
    ) -> MsgType:
        """The CameraInfo of an image `size` (height, width) in camera_front_optical:
        K, `model` with D, R = I and P = [K | 0]."""
        T = self.T
        return T["sensor_msgs/msg/CameraInfo"](
            header=self.header(t, "camera_front_optical"),
            height=size[0],
            width=size[1],
            distortion_model=model,
            d=np.asarray(D, np.float64),
            k=K.reshape(-1).copy(),
            r=np.eye(3).reshape(-1),
            p=np.hstack([K, np.zeros((3, 1))]).reshape(-1),
            binning_x=0,
            binning_y=0,
            roi=T["sensor_msgs/msg/RegionOfInterest"](
                x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
            ),
        )


def write_bag(
    path: Path,
    scans: Sequence[Path],
    images: Sequence[Path],
    T_velo_cam: np.ndarray,
    K: np.ndarray,
    *,
    compressed: bool = False,
    padded: bool = False,
    ring: bool = False,
    T_base_velo: np.ndarray | None = None,
    period_ns: int = 100_000_000,
    t0_ns: int = 1_600_000_000_000_000_000,
    distortion_model: str = "plumb_bob",
    D: Sequence[float] = (0.0,) * 5,
) -> Path:
    """Write the bag folder `path`; return the .mcap file inside it.

    The CameraInfo carries `distortion_model` and `D` (default: plumb_bob, zero).
    `ring`: add a uint16 "ring" field (KITTI's laser ring of each point, from its .bin's
    order) and store the points in firing order across the rings, as Velodyne drivers
    do: point i of ring 0, point i of ring 1, ..., then point i + 1 of each.
    """
    from rosbags.rosbag2 import StoragePlugin, Writer

    ros = _Ros2()
    ts, T, header = ros.store, ros.T, ros.header
    PointField, PointCloud2 = T["sensor_msgs/msg/PointField"], T["sensor_msgs/msg/PointCloud2"]
    Image, CompressedImage = T["sensor_msgs/msg/Image"], T["sensor_msgs/msg/CompressedImage"]
    CameraInfo, TFMessage = T["sensor_msgs/msg/CameraInfo"], T["tf2_msgs/msg/TFMessage"]
    T_base_velo = np.eye(4) if T_base_velo is None else T_base_velo
    T_base_cam = T_base_velo @ T_velo_cam
    if padded:  # x, y, z float32, 4 bytes of padding, intensity as float64: point_step 24
        fields = [
            PointField(name=n, offset=o, datatype=d, count=1)
            for n, o, d in (("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("intensity", 16, 8))
        ]
        step = 24
    elif ring:  # x, y, z, intensity float32, ring uint16 and 2 bytes of padding
        fields = [*ros.xyzi_fields(), PointField(name="ring", offset=16, datatype=4, count=1)]
        step = 20
    else:
        fields, step = ros.xyzi_fields(), 16
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c_tf = w.add_connection("/tf_static", TFMessage.__msgtype__, typestore=ts)
        c_pc = w.add_connection("/velodyne/points", PointCloud2.__msgtype__, typestore=ts)
        image_type = CompressedImage if compressed else Image
        image_topic = "/camera/front/image_raw" + ("/compressed" if compressed else "")
        c_im = w.add_connection(image_topic, image_type.__msgtype__, typestore=ts)
        c_ci = w.add_connection("/camera/front/camera_info", CameraInfo.__msgtype__, typestore=ts)
        msg = TFMessage(
            transforms=[
                ros.transform(t0_ns, "base_link", "velodyne", T_base_velo),
                ros.transform(t0_ns, "base_link", "camera_front_optical", T_base_cam),
            ]
        )
        w.write(c_tf, t0_ns, ts.serialize_cdr(msg, TFMessage.__msgtype__))
        for i, (scan, image) in enumerate(zip(scans, images, strict=True)):
            t = t0_ns + i * period_ns
            pts = np.fromfile(scan, np.float32).reshape(-1, 4)
            if padded:
                raw = np.zeros((len(pts), step), np.uint8)
                raw[:, :12] = pts[:, :3].view(np.uint8).reshape(-1, 12)
                raw[:, 16:24] = pts[:, 3].astype(np.float64).view(np.uint8).reshape(-1, 8)
                data = raw.reshape(-1)
            elif ring:
                lasers = kitti_rings(pts[:, :3])
                within = np.arange(len(pts)) - np.searchsorted(lasers, lasers)
                order = np.lexsort((lasers, within))
                raw = np.zeros((len(pts), step), np.uint8)
                raw[:, :16] = pts[order].view(np.uint8).reshape(-1, 16)
                raw[:, 16:18] = lasers[order].astype("<u2").view(np.uint8).reshape(-1, 2)
                data = raw.reshape(-1)
            else:
                data = pts.view(np.uint8).reshape(-1)
            cloud = PointCloud2(
                header=header(t, "velodyne"),
                height=1,
                width=len(pts),
                fields=fields,
                is_bigendian=False,
                point_step=step,
                row_step=step * len(pts),
                data=data,
                is_dense=True,
            )
            w.write(c_pc, t, ts.serialize_cdr(cloud, PointCloud2.__msgtype__))
            bgr = imread(image)
            h, wd = bgr.shape[:2]
            if compressed:
                img = CompressedImage(
                    header=header(t, "camera_front_optical"),
                    format="png",
                    data=np.frombuffer(image.read_bytes(), np.uint8),
                )
            else:
                rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
                img = Image(
                    header=header(t, "camera_front_optical"),
                    height=h,
                    width=wd,
                    encoding="rgb8",
                    is_bigendian=0,
                    step=3 * wd,
                    data=rgb.reshape(-1),
                )
            w.write(c_im, t, ts.serialize_cdr(img, image_type.__msgtype__))
            info = ros.camera_info(t, (h, wd), K, distortion_model, np.asarray(D))
            w.write(c_ci, t, ros.cdr(info))
    return next(path.glob("*.mcap"))


@dataclass(frozen=True)
class Mount:
    """One LiDAR of a rig cut from KITTI's Velodyne: the points whose azimuth (degrees,
    from the Velodyne's +x axis towards +y, in [-180, 180)) is in [azimuth_from,
    azimuth_to), expressed in its own frame, whose pose in the Velodyne's is
    T_velo_sensor. From frame `lost_from` on it publishes nothing, from `empty_from` on
    empty clouds; `tf`: False leaves its transform off /tf_static."""

    topic: str
    frame: str
    T_velo_sensor: np.ndarray
    azimuth_from: float
    azimuth_to: float
    lost_from: int | None = None
    empty_from: int | None = None
    tf: bool = True

    def share(self, xyz_velo: np.ndarray) -> npt.NDArray[np.bool_]:
        """Return which points of a Velodyne scan (N, 3) are its own."""
        azimuth = np.degrees(np.arctan2(xyz_velo[:, 1].astype(np.float64), xyz_velo[:, 0]))
        mine: npt.NDArray[np.bool_] = (azimuth >= self.azimuth_from) & (azimuth < self.azimuth_to)
        return mine

    def points(self, xyz_velo: np.ndarray) -> np.ndarray:
        """Return the (M, 3) float32 points of its share of a Velodyne scan, in its frame."""
        R, t = self.T_velo_sensor[:3, :3], self.T_velo_sensor[:3, 3]
        mine = xyz_velo[self.share(xyz_velo)].astype(np.float64)
        own: npt.NDArray[np.float32] = ((mine - t) @ R).astype(np.float32)
        return own


def write_rig_bag(
    path: Path,
    scans: Sequence[Path],
    images: Sequence[Path],
    T_velo_cam: np.ndarray,
    K: np.ndarray,
    mounts: Sequence[Mount],
    *,
    period_ns: int = 100_000_000,
    t0_ns: int = 1_600_000_000_000_000_000,
    distortion_model: str = "plumb_bob",
    D: np.ndarray | None = None,
) -> Path:
    """Write a ROS 2 bag of several LiDARs (`mounts`, x, y, z, intensity float32 each) and
    one camera (CompressedImage PNG, CameraInfo P = [K | 0] with `distortion_model` and D,
    default none); /tf_static hangs every sensor off base_link, which is the Velodyne's
    frame. Return the .mcap file."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    ros = _Ros2()
    ts, T, header = ros.store, ros.T, ros.header
    PointCloud2, CompressedImage = (
        T["sensor_msgs/msg/PointCloud2"],
        T["sensor_msgs/msg/CompressedImage"],
    )
    CameraInfo, TFMessage = T["sensor_msgs/msg/CameraInfo"], T["tf2_msgs/msg/TFMessage"]

    def tf(child: str, M: np.ndarray) -> MsgType:
        return ros.transform(t0_ns, "base_link", child, M)

    fields = ros.xyzi_fields()
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c_tf = w.add_connection("/tf_static", TFMessage.__msgtype__, typestore=ts)
        c_pc = {
            m.topic: w.add_connection(m.topic, PointCloud2.__msgtype__, typestore=ts)
            for m in mounts
        }
        c_im = w.add_connection(
            "/camera/front/image_raw/compressed", CompressedImage.__msgtype__, typestore=ts
        )
        c_ci = w.add_connection("/camera/front/camera_info", CameraInfo.__msgtype__, typestore=ts)
        transforms = [tf(m.frame, m.T_velo_sensor) for m in mounts if m.tf]
        transforms.append(tf("camera_front_optical", T_velo_cam))
        msg = TFMessage(transforms=transforms)
        w.write(c_tf, t0_ns, ts.serialize_cdr(msg, TFMessage.__msgtype__))
        for i, (scan, image) in enumerate(zip(scans, images, strict=True)):
            t = t0_ns + i * period_ns
            raw = np.fromfile(scan, np.float32).reshape(-1, 4)
            for m in mounts:
                if m.lost_from is not None and i >= m.lost_from:
                    continue
                intensity = raw[m.share(raw[:, :3]), 3]
                pts = np.column_stack([m.points(raw[:, :3]), intensity]).astype(np.float32)
                if m.empty_from is not None and i >= m.empty_from:
                    pts = pts[:0]
                cloud = PointCloud2(
                    header=header(t, m.frame),
                    height=1,
                    width=len(pts),
                    fields=fields,
                    is_bigendian=False,
                    point_step=16,
                    row_step=16 * len(pts),
                    data=np.ascontiguousarray(pts).view(np.uint8).reshape(-1),
                    is_dense=True,
                )
                w.write(c_pc[m.topic], t, ts.serialize_cdr(cloud, PointCloud2.__msgtype__))
            png = np.frombuffer(image.read_bytes(), np.uint8)
            img = CompressedImage(header=header(t, "camera_front_optical"), format="png", data=png)
            w.write(c_im, t, ts.serialize_cdr(img, CompressedImage.__msgtype__))
            h, wd = imread(image).shape[:2]
            info = ros.camera_info(t, (h, wd), K, distortion_model, np.zeros(5) if D is None else D)
            w.write(c_ci, t, ros.cdr(info))
    return next(path.glob("*.mcap"))
