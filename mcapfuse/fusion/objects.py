"""Labelled 3D boxes in a camera: their edges as image annotations, the points on each.

Each box (its pose in the LiDAR frame, `Box3D`) is drawn as its 12 edges: each edge is
clipped at the camera plane (Z = NEAR_M, the part behind is cut off, not the edge
dropped), sampled along its length (LENS_SAMPLES pieces through a distorting lens, so
the drawn edge bends as the image does; one piece through a pinhole, where it is
straight), projected as `geometry.project_points` projects points, and each piece
clipped at the image's border (Liang and Barsky). A box with no piece drawn is not in
view and is left out. Its points are those of the scan inside it (faces included), and
of them those `project_points` puts in the image.
"""

from __future__ import annotations

import zlib
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from foxglove_schemas_protobuf.Point2_pb2 import Point2
from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation
from foxglove_schemas_protobuf.TextAnnotation_pb2 import TextAnnotation

from ..geometry import Projection, camera_pixels
from ..lens import lens_for
from ..messages import timestamp
from ..types import Box3D, CameraModel, FloatArray

__all__ = [
    "EDGES",
    "LENS_SAMPLES",
    "NEAR_M",
    "BoxCount",
    "box_corners",
    "box_segments",
    "draw_objects",
    "points_in_box",
]

#: Where edges are cut at the camera plane, metres in front of the optical centre.
NEAR_M = 0.01
#: Pieces each edge is drawn in through a distorting lens.
LENS_SAMPLES = 32
#: The corners' signs along the box's x, y, z axes (`box_corners`) and the 12 edges
#: between them: the face at -z, the face at +z, and the four joining them.
_SIGNS = np.array(
    [
        [-1, -1, -1],
        [1, -1, -1],
        [1, 1, -1],
        [-1, 1, -1],
        [-1, -1, 1],
        [1, -1, 1],
        [1, 1, 1],
        [-1, 1, 1],
    ],
    dtype=np.float64,
)
EDGES = (
    (0, 1),
    (1, 2),
    (2, 3),
    (3, 0),
    (4, 5),
    (5, 6),
    (6, 7),
    (7, 4),
    (0, 4),
    (1, 5),
    (2, 6),
    (3, 7),
)
#: Line width of the drawn edges, image pixels.
THICKNESS = 2.0


@dataclass(frozen=True)
class BoxCount:
    """One box seen by a camera in one frame (written as an mcapfuse.ObjectCount)."""

    id: str
    label: str
    points_in_box: int
    points_in_camera: int
    distance_m: float


def box_corners(box: Box3D) -> FloatArray:
    """Return the (8, 3) corners of `box` in its frame (corner i at `_SIGNS[i]` half sizes)."""
    local = _SIGNS * (np.asarray(box.size, np.float64) / 2)
    pose = np.asarray(box.pose, np.float64)
    corners: FloatArray = local @ pose[:3, :3].T + pose[:3, 3]
    return corners


def points_in_box(xyz: npt.NDArray[np.floating], box: Box3D) -> npt.NDArray[np.bool_]:
    """Return which of the (N, 3) points (in the box's frame) lie inside `box`, faces included."""
    pose = np.asarray(box.pose, np.float64)
    R, t = pose[:3, :3], pose[:3, 3]
    half = np.asarray(box.size, np.float64) / 2
    pts = np.asarray(xyz)
    # First the points within the box's circumscribed sphere's cube (a few hundred of a
    # scan), then their box coordinates, along the rotation's columns (the box's axes):
    # written per row, not as a BLAS product, which busy cores make 30x slower.
    reach = float(np.linalg.norm(half))
    with np.errstate(invalid="ignore"):  # NaN points fail the comparisons: outside
        near = np.flatnonzero(
            (np.abs(pts[:, 0] - t[0]) <= reach)
            & (np.abs(pts[:, 1] - t[1]) <= reach)
            & (np.abs(pts[:, 2] - t[2]) <= reach)
        )
        d = pts[near].astype(np.float64) - t
        ok = np.ones(len(near), dtype=bool)
        for axis in range(3):
            local = d[:, 0] * R[0, axis] + d[:, 1] * R[1, axis] + d[:, 2] * R[2, axis]
            ok &= np.abs(local) <= half[axis]
    inside = np.zeros(len(pts), dtype=bool)
    inside[near[ok]] = True
    return inside


def _clip_near(a: FloatArray, b: FloatArray) -> tuple[FloatArray, FloatArray] | None:
    """Return the part of segment a-b (camera frame) with Z >= NEAR_M, or None."""
    za, zb = a[2] - NEAR_M, b[2] - NEAR_M
    if za < 0 and zb < 0:
        return None
    if za < 0:
        a = a + (b - a) * (za / (za - zb))
    elif zb < 0:
        b = b + (a - b) * (zb / (zb - za))
    return a, b


