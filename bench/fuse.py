"""Benchmark `mcapfuse fuse` against the codec floor, and its memory, in one run.

Builds a long KITTI raw drive (the 40 real frames of drive 0052 repeated, as hard links),
converts it once, then times, best of --repeat rounds (each round runs all three, so a
slow spell of the shared machine hits them alike), in this invocation:

* `mcapfuse fuse` with 1 worker and with every usable core (full copy, the default);
* the codec floor (docs/performance.md): one process that reads the recording, decodes each
  camera image and encodes and writes the JPEG views the default output holds (the
  overlay and the depth view, at the image's size and the default quality; the panel
  too with `--views` naming it), with the input copied as fuse copies it (its chunks as
  they are): everything fuse must do except the fusion itself.

With `--baseline DIR` (a checkout of mcapfuse from before, e.g. main's worktree) two more
runs, both `mcapfuse fuse --workers 1` in a subprocess on the same recording, alternated
round by round: "today" with DIR's code, "off" with this tree's and `--deskew off`; their
ratio is printed (the subprocesses' start-up, the same for both, is in both).

The cost of de-skewing (`--deskew`, mcapfuse.fusion.motion) a frame: on the real scans,
each with azimuth times over a 100 ms sweep and a 10 m/s /tf trajectory at 10 Hz, the
main process's `scan_motion` (16 /tf lookups) and the worker's `apply_motion` (the blend
per point), median CPU time of the frames, and the bytes the motion adds to a frame's task.

With `--runs` naming `lidars`: the cost of a LiDAR, `fuse --workers 1` on the same
recording with each scan split by azimuth into two LiDARs (left and right halves, on two
topics, each in its own frame: an identity mount under the Velodyne's on a second
transforms topic), so both passes project the same points: the time per frame of two
LiDARs over one's is what a second LiDAR costs beyond its points.

Then the peak RSS of `mcapfuse fuse --workers 1` in a subprocess on recordings of
--memory-frames (default 100 and 1000) frames: flat means it does not grow with length
(beyond the few numbers a frame the anomaly model and the file's index must keep).
The machine is shared and noisy: read the ratios, not the seconds; the CPU time of the
runs in one process (the floor, one worker: every thread of this process) is less moved
by other load than their wall time.

    python bench/fuse.py [--frames 400] [--repeat 2] [--memory-frames 100 1000] [--tmp /dev/shm]
        [--views overlay,depth,points] [--runs floor,one,many,lidars,today,off]
        [--baseline DIR]

`--frames 4541 --runs many --memory-frames` times sequence 00's length on every core.
"""

from __future__ import annotations

import argparse
import os
import pickle
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
from mcap.reader import make_reader

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import best_of, machine_info, make_long_drive, run_peak_rss

from mcapfuse.convert import ConvertOptions, convert
from mcapfuse.fuse import ZSTD_LEVEL, FuseOptions, default_workers, fuse
from mcapfuse.fusion.frame import DEFAULT_VIEWS, RenderOptions, parse_views
from mcapfuse.fusion.motion import apply_motion, scan_motion
from mcapfuse.geometry import TransformTree
from mcapfuse.imaging import decode_image
from mcapfuse.recording.decode import decode_message
from mcapfuse.recording.writer import McapOutput
from mcapfuse.types import Image, Transform

ROOT = Path(__file__).resolve().parents[1]


def codec_floor(recording: Path, out: Path, views: tuple[str, ...], quality: int) -> None:
    """Read, decode each image, encode the JPEG `views` of each image, write them: no fusion.

    The input is copied into the output as fuse's full copy does (its chunks as they are),
    and the JPEGs written as fuse writes its channels, so the floor and fuse write the
    same way.
    """
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

    with recording.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    with recording.open("rb") as f, McapOutput(out, zstd_level=ZSTD_LEVEL) as w:
        w.copy_recording(recording, summary)
        for schema, ch, m in make_reader(f).iter_messages(log_time_order=True):
            if schema is None or schema.name != "foxglove.CompressedImage":
                continue
            img = decode_message(schema, ch, m)
            assert isinstance(img, Image)
            pixels = decode_image(img)
            params = [cv2.IMWRITE_JPEG_QUALITY, quality]
            shapes = {"overlay": 1, "depth": 1, "panel": 3}  # image heights a view is tall
            for name in (v for v in views if v in shapes):
                view = np.concatenate([pixels] * shapes[name], axis=0)
                data = cv2.imencode(".jpg", view, params)[1].tobytes()
                w.write(f"/floor/{name}", CompressedImage(format="jpeg", data=data), m.log_time)


