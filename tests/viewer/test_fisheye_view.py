"""A fisheye camera in the viewer, as a user meets it: the point cloud projected into the
Image panel by the viewer itself, and the panel of our layout.

The recording: one camera through an equidistant (OpenCV fisheye) lens, `kannala_brandt`
as Foxglove names it, and a control camera beside it, the same image through a pinhole
(`plumb_bob`, D zero); a LiDAR scan of 27 points 10 m away, up to 60 degrees off the
optical axis, where a fisheye and a pinhole put a point up to 90 px apart. Each dot drawn
is found on the screenshot and compared with where OpenCV puts its point
(cv2.fisheye.projectPoints for the fisheye, cv2.projectPoints for the pinhole).

Lichtblick 66adecb (../shared/tools/lichtblick) builds its camera model only for "",
`plumb_bob` and `rational_polynomial` (any other name, whatever D, throws "Unrecognized
distortion_model"; an extension may register more), so an Image panel given the
fisheye's calibration draws no point at all and says so in its settings; our layout gives
that panel mcapfuse's own points annotation instead.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
import pytest
from conftest import imdecode

from mcapfuse.fuse import FuseOptions, fuse
from mcapfuse.fusion.frame import RenderOptions
from mcapfuse.layout import build_layout

from .lichtblick import Look, Site, alerts, open_page, take_look
from .test_lichtblick import ALERTS_TAB, _alerts

Pixels = npt.NDArray[np.uint8]
WIDTH, HEIGHT = 1242, 375
K = np.array([[400.0, 0.0, 621.0], [0.0, 400.0, 187.5], [0.0, 0.0, 1.0]])
D = (-0.02, 0.003, -0.0004, 0.00002)  # k1..k4, OpenCV's fisheye
RANGE_M = 10.0
AZIMUTHS_DEG = (-60, -45, -30, -15, 0, 15, 30, 45, 60)
ELEVATIONS_DEG = (-15, 0, 15)
THICKNESS = 4.0  # our annotation's points: squares of 8 image pixels
CLOUD_POINT_PX = 8  # the viewer's own points (pointSize, screen pixels)
NEAR_PX = 3.0  # a dot's centre from OpenCV's pixel, at most (image pixels)
APART_PX = 20.0  # the pinhole's dots from the fisheye's pixels, at least (median)
LOOK_TIMEOUT_S = 90.0  # for a loaded page to draw every panel
LOOK_EVERY_MS = 1000
FISHEYE_REFUSED = 'Unrecognized distortion_model "kannala_brandt"'


def _scan() -> npt.NDArray[np.float32]:
    """The 27 points (x, y, z, intensity) in the camera's frame (+z ahead, +y down)."""
    rows = []
    for az in map(math.radians, AZIMUTHS_DEG):
        for el in map(math.radians, ELEVATIONS_DEG):
            d = (math.sin(az) * math.cos(el), math.sin(el), math.cos(az) * math.cos(el))
            rows.append([RANGE_M * c for c in d] + [1.0])
    return np.asarray(rows, np.float32)


def _striped() -> bytes:
    """A grey image with stripes (no saturated pixel; the panel checks need some texture)."""
    img = np.full((HEIGHT, WIDTH, 3), 90, np.uint8)
    img[::6] = 170
    ok, png = cv2.imencode(".png", img)
    assert ok
    return bytes(png.tobytes())


def opencv_pixels(fisheye: bool, inside_only: bool = True) -> npt.NDArray[np.float64]:
    """Where OpenCV puts the scan's points: (M, 2) pixels of those that land in the image
    (`inside_only`), else of all 27, in the scan's order."""
    xyz = _scan()[:, :3].astype(np.float64).reshape(-1, 1, 3)
    zero = np.zeros(3)
    if fisheye:
        uv, _ = cv2.fisheye.projectPoints(xyz, zero, zero, K, np.asarray(D))
    else:
        uv, _ = cv2.projectPoints(xyz, zero, zero, K, np.zeros(5))
    uv = np.asarray(uv, np.float64).reshape(-1, 2)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < WIDTH) & (uv[:, 1] >= 0) & (uv[:, 1] < HEIGHT)
    return uv[inside] if inside_only else uv


