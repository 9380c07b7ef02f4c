"""Find what a KITTI folder holds: its format, sensors, frames, times and calibration.

Nothing here reads sensor data; it lists files and parses the small text files, so a
caller can stream the frames afterwards.
"""

from __future__ import annotations

import calendar
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from ..errors import KittiFormatError
from ..types import FloatArray
from .calibration import (
    CAMERA_FRAMES,
    RigCalibration,
    read_object_calib,
    read_odometry_calib,
    read_raw_calib,
)
from .labels import ObjectLabel, read_object_labels, read_tracking_labels
from .timestamps import (
    ODOMETRY_BASE_NS,
    read_odometry_times,
    read_sweeps,
    read_timestamps,
    synthetic_times,
)

__all__ = ["FORMATS", "KittiFormat", "KittiSource", "Stream", "detect_format", "open_source"]

KittiFormat = Literal["raw", "odometry", "object", "tracking"]
FORMATS: tuple[KittiFormat, ...] = ("raw", "odometry", "object", "tracking")

_DRIVE = re.compile(r"^(\d{4})_(\d{2})_(\d{2})_drive_(\d{4})_(sync|extract)$")
_INDEX = re.compile(r"^(\d+)$")


@dataclass(frozen=True)
class Stream:
    """One sensor's files and times, keyed by KITTI frame number."""

    name: str
    files: dict[int, Path]
    times_ns: dict[int, int]


@dataclass(frozen=True, eq=False)
class KittiSource:
    """A KITTI recording ready to be streamed.

    `calib_for` gives the rig calibration of a frame (object splits have one file per
    frame; the others one for all). `poses` are T_world_cam0 (odometry), `labels` per
    frame in rectified camera 0 coordinates. `warnings` say what was usable but odd.
    """

    format: KittiFormat
    path: Path
    name: str
    frames: list[int]
    calib_for: Callable[[int], RigCalibration]
    calib_files: list[Path]
    velodyne: Stream | None
    cameras: dict[str, Stream]
    oxts: Stream | None = None
    poses: dict[int, FloatArray] = field(default_factory=dict)
    labels: dict[int, list[ObjectLabel]] = field(default_factory=dict)
    label_camera: str = "02"
    warnings: list[str] = field(default_factory=list)
    sweeps: dict[int, tuple[int, int]] = field(default_factory=dict)


def _indexed(folder: Path, suffix: str) -> dict[int, Path]:
    if not folder.is_dir():
        return {}
    out = {}
    for p in folder.iterdir():
        if p.suffix == suffix and _INDEX.match(p.stem):
            out[int(p.stem)] = p
    return dict(sorted(out.items()))


def detect_format(path: Path) -> KittiFormat:
    """Return the KITTI format of a folder, or raise KittiFormatError saying what is there."""
    if not path.exists():
        raise KittiFormatError(f"{path} does not exist; expected a KITTI folder")
    if not path.is_dir():
        raise KittiFormatError(f"{path} is not a folder; expected a KITTI folder")
    if _DRIVE.match(path.name):
        return "raw"
    if (path / "calib.txt").is_file() or (path / "times.txt").is_file():
        return "odometry"
    if (path / "label_02").is_dir() or (
        (path / "image_02").is_dir() and any(p.is_dir() for p in (path / "image_02").iterdir())
    ):
        return "tracking"
    if (path / "calib").is_dir() and ((path / "velodyne").is_dir() or (path / "image_2").is_dir()):
        return "object"
    drives = sorted(p.name for p in path.iterdir() if _DRIVE.match(p.name)) if path.is_dir() else []
    if drives:
        raise KittiFormatError(
            f"{path} is a KITTI date folder; name one drive, e.g. {path / drives[0]}"
        )
    seen = ", ".join(sorted(p.name for p in path.iterdir())[:8]) or "nothing"
    raise KittiFormatError(
        f"{path} is not a KITTI raw drive (YYYY_MM_DD_drive_NNNN_sync), odometry sequence "
        f"(sequences/NN with calib.txt), object or tracking split (training/ with calib/); "
        f"found: {seen}"
    )


def _streams(
    velodyne_files: dict[int, Path], image_files: dict[str, dict[int, Path]], times: dict[int, int]
) -> tuple[Stream | None, dict[str, Stream], dict[str, Stream]]:
    """Return the velodyne stream, the camera streams, and every stream present by name."""
    velodyne = (
        Stream("velodyne", velodyne_files, {i: times[i] for i in velodyne_files})
        if velodyne_files
        else None
    )
    cameras = {c: Stream(f"image_{c}", f, {i: times[i] for i in f}) for c, f in image_files.items()}
    present = {k: s for k, s in {"velodyne": velodyne, **cameras}.items() if s is not None}
    return velodyne, cameras, present


