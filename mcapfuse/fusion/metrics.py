"""Per-frame metrics: LiDAR-camera agreement, LiDAR quality and camera image quality.

Every field name is the name of the matching `mcapfuse.FusionMetrics` field, so a
message can be filled with `FusionMetrics(**dataclasses.asdict(m), ...)`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from ..geometry import Projection

__all__ = [
    "BAND_FAR_M",
    "BAND_NEAR_M",
    "NEAR_RETURN_M",
    "FrameMetrics",
    "ImageQuality",
    "LidarQuality",
    "count_nonfinite",
    "frame_metrics",
    "image_quality",
    "lidar_quality",
]

#: Depth and range bands (metres): near < BAND_NEAR_M <= mid < BAND_FAR_M <= far.
BAND_NEAR_M = 20.0
BAND_FAR_M = 40.0
#: A LiDAR return closer than this (range, metres) counts as a near return (dust, spray).
NEAR_RETURN_M = 3.0
#: Grey level from which a pixel counts as saturated.
SATURATED_LEVEL = 250
#: Side of the dark channel's square patch, pixels (He et al. 2009 use 15).
DARK_CHANNEL_PATCH = 15


@dataclass(frozen=True)
class FrameMetrics:
    """Agreement of one camera image with one LiDAR scan.

    Coverages are percentages of `n_total`; the three bands add up to `coverage_pct`.
    Depths are camera Z in metres over the valid points (0 when there are none).
    """

    n_total: int
    n_valid: int
    n_nonfinite: int
    coverage_pct: float
    depth_mean_m: float
    depth_rmse_m: float
    coverage_near_pct: float
    coverage_mid_pct: float
    coverage_far_pct: float


@dataclass(frozen=True)
class LidarQuality:
    """LiDAR-side quality of a whole scan; fractions are shares of its finite points."""

    intensity_mean: float
    near_return_fraction: float
    returns_near_fraction: float
    returns_mid_fraction: float
    returns_far_fraction: float


@dataclass(frozen=True)
class ImageQuality:
    """Camera-side quality of one image, on its 8-bit grey version (dark channel: colour)."""

    brightness_mean: float
    saturated_fraction: float
    contrast_rms: float
    sharpness: float
    dark_channel_mean: float


def _finite_rows(xyz: npt.ArrayLike) -> npt.NDArray[np.bool_]:
    pts = np.asarray(xyz).reshape(-1, 3)
    # Column by column: 15x faster than isfinite(pts).all(axis=1) on a 120k-point scan.
    finite: npt.NDArray[np.bool_] = (
        np.isfinite(pts[:, 0]) & np.isfinite(pts[:, 1]) & np.isfinite(pts[:, 2])
    )
    return finite


def count_nonfinite(xyz: npt.ArrayLike) -> int:
    """Return how many points of (N, 3) `xyz` have a NaN or infinite coordinate."""
    finite = _finite_rows(xyz)
    return int(finite.size - np.count_nonzero(finite))


def frame_metrics(n_total: int, proj: Projection, *, n_nonfinite: int = 0) -> FrameMetrics:
    """Return the agreement metrics of a scan of `n_total` points and its projection.

    `proj` holds only the valid points (Z > 0, inside the image), so n_valid is its
    size; `n_nonfinite` (see `count_nonfinite`) is passed through. Raises ValueError
    when the projection has more points than the scan.
    """
    depth = np.asarray(proj.depth_m, dtype=np.float64).reshape(-1)
    n_valid = int(depth.size)
    if n_valid > n_total:
        raise ValueError(f"projection has {n_valid} points but the scan only {n_total}")

    def pct(count: int) -> float:
        return 100.0 * count / n_total if n_total else 0.0

    if n_valid:
        mean = float(depth.mean())
        rmse = float(np.sqrt(np.mean((depth - mean) ** 2)))
    else:
        mean = rmse = 0.0
    n_near = int(np.count_nonzero(depth < BAND_NEAR_M))
    n_far = int(np.count_nonzero(depth >= BAND_FAR_M))
    return FrameMetrics(
        n_total=int(n_total),
        n_valid=n_valid,
        n_nonfinite=int(n_nonfinite),
        coverage_pct=pct(n_valid),
        depth_mean_m=mean,
        depth_rmse_m=rmse,
        coverage_near_pct=pct(n_near),
        coverage_mid_pct=pct(n_valid - n_near - n_far),
        coverage_far_pct=pct(n_far),
    )


def lidar_quality(xyz: npt.ArrayLike, intensity: npt.ArrayLike | None) -> LidarQuality:
    """Return the quality of a scan: `xyz` (N, 3) in the sensor's frame, `intensity` (N,).

    Range is the distance from the sensor's origin, compared squared with the squared
    limits in the points' own precision (float32 for KITTI: within 3e-7 of exact, so
    only a point that close to a limit could change band). Only points with finite
    coordinates count; the intensity mean also skips non-finite intensities. With no
    intensity channel, or no finite points, the affected values are 0.
    """
    pts = np.asarray(xyz).reshape(-1, 3)
    if pts.dtype.kind != "f":
        pts = pts.astype(np.float64)
    finite = _finite_rows(pts)
    n = int(np.count_nonzero(finite))
    x, y, z = pts[:, 0], pts[:, 1], pts[:, 2]
    with np.errstate(over="ignore", invalid="ignore"):
        # NaN rows compare false everywhere; rows with an infinity only reach "far".
        range_sq = x * x + y * y + z * z

    def share(count: int) -> float:
        return count / n if n else 0.0

    near = int(np.count_nonzero(range_sq < BAND_NEAR_M**2))
    below_far = int(np.count_nonzero(range_sq < BAND_FAR_M**2))
    intensity_mean = 0.0
    if intensity is not None:
        values = np.asarray(intensity, dtype=np.float64).reshape(-1)
        if values.size != pts.shape[0]:
            raise ValueError(f"{pts.shape[0]} points but {values.size} intensities")
        counted = finite & np.isfinite(values)
        if counted.any():
            intensity_mean = float(np.mean(values, where=counted))
    return LidarQuality(
        intensity_mean=intensity_mean,
        near_return_fraction=share(int(np.count_nonzero(range_sq < NEAR_RETURN_M**2))),
        returns_near_fraction=share(near),
        returns_mid_fraction=share(below_far - near),
        returns_far_fraction=share(n - below_far),
    )


def image_quality(
    image_bgr: npt.NDArray[np.uint8], *, grey: npt.NDArray[np.uint8] | None = None
) -> ImageQuality:
    """Return the quality of an 8-bit image, (H, W, 3) BGR or (H, W) grey, at full size.

    brightness_mean: mean grey level 0..255; saturated_fraction: share of grey pixels
    >= 250; contrast_rms: standard deviation of the grey level / 255; sharpness:
    variance of the grey image's Laplacian (3x3 aperture); dark_channel_mean: mean over
    pixels of the minimum, over a 15x15 patch (clipped at the border), of the minimum
    over the colour channels, / 255 (He et al. 2009; for a grey image the grey level).
    `grey`, the caller's cv2.COLOR_BGR2GRAY of a BGR image, saves converting it again.
    Raises ValueError for another dtype or shape.
    """
    img = np.asarray(image_bgr)
    if img.dtype != np.uint8:
        raise ValueError(f"expected an 8-bit image, got dtype {img.dtype}")
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim == 2:
        grey = channel_min = img
    elif img.ndim == 3 and img.shape[2] == 3:
        if grey is None:
            grey = np.asarray(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), np.uint8)
        channel_min = np.asarray(cv2.min(cv2.min(img[:, :, 0], img[:, :, 1]), img[:, :, 2]))
    else:
        raise ValueError(f"expected an (H, W) or (H, W, 3) image, got shape {img.shape}")
    if grey.size == 0:
        raise ValueError("expected a non-empty image")
    grey = np.ascontiguousarray(grey)
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (DARK_CHANNEL_PATCH, DARK_CHANNEL_PATCH))
    # Erosion is the patch minimum; its default border never wins the minimum, so
    # patches are clipped at the image border.
    dark = np.asarray(cv2.erode(np.ascontiguousarray(channel_min), kernel), np.uint8)
    saturated = np.count_nonzero(grey >= SATURATED_LEVEL)
    # The Laplacian of 8-bit levels is an integer within +-1020: 16 bits hold it exactly.
    laplacian = np.asarray(cv2.Laplacian(grey, cv2.CV_16S), np.int16)
    return ImageQuality(
        brightness_mean=_mean(grey),
        saturated_fraction=int(saturated) / grey.size,
        contrast_rms=float(np.sqrt(_variance(grey))) / 255.0,
        sharpness=_variance(laplacian),
        dark_channel_mean=_mean(dark) / 255.0,
    )


def _mean(values: npt.NDArray[np.integer[Any]]) -> float:
    return float(cv2.sumElems(values)[0]) / values.size


def _variance(values: npt.NDArray[np.integer[Any]]) -> float:
    """Return the variance of an integer image from its sums, which are exact in float64.

    (Up to 2^53 / 2^20 pixels of 10-bit values; cv2.meanStdDev's own variance is off by
    ~1e-8 even on a uniform image.) Never negative.
    """
    n = values.size
    total = float(cv2.sumElems(values)[0])
    squares = float(cv2.norm(values, cv2.NORM_L2SQR))
    return max(0.0, (squares - total * total / n) / n)
