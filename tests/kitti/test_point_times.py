"""convert --point-times: KITTI raw scans get each point's time from the Velodyne's spin.

Drive 0052's scans with drive 0001's velodyne timestamps (start, end, forward), the only
real spin files we have: each point's time is worked out here from the text of those files
(Python's datetime and Decimal) and the point's azimuth, counter-clockwise from behind.
"""

from __future__ import annotations

import shutil
from datetime import UTC, datetime
from decimal import Decimal
from pathlib import Path

import numpy as np
import pytest
from conftest import DRIVE_0001, DRIVE_0052, copy_raw_drive, read_messages, require
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud

from mcapfuse.convert import ConvertOptions, convert
from mcapfuse.recording.pointtime import point_times

FRAMES = 3
LIDAR = "/kitti/velo/points"


def _seconds(line: str) -> Decimal:
    """UTC seconds of `YYYY-MM-DD HH:MM:SS.fffffffff`, every digit kept."""
    whole, frac = line.strip().split(".")
    t = datetime.strptime(whole, "%Y-%m-%d %H:%M:%S").replace(tzinfo=UTC)
    return Decimal(int(t.timestamp())) + Decimal("0." + frac)


@pytest.fixture
def timed_drive(tmp_path: Path) -> Path:
    drive = copy_raw_drive(tmp_path, frames=FRAMES, sensors=("image_02", "velodyne_points"))
    spin = require(DRIVE_0001 / "velodyne_points")
    for name in ("timestamps.txt", "timestamps_start.txt", "timestamps_end.txt"):
        shutil.copy(spin / name, drive / "velodyne_points" / name)
    return drive


def test_point_times_follow_the_azimuth_between_the_spins_start_and_end(
    timed_drive: Path, tmp_path: Path
) -> None:
    out = tmp_path / "timed.mcap"
    convert(timed_drive, out, ConvertOptions(point_times=True))
    spin = timed_drive / "velodyne_points"
    lines = {
        name: (spin / f"{name}.txt").read_text().splitlines()
        for name in ("timestamps", "timestamps_start", "timestamps_end")
    }
    clouds = read_messages(out, LIDAR, PointCloud)
    assert len(clouds) == FRAMES
    for i, (_, msg) in enumerate(clouds):
        assert [f.name for f in msg.fields] == ["x", "y", "z", "intensity", "time"]
        assert msg.point_stride == 20
        points = np.frombuffer(msg.data, np.float32).reshape(-1, 5)
        raw = np.fromfile(DRIVE_0052 / "velodyne_points" / "data" / f"{i:010d}.bin", np.float32)
        np.testing.assert_array_equal(points[:, :4], raw.reshape(-1, 4))  # the points as read
        stamp = _seconds(lines["timestamps"][i])
        start, end = _seconds(lines["timestamps_start"][i]), _seconds(lines["timestamps_end"][i])
        assert msg.timestamp.seconds + Decimal(msg.timestamp.nanos) / 10**9 == stamp
        azimuth = np.arctan2(points[:, 1].astype(np.float64), points[:, 0].astype(np.float64))
        fraction = (azimuth + np.pi) / (2 * np.pi)
        expected = float(start - stamp) + fraction * float(end - start)
        np.testing.assert_allclose(points[:, 4], expected, rtol=0, atol=1e-8)
        # Behind the car at the spin's ends, ahead (the cameras' trigger) half-way.
        # Drive 0001's forward stamps are mid-spin to the ns: 0.01 rad of a 103 ms turn
        # is 0.16 ms.
        ahead = np.abs(azimuth) < 0.01
        assert np.abs(points[ahead, 4]).max() < 0.01 / (2 * np.pi) * float(end - start) + 1e-6
        # And read back as Velodyne's convention: ns from the stamp.
        times = point_times("time", points[:, 4], 0).times_ns
        assert times is not None and times.min() < -50e6 + 1e6 and times.max() > 50e6 - 1e6


def test_without_point_times_or_spin_files_the_scans_are_unchanged(
    timed_drive: Path, tmp_path: Path
) -> None:
    plain = tmp_path / "plain.mcap"
    convert(timed_drive, plain)
    for _, msg in read_messages(plain, LIDAR, PointCloud):
        assert [f.name for f in msg.fields] == ["x", "y", "z", "intensity"]
    # Drive 0052 has no spin files: --point-times adds nothing to it.
    drive = copy_raw_drive(tmp_path / "no-spin", frames=2, sensors=("velodyne_points",))
    out = tmp_path / "no-spin.mcap"
    convert(drive, out, ConvertOptions(point_times=True))
    for _, msg in read_messages(out, LIDAR, PointCloud):
        assert [f.name for f in msg.fields] == ["x", "y", "z", "intensity"]


def test_a_start_file_without_its_end_is_a_warning(
    timed_drive: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (timed_drive / "velodyne_points" / "timestamps_end.txt").unlink()
    out = tmp_path / "half.mcap"
    convert(timed_drive, out, ConvertOptions(point_times=True))
    assert "timestamps_start.txt without its pair" in capsys.readouterr().err
    for _, msg in read_messages(out, LIDAR, PointCloud):
        assert [f.name for f in msg.fields] == ["x", "y", "z", "intensity"]
