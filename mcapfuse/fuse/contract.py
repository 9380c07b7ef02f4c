"""What a fused file holds, for the modules that read or lay it out (docs/design.md).

Each fused camera C gets the channels `output_topics(C)` (the views of `VIEWS` chosen
with `fuse --views`, its metrics and its anomaly verdicts), of the message types
`OUTPUT_TYPES`; anomalies are also logged as foxglove.Log on `EVENTS_TOPIC`. layout,
report, fleet and degrade import these names from here (or `mcapfuse.fuse`) rather than
from the pass.
"""

from __future__ import annotations

from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud

from ..fusion.frame import DEFAULT_VIEWS, VIEWS
from ..messages import AnomalyScore, FusionMetrics, ObjectMetrics
from ..recording.writer import usable_cores

__all__ = [
    "DEFAULT_VIEWS",
    "EVENTS_TOPIC",
    "OUTPUT_TYPES",
    "VIEWS",
    "ZSTD_LEVEL",
    "default_workers",
    "output_topics",
]

EVENTS_TOPIC = "/fusion/events"
# zstd level of the fused channels' compressed chunks (the JPEGs' are stored as they
# are): the point annotations (pixel centres) compress to 0.12 at level 3 against 0.15
# at level 1, for ~0.3 ms more a frame.
ZSTD_LEVEL = 3

# The message type of each fused channel (the contract, docs/design.md; as output_topics).
OUTPUT_TYPES: dict[str, type] = {
    "overlay": CompressedImage,
    "depth": CompressedImage,
    "panel": CompressedImage,
    "points": ImageAnnotations,
    "colored_points": PointCloud,
    # Written for recordings with 3D boxes (fuse/objects.py), whatever the views.
    "boxes": ImageAnnotations,
    "objects": ObjectMetrics,
    "metrics": FusionMetrics,
    "anomaly": AnomalyScore,
}


def output_topics(camera: str) -> dict[str, str]:
    """Return the topics of the fused channels of camera `camera` (docs/design.md)."""
    base = f"/fusion/{camera}"
    return {k: f"{base}/{k}" for k in OUTPUT_TYPES}


def default_workers() -> int:
    """Return the cores this process may use."""
    return usable_cores()
