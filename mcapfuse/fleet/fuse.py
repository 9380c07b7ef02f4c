"""`mcapfuse fleet fuse`: fuse many recordings on a Dask cluster, scored by one model.

Without `--model`, the fleet's model is fitted on the reference recordings' frames,
which only a pass over them gives. So every recording is fused once with its verdicts
deferred (`fuse(defer_scores=True)` into a hidden partial file, the per-frame features
kept in the task's result), the model is fitted on the reference frames (what
`mcapfuse train` fits on their outputs) and saved as DIR/fleet-model.json, and a second,
cheap task per recording copies its partial file's chunks as they are and appends the
verdicts: the output is, message for message, `mcapfuse fuse IN --model
DIR/fleet-model.json`. With a model given (or one from a previous run made from the
same references and options), each recording is fused once with it.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from ..anomaly import load_model, save_model
from ..console import is_quiet
from ..errors import McapfuseError, ModelError, UsageError
from ..fuse import FuseOptions
from ..storage import Location, Url, location
from ..train import fit_sampled, sample_counts
from ..validate import check_flag, check_text, fail
from .batch import Batch, BatchSummary, describe_error, outcome
from .cluster import ClusterOptions, connect, dashboard
from .inputs import Recording, find_recordings, output_names
from .report import write_report
from .tasks import (
    Failure,
    FuseJob,
    brief,
    fingerprint,
    fuse_recording,
    lidars_of,
    model_digest,
    options_digest,
    recorded,
    sampled_rows,
    score_recording,
    summaries_of,
    tables_of,
)

__all__ = ["FLEET_MODEL", "FleetOptions", "fleet_fuse"]

FLEET_MODEL = "fleet-model.json"
OUTPUT_SUFFIX = "_fused.mcap"


@dataclass(frozen=True, kw_only=True)
class FleetOptions:
    """Where a fleet's outputs go, which recordings define normal, where tasks run."""

    out_dir: Location
    reference: str | None = None
    cluster: ClusterOptions = field(default_factory=ClusterOptions)
    force: bool = False

    def __post_init__(self) -> None:
        """Refuse a bad value (UsageError naming the option) before any file is opened."""
        if not isinstance(self.out_dir, str | os.PathLike | Url) or not str(self.out_dir):
            fail("--out-dir", "a folder path or URL", self.out_dir)
        check_text("--reference", self.reference)
        if not isinstance(self.cluster, ClusterOptions):
            fail("cluster", "a ClusterOptions", self.cluster)
        check_flag("--force", self.force)


@dataclass
class _Plan:
    """The recordings of a run: jobs to do, outputs up to date, inputs that failed already."""

    jobs: list[FuseJob]
    current: list[str]
    failed: list[Failure]
    model: Location
    fit: bool  # whether the model is to be fitted on the references' deferred passes
    references: list[str]  # output names of the reference recordings, in input order
    provenance: dict[str, Any]


def _references(pattern: str | None, recordings: list[Recording], skip: Location) -> set[Location]:
    if pattern is None:
        return {r.path.resolve() for r in recordings}
    named = {r.path.resolve() for r in find_recordings([pattern], skip=skip)}
    chosen = named & {r.path.resolve() for r in recordings}
    if not chosen:
        raise UsageError(f"--reference {pattern} names none of the inputs")
    return chosen


