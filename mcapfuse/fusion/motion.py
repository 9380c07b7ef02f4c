"""Motion compensation: each point of a scan moved to where it was when the image was taken.

A point measured at time t in the LiDAR frame L is, at the image's stamp t_img,

    p_ref = T_L(t_img)<-W  T_W<-L(t)  p        (W a fixed frame: the world, odom)

in the LiDAR frame at t_img; the camera's extrinsic at t_img then projects it as any other
point. The main process, which holds the /tf tree, samples T_L(t_img)<-L(t) at K times
spread evenly over the scan's times (`scan_motion`); the worker interpolates it per point,
vectorised (`apply_motion`). The same step removes the scan-to-image offset: a scan without
per-point times is moved as one, from its stamp to the image's.

Interpolation error: between two samples h = sweep / (K - 1) apart, each point gets the
linear blend (1 - w) T_k p + w T_k+1 p. Against the /tf tree's own interpolation (linear
translation, slerp rotation) it differs by at most r theta^2 / 8 for a rotation of theta
between samples at range r, plus h^2 a_max / 8 where the trajectory bends (a_max its
acceleration, or a /tf sample's kink of velocity between two of ours: at most h dv / 4).
For a 100 ms sweep and K = 16 (h = 6.7 ms): a yaw rate of 1 rad/s gives theta = 6.7 mrad,
0.11 mm at 20 m; 5 m/s^2 gives 0.03 mm; a kink of 1 m/s between 10 Hz poses 1.7 mm.
The arithmetic is float32, as the points are: 5 um at 80 m.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ..geometry import TransformTree
from ..types import FloatArray

__all__ = [
    "DESKEW_MODES",
    "EXTRAPOLATE_NS",
    "SAMPLES",
    "MotionResult",
    "ScanMotion",
    "apply_motion",
    "scan_motion",
]

#: `fuse --deskew`: auto (where per-point times and ego motion both exist), on (also a
#: scan without times, moved as one to the image's stamp), off (nothing moves).
DESKEW_MODES = ("auto", "on", "off")
#: Poses sampled across a sweep (see the module's error bound).
SAMPLES = 16
#: How far past the last (before the first) /tf sample the ego motion is continued: the
#: last points of a sweep come half a sweep after its stamp, and the pose that covers
#: them may not be read yet when the frame is fused.
EXTRAPOLATE_NS = 100_000_000


@dataclass(frozen=True, eq=False)
class ScanMotion:
    """The ego motion of one scan against one image, for a worker: small, picklable.

    `times_s` (K,) ascending sample times in s from the scan's stamp; `T_ref_lidar`
    (K, 4, 4) the LiDAR's pose at each, in the LiDAR frame at the image's stamp;
    `point_times_s` (N,) float32 s from the stamp (float32 keeps 7.5 ns at 0.1 s), or
    None: every point at the stamp (K = 1).
    """

    times_s: FloatArray
    T_ref_lidar: FloatArray
    point_times_s: npt.NDArray[np.float32] | None

    @property
    def sweep_ms(self) -> float:
        """Return the span of the per-point times, ms (0: moved as one)."""
        return float(self.times_s[-1] - self.times_s[0]) * 1e3


@dataclass(frozen=True)
class MotionResult:
    """What motion compensation did to a frame (FusionMetrics.deskew_*)."""

    applied: bool = False
    max_correction_m: float = 0.0
    sweep_ms: float = 0.0


def scan_motion(
    tree: TransformTree,
    lidar_frame: str,
    fixed_frame: str,
    scan_ns: int,
    image_ns: int,
    times_ns: npt.NDArray[np.int64] | None,
    *,
    samples: int = SAMPLES,
) -> ScanMotion:
    """Sample the motion of a scan stamped `scan_ns` towards an image at `image_ns`.

    `times_ns` (N,) are the points' times from `scan_ns` (None or empty: the scan is
    moved as one); `fixed_frame` a frame that does not move with the vehicle
    (`TransformTree.moving_frame`). Raises CalibrationError when the tree does not link
    the two frames.
    """
    if times_ns is None or times_ns.size == 0 or int(times_ns.min()) == int(times_ns.max()):
        offset = 0 if times_ns is None or times_ns.size == 0 else int(times_ns[0])
        rel = np.array([offset], dtype=np.int64)
    else:
        spread = np.linspace(int(times_ns.min()), int(times_ns.max()), samples)
        rel = np.rint(spread).astype(np.int64)
    T_lidar_world = np.linalg.inv(
        tree.lookup(fixed_frame, lidar_frame, image_ns, extrapolate_ns=EXTRAPOLATE_NS)
    )
    T = np.stack(
        [
            T_lidar_world
            @ tree.lookup(fixed_frame, lidar_frame, scan_ns + int(t), extrapolate_ns=EXTRAPOLATE_NS)
            for t in rel
        ]
    )
    point_times = None
    if times_ns is not None and rel.size > 1:
        point_times = (times_ns / 1e9).astype(np.float32)
    return ScanMotion(times_s=rel / 1e9, T_ref_lidar=T, point_times_s=point_times)


def apply_motion(
    xyz: npt.NDArray[np.float32], motion: ScanMotion
) -> tuple[npt.NDArray[np.float32], float]:
    """Return the (N, 3) points moved to the image's stamp, and the largest move (m).

    Each point takes the blend of the two poses sampled around its time (module
    docstring), in float32 like the points (5 um at 80 m: the poses are relative, a few
    metres); non-finite points stay so and do not count in the largest move.
    """
    p = np.asarray(xyz, dtype=np.float32)
    T = motion.T_ref_lidar.astype(np.float32)
    if motion.point_times_s is None or T.shape[0] == 1:
        moved = _transformed(p.T, T[0]).T
    else:
        moved = _blended(p, motion.point_times_s, motion.times_s, T)
    with np.errstate(invalid="ignore", over="ignore"):
        d = moved - p
        shift = d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2]
    finite = shift[np.isfinite(shift)]
    largest = float(np.sqrt(finite.max(), dtype=np.float64)) if finite.size else 0.0
    return np.ascontiguousarray(moved), largest


def _transformed(X: npt.NDArray[np.float32], T: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
    """Return T X of (3, n) points, row by row (no BLAS threads for a 3x3 product)."""
    out = np.empty_like(X)
    for i in range(3):
        out[i] = T[i, 0] * X[0] + T[i, 1] * X[1] + T[i, 2] * X[2] + T[i, 3]
    return out


def _blended(
    p: npt.NDArray[np.float32],
    times_s: npt.NDArray[np.float32],
    samples_s: FloatArray,
    T: npt.NDArray[np.float32],
) -> npt.NDArray[np.float32]:
    """Return (1 - w) T_k p + w T_k+1 p for each of the (N, 3) points, k and w from its
    time.

    The points are grouped by interval (a stable radix sort of small keys), so each
    interval's two poses apply to a slice as scalars: 2x faster than gathering a
    blended 3x4 matrix per point.
    """
    h = np.float32(samples_s[1] - samples_s[0])
    pos = (times_s - np.float32(samples_s[0])) / h
    # Times lie within the samples (they span min..max), so truncation is the floor.
    k = np.clip(pos.astype(np.int16), 0, T.shape[0] - 2)
    w = np.clip(pos - k, 0, 1).astype(np.float32)
    order = np.argsort(k, kind="stable")
    bounds = np.searchsorted(k[order], np.arange(T.shape[0]))
    X, ws = p.T[:, order], w[order]  # (3, N): each coordinate contiguous
    out = np.empty_like(X)
    for j in range(T.shape[0] - 1):
        s, e = bounds[j], bounds[j + 1]
        A, D = T[j], T[j + 1] - T[j]
        x, y, z, wj = X[0, s:e], X[1, s:e], X[2, s:e], ws[s:e]
        for i in range(3):
            out[i, s:e] = (A[i, 0] * x + A[i, 1] * y + A[i, 2] * z + A[i, 3]) + wj * (
                D[i, 0] * x + D[i, 1] * y + D[i, 2] * z + D[i, 3]
            )
    moved = np.empty_like(p)
    moved[order] = out.T
    return moved