SUBPROCESS_RUNS = ("today", "off")


def _cpu(run: str) -> float:
    """Return the CPU seconds so far of this process, or of its finished children for a
    run in a subprocess (user + system)."""
    if run not in SUBPROCESS_RUNS:
        return time.process_time()
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def fuse_in_subprocess(code: Path, recording: Path, out: Path, *extra: str) -> None:
    """Run `mcapfuse fuse --workers 1` with the package found in `code` (a checkout)."""
    env = {**os.environ, "PYTHONPATH": str(code)}
    cmd = [sys.executable, "-m", "mcapfuse", "fuse", str(recording), "-o", str(out)]
    cmd += ["--workers", "1", "--force", "--quiet", *extra]
    subprocess.run(cmd, env=env, check=True)


def deskew_cost(drive: Path) -> tuple[float, float, int, int]:
    """Return the median CPU ms a frame of scan_motion and of apply_motion over the
    drive's scans, the bytes a frame's motion pickles to, and the points of a scan."""
    tree = TransformTree()
    base = 10**18
    for i in range(-10, 11):  # 10 m/s along x at 10 Hz, 1 s either side of the scans
        t = base + i * 10**8
        tree.add(Transform(t, "world", "velo", np.array([i, 0.0, 0.0]), np.array([0, 0, 0, 1.0])))
    main_ms, worker_ms, size, n = [], [], 0, 0
    for path in sorted((drive / "velodyne_points" / "data").glob("*.bin"))[:40]:
        xyz = np.fromfile(path, np.float32).reshape(-1, 4)[:, :3].copy()
        a = np.arctan2(xyz[:, 1].astype(np.float64), xyz[:, 0].astype(np.float64))
        times = np.rint((a + np.pi) / (2 * np.pi) * 1e8 - 5e7).astype(np.int64)
        start = time.process_time()
        motion = scan_motion(tree, "velo", "world", base, base + 10_000_000, times)
        mid = time.process_time()
        apply_motion(xyz, motion)
        end = time.process_time()
        main_ms.append(1e3 * (mid - start))
        worker_ms.append(1e3 * (end - mid))
        size, n = len(pickle.dumps(motion)), len(xyz)
    return float(np.median(main_ms)), float(np.median(worker_ms)), size, n


