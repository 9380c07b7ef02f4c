"""The projection the fusion code consumes: known points land on hand-computed pixels."""

from __future__ import annotations

import numpy as np
import pytest

from mcapfuse.geometry import project_points
from mcapfuse.types import CameraModel


def test_known_point_lands_on_hand_computed_pixel(camera: CameraModel) -> None:
    # u = 500 * 2 / 10 + 320 = 420, v = 500 * -1 / 10 + 240 = 190.
    proj = project_points([[2.0, -1.0, 10.0]], np.eye(4), camera)
    np.testing.assert_allclose(proj.uv, [[420.0, 190.0]], atol=1e-12)
    np.testing.assert_allclose(proj.depth_m, [10.0])
    assert proj.index.tolist() == [0]


def test_transform_is_applied_before_projection(camera: CameraModel) -> None:
    # The source frame sits 5 m behind the camera: Z_cam = Z_src + 5.
    T_cam_src = np.eye(4)
    T_cam_src[2, 3] = 5.0
    proj = project_points([[1.0, 0.0, 5.0]], T_cam_src, camera)
    np.testing.assert_allclose(proj.uv, [[370.0, 240.0]], atol=1e-12)
    np.testing.assert_allclose(proj.depth_m, [10.0])


# At Z = 25: X = 16 gives u = 640 = W exactly, X = -16 gives u = 0; Y = 12 gives v = 480 = H,
# Y = -12 gives v = 0 (all exact in floating point).
@pytest.mark.parametrize(
    ("xyz", "valid"),
    [
        ((16.0, 0.0, 25.0), False),  # u == W
        ((-16.0, 0.0, 25.0), True),  # u == 0
        ((0.0, 12.0, 25.0), False),  # v == H
        ((0.0, -12.0, 25.0), True),  # v == 0
        ((15.999, 11.999, 25.0), True),  # just inside the far corner
        ((-16.001, 0.0, 25.0), False),  # u < 0
        ((0.0, 0.0, 0.0), False),  # Z == 0
        ((0.0, 0.0, -5.0), False),  # behind the camera
        ((np.nan, 0.0, 10.0), False),
        ((0.0, 0.0, np.inf), False),
    ],
)
def test_validity_rule(camera: CameraModel, xyz: tuple[float, float, float], valid: bool) -> None:
    proj = project_points([xyz], np.eye(4), camera)
    assert (proj.index.size == 1) is valid


def test_exact_border_pixels(camera: CameraModel) -> None:
    proj = project_points([[-16.0, -12.0, 25.0]], np.eye(4), camera)
    assert proj.uv.tolist() == [[0.0, 0.0]]


def _scan(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Return 5,000 float32 points around a camera (some behind it, a few NaN) and a
    rotated, shifted extrinsic."""
    rng = np.random.default_rng(seed)
    xyz = rng.uniform([-40, -30, -20], [40, 30, 60], size=(5000, 3)).astype(np.float32)
    xyz[::97] = np.nan
    c, s = np.cos(0.1), np.sin(0.1)
    T = np.array([[c, 0.0, s, 0.3], [0.0, 1.0, 0.0, -0.2], [-s, 0.0, c, 1.5], [0.0, 0.0, 0.0, 1.0]])
    return xyz, T


def _by_hand(xyz: np.ndarray, T: np.ndarray, K: np.ndarray, width: int, height: int) -> list[int]:
    """Return the indices of the points a pinhole [K | 0] puts in a width x height image,
    by the matrix product and the division, nothing of mcapfuse."""
    cam = xyz.astype(np.float64) @ T[:3, :3].T + T[:3, 3]
    with np.errstate(invalid="ignore", divide="ignore"):
        pix = cam @ K.T
        u, v = pix[:, 0] / pix[:, 2], pix[:, 1] / pix[:, 2]
        ok = (cam[:, 2] > 0) & (u >= 0) & (u < width) & (v >= 0) & (v < height)
    return np.flatnonzero(ok).tolist()


@pytest.mark.parametrize("border", [0, 100])
def test_landing_in_a_wider_camera_equals_projecting_again(
    camera: CameraModel, border: int
) -> None:
    # A camera of the same frame with its principal point shifted by the border and the
    # image widened alike: the points landing in it, from the kept camera-frame
    # coordinates, are those the pinhole formula puts there.
    xyz, T = _scan(3)
    shift = np.array([[1.0, 0.0, border], [0.0, 1.0, border], [0.0, 0.0, 1.0]])
    wide_K = shift @ camera.K
    wide = CameraModel(
        frame_id="cam",
        width=camera.width + 2 * border,
        height=camera.height + 2 * border,
        K=wide_K,
        P=np.hstack([wide_K, np.zeros((3, 1))]),
    )
    proj = project_points(xyz, T, camera)
    expected = _by_hand(xyz, T, wide_K, wide.width, wide.height)
    assert proj.index.size > 500
    assert (len(expected) > proj.index.size) is (border > 0)  # a border lets more in
    assert proj.landing(wide).tolist() == expected
    assert proj.landing(wide).tolist() == project_points(xyz, T, wide).index.tolist()
    assert proj.landing(camera).tolist() == proj.index.tolist()


def test_landing_through_a_lens_equals_opencv() -> None:
    # plumb_bob: the points landing in the image are those cv2.projectPoints puts there.
    import cv2

    xyz, T = _scan(4)
    K = np.array([[400.0, 0.0, 320.0], [0.0, 400.0, 240.0], [0.0, 0.0, 1.0]])
    D = np.array([-0.05, 0.01, 0.001, -0.001, 0.0])
    lensed = CameraModel(
        frame_id="cam", width=640, height=480, K=K, D=D, distortion_model="plumb_bob"
    )
    cam = xyz.astype(np.float64) @ T[:3, :3].T + T[:3, 3]
    front = np.flatnonzero(cam[:, 2] > 0)
    # Only points well inside the lens's valid field, where the model is one-to-one.
    front = front[np.hypot(cam[front, 0], cam[front, 1]) < 0.9 * cam[front, 2]]
    pix, _ = cv2.projectPoints(cam[front], np.zeros(3), np.zeros(3), K, D)
    u, v = pix[:, 0, 0], pix[:, 0, 1]
    inside = (u >= 0) & (u < 640) & (v >= 0) & (v < 480)
    proj = project_points(xyz[front], T, lensed)
    assert proj.index.size > 500
    assert proj.landing(lensed).tolist() == np.flatnonzero(inside).tolist()


def test_landing_needs_the_camera_frame_coordinates(camera: CameraModel) -> None:
    bare = project_points([[0.0, 0.0, 5.0]], np.eye(4), camera)
    bare = type(bare)(index=bare.index, uv=bare.uv, depth_m=bare.depth_m, front=bare.front)
    with pytest.raises(ValueError, match="camera-frame"):
        bare.landing(camera)
