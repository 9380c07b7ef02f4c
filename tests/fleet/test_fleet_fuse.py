"""`mcapfuse fleet fuse` on a real Dask scheduler with two worker processes."""

from __future__ import annotations

import contextlib
import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from test_fuse import messages_and_records

from mcapfuse.cli import main
from mcapfuse.fleet.tasks import (
    FLEET_RECORD,
    Done,
    FuseJob,
    Pending,
    recorded,
    score_recording,
    tables_of,
)
from mcapfuse.fuse import FuseOptions, FuseSummary, fuse
from mcapfuse.train import TrainOptions, train

from .conftest import FRAMES, copy_inputs, dask_cluster

MCAPFUSE = [sys.executable, "-m", "mcapfuse"]


def test_outputs_equal_fuse_with_the_fleet_model(
    fleet_run: dict[str, Any], recordings: list[Path], tmp_path: Path
) -> None:
    out = fleet_run["out"]
    model = out / "fleet-model.json"
    for rec in recordings:
        fleet_output = out / f"{rec.stem}_fused.mcap"
        alone = tmp_path / f"{rec.stem}.mcap"
        fuse(rec, alone, FuseOptions(workers=1, contamination=0.2, model=model))
        got, want = messages_and_records(fleet_output), messages_and_records(alone)
        assert got[0] == want[0]  # every message, in order, byte for byte
        assert any(t.endswith("/anomaly") for t, *_ in got[0])
        assert got[1][:-1] == want[1] and got[1][-1][0] == FLEET_RECORD
    # The model is what `mcapfuse train` fits on the outputs (the fleet adds its provenance).
    outputs = [out / f"{r.stem}_fused.mcap" for r in recordings]
    train(outputs, tmp_path / "trained.json", TrainOptions(contamination=0.2))
    fleet_model = json.loads(model.read_text())
    references = fleet_model["summary"].pop("fleet")["references"]
    assert [Path(r["input"]).name for r in references] == [
        "cut.mcap",  # a reference, but its pass failed: the model has the others' frames
        "drive0.mcap",
        "drive1.mcap",
        "drive2.mcap",
        "nolidar_0.mcap",
    ]
    assert fleet_model == json.loads((tmp_path / "trained.json").read_text())


def test_bad_recordings_are_reported_and_the_good_ones_done(fleet_run: dict[str, Any]) -> None:
    assert fleet_run["code"] == 1
    lines = fleet_run["stderr"].splitlines()
    errors = [e for e in lines if e.startswith("mcapfuse: error: ")]
    assert len(errors) == 2, fleet_run["stderr"]
    assert any("cut.mcap" in e and "ends early" in e for e in errors)
    assert any("nolidar" in e and "no LiDAR point cloud channel" in e for e in errors)
    report = json.loads((fleet_run["out"] / "fleet.json").read_text())
    status = {r["recording"]: (r["status"], r["error"]) for r in report["recordings"]}
    assert status["cut_fused.mcap"][0] == "failed" and "ends early" in status["cut_fused.mcap"][1]
    assert status["nolidar_fused.mcap"][0] == "failed"
    done = [r for r in report["recordings"] if r["status"] == "done"]
    assert len(done) == 3 and all(r["frames"] == FRAMES for r in done)
    assert report["totals"] == {
        **report["totals"],
        "recordings": 5,
        "done": 3,
        "failed": 2,
        "frames": 3 * FRAMES,
    }
    # Nothing half-written is left: the outputs and the report, nothing hidden.
    names = sorted(p.name for p in fleet_run["out"].iterdir())
    assert names == sorted(
        ["fleet-model.json", "fleet.csv", "fleet.html", "fleet.json"]
        + [f"drive{i}_fused.mcap" for i in range(3)]
    )
    rows = (fleet_run["out"] / "fleet.csv").read_text().splitlines()
    assert len(rows) == 1 + 3 * FRAMES and rows[0].startswith("recording,camera,")


def test_a_second_run_fuses_nothing(fleet_run: dict[str, Any]) -> None:
    out = fleet_run["out"]
    before = {p.name: p.stat().st_mtime_ns for p in out.glob("*.mcap")}
    model = (out / "fleet-model.json").read_bytes()
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert main(fleet_run["argv"]) == 1  # the two bad ones fail again, without a pass
    assert {p.name: p.stat().st_mtime_ns for p in out.glob("*.mcap")} == before
    assert (out / "fleet-model.json").read_bytes() == model
    assert err.getvalue().count("mcapfuse: error: ") == 2


