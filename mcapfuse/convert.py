"""`mcapfuse convert`: a KITTI folder to an indexed MCAP file with Foxglove schemas.

The main loop only writes: file reading (and optional JPEG re-encoding) runs a few
frames ahead in threads, pure builders turn each frame into messages, and a small
reorder buffer keeps the output in log-time order across sensors.
"""

from __future__ import annotations

import functools
import heapq
import json
import struct
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal, NamedTuple, TypeVar, get_args

import numpy as np
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CubePrimitive_pb2 import CubePrimitive
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from foxglove_schemas_protobuf.KeyValuePair_pb2 import KeyValuePair
from foxglove_schemas_protobuf.LocationFix_pb2 import LocationFix
from foxglove_schemas_protobuf.Point2_pb2 import Point2
from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneEntityDeletion_pb2 import SceneEntityDeletion
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.TextAnnotation_pb2 import TextAnnotation

from . import __version__
from .console import progress, warn
from .errors import KittiFormatError, UsageError
from .geometry import homogeneous, quaternion_from_matrix, transform_from_matrix
from .kitti import (
    CAMERA_FRAMES,
    FORMATS,
    KittiFormat,
    KittiSource,
    open_source,
    oxts_pose,
    read_oxts,
)
from .kitti.calibration import RigCalibration
from .kitti.labels import ObjectLabel
from .kitti.oxts import OxtsPacket
from .kitti.timestamps import sweep_times_s
from .recording import build
from .recording.writer import COMPRESSIONS, Compression, McapOutput, check_output
from .storage import Location, location
from .types import FloatArray, Transform
from .validate import check_choice, check_flag, check_frames, check_int, check_text, fail

__all__ = [
    "LIDAR_TOPIC",
    "ConvertOptions",
    "ConvertSummary",
    "calibration_topic",
    "camera_topic",
    "convert",
]

LIDAR_TOPIC = "/kitti/velo/points"
TF_TOPIC = "/tf"
GPS_TOPIC = "/kitti/oxts/gps"
OBJECTS_TOPIC = "/kitti/objects"
LIDAR_FRAME = "velo_link"
BASE_FRAME = "base_link"
WORLD_FRAME = "world"
# zstd of the chunks that compress (the scans, above all): level 1 with matches from 4
# bytes (a float32) makes drive 0052's scans 0.578 of their size at ~160 MB/s a core,
# where level 3 (zstd's default) makes them 0.598 at ~80 MB/s.
ZSTD_LEVEL = 1
ZSTD_MIN_MATCH = 4
ImageFormat = Literal["png", "jpeg"]
IMAGE_FORMATS: tuple[ImageFormat, ...] = get_args(ImageFormat)


def camera_topic(cam: str) -> str:
    """Return the image topic of KITTI camera `cam` ("00".."03")."""
    return f"/kitti/{CAMERA_FRAMES[cam]}/image"


def calibration_topic(cam: str) -> str:
    """Return the calibration topic of KITTI camera `cam`."""
    return f"/kitti/{CAMERA_FRAMES[cam]}/calibration"


@dataclass(frozen=True, kw_only=True)
class ConvertOptions:
    """Options of `mcapfuse convert`; `frames` is (start, stop) of KITTI frame numbers.

    `point_times`: a raw drive's scans get a float32 `time` field from its Velodyne
    spins (mcapfuse.kitti.timestamps.sweep_times_s), for `fuse --deskew`. Off by
    default: 4 more bytes a point, and KITTI stamps its images ~10 ms after the trigger
    that took them (image_02: 10.5 ms, image_00: 16.6 ms on drive 0001), an offset that
    moving the points to the image's stamp would add back.
    """

    format: KittiFormat | None = None
    sequence: str | None = None
    frames: tuple[int | None, int | None] = (None, None)
    cameras: tuple[str, ...] | None = None
    compression: Compression = "zstd"
    image_format: ImageFormat = "png"
    jpeg_quality: int = 90
    force: bool = False
    threads: int = 4
    point_times: bool = False

    def __post_init__(self) -> None:
        """Refuse a bad value (UsageError naming the option) before any file is opened."""
        if self.format is not None:
            check_choice("--format", self.format, FORMATS)
        check_text("--sequence", self.sequence)
        check_frames("--frames", self.frames)
        if self.cameras is not None:
            if not isinstance(self.cameras, tuple):
                fail("--cameras", "None (all present) or a tuple of KITTI cameras", self.cameras)
            for name in self.cameras:
                if not (isinstance(name, str) and name.strip().zfill(2) in CAMERA_FRAMES):
                    raise UsageError(
                        f"--cameras: unknown camera {name!r}; KITTI cameras are 00, 01, 02, 03"
                    )
        check_choice("--compression", self.compression, COMPRESSIONS)
        check_flag("--force", self.force)
        check_flag("--point-times", self.point_times)
        check_choice("--image-format", self.image_format, IMAGE_FORMATS)
        check_int("--jpeg-quality", self.jpeg_quality, 1, 100)
        check_int("threads", self.threads, 1)


