"""The fusion in 3D and objects in every camera, checked against independent computations.

Drive 0052's frames 0-3 are laid out as a KITTI tracking sequence with a label file
written here (boxes placed on the cars, the red truck and the tanker of frame 0, one
behind the camera), converted and fused. Each drawn box is checked against the KITTI
devkit's computeBox3D and projectToImage, written out below from the devkit's
description (corners from h, w, l and ry in rectified camera 0, then P2); each object's
points against a brute-force count in the label's own frame with cv2.projectPoints for
the image; each coloured point against the decoded PNG at cv2.projectPoints' pixel.
"""

from __future__ import annotations

import math
import shutil
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt
import pytest
from conftest import DRIVE_0052, RAW_DATE, imread, read_messages, require
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from kitti_reference import raw_velo_to_image, read_calib
from mcap.reader import make_reader
from mcap.writer import Writer

from mcapfuse.convert import ConvertOptions, convert
from mcapfuse.fuse import FuseOptions, fuse
from mcapfuse.fusion.frame import RenderOptions
from mcapfuse.layout import build_layout
from mcapfuse.messages import ObjectMetrics
from mcapfuse.report import report
from mcapfuse.report_objects import MIN_POINTS

Matrix = npt.NDArray[np.float64]
FRAMES = 4
WIDTH, HEIGHT = 1242, 375
CAMERA = "camera_color_left"
# type, h, w, l, x, y, z (bottom centre, rectified camera 0), ry: on frame 0's objects
# (the tanker's box reaches behind the camera plane; the cyclist, far down the road, has
# few points; the pedestrian stands behind the camera, out of view).
LABELS = [
    ("Car", 1.5, 1.8, 4.3, -3.6, 1.70, 6.3, -1.55),
    ("Car", 1.5, 1.7, 4.0, 0.1, 1.65, 9.0, -1.60),
    ("Truck", 3.0, 2.4, 6.0, -4.2, 1.80, 15.5, -1.62),
    ("Truck", 3.8, 2.6, 16.0, 3.2, 1.70, 4.0, -1.58),
    ("Cyclist", 1.7, 0.6, 1.8, -1.2, 1.60, 38.0, -1.57),
    ("Pedestrian", 1.7, 0.6, 0.8, 0.0, 1.60, -5.0, 0.3),
]
IN_VIEW = LABELS[:5]
IDS = [f"{kind}-{track}" for track, (kind, *_) in enumerate(IN_VIEW)]


def _tracking_calib(path: Path) -> None:
    """Write drive 0052's calibration in the tracking split's format (no colons)."""
    c2c = read_calib(RAW_DATE / "calib_cam_to_cam.txt")
    v2c = read_calib(RAW_DATE / "calib_velo_to_cam.txt")
    i2v = read_calib(RAW_DATE / "calib_imu_to_velo.txt")

    def rt(c: dict[str, Matrix]) -> Matrix:
        return np.hstack([c["R"].reshape(3, 3), c["T"].reshape(3, 1)]).reshape(-1)

    rows = {f"P{i}": c2c[f"P_rect_0{i}"] for i in range(4)}
    rows |= {"R_rect": c2c["R_rect_00"], "Tr_velo_cam": rt(v2c), "Tr_imu_velo": rt(i2v)}
    path.write_text(
        "".join(f"{k} {' '.join(f'{v:.12e}' for v in vals)}\n" for k, vals in rows.items())
    )


def _label_lines(frames: range) -> str:
    lines = []
    for f in frames:
        for track, (kind, h, w, length, x, y, z, ry) in enumerate(LABELS):
            alpha = ry - math.atan2(x, z)
            lines.append(
                f"{f} {track} {kind} 0 0 {alpha:.6f} 0 0 100 100 {h} {w} {length} {x} {y} {z} {ry}"
            )
    return "\n".join(lines) + "\n"


