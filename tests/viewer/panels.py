"""What each panel of a layout must show, judged from a Look (lichtblick.py).

Per panel type, from its picture and text: an Image panel a decoded image (not a flat
panel) and, where the layout draws points on it, the points (saturated colours, which a
bare KITTI camera image hardly has: the caller passes the bare image's own share as the
reference); a 3D panel its points (colours off its background and grid); a Plot
panel lines (coloured pixels across the chart, right of its legend); the Log panel our
events; a Raw Messages panel a message; a Table panel its columns. Every panel: no error
in its settings tree. A
panel type without a check here is itself a problem, so a new panel is never passed unseen.
"""

from __future__ import annotations

import re
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from .lichtblick import WAITING, Look, PanelLook

Pixels = npt.NDArray[np.uint8]
POINTS_OVER_BARE = 0.03  # the points annotation of a KITTI frame covers 10-30 % of the image
MIN_3D_POINTS = 0.02  # share of the 3D panel off its empty scene (drive 0052: 5-18 %)
GRID_DEFAULT = "#248eff"
MIN_LINE_COLUMNS = 30  # a plotted line crosses the chart; the legend's swatch is ~10 px
MESSAGE_HEADER = re.compile(r"\S+ @ \d+\.\d+ sec")  # Raw Messages: "<schema> @ <time> sec"


def saturated_share(pixels: Pixels) -> float:
    """Return the share of pixels in saturated, bright colours (HSV S > 150, V > 120 of 255)."""
    hsv = cv2.cvtColor(pixels, cv2.COLOR_BGR2HSV)
    return float(((hsv[..., 1] > 150) & (hsv[..., 2] > 120)).mean())


def off_scene_share(pixels: Pixels, grid_rgb: tuple[int, int, int]) -> float:
    """Return the share of pixels further than 40 (RGB units) from every blend of the
    panel's background (its most common colour) with its grid's colour: what the 3D panel
    draws besides its empty scene (the grid's lines are blended into the background)."""
    return float(off_scene_mask(pixels, grid_rgb).mean())


def off_scene_mask(pixels: Pixels, grid_rgb: tuple[int, int, int]) -> npt.NDArray[np.bool_]:
    """Return the (H, W) mask of the pixels off_scene_share counts."""
    flat = pixels.reshape(-1, 3)
    colours, counts = np.unique(flat, axis=0, return_counts=True)
    bg = colours[np.argmax(counts)][::-1].astype(float)  # BGR -> RGB
    d = np.asarray(grid_rgb, float) - bg
    rgb = flat[:, ::-1].astype(float)
    t = np.clip(((rgb - bg) @ d) / float(d @ d), 0.0, 1.0)
    nearest = bg + t[:, None] * d
    off: npt.NDArray[np.bool_] = np.linalg.norm(rgb - nearest, axis=1) > 40
    return off.reshape(pixels.shape[:2])


def coloured_columns(pixels: Pixels) -> int:
    """Return how many columns hold a coloured (not grey) pixel: channels > 40 apart."""
    p = pixels.astype(int)
    spread = p.max(axis=2) - p.min(axis=2)
    return int(np.count_nonzero((spread > 40).any(axis=0)))


def shows_points(config: dict[str, Any]) -> bool:
    """Whether an Image panel's config draws points: our annotations (other than the boxes'
    thin lines, test_fusion_views.py checks those), a point cloud the viewer projects, or
    one of our images of points (depth view, overlay)."""
    mode = config.get("imageMode", {})
    projected = any(t.get("visible") for t in config.get("topics", {}).values())
    ours = mode.get("imageTopic", "").endswith(("/depth", "/overlay"))
    annotated = any(not t.endswith("/boxes") for t in mode.get("annotations", {}))
    return annotated or projected or ours


def _image(p: PanelLook, config: dict[str, Any], bare: float) -> list[str]:
    out = []
    if WAITING in p.text or float(p.pixels.std()) < 30:
        out.append(f"no image drawn (std {p.pixels.std():.1f}; text {p.text[:120]!r})")
    share = saturated_share(p.pixels)
    if shows_points(config) and share < bare + POINTS_OVER_BARE:
        out.append(f"no points drawn: {share:.3f} saturated, the bare image {bare:.3f}")
    return out


def _grid_rgb(config: dict[str, Any]) -> tuple[int, int, int]:
    """Return the colour of the 3D panel's grid layer (the viewer's default without one)."""
    grids = [g for g in config.get("layers", {}).values() if g.get("layerId") == "foxglove.Grid"]
    hex_colour = str(grids[0].get("color", GRID_DEFAULT)) if grids else GRID_DEFAULT
    r, g, b = (int(hex_colour[i : i + 2], 16) for i in (1, 3, 5))
    return r, g, b


def _three_d(p: PanelLook, config: dict[str, Any]) -> list[str]:
    share = off_scene_share(p.pixels, _grid_rgb(config))
    return [] if share >= MIN_3D_POINTS else [f"no points drawn: {share:.3f} of the panel"]


def _plot(p: PanelLook, config: dict[str, Any]) -> list[str]:
    legend = int(config.get("sidebarDimension", 0)) if config.get("legendDisplay") == "left" else 0
    columns = coloured_columns(p.pixels[:, legend + 10 :])
    return [] if columns >= MIN_LINE_COLUMNS else [f"no line drawn: {columns} coloured columns"]


def _text(p: PanelLook, panel_type: str) -> list[str]:
    if panel_type == "RosOut":
        return [] if "[mcapfuse.anomaly]" in p.text else [f"no event: {p.text[:200]!r}"]
    if panel_type == "Table":  # its header row: the columns, tab-separated
        shown = "\t" in p.text and WAITING not in p.text
        return [] if shown else [f"no table: {p.text[:200]!r}"]
    return [] if MESSAGE_HEADER.search(p.text) else [f"no message: {p.text[:200]!r}"]


def panel_problems(p: PanelLook, panel_id: str, config: dict[str, Any], bare: float) -> list[str]:
    """Return what is wrong with one panel as shown ([] when it shows what it should).

    `bare` is the saturated share of the bare camera image (saturated_share of a frame
    decoded from the recording), the reference an Image panel's points must rise above.
    """
    panel_type = panel_id.split("!")[0]
    out = [f"settings: {e}" for e in p.errors]
    if panel_type == "Image":
        out += _image(p, config, bare)
    elif panel_type == "3D":
        out += _three_d(p, config)
    elif panel_type == "Plot":
        out += _plot(p, config)
    elif panel_type in ("RosOut", "RawMessages", "Table"):
        out += _text(p, panel_type)
    else:
        out.append(f"no check for panel type {panel_type} (add one to tests/viewer/panels.py)")
    return out


def layout_problems(look: Look, layout: dict[str, Any], bare: float) -> dict[str, list[str]]:
    """Return, for every panel of `layout` that is missing or wrong in `look`, what is wrong."""
    out = {}
    for panel_id, config in layout["configById"].items():
        if panel_id not in look.panels:
            out[panel_id] = ["not on the page"]
            continue
        problems = panel_problems(look.panels[panel_id], panel_id, config, bare)
        if problems:
            out[panel_id] = problems
    return out


def save_panels(look: Look) -> None:
    """Write each panel's picture beside the look's screenshot (NAME.PANEL-ID.png)."""
    for panel_id, p in look.panels.items():
        name = look.shot.with_suffix(f".{panel_id.replace('!', '-')}.png")
        cv2.imwrite(str(name), p.pixels)