def _write_recording(path: Path) -> None:
    """Two frames of the scan seen by both cameras (each at the LiDAR's origin, looking
    along its +z): "cam" through the fisheye, "other" through the pinhole."""
    from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration

    from mcapfuse.messages import timestamp
    from mcapfuse.recording.build import compressed_image, frame_transforms, point_cloud
    from mcapfuse.recording.writer import McapOutput
    from mcapfuse.types import Transform

    image = _striped()
    lenses = {"cam": ("kannala_brandt", D), "other": ("plumb_bob", (0.0,) * 5)}
    with McapOutput(path) as w:
        for i in range(2):
            t = 10**18 + i * 10**8
            tfs = [Transform(t, "lidar", c, np.zeros(3), np.array([0, 0, 0, 1.0])) for c in lenses]
            w.write("/tf", frame_transforms(tfs), t)
            w.write("/lidar/points", point_cloud(t, "lidar", _scan().tobytes()), t)
            for cam, (model, coefficients) in lenses.items():
                w.write(f"/{cam}/image", compressed_image(t, cam, image, "png"), t)
                calibration = CameraCalibration(
                    timestamp=timestamp(t),
                    frame_id=cam,
                    width=WIDTH,
                    height=HEIGHT,
                    distortion_model=model,
                    D=list(coefficients),
                    K=K.ravel().tolist(),
                    R=np.eye(3).ravel().tolist(),
                    P=np.hstack([K, np.zeros((3, 1))]).ravel().tolist(),
                )
                w.write(f"/{cam}/calibration", calibration, t)


@pytest.fixture(scope="module")
def fisheye(site: Site) -> str:
    """The two-camera recording, fused with big points, and its layout (fisheye.json)."""
    root = Path(site.data)
    _write_recording(root / "fisheye_raw.mcap")
    render = RenderOptions(views=("points",), annotation_thickness=THICKNESS)
    fuse(root / "fisheye_raw.mcap", root / "fisheye.mcap", FuseOptions(workers=1, render=render))
    (root / "fisheye.json").write_text(json.dumps(build_layout(root / "fisheye.mcap")))
    return "fisheye.mcap"


def image_rect(pixels: Pixels) -> tuple[float, float, float, float]:
    """Return the left, top, and horizontal and vertical scale of the striped image as an
    Image panel draws it, measured on its picture: the bounding box of the largest
    connected area of the image's greys (the panel around it is white or light)."""
    p = pixels.astype(int)
    hi, lo = p.max(axis=2), p.min(axis=2)
    grey = ((hi - lo < 6) & (hi >= 80) & (hi <= 180)).astype(np.uint8)
    n, _, stats, _ = cv2.connectedComponentsWithStats(grey, connectivity=8)
    assert n > 1, "no image drawn"
    x, y, w, h, area = stats[1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))]
    assert area > 0.5 * w * h and w > 100, "no image drawn"
    return float(x), float(y), w / WIDTH, h / HEIGHT


def dots(pixels: Pixels) -> npt.NDArray[np.float64]:
    """Return the centres (K, 2), in image pixels, of the dots an Image panel draws over
    the striped image: blobs of 4 pixels or more, inside the image, that are not its
    greys (channels within 20 of each other, values 70-200), whatever their colour."""
    left, top, sx, sy = image_rect(pixels)
    x0, y0 = round(left) + 1, round(top) + 1  # one pixel in: the rim blends with the panel
    x1, y1 = round(left + WIDTH * sx) - 1, round(top + HEIGHT * sy) - 1
    p = pixels[y0:y1, x0:x1].astype(int)
    hi, lo = p.max(axis=2), p.min(axis=2)
    mask = ((hi - lo >= 20) | (hi < 70) | (hi > 200)).astype(np.uint8)
    n, _, stats, centres = cv2.connectedComponentsWithStats(mask, connectivity=8)
    big = stats[1:n, cv2.CC_STAT_AREA] >= 4
    # A pixel's centre is at +0.5 on screen; pixel u's centre at u + 0.5 in the image.
    screen = centres[1:n][big] + (x0 + 0.5, y0 + 0.5)
    return np.asarray((screen - (left, top)) / (sx, sy) - 0.5, np.float64)


