"""The generated protobuf modules agree with schemas/mcapfuse/*.proto, the source of truth."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from conftest import require_module
from google.protobuf import descriptor_pb2

from mcapfuse import messages

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize(
    "name", ["FusionMetrics", "AnomalyScore", "DegradationLabel", "ObjectMetrics"]
)
def test_generated_code_matches_the_proto(name: str, tmp_path: Path) -> None:
    require_module("grpc_tools", "pip install grpcio-tools")
    out = tmp_path / "set.pb"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "grpc_tools.protoc",
            "-I",
            str(ROOT / "schemas"),
            f"--descriptor_set_out={out}",
            str(ROOT / "schemas" / "mcapfuse" / f"{name}.proto"),
        ],
        check=True,
    )
    fresh = descriptor_pb2.FileDescriptorSet.FromString(out.read_bytes()).file[0]
    ours = descriptor_pb2.FileDescriptorProto()
    getattr(messages, name).DESCRIPTOR.file.CopyToProto(ours)
    for msg in [*fresh.message_type, *ours.message_type]:  # json_name: set by protoc only
        for nested in [msg, *msg.nested_type]:
            for field in nested.field:
                field.ClearField("json_name")
    assert fresh == ours, f"regenerate mcapfuse/_generated from schemas/mcapfuse/{name}.proto"


def test_messages_carry_the_contract_fields() -> None:
    metrics = set(messages.FusionMetrics.DESCRIPTOR.fields_by_name)
    assert {
        "timestamp",
        "frame_index",
        "camera_topic",
        "lidar_topic",
        "n_total",
        "n_valid",
        "coverage_pct",
        "depth_rmse_m",
        "depth_mean_m",
        "sync_offset_ms",
        "edge_alignment",
        "extrinsic_error_deg",
        "calibration_suspect",
    } <= metrics
    score = set(messages.AnomalyScore.DESCRIPTOR.fields_by_name)
    assert {"timestamp", "frame_index", "score", "is_anomaly", "threshold", "feature_set"} <= score
