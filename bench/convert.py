"""Benchmark `mcapfuse convert` against what a user would otherwise script, in one run.

Builds a long KITTI raw drive (the 40 real frames of 2011_09_26_drive_0052_sync, image_02
and velodyne, repeated as hard links) and times, best of --repeat, in this process:

* mcapfuse.convert.convert with zstd (default), lz4 and no chunk compression, and with
  zstd as it was before compression went where it pays (every chunk compressed, the
  PNGs too, at zstd's default level 3, in one thread): the size the default must stay
  within 3 % of;
* the rosbags baseline: rosbags.rosbag2.Writer writing a ROS 2 bag of PointCloud2,
  CompressedImage, CameraInfo and TFMessage per frame, serialized with serialize_cdr;
  optionally also with rosbags' zstd chunk compression (CompressionMode.STORAGE);
* a plain copy of the same input bytes into one output file: the I/O floor.

Every row reads its input files inside the timed loop and fsyncs its output at the
end (mcapfuse's writer always fsyncs, so the baselines do too). Each run of a row is a
process of its own, as a user's command is: in one process, a row's CPU time depended on
the rows before it (memory the allocator kept from them is not faulted in again; the
rosbags row measured 1.3 or 2.4 CPU s by what ran before it). Rows run round by round
(each round runs every row once), the best of --repeat rounds kept. --baseline adds the
mcapfuse rows of another checkout (e.g. a git worktree of main), for a before/after in
one invocation. The machine is shared and noisy: read the ratios, not the seconds.
Prints a markdown table on stdout.

    python bench/convert.py [--frames 400] [--repeat 3] [--profile] [--baseline DIR]
"""

from __future__ import annotations

import argparse
import calendar
import contextlib
import cProfile
import gc
import inspect
import io
import json
import os
import pstats
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING
from unittest.mock import patch

import numpy as np

if TYPE_CHECKING:
    from rosbags.typesys.store import MsgType

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import (
    KITTI_DRIVE,
    dir_size,
    machine_info,
    make_long_drive,
    peak_rss_mb,
)

from mcapfuse.console import set_quiet
from mcapfuse.convert import ConvertOptions, convert
from mcapfuse.recording import writer

# The module, not the function `mcapfuse.convert` (the package binds its API's names).
convert_module = sys.modules["mcapfuse.convert"]

# sensor_msgs/PointField's datatype code of a float32 (its FLOAT32 constant, which
# rosbags' typing of message classes does not declare).
POINTFIELD_FLOAT32 = 7

# ---------------------------------------------------------------- the rows


def run_mcapfuse(drive: Path, out: Path, *, compression: str, before: bool = False) -> Path:
    """Convert with `compression`; `before`: every chunk compressed, in one thread."""
    path = out / "out.mcap"
    options = ConvertOptions(force=True, compression=compression)  # type: ignore[arg-type]
    with contextlib.ExitStack() as stack:
        if before:  # zstd level 3 (its default) on every chunk, in the writer's thread
            stack.enter_context(patch.object(writer, "PRECOMPRESSED_SCHEMAS", frozenset()))
            stack.enter_context(patch.object(writer, "usable_cores", lambda: 1))
            stack.enter_context(patch.object(convert_module, "ZSTD_LEVEL", 3))
            stack.enter_context(patch.object(convert_module, "ZSTD_MIN_MATCH", None))
        convert(drive, path, options)
    return path


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def run_copy(drive: Path, out: Path) -> Path:
    """Read every .bin and .png of the drive and write them, in frame order, to one file."""
    path = out / "copy.bin"
    bins = sorted((drive / "velodyne_points" / "data").glob("*.bin"))
    pngs = sorted((drive / "image_02" / "data").glob("*.png"))
    with open(path, "wb") as f:
        for b, p in zip(bins, pngs, strict=True):
            f.write(b.read_bytes())
            f.write(p.read_bytes())
        f.flush()
        os.fsync(f.fileno())
    return path


def _read_calib(path: Path) -> dict[str, np.ndarray]:
    out = {}
    for line in path.read_text().splitlines():
        key, _, rest = line.partition(":")
        with contextlib.suppress(ValueError):  # e.g. calib_time: 09-Jan-2012 13:57:47
            out[key] = np.array([float(v) for v in rest.split()])
    return out


