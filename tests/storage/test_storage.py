"""fuse, report and train with recordings and outputs in object storage (moto's S3
server, its own process) and over HTTP range requests; bad URLs; a killed upload.

Every output made through a URL is compared with the same command's local output,
byte for byte (the commands are deterministic), read back with boto3, not mcapfuse.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator
from pathlib import Path
from typing import NamedTuple

import pytest
from storage_servers import RangeServer, S3Server

from mcapfuse.cli import main
from mcapfuse.storage import Url, location

ROOT = Path(__file__).resolve().parents[2]
BUCKET = "fleet"


def run(argv: list[str]) -> tuple[int, str, str]:
    """Run the command line in this process; return (exit status, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return code, out.getvalue(), err.getvalue()


# A child that runs each command line it is given (as JSON), the modules named made
# impossible to import; it says on stderr where each run ends, on stdout each one's
# exit status and seconds.
CHILD = textwrap.dedent(
    """
    import json, sys, time
    for name in json.loads(sys.argv[2]):
        sys.modules[name] = None
    from mcapfuse.cli import main

    for argv in json.loads(sys.argv[1]):
        start = time.monotonic()
        code = main(argv)
        print(code, time.monotonic() - start, flush=True)
        print("--", file=sys.stderr, flush=True)
    """
)


class ChildRun(NamedTuple):
    """What a command line run by run_in_child gave."""

    code: int
    stderr: str
    seconds: float


def run_in_child(
    argvs: list[list[str]], env: dict[str, str] | None = None, hidden: tuple[str, ...] = ()
) -> list[ChildRun]:
    """Run the command lines one after the other in one new process (with `env`, and
    the modules `hidden` not importable); return what each gave, all its stderr (what
    the storage libraries log too: pytest's handler would catch that in this process)."""
    out = subprocess.run(
        [sys.executable, "-c", CHILD, json.dumps(argvs), json.dumps(hidden)],
        capture_output=True,
        text=True,
        env={**(env or os.environ), "PYTHONPATH": str(ROOT)},
        check=True,
    )
    *errors, rest = out.stderr.split("--\n")
    assert rest == "" and len(errors) == len(argvs), out.stderr
    timed = [line.split() for line in out.stdout.splitlines()]
    return [ChildRun(int(t[0]), e, float(t[1])) for t, e in zip(timed, errors, strict=True)]


def fresh_filesystems() -> None:
    """Forget the file systems made so far, so the next URL reads the environment anew."""
    import s3fs

    from mcapfuse import storage

    storage._filesystem.cache_clear()
    s3fs.S3FileSystem.clear_instance_cache()


def get(s3: S3Server, key: str) -> bytes:
    """Return an object's bytes as boto3 reads them."""
    return bytes(s3.client().get_object(Bucket=BUCKET, Key=key)["Body"].read())


@pytest.fixture(scope="module")
def fused(s3: S3Server, clean_0052: Path, local_fused: Path) -> dict[str, Path]:
    """Frames 0-9 of drive 0052 fused locally, and from s3://fleet/in/ into s3://fleet/out/."""
    # The same file name as the local input: the run record names it.
    s3.client().upload_file(str(clean_0052), BUCKET, f"in/{clean_0052.name}")
    url = f"s3://fleet/in/{clean_0052.name}"
    code, _, err = run(["fuse", url, "-o", "s3://fleet/out/d52_fused.mcap", "--quiet"])
    assert code == 0, err
    return {"input": clean_0052, "local": local_fused}


def test_fuse_from_and_to_s3_is_the_local_run_byte_for_byte(
    s3: S3Server, fused: dict[str, Path]
) -> None:
    assert get(s3, "out/d52_fused.mcap") == fused["local"].read_bytes()
    # The upload went straight to its key: no temporary or partial object beside it.
    assert s3.keys(BUCKET, "out/") == ["out/d52_fused.mcap"]
    uploads = s3.client().list_multipart_uploads(Bucket=BUCKET).get("Uploads", [])
    assert uploads == []


def test_report_and_train_read_and_write_urls(
    s3: S3Server, fused: dict[str, Path], tmp_path: Path
) -> None:
    url = "s3://fleet/out/d52_fused.mcap"
    local_csv = tmp_path / "frames.csv"
    code, remote_json, _ = run(["report", url, "--json", "--csv", "s3://fleet/out/frames.csv"])
    assert code == 0
    code, local_json, _ = run(["report", str(fused["local"]), "--json", "--csv", str(local_csv)])
    assert code == 0
    assert json.loads(remote_json) == json.loads(local_json)
    assert get(s3, "out/frames.csv") == local_csv.read_bytes()
    # train: the same fused file from the bucket and from the disk give the same model.
    local_model = tmp_path / "model.json"
    local_in = tmp_path / "d52_fused.mcap"  # the same name: the model records it
    local_in.write_bytes(fused["local"].read_bytes())
    assert run(["train", str(local_in), "-o", str(local_model), "--quiet"])[0] == 0
    assert run(["train", url, "-o", "s3://fleet/out/model.json", "--quiet"])[0] == 0
    assert get(s3, "out/model.json") == local_model.read_bytes()


def test_https_reads_by_range_requests(fused: dict[str, Path], tmp_path: Path) -> None:
    """Plain http:// here (no certificate to make): fsspec's HTTP file system is the one
    of https://; the server counts what it sends."""
    server = RangeServer(fused["local"].parent)
    try:
        url = server.url(fused["local"].name)
        code, listed, _ = run(["fuse", url, "--list"])
        assert code == 0
        assert listed == run(["fuse", str(fused["local"]), "--list"])[1]
        # The channels come from the footer and summary: a few range requests, a small
        # part of the file (24 MB), not the file.
        assert 0 < server.ranges <= 8
        assert server.sent < 2 * 4 * 1024 * 1024 < fused["local"].stat().st_size
        code, remote, _ = run(["report", url, "--json"])
        assert code == 0 and remote == run(["report", str(fused["local"]), "--json"])[1]
        code, _, err = run(["fuse", str(fused["input"]), "-o", server.url("out.mcap")])
        assert code == 2 and "read-only" in err
        assert not (fused["local"].parent / "out.mcap").exists()
    finally:
        server.close()


@pytest.fixture
def fresh() -> Iterator[None]:
    """File systems made from this test's environment, and forgotten after it."""
    fresh_filesystems()
    yield
    fresh_filesystems()


def one_error_line(argv: list[str], *expected: str, within_s: float = 20) -> None:
    """Check that the command fails with exit 2, quickly, with one error line naming
    every `expected` text."""
    start = time.monotonic()
    code, _, err = run(argv)
    elapsed = time.monotonic() - start
    lines = err.strip().splitlines()
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith("mcapfuse: error: "), err
    for text in expected:
        assert text in lines[0]
    assert elapsed < within_s, f"{elapsed:.1f} s: {lines[0]}"


def test_missing_key_and_bucket_are_one_line(
    s3: S3Server, clean_0052: Path, tmp_path: Path, fresh: None
) -> None:
    out = tmp_path / "x.mcap"
    one_error_line(["fuse", "s3://fleet/in/nope.mcap", "-o", str(out)], "s3://fleet/in/nope.mcap")
    one_error_line(["fuse", "s3://nobucket/d.mcap", "-o", str(out)], "s3://nobucket/d.mcap")
    one_error_line(
        ["fuse", str(clean_0052), "-o", "s3://nobucket/out/x.mcap"], "nobucket", "does not exist"
    )
    one_error_line(["report", "s3://fleet/in/nope.mcap"], "s3://fleet/in/nope.mcap")
    assert not out.exists()
    assert s3.keys("fleet", "out/x") == []


def test_unreachable_endpoint_fails_quickly(
    s3: S3Server, tmp_path: Path, fresh: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    from storage_servers import free_port

    monkeypatch.setenv("AWS_ENDPOINT_URL", f"http://127.0.0.1:{free_port()}")  # no one there
    url = "s3://fleet/in/clean.mcap"
    one_error_line(["fuse", url, "-o", str(tmp_path / "x.mcap")], url, "connect", within_s=15)
    assert list(tmp_path.iterdir()) == []


def test_denied_credentials_are_one_line(
    tmp_path: Path, fresh: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    with S3Server(tmp_path / "moto.log", enforce_auth=True) as strict:
        monkeypatch.setenv("AWS_ENDPOINT_URL", strict.endpoint)
        url = "s3://fleet/in/d52.mcap"
        one_error_line(["fuse", url, "-o", str(tmp_path / "x.mcap")], url)
        one_error_line(["fleet", "report", "s3://fleet/out"], "s3://fleet/out")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["moto.log"]


# A child that fuses into the bucket, with S3's smallest part so the output goes up in
# parts, and says when the first part is up; then it waits, to be killed mid-upload.
KILLED_CHILD = textwrap.dedent(
    """
    import sys, time
    import s3fs.core
    import mcapfuse.storage
    from mcapfuse.cli import main

    mcapfuse.storage.UPLOAD_BLOCK = 5 * 2**20
    upload = s3fs.core.S3File._upload_chunk

    def first_part_then_wait(self, final=False):
        done = upload(self, final)
        if self.mpu and not final:
            print("part", flush=True)
            time.sleep(600)
        return done

    s3fs.core.S3File._upload_chunk = first_part_then_wait
    sys.exit(main(sys.argv[1:]))
    """
)


def test_killed_mid_upload_leaves_no_object(s3: S3Server, clean_0052: Path) -> None:
    key = "out/killed.mcap"
    argv = ["fuse", str(clean_0052), "-o", f"s3://fleet/{key}", "--workers", "1"]
    child = subprocess.Popen(
        [sys.executable, "-c", KILLED_CHILD, *argv],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    try:
        assert child.stdout is not None
        assert child.stdout.readline().strip() == b"part"  # the pass is done, parts going up
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait()
    uploads = s3.client().list_multipart_uploads(Bucket=BUCKET).get("Uploads", [])
    assert [u["Key"] for u in uploads] == [key]  # it was killed in the middle of one
    assert s3.keys(BUCKET, key) == []
    for u in uploads:  # what a bucket's lifecycle rule would do
        s3.client().abort_multipart_upload(Bucket=BUCKET, Key=u["Key"], UploadId=u["UploadId"])


def test_a_failed_upload_is_aborted(s3: S3Server, monkeypatch: pytest.MonkeyPatch) -> None:
    """An upload that fails after its first part leaves no object and no parts."""
    import gc
    import shutil

    from mcapfuse import storage
    from mcapfuse.atomic import write_atomic
    from mcapfuse.errors import StorageError

    def two_parts_then_fail(src: io.BufferedIOBase, dst: io.BufferedIOBase, n: int = 0) -> None:
        dst.write(src.read(2 * storage.UPLOAD_BLOCK))  # the first part goes up
        raise OSError("the disk went away")

    monkeypatch.setattr(shutil, "copyfileobj", two_parts_then_fail)
    key = "out/failed.bin"
    with pytest.raises(StorageError, match=f"s3://fleet/{key}.*the disk went away"):
        write_atomic(location(f"s3://fleet/{key}"), b"x" * (3 * storage.UPLOAD_BLOCK))
    gc.collect()  # an fsspec file closed by the collector must upload nothing either
    assert s3.keys(BUCKET, key) == []
    assert s3.client().list_multipart_uploads(Bucket=BUCKET).get("Uploads", []) == []


def test_local_runs_do_not_import_the_storage_libraries(clean_0052: Path) -> None:
    code = (
        "import sys; from mcapfuse.cli import main; main(['fuse', sys.argv[1], '--list']); "
        "print(sorted(m for m in ('fsspec', 's3fs', 'aiohttp', 'botocore') if m in sys.modules))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code, str(clean_0052)],
        capture_output=True,
        text=True,
        check=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    assert out.stdout.strip().splitlines()[-1] == "[]"


def test_a_scheme_without_its_library_names_the_extra(tmp_path: Path) -> None:
    """In a process where gcsfs and adlfs cannot be imported, as without the extras."""
    argvs = [["fuse", url, "-o", str(tmp_path / "x.mcap")] for url in ("gs://b/d", "az://b/d")]
    runs = run_in_child(argvs, hidden=("gcsfs", "adlfs"))
    for extra, child in zip(("gcs", "azure"), runs, strict=True):
        lines = child.stderr.strip().splitlines()
        assert child.code == 2, child.stderr
        assert len(lines) == 1 and lines[0].startswith("mcapfuse: error: "), child.stderr
        assert f"pip install 'mcapfuse[{extra}]'" in lines[0]
    assert list(tmp_path.iterdir()) == []


def test_urls_keep_their_slashes_and_name_like_paths() -> None:
    url = location("s3://fleet/in/d52.mcap")
    assert isinstance(url, Url) and str(url) == "s3://fleet/in/d52.mcap"  # not s3:/fleet/...
    assert (url.name, url.stem, url.suffix) == ("d52.mcap", "d52", ".mcap")
    assert str(url.parent) == "s3://fleet/in" and str(url.parent.parent) == "s3://fleet"
    assert url.parent.parent.parent == url.parent.parent  # a bucket is its own parent
    assert str(location("s3://fleet/out/") / "a.mcap") == "s3://fleet/out/a.mcap"
    assert str(url.with_name("x.json")) == "s3://fleet/in/x.json"
    assert url.parts == ("s3://fleet", "in", "d52.mcap")
    assert location("GS://b/k") == Url("gs://b/k")
    assert location("out/s3:/x.mcap") == Path("out/s3:/x.mcap")  # no scheme: a path
