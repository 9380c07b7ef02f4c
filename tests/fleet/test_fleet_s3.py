"""`mcapfuse fleet fuse s3://.../in/ --out-dir s3://.../out/` on moto's S3 server (its
own process) and a Dask LocalCluster of two worker processes, against the local fleet
run of the same recordings (fleet_run: three good ones, a truncated one, a bag with no
LiDAR), read back with boto3."""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path
from typing import Any

import pytest
from storage_servers import S3Server
from test_fuse import messages_and_records

from mcapfuse.cli import main
from mcapfuse.fleet.tasks import FLEET_RECORD

BUCKET = "fleet"
OUTPUTS = ["drive0_fused.mcap", "drive1_fused.mcap", "drive2_fused.mcap"]
REPORT = ["fleet-model.json", "fleet.csv", "fleet.html", "fleet.json"]


def run(argv: list[str]) -> tuple[int, str]:
    """Run the command line in this process; return (exit status, stdout and stderr)."""
    text = io.StringIO()
    with contextlib.redirect_stdout(text), contextlib.redirect_stderr(text):
        code = main(argv)
    return code, text.getvalue()


def fleet_argv(*extra: str) -> list[str]:
    return [
        "fleet",
        "fuse",
        "s3://fleet/fleet-in/day1/",
        "--out-dir",
        "s3://fleet/fleet-out/",
        "--workers",
        "2",  # a LocalCluster of two worker processes: they inherit the S3 environment
        "--contamination",
        "0.2",
        *extra,
    ]


def get(s3: S3Server, key: str, folder: Path) -> Path:
    """Download an object into `folder`; return the file."""
    path = folder / key.replace("/", "_")
    s3.client().download_file(BUCKET, key, str(path))
    return path


@pytest.fixture(scope="module")
def s3_fleet(
    s3: S3Server, fleet_run: dict[str, Any], tmp_path_factory: pytest.TempPathFactory
) -> dict[str, Any]:
    """The fleet run's inputs uploaded to s3://fleet/fleet-in/day1/, fused into the bucket."""
    inputs: Path = fleet_run["inputs"]
    for path in sorted(inputs.rglob("*")):
        if path.is_file():
            key = f"fleet-in/day1/{path.relative_to(inputs).as_posix()}"
            s3.client().upload_file(str(path), BUCKET, key)
    code, text = run(fleet_argv("--quiet"))
    modified = {
        o["Key"]: o["LastModified"]
        for o in s3.client().list_objects_v2(Bucket=BUCKET, Prefix="fleet-out/")["Contents"]
    }
    return {"code": code, "text": text, "modified": modified, "tmp": tmp_path_factory.mktemp("s3")}


def test_outputs_report_and_model_are_in_the_bucket(
    s3: S3Server, s3_fleet: dict[str, Any], fleet_run: dict[str, Any]
) -> None:
    # The truncated recording and the bag without LiDAR fail, reported; the others done.
    assert s3_fleet["code"] == fleet_run["code"] == 1
    assert s3.keys(BUCKET, "fleet-out/") == [f"fleet-out/{n}" for n in sorted(OUTPUTS + REPORT)]
    assert s3.client().list_multipart_uploads(Bucket=BUCKET).get("Uploads", []) == []
    assert not Path("s3:").exists()  # the URL was never taken for a local folder
    remote = json.loads(get(s3, "fleet-out/fleet.json", s3_fleet["tmp"]).read_text())
    local = json.loads((fleet_run["out"] / "fleet.json").read_text())
    assert remote["totals"] == local["totals"]

    def rows(doc: dict[str, Any]) -> list[tuple[str, str]]:
        return [(r["recording"], r["status"]) for r in doc["recordings"]]

    assert rows(remote) == rows(local)
    failed = {r["recording"]: r["error"] for r in remote["recordings"] if r["status"] == "failed"}
    assert sorted(failed) == ["cut_fused.mcap", "nolidar_fused.mcap"]
    assert "s3://fleet/fleet-in/day1/cut.mcap" in failed["cut_fused.mcap"]


def test_every_output_equals_the_local_fleets_message_for_message(
    s3: S3Server, s3_fleet: dict[str, Any], fleet_run: dict[str, Any]
) -> None:
    for name in OUTPUTS:
        got = messages_and_records(get(s3, f"fleet-out/{name}", s3_fleet["tmp"]))
        want = messages_and_records(fleet_run["out"] / name)
        assert got[0] == want[0]  # every message, in order, byte for byte
        assert any(t.endswith("/anomaly") for t, *_ in got[0])
        assert got[1][:-1] == want[1][:-1]  # attachments, summary and run records
        (kind, record), (_, local) = got[1][-1], want[1][-1]
        assert kind == FLEET_RECORD
        stem = name.removesuffix("_fused.mcap")
        assert record["input"] == f"s3://fleet/fleet-in/day1/{stem}.mcap"
        assert record["size"] == local["size"] and record["etag"]
    # The model: the same fit; only its provenance names the inputs otherwise.
    remote = json.loads(get(s3, "fleet-out/fleet-model.json", s3_fleet["tmp"]).read_text())
    local = json.loads((fleet_run["out"] / "fleet-model.json").read_text())
    remote_refs = remote["summary"].pop("fleet")["references"]
    local_refs = local["summary"].pop("fleet")["references"]
    assert remote == local
    assert [Path(r["input"]).name for r in remote_refs] == [
        Path(r["input"]).name for r in local_refs
    ]


def test_a_rerun_fuses_nothing(s3: S3Server, s3_fleet: dict[str, Any]) -> None:
    code, text = run(fleet_argv())
    assert code == 1  # the two bad inputs fail again
    assert "0 done, 3 up to date, 2 failed" in text
    modified = {
        o["Key"]: o["LastModified"]
        for o in s3.client().list_objects_v2(Bucket=BUCKET, Prefix="fleet-out/")["Contents"]
    }
    for name in OUTPUTS:  # not written again
        assert modified[f"fleet-out/{name}"] == s3_fleet["modified"][f"fleet-out/{name}"]
