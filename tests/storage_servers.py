"""Servers the storage tests read and write through: moto's S3 server as its own
process, and a small HTTP file server that answers range requests.

`S3Server` runs `python -m moto.server` on 127.0.0.1 (a free port) and gives the
environment a client needs (AWS_ENDPOINT_URL and test credentials, as botocore reads
them). `RangeServer` serves a folder over plain http:// (the https:// path of fsspec,
without a certificate): HEAD gives the size, GET honours `Range: bytes=a-b` with 206,
and every request's bytes are counted, so a test can tell how much a reader fetched.
"""

from __future__ import annotations

import os
import re
import socket
import subprocess
import sys
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from types import TracebackType
from typing import Any

__all__ = ["RangeServer", "S3Server", "free_port"]

CREDENTIALS = {
    "AWS_ACCESS_KEY_ID": "testing",
    "AWS_SECRET_ACCESS_KEY": "testing",
    "AWS_DEFAULT_REGION": "us-east-1",
}


def free_port() -> int:
    """Return a TCP port of 127.0.0.1 no one listens on (now)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class S3Server:
    """moto's S3 server as a child process; `env` is what a client's environment needs.

    With `enforce_auth`, every request is checked against moto's IAM (which knows no
    user): the test credentials are denied.
    """

    def __init__(self, log: Path, *, enforce_auth: bool = False) -> None:
        self.port = free_port()
        self.endpoint = f"http://127.0.0.1:{self.port}"
        self.env = {**CREDENTIALS, "AWS_ENDPOINT_URL": self.endpoint}
        child_env = {**os.environ, **self.env}
        if enforce_auth:
            child_env["INITIAL_NO_AUTH_ACTION_COUNT"] = "0"
        self._log = log.open("wb")
        self.process = subprocess.Popen(
            [sys.executable, "-m", "moto.server", "-H", "127.0.0.1", "-p", str(self.port)],
            stdout=self._log,
            stderr=self._log,
            env=child_env,
        )
        deadline = time.monotonic() + 60
        while True:
            try:
                socket.create_connection(("127.0.0.1", self.port), timeout=1).close()
                break
            except OSError:
                if self.process.poll() is not None or time.monotonic() > deadline:
                    self.close()
                    raise RuntimeError(f"moto's S3 server did not start; see {log}") from None
                time.sleep(0.1)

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

    def close(self) -> None:
        """Stop the server."""
        self.process.terminate()
        try:
            self.process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
        self._log.close()

    def __enter__(self) -> S3Server:
        return self

    def __exit__(
        self, t: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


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
