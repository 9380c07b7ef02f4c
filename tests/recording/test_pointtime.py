"""Per-point times by driver convention, decoded from PointCloud2 and foxglove.PointCloud.

Each cloud is packed here as its driver lays it out (field names, datatypes, offsets of
ouster-ros, velodyne_pointcloud, the Hesai ROS driver, Livox's CustomMsg converted), from
known times; the decoder must give those times back in ns from the stamp. The expected
values are the known times themselves, within what each datatype can hold.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt
import pytest
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud as FoxglovePointCloud

from mcapfuse.recording.pointtime import MAX_SWEEP_NS, point_times
from mcapfuse.types import PointCloud

from .test_decode import (
    FOXGLOVE_TYPES,
    ROS2,
    ROS_TYPES,
    decode_one,
    foxglove_recording,
    foxglove_time,
    ros_header,
    ros_recording,
)

# A stamp of today's epoch (2023-11-14), where float64 seconds keep 0.24 us.
STAMP_NS = 1_700_000_000_123_456_789
N = 2000

Fields = list[tuple[str, str]]  # (name, numpy type), packed in this order

OUSTER: Fields = [
    ("x", "f4"),
    ("y", "f4"),
    ("z", "f4"),
    ("_pad", "f4"),
    ("intensity", "f4"),
    ("t", "u4"),
    ("reflectivity", "u2"),
    ("ring", "u2"),
    ("ambient", "u2"),
    ("range", "u4"),
]
VELODYNE: Fields = [
    ("x", "f4"),
    ("y", "f4"),
    ("z", "f4"),
    ("intensity", "f4"),
    ("ring", "u2"),
    ("time", "f4"),
]
HESAI: Fields = [
    ("x", "f4"),
    ("y", "f4"),
    ("z", "f4"),
    ("intensity", "f4"),
    ("timestamp", "f8"),
    ("ring", "u2"),
]
LIVOX: Fields = [
    ("x", "f4"),
    ("y", "f4"),
    ("z", "f4"),
    ("intensity", "f4"),
    ("tag", "u1"),
    ("line", "u1"),
    ("offset_time", "u4"),
]


def _true_times(lo_ms: float, hi_ms: float) -> npt.NDArray[np.int64]:
    """Return N known times (ns from the stamp), unsorted, spanning lo..hi ms."""
    rng = np.random.default_rng(7)
    t = rng.uniform(lo_ms * 1e6, hi_ms * 1e6, N).astype(np.int64)
    t[0], t[-1] = int(lo_ms * 1e6), int(hi_ms * 1e6)
    return t


def _packed(fields: Fields, values: dict[str, npt.ArrayLike]) -> tuple[bytes, list[Any], int]:
    """Return packed points (unaligned offsets, as PCL's structs may have), their fields
    as (name, offset, numpy type), and the stride."""
    offsets, offset = [], 0
    for _, fmt in fields:
        offsets.append(offset)
        offset += np.dtype(fmt).itemsize
    dtype = np.dtype(
        {
            "names": [f[0] for f in fields],
            "formats": ["<" + f[1] for f in fields],
            "offsets": offsets,
            "itemsize": offset,
        }
    )
    points = np.zeros(N, dtype=dtype)
    rng = np.random.default_rng(1)
    for name in ("x", "y", "z"):
        points[name] = rng.uniform(-40, 40, N)
    for name, v in values.items():
        points[name] = v
    layout = [(name, o, fmt) for (name, fmt), o in zip(fields, offsets, strict=True)]
    return points.tobytes(), layout, offset


def _ros_cloud(fields: Fields, values: dict[str, npt.ArrayLike]) -> PointCloud:
    data, layout, stride = _packed(fields, values)
    field = ROS2.types["sensor_msgs/msg/PointField"]
    msg = ROS2.types["sensor_msgs/msg/PointCloud2"](
        header=ros_header(ns=STAMP_NS),
        height=1,
        width=N,
        fields=[
            field(name=name, offset=offset, datatype=ROS_TYPES[fmt], count=1)
            for name, offset, fmt in layout
            if not name.startswith("_")
        ],
        is_bigendian=False,
        point_step=stride,
        row_step=stride * N,
        data=np.frombuffer(data, dtype=np.uint8),
        is_dense=True,
    )
    cloud = decode_one(ros_recording(("/points", "sensor_msgs/msg/PointCloud2", msg)))
    assert isinstance(cloud, PointCloud)
    return cloud


def _foxglove_cloud(fields: Fields, values: dict[str, npt.ArrayLike]) -> PointCloud:
    data, layout, stride = _packed(fields, values)
    msg = FoxglovePointCloud(
        timestamp=foxglove_time(STAMP_NS),
        frame_id="lidar",
        point_stride=stride,
        fields=[
            PackedElementField(name=name, offset=offset, type=FOXGLOVE_TYPES[fmt])  # type: ignore[arg-type]
            for name, offset, fmt in layout
        ],
        data=data,
    )
    cloud = decode_one(foxglove_recording(("/points", msg)))
    assert isinstance(cloud, PointCloud)
    return cloud


def test_ouster_t_is_uint32_ns_from_the_stamp() -> None:
    truth = _true_times(0, 99.9)
    cloud = _ros_cloud(OUSTER, {"t": truth.astype(np.uint32)})
    assert cloud.time_problem is None
    assert cloud.times_ns is not None and cloud.times_ns.dtype == np.int64
    np.testing.assert_array_equal(cloud.times_ns, truth)


def test_velodyne_time_is_float32_seconds_relative_and_may_be_negative() -> None:
    truth = _true_times(-99.5, 0)  # stamped by the last packet: every time before it
    cloud = _ros_cloud(VELODYNE, {"time": (truth / 1e9).astype(np.float32)})
    assert cloud.time_problem is None and cloud.times_ns is not None
    # float32 keeps 24 bits: 0.1 s to 7.5e-9 s, so at most 4 ns off, and 1 ns of rounding.
    assert np.max(np.abs(cloud.times_ns - truth)) <= 5


@pytest.mark.parametrize("wire", ["ros", "foxglove"])
def test_hesai_timestamp_is_float64_absolute_seconds(wire: str) -> None:
    truth = _true_times(0, 100)
    seconds = STAMP_NS // 10**9 + (STAMP_NS % 10**9 + truth) / 1e9
    build = _ros_cloud if wire == "ros" else _foxglove_cloud
    cloud = build(HESAI, {"timestamp": seconds})
    assert cloud.time_problem is None and cloud.times_ns is not None
    # float64 holds 1.7e9 s to 2.4e-7 s: half of that, and the nanosecond's rounding.
    assert np.max(np.abs(cloud.times_ns - truth)) <= 120
    # The float32 column the other fields get would be 128 s coarse: the times are not it.
    column = cloud.field("timestamp")
    assert column is not None and np.ptp(column.astype(np.float64)) == 0.0


def test_livox_offset_time_is_uint32_ns_from_the_time_base() -> None:
    truth = _true_times(0, 100)
    cloud = _ros_cloud(LIVOX, {"offset_time": truth.astype(np.uint32)})
    assert cloud.time_problem is None and cloud.times_ns is not None
    np.testing.assert_array_equal(cloud.times_ns, truth)


def test_a_cloud_without_a_time_field_has_no_times_and_no_problem() -> None:
    cloud = _ros_cloud(VELODYNE[:5], {})
    assert cloud.times_ns is None and cloud.time_problem is None


@pytest.mark.parametrize(
    ("fields", "values", "expected"),
    [
        # The legacy Ouster OS1 point: `t` as float32, of no known unit.
        (
            [*VELODYNE[:4], ("t", "f4")],
            {"t": np.linspace(0, 1e8, N)},
            "'t' (float32) is of no known convention",
        ),
        # Absolute seconds in a relative field: not a sweep.
        (VELODYNE, {"time": np.full(N, 1.7e9)}, "beyond the 500 ms a sweep can take"),
        # Absolute nanoseconds where Hesai writes seconds.
        (HESAI, {"timestamp": np.full(N, 1.7e18)}, "beyond the 500 ms"),
        # A time-like name of no known driver.
        ([*VELODYNE[:4], ("point_time", "f8")], {}, "'point_time' (float64) is of no known"),
        # Ouster's name with Velodyne's type.
        ([*VELODYNE[:4], ("t", "u2")], {}, "'t' (uint16) is of no known convention"),
    ],
)
def test_an_unknown_or_implausible_convention_gives_no_times(
    fields: Fields, values: dict[str, npt.ArrayLike], expected: str
) -> None:
    cloud = _ros_cloud(fields, values)
    assert cloud.times_ns is None
    assert cloud.time_problem is not None and expected in cloud.time_problem


def test_non_finite_times_are_refused() -> None:
    values = np.zeros(3, np.float32)
    values[1] = np.nan
    result = point_times("time", values, STAMP_NS)
    assert result.times_ns is None and result.problem is not None and "NaN" in result.problem


def test_a_span_just_within_the_limit_is_kept() -> None:
    values = np.array([0, MAX_SWEEP_NS], np.uint32)
    result = point_times("t", values, STAMP_NS)
    assert result.times_ns is not None
    np.testing.assert_array_equal(result.times_ns, [0, MAX_SWEEP_NS])
    assert point_times("t", values + 1, STAMP_NS).times_ns is None