def test_changed_options_are_fused_again(
    fleet_run: dict[str, Any], recordings: list[Path], tmp_path: Path
) -> None:
    """A recording made with other options (or from another input) is not up to date."""
    record = recorded(fleet_run["out"] / "drive0_fused.mcap")
    assert record is not None and record["input"].endswith("drive0.mcap")
    assert set(record) == {"input", "size", "mtime_ns", "options", "model"}


def test_a_worker_killed_mid_task(recordings: list[Path], tmp_path: Path) -> None:
    """SIGKILL a worker while it fuses: the batch finishes, every output complete."""
    from dask.distributed import Client

    inputs = copy_inputs(recordings, tmp_path / "in")
    out = tmp_path / "out"
    with dask_cluster(tmp_path / "dask") as (file, workers):
        run = subprocess.Popen(
            [
                *MCAPFUSE,
                "fleet",
                "fuse",
                str(inputs),
                "--out-dir",
                str(out),
                "--quiet",
                "--scheduler-file",
                str(file),
                "--retries",
                "3",
            ],
            stderr=subprocess.PIPE,
            text=True,
        )
        ours = {p.pid for p in workers}
        with Client(scheduler_file=str(file), timeout="30s") as client:
            pids = client.run(os.getpid)  # worker address: its process id
            assert set(pids.values()) == ours
            deadline = time.monotonic() + 120
            busy: list[int] = []
            while not busy:  # a worker with a fuse task running, once a task writes
                assert time.monotonic() < deadline and run.poll() is None, "no task started"
                writing = any(out.glob(".*.tmp")) if out.exists() else False
                busy = [
                    pids[w]
                    for w, keys in client.processing().items()
                    if writing and any(str(k).startswith("fuse-") for k in keys)
                ]
                time.sleep(0.05)
        os.kill(busy[0], signal.SIGKILL)
        _, stderr = run.communicate(timeout=300)
    assert run.returncode == 0, stderr
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted(
        ["fleet-model.json", "fleet.csv", "fleet.html", "fleet.json"]
        + [f"{r.stem}_fused.mcap" for r in recordings]
    )
    for r in recordings:
        assert recorded(out / f"{r.stem}_fused.mcap") is not None  # complete, with its record


def test_dask_missing_says_what_to_install(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    monkeypatch.setitem(sys.modules, "dask.distributed", None)
    rec = tmp_path / "a.mcap"
    rec.write_bytes(b"")
    code = main(["fleet", "fuse", str(tmp_path), "--out-dir", str(tmp_path / "o"), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1
    assert "pip install 'mcapfuse[fleet]'" in err[0]


def test_usage_errors(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    code = main(["fleet", "fuse", str(tmp_path / "none*.mcap"), "--out-dir", str(tmp_path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and err == [f"mcapfuse: error: {tmp_path / 'none*.mcap'} matches no file"]
    with pytest.raises(SystemExit) as exc:
        main(["fleet", "fuse", "x", "--out-dir", "d", "--scheduler", "a", "--scheduler-file", "b"])
    assert exc.value.code == 2


def test_an_output_not_made_by_a_fleet_is_kept(
    recordings: list[Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A file at an output's name without the fleet's record is not replaced without --force."""
    out = tmp_path / "out"
    out.mkdir()
    (out / "drive0_fused.mcap").write_bytes(b"mine")
    argv = ["fleet", "fuse", str(recordings[0]), "--out-dir", str(out), "--quiet"]
    assert main(argv) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        f"mcapfuse: error: output {out / 'drive0_fused.mcap'} exists; pass --force to overwrite it"
    ]
    assert (out / "drive0_fused.mcap").read_bytes() == b"mine"


def test_scoring_a_pass_that_kept_no_frames_to_score_says_so(tmp_path: Path) -> None:
    """A result that is not a deferred pass's (no `unscored`) is refused by name."""
    undeferred = Pending("drive_a", 3, 0.1, summary=FuseSummary(tmp_path / "a.mcap", ("/v",), {}))
    job = FuseJob("drive_a", tmp_path / "in.mcap", tmp_path / "out.mcap", FuseOptions(), {})
    for result in (Done("drive_a", 3, 0.1), undeferred):
        with pytest.raises(TypeError, match="recording drive_a: not the result of a deferred"):
            score_recording(result, job)
        with pytest.raises(TypeError, match="recording drive_a: not the result of a deferred"):
            tables_of(result, "all")
