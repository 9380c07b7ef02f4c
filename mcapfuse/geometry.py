"""Rigid transforms, a transform tree, and the projection of points into a camera.

Names follow pykitti: `T_dst_src` is a 4x4 matrix taking points from frame `src` to
frame `dst` (p_dst = T_dst_src @ p_src).
"""

from __future__ import annotations

import bisect
import itertools
from collections import defaultdict, deque
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from .errors import CalibrationError
from .lens import Lens, lens_for
from .types import CameraModel, FloatArray, Transform

__all__ = [
    "Projection",
    "TransformTree",
    "camera_pixels",
    "homogeneous",
    "matrix_from_transform",
    "project_points",
    "quaternion_from_matrix",
    "rotation_from_quaternion",
    "transform_from_matrix",
]


def homogeneous(R: npt.ArrayLike, t: npt.ArrayLike) -> FloatArray:
    """Return the 4x4 matrix [[R, t], [0, 1]]."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(R, dtype=np.float64).reshape(3, 3)
    T[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
    return T


def quaternion_from_matrix(R: npt.ArrayLike) -> FloatArray:
    """Return the unit quaternion (x, y, z, w), w >= 0, of the rotation nearest to R.

    KITTI's rotations are printed to 7 digits and are not exactly orthonormal; the
    nearest rotation (by SVD) keeps the error at the 1e-7 rad level.
    """
    U, _, Vt = np.linalg.svd(np.asarray(R, dtype=np.float64).reshape(3, 3))
    M = U @ Vt
    if np.linalg.det(M) < 0:
        raise CalibrationError(f"rotation matrix is a reflection: {M.tolist()}")
    tr = M[0, 0] + M[1, 1] + M[2, 2]
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [(M[2, 1] - M[1, 2]) / s, (M[0, 2] - M[2, 0]) / s, (M[1, 0] - M[0, 1]) / s, s / 4]
    elif M[0, 0] > M[1, 1] and M[0, 0] > M[2, 2]:
        s = 2.0 * np.sqrt(1.0 + M[0, 0] - M[1, 1] - M[2, 2])
        q = [s / 4, (M[0, 1] + M[1, 0]) / s, (M[0, 2] + M[2, 0]) / s, (M[2, 1] - M[1, 2]) / s]
    elif M[1, 1] > M[2, 2]:
        s = 2.0 * np.sqrt(1.0 + M[1, 1] - M[0, 0] - M[2, 2])
        q = [(M[0, 1] + M[1, 0]) / s, s / 4, (M[1, 2] + M[2, 1]) / s, (M[0, 2] - M[2, 0]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + M[2, 2] - M[0, 0] - M[1, 1])
        q = [(M[0, 2] + M[2, 0]) / s, (M[1, 2] + M[2, 1]) / s, s / 4, (M[1, 0] - M[0, 1]) / s]
    quat = np.asarray(q, dtype=np.float64)
    quat /= np.linalg.norm(quat)
    return -quat if quat[3] < 0 else quat


def rotation_from_quaternion(q: npt.ArrayLike) -> FloatArray:
    """Return the 3x3 rotation of quaternion (x, y, z, w); it need not be normalised."""
    x, y, z, w = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_from_transform(tf: Transform) -> FloatArray:
    """Return T_parent_child of a Transform."""
    return homogeneous(rotation_from_quaternion(tf.rotation), tf.translation)


def transform_from_matrix(
    T_parent_child: FloatArray,
    parent: str,
    child: str,
    timestamp_ns: int = 0,
    *,
    static: bool = False,
) -> Transform:
    """Return the Transform (pose of `child` in `parent`) of a 4x4 matrix."""
    return Transform(
        timestamp_ns=timestamp_ns,
        parent_frame_id=parent,
        child_frame_id=child,
        translation=np.asarray(T_parent_child[:3, 3], dtype=np.float64).copy(),
        rotation=quaternion_from_matrix(T_parent_child[:3, :3]),
        static=static,
    )


def _slerp(q0: FloatArray, q1: FloatArray, a: float) -> FloatArray:
    d = float(np.dot(q0, q1))
    if d < 0:
        q1, d = -q1, -d
    if d > 0.9995:
        q = q0 + a * (q1 - q0)
        return q / np.linalg.norm(q)
    theta = np.arccos(d)
    q = (np.sin((1 - a) * theta) * q0 + np.sin(a * theta) * q1) / np.sin(theta)
    return np.asarray(q, dtype=np.float64)


def _same_pose(a: Transform, b: Transform) -> bool:
    """Return whether two transforms are the same pose, to 1e-9 (m, quaternion units)."""
    qa, qb = (q / np.linalg.norm(q) for q in (a.rotation, b.rotation))
    return bool(
        np.allclose(a.translation, b.translation, rtol=0, atol=1e-9)
        and abs(abs(float(np.dot(qa, qb))) - 1.0) < 1e-12
    )


class TransformTree:
    """Buffer static and timestamped transforms and look up T_target_source at a time.

    Dynamic edges are interpolated (linear translation, slerp rotation) between the two
    nearest samples and held constant outside them; static edges hold at every time.
    `max_history` bounds the samples kept per edge, so memory stays flat on long drives.
    """

    def __init__(self, *, max_history: int = 2000) -> None:
        self._static: dict[tuple[str, str], FloatArray] = {}
        self._times: dict[tuple[str, str], list[int]] = defaultdict(list)
        self._samples: dict[tuple[str, str], list[Transform]] = defaultdict(list)
        self._neighbours: dict[str, set[str]] = defaultdict(set)
        self._parent: dict[str, str] = {}
        # Timestamped edges with two samples that differ (see moving_frame).
        self._varies: set[tuple[str, str]] = set()
        self._max_history = max_history

    @property
    def frames(self) -> list[str]:
        """Return every frame id known, sorted."""
        return sorted(self._neighbours)

    def add(self, tf: Transform) -> None:
        """Add one transform (pose of child in parent)."""
        key = (tf.parent_frame_id, tf.child_frame_id)
        self._neighbours[tf.parent_frame_id].add(tf.child_frame_id)
        self._neighbours[tf.child_frame_id].add(tf.parent_frame_id)
        if tf.static:
            self._static[key] = matrix_from_transform(tf)
            self._parent[tf.child_frame_id] = tf.parent_frame_id
            return
        self._parent[tf.child_frame_id] = tf.parent_frame_id
        times, samples = self._times[key], self._samples[key]
        if samples and key not in self._varies and not _same_pose(samples[0], tf):
            self._varies.add(key)
        i = bisect.bisect_right(times, tf.timestamp_ns)
        if i > 0 and times[i - 1] == tf.timestamp_ns:
            samples[i - 1] = tf
        else:
            times.insert(i, tf.timestamp_ns)
            samples.insert(i, tf)
        if len(times) > self._max_history:
            del times[0], samples[0]

    def _edge(
        self, parent: str, child: str, time_ns: int, extrapolate_ns: int = 0
    ) -> FloatArray | None:
        key = (parent, child)
        if key in self._static:
            return self._static[key]
        times = self._times.get(key)
        if not times:
            return None
        samples = self._samples[key]
        i = bisect.bisect_left(times, time_ns)
        if len(times) > 1 and extrapolate_ns > 0:
            # Beyond an end, continue the nearest interval's motion for up to
            # extrapolate_ns (slerp's geodesic continues past 0 and 1), then hold.
            if i == 0 and times[0] - time_ns <= extrapolate_ns:
                i = 1
            elif i == len(times) and time_ns - times[-1] <= extrapolate_ns:
                i = len(times) - 1
        if i == 0:
            return matrix_from_transform(samples[0])
        if i == len(times):
            return matrix_from_transform(samples[-1])
        a_tf, b_tf = samples[i - 1], samples[i]
        a = (time_ns - times[i - 1]) / (times[i] - times[i - 1])
        t = (1 - a) * a_tf.translation + a * b_tf.translation
        q = _slerp(
            a_tf.rotation / np.linalg.norm(a_tf.rotation),
            b_tf.rotation / np.linalg.norm(b_tf.rotation),
            a,
        )
        return homogeneous(rotation_from_quaternion(q), t)

    def _path(self, source: str, target: str) -> list[str] | None:
        previous: dict[str, str | None] = {source: None}
        queue = deque([source])
        while queue:
            frame = queue.popleft()
            if frame == target:
                path = [frame]
                while (p := previous[path[-1]]) is not None:
                    path.append(p)
                return path[::-1]
            for n in sorted(self._neighbours.get(frame, ())):
                if n not in previous:
                    previous[n] = frame
                    queue.append(n)
        return None

    def can_transform(self, target: str, source: str) -> bool:
        """Return whether a chain of transforms links `source` to `target`."""
        return source == target or self._path(source, target) is not None

    def moving_frame(self, source: str) -> str | None:
        """Return the root of `source`'s chain of parents when that chain moves, else None.

        The root (the world, map, odom: the frame with no parent) is the fixed frame of
        motion compensation; the chain moves when one of its timestamped edges holds two
        samples that differ (KITTI's conversions repeat the static extrinsics on /tf at
        every frame: repeated, they move nothing).
        """
        frame, seen, moves = source, {source}, False
        while (parent := self._parent.get(frame)) is not None and parent not in seen:
            moves = moves or (parent, frame) in self._varies
            seen.add(parent)
            frame = parent
        return frame if moves else None

    def lookup(
        self, target: str, source: str, time_ns: int, *, extrapolate_ns: int = 0
    ) -> FloatArray:
        """Return T_target_source at `time_ns`.

        Outside a dynamic edge's samples the nearest is held, or with `extrapolate_ns`
        the motion of the last (first) interval is continued for up to that long (a
        scan's last points come 50 ms after its stamp, before the next 10 Hz pose).
        Raises CalibrationError naming both frames and the frames known when no chain
        of transforms connects them.
        """
        if source == target:
            return np.eye(4)
        path = self._path(source, target)
        if path is None:
            known = ", ".join(self.frames) or "none"
            raise CalibrationError(
                f"no transform chain from frame '{source}' to frame '{target}' "
                f"(frames known: {known})"
            )
        T = np.eye(4)
        for a, b in itertools.pairwise(path):
            step = self._edge(b, a, time_ns, extrapolate_ns)  # pose of a in b: T_b_a
            if step is None:
                backward = self._edge(a, b, time_ns, extrapolate_ns)
                assert backward is not None
                step = np.linalg.inv(backward)
            T = step @ T
        return T


#: A coordinate of N points: float32 (a scan's own) or float64.
_Column = npt.NDArray[np.float32] | npt.NDArray[np.float64]


@dataclass(frozen=True)
class Projection:
    """Where the points of a scan land in an image.

    `index` (M,) indexes the valid points of the input, `uv` (M, 2) float pixels,
    `depth_m` (M,) camera Z. A point is valid when Z > 0 and 0 <= u < W, 0 <= v < H.
    `front` indexes the points with Z > 0 wherever they land (a superset of `index`,
    ascending). `front_camera`, when set, holds the camera-frame X, Y, Z of the `front`
    points (float64), so that `landing` can place them in another camera of the same
    frame without transforming them again.
    """

    index: npt.NDArray[np.intp]
    uv: FloatArray
    depth_m: FloatArray
    front: npt.NDArray[np.intp]
    front_camera: tuple[FloatArray, FloatArray, FloatArray] | None = field(
        default=None, repr=False, compare=False
    )

    def landing(self, camera: CameraModel) -> npt.NDArray[np.intp]:
        """Return the indices (ascending) of the points that land in `camera`, a camera of
        the frame this projection was made in (such as the same one widened): those
        `project_points` with the same points and extrinsic would return as `index`.
        Raises ValueError when the projection keeps no `front_camera`, CalibrationError
        as `project_points` does."""
        if self.front_camera is None:
            raise ValueError("this projection keeps no camera-frame coordinates")
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            inside = _inside(self.front_camera, camera, lens_for(camera))
        return self.front[inside]


def project_points(
    xyz_src: npt.ArrayLike, T_cam_src: FloatArray, camera: CameraModel
) -> Projection:
    """Project (N, 3) points of frame `src` into `camera`; non-finite points never count.

    Without distortion (D empty or all zero) the rectified projection P is used (K when
    P is all zero); with distortion, the camera's lens model (`lens.lens_for`) and K,
    and a point outside the model's valid field is not valid. Raises CalibrationError
    for an unknown model or a D of the wrong length.
    """
    lens = lens_for(camera)
    pts = np.asarray(xyz_src)
    if pts.dtype not in (np.float32, np.float64):
        pts = pts.astype(np.float64)
    pts = pts.reshape(-1, 3)
    # float64 transform: each product below is float64 (numpy promotes float32 columns
    # exactly), without a float64 copy of the whole scan first.
    T = np.asarray(T_cam_src, dtype=np.float64)
    R, t = T[:3, :3], T[:3, 3]
    x, y, z = pts[:, 0], pts[:, 1], pts[:, 2]
    # Written out per row, not as a BLAS matmul: a (N, 3) x (3, 3) product gains nothing
    # from BLAS threads and suffers from them when the cores are busy. Depth first, so
    # x and y are only computed for points in front of the camera. NaN or infinite
    # points fail the comparisons below (NaN compares false), so they never count.
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        zc = _row(R[2], t[2], x, y, z)
        front = np.flatnonzero(zc > 0)
        xf, yf, zf = x[front], y[front], z[front]
        cam = (_row(R[0], t[0], xf, yf, zf), _row(R[1], t[1], xf, yf, zf), zc[front])
        u, v, in_field = _pixels(cam, camera, lens)
        inside = _within(u, v, in_field, camera)
    uv_in = np.stack([u[inside], v[inside]], axis=1)
    return Projection(
        index=front[inside], uv=uv_in, depth_m=cam[2][inside], front=front, front_camera=cam
    )


def _row(M: FloatArray, c: float, x: _Column, y: _Column, z: _Column) -> FloatArray:
    """Return M[0] x + M[1] y + M[2] z + c in float64, summed left to right (as the plain
    expression does, bit for bit), in one buffer: no temporary array per term."""
    out: FloatArray = np.multiply(x, M[0], dtype=np.float64)
    term: FloatArray = np.multiply(y, M[1], dtype=np.float64)
    out += term
    np.multiply(z, M[2], out=term, dtype=np.float64)
    out += term
    out += c
    return out


def _within(
    u: FloatArray, v: FloatArray, in_field: npt.NDArray[np.bool_] | bool, camera: CameraModel
) -> npt.NDArray[np.bool_]:
    """Return which pixels are valid: in the lens's field and 0 <= u < W, 0 <= v < H."""
    inside = (u >= 0) & (u < camera.width)
    inside &= v >= 0
    inside &= v < camera.height
    if in_field is not True:
        inside &= in_field
    return inside


def _inside(
    cam: tuple[FloatArray, FloatArray, FloatArray], camera: CameraModel, lens: Lens | None
) -> npt.NDArray[np.bool_]:
    """Return which camera-frame points (X, Y, Z > 0) land in `camera` (`_within`)."""
    u, v, in_field = _pixels(cam, camera, lens)
    return _within(u, v, in_field, camera)


def camera_pixels(
    xyz_cam: npt.ArrayLike, camera: CameraModel
) -> tuple[FloatArray, npt.NDArray[np.bool_]]:
    """Return the (N, 2) pixels of (N, 3) camera-frame points with Z > 0, as
    `project_points` computes them, and which lie in the lens's valid field (wherever
    they land in the image plane). Raises CalibrationError as `project_points` does."""
    pts = np.asarray(xyz_cam, dtype=np.float64).reshape(-1, 3)
    cam = (pts[:, 0], pts[:, 1], pts[:, 2])
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        u, v, in_field = _pixels(cam, camera, lens_for(camera))
    return np.stack([u, v], axis=1), np.broadcast_to(in_field, u.shape).copy()


def _pixels(
    cam: tuple[FloatArray, FloatArray, FloatArray], camera: CameraModel, lens: Lens | None
) -> tuple[FloatArray, FloatArray, npt.NDArray[np.bool_] | bool]:
    """Return the pixels (u, v) of camera-frame points (X, Y, Z > 0) and which lie in the
    valid field: through the lens and K with distortion, else through P (K when P is
    all zero), whose field is the whole half-space."""
    if lens is not None:
        return _distorted_pixels(cam, camera.K, lens)
    P = camera.P if np.any(camera.P) else np.hstack([camera.K, np.zeros((3, 1))])
    w = _row(P[2, :3], P[2, 3], *cam)
    u = _row(P[0, :3], P[0, 3], *cam)
    u /= w
    v = _row(P[1, :3], P[1, 3], *cam)
    v /= w
    return u, v, True


def _distorted_pixels(
    cam: tuple[FloatArray, FloatArray, FloatArray], K: FloatArray, lens: Lens
) -> tuple[FloatArray, FloatArray, npt.NDArray[np.bool_]]:
    """Return the pixels (u, v) of camera-frame points (X, Y, Z > 0) through `lens` and K,
    and which lie in the lens's valid field (r = sqrt(X^2 + Y^2) / Z below its r_max)."""
    a, b = cam[0] / cam[2], cam[1] / cam[2]
    in_field = a * a + b * b < lens.r_max * lens.r_max
    xd, yd = lens.distort(a, b)
    return K[0, 0] * xd + K[0, 1] * yd + K[0, 2], K[1, 1] * yd + K[1, 2], in_field
