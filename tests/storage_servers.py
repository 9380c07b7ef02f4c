"""Servers the storage tests read and write through: emulators of S3, GCS and Azure
Blob Storage, each its own process, and a small HTTP file server that answers range
requests.

`S3Server` runs `python -m moto.server` on 127.0.0.1 (a free port) and gives the
environment a client needs (AWS_ENDPOINT_URL and test credentials, as botocore reads
them). `GcsServer` runs gcp-storage-emulator (GCS's JSON API, in memory; gcsfs finds it
by STORAGE_EMULATOR_HOST); `AzuriteServer` runs Azurite's blob service (Node.js, in
memory, npm's package under tools/azurite; adlfs finds it by
AZURE_STORAGE_CONNECTION_STRING with the emulator's well-known account). Each has
`keys` and `get` to see what is in a bucket without mcapfuse: GCS's JSON API by
urllib, Azure's SDK. `RangeServer` serves a folder over plain http:// (the https:// path of fsspec,
without a certificate): HEAD gives the size, GET honours `Range: bytes=a-b` with 206,
and every request's bytes are counted, so a test can tell how much a reader fetched.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import socket
import subprocess
import sys
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from types import TracebackType
from typing import Any, Self
from urllib.parse import quote
from urllib.request import urlopen

__all__ = ["AZURITE", "AzuriteServer", "GcsServer", "RangeServer", "S3Server", "free_port"]

CREDENTIALS = {
    "AWS_ACCESS_KEY_ID": "testing",
    "AWS_SECRET_ACCESS_KEY": "testing",
    "AWS_DEFAULT_REGION": "us-east-1",
}


# Azurite's blob service, as `npm ci --prefix tools/azurite` installs it (.ci/run).
AZURITE = Path(__file__).resolve().parents[1] / "tools" / "azurite" / "node_modules" / ".bin"
# The account and key every Azure Storage emulator takes (published by Microsoft).
AZURE_ACCOUNT = "devstoreaccount1"
AZURE_KEY = (
    "Eby8vdM02xNOcqFlqUwJPLlmEtlCDXJ1OUzFT50uSRZ6IFsuFq2UVErCz4I6tq/K1SZFPTOtr/KBHBeksoGMGw=="
)


def free_port() -> int:
    """Return a TCP port of 127.0.0.1 no one listens on (now)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class ServerProcess:
    """The server `name` run as a child process (`argv`) on 127.0.0.1:`port`, its output
    in `log`, in the log's folder; up once it accepts a connection (within 60 s, else
    RuntimeError)."""

    def __init__(
        self, name: str, argv: list[str], port: int, log: Path, env: dict[str, str]
    ) -> None:
        self.port = port
        self._log = log.open("wb")
        self.process = subprocess.Popen(
            argv, stdout=self._log, stderr=self._log, env=env, cwd=log.parent
        )
        deadline = time.monotonic() + 60
        while True:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                if self.process.poll() is not None or time.monotonic() > deadline:
                    self.close()
                    raise RuntimeError(f"{name} did not start; see {log}") from None
                time.sleep(0.1)

    def close(self) -> None:
        """Stop the server."""
        self.process.terminate()
        try:
            self.process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
        self._log.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, t: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


class S3Server(ServerProcess):
    """moto's S3 server as a child process; `env` is what a client's environment needs.

    With `enforce_auth`, every request is checked against moto's IAM (which knows no
    user): the test credentials are denied.
    """

    def __init__(self, log: Path, *, enforce_auth: bool = False) -> None:
        port = free_port()
        self.endpoint = f"http://127.0.0.1:{port}"
        self.env = {**CREDENTIALS, "AWS_ENDPOINT_URL": self.endpoint}
        child_env = {**os.environ, **self.env}
        if enforce_auth:
            child_env["INITIAL_NO_AUTH_ACTION_COUNT"] = "0"
        argv = [sys.executable, "-m", "moto.server", "-H", "127.0.0.1", "-p", str(port)]
        super().__init__("moto's S3 server", argv, port, log, child_env)

    def client(self) -> Any:
        """Return a boto3 S3 client of this server (to make buckets, list what is there)."""
        import boto3

        return boto3.client(
            "s3",
            endpoint_url=self.endpoint,
            aws_access_key_id=CREDENTIALS["AWS_ACCESS_KEY_ID"],
            aws_secret_access_key=CREDENTIALS["AWS_SECRET_ACCESS_KEY"],
            region_name=CREDENTIALS["AWS_DEFAULT_REGION"],
        )

    def keys(self, bucket: str, prefix: str = "") -> list[str]:
        """Return the keys of the objects in `bucket` below `prefix`, sorted."""
        pages = (
            self.client().get_paginator("list_objects_v2").paginate(Bucket=bucket, Prefix=prefix)
        )
        return sorted(o["Key"] for page in pages for o in page.get("Contents", []))


