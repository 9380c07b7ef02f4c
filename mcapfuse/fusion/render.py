"""Draw projected LiDAR points: overlay on the camera image, depth view, three-panel view.

Pixel convention: a projected point (u, v) lands in pixel column floor(u), row floor(v),
the same convention as the validity rule 0 <= u < W, 0 <= v < H and as Foxglove's image
coordinates (origin at the top-left corner of the top-left pixel). Each point is drawn
as a disc of pixels with dx^2 + dy^2 <= radius^2 around that pixel (radius 0: one
pixel, 1: a plus of 5, 2: 13 pixels). Where discs overlap, the nearer point wins, and
between points of equal depth the one earlier in the projection wins, so the output is
deterministic.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from ..geometry import Projection

__all__ = [
    "Footprint",
    "encode_jpeg",
    "label_panel",
    "panel_views",
    "point_footprint",
    "render_depth",
    "render_overlay",
    "render_panel",
]

ImageArray = npt.NDArray[np.uint8]

PANEL_LABELS = ("camera", "LiDAR depth", "fusion")


@dataclass(frozen=True)
class Footprint:
    """The pixels the points of a projection cover, after near-over-far occlusion.

    `order` (K,) indexes the projection's points inside the image, near to far (their
    ranks 0..K-1); `rank` (H, W) is, at each pixel of an image of `shape`, the rank of
    the point drawn there, and K where none is (uint16 when K < 65536, else int32);
    `mask` (H, W) uint8 is 1 at the covered pixels and 0 elsewhere.
    """

    shape: tuple[int, int]
    order: npt.NDArray[np.intp]
    rank: npt.NDArray[np.uint16] | npt.NDArray[np.int32]
    mask: npt.NDArray[np.uint8]


def _disc_kernel(radius: int) -> npt.NDArray[np.uint8]:
    """Return the (2r+1, 2r+1) structuring element of the pixels with dx^2 + dy^2 <= r^2."""
    if radius < 0:
        raise ValueError(f"radius must be >= 0, got {radius}")
    d = np.arange(-radius, radius + 1)
    return (d[:, None] ** 2 + d[None, :] ** 2 <= radius * radius).astype(np.uint8)


def _stable_argsort(values: npt.NDArray[np.float64]) -> npt.NDArray[np.intp]:
    """Return np.argsort(values, kind="stable"), 4x faster when no two values are equal.

    Without ties every sort gives the same order, and numpy's default (SIMD) sort is
    4x faster than its stable one; with ties, the stable sort decides.
    """
    order = np.argsort(values)
    ranked = values[order]
    if np.any(ranked[1:] == ranked[:-1]):
        return np.argsort(values, kind="stable")
    return order


def point_footprint(shape: Sequence[int], proj: Projection, *, radius: int = 2) -> Footprint:
    """Return which point is drawn at each covered pixel of an image of `shape` (H, W, ...).

    Points outside the image are ignored; discs are clipped at the border.
    """
    height, width = int(shape[0]), int(shape[1])
    uv = np.asarray(proj.uv, dtype=np.float64).reshape(-1, 2)
    depth = np.asarray(proj.depth_m, dtype=np.float64).reshape(-1)
    if depth.shape[0] != uv.shape[0]:
        raise ValueError(f"projection has {uv.shape[0]} pixels but {depth.shape[0]} depths")
    kernel = _disc_kernel(radius)
    col, row = np.floor(uv[:, 0]), np.floor(uv[:, 1])
    inside = np.flatnonzero((col >= 0) & (col < width) & (row >= 0) & (row < height))
    # Rank the points near to far (ties: earlier first). Each point's own pixel keeps the
    # lowest rank landing on it (a z-buffer on ranks, whose outcome numpy guarantees,
    # unlike repeated fancy assignment); a pixel of the image then shows the lowest rank
    # within a disc around it, which is an erosion by the disc (its border never wins).
    # Ranks, and n for none, are exact in uint16 up to 65535 points (which OpenCV erodes
    # 3x faster than float32), in float32 below 2^24 points and in float64 beyond.
    order = inside[_stable_argsort(depth[inside])]
    n = order.size
    dtype: type[np.uint16 | np.float32 | np.float64] = (
        np.uint16 if n < 2**16 else np.float32 if n < 2**24 else np.float64
    )
    centre = row[order].astype(np.intp) * width + col[order].astype(np.intp)
    ranks: npt.NDArray[np.uint16 | np.float32 | np.float64] = np.full(height * width, n, dtype)
    np.minimum.at(ranks, centre, np.arange(n, dtype=dtype))
    eroded = np.asarray(cv2.erode(ranks.reshape(height, width), kernel))
    rank: npt.NDArray[np.uint16] | npt.NDArray[np.int32] = (
        eroded.astype(np.uint16, copy=False)
        if eroded.dtype == np.uint16
        else eroded.astype(np.int32)
    )
    return Footprint(shape=(height, width), order=order, rank=rank, mask=(rank < n).view(np.uint8))


def _as_bgr(image: npt.NDArray[np.uint8]) -> ImageArray:
    if image.dtype != np.uint8:
        raise ValueError(f"expected an 8-bit image, got dtype {image.dtype}")
    if image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 1):
        return np.asarray(cv2.cvtColor(image, cv2.COLOR_GRAY2BGR), dtype=np.uint8)
    if image.ndim == 3 and image.shape[2] == 3:
        return image
    raise ValueError(f"expected an (H, W) or (H, W, 3) image, got shape {image.shape}")


def _footprint(
    shape: Sequence[int], proj: Projection, radius: int, footprint: Footprint | None
) -> Footprint:
    if footprint is None:
        return point_footprint(shape, proj, radius=radius)
    if footprint.shape != (int(shape[0]), int(shape[1])):
        raise ValueError(f"footprint is for shape {footprint.shape}, image is {tuple(shape[:2])}")
    return footprint


def _canvas(shape: tuple[int, int], out: ImageArray | None) -> ImageArray:
    """Return `out` (checked to be a C-contiguous (H, W, 3) uint8 array), or a new one."""
    if out is None:
        return np.empty((*shape, 3), dtype=np.uint8)
    if out.shape != (*shape, 3) or out.dtype != np.uint8 or not out.flags.c_contiguous:
        raise ValueError(f"out must be a contiguous {(*shape, 3)} uint8 array, not {out.shape}")
    return out


def _paint(fp: Footprint, colours: npt.NDArray[np.uint8], out: ImageArray | None) -> ImageArray:
    """Return a black (H, W, 3) image with each covered pixel in its point's colour."""
    out = _canvas(fp.shape, out)
    # Every pixel looks its colour up by rank (black past the last) as one 4-byte word,
    # and OpenCV drops the fourth byte: 1.7x faster than a black fill and a scatter of
    # the covered pixels, 3-byte elements or not.
    n = fp.order.size
    by_rank = np.zeros((n + 1, 4), np.uint8)
    by_rank[:n, :3] = colours[fp.order]
    words = np.take(by_rank.view(np.uint32).reshape(-1), fp.rank)
    cv2.cvtColor(words.view(np.uint8).reshape(*fp.shape, 4), cv2.COLOR_BGRA2BGR, dst=out)
    return out


