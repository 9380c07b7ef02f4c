"""Benchmark `mcapfuse rescore` against the `fuse --model` it replaces, in one run.

Writes a synthetic drive of --frames frames (default 4541, sequence 00's length) at 10 Hz
with small data, so the run takes minutes, not an hour: one camera of 320x96 JPEG images
(a texture that moves each frame), its calibration beside each image, a LiDAR of 4000
points a scan in front of it, a static transform. Then, timed once each (read the ratio,
not the seconds: the machine is shared):

* `fuse` with the recording's own fit (untimed: the file two models are trained on);
* `fuse --model B`, every usable core (the cost rescoring saves);
* `rescore --model B` of the first fused file (what it costs instead);

and checks that the rescored file equals the `fuse --model B` one, message for message
and record for record. Small images make the fuse cheap, so the ratio printed is an
upper bound of a real drive's (rescoring does not read the images, fusing does).

    python bench/rescore.py [--frames 4541] [--tmp /dev/shm]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from mcap.reader import make_reader

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine_info

from mcapfuse.fuse import FuseOptions, fuse, rescore
from mcapfuse.messages import timestamp
from mcapfuse.recording.build import point_cloud
from mcapfuse.recording.writer import McapOutput
from mcapfuse.train import TrainOptions, train

T0_NS = 1_316_995_200_000_000_000
PERIOD_NS = 100_000_000
WIDTH, HEIGHT = 320, 96
POINTS = 4000
K = np.array([[200.0, 0, WIDTH / 2], [0, 200.0, HEIGHT / 2], [0, 0, 1]])


def _image(k: int) -> bytes:
    """A JPEG with a texture shifted by k pixels (edges for the alignment to find)."""
    x = (np.arange(WIDTH)[None, :] + k) % 64
    y = np.arange(HEIGHT)[:, None]
    grey = ((x < 32) ^ (y % 24 < 12)).astype(np.uint8) * 180 + 40
    return bytes(cv2.imencode(".jpg", np.dstack([grey] * 3), [cv2.IMWRITE_JPEG_QUALITY, 85])[1])


def _scan(k: int) -> bytes:
    rng = np.random.default_rng(k)
    z = rng.uniform(4, 40, POINTS)
    x = rng.uniform(-0.8, 0.8, POINTS) * z
    y = rng.uniform(-0.25, 0.25, POINTS) * z
    xyzi = np.column_stack([x, y, z, rng.uniform(0, 1, POINTS)]).astype(np.float32)
    return xyzi.tobytes()


def write_drive(path: Path, frames: int) -> None:
    """Write the synthetic drive (see the module's docstring) in log-time order."""
    tf = FrameTransforms()
    tf.transforms.add(
        timestamp=timestamp(T0_NS),
        parent_frame_id="lidar",
        child_frame_id="cam",
        rotation=Quaternion(w=1),
    )
    with McapOutput(path, compression="zstd") as out:
        out.write("/tf_static", tf, T0_NS)
        for k in range(frames):
            t = T0_NS + k * PERIOD_NS
            out.write("/lidar/points", point_cloud(t - 4_000_000, "lidar", _scan(k)), t - 4_000_000)
            calib = CameraCalibration(
                timestamp=timestamp(t),
                frame_id="cam",
                width=WIDTH,
                height=HEIGHT,
                K=K.ravel().tolist(),
                P=np.hstack([K, np.zeros((3, 1))]).ravel().tolist(),
            )
            out.write("/cam/calibration", calib, t)
            image = CompressedImage(
                timestamp=timestamp(t), frame_id="cam", format="jpeg", data=_image(k)
            )
            out.write("/cam/image", image, t)


def contents(path: Path) -> tuple[dict[str, list[Any]], list[Any]]:
    """Return each topic's messages in log-time order and the metadata records."""
    topics: dict[str, list[Any]] = {}
    with path.open("rb") as f:
        reader = make_reader(f)
        for _, channel, m in reader.iter_messages(log_time_order=True):
            topics.setdefault(channel.topic, []).append(
                (m.log_time, m.publish_time, m.sequence, bytes(m.data))
            )
        records = [(r.name, dict(r.metadata)) for r in reader.iter_metadata()]
    return topics, records


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=4541)
    parser.add_argument("--tmp", type=Path, default=None)
    args = parser.parse_args()
    print(machine_info())
    with tempfile.TemporaryDirectory(dir=args.tmp) as tmp:
        root = Path(tmp)
        drive, own, by_b, rescored = (root / n for n in ("d.mcap", "own.mcap", "b.mcap", "r.mcap"))
        t = time.perf_counter()
        write_drive(drive, args.frames)
        print(
            f"drive: {args.frames} frames, {drive.stat().st_size / 2**20:.1f} MiB, "
            f"written in {time.perf_counter() - t:.1f} s"
        )
        t = time.perf_counter()
        fuse(drive, own, FuseOptions())
        own_s = time.perf_counter() - t
        train([own], root / "B.json", TrainOptions(contamination=0.05))
        t = time.perf_counter()
        fuse(drive, by_b, FuseOptions(model=root / "B.json"))
        fuse_s = time.perf_counter() - t
        t = time.perf_counter()
        rescore(own, rescored, model=root / "B.json")
        rescore_s = time.perf_counter() - t
        equal = contents(rescored) == contents(by_b)
        size = own.stat().st_size / 2**20
        print(f"fuse (own fit): {own_s:.1f} s; fused file {size:.1f} MiB")
        print(f"fuse --model B: {fuse_s:.2f} s")
        print(f"rescore --model B: {rescore_s:.2f} s")
        print(f"rescore / fuse = {rescore_s / fuse_s:.3f}; rescored equals fuse --model B: {equal}")


if __name__ == "__main__":
    main()
