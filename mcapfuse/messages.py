"""Our own protobuf message types (generated from schemas/mcapfuse/*.proto), and time."""

from __future__ import annotations

from google.protobuf.timestamp_pb2 import Timestamp

from ._generated.mcapfuse.AnomalyScore_pb2 import AnomalyScore
from ._generated.mcapfuse.DegradationLabel_pb2 import DegradationCondition, DegradationLabel
from ._generated.mcapfuse.FusionMetrics_pb2 import FusionMetrics, LidarContribution
from ._generated.mcapfuse.ObjectMetrics_pb2 import ObjectCount, ObjectMetrics

__all__ = [
    "GROUND_TRUTH_TOPIC",
    "AnomalyScore",
    "DegradationCondition",
    "DegradationLabel",
    "FusionMetrics",
    "LidarContribution",
    "ObjectCount",
    "ObjectMetrics",
    "timestamp",
]

# Where `mcapfuse degrade` writes a DegradationLabel for every degraded frame.
GROUND_TRUTH_TOPIC = "/mcapfuse/ground_truth"


def timestamp(time_ns: int) -> Timestamp:
    """Return the protobuf Timestamp of integer nanoseconds, exactly (nanos in 0..1e9-1)."""
    seconds, nanos = divmod(int(time_ns), 1_000_000_000)
    return Timestamp(seconds=seconds, nanos=nanos)