class GcsServer(ServerProcess):
    """gcp-storage-emulator as a child process, in memory, with the bucket `bucket`;
    `env` points gcsfs (and google-cloud-storage) at it."""

    def __init__(self, log: Path, bucket: str) -> None:
        port = free_port()
        self.endpoint = f"http://127.0.0.1:{port}"
        self.env = {"STORAGE_EMULATOR_HOST": self.endpoint}
        argv = [sys.executable, "-m", "gcp_storage_emulator", "start", "--in-memory"]
        argv += ["--host", "127.0.0.1", "--port", str(port), "--default-bucket", bucket]
        super().__init__("gcp-storage-emulator", argv, port, log, dict(os.environ))

    def keys(self, bucket: str, prefix: str = "") -> list[str]:
        """Return the names of the objects in `bucket` below `prefix`, sorted (JSON API)."""
        names: list[str] = []
        token = ""
        while True:
            query = f"prefix={quote(prefix, safe='')}&pageToken={quote(token, safe='')}"
            with urlopen(f"{self.endpoint}/storage/v1/b/{bucket}/o?{query}") as r:
                page = json.load(r)
            names += [item["name"] for item in page.get("items", [])]
            token = page.get("nextPageToken", "")
            if not token:
                return sorted(names)

    def get(self, bucket: str, key: str) -> bytes:
        """Return an object's bytes (JSON API, alt=media)."""
        url = f"{self.endpoint}/download/storage/v1/b/{bucket}/o/{quote(key, safe='')}?alt=media"
        with urlopen(url) as r:
            return bytes(r.read())

    def put(self, bucket: str, key: str, path: Path) -> None:
        """Upload a local file to `key` (JSON API, a media upload)."""
        url = f"{self.endpoint}/upload/storage/v1/b/{bucket}/o?uploadType=media&name={quote(key)}"
        with urlopen(url, data=path.read_bytes()) as r:
            r.read()


class AzuriteServer(ServerProcess):
    """Azurite's blob service as a child process, in memory (no telemetry), with the
    container `container`; `env` is the connection string adlfs (and the SDK) read."""

    def __init__(self, log: Path, container: str) -> None:
        port = free_port()
        node = shutil.which("node")
        if node is None:
            raise FileNotFoundError("node")
        self.env = {
            "AZURE_STORAGE_CONNECTION_STRING": (
                f"DefaultEndpointsProtocol=http;AccountName={AZURE_ACCOUNT};"
                f"AccountKey={AZURE_KEY};BlobEndpoint=http://127.0.0.1:{port}/{AZURE_ACCOUNT};"
            )
        }
        argv = [node, str(AZURITE / "azurite-blob"), "--blobHost", "127.0.0.1"]
        argv += ["--blobPort", str(port), "--inMemoryPersistence", "--disableTelemetry"]
        # The SDK of PyPI may speak an API version newer than this Azurite knows.
        argv += ["--skipApiVersionCheck", "--silent"]
        super().__init__("Azurite", argv, port, log, dict(os.environ))
        self.service().create_container(container)

    def service(self) -> Any:
        """Return a client of the blob service (azure-storage-blob, not adlfs)."""
        from azure.storage.blob import BlobServiceClient

        return BlobServiceClient.from_connection_string(self.env["AZURE_STORAGE_CONNECTION_STRING"])

    def keys(self, container: str, prefix: str = "") -> list[str]:
        """Return the names of the blobs in `container` below `prefix`, sorted."""
        blobs = self.service().get_container_client(container).list_blobs(prefix)
        return sorted(b.name for b in blobs)

    def get(self, container: str, key: str) -> bytes:
        """Return a blob's bytes."""
        blob = self.service().get_blob_client(container, key)
        return bytes(blob.download_blob().readall())

    def put(self, container: str, key: str, path: Path) -> None:
        """Upload a local file to the blob `key`."""
        with path.open("rb") as f:
            self.service().get_blob_client(container, key).upload_blob(f, overwrite=True)


class RangeServer:
    """Serve the files of `root` over http://127.0.0.1 with range requests, in a thread;
    `sent` counts the body bytes sent, `ranges` the range requests answered."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.sent = 0
        self.ranges = 0
        self._lock = threading.Lock()
        server = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, format: str, *args: Any) -> None:
                """Keep the test output clean."""

            def do_HEAD(self) -> None:
                self._answer(body=False)

            def do_GET(self) -> None:
                self._answer(body=True)

            def _answer(self, *, body: bool) -> None:
                path = server.root / self.path.lstrip("/").split("?", 1)[0]
                if not path.is_file():
                    self.send_error(404)
                    return
                size = path.stat().st_size
                start, end = 0, size - 1
                match = re.fullmatch(r"bytes=(\d*)-(\d*)", self.headers.get("Range", ""))
                if match and (match.group(1) or match.group(2)):
                    if match.group(1):
                        start = int(match.group(1))
                        end = min(int(match.group(2) or size - 1), size - 1)
                    else:  # bytes=-N: the last N bytes
                        start = max(0, size - int(match.group(2)))
                    self.send_response(206)
                    self.send_header("Content-Range", f"bytes {start}-{end}/{size}")
                    with server._lock:
                        server.ranges += 1
                else:
                    self.send_response(200)
                self.send_header("Accept-Ranges", "bytes")
                self.send_header("Content-Length", str(end - start + 1))
                self.send_header("ETag", f'"{size}-{path.stat().st_mtime_ns}"')
                self.end_headers()
                if body:
                    with path.open("rb") as f:
                        f.seek(start)
                        data = f.read(end - start + 1)
                    self.wfile.write(data)
                    with server._lock:
                        server.sent += len(data)

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.base = f"http://127.0.0.1:{self.httpd.server_address[1]}"
        self._thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)
        self._thread.start()

    def url(self, name: str) -> str:
        """Return the URL of the file `name` of the root."""
        return f"{self.base}/{name}"

    def close(self) -> None:
        """Stop serving."""
        self.httpd.shutdown()
        self.httpd.server_close()