def _clip_image(
    p: FloatArray, q: FloatArray, width: int, height: int
) -> tuple[FloatArray, FloatArray] | None:
    """Return the part of pixel segment p-q within [0, width] x [0, height], or None
    (Liang and Barsky: an end inside stays exactly where it is)."""
    d = q - p
    t0, t1 = 0.0, 1.0
    for denom, num in ((-d[0], p[0]), (d[0], width - p[0]), (-d[1], p[1]), (d[1], height - p[1])):
        if denom == 0:
            if num < 0:
                return None
            continue
        t = num / denom
        if denom < 0:
            t0 = max(t0, t)
        else:
            t1 = min(t1, t)
        if t0 > t1:
            return None
    return p + t0 * d, p + t1 * d


def box_segments(box: Box3D, T_cam_lidar: FloatArray, model: CameraModel) -> list[FloatArray]:
    """Return the drawn pieces of `box`'s edges, each a (2, 2) pair of pixels (u, v).

    `box` is in the LiDAR frame, T_cam_lidar 4x4 maps it to the camera. Pieces run in
    the order of EDGES and along each edge; an edge wholly behind the camera plane or
    outside the image gives none.
    """
    T = np.asarray(T_cam_lidar, np.float64)
    corners = box_corners(box) @ T[:3, :3].T + T[:3, 3]
    pieces = LENS_SAMPLES if lens_for(model) is not None else 1
    t = np.linspace(0.0, 1.0, pieces + 1)[:, None]
    out: list[FloatArray] = []
    for i, j in EDGES:
        clipped = _clip_near(corners[i], corners[j])
        if clipped is None:
            continue
        a, b = clipped
        uv, in_field = camera_pixels(a + t * (b - a), model)
        for k in range(pieces):
            if not (in_field[k] and in_field[k + 1]):
                continue  # beyond the lens's valid field: not drawn
            piece = _clip_image(uv[k], uv[k + 1], model.width, model.height)
            if piece is not None:
                out.append(np.stack(piece))
    return out


def _class_colour(box: Box3D) -> Color:
    """Return the box's own colour (opaque), else one fixed by its label."""
    if box.colour is not None:
        r, g, b = box.colour
    else:  # a hue from the label's CRC: the same class, the same colour, in every run
        hue = (zlib.crc32(box.label.encode()) % 360) / 60.0
        x = 1 - abs(hue % 2 - 1)
        r, g, b = [(1, x, 0), (x, 1, 0), (0, 1, x), (0, x, 1), (x, 0, 1), (1, 0, x)][int(hue) % 6]
    return Color(r=float(r), g=float(g), b=float(b), a=1.0)


def draw_objects(
    timestamp_ns: int,
    xyz: npt.NDArray[np.floating],
    proj: Projection,
    boxes: Sequence[Box3D],
    T_cam_lidar: FloatArray,
    model: CameraModel,
) -> tuple[bytes, tuple[BoxCount, ...]]:
    """Return the serialised foxglove.ImageAnnotations of the boxes in view (a LINE_LIST
    of each one's edges in its class's colour, its label above its highest point) and
    each such box's counts, in the order of `boxes`.

    xyz (N, 3) the scan in the LiDAR frame, `proj` its projection into `model`.
    """
    stamp = timestamp(timestamp_ns)
    in_image = np.zeros(len(xyz), dtype=bool)
    in_image[proj.index] = True
    T = np.asarray(T_cam_lidar, np.float64)
    out = ImageAnnotations()
    counts = []
    for box in boxes:
        segments = box_segments(box, T, model)
        if not segments:
            continue
        colour = _class_colour(box)
        ends = np.concatenate(segments)
        out.points.append(
            PointsAnnotation(
                timestamp=stamp,
                type=PointsAnnotation.LINE_LIST,
                points=[Point2(x=float(u), y=float(v)) for u, v in ends],
                outline_color=colour,
                thickness=THICKNESS,
            )
        )
        top = ends[int(np.argmin(ends[:, 1]))]
        out.texts.append(
            TextAnnotation(
                timestamp=stamp,
                position=Point2(x=float(top[0]), y=float(max(top[1] - 4, 0))),
                text=box.label or box.id,
                font_size=14,
                text_color=colour,
                background_color=Color(r=0, g=0, b=0, a=0.6),
            )
        )
        inside = points_in_box(xyz, box)
        centre = T[:3, :3] @ np.asarray(box.pose, np.float64)[:3, 3] + T[:3, 3]
        counts.append(
            BoxCount(
                id=box.id,
                label=box.label,
                points_in_box=int(np.count_nonzero(inside)),
                points_in_camera=int(np.count_nonzero(inside & in_image)),
                distance_m=float(np.linalg.norm(centre)),
            )
        )
    return bytes(out.SerializeToString()), tuple(counts)