@dataclass
class ConvertSummary:
    """What a conversion wrote."""

    output: Location
    format: str
    frames: int
    messages: dict[str, int] = field(default_factory=dict)


# ---------------------------------------------------------------- reading a frame


def png_size(data: bytes, path: Path) -> tuple[int, int]:
    """Return (width, height) from a PNG's IHDR; raise KittiFormatError if not a whole PNG.

    Checks the signature, the IHDR chunk and the IEND trailer, which catches the
    truncated files of an interrupted download without decoding the pixels.
    """
    if len(data) < 45 or data[:8] != b"\x89PNG\r\n\x1a\n" or data[12:16] != b"IHDR":
        raise KittiFormatError(f"{path} is not a PNG image (bad signature or header)")
    if data[-8:-4] != b"IEND":
        raise KittiFormatError(f"{path} is a truncated PNG (no IEND chunk at the end)")
    width, height = struct.unpack(">II", data[16:24])
    return int(width), int(height)


@dataclass(frozen=True)
class _CameraData:
    cam: str
    time_ns: int
    data: bytes
    fmt: str
    width: int
    height: int


@dataclass(frozen=True)
class _FrameData:
    index: int
    velodyne: tuple[int, bytes, tuple[str, ...]] | None  # time, packed points, fields
    cameras: list[_CameraData]
    oxts: tuple[int, OxtsPacket] | None


