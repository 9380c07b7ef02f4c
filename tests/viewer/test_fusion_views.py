"""The fusion's own channels in the viewer: the camera-coloured points in the 3D panel and
the 3D boxes drawn in the camera, each in a small layout of its own panels.

Drive 0052's frames 0-3 laid out as a KITTI tracking sequence (tests/test_fuse_objects.py)
with labels on frames 2 and 3 only, converted and fused with the colored_points view: the
boxes show only where the file is opened at a labelled frame (`time=` in the URL). What
is drawn is judged against the channels' messages decoded from the file, not against the
layout or the viewer.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
import pytest
from conftest import imdecode, read_messages
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from test_fuse_objects import CAMERA, tracking_0052

from mcapfuse.convert import ConvertOptions, convert
from mcapfuse.fuse import FuseOptions, fuse
from mcapfuse.fusion.frame import RenderOptions
from mcapfuse.layout import _colored_settings, _image_panel, _point_cloud_settings
from mcapfuse.messages import ObjectMetrics

from .lichtblick import Site
from .panels import _grid_rgb, off_scene_mask, saturated_share
from .test_lichtblick import LayoutLook, _assert_clean, _open_layout

Pixels = npt.NDArray[np.uint8]
IMAGE = f"/kitti/{CAMERA}/image"
COLORED = f"/fusion/{CAMERA}/colored_points"
BOXES = f"/fusion/{CAMERA}/boxes"
OBJECTS = f"/fusion/{CAMERA}/objects"
LABELLED = range(2, 4)  # of frames 0-3: opened at its start, the file shows no box
SHOWN = 2  # the labelled frame the boxes' view is opened at
# 3D, the Bhattacharyya distance of the drawn points' hue-saturation histogram from that
# of the channel's own RGB: measured 0.15 for the channel (rgba-fields), 0.93 for the
# scan in the layout's turbo colour map.
SAME_COLOURS = 0.4
COLOUR_MAP = 0.7
# Seen from above and behind (the viewer's default looks at the car from one side).
CAMERA_STATE: dict[str, Any] = {
    "distance": 30.0,
    "perspective": True,
    "phi": 50.0,
    "thetaOffset": 90.0,
    "targetOffset": [14.0, 0.0, 0.0],
    "fovy": 45.0,
    "near": 0.5,
    "far": 5000.0,
    "target": [0.0, 0.0, 0.0],
    "targetOrientation": [0.0, 0.0, 0.0, 1.0],
}
BOX_RGB = 30  # a pixel of a box's class colour: within this RGB distance of it
MIN_BOX_COLUMNS = 0.8  # of the columns a class's boxes span (measured 0.91-1.0)
MAX_BARE_COLUMNS = 0.02  # the same, in the bare image (measured 0-0.002)
MAX_STRAY_COLUMNS = 30  # a class's colour beside its boxes: its labels (measured 4-13)


@pytest.fixture(scope="module")
def tracking(site: Site) -> str:
    """The tracking sequence fused with the coloured points (and its boxes and objects)."""
    root = Path(site.data) / "tracking"
    src = tracking_0052(root / "training", labelled=LABELLED)
    convert(src, root / "tracking.mcap", ConvertOptions(sequence="0000"))
    options = FuseOptions(workers=1, render=RenderOptions(views=("colored_points",)))
    fuse(root / "tracking.mcap", site.data / "tracking.mcap", options)
    return "tracking.mcap"


def _open_pair(
    browser: Any,
    site: Site,
    name: str,
    panels: dict[str, dict[str, Any]],
    shot: Path,
    bare: float = 0.0,
    at_ns: int | None = None,
) -> LayoutLook:
    """Open the tracking file with two panels side by side (the first 70 % wide)."""
    first, second = panels
    layout = {
        "configById": panels,
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1.0},
        "layout": {"direction": "row", "first": first, "second": second, "splitPercentage": 70},
    }
    site.put_layout(name, layout)
    url = site.file_view(["tracking.mcap"], name, at_ns)
    seen = _open_layout(browser, url, layout, bare, shot)
    _assert_clean(seen.look, seen.problems, seen.alerts)
    return seen


def _hs_histogram(bgr: Pixels) -> npt.NDArray[np.float32]:
    """Return the hue-saturation histogram (18 x 8 bins, sum 1) of (N, 3) BGR pixels."""
    hsv = cv2.cvtColor(bgr.reshape(-1, 1, 3), cv2.COLOR_BGR2HSV)
    hist = cv2.calcHist([hsv], [0, 1], None, [18, 8], [0, 180, 0, 256])
    return np.asarray(cv2.normalize(hist, None, 1.0, 0.0, cv2.NORM_L1), np.float32)


def test_coloured_points_in_3d_are_the_cameras_colours(
    browser: Any, site: Site, tracking: str, tmp_path: Path
) -> None:
    # The channel alone in the layout's own settings (rgba-fields), beside a control: the
    # scan in the layout's colour map. Each panel's drawn pixels (those off its empty
    # scene) are compared with the RGB fields of the channel's first message.
    grid = {"g": {"layerId": "foxglove.Grid", "visible": True}}
    scene = {"transforms": {"enablePreloading": True}}
    panels: dict[str, dict[str, Any]] = {
        "3D!colored": {"topics": {COLORED: _colored_settings()}, "layers": grid, "scene": scene},
        "3D!colormap": {
            "topics": {"/kitti/velo/points": _point_cloud_settings()},
            "layers": grid,
            "scene": scene,
        },
    }
    for config in panels.values():
        config["cameraState"] = CAMERA_STATE
    seen = _open_pair(browser, site, "colored.json", panels, tmp_path / "colored.png")
    cloud = read_messages(site.data / tracking, COLORED, PointCloud)[0][1]
    assert [f.name for f in cloud.fields][3:] == ["red", "green", "blue", "alpha"]
    rgb = np.frombuffer(cloud.data, np.uint8).reshape(-1, cloud.point_stride)[:, 12:15]
    truth = _hs_histogram(np.ascontiguousarray(rgb[:, ::-1]))
    distance, share = {}, {}
    for panel_id, config in panels.items():
        pixels = seen.look.panel(panel_id).pixels
        drawn = off_scene_mask(pixels, _grid_rgb(config))
        share[panel_id] = float(drawn.mean())
        hist = _hs_histogram(np.ascontiguousarray(pixels[drawn]))
        distance[panel_id] = cv2.compareHist(hist, truth, cv2.HISTCMP_BHATTACHARYYA)
    where = f"(drawn share {share}, distance {distance}; {seen.look.shot})"
    assert share["3D!colored"] >= 0.02, f"the coloured points are not drawn {where}"
    assert distance["3D!colored"] < SAME_COLOURS, f"not the camera's colours {where}"
    assert distance["3D!colormap"] > COLOUR_MAP, f"the control is in the camera's colours {where}"


def _image_rect(pixels: Pixels, width: int, height: int) -> tuple[int, int, float]:
    """Return the left, top and scale of a width x height image an Image panel draws
    whole: scaled to fit the panel, centred."""
    scale = min(pixels.shape[1] / width, pixels.shape[0] / height)
    left = round((pixels.shape[1] - width * scale) / 2)
    top = round((pixels.shape[0] - height * scale) / 2)
    return left, top, scale


def _colour_columns(pixels: Pixels, rgb: tuple[int, int, int]) -> npt.NDArray[np.bool_]:
    """Return, per column of BGR `pixels`, whether one is within BOX_RGB of `rgb`."""
    near = np.linalg.norm(pixels[..., ::-1].astype(float) - np.asarray(rgb, float), axis=2)
    covered: npt.NDArray[np.bool_] = (near < BOX_RGB).any(axis=0)
    return covered


Spans = dict[tuple[int, int, int], npt.NDArray[np.bool_]]


def _spans(boxes: ImageAnnotations, scale: float, width: int) -> Spans:
    """Return, per class colour (RGB 0-255), the columns of the displayed image (`width`
    wide, `scale` image pixels) its boxes' drawn ends span."""
    spans: Spans = {}
    for box in boxes.points:
        c = box.outline_color
        rgb = (round(c.r * 255), round(c.g * 255), round(c.b * 255))
        u = np.array([p.x for p in box.points]) * scale
        span = spans.setdefault(rgb, np.zeros(width, bool))
        span[max(int(np.ceil(u.min())), 0) : int(np.floor(u.max()))] = True
    return spans