def tracking_0052(root: Path, frames: int = FRAMES, labelled: range | None = None) -> Path:
    """Lay out drive 0052's first frames as tracking sequence 0000 with LABELS on each
    (on those of `labelled` only, when given)."""
    require(DRIVE_0052)
    for sub in ("velodyne/0000", "image_02/0000", "calib", "label_02"):
        (root / sub).mkdir(parents=True)
    for i in range(frames):
        shutil.copy(
            DRIVE_0052 / "velodyne_points" / "data" / f"{i:010d}.bin",
            root / "velodyne" / "0000" / f"{i:06d}.bin",
        )
        shutil.copy(
            DRIVE_0052 / "image_02" / "data" / f"{i:010d}.png",
            root / "image_02" / "0000" / f"{i:06d}.png",
        )
    _tracking_calib(root / "calib" / "0000.txt")
    (root / "label_02" / "0000.txt").write_text(
        _label_lines(range(frames) if labelled is None else labelled)
    )
    return root


# -- the devkit, written out independently ---------------------------------------------


def devkit_corners(
    h: float, w: float, length: float, x: float, y: float, z: float, ry: float
) -> Matrix:
    """computeBox3D: the (3, 8) corners in rectified camera 0."""
    R = np.array([[math.cos(ry), 0, math.sin(ry)], [0, 1, 0], [-math.sin(ry), 0, math.cos(ry)]])
    xc = [length / 2, length / 2, -length / 2, -length / 2] * 2
    yc = [0.0] * 4 + [-h] * 4
    zc = [w / 2, -w / 2, -w / 2, w / 2] * 2
    corners: Matrix = R @ np.array([xc, yc, zc]) + np.array([[x], [y], [z]])
    return corners


def project_to_image(corners: Matrix, P: Matrix) -> Matrix:
    """projectToImage: the (2, n) pixels of (3, n) points through the 3x4 P."""
    h = P @ np.vstack([corners, np.ones(corners.shape[1])])
    pixels: Matrix = h[:2] / h[2]
    return pixels


def velo_to_rect(xyz: Matrix) -> Matrix:
    """Return (N, 3) velodyne points in rectified camera 0 (R_rect_00 Tr_velo_to_cam)."""
    c2c = read_calib(RAW_DATE / "calib_cam_to_cam.txt")
    v2c = read_calib(RAW_DATE / "calib_velo_to_cam.txt")
    rect: Matrix = (xyz @ v2c["R"].reshape(3, 3).T + v2c["T"]) @ c2c["R_rect_00"].reshape(3, 3).T
    return rect


def p2() -> Matrix:
    return read_calib(RAW_DATE / "calib_cam_to_cam.txt")["P_rect_02"].reshape(3, 4)


def cv2_pixels(rect: Matrix) -> Matrix:
    """Return cv2.projectPoints' (N, 2) pixels of rectified camera 0 points in camera 2."""
    P = p2()
    K = P[:, :3]
    t = np.linalg.solve(K, P[:, 3])  # P = K [I | t]
    uv, _ = cv2.projectPoints(rect.reshape(-1, 1, 3), np.zeros(3), t, K, None)
    pixels: Matrix = np.asarray(uv, np.float64).reshape(-1, 2)
    return pixels


def in_image(rect: Matrix, uv: Matrix) -> npt.NDArray[np.bool_]:
    """In front of camera 2 (Z > 0 there) and inside the image, as fuse counts a point."""
    z2 = rect[:, 2] + np.linalg.solve(p2()[:, :3], p2()[:, 3])[2]
    inside: npt.NDArray[np.bool_] = (
        (z2 > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < WIDTH) & (uv[:, 1] >= 0) & (uv[:, 1] < HEIGHT)
    )
    return inside


def scan(frame: int) -> Matrix:
    path = DRIVE_0052 / "velodyne_points" / "data" / f"{frame:010d}.bin"
    points: Matrix = np.fromfile(path, np.float32).reshape(-1, 4)[:, :3].astype(np.float64)
    return points


def in_label_box(
    rect: Matrix, label: tuple[str, float, float, float, float, float, float, float]
) -> npt.NDArray[np.bool_]:
    """Brute force: points of rectified camera 0 inside the label's box, in its own frame."""
    _, h, w, length, x, y, z, ry = label
    d = rect - np.array([x, y, z])
    c, s = math.cos(ry), math.sin(ry)
    # The box's x axis is R e_x = (c, 0, -s), its z axis R e_z = (s, 0, c).
    along = d[:, 0] * c - d[:, 2] * s
    across = d[:, 0] * s + d[:, 2] * c
    inside: npt.NDArray[np.bool_] = (
        (np.abs(along) <= length / 2) & (np.abs(across) <= w / 2) & (d[:, 1] <= 0) & (d[:, 1] >= -h)
    )
    return inside