def _read_bytes(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except OSError as err:
        raise KittiFormatError(f"cannot read {path}: {err.strerror}") from err


def _load_frame(
    src: KittiSource,
    frame: int,
    cameras: tuple[str, ...],
    image_format: ImageFormat,
    quality: int,
    *,
    point_times: bool = False,
) -> _FrameData:
    velodyne = None
    if src.velodyne is not None and frame in src.velodyne.files:
        path = src.velodyne.files[frame]
        data = _read_bytes(path)
        if len(data) % 16:
            raise KittiFormatError(
                f"{path} has {len(data)} bytes, not a multiple of 16 (float32 x, y, z, reflectance)"
            )
        stamp = src.velodyne.times_ns[frame]
        fields: tuple[str, ...] = build.XYZI_FIELDS
        if point_times and frame in src.sweeps:
            # Each point's time in the Velodyne driver's convention (float32 s from the
            # stamp): 4 bytes a point that any reader of `time` fields understands.
            points = np.frombuffer(data, np.float32).reshape(-1, 4)
            times = sweep_times_s(points[:, :3], *src.sweeps[frame], stamp)
            data = np.column_stack([points, times]).astype(np.float32).tobytes()
            fields = (*fields, "time")
        velodyne = (stamp, data, fields)
    images = []
    for cam in cameras:
        stream = src.cameras[cam]
        if frame not in stream.files:
            continue
        path = stream.files[frame]
        data = _read_bytes(path)
        width, height = png_size(data, path)
        fmt = "png"
        if image_format == "jpeg":
            import cv2

            pixels = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
            if pixels is None:
                raise KittiFormatError(f"{path} is an unreadable PNG")
            ok, buf = cv2.imencode(".jpg", pixels, [cv2.IMWRITE_JPEG_QUALITY, quality])
            assert ok
            data, fmt = buf.tobytes(), "jpeg"
        images.append(_CameraData(cam, stream.times_ns[frame], data, fmt, width, height))
    oxts = None
    if src.oxts is not None and frame in src.oxts.files:
        oxts = (src.oxts.times_ns[frame], read_oxts(src.oxts.files[frame]))
    return _FrameData(frame, velodyne, images, oxts)


T = TypeVar("T")
R = TypeVar("R")


def _prefetch(fn: Callable[[T], R], items: list[T], threads: int) -> Iterator[R]:
    """Yield fn(item) in order, computing up to 2 * threads items ahead in threads."""
    if threads <= 1:
        yield from map(fn, items)
        return
    with ThreadPoolExecutor(threads) as pool:
        pending: list[Future[R]] = []
        it = iter(items)
        for item in it:
            pending.append(pool.submit(fn, item))
            if len(pending) >= 2 * threads:
                break
        while pending:
            result = pending.pop(0).result()
            nxt = next(it, None)
            if nxt is not None:
                pending.append(pool.submit(fn, nxt))
            yield result


# ---------------------------------------------------------------- building messages


def static_transforms(src: KittiSource, frame: int, time_ns: int) -> list[Transform]:
    """Return the sensor tree of a frame: each camera at its optical centre, in velo_link.

    Raw and object data hang velo_link off base_link (the IMU); odometry hangs it off
    camera_gray_left, whose pose in the world the ground-truth poses give.
    """
    return [
        replace(tf, timestamp_ns=time_ns) for tf in _sensor_tree(src.calib_for(frame), src.format)
    ]


@functools.lru_cache(maxsize=1)
def _sensor_tree(calib: RigCalibration, fmt: str) -> tuple[Transform, ...]:
    """Return the static transforms of `calib` (time 0), computed once a calibration.

    A drive has one calibration: its matrices' inverses and quaternions, five a frame,
    were a quarter of convert's main-thread time. Cached by identity (RigCalibration
    compares so), and the cache holds the calibration, so an id is never reused.
    """
    out = []
    if fmt == "odometry":
        out.append(transform_from_matrix(calib.T_cam_velo("00"), CAMERA_FRAMES["00"], LIDAR_FRAME))
    elif calib.T_velo_imu is not None:
        out.append(transform_from_matrix(np.linalg.inv(calib.T_velo_imu), BASE_FRAME, LIDAR_FRAME))
    for cam, frame_id in CAMERA_FRAMES.items():
        if fmt == "odometry" and cam == "00":
            continue
        T_velo_cam = np.linalg.inv(calib.T_cam_velo(cam))
        out.append(transform_from_matrix(T_velo_cam, LIDAR_FRAME, frame_id))
    return tuple(out)


def _location_fix(time_ns: int, p: OxtsPacket) -> LocationFix:
    var = p.pos_accuracy_m**2
    return LocationFix(
        timestamp=build.timestamp(time_ns),
        frame_id=BASE_FRAME,
        latitude=p.lat,
        longitude=p.lon,
        altitude=p.alt,
        position_covariance=[var, 0, 0, 0, var, 0, 0, 0, var],
        position_covariance_type=LocationFix.DIAGONAL_KNOWN,
    )


_TYPE_COLOURS = {
    "Car": (0.2, 0.6, 1.0),
    "Van": (0.2, 0.9, 0.9),
    "Truck": (0.6, 0.4, 1.0),
    "Pedestrian": (1.0, 0.3, 0.3),
    "Person_sitting": (1.0, 0.5, 0.3),
    "Cyclist": (0.3, 1.0, 0.3),
}


def _colour(kind: str, alpha: float) -> Color:
    r, g, b = _TYPE_COLOURS.get(kind, (1.0, 0.9, 0.2))
    return Color(r=r, g=g, b=b, a=alpha)


def _box_pose_velo(label: ObjectLabel, T_velo_cam0: FloatArray) -> FloatArray:
    """Return the 4x4 pose of a label's box centre in velo_link (box x along its heading)."""
    h = label.dimensions[0]
    x, y, z = label.location
    c, s = np.cos(label.rotation_y), np.sin(label.rotation_y)
    R_cam_box = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])  # KITTI's rotation_y about camera Y
    T_cam_box = homogeneous(R_cam_box, [x, y - h / 2, z])  # location is the bottom centre
    # Box axes: x = length (heading), y = height (down), z = width.
    return T_velo_cam0 @ T_cam_box


def _scene_update(time_ns: int, labels: list[ObjectLabel], T_velo_cam0: FloatArray) -> SceneUpdate:
    update = SceneUpdate(
        deletions=[
            SceneEntityDeletion(timestamp=build.timestamp(time_ns), type=SceneEntityDeletion.ALL)
        ]
    )
    for i, label in enumerate(labels):
        T = _box_pose_velo(label, T_velo_cam0)
        q = quaternion_from_matrix(T[:3, :3])
        h, w, length = label.dimensions
        ident = f"{label.type}-{label.track_id if label.track_id >= 0 else i}"
        update.entities.append(
            SceneEntity(
                timestamp=build.timestamp(time_ns),
                frame_id=LIDAR_FRAME,
                id=ident,
                # The class, for the boxes fuse draws in each camera (recording/decode/boxes.py).
                metadata=[KeyValuePair(key="label", value=label.type)],
                cubes=[
                    CubePrimitive(
                        pose=Pose(
                            position=build.vector3(T[:3, 3]), orientation=build.quaternion(q)
                        ),
                        size=build.vector3(np.array([length, h, w])),
                        color=_colour(label.type, 0.4),
                    )
                ],
            )
        )
    return update


