"""Drawing points: disc footprint, alpha blending, occlusion, panel, JPEG."""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt
import pytest

from mcapfuse.fusion import (
    encode_jpeg,
    point_footprint,
    render_depth,
    render_overlay,
    render_panel,
)
from mcapfuse.fusion.render import label_panel, panel_views

from .conftest import make_projection

H, W = 60, 80
RED = (0, 0, 255)
BLUE = (255, 0, 0)


def noise_image(seed: int = 0) -> npt.NDArray[np.uint8]:
    return np.random.default_rng(seed).integers(0, 256, (H, W, 3), dtype=np.uint8)


def disc(col: int, row: int, radius: int) -> set[tuple[int, int]]:
    """Return the (row, col) pixels of a disc, clipped to the image, by brute force."""
    return {
        (r, c)
        for r in range(H)
        for c in range(W)
        if (r - row) ** 2 + (c - col) ** 2 <= radius * radius
    }


def changed(a: npt.NDArray[np.uint8], b: npt.NDArray[np.uint8]) -> set[tuple[int, int]]:
    rows, cols = np.nonzero((a != b).any(axis=2))
    return set(zip(rows.tolist(), cols.tolist(), strict=True))


@pytest.mark.parametrize("radius", [0, 1, 2, 3])
def test_overlay_blends_disc_and_leaves_the_rest(radius: int) -> None:
    image = noise_image()
    colour = np.array([[200, 100, 50]], dtype=np.uint8)
    proj = make_projection([(10.7, 20.2)], [5.0])  # pixel column 10, row 20
    out = render_overlay(image, proj, colour, radius=radius)
    expected = disc(10, 20, radius)
    assert len(expected) == {0: 1, 1: 5, 2: 13, 3: 29}[radius]
    touched = np.zeros((H, W), dtype=bool)
    for r, c in expected:
        touched[r, c] = True
        want = 0.85 * colour[0].astype(float) + 0.15 * image[r, c].astype(float)
        assert np.abs(out[r, c].astype(float) - want).max() <= 0.5 + 1e-6
    np.testing.assert_array_equal(out[~touched], image[~touched])
    assert out.dtype == np.uint8
    assert out.shape == image.shape


def test_overlay_alpha_parameter() -> None:
    image = np.full((H, W, 3), 100, dtype=np.uint8)
    proj = make_projection([(5.0, 5.0)], [5.0])
    out = render_overlay(image, proj, np.array([[200, 0, 50]], np.uint8), radius=0, alpha=0.5)
    assert out[5, 5].tolist() == [150, 50, 75]


def test_overlay_does_not_modify_input() -> None:
    image = noise_image()
    before = image.copy()
    render_overlay(image, make_projection([(3.0, 3.0)], [2.0]), np.array([RED], np.uint8))
    np.testing.assert_array_equal(image, before)


def test_depth_view_is_black_except_points() -> None:
    colours = np.array([RED, BLUE], dtype=np.uint8)
    proj = make_projection([(10.0, 10.0), (50.5, 40.9)], [3.0, 30.0])
    out = render_depth((H, W, 3), proj, colours, radius=1)
    black = np.zeros((H, W, 3), np.uint8)
    assert changed(out, black) == disc(10, 10, 1) | disc(50, 40, 1)
    assert out[10, 10].tolist() == list(RED)
    assert out[40, 51].tolist() == list(BLUE)
    assert out.shape == (H, W, 3)


@pytest.mark.parametrize("far_first", [True, False])
def test_near_points_drawn_over_far(far_first: bool) -> None:
    # Near point at column 20, far point at column 22: their r=2 discs overlap.
    points = [((22.0, 30.0), 40.0, BLUE), ((20.0, 30.0), 4.0, RED)]
    if not far_first:
        points.reverse()
    proj = make_projection([p[0] for p in points], [p[1] for p in points])
    colours = np.array([p[2] for p in points], dtype=np.uint8)
    out = render_depth((H, W), proj, colours, radius=2)
    for r, c in disc(20, 30, 2):
        assert out[r, c].tolist() == list(RED), (r, c)
    for r, c in disc(22, 30, 2) - disc(20, 30, 2):
        assert out[r, c].tolist() == list(BLUE), (r, c)


def test_equal_depths_earlier_point_wins() -> None:
    proj = make_projection([(5.0, 5.0), (5.2, 5.3)], [7.0, 7.0])
    out = render_depth((H, W), proj, np.array([RED, BLUE], np.uint8), radius=0)
    assert out[5, 5].tolist() == list(RED)


