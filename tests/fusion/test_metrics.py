"""Per-frame metrics on hand-made depths, scans and images."""

from __future__ import annotations

import math
from dataclasses import asdict, fields

import cv2
import numpy as np
import numpy.typing as npt
import pytest

from mcapfuse.fusion import (
    FrameMetrics,
    ImageQuality,
    LidarQuality,
    count_nonfinite,
    frame_metrics,
    image_quality,
    lidar_quality,
)
from mcapfuse.geometry import Projection, project_points
from mcapfuse.messages import FusionMetrics
from mcapfuse.types import CameraModel

from .conftest import make_projection


def depths(*z: float) -> Projection:
    return make_projection([(1.0, 1.0)] * len(z), list(z))


def test_mean_rmse_and_coverage_of_hand_made_depths() -> None:
    m = frame_metrics(10, depths(10.0, 20.0, 30.0))
    assert m.n_total == 10
    assert m.n_valid == 3
    assert m.coverage_pct == pytest.approx(30.0)
    assert m.depth_mean_m == pytest.approx(20.0)
    assert m.depth_rmse_m == pytest.approx(math.sqrt(200.0 / 3.0))
    # 10 is near; 20 and 30 are mid (20 <= Z < 40).
    assert m.coverage_near_pct == pytest.approx(10.0)
    assert m.coverage_mid_pct == pytest.approx(20.0)
    assert m.coverage_far_pct == pytest.approx(0.0)


def test_band_edges() -> None:
    m = frame_metrics(5, depths(19.999, 20.0, 39.999, 40.0, 400.0))
    assert m.coverage_near_pct == pytest.approx(20.0)
    assert m.coverage_mid_pct == pytest.approx(40.0)
    assert m.coverage_far_pct == pytest.approx(40.0)


def test_bands_add_up_to_coverage() -> None:
    rng = np.random.default_rng(7)
    for _ in range(20):
        n_valid = int(rng.integers(0, 500))
        z = rng.uniform(0.1, 90.0, n_valid)
        m = frame_metrics(1000, depths(*z.tolist()))
        total = m.coverage_near_pct + m.coverage_mid_pct + m.coverage_far_pct
        assert total == pytest.approx(m.coverage_pct)
        assert m.coverage_pct == pytest.approx(100.0 * n_valid / 1000)
        if n_valid:
            assert m.depth_rmse_m == pytest.approx(float(np.std(z)))


def test_empty_scan_and_no_valid_points() -> None:
    empty = frame_metrics(0, depths())
    assert asdict(empty) == {f.name: 0 for f in fields(FrameMetrics)}
    none_valid = frame_metrics(50, depths(), n_nonfinite=3)
    assert none_valid.coverage_pct == 0.0
    assert none_valid.depth_rmse_m == 0.0
    assert none_valid.n_nonfinite == 3


def test_more_valid_than_total_raises() -> None:
    with pytest.raises(ValueError, match="scan"):
        frame_metrics(1, depths(1.0, 2.0))


def test_metrics_of_a_projected_scan(camera: CameraModel) -> None:
    scan = np.array(
        [
            [0.0, 0.0, 10.0],  # valid, near
            [2.0, 1.0, 30.0],  # valid, mid
            [0.0, 0.0, 50.0],  # valid, far
            [0.0, 0.0, -5.0],  # behind
            [100.0, 0.0, 10.0],  # outside the image
            [np.nan, 0.0, 10.0],
            [0.0, np.inf, 10.0],
            [16.0, 0.0, 25.0],  # u == W
        ]
    )
    proj = project_points(scan, np.eye(4), camera)
    m = frame_metrics(len(scan), proj, n_nonfinite=count_nonfinite(scan))
    assert (m.n_total, m.n_valid, m.n_nonfinite) == (8, 3, 2)
    assert m.coverage_pct == pytest.approx(37.5)
    assert m.depth_mean_m == pytest.approx(30.0)
    assert m.depth_rmse_m == pytest.approx(math.sqrt(800.0 / 3.0))
    assert (m.coverage_near_pct, m.coverage_mid_pct, m.coverage_far_pct) == pytest.approx(
        (12.5, 12.5, 12.5)
    )


