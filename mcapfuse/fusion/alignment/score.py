"""The alignment score J of an extrinsic and its scores under small rotations.

`alignment_score` is the weighted mean of an image's edge map D at the projected depth
edges; `perturbation_scores` evaluates it for the extrinsic rotated about each camera
axis, and `points_near_view` keeps the points some such rotation brings into view.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from ...geometry import Projection, project_points
from ...types import CameraModel, FloatArray
from .edges import EdgeMap

__all__ = [
    "alignment_score",
    "axis_rotation",
    "perturbation_scores",
    "points_near_view",
    "projection_near_view",
]


def alignment_score(edge: EdgeMap, uv: npt.ArrayLike, weights: npt.ArrayLike) -> float:
    """Return J = sum_i w_i D(u_i, v_i) / sum_i w_i, the weighted mean edge value.

    `edge` is D from `edge_map`, `uv` (M, 2) pixels (x right, y down; the pixel nearest
    to each is sampled), `weights` (M,). Points outside the image or not finite count
    in neither sum. Returns 0 when no point (or only zero weight) is left.
    """
    w = np.asarray(weights, dtype=np.float64).reshape(-1)
    n = np.asarray(uv).reshape(-1, 2).shape[0]
    if w.size != n:
        raise ValueError(f"{n} pixels but {w.size} weights")
    inside, values = edge.sample(uv)
    total = float(w[inside].sum())
    if total <= 0:
        return 0.0
    return float(np.dot(w[inside], values)) / total


def axis_rotation(axis: int, angle_deg: float) -> FloatArray:
    """Return the 4x4 rotation by `angle_deg` about axis 0 (x), 1 (y) or 2 (z)."""
    if axis not in (0, 1, 2):
        raise ValueError(f"axis must be 0, 1 or 2, got {axis}")
    c, s = math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R = np.eye(4)
    R[i, i] = R[j, j] = c
    R[i, j], R[j, i] = -s, s
    return R


def perturbation_scores(
    edge: EdgeMap,
    xyz_edges: npt.ArrayLike,
    weights: npt.ArrayLike,
    T_cam_lidar: FloatArray,
    camera: CameraModel,
    *,
    step_deg: float = 0.5,
    steps: int = 4,
) -> FloatArray:
    """Return the alignment scores of the extrinsic rotated about each camera axis.

    `xyz_edges` (M, 3) depth-edge points in the LiDAR frame and `weights` (M,) their
    weights (see `depth_discontinuities`); `edge` the image's `edge_map`.
    Entry [a, k + steps] is `alignment_score` with the extrinsic
    `axis_rotation(a, k * step_deg) @ T_cam_lidar`, k in -steps..steps, so the
    result is (3, 2 * steps + 1) and its centre column is the recorded extrinsic. The
    scores do not depend on the order of the points.
    """
    pts = np.asarray(xyz_edges, dtype=np.float64).reshape(-1, 3)
    w = np.asarray(weights, dtype=np.float64).reshape(-1)
    if w.size != pts.shape[0]:
        raise ValueError(f"{pts.shape[0]} points but {w.size} weights")
    T = np.asarray(T_cam_lidar, dtype=np.float64)
    # Keep only the points that some perturbation can bring into the image: those
    # that land in the image widened by how far the largest rotation moves a pixel.
    near = project_points(pts, T, _widened(camera, steps * step_deg)).index
    # In a canonical order (by x, y, z, weight), so the sums, and the scores to the last
    # bit, do not depend on the order the points came in.
    near = near[np.lexsort((w[near], pts[near, 2], pts[near, 1], pts[near, 0]))]
    pts, w = pts[near], w[near]
    angles = [(axis, k) for axis in range(3) for k in range(-steps, steps + 1)]
    scores = np.empty((3, 2 * steps + 1))
    if camera.distorted:  # the lens model's projection (project_points), one extrinsic at a time
        for axis, k in angles:
            proj = project_points(pts, axis_rotation(axis, k * step_deg) @ T, camera)
            scores[axis, k + steps] = alignment_score(edge, proj.uv, w[proj.index])
        return scores
    # Rectified: every rotation of the points in the camera frame in one product.
    cam = pts @ T[:3, :3].T + T[:3, 3]
    R = np.stack([axis_rotation(axis, k * step_deg)[:3, :3] for axis, k in angles])
    P = camera.P if np.any(camera.P) else np.hstack([camera.K, np.zeros((3, 1))])
    # (M, 3) points times (3, 3 per rotation): the rotated depth and projection at once.
    depth = cam @ R[:, 2, :].T  # (M, rotations)
    image = (cam @ (P[:, :3] @ R).transpose(2, 0, 1).reshape(3, -1)).reshape(
        -1, len(angles), 3
    ) + P[:, 3]
    with np.errstate(invalid="ignore", divide="ignore"):
        u, v = (image[..., 0] / image[..., 2]).T, (image[..., 1] / image[..., 2]).T
        # project_points' validity rule, then alignment_score's nearest pixel.
        col, row = np.rint(u), np.rint(v)
        valid = (depth.T > 0) & (u >= 0) & (u < camera.width) & (col < edge.width)
        valid &= (v >= 0) & (v < camera.height) & (row < edge.height)
    cells = (
        np.where(valid, row, 0).astype(np.intp) // edge.scale,
        np.where(valid, col, 0).astype(np.intp) // edge.scale,
    )
    weight = np.where(valid, w, 0.0)
    total = weight.sum(axis=1)
    sums = (weight * edge.values[cells]).sum(axis=1)
    flat = np.divide(sums, total, out=np.zeros_like(sums), where=total > 0)
    for a, (axis, k) in enumerate(angles):
        scores[axis, k + steps] = flat[a]
    return scores


def points_near_view(
    xyz: npt.ArrayLike, T_cam_lidar: FloatArray, camera: CameraModel, margin_deg: float
) -> npt.NDArray[np.intp]:
    """Return the indices (ascending) of the (N, 3) points that land in the image widened
    on each side by as far as a rotation of `margin_deg` moves a pixel (see `_widened`)."""
    return project_points(xyz, T_cam_lidar, _widened(camera, margin_deg)).index


def projection_near_view(
    proj: Projection, camera: CameraModel, margin_deg: float
) -> npt.NDArray[np.intp]:
    """Return `points_near_view` of the points `proj` projected into `camera` (through
    the same extrinsic), from the camera-frame coordinates it keeps: the same indices,
    without transforming the points again. Raises ValueError when `proj` keeps none."""
    return proj.landing(_widened(camera, margin_deg))


def _widened(camera: CameraModel, angle_deg: float) -> CameraModel:
    """Return `camera` with a border added on each side, wide enough for a rotation.

    A rotation by theta moves a pixel at angle phi from the optical axis by about
    f theta / cos^2(phi) (pitch, yaw) or r theta (roll); at the image's corner
    (r = d, tan(phi) = d / f) both are below tan(theta) (f + d^2 / f). Shifting the
    principal point by the border keeps every pixel's place, with or without
    distortion (which acts before K).
    """
    # The focal lengths of the matrix project_points uses: P, unless distorted or unset.
    M = camera.P if np.any(camera.P) and not camera.distorted else camera.K
    f_long, f_short = float(max(M[0, 0], M[1, 1])), float(min(M[0, 0], M[1, 1]))
    d = math.hypot(camera.width, camera.height) / 2
    border = math.ceil(math.tan(math.radians(abs(angle_deg))) * (f_long + d * d / f_short)) + 1
    shift = np.array([[1.0, 0.0, border], [0.0, 1.0, border], [0.0, 0.0, 1.0]])
    return CameraModel(
        frame_id=camera.frame_id,
        width=camera.width + 2 * border,
        height=camera.height + 2 * border,
        K=shift @ camera.K,
        D=camera.D,
        distortion_model=camera.distortion_model,
        R=camera.R,
        P=shift @ camera.P,
    )