def nearest(a: npt.NDArray[np.float64], b: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Return, for each row of `a` (N, 2), its distance to the nearest row of `b` (M, 2)."""
    if not len(b):
        return np.full(len(a), np.inf)
    out: npt.NDArray[np.float64] = np.linalg.norm(a[:, None] - b[None], axis=2).min(axis=1)
    return out


def test_dots_and_nearest_find_drawn_squares() -> None:
    # The striped image drawn at scale 0.8 into a light, letterboxed panel, with squares
    # at known image pixels over it.
    scale, top, side = 0.8, 40, 20
    w, h = round(WIDTH * scale), round(HEIGHT * scale)
    panel = np.full((h + 2 * top, w + 2 * side, 3), 245, np.uint8)
    striped = imdecode(_striped())
    panel[top : top + h, side : side + w] = cv2.resize(
        striped, (w, h), interpolation=cv2.INTER_AREA
    )
    assert image_rect(panel) == pytest.approx((side, top, w / WIDTH, h / HEIGHT))
    want = np.array([[100.0, 50.0], [621.0, 187.5], [1200.0, 300.0]])
    for u, v in want:
        x, y = (u + 0.5) * scale + side, (v + 0.5) * scale + top
        corners = (round(x - 3), round(y - 3)), (round(x + 3), round(y + 3))
        cv2.rectangle(panel, *corners, (0, 0, 255) if u < 1000 else (40, 20, 50), -1)
    found = dots(panel)
    assert len(found) == 3
    assert nearest(want, found).max() < 1.0
    assert nearest(want + 10, found).min() > 9


def _panel_of(layout: dict[str, Any], image: str) -> str:
    """The id of the layout's Image panel of `image` (the camera, not its depth view)."""
    configs = layout["configById"].items()
    (panel_id,) = [p for p, c in configs if c.get("imageMode", {}).get("imageTopic") == image]
    return str(panel_id)


def _config(site: Site, image: str) -> dict[str, Any]:
    """The layout's Image panel of `image`."""
    layout = json.loads((site.data / "fisheye.json").read_text(encoding="utf-8"))
    return dict(layout["configById"][_panel_of(layout, image)])


def _by_hand(image: str, calibration: str) -> dict[str, Any]:
    """An Image panel as a user makes it: the image, its calibration, the scan projected."""
    cloud = {
        "visible": True,
        "pointSize": CLOUD_POINT_PX,
        "colorMode": "flat",
        "flatColor": "#ff0000",
    }
    return {
        "imageMode": {"imageTopic": image, "calibrationTopic": calibration},
        "topics": {"/lidar/points": cloud},
    }


def _look_until(page: Any, errors: list[str], shot: Path, ready: Callable[[Look], bool]) -> Look:
    """Look at the page every LOOK_EVERY_MS until `ready(look)` (at most LOOK_TIMEOUT_S);
    return the last look."""
    deadline = time.monotonic() + LOOK_TIMEOUT_S
    for k in range(10_000):
        look = take_look(page, errors, shot.with_name(f"{shot.stem}{k}.png"))
        if ready(look) or time.monotonic() > deadline:
            return look
        page.wait_for_timeout(LOOK_EVERY_MS)
    raise AssertionError("unreachable")


def test_viewer_projects_a_pinhole_and_refuses_the_fisheye_our_points_are_opencvs(
    browser: Any, site: Site, fisheye: str, tmp_path: Path
) -> None:
    # Three Image panels, stacked: the layout's fisheye camera (our points annotation), the
    # same camera as a user makes it (its kannala_brandt calibration, the scan projected by
    # the viewer), and the pinhole control made the same way.
    panels = {
        "Image!ours": _config(site, "/cam/image"),
        "Image!viewer": _by_hand("/cam/image", "/cam/calibration"),
        "Image!pinhole": _by_hand("/other/image", "/other/calibration"),
    }
    fisheye_px, pinhole_px = opencv_pixels(True), opencv_pixels(False)
    assert len(fisheye_px) == 27 and len(pinhole_px) == 21  # the pinhole loses 60 degrees
    layout = {
        "configById": panels,
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1.0},
        "layout": {
            "direction": "column",
            "first": "Image!ours",
            "second": {"direction": "column", "first": "Image!viewer", "second": "Image!pinhole"},
            "splitPercentage": 33.3,
        },
    }
    site.put_layout("fisheye_by_hand.json", layout)

    def ready(look: Look) -> bool:
        # Every dot drawn in the two panels that draw, and the refusal said in the third.
        refused = any(FISHEYE_REFUSED in e for e in look.panel("Image!viewer").errors)
        try:
            counts = [len(dots(look.panel(p).pixels)) for p in ("Image!ours", "Image!pinhole")]
        except AssertionError:  # an image not drawn yet
            return False
        return refused and counts == [len(fisheye_px), len(pinhole_px)]

    url = site.file_view([fisheye], "fisheye_by_hand.json")
    with open_page(browser, url, viewport=(1300, 1100)) as (page, errors):
        look = _look_until(page, errors, tmp_path / "fisheye.png", ready)
    drawn = {p: dots(look.panel(p).pixels) for p in ("Image!ours", "Image!pinhole")}
    viewer = look.panel("Image!viewer")
    where = f"(dots { ({p: len(d) for p, d in drawn.items()}) }; {viewer.errors}; {look.shot})"
    assert look.page_errors == [], where
    assert "Unknown panel type" not in look.text, where
    # Ours: one dot on each of OpenCV's fisheye pixels, and no other.
    assert len(drawn["Image!ours"]) == len(fisheye_px), where
    assert nearest(fisheye_px, drawn["Image!ours"]).max() < NEAR_PX, where
    assert look.panel("Image!ours").errors == [], where
    # The viewer's own projection: the pinhole right (so the check can see a projection),
    # and far from where the fisheye puts the same points.
    assert len(drawn["Image!pinhole"]) == len(pinhole_px), where
    assert nearest(pinhole_px, drawn["Image!pinhole"]).max() < NEAR_PX, where
    # The same point through the two lenses: 12 of the 21 in the pinhole's image (30 and 45
    # degrees off the axis) more than APART_PX apart, so the check of our dots would see a
    # viewer that drew the fisheye as a pinhole.
    both = np.linalg.norm(opencv_pixels(False, False) - opencv_pixels(True, False), axis=1)
    assert (
        int((both[np.isin(opencv_pixels(False, False), pinhole_px).all(axis=1)] > APART_PX).sum())
        == 12
    )
    assert look.panel("Image!pinhole").errors == [], where
    # Through the fisheye's calibration it refuses the camera model and draws no image.
    assert any(FISHEYE_REFUSED in e for e in viewer.errors), where
    with pytest.raises(AssertionError, match="no image drawn"):
        image_rect(viewer.pixels)