def test_count_nonfinite() -> None:
    xyz = np.array([[0, 0, 0], [np.nan, 1, 1], [1, -np.inf, 1], [np.nan, np.nan, np.nan]])
    assert count_nonfinite(xyz) == 3
    assert count_nonfinite(np.zeros((0, 3))) == 0


def test_lidar_quality_by_range_bands() -> None:
    # Ranges: 1, 2.9, 3, 19.9 (near), 20, 25 along z, 39.9 (mid), 40, 100 (far); 3D range.
    xyz = np.array(
        [
            [1.0, 0.0, 0.0],
            [0.0, 2.9, 0.0],
            [0.0, 0.0, 3.0],
            [19.9, 0.0, 0.0],
            [12.0, 16.0, 0.0],
            [0.0, 0.0, 25.0],
            [39.9, 0.0, 0.0],
            [24.0, 0.0, 32.0],
            [0.0, 100.0, 0.0],
            [np.nan, 0.0, 0.0],
        ],
        dtype=np.float32,
    )
    intensity = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1000.0], np.float32)
    q = lidar_quality(xyz, intensity)
    assert q.intensity_mean == pytest.approx(0.5, abs=1e-6)
    assert q.near_return_fraction == pytest.approx(2 / 9)
    assert q.returns_near_fraction == pytest.approx(4 / 9)
    assert q.returns_mid_fraction == pytest.approx(3 / 9)
    assert q.returns_far_fraction == pytest.approx(2 / 9)


def test_lidar_quality_edge_cases() -> None:
    q = lidar_quality(np.zeros((0, 3)), None)
    assert asdict(q) == {f.name: 0 for f in fields(LidarQuality)}
    q = lidar_quality(np.array([[1.0, 0, 0], [50.0, 0, 0]]), np.array([np.nan, 4.0]))
    assert q.intensity_mean == 4.0
    assert q.returns_near_fraction + q.returns_mid_fraction + q.returns_far_fraction == 1.0
    with pytest.raises(ValueError, match="intensities"):
        lidar_quality(np.zeros((3, 3)), np.zeros(2))


def test_uniform_image() -> None:
    q = image_quality(np.full((375, 1242, 3), 128, np.uint8))
    assert q.brightness_mean == pytest.approx(128.0)
    assert q.contrast_rms == pytest.approx(0.0)
    assert q.sharpness == pytest.approx(0.0)
    assert q.saturated_fraction == 0.0
    assert q.dark_channel_mean == pytest.approx(128 / 255)


def test_white_image_is_saturated() -> None:
    q = image_quality(np.full((40, 50, 3), 255, np.uint8))
    assert q.saturated_fraction == 1.0
    assert q.brightness_mean == pytest.approx(255.0)


def test_saturation_threshold() -> None:
    grey = np.full((10, 10), 249, np.uint8)
    grey[0, :7] = 250
    grey[1, :3] = 255
    assert image_quality(grey).saturated_fraction == pytest.approx(0.10)


def test_brightness_and_contrast_of_two_levels() -> None:
    grey = np.zeros((20, 20), np.uint8)
    grey[:, 10:] = 200
    q = image_quality(grey)
    assert q.brightness_mean == pytest.approx(100.0)
    assert q.contrast_rms == pytest.approx(100.0 / 255)


def test_brightness_uses_grey_conversion() -> None:
    img = np.zeros((8, 8, 3), np.uint8)
    img[..., 2] = 200  # red
    assert image_quality(img).brightness_mean == pytest.approx(0.299 * 200, abs=0.5)


def reference_laplacian_variance(grey: npt.NDArray[np.uint8]) -> float:
    """Return var of the 4-neighbour Laplacian, with reflect-101 borders, in numpy."""
    g = np.pad(grey.astype(np.float64), 1, mode="reflect")
    lap = g[:-2, 1:-1] + g[2:, 1:-1] + g[1:-1, :-2] + g[1:-1, 2:] - 4 * g[1:-1, 1:-1]
    return float(lap.var())


