"""The panel checks fail on what a broken panel shows (no browser: pictures drawn here)."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
import pytest
from conftest import DRIVE_0052, imread, require

from .lichtblick import PanelLook
from .panels import panel_problems, saturated_share

LIGHT = (244, 244, 245)  # BGR of the light theme's panel background
GRID = "#248eff"


def _panel(pixels: np.ndarray, text: str = "", errors: list[str] | None = None) -> PanelLook:
    return PanelLook(np.ascontiguousarray(pixels, np.uint8), text, errors or [], [])


def _camera() -> np.ndarray:
    return imread(require(DRIVE_0052 / "image_02" / "data" / "0000000000.png"))


def _with_points(image: np.ndarray) -> np.ndarray:
    """The image with a grid of saturated dots (turbo-like colours) over its lower half."""
    out = image.copy()
    colours = [(0, 0, 255), (0, 200, 255), (0, 255, 0), (255, 128, 0)]
    for k, y in enumerate(range(image.shape[0] // 2, image.shape[0], 6)):
        for x in range(0, image.shape[1], 6):
            cv2.circle(out, (x, y), 2, colours[(k + x // 6) % 4], -1)
    return out


IMAGE_CONFIG: dict[str, Any] = {
    "imageMode": {"imageTopic": "/kitti/c/image", "annotations": {"/fusion/c/points": {}}}
}


def test_an_image_panel_needs_its_image_and_its_points() -> None:
    camera = _camera()
    bare = saturated_share(camera)
    assert panel_problems(_panel(_with_points(camera)), "Image!a", IMAGE_CONFIG, bare) == []
    assert panel_problems(_panel(camera), "Image!a", IMAGE_CONFIG, bare) == [
        f"no points drawn: {bare:.3f} saturated, the bare image {bare:.3f}"
    ]
    waiting = np.full((200, 600, 3), 40, np.uint8)
    problems = panel_problems(_panel(waiting, "Waiting for images…"), "Image!a", {}, bare)
    assert problems and problems[0].startswith("no image drawn")


def test_a_3d_panel_needs_points_besides_its_grid() -> None:
    scene = np.full((200, 400, 3), LIGHT, np.uint8)
    for x in range(0, 400, 16):  # the grid's lines, blended in as the viewer draws them
        scene[:, x] = (255, 142, 36)
        scene[:, x + 1] = (250, 193, 140)
    config = {"layers": {"g": {"layerId": "foxglove.Grid", "color": GRID}}}
    assert panel_problems(_panel(scene), "3D!a", config, 0.0) == [
        "no points drawn: 0.000 of the panel"
    ]
    points = scene.copy()
    points[120:180:3, ::3] = (40, 200, 40)  # green points near the car
    assert panel_problems(_panel(points), "3D!a", config, 0.0) == []


def test_a_plot_needs_a_line_right_of_its_legend() -> None:
    chart = np.full((90, 500, 3), LIGHT, np.uint8)
    chart[20:30, 10:20] = (226, 152, 78)  # the legend's swatch only
    config = {"legendDisplay": "left", "sidebarDimension": 160}
    assert panel_problems(_panel(chart), "Plot!a", config, 0.0) == [
        "no line drawn: 0 coloured columns"
    ]
    cv2.line(chart, (180, 20), (490, 70), (226, 152, 78), 2)
    assert panel_problems(_panel(chart), "Plot!a", config, 0.0) == []


@pytest.mark.parametrize(
    ("panel_id", "text", "expected"),
    [
        ("RosOut!a", "anomaly events\nSearch filter", "no event"),
        ("RawMessages!a", "/fusion/c/metrics\nNo message", "no message"),
        ("Table!a", "objects\nWaiting for next message…", "no table"),
        ("Indicator!a", "", "no check for panel type Indicator"),
    ],
)
def test_text_panels_and_unknown_types(panel_id: str, text: str, expected: str) -> None:
    page = np.full((100, 200, 3), LIGHT, np.uint8)
    problems = panel_problems(_panel(page, text), panel_id, {}, 0.0)
    assert len(problems) == 1 and problems[0].startswith(expected), problems
    assert panel_problems(_panel(page, text, ["imageMode.x: bad"]), panel_id, {}, 0.0)[0] == (
        "settings: imageMode.x: bad"
    )


def test_text_panels_showing_their_data_pass() -> None:
    page = np.full((100, 200, 3), LIGHT, np.uint8)
    event = "[ WARN][12:00:00.000 AM GMT][mcapfuse.anomaly]: camera frame 0: anomalous"
    assert panel_problems(_panel(page, event), "RosOut!a", {}, 0.0) == []
    message = "mcapfuse.FusionMetrics @ 1316995200.000000000 sec\ncoverage_pct 14.29"
    assert panel_problems(_panel(page, message), "RawMessages!a", {}, 0.0) == []
    table = "objects\n\tid\tlabel\tpoints_in_box\n0\t3\tCar\t412"  # as Lichtblick 66adecb
    assert panel_problems(_panel(page, table), "Table!a", {}, 0.0) == []