def _read_stamps(path: Path) -> list[int]:
    """KITTI `YYYY-MM-DD HH:MM:SS.fffffffff` lines as UTC nanoseconds."""
    out = []
    for line in path.read_text().splitlines():
        whole, _, frac = line.strip().partition(".")
        date, time = whole.split(" ")
        y, mo, d = (int(v) for v in date.split("-"))
        h, mi, s = (int(v) for v in time.split(":"))
        out.append(calendar.timegm((y, mo, d, h, mi, s)) * 10**9 + int(frac.ljust(9, "0")[:9]))
    return out


def _quaternion(R: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation matrix (Shepperd's method, w >= 0 branch kept simple)."""
    w = np.sqrt(max(0.0, 1 + R[0, 0] + R[1, 1] + R[2, 2])) / 2
    x = np.copysign(np.sqrt(max(0.0, 1 + R[0, 0] - R[1, 1] - R[2, 2])) / 2, R[2, 1] - R[1, 2])
    y = np.copysign(np.sqrt(max(0.0, 1 - R[0, 0] + R[1, 1] - R[2, 2])) / 2, R[0, 2] - R[2, 0])
    z = np.copysign(np.sqrt(max(0.0, 1 - R[0, 0] - R[1, 1] + R[2, 2])) / 2, R[1, 0] - R[0, 1])
    return float(x), float(y), float(z), float(w)


def _rigid(c: dict[str, np.ndarray]) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = c["R"].reshape(3, 3)
    T[:3, 3] = c["T"]
    return T


def rosbags_storage() -> str:
    """ "mcap" when this rosbags' Writer takes storage_plugin=StoragePlugin.MCAP, else "sqlite3"."""
    from rosbags.rosbag2 import Writer

    try:
        from rosbags.rosbag2 import StoragePlugin
    except ImportError:
        return "sqlite3"
    ok = "storage_plugin" in inspect.signature(Writer).parameters and hasattr(StoragePlugin, "MCAP")
    return "mcap" if ok else "sqlite3"


def run_rosbags(drive: Path, out: Path, *, zstd: bool = False) -> Path:
    """What a user would script with rosbags: one message of each type per frame, CDR."""
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    path = out / "bag"
    typestore = get_typestore(Stores.ROS2_HUMBLE)
    T = typestore.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    PointField, PointCloud2 = T["sensor_msgs/msg/PointField"], T["sensor_msgs/msg/PointCloud2"]
    CompressedImage, CameraInfo = (
        T["sensor_msgs/msg/CompressedImage"],
        T["sensor_msgs/msg/CameraInfo"],
    )
    RegionOfInterest = T["sensor_msgs/msg/RegionOfInterest"]
    TFMessage, TransformStamped = (
        T["tf2_msgs/msg/TFMessage"],
        T["geometry_msgs/msg/TransformStamped"],
    )
    Transform, Vector3 = T["geometry_msgs/msg/Transform"], T["geometry_msgs/msg/Vector3"]
    Quaternion = T["geometry_msgs/msg/Quaternion"]

    date_dir = drive.parent
    cam = _read_calib(date_dir / "calib_cam_to_cam.txt")
    P = cam["P_rect_02"].reshape(3, 4)
    width, height = (int(v) for v in cam["S_rect_02"])
    T_velo_cam = np.linalg.inv(_rigid(_read_calib(date_dir / "calib_velo_to_cam.txt")))
    T_imu_velo = np.linalg.inv(_rigid(_read_calib(date_dir / "calib_imu_to_velo.txt")))
    statics = [
        ("base_link", "velo_link", T_imu_velo),
        ("velo_link", "camera_color_left", T_velo_cam),
    ]
    velo_times = _read_stamps(drive / "velodyne_points" / "timestamps.txt")
    cam_times = _read_stamps(drive / "image_02" / "timestamps.txt")
    bins = sorted((drive / "velodyne_points" / "data").glob("*.bin"))
    pngs = sorted((drive / "image_02" / "data").glob("*.png"))
    fields = [
        PointField(name=n, offset=4 * i, datatype=POINTFIELD_FLOAT32, count=1)
        for i, n in enumerate(("x", "y", "z", "intensity"))
    ]

    def header(t: int, frame_id: str) -> MsgType:
        return Header(stamp=Time(sec=t // 10**9, nanosec=t % 10**9), frame_id=frame_id)

    kwargs = {}
    if rosbags_storage() == "mcap":
        from rosbags.rosbag2 import StoragePlugin

        kwargs["storage_plugin"] = StoragePlugin.MCAP
    writer = Writer(path, version=9, **kwargs)
    if zstd:
        from rosbags.rosbag2 import CompressionFormat, CompressionMode

        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    with writer:
        c_tf = writer.add_connection("/tf", TFMessage.__msgtype__, typestore=typestore)
        c_pc = writer.add_connection(
            "/kitti/velo/points", PointCloud2.__msgtype__, typestore=typestore
        )
        c_img = writer.add_connection(
            "/kitti/camera_color_left/image", CompressedImage.__msgtype__, typestore=typestore
        )
        c_info = writer.add_connection(
            "/kitti/camera_color_left/camera_info", CameraInfo.__msgtype__, typestore=typestore
        )
        for bin_path, png_path, t_velo, t_cam in zip(
            bins, pngs, velo_times, cam_times, strict=False
        ):
            scan = np.frombuffer(bin_path.read_bytes(), np.uint8)
            png = np.frombuffer(png_path.read_bytes(), np.uint8)
            tf = TFMessage(
                transforms=[
                    TransformStamped(
                        header=header(t_velo, parent),
                        child_frame_id=child,
                        transform=Transform(
                            translation=Vector3(x=M[0, 3], y=M[1, 3], z=M[2, 3]),
                            rotation=Quaternion(*_quaternion(M[:3, :3])),
                        ),
                    )
                    for parent, child, M in statics
                ]
            )
            writer.write(c_tf, t_velo, typestore.serialize_cdr(tf, TFMessage.__msgtype__))
            cloud = PointCloud2(
                header=header(t_velo, "velo_link"),
                height=1,
                width=len(scan) // 16,
                fields=fields,
                is_bigendian=False,
                point_step=16,
                row_step=len(scan),
                data=scan,
                is_dense=True,
            )
            writer.write(c_pc, t_velo, typestore.serialize_cdr(cloud, PointCloud2.__msgtype__))
            image = CompressedImage(
                header=header(t_cam, "camera_color_left"), format="png", data=png
            )
            writer.write(c_img, t_cam, typestore.serialize_cdr(image, CompressedImage.__msgtype__))
            info = CameraInfo(
                header=header(t_cam, "camera_color_left"),
                height=height,
                width=width,
                distortion_model="plumb_bob",
                d=np.zeros(5),
                k=P[:, :3].reshape(-1).copy(),
                r=np.eye(3).reshape(-1),
                p=P.reshape(-1).copy(),
                binning_x=0,
                binning_y=0,
                roi=RegionOfInterest(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
            )
            writer.write(c_info, t_cam, typestore.serialize_cdr(info, CameraInfo.__msgtype__))
    for f in path.iterdir():
        _fsync(f)
    return path


# ---------------------------------------------------------------- timing and table


@dataclass
class Row:
    name: str
    seconds: float
    output_bytes: int
    cpu_seconds: float  # of this process, every thread (the rosbags rows' too)


def _clean(out: Path) -> None:
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)


BASE_ROW = "mcapfuse convert, zstd on every chunk, 1 thread (before)"
ROSBAGS_ZSTD_ROW = "rosbags Writer (mcap, zstd chunks)"
COPY_ROW = "plain copy (read + write + fsync)"
BASELINE = " (baseline)"  # the suffix of a row of the --baseline checkout


def rosbags_row() -> str:
    return f"rosbags Writer ({rosbags_storage()}, no compression)"


def row_functions(drive: Path) -> dict[str, Callable[[Path], Path]]:
    """Return every row's run, by name, in the table's order: each writes into a folder."""
    runs: dict[str, Callable[[Path], Path]] = {
        f"mcapfuse convert, {c}": partial(run_mcapfuse, drive, compression=c)
        for c in ("zstd", "lz4", "none")
    }
    runs[BASE_ROW] = partial(run_mcapfuse, drive, compression="zstd", before=True)
    runs[rosbags_row()] = lambda o: run_rosbags(drive, o)
    if rosbags_storage() == "mcap":
        runs[ROSBAGS_ZSTD_ROW] = lambda o: run_rosbags(drive, o, zstd=True)
    runs[COPY_ROW] = lambda o: run_copy(drive, o)
    return runs


def run_one(name: str, drive: Path, out: Path) -> None:
    """Run row `name` once in this process; print its seconds, CPU seconds and output
    bytes as JSON (the child's side of `time_row`)."""
    fn = row_functions(drive)[name]
    _clean(out)
    gc.collect()
    cpu, wall = time.process_time(), time.perf_counter()
    result = fn(out)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    print(json.dumps({"seconds": wall, "cpu_seconds": cpu, "output_bytes": dir_size(result)}))


def time_row(name: str, drive: Path, out: Path, tree: Path) -> Row:
    """Run row `name` once in a process of its own, with mcapfuse imported from `tree`."""
    env = dict(
        os.environ, PYTHONPATH=os.pathsep.join([str(tree), os.environ.get("PYTHONPATH", "")])
    )
    row = name.removesuffix(BASELINE)
    args = [sys.executable, str(Path(__file__).resolve()), "--row", row]
    args += ["--drive", str(drive), "--out", str(out)]
    done = subprocess.run(args, env=env, capture_output=True, text=True, check=False)
    if done.returncode:
        raise SystemExit(f"row {name!r} failed:\n{done.stderr}")
    got = json.loads(done.stdout.strip().splitlines()[-1])
    print(f"  {name}: {got['seconds']:.2f} s, {got['cpu_seconds']:.2f} s CPU", file=sys.stderr)
    shutil.rmtree(out, ignore_errors=True)
    return Row(name, got["seconds"], got["output_bytes"], got["cpu_seconds"])


def table(rows: list[Row], frames: int, input_bytes: int, baseline: Row, floor: Row) -> str:
    """Return the markdown table; "x faster" below 1.00x means slower than rosbags."""
    head = [
        "| run | seconds | CPU seconds | frames/s | input MB/s | output MB "
        "| x faster than rosbags | x plain-copy time |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    lines = [
        f"| {r.name} | {r.seconds:.2f} | {r.cpu_seconds:.2f} | {frames / r.seconds:,.0f} "
        f"| {input_bytes / 1e6 / r.seconds:,.0f} | {r.output_bytes / 1e6:,.1f} "
        f"| {baseline.seconds / r.seconds:.2f}x | {r.seconds / floor.seconds:.2f}x |"
        for r in rows
    ]
    return "\n".join(head + lines)


def profile_convert(drive: Path, out: Path, top: int) -> str:
    """cProfile one default (zstd) convert in its main and its writer thread, by CPU
    time (thread_time: not the waits on the other threads); return the top functions of
    each by own time."""
    _clean(out)
    profiles = {"main": cProfile.Profile(time.thread_time)}
    run = writer.McapOutput._run

    def profiled_run(self: writer.McapOutput) -> None:
        profiles["writer"] = profile = cProfile.Profile(time.thread_time)
        profile.enable()
        try:
            run(self)
        finally:
            profile.disable()

    cpu = time.process_time()
    with patch.object(writer.McapOutput, "_run", profiled_run):
        profiles["main"].enable()
        run_mcapfuse(drive, out, compression="zstd")
        profiles["main"].disable()
    cpu = time.process_time() - cpu
    shutil.rmtree(out, ignore_errors=True)
    buf = io.StringIO()
    buf.write(
        f"cProfile of mcapfuse convert (zstd), CPU time by thread: {cpu:.2f} s CPU in all "
        "(the rest of it in the file-reading and chunk-compressing threads):\n"
    )
    for name, profile in profiles.items():
        buf.write(f"\n--- {name} thread\n")
        pstats.Stats(profile, stream=buf).strip_dirs().sort_stats("tottime").print_stats(top)
    return buf.getvalue()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--frames", type=int, default=400, help="frames of the long drive")
    parser.add_argument("--repeat", type=int, default=3, help="runs of each row; the best is kept")
    parser.add_argument(
        "--tmp",
        type=Path,
        default=argparse.SUPPRESS,
        help="folder for the drive and outputs (default: the system temp folder)",
    )
    parser.add_argument(
        "--no-rosbags-zstd",
        action="store_true",
        help="skip the extra row of rosbags with zstd chunk compression",
    )
    parser.add_argument("--profile", action="store_true", help="also cProfile one mcapfuse convert")
    parser.add_argument("--profile-top", type=int, default=25, help="functions shown by --profile")
    parser.add_argument(
        "--baseline",
        type=Path,
        default=None,
        help="also time the mcapfuse convert rows of this checkout (its root folder)",
    )
    parser.add_argument("--row", help=argparse.SUPPRESS)  # a child: run this row once
    parser.add_argument("--drive", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--out", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    set_quiet(True)  # no progress bar in the timings
    if args.row:
        run_one(args.row, args.drive, args.out)
        return 0
    if args.frames < 1 or args.repeat < 1:
        parser.error("--frames and --repeat must be >= 1")
    if not KITTI_DRIVE.is_dir():
        parser.error(f"{KITTI_DRIVE} not found: the benchmark needs that KITTI drive")
    if args.baseline is not None and not (args.baseline / "mcapfuse").is_dir():
        parser.error(f"--baseline {args.baseline} holds no mcapfuse package")

    storage = rosbags_storage()
    tree = Path(__file__).resolve().parents[1]
    with tempfile.TemporaryDirectory(
        prefix="mcapfuse-bench-", dir=getattr(args, "tmp", None)
    ) as tmp_name:
        tmp = Path(tmp_name)
        drive = make_long_drive(tmp / "in", args.frames)
        inputs = sorted((drive / "velodyne_points" / "data").glob("*.bin")) + sorted(
            (drive / "image_02" / "data").glob("*.png")
        )
        input_bytes = sum(p.stat().st_size for p in inputs)
        n_source = len(list((KITTI_DRIVE / "velodyne_points" / "data").glob("*.bin")))
        for p in inputs:  # warm the page cache, so the first row timed is not penalised
            p.read_bytes()
        out = tmp / "out"
        print(f"timing {args.frames} frames, best of {args.repeat}:", file=sys.stderr, flush=True)
        names = [
            n for n in row_functions(drive) if n != ROSBAGS_ZSTD_ROW or not args.no_rosbags_zstd
        ]
        trees = {n: tree for n in names}
        if args.baseline is not None:
            for n in names[:3]:  # its zstd, lz4 and none rows, after this checkout's
                trees[n + BASELINE] = args.baseline.resolve()
        order = sorted(trees, key=lambda n: names.index(n.removesuffix(BASELINE)))
        # Round by round, so a slow spell of the shared machine hits every row alike.
        best: dict[str, Row] = {}
        for _ in range(args.repeat):
            for name in order:
                row = time_row(name, drive, out, trees[name])
                if name not in best or row.seconds < best[name].seconds:
                    best[name] = row
        rows = [best[n] for n in order]
        rosbags, copy = best[rosbags_row()], best[COPY_ROW]
        profile = profile_convert(drive, out, args.profile_top) if args.profile else ""

    print(
        f"### mcapfuse convert: {args.frames} KITTI raw frames (image_02 PNG + velodyne), "
        f"best of {args.repeat}\n"
    )
    print(
        f"Input: {input_bytes / 1e6:,.1f} MB ({args.frames} frames: the {n_source} real frames of "
        f"{KITTI_DRIVE.name} image_02 + velodyne_points, repeated; warm page cache). "
        f"rosbags baseline: "
        f"rosbags.rosbag2.Writer, storage {storage}, sensor_msgs PointCloud2 + CompressedImage + "
        f"CameraInfo + tf2_msgs TFMessage per frame via serialize_cdr (ROS2_HUMBLE typestore). "
        f"Every row reads its input inside the timed run and fsyncs its output.\n"
    )
    print(table(rows, args.frames, input_bytes, rosbags, copy))
    before = best[BASE_ROW]
    print(
        "\nx faster than rosbags = rosbags seconds / row seconds (below 1.00x: slower); "
        "x plain-copy time = row seconds / plain-copy seconds."
    )
    print(
        f"\nDefault (zstd) output / zstd on every chunk: "
        f"{rows[0].output_bytes / before.output_bytes:.3f}x the size, "
        f"{rows[0].seconds / before.seconds:.2f}x the time."
    )
    print(f"\nMachine: {machine_info()}; peak RSS of this bench process {peak_rss_mb():,.0f} MiB.")
    if profile:
        print("\n```\n" + profile.rstrip() + "\n```")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