def test_discs_are_clipped_at_the_border_without_wrapping() -> None:
    # A disc at column 0 must not spill onto the previous row's last columns, nor one at
    # the last column onto the next row's first.
    proj = make_projection(
        [(0.0, 5.0), (W - 0.5, 30.0), (0.0, 0.0), (W - 1.0, H - 1.0)], [1.0, 1.0, 1.0, 1.0]
    )
    colours = np.array([RED] * 4, dtype=np.uint8)
    out = render_depth((H, W), proj, colours, radius=2)
    expected = disc(0, 5, 2) | disc(W - 1, 30, 2) | disc(0, 0, 2) | disc(W - 1, H - 1, 2)
    assert changed(out, np.zeros_like(out)) == expected


def test_points_outside_the_image_are_ignored() -> None:
    proj = make_projection([(-3.0, 5.0), (W + 0.0, 5.0), (5.0, H + 2.0)], [1.0, 1.0, 1.0])
    out = render_depth((H, W), proj, np.array([RED] * 3, np.uint8), radius=1)
    assert not out.any()


def test_empty_projection() -> None:
    proj = make_projection([], [])
    image = noise_image()
    colours = np.zeros((0, 3), np.uint8)
    np.testing.assert_array_equal(render_overlay(image, proj, colours), image)
    assert not render_depth(image.shape, proj, colours).any()


def test_many_points_match_a_painters_loop() -> None:
    """The vectorised drawing equals drawing far to near, one pixel at a time."""
    rng = np.random.default_rng(3)
    n = 400
    uv = np.column_stack([rng.uniform(0, W, n), rng.uniform(0, H, n)])
    depth = rng.permutation(np.linspace(1.0, 80.0, n))  # distinct depths
    colours = rng.integers(0, 256, (n, 3), dtype=np.uint8)
    proj = make_projection([tuple(p) for p in uv.tolist()], depth.tolist())
    expected = np.zeros((H, W, 3), np.uint8)
    for i in np.argsort(-depth):
        col, row = int(np.floor(uv[i, 0])), int(np.floor(uv[i, 1]))
        for r, c in disc(col, row, 2):
            expected[r, c] = colours[i]
    out = render_depth((H, W), proj, colours, radius=2)
    np.testing.assert_array_equal(out, expected)
    # Deterministic, and a precomputed footprint gives the same images.
    fp = point_footprint((H, W), proj, radius=2)
    np.testing.assert_array_equal(render_depth((H, W), proj, colours, footprint=fp), out)
    image = noise_image(5)
    np.testing.assert_array_equal(
        render_overlay(image, proj, colours, footprint=fp),
        render_overlay(image, proj, colours),
    )


@pytest.mark.parametrize("n", [65535, 65536, 70000])  # the last that fits 16 bits, and more
def test_many_more_points_than_16_bits_match_a_z_buffer(n: int) -> None:
    """Past 65535 points (ranks no longer 16-bit), drawing equals a z-buffer by sorting:
    each pixel shows the nearest point whose disc covers it (ties: the earlier one)."""
    h, w, radius = 300, 400, 2
    rng = np.random.default_rng(n)
    uv = np.column_stack([rng.uniform(0, w, n), rng.uniform(0, h, n)])
    depth = rng.uniform(1.0, 80.0, n).round(1)  # many equal depths
    colours = rng.integers(0, 256, (n, 3), dtype=np.uint8)
    proj = make_projection([tuple(p) for p in uv.tolist()], depth.tolist())
    d = np.arange(-radius, radius + 1)
    dr, dc = (a.ravel() for a in np.meshgrid(d, d, indexing="ij"))
    keep = dr**2 + dc**2 <= radius**2
    rows = np.floor(uv[:, 1]).astype(int)[:, None] + dr[keep]
    cols = np.floor(uv[:, 0]).astype(int)[:, None] + dc[keep]
    point = np.broadcast_to(np.arange(n)[:, None], rows.shape)
    inside = (rows >= 0) & (rows < h) & (cols >= 0) & (cols < w)
    pixel, point = (rows * w + cols)[inside], point[inside]
    by = np.lexsort((point, depth[point], pixel))  # per pixel: nearest, then earliest
    first = np.r_[True, pixel[by][1:] != pixel[by][:-1]]
    expected = np.zeros((h * w, 3), np.uint8)
    expected[pixel[by][first]] = colours[point[by][first]]
    out = render_depth((h, w), proj, colours, radius=radius)
    np.testing.assert_array_equal(out.reshape(-1, 3), expected)


def test_grey_image_becomes_bgr() -> None:
    grey = np.full((H, W), 90, dtype=np.uint8)
    out = render_overlay(grey, make_projection([(1.0, 1.0)], [1.0]), np.array([RED], np.uint8))
    assert out.shape == (H, W, 3)
    assert out[30, 30].tolist() == [90, 90, 90]


def test_bad_inputs_raise() -> None:
    proj = make_projection([(1.0, 1.0)], [1.0])
    with pytest.raises(ValueError, match="colours"):
        render_depth((H, W), proj, np.zeros((2, 3), np.uint8))
    with pytest.raises(ValueError, match="footprint"):
        fp = point_footprint((H, W), proj)
        render_depth((H + 1, W), proj, np.zeros((1, 3), np.uint8), footprint=fp)
    with pytest.raises(ValueError, match="radius"):
        render_depth((H, W), proj, np.zeros((1, 3), np.uint8), radius=-1)


