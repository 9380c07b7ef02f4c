"""fuse, report and rescore with recordings and outputs in gs:// and az:// buckets, each
served by its emulator as its own process (gcp-storage-emulator, Azurite): the same
checks as test_storage.py's for S3.

Every output made through a URL is compared with the same command's local output, byte
for byte (the commands are deterministic), read back with the emulator's own API (GCS's
JSON API by urllib, Azure's SDK), not through mcapfuse or fsspec.
"""

from __future__ import annotations

import base64
import gc
import io
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import textwrap
from collections.abc import Iterator
from pathlib import Path
from typing import Protocol

import pytest
from storage_servers import AzuriteServer, GcsServer, free_port
from test_fuse import messages_and_records

from mcapfuse import storage
from mcapfuse.atomic import write_atomic
from mcapfuse.errors import StorageError
from mcapfuse.storage import location
from storage.test_storage import ROOT, one_error_line, run, run_in_child

BUCKET = "fleet"
AZURE_ENV = "AZURE_STORAGE_CONNECTION_STRING"
SCHEMES = ["gs", "az"]


class Store(Protocol):
    """What a test needs of an emulator: see its objects without mcapfuse."""

    def keys(self, bucket: str, prefix: str = "") -> list[str]: ...
    def get(self, bucket: str, key: str) -> bytes: ...
    def put(self, bucket: str, key: str, path: Path) -> None: ...


def fresh_filesystems() -> None:
    """Forget the file systems made so far, so the next URL reads the environment anew."""
    import adlfs

    storage._filesystem.cache_clear()  # gcsfs's too: mcapfuse keeps it, not fsspec
    adlfs.AzureBlobFileSystem.clear_instance_cache()


@pytest.fixture(scope="module", params=SCHEMES)
def scheme(request: pytest.FixtureRequest) -> str:
    """Each object store in turn: gs:// (gcp-storage-emulator), az:// (Azurite)."""
    return str(request.param)


@pytest.fixture(scope="module")
def store(scheme: str, request: pytest.FixtureRequest) -> Store:
    """The emulator of `scheme`, running, with its bucket `fleet`."""
    server: Store = request.getfixturevalue({"gs": "gcs", "az": "azure"}[scheme])
    return server


@pytest.fixture(scope="module")
def fused(store: Store, scheme: str, clean_0052: Path, local_fused: Path) -> str:
    """The URL of the same frames fused from SCHEME://fleet/in/ into SCHEME://fleet/out/."""
    # The same file name as the local input: the run record names it.
    store.put(BUCKET, f"in/{clean_0052.name}", clean_0052)
    url = f"{scheme}://{BUCKET}/out/d52_fused.mcap"
    code, _, err = run(["fuse", f"{scheme}://{BUCKET}/in/{clean_0052.name}", "-o", url, "--quiet"])
    assert code == 0, err
    assert err == ""  # no warning of the storage library beside the progress
    return url


def test_fuse_from_and_to_the_bucket_is_the_local_run(
    store: Store, fused: str, local_fused: Path, tmp_path: Path
) -> None:
    remote = tmp_path / "remote.mcap"
    remote.write_bytes(store.get(BUCKET, "out/d52_fused.mcap"))
    assert messages_and_records(remote) == messages_and_records(local_fused)
    assert remote.read_bytes() == local_fused.read_bytes()
    # The upload went straight to its key: no temporary or partial object beside it.
    assert store.keys(BUCKET, "out/") == ["out/d52_fused.mcap"]


def test_report_and_rescore_read_and_write_urls(
    store: Store, scheme: str, fused: str, local_fused: Path, tmp_path: Path
) -> None:
    csv_url = f"{scheme}://{BUCKET}/out/frames.csv"
    local_csv = tmp_path / "frames.csv"
    code, remote_json, err = run(["report", fused, "--json", "--csv", csv_url])
    assert code == 0, err
    code, local_json, _ = run(["report", str(local_fused), "--json", "--csv", str(local_csv)])
    assert code == 0
    assert json.loads(remote_json) == json.loads(local_json)
    assert store.get(BUCKET, "out/frames.csv") == local_csv.read_bytes()
    # rescore: new verdicts from the bucket into the bucket, as from the disk to the disk.
    local_rescored = tmp_path / "rescored.mcap"
    assert run(["rescore", str(local_fused), "-o", str(local_rescored), "--quiet"])[0] == 0
    rescored_url = f"{scheme}://{BUCKET}/out/rescored.mcap"
    code, _, err = run(["rescore", fused, "-o", rescored_url, "--quiet"])
    assert code == 0, err
    assert store.get(BUCKET, "out/rescored.mcap") == local_rescored.read_bytes()
    assert store.keys(BUCKET, "out/") == [
        "out/d52_fused.mcap",
        "out/frames.csv",
        "out/rescored.mcap",
    ]


@pytest.fixture
def fresh() -> Iterator[None]:
    """File systems made from this test's environment, and forgotten after it."""
    fresh_filesystems()
    yield
    fresh_filesystems()