def _check_colours(colours: npt.NDArray[np.uint8], proj: Projection) -> None:
    if colours.shape != (proj.uv.shape[0], 3):
        raise ValueError(
            f"expected ({proj.uv.shape[0]}, 3) colours for the projection, got {colours.shape}"
        )


def render_overlay(
    image_bgr: npt.NDArray[np.uint8],
    proj: Projection,
    colours: npt.NDArray[np.uint8],
    *,
    radius: int = 2,
    alpha: float = 0.85,
    footprint: Footprint | None = None,
    depth_view: npt.NDArray[np.uint8] | None = None,
    out: ImageArray | None = None,
) -> ImageArray:
    """Return a copy of the image with the points drawn over it, blended at `alpha`.

    `image_bgr` (H, W, 3) uint8 BGR, or (H, W) grey (returned as BGR); `colours` (M, 3)
    uint8 BGR, one per projected point. A covered pixel becomes
    round(alpha * colour + (1 - alpha) * image); every other pixel is unchanged.
    `footprint`, from `point_footprint` for this image size, saves recomputing it when
    the overlay and the depth view are both drawn (`radius` is then unused), and
    `depth_view`, `render_depth` of the same footprint and colours, saves painting again.
    With `out` (a contiguous (H, W, 3) uint8 array, such as a third of a panel), the
    overlay is drawn there and `out` returned.
    """
    _check_colours(colours, proj)
    image = _as_bgr(image_bgr)
    fp = _footprint(image.shape, proj, radius, footprint)
    layer = _paint(fp, colours, None) if depth_view is None else depth_view
    if layer.shape != image.shape:
        raise ValueError(f"depth view is {layer.shape}, image is {image.shape}")
    # Blending the whole image and copying back the covered pixels is faster than
    # blending the gathered pixels; cv2 rounds to nearest, and its masked copy is 40x
    # faster than numpy's (np.copyto with where=).
    blended = cv2.addWeighted(layer, alpha, image, 1.0 - alpha, 0.0)
    out = _canvas(fp.shape, out)
    np.copyto(out, image)
    cv2.copyTo(blended, fp.mask, out)
    return out


