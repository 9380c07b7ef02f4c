"""`mcapfuse fleet fuse` of a fleet of two-LiDAR rigs: its own model has each LiDAR's
features, so it flags a LiDAR lost in one drive by that LiDAR's own point count."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from conftest import DRIVE_0052, RAW_DATE, require
from ros2bag import kitti_camera_pose, write_rig_bag
from test_fuse import decoded
from test_multilidar import LEFT, RIGHT, mounts

from mcapfuse.anomaly import load_model
from mcapfuse.cli import main
from mcapfuse.train import train

DRIVE_FRAMES = 8  # per drive: three drives cut from drive 0052's first 24 frames
LOST_FROM = 6  # the right LiDAR of the third drive publishes nothing from its frame 6
T0_NS = 1_600_000_000_000_000_000  # the first frame's time; each drive where it was cut


def rig_drive(folder: Path, first: int, lost_from: int | None = None) -> None:
    """Write a two-LiDAR bag of drive 0052's frames first..first+DRIVE_FRAMES-1."""
    T_velo_cam, K = kitti_camera_pose(RAW_DATE)
    frames = range(first, first + DRIVE_FRAMES)
    scans = [DRIVE_0052 / f"velodyne_points/data/{i:010d}.bin" for i in frames]
    images = [DRIVE_0052 / f"image_02/data/{i:010d}.png" for i in frames]
    rig = mounts(lost_from=lost_from)
    write_rig_bag(folder, scans, images, T_velo_cam, K, rig, t0_ns=T0_NS + first * 100_000_000)


def verdicts(path: Path) -> list[Any]:
    return [m for _, _, m in decoded(path, "/fusion/front/anomaly")]


def test_the_fleets_model_flags_a_lidar_lost_in_one_drive(scheduler: Path, tmp_path: Path) -> None:
    """Two clean rig drives and one whose right LiDAR is lost from frame 6, all
    references: the fleet's model has both LiDARs' features (the model `train` fits on
    the outputs), and flags frames 6-7 of that drive by the right LiDAR's point count,
    named first; no other frame of any drive is flagged."""
    require(DRIVE_0052)
    inputs = tmp_path / "inputs"
    inputs.mkdir()
    rig_drive(inputs / "a", 0)
    rig_drive(inputs / "b", DRIVE_FRAMES)
    rig_drive(inputs / "c", 2 * DRIVE_FRAMES, lost_from=LOST_FROM)
    out = tmp_path / "out"
    argv = ["fleet", "fuse", str(inputs), "--out-dir", str(out)]
    assert main([*argv, "--scheduler-file", str(scheduler), "--quiet"]) == 0
    model = load_model(out / "fleet-model.json")
    assert f"lidars[{RIGHT}].n_total" in model.features
    assert f"d_lidars[{LEFT}].n_valid" in model.features
    outputs = sorted(out.glob("*.mcap"))
    assert len(outputs) == 3, outputs
    trained = tmp_path / "trained.json"
    train(outputs, trained)
    fleet_model = json.loads((out / "fleet-model.json").read_text())
    fleet_model["summary"].pop("fleet")
    assert fleet_model == json.loads(trained.read_text())
    for path in outputs:
        scores = verdicts(path)
        assert len(scores) == DRIVE_FRAMES, path
        broken = path.name.startswith("c")
        for i, v in enumerate(scores):
            if broken and i >= LOST_FROM:
                assert v.is_anomaly and list(v.lost_lidars) == [RIGHT], (path.name, i)
                assert v.reasons[0].startswith(f"lidar {RIGHT} n_total=0 (z="), v.reasons[0]
                assert v.deviation > v.deviation_threshold  # the model itself, not the rule
            else:
                assert not v.is_anomaly, (path.name, i, list(v.reasons))