def test_boxes_in_the_camera_at_a_labelled_frame(
    browser: Any, site: Site, tracking: str, tmp_path: Path
) -> None:
    # The camera with only the boxes annotation, beside the objects' table, opened 10 ms
    # after labelled frame 2 (at the file's start, frame 0, no box is drawn).
    images = read_messages(site.data / tracking, IMAGE, CompressedImage)
    at_ns = images[SHOWN][0]
    frames = [imdecode(m.data) for _, m in images]
    bare = frames[SHOWN]
    panels = {
        "Image!boxes": _image_panel("boxes", IMAGE, annotations=[BOXES]),
        "Table!objects": {"topicPath": f"{OBJECTS}.objects"},
    }
    share = saturated_share(bare)
    seen = _open_pair(browser, site, "boxes.json", panels, tmp_path / "boxes.png", share, at_ns)
    where = f"({seen.look.shot})"
    pixels = seen.look.panel("Image!boxes").pixels
    left, top, scale = _image_rect(pixels, bare.shape[1], bare.shape[0])
    w, h = round(bare.shape[1] * scale), round(bare.shape[0] * scale)
    drawn = pixels[top : top + h, left : left + w]
    # The frame shown is the labelled one: of the drive's frames, the one nearest.
    apart = [np.abs(cv2.resize(f, (w, h)).astype(int) - drawn).mean() for f in frames]
    assert int(np.argmin(apart)) == SHOWN, f"the frame shown, {apart} apart {where}"
    boxes = dict(read_messages(site.data / tracking, BOXES, ImageAnnotations))[at_ns]
    spans = _spans(boxes, scale, w)
    assert len(spans) == 3, "Car, Truck and Cyclist in three colours"
    resized: Pixels = np.asarray(cv2.resize(bare, (w, h), interpolation=cv2.INTER_AREA))
    for rgb, span in spans.items():
        on, off = _colour_columns(drawn, rgb), _colour_columns(resized, rgb)
        figures = f"{rgb}: {on[span].sum()} drawn, {off[span].sum()} bare of {span.sum()} {where}"
        assert on[span].mean() >= MIN_BOX_COLUMNS, f"no box lines {figures}"
        assert off[span].mean() <= MAX_BARE_COLUMNS, f"the image has the colour {figures}"
        assert (on & ~span).sum() <= MAX_STRAY_COLUMNS, f"lines beside the boxes {figures}"
    # The table: the objects' columns, then each object of frame 2 in a row.
    words = seen.look.panel("Table!objects").text.split()
    metrics = dict(read_messages(site.data / tracking, OBJECTS, ObjectMetrics))[at_ns]
    fields = [f.name for f in metrics.objects[0].DESCRIPTOR.fields]
    assert words[: len(fields)] == fields, where
    for o in metrics.objects:
        row = [o.id, o.label, str(o.points_in_box), str(o.points_in_camera)]
        k = words.index(o.id)
        assert words[k : k + 4] == row, where
        assert float(words[k + 4]) == pytest.approx(o.distance_m), where