def _warn_counts(streams: dict[str, Stream], where: Path) -> list[str]:
    counts = {n: len(s.files) for n, s in streams.items()}
    if len(set(counts.values())) <= 1:
        return []
    said = ", ".join(f"{n}: {c}" for n, c in counts.items())
    return [f"{where}: sensors have different frame counts ({said}); frames are paired by index"]


def _raw(path: Path) -> KittiSource:
    m = _DRIVE.match(path.name)
    assert m is not None
    date_dir = path.parent
    calib = read_raw_calib(date_dir)
    warnings: list[str] = []
    day_ns = calendar.timegm((int(m[1]), int(m[2]), int(m[3]), 0, 0, 0)) * 1_000_000_000

    def stream(name: str, folder: Path, suffix: str) -> Stream | None:
        files = _indexed(folder / "data", suffix)
        if not files:
            if (folder / "timestamps.txt").is_file():
                warnings.append(
                    f"{folder}: timestamps.txt but no data/ files; this drive has no {name} "
                    "(the scans come in the drive's 'synced+rectified data' download)"
                )
            return None
        n = max(files) + 1
        stamps = folder / "timestamps.txt"
        if stamps.is_file():
            times = read_timestamps(stamps, n)
        else:
            unstamped.append(folder.name)
            times = synthetic_times(n, day_ns)
        return Stream(name, files, {i: times[i] for i in files})

    unstamped: list[str] = []
    velodyne = stream("velodyne scans", path / "velodyne_points", ".bin")
    cameras = {}
    for cam in CAMERA_FRAMES:
        s = stream(f"image_{cam}", path / f"image_{cam}", ".png")
        if s is not None:
            cameras[cam] = s
    oxts = stream("oxts packets", path / "oxts", ".txt")
    sweeps: dict[int, tuple[int, int]] = {}
    if velodyne is not None:
        sweeps, problem = read_sweeps(path / "velodyne_points", sorted(velodyne.files))
        if problem is not None:
            warnings.append(problem)
    if unstamped:
        warnings.append(
            f"{path}: no timestamps.txt in {', '.join(unstamped)}; assuming 10 Hz from "
            f"{m[1]}-{m[2]}-{m[3]} 00:00:00 UTC"
        )
    streams = {"velodyne": velodyne, **{f"image_{c}": s for c, s in cameras.items()}}
    present = {n: s for n, s in streams.items() if s is not None}
    if not present:
        raise KittiFormatError(
            f"{path} holds no velodyne_points/data/*.bin and no image_0X/data/*.png"
        )
    warnings += _warn_counts(present, path)
    frames = sorted({i for s in present.values() for i in s.files})
    return KittiSource(
        format="raw",
        path=path,
        name=path.name,
        frames=frames,
        calib_for=lambda _frame: calib,
        calib_files=[
            date_dir / "calib_cam_to_cam.txt",
            date_dir / "calib_velo_to_cam.txt",
            date_dir / "calib_imu_to_velo.txt",
        ],
        velodyne=velodyne,
        cameras=cameras,
        oxts=oxts,
        warnings=warnings,
        sweeps=sweeps,
    )


def _read_poses(path: Path) -> dict[int, FloatArray]:
    import numpy as np

    out: dict[int, FloatArray] = {}
    lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    for number, line in enumerate(lines):
        if not line.strip():
            continue
        values = line.split()
        if len(values) != 12:
            raise KittiFormatError(
                f"{path}: line {number + 1} has {len(values)} numbers, expected 12 (3x4 pose)"
            )
        T = np.eye(4)
        T[:3, :] = np.array([float(v) for v in values]).reshape(3, 4)
        out[number] = T
    return out


def _odometry(path: Path) -> KittiSource:
    calib = read_odometry_calib(path / "calib.txt")
    velodyne_files = _indexed(path / "velodyne", ".bin")
    image_files = {f"0{i}": _indexed(path / f"image_{i}", ".png") for i in range(4)}
    image_files = {c: f for c, f in image_files.items() if f}
    all_files = [velodyne_files, *image_files.values()]
    if not any(all_files):
        raise KittiFormatError(f"{path} holds no velodyne/*.bin and no image_N/*.png")
    n = max(max(f) for f in all_files if f) + 1
    if (path / "times.txt").is_file():
        times = read_odometry_times(path / "times.txt", n)
    else:
        raise KittiFormatError(f"{path}: missing times.txt (in data_odometry_calib.zip)")
    velodyne = (
        Stream("velodyne", velodyne_files, {i: times[i] for i in velodyne_files})
        if velodyne_files
        else None
    )
    cameras = {c: Stream(f"image_{c}", f, {i: times[i] for i in f}) for c, f in image_files.items()}
    streams = {"velodyne": velodyne, **{f"image_{c[1]}": s for c, s in cameras.items()}}
    present = {k: s for k, s in streams.items() if s is not None}
    poses_path = path.parent.parent / "poses" / f"{path.name}.txt"
    poses = _read_poses(poses_path) if poses_path.is_file() else {}
    return KittiSource(
        format="odometry",
        path=path,
        name=f"sequence {path.name}",
        frames=sorted({i for s in present.values() for i in s.files}),
        calib_for=lambda _frame: calib,
        calib_files=[path / "calib.txt", path / "times.txt"]
        + ([poses_path] if poses_path.is_file() else []),
        velodyne=velodyne,
        cameras=cameras,
        poses=poses,
        warnings=_warn_counts(present, path),
    )


