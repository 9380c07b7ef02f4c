"""Boxes in a camera (fusion.objects) and their decoders, against hand-worked geometry,
OpenCV's fisheye projection and ROS 2 messages serialised by rosbags."""

from __future__ import annotations

import math
from io import BytesIO
from typing import Any

import cv2
import numpy as np
import pytest
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from mcap.reader import make_reader
from mcap.writer import Writer
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore

from mcapfuse.errors import RecordingError
from mcapfuse.fusion.objects import LENS_SAMPLES, NEAR_M, box_segments, points_in_box
from mcapfuse.recording import decode_message, kind_of
from mcapfuse.types import Box3D, Boxes, CameraModel

K = np.array([[400.0, 0, 640], [0, 400.0, 360], [0, 0, 1]])


def _box(
    centre: tuple[float, float, float], size: tuple[float, float, float], yaw: float = 0.0
) -> Box3D:
    c, s = math.cos(yaw), math.sin(yaw)
    pose = np.eye(4)
    pose[:3, :3] = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    pose[:3, 3] = centre
    return Box3D(id="b", label="Car", frame_id="cam", pose=pose, size=np.array(size))


def test_points_in_box_match_a_hand_count() -> None:
    # After a 90-degree yaw the box's x (2 m) runs along -z, its z (4 m) along x.
    box = _box((1.0, 0.0, 5.0), (2.0, 1.0, 4.0), yaw=math.pi / 2)
    pts = np.array(
        [
            [1.0, 0.0, 5.0],  # centre
            [2.9, 0.4, 5.9],  # inside: |dx| 1.9 <= 2, |dz| 0.9 <= 1
            [3.1, 0.0, 5.0],  # outside along x
            [1.0, 0.0, 6.1],  # outside along z
            [1.0, 0.6, 5.0],  # outside along y
            [3.0, 0.5, 6.0],  # on a corner: faces count
            [np.nan, 0.0, 5.0],
        ],
        np.float32,
    )
    assert points_in_box(pts, box).tolist() == [True, True, False, False, False, True, False]


def test_an_edge_through_the_camera_plane_ends_where_it_crosses_it() -> None:
    # An image wide enough to hold the cut ends: nothing is clipped at its border.
    wide = np.array([[400.0, 0, 5e4], [0, 400.0, 5e4], [0, 0, 1]])
    pinhole = CameraModel(frame_id="cam", width=100_000, height=100_000, K=wide)
    # A thin box from z = -1 to z = 3 at x = 0.5, y = 0.2: its four long edges cross the plane.
    box = _box((0.5, 0.2, 1.0), (0.2, 0.2, 4.0))
    pieces = box_segments(box, np.eye(4), pinhole)
    assert len(pieces) == 8  # the face at z = 3, the 4 long edges cut; the face at z = -1 gone
    cut = sorted(tuple(p[0].tolist()) for p in pieces if abs(p[0, 0] - 5e4) > 1000)
    # The cut ends are the long edges at Z = NEAR_M: u = cx + fx X / NEAR_M, by hand.
    expected = sorted(
        (5e4 + 400 * x / NEAR_M, 5e4 + 400 * y / NEAR_M) for x in (0.4, 0.6) for y in (0.1, 0.3)
    )
    assert np.allclose(cut, expected, atol=1e-6)