def _image_boxes(time_ns: int, labels: list[ObjectLabel]) -> ImageAnnotations:
    out = ImageAnnotations()
    for label in labels:
        left, top, right, bottom = label.bbox
        out.points.append(
            PointsAnnotation(
                timestamp=build.timestamp(time_ns),
                type=PointsAnnotation.LINE_LOOP,
                points=[
                    Point2(x=left, y=top),
                    Point2(x=right, y=top),
                    Point2(x=right, y=bottom),
                    Point2(x=left, y=bottom),
                ],
                outline_color=_colour(label.type, 1.0),
                thickness=2,
            )
        )
        out.texts.append(
            TextAnnotation(
                timestamp=build.timestamp(time_ns),
                position=Point2(x=left, y=max(top - 4, 0)),
                text=label.type,
                font_size=14,
                text_color=_colour(label.type, 1.0),
                background_color=Color(r=0, g=0, b=0, a=0.6),
            )
        )
    return out


class _WithData(NamedTuple):
    """A message whose `data` field (a scan's points, an image's file) is left empty and
    given beside it, so the writer stores the bytes without copying them into the
    message (McapOutput.write_with_bytes): ~1.9 MB a scan, ~0.7 MB a PNG."""

    message: Any
    data: bytes


@dataclass(order=True)
class _Pending:
    time_ns: int
    order: tuple[int, int]
    topic: str = field(compare=False)
    message: Any = field(compare=False)


_TOPIC_ORDER = ["/tf", GPS_TOPIC, LIDAR_TOPIC, OBJECTS_TOPIC]


def _frame_messages(
    src: KittiSource, data: _FrameData, origin: OxtsPacket | None
) -> list[tuple[int, str, Any]]:
    out: list[tuple[int, str, Any]] = []
    times = [x[0] for x in filter(None, [data.velodyne, data.oxts])] + [
        c.time_ns for c in data.cameras
    ]
    t0 = min(times)
    transforms = static_transforms(src, data.index, t0)
    if data.oxts is not None and origin is not None:
        t_oxts, packet = data.oxts
        transforms.insert(
            0, transform_from_matrix(oxts_pose(packet, origin), WORLD_FRAME, BASE_FRAME, t_oxts)
        )
        out.append((t_oxts, GPS_TOPIC, _location_fix(t_oxts, packet)))
    pose = src.poses.get(data.index)
    if pose is not None:
        transforms.insert(0, transform_from_matrix(pose, WORLD_FRAME, CAMERA_FRAMES["00"], t0))
    out.append((t0, TF_TOPIC, build.frame_transforms(transforms)))
    if data.velodyne is not None:
        t, raw, fields = data.velodyne
        out.append((t, LIDAR_TOPIC, _WithData(build.point_cloud(t, LIDAR_FRAME, b"", fields), raw)))
    calib = src.calib_for(data.index)
    for cam in data.cameras:
        frame_id = CAMERA_FRAMES[cam.cam]
        out.append(
            (
                cam.time_ns,
                camera_topic(cam.cam),
                _WithData(build.compressed_image(cam.time_ns, frame_id, b"", cam.fmt), cam.data),
            )
        )
        out.append(
            (
                cam.time_ns,
                calibration_topic(cam.cam),
                build.camera_calibration(
                    cam.time_ns, frame_id, cam.width, cam.height, calib.K(cam.cam)
                ),
            )
        )
    labels = src.labels.get(data.index)
    if labels is not None:
        label_cam = next((c for c in data.cameras if c.cam == src.label_camera), None)
        t_label = label_cam.time_ns if label_cam is not None else t0
        T_velo_cam0 = np.linalg.inv(calib.T_cam0_velo)
        out.append((t_label, OBJECTS_TOPIC, _scene_update(t_label, labels, T_velo_cam0)))
        if label_cam is not None:
            topic = f"/kitti/{CAMERA_FRAMES[src.label_camera]}/objects"
            out.append((t_label, topic, _image_boxes(t_label, labels)))
    return out