def _object(path: Path) -> KittiSource:
    calib_files = _indexed(path / "calib", ".txt")
    if not calib_files:
        raise KittiFormatError(f"{path}/calib holds no NNNNNN.txt files (data_object_calib.zip)")
    velodyne_files = _indexed(path / "velodyne", ".bin")
    image_files = {f"0{i}": _indexed(path / f"image_{i}", ".png") for i in (2, 3)}
    image_files = {c: f for c, f in image_files.items() if f}
    all_indices = sorted(set(velodyne_files).union(*image_files.values()))
    if not all_indices:
        raise KittiFormatError(f"{path} holds no velodyne/*.bin and no image_2/*.png")
    times = dict(zip(all_indices, synthetic_times(len(all_indices), ODOMETRY_BASE_NS), strict=True))
    missing = [i for i in all_indices if i not in calib_files]
    if missing:
        raise KittiFormatError(f"{path}/calib has no {missing[0]:06d}.txt for frame {missing[0]}")
    cache: dict[int, RigCalibration] = {}

    def calib_for(frame: int) -> RigCalibration:
        if frame not in cache:
            cache.clear()  # one frame at a time: memory stays flat
            cache[frame] = read_object_calib(calib_files[frame])
        return cache[frame]

    labels = {}
    for i in all_indices:
        label_path = path / "label_2" / f"{i:06d}.txt"
        if label_path.is_file():
            labels[i] = read_object_labels(label_path)
    velodyne, cameras, present = _streams(velodyne_files, image_files, times)
    return KittiSource(
        format="object",
        path=path,
        name=path.name,
        frames=all_indices,
        calib_for=calib_for,
        calib_files=[calib_files[i] for i in all_indices],
        velodyne=velodyne,
        cameras=cameras,
        labels=labels,
        warnings=_warn_counts(present, path),
    )


def _tracking(path: Path, sequence: str | None) -> KittiSource:
    sequences = (
        sorted(p.name for p in (path / "velodyne").iterdir() if p.is_dir())
        if (path / "velodyne").is_dir()
        else sorted(p.name for p in (path / "image_02").iterdir() if p.is_dir())
    )
    if sequence is None:
        if len(sequences) != 1:
            raise KittiFormatError(
                f"{path} holds tracking sequences {', '.join(sequences) or 'none'}; "
                "choose one with --sequence"
            )
        sequence = sequences[0]
    sequence = sequence.zfill(4)
    calib = read_object_calib(path / "calib" / f"{sequence}.txt")
    velodyne_files = _indexed(path / "velodyne" / sequence, ".bin")
    image_files = {c: _indexed(path / f"image_{c}" / sequence, ".png") for c in ("02", "03")}
    image_files = {c: f for c, f in image_files.items() if f}
    all_indices = sorted(set(velodyne_files).union(*image_files.values()))
    if not all_indices:
        raise KittiFormatError(f"{path}: sequence {sequence} has no scans and no images")
    times = dict(zip(all_indices, synthetic_times(len(all_indices), ODOMETRY_BASE_NS), strict=True))
    label_path = path / "label_02" / f"{sequence}.txt"
    labels = read_tracking_labels(label_path) if label_path.is_file() else {}
    velodyne, cameras, present = _streams(velodyne_files, image_files, times)
    return KittiSource(
        format="tracking",
        path=path,
        name=f"tracking sequence {sequence}",
        frames=all_indices,
        calib_for=lambda _frame: calib,
        calib_files=[path / "calib" / f"{sequence}.txt"],
        velodyne=velodyne,
        cameras=cameras,
        labels=labels,
        warnings=_warn_counts(present, path),
    )


def open_source(
    path: Path, *, format: KittiFormat | None = None, sequence: str | None = None
) -> KittiSource:
    """Open a KITTI folder of the given (or detected) format.

    Raises KittiFormatError or CalibrationError naming the file and what was expected.
    """
    path = Path(path)
    fmt = format or detect_format(path)
    if not path.is_dir():
        raise KittiFormatError(f"{path} is not a folder; expected a KITTI {fmt} folder")
    if fmt == "raw":
        if not _DRIVE.match(path.name):
            raise KittiFormatError(
                f"{path}: a raw drive folder is named YYYY_MM_DD_drive_NNNN_sync"
            )
        return _raw(path)
    if fmt == "odometry":
        return _odometry(path)
    if fmt == "object":
        return _object(path)
    return _tracking(path, sequence)