def test_fisheye_edges_bend_as_opencv_projects_them() -> None:
    D = np.array([0.05, -0.01, 0.002, 0.0])
    fisheye = CameraModel(
        frame_id="cam", width=1280, height=720, K=K, D=D, distortion_model="equidistant"
    )
    box = _box((0.3, 0.1, 4.0), (3.0, 1.5, 2.0), yaw=0.4)
    pieces = box_segments(box, np.eye(4), fisheye)
    assert len(pieces) == 12 * LENS_SAMPLES  # every piece in front and in the image
    corners = (
        np.array(
            [
                [sx, sy, sz]
                for sx, sy, sz in [
                    (-1, -1, -1),
                    (1, -1, -1),
                    (1, 1, -1),
                    (-1, 1, -1),
                    (-1, -1, 1),
                    (1, -1, 1),
                    (1, 1, 1),
                    (-1, 1, 1),
                ]
            ]
        )
        * np.array([1.5, 0.75, 1.0])
        @ box.pose[:3, :3].T
        + box.pose[:3, 3]
    )
    a, b = corners[0], corners[1]  # the first edge: LENS_SAMPLES pieces along it
    t = np.linspace(0, 1, LENS_SAMPLES + 1)[:, None]
    samples = (a + t * (b - a)).reshape(-1, 1, 3)
    uv, _ = cv2.fisheye.projectPoints(samples, np.zeros(3), np.zeros(3), K, D)
    uv = uv.reshape(-1, 2)
    drawn = np.array([p[0] for p in pieces[:LENS_SAMPLES]] + [pieces[LENS_SAMPLES - 1][1]])
    assert np.max(np.abs(drawn - uv)) < 1e-6
    # Bent: the middle sample is off the chord between the edge's ends by over a pixel.
    chord = uv[-1] - uv[0]
    mid = uv[LENS_SAMPLES // 2] - uv[0]
    assert abs(chord[0] * mid[1] - chord[1] * mid[0]) / np.linalg.norm(chord) > 1.0


def _recording(
    topic: str, schema_name: str, encoding: str, schema: bytes, data: bytes
) -> list[Any]:
    buffer = BytesIO()
    writer = Writer(buffer)
    writer.start()
    sid = writer.register_schema(schema_name, encoding, schema)
    cid = writer.register_channel(topic, "cdr" if encoding == "ros2msg" else "protobuf", sid)
    writer.add_message(cid, log_time=7, data=data, publish_time=7)
    writer.finish()
    buffer.seek(0)
    return list(make_reader(buffer).iter_messages())


VISION_MSGS = {
    "vision_msgs/msg/Detection3DArray": (
        "std_msgs/Header header\nvision_msgs/Detection3D[] detections\n"
    ),
    "vision_msgs/msg/Detection3D": (
        "std_msgs/Header header\nvision_msgs/ObjectHypothesisWithPose[] results\n"
        "vision_msgs/BoundingBox3D bbox\nstring id\n"
    ),
    "vision_msgs/msg/ObjectHypothesisWithPose": (
        "vision_msgs/ObjectHypothesis hypothesis\ngeometry_msgs/PoseWithCovariance pose\n"
    ),
    "vision_msgs/msg/ObjectHypothesis": "string class_id\nfloat64 score\n",
    "vision_msgs/msg/BoundingBox3D": "geometry_msgs/Pose center\ngeometry_msgs/Vector3 size\n",
}


def _vision_store() -> Typestore:
    from rosbags.typesys import get_types_from_msg

    store = get_typestore(Stores.ROS2_HUMBLE)
    for name, text in VISION_MSGS.items():
        store.register(get_types_from_msg(text, name))
    return store


def test_detection3d_array_decodes_to_boxes() -> None:
    store = _vision_store()
    T = store.types
    Header, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
    geo = {
        n: T[f"geometry_msgs/msg/{n}"]
        for n in ("Pose", "Point", "Quaternion", "Vector3", "PoseWithCovariance")
    }
    half = math.sqrt(0.5)
    pose = geo["Pose"](
        position=geo["Point"](x=5.0, y=1.0, z=0.5),
        orientation=geo["Quaternion"](x=0.0, y=0.0, z=half, w=half),
    )
    hypothesis = T["vision_msgs/msg/ObjectHypothesisWithPose"](
        hypothesis=T["vision_msgs/msg/ObjectHypothesis"](class_id="car", score=0.9),
        pose=geo["PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
    )
    det = T["vision_msgs/msg/Detection3D"](
        header=Header(stamp=Time(sec=0, nanosec=0), frame_id=""),
        results=[hypothesis],
        bbox=T["vision_msgs/msg/BoundingBox3D"](
            center=pose, size=geo["Vector3"](x=4.0, y=2.0, z=1.5)
        ),
        id="track-7",
    )
    array = T["vision_msgs/msg/Detection3DArray"](
        header=Header(stamp=Time(sec=3, nanosec=25), frame_id="/base_link"), detections=[det]
    )
    name = "vision_msgs/msg/Detection3DArray"
    msgdef, _ = store.generate_msgdef(name, ros_version=2)
    records = _recording(
        "/detections", name, "ros2msg", msgdef.encode(), bytes(store.serialize_cdr(array, name))
    )
    assert kind_of(name) == "boxes"
    boxes = decode_message(*records[0])
    assert isinstance(boxes, Boxes) and boxes.timestamp_ns == 3_000_000_025
    (box,) = boxes.boxes
    assert (box.id, box.label, box.frame_id) == ("track-7", "car", "base_link")
    assert box.size.tolist() == [4.0, 2.0, 1.5]
    # 90 degrees about z: the box's x axis along the frame's y.
    assert np.allclose(box.pose[:3, 0], [0, 1, 0]) and box.pose[:3, 3].tolist() == [5.0, 1.0, 0.5]


def _scene_update(size: float) -> SceneUpdate:
    update = SceneUpdate()
    entity = update.entities.add(frame_id="velo_link", id="Van-3")
    entity.timestamp.seconds = 2
    cube = entity.cubes.add()
    cube.size.x, cube.size.y, cube.size.z = 4.0, 2.0, size
    cube.pose.orientation.w = 1.0
    cube.color.r = 1.0
    return update


def _foxglove(update: SceneUpdate) -> list[Any]:
    from google.protobuf.descriptor_pb2 import FileDescriptorSet

    fds = FileDescriptorSet()
    seen: set[str] = set()

    def add(fd: Any) -> None:
        if fd.name in seen:
            return
        seen.add(fd.name)
        for dep in fd.dependencies:
            add(dep)
        fd.CopyToProto(fds.file.add())

    add(SceneUpdate.DESCRIPTOR.file)
    return _recording(
        "/objects",
        "foxglove.SceneUpdate",
        "protobuf",
        fds.SerializeToString(),
        update.SerializeToString(),
    )


def test_scene_update_cubes_decode_to_boxes() -> None:
    boxes = decode_message(*_foxglove(_scene_update(1.5))[0])
    assert isinstance(boxes, Boxes) and boxes.timestamp_ns == 2_000_000_000
    (box,) = boxes.boxes
    # No label in the metadata: the id up to its last "-".
    assert (box.id, box.label, box.frame_id, box.colour) == (
        "Van-3",
        "Van",
        "velo_link",
        (1.0, 0.0, 0.0),
    )
    assert box.size.tolist() == [4.0, 2.0, 1.5]


def test_a_negative_box_size_is_an_error_naming_the_topic() -> None:
    with pytest.raises(RecordingError, match=r"'/objects'.*box size"):
        decode_message(*_foxglove(_scene_update(-1.0))[0])