def reference_dark_channel_mean(bgr: npt.NDArray[np.uint8], patch: int = 15) -> float:
    """Return the mean dark channel by brute force, patches clipped at the border."""
    m = bgr.min(axis=2).astype(np.float64)
    h, w = m.shape
    r = patch // 2
    out = np.empty_like(m)
    for y in range(h):
        for x in range(w):
            out[y, x] = m[max(0, y - r) : y + r + 1, max(0, x - r) : x + r + 1].min()
    return float(out.mean()) / 255.0


def test_sharpness_and_dark_channel_match_references() -> None:
    rng = np.random.default_rng(11)
    img = rng.integers(0, 256, (37, 53, 3), dtype=np.uint8)
    img[5:20, 10:40] = rng.integers(150, 256, (15, 30, 3), dtype=np.uint8)  # a bright patch
    grey = np.asarray(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), np.uint8)
    q = image_quality(img)
    assert q.sharpness == pytest.approx(reference_laplacian_variance(grey))
    assert q.dark_channel_mean == pytest.approx(reference_dark_channel_mean(img))
    assert q.brightness_mean == pytest.approx(float(grey.mean()))
    assert q.contrast_rms == pytest.approx(float(grey.std()) / 255)


def test_grey_given_by_the_caller_is_the_one_measured() -> None:
    # The grey levels come from `grey` (the dark channel from the colours): the caller's
    # cv2.COLOR_BGR2GRAY gives the numbers of the image alone, and another grey image
    # gives its own brightness, contrast and sharpness.
    rng = np.random.default_rng(12)
    img = rng.integers(0, 256, (37, 53, 3), dtype=np.uint8)
    grey = np.asarray(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), np.uint8)
    assert image_quality(img, grey=grey) == image_quality(img)
    other = rng.integers(0, 256, (37, 53), dtype=np.uint8)
    q = image_quality(img, grey=other)
    assert q.brightness_mean == pytest.approx(float(other.mean()))
    assert q.contrast_rms == pytest.approx(float(other.std()) / 255)
    assert q.sharpness == pytest.approx(reference_laplacian_variance(other))
    assert q.dark_channel_mean == pytest.approx(reference_dark_channel_mean(img))


def test_blur_lowers_sharpness() -> None:
    img = np.random.default_rng(2).integers(0, 256, (100, 120, 3), dtype=np.uint8)
    blurred = np.asarray(cv2.GaussianBlur(img, (7, 7), 2.0), np.uint8)
    assert image_quality(blurred).sharpness < 0.2 * image_quality(img).sharpness


def test_haze_raises_dark_channel() -> None:
    # A scene with saturated colours: each pixel has some dark channel, like a clear day.
    rng = np.random.default_rng(4)
    clear = np.zeros((120, 200, 3), np.uint8)
    for k in range(3):
        clear[:, :, k] = rng.integers(0, 256, (120, 200), dtype=np.uint8)
    clear[rng.random((120, 200)) < 0.5, rng.integers(0, 3)] = 0
    haze = np.full_like(clear, 200)
    hazy = np.asarray(cv2.addWeighted(clear, 0.4, haze, 0.6, 0.0), np.uint8)
    assert image_quality(hazy).dark_channel_mean > image_quality(clear).dark_channel_mean + 0.3


def test_image_quality_rejects_other_images() -> None:
    with pytest.raises(ValueError, match="8-bit"):
        image_quality(np.zeros((4, 4), np.uint16))
    with pytest.raises(ValueError, match="shape"):
        image_quality(np.zeros((4, 4, 4), np.uint8))


def test_field_names_are_fusion_metrics_fields() -> None:
    m = frame_metrics(10, depths(10.0, 20.0, 30.0))
    lq = lidar_quality(np.ones((4, 3)), np.ones(4))
    iq = image_quality(np.full((8, 8, 3), 10, np.uint8))
    msg = FusionMetrics(**asdict(m), **asdict(lq), **asdict(iq))
    assert msg.n_valid == 3
    assert msg.depth_rmse_m == pytest.approx(math.sqrt(200.0 / 3.0))
    assert isinstance(iq, ImageQuality)
