"""Benchmark a fleet task reading from and writing to S3 against the same task on local
files: peak RSS (the storage library's import included) and wall time.

Converts --frames frames of drive 0052 (the 40 real frames repeated), starts moto's S3
server (its own process, as tests/storage does), uploads the recording, then runs the
fleet's task (`mcapfuse.fleet.tasks.fuse_recording`, one worker's work: workers=1, a
model fitted on the recording itself) in a fresh process, twice: local input and
output, then s3:// input and output. Each child's peak RSS is sampled from /proc
(bench/_common.run_peak_rss). Prints both and their ratio (the issue asks <= 1.3x).

    python bench/object_storage.py [--frames 100] [--tmp DIR]
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # the tests' S3 server
from _common import machine_info, make_long_drive, run_peak_rss
from storage_servers import S3Server

from mcapfuse.convert import ConvertOptions, convert

ROOT = Path(__file__).resolve().parents[1]

# One fleet task in a process of its own, as a Dask worker runs it.
TASK = """
import sys
from mcapfuse.fleet.tasks import Failure, FuseJob, fuse_recording
from mcapfuse.fuse import FuseOptions
from mcapfuse.storage import location

job = FuseJob("bench", location(sys.argv[1]), location(sys.argv[2]),
              FuseOptions(workers=1, force=True), {})
result = fuse_recording(job)
if isinstance(result, Failure):
    sys.exit(result.error)
print(result.frames)
"""


def task(src: str, out: str, env: dict[str, str]) -> tuple[float, float]:
    """Run the fleet task on `src` into `out`; return (peak RSS MiB, seconds)."""
    code, peak, seconds = run_peak_rss(
        [sys.executable, "-c", TASK, src, out], env=env, stdout=sys.stderr
    )
    if code != 0:
        raise SystemExit(f"the task failed on {src} (exit {code})")
    return peak, seconds


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--tmp", type=Path, default=None)
    args = parser.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(dir=args.tmp, prefix="bench-storage-"))
    try:
        drive = make_long_drive(tmp, args.frames)
        src = tmp / "drive.mcap"
        convert(drive, src, ConvertOptions(cameras=("02",)))
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        local = task(str(src), str(tmp / "out.mcap"), env)
        with S3Server(tmp / "moto.log") as s3:
            s3.client().create_bucket(Bucket="bench")
            s3.client().upload_file(str(src), "bench", "in/drive.mcap")
            remote = task(
                "s3://bench/in/drive.mcap", "s3://bench/out/drive.mcap", {**env, **s3.env}
            )
        size = src.stat().st_size / 2**20
        print(machine_info())
        print(f"input: {args.frames} frames of drive 0052, {size:.1f} MiB; one fleet task")
        print(f"local  peak RSS {local[0]:7.1f} MiB  {local[1]:6.1f} s")
        print(f"s3     peak RSS {remote[0]:7.1f} MiB  {remote[1]:6.1f} s")
        print(f"ratio  peak RSS {remote[0] / local[0]:.2f}x  time {remote[1] / local[1]:.2f}x")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