def render_depth(
    shape: Sequence[int],
    proj: Projection,
    colours: npt.NDArray[np.uint8],
    *,
    radius: int = 2,
    footprint: Footprint | None = None,
    out: ImageArray | None = None,
) -> ImageArray:
    """Return an (H, W, 3) uint8 BGR image of the points alone, on black.

    `shape` is the camera image's shape (H, W, ...); `colours` (M, 3) uint8 BGR;
    `footprint` and `out` as for `render_overlay`.
    """
    _check_colours(colours, proj)
    return _paint(_footprint(shape, proj, radius, footprint), colours, out)


def _put_lines(img: ImageArray, lines: Sequence[str], scale: float) -> None:
    """Write `lines` at the top left of `img` in white on a dark box (in place)."""
    if not lines:
        return
    font, thickness = cv2.FONT_HERSHEY_SIMPLEX, max(1, round(2 * scale))
    sizes = [cv2.getTextSize(line, font, scale, thickness) for line in lines]
    step = max(h + b for (_, h), b in sizes) + round(6 * scale)
    margin = round(6 * scale)
    box_w = min(img.shape[1], max(w for (w, _), _ in sizes) + 2 * margin)
    box_h = min(img.shape[0], step * len(lines) + margin)
    # Darken rather than blank the box, so the view under the text stays readable.
    img[:box_h, :box_w] = img[:box_h, :box_w] // 4
    for i, line in enumerate(lines):
        baseline_y = margin + step * i + sizes[i][0][1]
        cv2.putText(
            img, line, (margin, baseline_y), font, scale, (255, 255, 255), thickness, cv2.LINE_AA
        )


def render_panel(
    image: npt.NDArray[np.uint8],
    depth_img: npt.NDArray[np.uint8],
    overlay: npt.NDArray[np.uint8],
    lines: Sequence[str],
) -> ImageArray:
    """Return the camera, LiDAR depth and fusion views stacked top to bottom, (3H, W, 3).

    Each view is labelled at its top left (see `label_panel`). The three views must share
    (H, W); grey images are converted to BGR.
    """
    views = [_as_bgr(v) for v in (image, depth_img, overlay)]
    hw = {v.shape[:2] for v in views}
    if len(hw) != 1:
        raise ValueError(f"panel views differ in size: {[v.shape[:2] for v in views]}")
    panel = np.concatenate(views, axis=0)
    label_panel(panel, lines)
    return panel


def panel_views(image: npt.NDArray[np.uint8]) -> tuple[ImageArray, ImageArray, ImageArray]:
    """Return a (3H, W, 3) panel holding the (BGR) camera image in its top third, and its
    two lower thirds, where `render_depth` and `render_overlay` can draw (`out=`)."""
    bgr = _as_bgr(image)
    height = bgr.shape[0]
    panel = np.empty((3 * height, *bgr.shape[1:]), dtype=np.uint8)
    panel[:height] = bgr
    return panel, panel[height : 2 * height], panel[2 * height :]


def label_panel(panel: ImageArray, lines: Sequence[str]) -> None:
    """Label the three views of a (3H, W, 3) panel in place ("camera", "LiDAR depth",
    "fusion"), writing `lines` (the frame's metrics) under the depth view's label, where
    KITTI's LiDAR leaves the top of the view black. Text scales with the width (0.6 at
    KITTI's 1242 px)."""
    height, width = panel.shape[0] // 3, panel.shape[1]
    scale = max(0.4, width / 2070)
    for k, label in enumerate(PANEL_LABELS):
        view = panel[k * height : (k + 1) * height]
        _put_lines(view, [label, *lines] if k == 1 else [label], scale)


def encode_jpeg(img: npt.NDArray[np.uint8], quality: int = 90) -> bytes:
    """Return `img` (H, W, 3) BGR or (H, W) grey, uint8, as JPEG bytes at `quality` 0..100."""
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError(f"JPEG encoding failed for an image of shape {img.shape}")
    return bytes(buf.tobytes())