def _plan(inputs: Sequence[str], options: FuseOptions, fleet: FleetOptions) -> _Plan:
    """Decide what a run does: which recordings are up to date, which model scores them."""
    out_dir = location(fleet.out_dir)
    recordings = find_recordings(inputs, skip=out_dir)
    refs = _references(fleet.reference, recordings, out_dir)
    digest = options_digest(options)
    names = output_names([r.path for r in recordings], OUTPUT_SUFFIX)
    prints: dict[str, dict[str, str]] = {}
    failed: list[Failure] = []
    for rec, name in zip(recordings, names, strict=True):
        try:
            prints[name] = fingerprint(rec.path)
        except (McapfuseError, OSError) as err:  # not a recording: reported with the others
            failed.append(Failure(name, str(err)))
    references = [
        n
        for r, n in zip(recordings, names, strict=True)
        if r.path.resolve() in refs and n in prints
    ]
    provenance = {"references": [prints[n] for n in references], "options": digest}
    model, fit = options.model, False
    if model is None:
        model = out_dir / FLEET_MODEL
        fit = not _model_current(model, provenance)
    elif not model.is_file():
        raise ModelError(f"model file {model} does not exist")
    model_sha = None if fit else model_digest(model)
    base = replace(options, workers=1, force=True, model=model)
    jobs, current = [], []
    for rec, name in zip(recordings, names, strict=True):
        if name not in prints:
            continue
        output = out_dir / name
        record = {**prints[name], "options": digest, "model": model_sha or ""}
        made = recorded(output)
        if not fit and made == record:
            current.append(name)
            continue
        if output.exists() and made is None and not fleet.force:
            failed.append(Failure(name, f"output {output} exists; pass --force to overwrite it"))
            continue
        jobs.append(FuseJob(name, rec.path, output, base, record, defer=fit))
    return _Plan(jobs, current, failed, model, fit, references, provenance)


def _model_current(path: Location, provenance: dict[str, Any]) -> bool:
    """Return whether a fleet model file was fitted on these references and options."""
    if not path.is_file():
        return False
    try:
        return load_model(path).summary.get("fleet") == provenance
    except ModelError:
        return False


