"""Projected points as foxglove.ImageAnnotations: wire format round-trips exactly."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
import pytest
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from foxglove_schemas_protobuf.Point2_pb2 import Point2
from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation
from google.protobuf.timestamp_pb2 import Timestamp

import mcapfuse.fusion.annotations as fusion_annotations
from mcapfuse.fusion import (
    depth_colours,
    points_annotation,
    points_annotation_bytes,
)
from mcapfuse.geometry import Projection
from mcapfuse.recording.build import timestamp

from .conftest import make_projection

STAMP_NS = 1_317_071_410_123_456_789


def random_projection(n: int, seed: int = 0) -> tuple[Projection, npt.NDArray[np.uint8]]:
    rng = np.random.default_rng(seed)
    uv = np.column_stack([rng.uniform(0, 1242, n), rng.uniform(0, 375, n)])
    uv[:3] = [(0.0, 0.0), (0.0, 17.25), (1241.999, 0.0)]  # zeros are left off the wire
    depth = rng.uniform(1, 80, n)
    proj = make_projection([tuple(p) for p in uv.tolist()], depth.tolist())
    return proj, depth_colours(depth)


def slow_reference(
    proj: Projection, colours: npt.NDArray[np.uint8], thickness: float, alpha: float
) -> ImageAnnotations:
    """Build the same message through the protobuf API, one element at a time."""
    stamp = Timestamp(seconds=STAMP_NS // 10**9, nanos=STAMP_NS % 10**9)
    return ImageAnnotations(
        timestamp=stamp,
        points=[
            PointsAnnotation(
                timestamp=stamp,
                type=PointsAnnotation.POINTS,
                points=[Point2(x=u, y=v) for u, v in proj.uv.tolist()],
                outline_colors=[
                    Color(r=r / 255, g=g / 255, b=b / 255, a=alpha) for b, g, r in colours.tolist()
                ],
                thickness=thickness,
            )
        ],
    )


def test_field_numbers_match_the_schema() -> None:
    fields = PointsAnnotation.DESCRIPTOR.fields_by_name
    assert fields["points"].number == fusion_annotations._POINTS_FIELD
    assert fields["outline_colors"].number == fusion_annotations._OUTLINE_COLORS_FIELD
    image_fields = ImageAnnotations.DESCRIPTOR.fields_by_name
    assert image_fields["points"].number == fusion_annotations._IMAGE_POINTS_FIELD
    assert [(f.name, f.number) for f in Point2.DESCRIPTOR.fields] == [("x", 1), ("y", 2)]
    assert [(f.name, f.number) for f in Color.DESCRIPTOR.fields] == [
        ("r", 1),
        ("g", 2),
        ("b", 3),
        ("a", 4),
    ]


@pytest.mark.parametrize("n", [0, 1, 5, 20_000])
def test_round_trip_reads_back_coordinates_and_colours(n: int) -> None:
    proj, colours = random_projection(max(n, 3))
    proj = Projection(
        index=proj.index[:n], uv=proj.uv[:n], depth_m=proj.depth_m[:n], front=proj.front
    )
    colours = colours[:n]
    msg = points_annotation(STAMP_NS, proj, colours, thickness=2.5)
    parsed = ImageAnnotations.FromString(msg.SerializeToString())
    assert parsed.timestamp.seconds == 1_317_071_410
    assert parsed.timestamp.nanos == 123_456_789
    assert len(parsed.points) == 1
    ann = parsed.points[0]
    assert ann.type == PointsAnnotation.POINTS
    assert ann.thickness == 2.5
    assert ann.timestamp == parsed.timestamp
    xy = np.array([(p.x, p.y) for p in ann.points]).reshape(-1, 2)
    np.testing.assert_array_equal(xy, proj.uv)  # exact: float64 on the wire
    rgba = np.array([(c.r, c.g, c.b, c.a) for c in ann.outline_colors]).reshape(-1, 4)
    assert rgba.shape == (n, 4)
    np.testing.assert_array_equal(
        np.rint(rgba[:, :3] * 255).astype(np.uint8), colours[:, ::-1]
    )  # BGR in, RGB out
    np.testing.assert_array_equal(rgba[:, 3], np.ones(n))
    assert not ann.HasField("outline_color")
    assert not parsed.circles and not parsed.texts


@pytest.mark.parametrize("alpha", [1.0, 0.85])
def test_equals_message_built_through_the_api(alpha: float) -> None:
    proj, colours = random_projection(300, seed=2)
    ours = points_annotation(STAMP_NS, proj, colours, thickness=4.0, alpha=alpha)
    reference = slow_reference(proj, colours, 4.0, alpha)
    assert ours == reference
    assert ours.SerializeToString() == reference.SerializeToString()
    # The bytes written to the file are the runtime's own, zero fields left off.
    data = points_annotation_bytes(STAMP_NS, proj, colours, thickness=4.0, alpha=alpha)
    assert data == reference.SerializeToString()


def test_bytes_keep_negative_zero_and_drop_positive_zero() -> None:
    proj = make_projection([(0.0, 5.0), (-0.0, 0.0), (3.0, -0.0)], [1.0, 2.0, 3.0])
    colours = np.array([[0, 0, 0], [255, 0, 0], [0, 128, 255]], np.uint8)
    data = points_annotation_bytes(STAMP_NS, proj, colours, thickness=1.0, alpha=0.0)
    assert data == slow_reference(proj, colours, 1.0, 0.0).SerializeToString()


@pytest.mark.parametrize(
    ("ns", "seconds", "nanos"),
    [(0, 0, 0), (999_999_999, 0, 999_999_999), (10**9, 1, 0), (-1, -1, 999_999_999)],
)
def test_timestamp_of_integer_nanoseconds(ns: int, seconds: int, nanos: int) -> None:
    stamp = timestamp(ns)
    assert (stamp.seconds, stamp.nanos) == (seconds, nanos)


@pytest.mark.parametrize(
    ("max_points", "expected"), [(None, 100), (1000, 100), (100, 100), (30, 30), (7, 7), (0, 0)]
)
def test_max_points_keeps_an_ordered_subset(max_points: int | None, expected: int) -> None:
    proj, colours = random_projection(100, seed=3)
    ann = points_annotation(STAMP_NS, proj, colours, max_points=max_points).points[0]
    assert len(ann.points) == len(ann.outline_colors) == expected
    all_uv = [tuple(p) for p in proj.uv.tolist()]
    kept = [all_uv.index((p.x, p.y)) for p in ann.points]
    assert kept == sorted(set(kept))
    if expected:
        # Evenly spaced over the whole projection, from the first point.
        assert kept[0] == 0
        assert kept[-1] >= 100 - math.ceil(100 / expected)
        gaps = np.diff(kept)
        assert gaps.size == 0 or gaps.max() - gaps.min() <= 1
        first = ann.outline_colors[0]
        assert [round(first.b * 255), round(first.g * 255), round(first.r * 255)] == colours[
            0
        ].tolist()


def test_bad_inputs_raise() -> None:
    proj, colours = random_projection(10)
    with pytest.raises(ValueError, match="colours"):
        points_annotation(0, proj, colours[:5])
    with pytest.raises(ValueError, match="max_points"):
        points_annotation(0, proj, colours, max_points=-1)