def test_missing_object_and_bucket_are_one_line(
    store: Store, scheme: str, clean_0052: Path, tmp_path: Path, fresh: None
) -> None:
    out = tmp_path / "x.mcap"
    nope = f"{scheme}://{BUCKET}/in/nope.mcap"
    one_error_line(["fuse", nope, "-o", str(out)], nope, "does not exist")
    one_error_line(["report", nope], nope, "does not exist")
    nobucket = f"{scheme}://nobucket/d.mcap"
    one_error_line(["fuse", nobucket, "-o", str(out)], nobucket, "does not exist")
    to_nobucket = f"{scheme}://nobucket/out/x.mcap"
    one_error_line(["fuse", str(clean_0052), "-o", to_nobucket], "nobucket", "does not exist")
    assert not out.exists()
    assert store.keys(BUCKET, "out/x") == []


def test_unreachable_endpoints_fail_quickly_in_one_line(
    gcs: GcsServer, azure: AzuriteServer, tmp_path: Path
) -> None:
    """gs:// and az:// with no one at their endpoints, in a process of its own: the
    storage libraries log each failure, which pytest's handler would catch here."""
    dead = f"http://127.0.0.1:{free_port()}"  # no one there
    env = {**os.environ, "STORAGE_EMULATOR_HOST": dead}
    env["AZURE_STORAGE_CONNECTION_STRING"] = re.sub(
        r"BlobEndpoint=http://[^/]+", f"BlobEndpoint={dead}", azure.env[AZURE_ENV]
    )
    urls = [f"{scheme}://{BUCKET}/in/clean.mcap" for scheme in SCHEMES]
    runs = run_in_child([["fuse", url, "-o", str(tmp_path / "x.mcap")] for url in urls], env)
    for url, child in zip(urls, runs, strict=True):
        lines = child.stderr.strip().splitlines()
        assert child.code == 2, child.stderr
        assert len(lines) == 1 and lines[0].startswith(f"mcapfuse: error: cannot reach {url}: ")
        assert child.seconds < 10, f"{child.seconds:.1f} s: {lines[0]}"
    assert list(tmp_path.iterdir()) == []


def test_a_wrong_azure_key_is_one_line(
    azure: AzuriteServer, tmp_path: Path, fresh: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Azurite checks each request's signature (the GCS emulator takes any request: it
    has no credentials to deny)."""
    text = azure.env[AZURE_ENV]
    wrong = base64.b64encode(b"not the account's key").decode()
    monkeypatch.setenv(AZURE_ENV, re.sub(r"AccountKey=[^;]+", f"AccountKey={wrong}", text))
    url = f"az://{BUCKET}/in/clean.mcap"
    one_error_line(["fuse", url, "-o", str(tmp_path / "x.mcap")], url)
    one_error_line(["fleet", "report", f"az://{BUCKET}/out"], f"az://{BUCKET}/out")
    assert list(tmp_path.iterdir()) == []


def test_a_failed_upload_leaves_no_object(
    store: Store, scheme: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """An upload that fails after its first part (GCS: a resumable upload's first
    chunk; Azure: a staged block) leaves nothing at the key."""

    def two_parts_then_fail(src: io.BufferedIOBase, dst: io.BufferedIOBase, n: int = 0) -> None:
        dst.write(src.read(2 * storage.UPLOAD_BLOCK))  # the first part goes up
        raise OSError("the disk went away")

    monkeypatch.setattr(shutil, "copyfileobj", two_parts_then_fail)
    key = "out/failed.bin"
    with pytest.raises(StorageError, match=f"{scheme}://fleet/{key}.*the disk went away"):
        write_atomic(location(f"{scheme}://fleet/{key}"), b"x" * (3 * storage.UPLOAD_BLOCK))
    gc.collect()  # an fsspec file closed by the collector must upload nothing either
    assert store.keys(BUCKET, key) == []


# A child that writes three parts' worth to the URL as an output is written and, once
# the first part is up, says so and waits, to be killed mid-upload.
KILLED_CHILD = textwrap.dedent(
    """
    import shutil, sys, time
    from mcapfuse import storage
    from mcapfuse.atomic import write_atomic

    def first_part_then_wait(src, dst, n=0):
        dst.write(src.read(2 * storage.UPLOAD_BLOCK))
        print("part", flush=True)
        time.sleep(600)

    shutil.copyfileobj = first_part_then_wait
    write_atomic(storage.location(sys.argv[1]), b"x" * (3 * storage.UPLOAD_BLOCK))
    """
)


def test_killed_mid_upload_leaves_no_object(store: Store, scheme: str) -> None:
    key = "out/killed.mcap"
    child = subprocess.Popen(
        [sys.executable, "-c", KILLED_CHILD, f"{scheme}://{BUCKET}/{key}"],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    try:
        assert child.stdout is not None
        assert child.stdout.readline().strip() == b"part"  # the first part is up
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait()
    assert store.keys(BUCKET, key) == []