def test_panel_stacks_views_with_labels_and_lines() -> None:
    h, w = 375, 1242  # KITTI size
    rng = np.random.default_rng(1)
    camera = np.full((h, w, 3), 120, np.uint8)
    depth = np.zeros((h, w, 3), np.uint8)
    overlay = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    lines = ["coverage 16.11 %", "rmse 10.79 m", "near/mid/far 11.5 / 3.5 / 0.6 %"]
    panel = render_panel(camera, depth, overlay, lines)
    assert panel.shape == (3 * h, w, 3)
    assert panel.dtype == np.uint8
    views = panel[:h], panel[h : 2 * h], panel[2 * h :]
    # Below the text boxes each view is unchanged.
    np.testing.assert_array_equal(views[0][150:], camera[150:])
    np.testing.assert_array_equal(views[1][150:], depth[150:])
    np.testing.assert_array_equal(views[2][150:], overlay[150:])
    # Each label is written in white at the top left; the depth view carries the lines.
    for view in views:
        assert (view[:30, :200] == 255).all(axis=2).sum() > 20
    text_rows = np.flatnonzero((views[1] == 255).all(axis=2).any(axis=1))
    assert text_rows.max() > 25 * len(lines)  # the lines go below the label
    assert not (views[0][40:150] == 255).all(axis=2).any()  # no lines on the camera view


def test_panel_more_lines_reach_further_down() -> None:
    img = np.zeros((375, 1242, 3), np.uint8)

    def lowest_text_row(n: int) -> int:
        panel = render_panel(img, img, img, [f"line {i}" for i in range(n)])
        return int(np.flatnonzero((panel[375:750] > 0).any(axis=(1, 2))).max())

    assert lowest_text_row(4) > lowest_text_row(1)


def test_panel_rejects_mismatched_views() -> None:
    a = np.zeros((10, 20, 3), np.uint8)
    with pytest.raises(ValueError, match="size"):
        render_panel(a, np.zeros((10, 21, 3), np.uint8), a, [])


@pytest.mark.parametrize("shape", [(H, W, 3), (H, W)])
def test_encode_jpeg_round_trips(shape: tuple[int, ...]) -> None:
    ramp = np.linspace(0, 255, W, dtype=np.float64)[None, :].repeat(H, axis=0)
    img = np.dstack([ramp, ramp[::-1], np.full_like(ramp, 90)]).astype(np.uint8)
    if len(shape) == 2:
        img = img[:, :, 0].copy()
    data = encode_jpeg(img, quality=95)
    assert isinstance(data, bytes)
    assert data[:2] == b"\xff\xd8"
    flag = cv2.IMREAD_COLOR if len(shape) == 3 else cv2.IMREAD_GRAYSCALE
    back = cv2.imdecode(np.frombuffer(data, np.uint8), flag)
    assert back is not None
    assert back.shape == img.shape
    assert np.abs(back.astype(int) - img).mean() < 2.0
    assert len(encode_jpeg(noise_image(), quality=30)) < len(encode_jpeg(noise_image(), 95))


@pytest.mark.parametrize("grey", [False, True])
def test_views_drawn_into_a_panel_equal_the_panel_of_separate_views(grey: bool) -> None:
    rng = np.random.default_rng(8)
    n = 300
    uv = np.column_stack([rng.uniform(0, W, n), rng.uniform(0, H, n)])
    depth = rng.uniform(1.0, 80.0, n)
    colours = rng.integers(0, 256, (n, 3), dtype=np.uint8)
    proj = make_projection([tuple(p) for p in uv.tolist()], depth.tolist())
    image = noise_image(9)[:, :, 0] if grey else noise_image(9)
    fp = point_footprint((H, W), proj, radius=2)
    lines = ["frame 3", "coverage 12.00 %"]
    depth_view = render_depth((H, W), proj, colours, footprint=fp)
    overlay = render_overlay(image, proj, colours, footprint=fp)
    expected = render_panel(image, depth_view, overlay, lines)
    panel, d, o = panel_views(image)
    render_depth((H, W), proj, colours, footprint=fp, out=d)
    render_overlay(image, proj, colours, footprint=fp, depth_view=d, out=o)
    np.testing.assert_array_equal(d, depth_view)  # before labelling: the clean views
    np.testing.assert_array_equal(o, overlay)
    label_panel(panel, lines)
    np.testing.assert_array_equal(panel, expected)
    with pytest.raises(ValueError, match="contiguous"):
        render_depth((H, W), proj, colours, footprint=fp, out=np.zeros((H, W + 1, 3), np.uint8))