def test_the_layout_of_a_fisheye_recording_opens_clean(
    browser: Any, site: Site, fisheye: str, tmp_path: Path
) -> None:
    # The whole layout `mcapfuse layout` writes, as a user opens it: no page error, no
    # alert, no panel with an error in its settings (the 3D panel would say "Unrecognized
    # distortion_model" for a fisheye frustum), each camera with our dots. The scan is 27
    # points, too few for the panels' checks of a drive (panels.py); the dots are counted.
    layout = json.loads((site.data / "fisheye.json").read_text(encoding="utf-8"))
    cameras = {
        _panel_of(layout, "/cam/image"): len(opencv_pixels(True)),
        _panel_of(layout, "/other/image"): len(opencv_pixels(False)),
    }

    def ready(look: Look) -> bool:
        # Drawn dots come after the image's decode, so the messages of the first time
        # (the calibrations among them) have reached every panel by then.
        try:
            return all(len(dots(look.panel(p).pixels)) == n for p, n in cameras.items())
        except AssertionError:  # an image not drawn yet
            return False

    url = site.file_view([fisheye], "fisheye.json")
    # Wide: the layout puts both cameras side by side in 60 % of the page's width, and at
    # 1600 px our 8-pixel points are drawn 2 px wide.
    with open_page(browser, url, viewport=(2800, 1000)) as (page, errors):
        look = _look_until(page, errors, tmp_path / "layout.png", ready)
        lines = alerts(page)
    where = f"({look.shot})"
    assert ready(look), f"the cameras' dots are not drawn {where}"
    assert look.page_errors == [] and "Unknown panel type" not in look.text, where
    settings = {p: look.panel(p).errors for p in layout["configById"]}
    assert {p: e for p, e in settings.items() if e} == {}, where
    assert _alerts(lines, ALERTS_TAB) == [], where
    assert {p.split("!")[0] for p in layout["configById"]} >= {"Image", "3D"}
