"""`mcapfuse fleet convert`: every unit of a KITTI tree, one task each, equal to convert."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from conftest import ODOMETRY_00, require

from mcapfuse.cli import main
from mcapfuse.convert import ConvertOptions, convert
from mcapfuse.fleet.inputs import find_kitti, find_recordings, output_names
from mcapfuse.synthetic import generate_drive

from .conftest import FRAMES


def test_kitti_tree_converted_one_task_each(
    drive: Path, scheduler: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = tmp_path / "KITTI"
    raw = root / "raw" / "2011_09_26"
    raw.mkdir(parents=True)
    shutil.copytree(drive, raw / drive.name)
    for calib in drive.parent.glob("calib_*.txt"):
        shutil.copy(calib, raw / calib.name)
    generate_drive(
        root / "raw", n_frames=2, seed=5, drive=7, cameras=("02",), beams=8, azimuth_steps=100
    )
    require(ODOMETRY_00)
    shutil.copytree(ODOMETRY_00, root / "odometry" / "sequences" / "00")
    units = find_kitti(root)
    assert [(u.format, u.label) for u in units] == [
        ("odometry", "odometry_00"),
        ("raw", drive.name),  # drive 0001
        ("raw", "2011_09_26_drive_0007_sync"),
    ]
    out = tmp_path / "out"
    argv = [
        "fleet",
        "convert",
        str(root),
        "--out-dir",
        str(out),
        "--scheduler-file",
        str(scheduler),
    ]
    assert main([*argv, "--quiet", "--frames", f"0:{FRAMES}"]) == 0
    for unit in units:
        alone = tmp_path / f"{unit.label}.mcap"
        convert(unit.path, alone, ConvertOptions(frames=(0, FRAMES)))
        assert (out / f"{unit.label}.mcap").read_bytes() == alone.read_bytes()
    before = {p.name: p.stat().st_mtime_ns for p in out.iterdir()}
    assert main([*argv, "--frames", f"0:{FRAMES}"]) == 0
    assert "0 done, 3 up to date" in capsys.readouterr().out
    assert {p.name: p.stat().st_mtime_ns for p in out.iterdir()} == before


def test_inputs_files_bags_folders_and_patterns(tmp_path: Path) -> None:
    for name in ("a/x.mcap", "b/x.mcap", "b/y.mcap", "bag/bag_0.mcap", "out/z_fused.mcap"):
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_bytes(b"")
    (tmp_path / "bag" / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    found = find_recordings([str(tmp_path)], skip=tmp_path / "out")
    assert [r.path.relative_to(tmp_path).as_posix() for r in found if isinstance(r.path, Path)] == [
        "a/x.mcap",
        "b/x.mcap",
        "b/y.mcap",
        "bag",
    ]
    again = find_recordings(
        [str(tmp_path / "b" / "*.mcap"), str(tmp_path / "bag"), str(tmp_path / "b/y.mcap")]
    )
    assert [r.path.name for r in again] == ["x.mcap", "y.mcap", "bag"]
    names = output_names([r.path for r in found], "_fused.mcap")
    assert names == ["a_x_fused.mcap", "b_x_fused.mcap", "y_fused.mcap", "bag_fused.mcap"]
