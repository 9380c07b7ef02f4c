"""`mcapfuse fleet convert`: every KITTI drive, sequence and split under a tree, one task each."""

from __future__ import annotations

import json
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

from ..console import is_quiet
from ..convert import ConvertOptions
from ..errors import UsageError
from ..storage import Location
from .batch import Batch, BatchSummary, describe_error, outcome
from .cluster import ClusterOptions, connect, dashboard
from .inputs import KittiUnit, find_kitti
from .tasks import ConvertJob, Done, convert_recording, recorded

__all__ = ["fleet_convert"]


def _current(output: Location, unit: KittiUnit, options: ConvertOptions) -> bool:
    """Return whether `output` is complete and was converted from `unit` with `options`."""
    kitti, run = recorded(output, "kitti"), recorded(output, "mcapfuse.run")
    if kitti is None or run is None or kitti.get("source") != unit.path.name:
        return False
    if unit.sequence is not None and not kitti.get("name", "").endswith(unit.sequence):
        return False
    try:
        made = json.loads(run.get("options", "{}"))
    except ValueError:
        return False
    wanted: dict[str, Any] = {
        "frames": list(options.frames),
        "compression": options.compression,
        "image_format": options.image_format,
        "jpeg_quality": options.jpeg_quality,
    }
    if options.cameras is not None:
        wanted["cameras"] = list(options.cameras)
    return all(made.get(k) == v for k, v in wanted.items()) and made.get("format") == unit.format


def fleet_convert(
    root: Path, out_dir: Location, options: ConvertOptions, cluster: ClusterOptions
) -> BatchSummary:
    """Convert every KITTI unit under `root` into out_dir/<name>.mcap; skip those done."""
    units = find_kitti(root)
    if out_dir.exists() and not out_dir.is_dir():
        raise UsageError(f"--out-dir {out_dir} is a file; expected a folder")
    out_dir.mkdir(parents=True, exist_ok=True)
    names = [f"{u.label}.mcap" for u in units]
    if len(set(names)) != len(names):
        raise UsageError(f"two KITTI folders under {root} would write the same output name")
    summary = BatchSummary()
    jobs = []
    for unit, name in zip(units, names, strict=True):
        output = out_dir / name
        if _current(output, unit, options):
            summary.skipped.append(name)
            continue
        unit_options = replace(options, format=unit.format, sequence=unit.sequence, threads=1)
        jobs.append(ConvertJob(name, unit.path, output, unit_options))
    with connect(cluster) as client:
        _say(client, len(jobs), len(summary.skipped))
        batch = Batch(len(jobs), desc="fleet convert", summary=summary)
        try:
            _run(client, jobs, cluster.retries, batch)
        finally:
            batch.close()
    return summary


def _say(client: Any, jobs: int, current: int) -> None:
    if is_quiet():
        return
    where = dashboard(client)
    workers = len(client.scheduler_info().get("workers", {}))
    print(
        f"mcapfuse: fleet: {jobs} KITTI folders to convert ({current} up to date) on {workers} "
        "Dask workers" + (f"; dashboard {where}" if where else ""),
        file=sys.stderr,
        flush=True,
    )


def _run(client: Any, jobs: list[ConvertJob], retries: int, batch: Batch) -> None:
    from dask.distributed import as_completed

    futures = {
        client.submit(
            convert_recording, job, key=f"convert-{job.name}", retries=retries, pure=False
        ): job
        for job in jobs
    }
    for future in as_completed(futures):
        job = futures[future]
        result = outcome(future, job.name, describe_error(str(job.input)))
        if isinstance(result, Done):
            batch.frames(result)
        batch.finished(result)
