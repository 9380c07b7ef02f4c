"""Projected LiDAR points as foxglove.ImageAnnotations, for Foxglove's Image panel.

Building 20k `Point2` and `Color` messages one by one costs 20-50 ms in Python, so the
two repeated fields are written in protobuf wire format with numpy (each element: tag,
length, and its tagged float64 fields, less the fields that are 0, which proto3 leaves
off the wire), about 1 ms. The scalar fields go through the real classes. The bytes are
those the protobuf runtime writes for the same message (tests check), so they go to the
file as they are, without being parsed.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation

from ..geometry import Projection
from ..messages import timestamp

__all__ = ["points_annotation", "points_annotation_bytes"]

# Field numbers of foxglove.PointsAnnotation, foxglove.Point2 and foxglove.Color;
# tests check them against the classes' descriptors.
_POINTS_FIELD = 3
_IMAGE_POINTS_FIELD = 2  # ImageAnnotations.points
_OUTLINE_COLORS_FIELD = 5
_WIRE_FIXED64 = 1
_WIRE_LEN = 2


def _varint(value: int) -> bytes:
    out = bytearray()
    while True:
        byte, value = value & 0x7F, value >> 7
        if not value:
            out.append(byte)
            return bytes(out)
        out.append(byte | 0x80)


def _repeated_doubles(field_number: int, values: npt.NDArray[np.float64]) -> bytes:
    """Return a repeated message field whose elements hold float64 fields 1..k, (N, k).

    A field whose value is +0.0 is left out, as proto3 writes it (-0.0 is written).
    """
    n, k = values.shape
    rows = np.empty((n, 2 + 9 * k), dtype=np.uint8)  # each field: tag byte, 8 LE bytes
    rows[:, 0] = field_number << 3 | _WIRE_LEN
    cells = rows[:, 2:].reshape(n, k, 9)
    cells[:, :, 0] = (np.arange(1, k + 1) << 3) | _WIRE_FIXED64
    raw = np.ascontiguousarray(values, dtype="<f8")
    cells[:, :, 1:] = raw.view(np.uint8).reshape(n, k, 8)
    present = raw.view(np.uint64) != 0
    rows[:, 1] = 9 * np.count_nonzero(present, axis=1)  # < 128, so a one-byte varint
    if present.all():
        return rows.tobytes()
    keep = np.ones((n, 2 + 9 * k), dtype=bool)
    keep[:, 2:].reshape(n, k, 9)[:] = present[:, :, None]
    return rows[keep].tobytes()  # row by row, the absent fields' bytes dropped


def points_annotation_bytes(
    timestamp_ns: int,
    proj: Projection,
    colours: npt.NDArray[np.uint8],
    *,
    max_points: int | None = None,
    thickness: float = 3.0,
    alpha: float = 1.0,
) -> bytes:
    """Return the serialised foxglove.ImageAnnotations of `points_annotation`."""
    uv = np.asarray(proj.uv, dtype=np.float64).reshape(-1, 2)
    if colours.shape != (uv.shape[0], 3):
        raise ValueError(
            f"expected ({uv.shape[0]}, 3) colours for the projection, got {colours.shape}"
        )
    if max_points is not None:
        if max_points < 0:
            raise ValueError(f"max_points must be >= 0, got {max_points}")
        if uv.shape[0] > max_points:
            keep = np.arange(max_points) * uv.shape[0] // max_points
            uv, colours = uv[keep], colours[keep]
    rgba = np.empty((uv.shape[0], 4), dtype=np.float64)
    rgba[:, :3] = colours[:, ::-1] / 255.0
    rgba[:, 3] = alpha
    stamp = timestamp(timestamp_ns)
    # In field-number order, as the protobuf runtime writes them: PointsAnnotation's
    # timestamp 1, type 2, points 3, outline_colors 5, thickness 7; then
    # ImageAnnotations' points 2 and timestamp 5.
    head = PointsAnnotation(timestamp=stamp, type=PointsAnnotation.POINTS).SerializeToString()
    tail = PointsAnnotation(thickness=thickness).SerializeToString()
    body = b"".join(
        (
            head,
            _repeated_doubles(_POINTS_FIELD, uv),
            _repeated_doubles(_OUTLINE_COLORS_FIELD, rgba),
            tail,
        )
    )
    points_tag = bytes([_IMAGE_POINTS_FIELD << 3 | _WIRE_LEN])
    return b"".join(
        (
            points_tag,
            _varint(len(body)),
            body,
            ImageAnnotations(timestamp=stamp).SerializeToString(),
        )
    )


def points_annotation(
    timestamp_ns: int,
    proj: Projection,
    colours: npt.NDArray[np.uint8],
    *,
    max_points: int | None = None,
    thickness: float = 3.0,
    alpha: float = 1.0,
) -> ImageAnnotations:
    """Return ImageAnnotations holding one POINTS annotation of the projected points.

    Point positions are `proj.uv` as they are (Foxglove's origin is the top-left corner
    of the top-left pixel, as in the validity rule 0 <= u < W); `colours` (M, 3) uint8
    BGR become per-point `outline_colors` (RGB 0..1, alpha `alpha`); `thickness` is the
    drawn point size in pixels. With `max_points`, an evenly spaced subset of at most
    that many points is kept, in projection order. The timestamp is set on both the
    ImageAnnotations and the PointsAnnotation (viewers read one or the other).
    `points_annotation_bytes` gives the same message serialised, without building it.
    """
    message: ImageAnnotations = ImageAnnotations.FromString(
        points_annotation_bytes(
            timestamp_ns,
            proj,
            colours,
            max_points=max_points,
            thickness=thickness,
            alpha=alpha,
        )
    )
    return message