# ---------------------------------------------------------------- the command


def _select_cameras(src: KittiSource, wanted: tuple[str, ...] | None) -> tuple[str, ...]:
    if wanted is None:
        return tuple(sorted(src.cameras))
    out = []
    for name in wanted:  # known names: ConvertOptions checked them
        cam = name.strip().zfill(2)
        if cam not in src.cameras:
            have = ", ".join(sorted(src.cameras)) or "none"
            raise UsageError(f"--cameras: {src.path} has no image_{cam} (cameras present: {have})")
        out.append(cam)
    return tuple(out)


def _select_frames(src: KittiSource, frames: tuple[int | None, int | None]) -> list[int]:
    start, stop = frames
    chosen = [f for f in src.frames if (start is None or f >= start) and (stop is None or f < stop)]
    if not chosen:
        first, last = (src.frames[0], src.frames[-1]) if src.frames else (0, -1)
        raise UsageError(
            f"--frames {'' if start is None else start}:{'' if stop is None else stop} selects no "
            f"frame of {src.path} (frames {first}..{last})"
        )
    return chosen


def convert(
    src_path: Path, out: Location | str, options: ConvertOptions = ConvertOptions()
) -> ConvertSummary:
    """Convert a KITTI folder to MCAP; docs/design.md lists the channels written.

    Raises McapfuseError subclasses (nothing is written) on bad input; prints warnings
    for data that is odd but usable.
    """
    src_path, out = Path(src_path), location(out)  # the output may be a URL
    check_output(out, force=options.force, inputs=(src_path,))
    src = open_source(src_path, format=options.format, sequence=options.sequence)
    for message in src.warnings:
        warn(message)
    cameras = _select_cameras(src, options.cameras)
    frames = _select_frames(src, options.frames)
    origin = None
    if src.oxts is not None and src.oxts.files:
        origin = read_oxts(src.oxts.files[min(src.oxts.files)])

    summary = ConvertSummary(output=out, format=src.format, frames=len(frames))
    counts = summary.messages

    def load(frame: int) -> _FrameData:
        return _load_frame(
            src,
            frame,
            cameras,
            options.image_format,
            options.jpeg_quality,
            point_times=options.point_times,
        )

    with McapOutput(
        out,
        compression=options.compression,
        zstd_level=ZSTD_LEVEL,
        zstd_min_match=ZSTD_MIN_MATCH,
        threads=None,
    ) as writer:
        heap: list[_Pending] = []
        seq = 0

        def emit(until_ns: int | None) -> None:
            while heap and (until_ns is None or heap[0].time_ns < until_ns):
                item = heapq.heappop(heap)
                if isinstance(item.message, _WithData):
                    message, payload = item.message
                    writer.write_with_bytes(item.topic, message, "data", payload, item.time_ns)
                else:
                    writer.write(item.topic, item.message, item.time_ns)
                counts[item.topic] = counts.get(item.topic, 0) + 1

        first_time: int | None = None
        for data in progress(
            _prefetch(load, frames, options.threads), total=len(frames), desc="convert"
        ):
            messages = _frame_messages(src, data, origin)
            frame_start = min(t for t, _, _ in messages)
            first_time = frame_start if first_time is None else first_time
            emit(frame_start)
            for t, topic, msg in messages:
                order = _TOPIC_ORDER.index(topic) if topic in _TOPIC_ORDER else len(_TOPIC_ORDER)
                heapq.heappush(heap, _Pending(t, (order, seq), topic, msg))
                seq += 1
        emit(None)
        assert first_time is not None
        for path in src.calib_files:
            writer.attach(path.name, _read_bytes(path), first_time)
        writer.metadata(
            "kitti",
            {
                "format": src.format,
                "name": src.name,
                "source": src.path.name,
                "frames": f"{frames[0]}:{frames[-1] + 1}",
                "frame_count": str(len(frames)),
                "cameras": ",".join(cameras),
                "calibration_files": ",".join(p.name for p in src.calib_files),
            },
        )
        writer.metadata(
            "mcapfuse.run",
            {
                "command": "convert",
                "version": __version__,
                "options": json.dumps(
                    {
                        "format": src.format,
                        "frames": list(options.frames),
                        "cameras": list(cameras),
                        "compression": options.compression,
                        "image_format": options.image_format,
                        "jpeg_quality": options.jpeg_quality,
                    },
                    sort_keys=True,
                ),
            },
        )
    return summary