def split_lidars(recording: Path, out: Path) -> None:
    """Write `recording` with each foxglove.PointCloud split into two LiDARs: the points
    of azimuth in [0, 180) degrees on `<topic>_left` in frame `<frame>_left`, the others
    on `<topic>_right`, each frame an identity under the scan's own on /tf_lidars."""
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
    from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
    from mcap.writer import Writer

    with recording.open("rb") as f, out.open("wb") as o:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        w = Writer(o)
        w.start()
        schema_ids = {
            sid: w.register_schema(s.name, s.encoding, s.data) for sid, s in summary.schemas.items()
        }
        channels: dict[str, int] = {}

        def channel(topic: str, schema_id: int) -> int:
            if topic not in channels:
                channels[topic] = w.register_channel(topic, "protobuf", schema_ids[schema_id])
            return channels[topic]

        frames: set[str] = set()
        first_ns = None
        for schema, ch, m in reader.iter_messages(log_time_order=True):
            first_ns = m.log_time if first_ns is None else first_ns
            if schema is None or schema.name != "foxglove.PointCloud":
                w.add_message(channel(ch.topic, ch.schema_id), m.log_time, m.data, m.publish_time)
                continue
            cloud = PointCloud.FromString(m.data)
            offsets = {f.name: f.offset for f in cloud.fields}
            rows = np.frombuffer(cloud.data, np.uint8).reshape(-1, cloud.point_stride)
            y = rows[:, offsets["y"] : offsets["y"] + 4].copy().view(np.float32)[:, 0]
            frames.add(cloud.frame_id)
            for side, mine in (("left", y >= 0), ("right", y < 0)):
                half = PointCloud()
                half.CopyFrom(cloud)
                half.frame_id = f"{cloud.frame_id}_{side}"
                half.data = rows[mine].tobytes()
                topic = channel(f"{ch.topic}_{side}", ch.schema_id)
                w.add_message(topic, m.log_time, half.SerializeToString(), m.publish_time)
        # The recording's own FrameTransforms schema (/tf's): a FileDescriptorSet.
        tf_schema = next(
            schema_ids[sid]
            for sid, schema in summary.schemas.items()
            if schema.name == "foxglove.FrameTransforms"
        )
        tf = FrameTransforms(
            transforms=[
                FrameTransform(parent_frame_id=frame, child_frame_id=f"{frame}_{side}")
                for frame in sorted(frames)
                for side in ("left", "right")
            ]
        )
        for t in tf.transforms:
            t.rotation.w = 1.0
            t.timestamp.FromNanoseconds(0)
        tf_channel = w.register_channel("/tf_lidars", "protobuf", tf_schema)
        w.add_message(tf_channel, first_ns or 0, tf.SerializeToString(), first_ns or 0)
        w.finish()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=400)
    p.add_argument("--repeat", type=int, default=2)
    p.add_argument("--memory-frames", type=int, nargs="*", default=[100, 1000])
    p.add_argument("--tmp", type=Path, default=None, help="scratch folder (default: a temp dir)")
    p.add_argument("--views", type=parse_views, default=DEFAULT_VIEWS, help="fuse --views")
    p.add_argument(
        "--runs",
        type=lambda text: text.split(","),
        default=["floor", "one", "many"],
        help="which of floor, one, many, lidars, today, off to time (today and off: --baseline)",
    )
    p.add_argument(
        "--baseline",
        type=Path,
        default=None,
        help="a checkout of mcapfuse to time as 'today' beside this tree's --deskew off",
    )
    args = p.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="mcapfuse-bench-", dir=args.tmp))
    try:
        drive = make_long_drive(tmp / "kitti", args.frames)
        recording = tmp / "drive.mcap"
        convert(drive, recording, ConvertOptions(cameras=("02",)))
        out = tmp / "out.mcap"
        cores = default_workers()

        def clean() -> None:
            out.unlink(missing_ok=True)

        render = RenderOptions(views=args.views)
        split = tmp / "two_lidars.mcap"
        if "lidars" in args.runs:
            split_lidars(recording, split)
        every = {
            "floor": lambda: codec_floor(recording, out, args.views, render.jpeg_quality),
            "one": lambda: fuse(recording, out, FuseOptions(workers=1, force=True, render=render)),
            "many": lambda: fuse(
                recording, out, FuseOptions(workers=cores, force=True, render=render)
            ),
            "lidars": lambda: fuse(split, out, FuseOptions(workers=1, force=True, render=render)),
        }
        views = ["--views", ",".join(args.views)]
        if args.baseline is not None:
            every["today"] = lambda: fuse_in_subprocess(args.baseline, recording, out, *views)
            every["off"] = lambda: fuse_in_subprocess(
                ROOT, recording, out, *views, "--deskew", "off"
            )
        elif {"today", "off"} & set(args.runs):
            p.error("--runs today,off need --baseline DIR")
        runs = {name: every[name] for name in args.runs}
        # Round by round, so a slow spell of the machine hits every run alike.
        best = dict.fromkeys(runs, float("inf"))
        cpu = dict.fromkeys(runs, float("inf"))
        for round_ in range(max(1, args.repeat)):
            # Every other round backwards: a run is not always the one after another
            # (whose output the system may still be writing back).
            order = list(runs.items())
            for name, run in order if round_ % 2 == 0 else order[::-1]:
                before = _cpu(name)
                best[name] = min(best[name], best_of(run, 1, setup=clean))
                cpu[name] = min(cpu[name], _cpu(name) - before)
        n = args.frames
        print(
            f"### mcapfuse fuse: {n} KITTI frames (1242x375 PNG + 120k-point scans), "
            f"views {','.join(args.views)}, best of {args.repeat}\n"
        )
        print("| run | seconds | frames/s | time / codec floor | CPU ms a frame | CPU / floor's |")
        print("|---|---:|---:|---:|---:|---:|")
        labels = {
            "floor": "codec floor (1 process)",
            "one": "fuse --workers 1",
            "many": f"fuse --workers {cores} (all cores)",
            "today": f"fuse --workers 1, {args.baseline} (subprocess)",
            "off": "fuse --workers 1 --deskew off, this tree (subprocess)",
            "lidars": "fuse --workers 1, the scans split into 2 LiDARs",
        }
        for name, sec in best.items():
            ratio = f"{sec / best['floor']:.2f}x" if "floor" in best else "-"
            # The CPU of this process's threads (of the child, run in a subprocess): the
            # workers' of a pool are not counted.
            alone = name != "many" or cores == 1
            cpu_ms = f"{1e3 * cpu[name] / n:.1f}" if alone else "-"
            cpu_ratio = f"{cpu[name] / cpu['floor']:.2f}x" if alone and "floor" in cpu else "-"
            print(
                f"| {labels[name]} | {sec:.2f} | {n / sec:.1f} | {ratio} | {cpu_ms} | {cpu_ratio} |"
            )
        print()
        if "lidars" in best and "one" in best:
            per_frame = {k: 1e3 * best[k] / n for k in ("one", "lidars")}
            cpu_frame = {k: 1e3 * cpu[k] / n for k in ("one", "lidars")}
            print(
                f"one LiDAR {per_frame['one']:.1f} ms a frame, two LiDARs (the same points) "
                f"{per_frame['lidars']:.1f} ms: ratio {best['lidars'] / best['one']:.3f}, "
                f"{per_frame['lidars'] - per_frame['one']:+.1f} ms a frame for the second; "
                f"CPU {cpu_frame['one']:.1f} and {cpu_frame['lidars']:.1f} ms a frame: ratio "
                f"{cpu['lidars'] / cpu['one']:.3f}\n"
            )
        if "today" in best and "off" in best:
            off_today = best["off"] / best["today"]
            off_today_cpu = cpu["off"] / cpu["today"]
            print(
                f"--deskew off / today: wall {off_today:.3f} ({100 * (off_today - 1):+.1f} %), "
                f"CPU {off_today_cpu:.3f} ({100 * (off_today_cpu - 1):+.1f} %)\n"
            )
        main_ms, worker_ms, size, points = deskew_cost(drive)
        per_frame = cpu.get("one", cpu.get("off", float("nan"))) / n * 1e3
        print("| de-skew step, a frame | CPU ms | share of a fuse --workers 1 frame's CPU |")
        print("|---|---:|---:|")
        for what, ms in (
            ("scan_motion (main process)", main_ms),
            ("apply_motion (worker)", worker_ms),
        ):
            print(f"| {what} | {ms:.2f} | {100 * ms / per_frame:.1f} % |")
        print(f"\nmotion pickled: {size / 1e3:.0f} kB a frame ({points:,} points)\n")
        if args.memory_frames:
            print("| recording | peak RSS, fuse --workers 1 |")
            print("|---|---:|")
            for frames in args.memory_frames:
                d = make_long_drive(tmp / f"mem{frames}", frames)
                rec = tmp / f"mem{frames}.mcap"
                convert(d, rec, ConvertOptions(cameras=("02",), compression="none"))
                code, rss, _ = run_peak_rss(
                    [
                        sys.executable,
                        "-m",
                        "mcapfuse",
                        "fuse",
                        str(rec),
                        "-o",
                        str(tmp / "m.mcap"),
                        "--force",
                        "--quiet",
                        "--workers",
                        "1",
                    ]
                )
                assert code == 0, f"fuse exited {code}"
                print(f"| {frames} frames | {rss:.0f} MiB |")
                rec.unlink()
                shutil.rmtree(d)
            print()
        print(machine_info())
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