# -- the fused file --------------------------------------------------------------------


@pytest.fixture(scope="module")
def fused(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    root = tmp_path_factory.mktemp("tracking")
    src = tracking_0052(root / "training")
    converted = root / "tracking.mcap"
    convert(src, converted, ConvertOptions(sequence="0000"))
    out = root / "fused.mcap"
    views = ("overlay", "points", "colored_points")
    fuse(converted, out, FuseOptions(workers=1, render=RenderOptions(views=views)))
    yield out


def test_box_corners_equal_the_devkit_projection(fused: Path) -> None:
    frames = read_messages(fused, f"/fusion/{CAMERA}/boxes", ImageAnnotations)
    assert len(frames) == FRAMES
    P = p2()
    for _, message in frames:
        # The pedestrian is behind the camera: the others drawn, in the label file's order.
        assert [t.text for t in message.texts] == [label[0] for label in IN_VIEW]
        for label, drawn in zip(IN_VIEW, message.points, strict=True):
            corners = devkit_corners(*label[1:])
            pixels = project_to_image(corners, P).T
            ends = np.array([[p.x, p.y] for p in drawn.points])
            assert len(ends) % 2 == 0 and len(ends) > 0
            visible = (corners[2] > 0.1) & in_image(corners.T, pixels)
            # Each corner in front and in the image is an end of a drawn edge, within 1 px.
            for corner in pixels[visible]:
                assert np.min(np.linalg.norm(ends - corner, axis=1)) < 1.0, (label, corner)
            if label[3] < 10 and np.all(corners[2] > 0.1):  # wholly in front: every end a
                # corner or on the image's border (an edge clipped there)
                on_border = (
                    (np.abs(ends[:, 0]) < 1e-6)
                    | (np.abs(ends[:, 0] - WIDTH) < 1e-6)
                    | (np.abs(ends[:, 1]) < 1e-6)
                    | (np.abs(ends[:, 1] - HEIGHT) < 1e-6)
                )
                near = np.min(np.linalg.norm(ends[:, None] - pixels[None], axis=2), axis=1) < 1.0
                assert np.all(near | on_border), label


def test_an_edge_through_the_camera_plane_is_clipped_not_dropped(fused: Path) -> None:
    _, message = read_messages(fused, f"/fusion/{CAMERA}/boxes", ImageAnnotations)[0]
    tanker = LABELS[3]
    corners = devkit_corners(*tanker[1:])
    assert np.any(corners[2] < 0) and np.any(corners[2] > 0)  # the label crosses the plane
    ends = np.array([[p.x, p.y] for p in message.points[3].points])
    # The long edges that cross the plane run to the image's border (they are cut at
    # Z = 0.01 m, far beyond the image): some drawn end lies on the border.
    on_border = (ends[:, 0] <= 1e-6) | (ends[:, 0] >= WIDTH - 1e-6) | (ends[:, 1] >= HEIGHT - 1e-6)
    assert np.any(on_border)


def test_object_points_equal_a_brute_force_count(fused: Path) -> None:
    frames = read_messages(fused, f"/fusion/{CAMERA}/objects", ObjectMetrics)
    assert [m.frame_index for _, m in frames] == list(range(FRAMES))
    P = p2()
    cam2 = np.linalg.solve(P[:, :3], P[:, 3])  # camera 2's centre is at -t in camera 0
    for _, message in frames:
        rect = velo_to_rect(scan(message.frame_index))
        uv = cv2_pixels(rect)
        seen = in_image(rect, uv)
        assert [o.id for o in message.objects] == IDS
        for label, counted in zip(IN_VIEW, message.objects, strict=True):
            inside = in_label_box(rect, label)
            assert counted.label == label[0]
            assert counted.points_in_box == np.count_nonzero(inside)
            assert counted.points_in_camera == np.count_nonzero(inside & seen)
            centre = np.array(label[4:7]) - [0, label[1] / 2, 0]
            assert counted.distance_m == pytest.approx(np.linalg.norm(centre + cam2), abs=1e-6)
    # The tanker reaches out of the image: not all its points are in it.
    last = frames[0][1].objects[3]
    assert last.points_in_camera < last.points_in_box


def test_colored_points_are_the_image_pixels(fused: Path) -> None:
    frames = read_messages(fused, f"/fusion/{CAMERA}/colored_points", PointCloud)
    assert len(frames) == FRAMES
    for i, (_, cloud) in enumerate(frames):
        assert cloud.frame_id == "velo_link" and cloud.point_stride == 16
        names = [(f.name, f.offset) for f in cloud.fields]
        assert names == [
            ("x", 0),
            ("y", 4),
            ("z", 8),
            ("red", 12),
            ("green", 13),
            ("blue", 14),
            ("alpha", 15),
        ]
        raw = np.frombuffer(cloud.data, np.uint8).reshape(-1, 16)
        xyz = raw[:, :12].copy().view(np.float32).astype(np.float64)
        rgba = raw[:, 12:]
        image = imread(DRIVE_0052 / "image_02" / "data" / f"{i:010d}.png")
        # Exactly the points cv2.projectPoints puts in the image, in the scan's order.
        rect_all = velo_to_rect(scan(i))
        seen = in_image(rect_all, cv2_pixels(rect_all))
        assert np.array_equal(xyz, scan(i)[seen].astype(np.float32).astype(np.float64))
        uv = cv2_pixels(velo_to_rect(xyz))
        col, row = np.floor(uv[:, 0]).astype(int), np.floor(uv[:, 1]).astype(int)
        expected = image[row, col][:, ::-1]  # BGR to RGB
        assert np.array_equal(rgba[:, :3], expected)
        assert np.all(rgba[:, 3] == 255)


def _with_extra_boxes(src: Path, out: Path) -> None:
    """Copy `src` and add a SceneUpdate channel whose box is in a frame with no transform."""
    update = SceneUpdate()
    entity = update.entities.add(frame_id="nowhere", id="ghost")
    cube = entity.cubes.add()
    cube.size.x = cube.size.y = cube.size.z = 1.0
    cube.pose.orientation.w = 1.0
    with src.open("rb") as f, out.open("wb") as g:
        reader = make_reader(f)
        writer = Writer(g)
        writer.start()
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        first = None
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            assert schema is not None
            if schema.id not in schemas:
                schemas[schema.id] = writer.register_schema(
                    schema.name, schema.encoding, schema.data
                )
            if channel.id not in channels:
                channels[channel.id] = writer.register_channel(
                    channel.topic, channel.message_encoding, schemas[schema.id]
                )
            if channel.topic == "/kitti/objects":
                if first is None:
                    first = writer.register_channel(
                        "/ghost/objects", "protobuf", schemas[schema.id]
                    )
                entity.timestamp.CopyFrom(
                    SceneUpdate.FromString(message.data).entities[0].timestamp
                )
                writer.add_message(
                    first, message.log_time, update.SerializeToString(), message.log_time
                )
            writer.add_message(
                channels[channel.id], message.log_time, message.data, message.publish_time
            )
        writer.finish()


def test_a_box_with_no_transform_is_left_out_and_said_once(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src = tracking_0052(tmp_path / "training", frames=2)
    converted = tmp_path / "tracking.mcap"
    convert(src, converted, ConvertOptions(sequence="0000"))
    extra = tmp_path / "extra.mcap"
    _with_extra_boxes(converted, extra)
    out = tmp_path / "fused.mcap"
    capsys.readouterr()
    fuse(extra, out, FuseOptions(workers=1))
    err = capsys.readouterr().err
    ghost = [line for line in err.splitlines() if "/ghost/objects" in line]
    assert len(ghost) == 1 and "2 boxes in frame 'nowhere' left out" in ghost[0], err
    for _, message in read_messages(out, f"/fusion/{CAMERA}/objects", ObjectMetrics):
        assert [o.id for o in message.objects] == IDS


def test_the_report_lists_the_objects_with_few_points(fused: Path) -> None:
    fewest: dict[str, tuple[int, int]] = {}  # id -> (fewest points in the image, frame)
    for frame in range(FRAMES):
        rect = velo_to_rect(scan(frame))
        seen = in_image(rect, cv2_pixels(rect))
        for ident, label in zip(IDS, IN_VIEW, strict=True):
            n = int(np.count_nonzero(in_label_box(rect, label) & seen))
            if ident not in fewest or n < fewest[ident][0]:
                fewest[ident] = (n, frame)
    expected = sorted((n, i, f) for i, (n, f) in fewest.items() if n < MIN_POINTS)
    assert expected, "the cyclist has fewer than MIN_POINTS points"
    table = report(fused).summary[CAMERA]["objects"]
    assert table["objects"] == len(IDS)
    got = [(e["min_points_in_camera"], e["id"], e["frame_index"]) for e in table["few_points"]]
    assert got == expected
    assert f"objects with fewer than {MIN_POINTS} LiDAR points" in report(fused).text


def test_the_layout_shows_the_boxes_and_the_objects_table(fused: Path) -> None:
    layout = build_layout(fused)
    panels = layout["configById"]
    (camera,) = [
        c
        for c in panels.values()
        if c.get("imageMode", {}).get("imageTopic") == "/kitti/camera_color_left/image"
    ]
    assert set(camera["imageMode"]["annotations"]) == {
        f"/fusion/{CAMERA}/points",
        f"/fusion/{CAMERA}/boxes",
    }
    tables = [c for pid, c in panels.items() if pid.startswith("Table!")]
    assert [t["topicPath"] for t in tables] == [f"/fusion/{CAMERA}/objects.objects"]


@pytest.fixture(scope="module")
def two_cameras(both_cameras_0052: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("two_cameras") / "fused.mcap"
    fuse(
        both_cameras_0052,
        out,
        FuseOptions(workers=1, render=RenderOptions(views=("colored_points",))),
    )
    return out


@pytest.mark.parametrize(
    ("cam", "name", "folder"), [("00", "camera_gray_left", "image_00"), ("02", CAMERA, "image_02")]
)
def test_each_camera_colours_the_points_it_sees(
    two_cameras: Path, cam: str, name: str, folder: str
) -> None:
    P = raw_velo_to_image(RAW_DATE, cam)  # the devkit's P_rect_0c R_rect_00 Tr_velo_to_cam
    frames = read_messages(two_cameras, f"/fusion/{name}/colored_points", PointCloud)
    assert len(frames) == (10 if cam == "00" else 40)
    for i, (_, cloud) in enumerate(frames[:: len(frames) // 5]):
        index = i * (len(frames) // 5)
        xyz = scan(index)
        h = np.hstack([xyz, np.ones((len(xyz), 1))]) @ P.T
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = h[:, :2] / h[:, 2:3]
        seen = (
            (h[:, 2] > 0)
            & (uv[:, 0] >= 0)
            & (uv[:, 0] < WIDTH)
            & (uv[:, 1] >= 0)
            & (uv[:, 1] < HEIGHT)
        )
        raw = np.frombuffer(cloud.data, np.uint8).reshape(-1, 16)
        assert np.array_equal(raw[:, :12].copy().view(np.float32), xyz[seen].astype(np.float32))
        image = imread(DRIVE_0052 / folder / "data" / f"{index:010d}.png")
        col, row = np.floor(uv[seen, 0]).astype(int), np.floor(uv[seen, 1]).astype(int)
        assert np.array_equal(raw[:, 12:15], image[row, col][:, ::-1])
        if cam == "00":  # a grey camera: red = green = blue
            assert np.array_equal(raw[:, 12], raw[:, 14])


def test_boxes_pair_with_the_image_of_their_stamp(tmp_path: Path) -> None:
    src = tracking_0052(tmp_path / "training", frames=3, labelled=range(1, 2))
    converted = tmp_path / "tracking.mcap"
    convert(src, converted, ConvertOptions(sequence="0000"))
    out = tmp_path / "fused.mcap"
    fuse(converted, out, FuseOptions(workers=1, render=RenderOptions(views=("points",))))
    # Frames 0 and 2 are 100 ms from frame 1's boxes (beyond --max-sync-ms 50): none drawn,
    # but an (empty) message each, for a synchronized panel and a table of every frame.
    boxes = read_messages(out, f"/fusion/{CAMERA}/boxes", ImageAnnotations)
    objects = read_messages(out, f"/fusion/{CAMERA}/objects", ObjectMetrics)
    assert [len(m.points) for _, m in boxes] == [0, len(IN_VIEW), 0]
    assert [[o.id for o in m.objects] for _, m in objects] == [[], IDS, []]
    images = read_messages(converted, f"/kitti/{CAMERA}/image", CompressedImage)
    assert [t for t, _ in boxes] == [t for t, _ in objects] == [t for t, _ in images]