def fleet_fuse(inputs: Sequence[str], options: FuseOptions, fleet: FleetOptions) -> BatchSummary:
    """Fuse every recording `inputs` name into fleet.out_dir; write the fleet report.

    Raises UsageError (nothing done) when the inputs name nothing or the cluster cannot
    be reached; a recording that fails is in the summary's `failed`.
    """
    out_dir = location(fleet.out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise UsageError(f"--out-dir {out_dir} is a file; expected a folder")
    out_dir.mkdir(parents=True, exist_ok=True)  # a bucket: checked that it exists
    plan = _plan(inputs, options, fleet)
    summary = BatchSummary(skipped=list(plan.current))
    with connect(fleet.cluster) as client:
        _say_cluster(client, len(plan.jobs), len(plan.current))
        batch = Batch(len(plan.jobs) + len(plan.failed), desc="fleet", summary=summary)
        try:
            for failure in plan.failed:
                batch.finished(failure)
            _run(client, plan, options, fleet, batch)
        finally:
            batch.close()
        _clean(plan.jobs)
        write_report(out_dir, client=client, failed=summary.failed)
    return summary


def _say_cluster(client: Any, jobs: int, current: int) -> None:
    if is_quiet():
        return
    workers = len(client.scheduler_info().get("workers", {}))
    where = dashboard(client)
    print(
        f"mcapfuse: fleet: {jobs} recordings to fuse ({current} up to date) on {workers} "
        "Dask workers" + (f"; dashboard {where}" if where else ""),
        file=sys.stderr,
        flush=True,
    )


def _run(client: Any, plan: _Plan, options: FuseOptions, fleet: FleetOptions, batch: Batch) -> None:
    from dask.distributed import as_completed

    retries = fleet.cluster.retries
    passes = {
        client.submit(fuse_recording, job, key=f"fuse-{job.name}", retries=retries, pure=False): job
        for job in plan.jobs
    }
    # The client gathers each pass's brief result; a deferred pass's frames stay on its
    # worker until the task that writes its output takes them.
    briefs = {
        client.submit(brief, f, key=f"brief-{job.name}"): (f, job) for f, job in passes.items()
    }
    deferred = []
    for future in as_completed(briefs):
        full, job = briefs[future]
        result = outcome(future, job.name, describe_error(str(job.input)))
        if isinstance(result, Failure):
            batch.finished(result)
            continue
        batch.frames(result)
        if job.defer:
            deferred.append((full, job))
        else:
            batch.finished(result)
    if not plan.fit or not deferred:
        return
    references = {job.name: f for f, job in passes.items() if job.name in plan.references}
    model_sha = _fit(client, plan, references, options, batch)
    scoring = {}
    for future, job in deferred:
        if model_sha is None:
            batch.finished(Failure(job.name, f"{job.input}: no reference recording was fused"))
            continue
        final = replace(job, record={**job.record, "model": model_sha})
        scoring[
            client.submit(score_recording, future, final, key=f"score-{job.name}", retries=retries)
        ] = final
    for future in as_completed(scoring):
        job = scoring[future]
        batch.finished(outcome(future, job.name, describe_error(str(job.input))))


def _fit(
    client: Any, plan: _Plan, passes: dict[str, Any], options: FuseOptions, batch: Batch
) -> str | None:
    """Fit the fleet's model on the reference passes that succeeded; return its digest.

    A reference's feature tables stay on its worker. The client gathers each one's
    per-LiDAR features first (a rig of several LiDARs: the same columns for every
    drive, in first-seen order, as `train` joins them), then its drive summaries, then
    the rows `sample_counts` gives each: what `fit_reference` fits on the same tables.
    """
    refs = [name for name in plan.references if name in passes]
    found = _results(
        refs, {n: client.submit(lidars_of, passes[n], key=f"lidars-{n}") for n in refs}
    )
    lidars = tuple(dict.fromkeys(f for n in refs for f in found.get(n, ())))
    tables = {
        n: client.submit(tables_of, passes[n], options.features, lidars, key=f"features-{n}")
        for n in refs
    }
    summaries = _results(
        refs, {n: client.submit(summaries_of, tables[n], key=f"summaries-{n}") for n in refs}
    )
    flat = [s for group in summaries.values() for s in group]
    if not flat:
        return None
    counts = iter(sample_counts(flat))
    rows = _results(
        list(summaries),
        {
            name: client.submit(
                sampled_rows, tables[name], [next(counts) for _ in group], key=f"sample-{name}"
            )
            for name, group in summaries.items()
        },
    )
    if len(rows) != len(summaries):  # a worker lost the tables between the two requests
        raise ModelError("fleet: the sampled reference rows could not be gathered; run again")
    model = fit_sampled(
        flat,
        [r for group in rows.values() for r in group],
        feature_set=options.features,
        seed=options.seed,
        contamination=options.contamination,
        deviation=options.deviation,
        summary={"fleet": plan.provenance},
        lidars=lidars,
    )
    save_model(model, plan.model)
    recordings = len({s.recording for s in flat})
    if not is_quiet():
        batch.note(
            f"mcapfuse: fleet: model fitted on {model.summary['frames']} frames of {recordings} "
            f"recordings -> {plan.model}"
        )
    return model_digest(plan.model)


def _results(names: Sequence[str], futures: dict[str, Any]) -> dict[str, list[Any]]:
    """Return, in the order of `names`, the results of the futures that gave a list
    (a Failure or an error is a pass that failed, reported with it)."""
    out = {}
    for name in names:
        try:
            result = futures[name].result()
        except Exception:  # its pass failed; reported with it
            continue
        if isinstance(result, list):
            out[name] = result
    return out


def _clean(jobs: list[FuseJob]) -> None:
    """Remove what killed tasks left of these jobs: temporary files, partial files (an
    upload to a URL leaves no temporary object: only its partial file may be left)."""
    for job in jobs:
        folder = job.output.parent
        stale: list[Location] = [job.partial]
        if isinstance(folder, Path):
            stale += [
                *folder.glob(f".{job.output.name}.*.tmp"),
                *folder.glob(f".{job.partial.name}.*.tmp"),
            ]
        for path in stale:
            path.unlink(missing_ok=True)
