"""Local paths and object-storage URLs alike: s3://, gs://, az://, https:// (read-only).

A recording, an output, a model or a fleet's folder is a `Location`: a `pathlib.Path`,
or a `Url` for anything with a scheme (`location` tells them apart; a URL never goes
through Path, which would fold its `//`). A Url has the few pure parts of Path the
commands use (name, stem, suffix, parent, parts, `/`, with_name) and the file system
calls they make (exists, is_file, is_dir, stat, open, read_bytes, read_text, glob,
unlink, resolve, mkdir), so a command takes either; the module functions (`open_read`,
`Upload`, `exists`, `stat`, `listing`, `join`, `check_folder`) say the same for both.

Object storage goes through fsspec and the library of each scheme (s3fs, gcsfs, adlfs;
the extras `mcapfuse[s3]`, `[gcs]`, `[azure]`, `[cloud]`), imported only when a URL is
used, so local runs do not pay their import. Credentials and endpoints come from the
environment as those libraries read it (AWS_ENDPOINT_URL, AWS_ACCESS_KEY_ID, ...,
GOOGLE_APPLICATION_CREDENTIALS, STORAGE_EMULATOR_HOST, AZURE_STORAGE_CONNECTION_STRING).
Connections time out after CONNECT_TIMEOUT_S and requests are tried ATTEMPTS times, not
for minutes: a wrong endpoint or a denied key is one `StorageError` line naming the URL,
quickly.

Reads stream: a file is read through a read-ahead cache of READ_BLOCK bytes, one range
request at a time (the MCAP reader seeks to the footer and summary, then reads chunk
by chunk), so memory stays bounded whatever the object's size. Writes are uploaded
whole: `Upload` writes to an unnamed local temporary file, then streams it to the key
(one PUT, or a multipart upload completed at the end); an object store makes a key
visible only once its upload completes, so a reader never sees half a file, and an
upload that fails is aborted (a killed process leaves at most an incomplete multipart
upload, which is no object).
"""

from __future__ import annotations

import contextlib
import datetime as dt
import fnmatch
import functools
import logging
import os
import posixpath
import re
import shutil
import tempfile
from abc import ABC, abstractmethod
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO, Any, BinaryIO, NamedTuple, TypeAlias, overload

from .errors import StorageError, UsageError

__all__ = [
    "CONNECT_TIMEOUT_S",
    "READ_BLOCK",
    "Location",
    "StagedFile",
    "Stat",
    "Upload",
    "Url",
    "check_folder",
    "exists",
    "expand",
    "is_url",
    "join",
    "listing",
    "location",
    "open_read",
    "stat",
]

# Seconds to wait for a connection, and for a response, before a request fails.
CONNECT_TIMEOUT_S = 5
READ_TIMEOUT_S = 60
# Attempts a request gets (the storage library's own retries included): a transient
# failure is retried, an unreachable endpoint fails within seconds.
ATTEMPTS = 2
# Bytes a read fetches ahead (one range request each): bounds a reader's memory.
READ_BLOCK = 4 * 1024 * 1024
# Bytes of an upload held in memory before they go out as one part (S3's minimum
# part is 5 MiB; 10,000 parts of 8 MiB: outputs up to 78 GiB): bounds a writer's memory.
UPLOAD_BLOCK = 8 * 1024 * 1024
# Bytes copied at a time from the temporary file into the upload's buffer.
COPY_BLOCK = 1024 * 1024
# Schemes served over HTTP: read-only (no listing, no writes).
READ_ONLY = frozenset({"http", "https"})
# The variable that points gcsfs (and google-cloud-storage) at a GCS emulator.
GCS_EMULATOR = "STORAGE_EMULATOR_HOST"
# The extra that installs each scheme's library.
EXTRAS = {"s3": "s3", "s3a": "s3", "gs": "gcs", "gcs": "gcs", "az": "azure", "abfs": "azure"}

_SCHEME = re.compile(r"^([A-Za-z][A-Za-z0-9+.-]*)://")


def is_url(text: object) -> bool:
    """Return whether `text` is a URL (has a scheme://), not a local path."""
    return isinstance(text, Url) or (isinstance(text, str) and _SCHEME.match(text) is not None)


def location(value: str | Path | Url) -> Location:
    """Return the Location a user's argument names: a Url for a URL, else a Path."""
    if isinstance(value, Url | Path):
        return value
    return Url.parse(value) if is_url(value) else Path(value)


class Stat(NamedTuple):
    """What identifies a file's bytes: size (bytes), change time (ns since the epoch;
    0 when the store gives none) and, for an object, its ETag ('' for a local file)."""

    size: int
    mtime_ns: int
    etag: str


@dataclass(frozen=True, order=True)
class Url:
    """A file or folder in object storage, `scheme://bucket/key`, without a trailing /."""

    url: str

    @classmethod
    def parse(cls, text: str) -> Url:
        """Return the Url of `text` (scheme://...); UsageError when it names no bucket."""
        match = _SCHEME.match(text)
        if match is None:
            raise UsageError(f"{text} is not a URL; expected scheme://bucket/key")
        rest = text[match.end() :].strip("/")
        if not rest:
            raise UsageError(f"{text} names no bucket; expected {match.group(1)}://bucket/key")
        return cls(f"{match.group(1).lower()}://{rest}")

    def __str__(self) -> str:
        return self.url

    @property
    def scheme(self) -> str:
        """Return the scheme: s3, gs, az, https..."""
        return self.url.split("://", 1)[0]

    @property
    def key(self) -> str:
        """Return what follows the scheme: bucket/key (host/path for HTTP)."""
        return self.url.split("://", 1)[1]

    @property
    def parts(self) -> tuple[str, ...]:
        """Return scheme://bucket, then each name of the key."""
        bucket, *names = self.key.split("/")
        return (f"{self.scheme}://{bucket}", *names)

    @property
    def name(self) -> str:
        """Return the last name of the key ('' for a bucket)."""
        return "" if "/" not in self.key else self.key.rsplit("/", 1)[1]

    @property
    def suffix(self) -> str:
        """Return the name's extension with its dot, as Path.suffix."""
        return posixpath.splitext(self.name)[1]

    @property
    def stem(self) -> str:
        """Return the name without its extension, as Path.stem."""
        return posixpath.splitext(self.name)[0]

    @property
    def parent(self) -> Url:
        """Return the folder the key is in (a bucket is its own parent)."""
        return Url(self.url.rsplit("/", 1)[0]) if "/" in self.key else self

    def __truediv__(self, name: str) -> Url:
        return Url(f"{self.url}/{name.strip('/')}")

    def with_name(self, name: str) -> Url:
        """Return the Url of `name` in the same folder."""
        return self.parent / name

    def resolve(self) -> Url:
        """Return itself: a URL is absolute already."""
        return self

    # -- the file system calls of Path, through fsspec

    def exists(self) -> bool:
        """Return whether an object (or a folder of objects) is at the URL."""
        return exists(self)

    def is_file(self) -> bool:
        """Return whether an object is at the URL."""
        if self.scheme in READ_ONLY:
            return exists(self)
        with _failing(self, "reach"):
            return bool(_fs(self).isfile(_fs_path(self)))

    def is_dir(self) -> bool:
        """Return whether the URL is a bucket or holds objects below it (an http(s)://
        URL names a file: fsspec would fetch and parse the whole body to tell)."""
        if self.scheme in READ_ONLY:
            return False
        with _failing(self, "reach"):
            return bool(_fs(self).isdir(_fs_path(self)))

    def stat(self) -> Stat:
        """Return the object's size, change time and ETag."""
        return stat(self)

    def open(self, mode: str = "rb") -> BinaryIO:
        """Open the object for reading (`open_read`); only "rb" is allowed."""
        if mode != "rb":
            raise UsageError(f"{self}: URLs are opened for reading only (writes go by Upload)")
        return open_read(self)

    def read_bytes(self) -> bytes:
        """Return the whole object's bytes (for small files: models, reports)."""
        with open_read(self) as f:
            return f.read()

    def read_text(self, encoding: str = "utf-8") -> str:
        """Return the whole object decoded."""
        return self.read_bytes().decode(encoding)

    def glob(self, pattern: str) -> list[Url]:
        """Return the objects directly in this folder whose names match `pattern`."""
        return [u for u in listing(self) if u.parent == self and fnmatch.fnmatch(u.name, pattern)]

    def unlink(self, missing_ok: bool = False) -> None:
        """Delete the object (a missing one is an error unless `missing_ok`)."""
        if missing_ok and not exists(self):
            return
        with _failing(self, "delete"):
            _fs(self).rm_file(_fs_path(self))

    def mkdir(self, parents: bool = False, exist_ok: bool = False) -> None:
        """Check the bucket exists: an object store makes folders as keys are written."""
        check_folder(self)


Location: TypeAlias = Path | Url


# ------------------------------------------------------------------ the functions


def join(folder: Location, name: str) -> Location:
    """Return the file `name` in `folder`."""
    return folder / name


def exists(loc: Location) -> bool:
    """Return whether a file or folder (an object, or objects below a prefix) is there."""
    if isinstance(loc, Path):
        return loc.exists()
    if loc.scheme in READ_ONLY:  # fsspec's exists GETs the whole body: ask for its head
        try:
            stat(loc)
        except StorageError as err:
            if isinstance(err.__cause__, FileNotFoundError):
                return False
            raise
        return True
    with _failing(loc, "reach"):
        return bool(_fs(loc).exists(_fs_path(loc)))


def stat(loc: Location) -> Stat:
    """Return a file's size, change time and ETag; StorageError when there is none."""
    if isinstance(loc, Path):
        st = loc.stat()
        return Stat(st.st_size, st.st_mtime_ns, "")
    with _failing(loc, "read"):
        info = _fs(loc).info(_fs_path(loc))
    etag = next((str(info[k]) for k in ("ETag", "etag", "md5Hash") if info.get(k)), "")
    mtime = next(
        (info[k] for k in ("LastModified", "last_modified", "mtime", "updated") if info.get(k)),
        None,
    )
    return Stat(int(info.get("size") or 0), _ns(mtime), etag.strip('"'))


@overload
def listing(folder: Path) -> list[Path]: ...
@overload
def listing(folder: Url) -> list[Url]: ...
def listing(folder: Location) -> list[Path] | list[Url]:
    """Return every file below `folder` (recursively), sorted; hidden ones included."""
    if isinstance(folder, Path):
        return [p for p in sorted(folder.rglob("*")) if p.is_file()]
    if folder.scheme in READ_ONLY:
        raise UsageError(f"{folder}: an {folder.scheme}:// URL names one file; it cannot be listed")
    with _failing(folder, "list"):
        keys = _fs(folder).find(_fs_path(folder))
    return [Url(f"{folder.scheme}://{k.strip('/')}") for k in sorted(keys)]


def expand(pattern: Url) -> list[Url]:
    """Return the objects a glob pattern (*, ?, [...], ** across folders) matches, sorted."""
    if pattern.scheme in READ_ONLY:
        raise UsageError(f"{pattern}: {pattern.scheme}:// URLs cannot be matched; name a file")
    with _failing(pattern, "list"):
        keys = _fs(pattern).glob(_fs_path(pattern))
    return [Url(f"{pattern.scheme}://{k.strip('/')}") for k in sorted(keys)]


def check_folder(folder: Location) -> None:
    """Refuse a folder outputs cannot go to: a local one that does not exist, a bucket
    that does not exist or cannot be reached, an http(s):// URL (read-only)."""
    if isinstance(folder, Path):
        if not folder.is_dir():
            raise UsageError(f"output folder {folder} does not exist")
        return
    if folder.scheme in READ_ONLY:
        raise UsageError(f"{folder}: {folder.scheme}:// is read-only; write to a bucket")
    bucket = Url(folder.parts[0])
    with _failing(folder, "reach"):
        found = _fs(bucket).exists(_fs_path(bucket))
    if not found:
        raise StorageError(f"{folder}: bucket {bucket} does not exist (or is not visible)")


def open_read(loc: Location, *, block_size: int = READ_BLOCK) -> BinaryIO:
    """Open a file for reading, seekable; an object is read by range requests through a
    read-ahead cache of `block_size` bytes (a read fetches what it asks for and that
    much more). StorageError (missing, denied, unreachable)."""
    if isinstance(loc, Path):
        try:
            return loc.open("rb")
        except OSError as err:
            raise StorageError(f"cannot read {loc}: {err.strerror}") from err
    with _failing(loc, "read"):
        f = _fs(loc).open(_fs_path(loc), "rb", block_size=block_size, cache_type="readahead")
    return _Reading(f, loc)  # type: ignore[return-value]


class StagedFile(ABC):
    """A file written where no reader sees it, that becomes its target on `commit`:
    `file` to write, `commit`, `abort`; as a context manager committed when its block
    ends normally, aborted when it raises (Upload here, mcapfuse.atomic.AtomicFile)."""

    file: BinaryIO

    @abstractmethod
    def commit(self) -> None:
        """Make the file its target's; abort on any failure."""

    @abstractmethod
    def abort(self) -> None:
        """Drop what was written; the target is left as it was."""

    def __enter__(self) -> BinaryIO:
        return self.file

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is None:
            self.commit()
        else:
            self.abort()


class Upload(StagedFile):
    """A file written locally and uploaded to `url` by `commit` (see the module's doc)."""

    def __init__(self, url: Url) -> None:
        if url.scheme in READ_ONLY:
            raise UsageError(f"{url}: {url.scheme}:// is read-only; write to a bucket")
        self.path = url
        # Unnamed (unlinked already): nothing is left on the local disk either.
        self.file: BinaryIO = tempfile.TemporaryFile(prefix="mcapfuse-upload-")  # noqa: SIM115

    def commit(self) -> None:
        """Upload the file to the key (visible only when complete); abort on any failure."""
        try:
            self.file.flush()
            self.file.seek(0)
            with _failing(self.path, "write"):
                out = _fs(self.path).open(_fs_path(self.path), "wb", block_size=UPLOAD_BLOCK)
                try:
                    shutil.copyfileobj(self.file, out, COPY_BLOCK)
                except BaseException:
                    # Abort a multipart (resumable) upload: no object, no parts kept. Should
                    # the abort fail too, the failure said is the upload's; the key has no
                    # object either way (parts left are a lifecycle rule's to remove).
                    with contextlib.suppress(Exception):
                        out.discard()
                    out.closed = True  # so that closing it (even by the GC) uploads nothing
                    raise
                out.close()  # the single PUT, or the multipart upload's completion
        finally:
            self.file.close()

    def abort(self) -> None:
        """Drop what was written: nothing was uploaded."""
        self.file.close()


# ------------------------------------------------------------------ fsspec


class _Reading:
    """An fsspec file whose reads raise StorageError naming the URL (not the store's
    own exception types), otherwise the file itself."""

    def __init__(self, f: IO[bytes], url: Url) -> None:
        self._f = f
        self._url = url

    def read(self, size: int = -1) -> bytes:
        with _failing(self._url, "read"):
            return self._f.read(size)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._f, name)

    def __enter__(self) -> _Reading:
        return self

    def __exit__(self, *exc: object) -> None:
        self._f.close()


def _fs_path(url: Url) -> str:
    """Return the path fsspec's file system of the URL takes (HTTP: the whole URL)."""
    return url.url if url.scheme in READ_ONLY else url.key


def _fs(url: Url) -> Any:
    """Return the (cached) fsspec file system of the URL's scheme."""
    return _filesystem(url.scheme)


@functools.cache
def _filesystem(scheme: str) -> Any:
    try:
        import fsspec

        if EXTRAS.get(scheme) == "gcs":
            fs = _gcs_filesystem()
        else:
            fs = fsspec.filesystem(scheme, **_options(scheme))
    except ImportError as err:
        extra = EXTRAS.get(scheme, "cloud")
        raise StorageError(
            f"{scheme}:// URLs need a storage library: pip install 'mcapfuse[{extra}]' ({err})"
        ) from err
    except ValueError as err:  # fsspec: an unknown protocol
        raise UsageError(f"{scheme}:// is not a storage scheme fsspec knows ({err})") from err
    if EXTRAS.get(scheme) == "s3":
        fs.retries = ATTEMPTS  # s3fs's own loop of retries, 5 by default
    if EXTRAS.get(scheme) == "azure":
        _bound_azure(fs)
    return fs


def _options(scheme: str) -> dict[str, Any]:
    """Return the timeouts and retries of a scheme's file system (the rest: environment)."""
    if EXTRAS.get(scheme) == "s3":
        return {
            "config_kwargs": {
                "connect_timeout": CONNECT_TIMEOUT_S,
                "read_timeout": READ_TIMEOUT_S,
                "retries": {"max_attempts": ATTEMPTS, "mode": "standard"},
            }
        }
    if EXTRAS.get(scheme) == "gcs":  # aiohttp, each request (None: no timeout at all)
        return {"requests_timeout": _aiohttp_timeout()}
    if scheme in READ_ONLY:
        return {"client_kwargs": {"timeout": _aiohttp_timeout()}}
    return {}


def _aiohttp_timeout() -> Any:
    """Return the connect and read timeouts as aiohttp takes them."""
    import aiohttp

    return aiohttp.ClientTimeout(connect=CONNECT_TIMEOUT_S, sock_read=READ_TIMEOUT_S)


def _gcs_filesystem() -> Any:
    """Return gcsfs's file system, its requests tried ATTEMPTS times (gcsfs's own are 6,
    about 30 s of backoff, fixed when its class is made), its logs kept off stderr (it
    logs each failure with its traceback; mcapfuse reports the failure in one line).

    At a GCS emulator (STORAGE_EMULATOR_HOST): with no credentials, as
    google-cloud-storage's client does there (gcsfs would look for Google's, up to
    asking a metadata server), and gcsfs's plain GCSFileSystem (its default, the one of
    zonal and hierarchical buckets, asks Google's control API what each bucket is, not
    the emulator)."""
    import gcsfs
    import gcsfs.core

    logging.getLogger("gcsfs").addHandler(logging.NullHandler())
    emulator = bool(os.environ.get(GCS_EMULATOR))
    cls = _bounded_retries(gcsfs.core.GCSFileSystem if emulator else gcsfs.GCSFileSystem)
    # One instance per scheme, cached by _filesystem, not by fsspec: forgetting it there
    # (cache_clear) makes the next one from the environment anew.
    options = {**_options("gs"), **({"token": "anon"} if emulator else {})}
    return cls(skip_instance_cache=True, **options)


def _bound_azure(fs: Any) -> None:
    """Give adlfs's client (and so every container and blob client it makes, which
    share its pipeline) ATTEMPTS tries a second apart and CONNECT_TIMEOUT_S to connect:
    the Azure SDK's own are 4 tries 15 s and more apart and 20 s, over a minute for an
    endpoint that does not answer, and adlfs passes no options to the client it makes."""
    config = fs.service_client._config
    policy = config.retry_policy  # the SDK's ExponentialRetry
    for kind in ("total", "connect", "read", "status"):
        setattr(policy, f"{kind}_retries", ATTEMPTS - 1)
    policy.initial_backoff, policy.random_jitter_range = 1, 0.5
    config.transport.connection_config.timeout = CONNECT_TIMEOUT_S
    config.transport.connection_config.read_timeout = READ_TIMEOUT_S


@functools.cache
def _bounded_retries(base: type) -> type:
    """Return a subclass of gcsfs's file system `base` whose requests are tried ATTEMPTS
    times."""
    from gcsfs.retry import retry_request

    request = retry_request(retries=ATTEMPTS)(base._request.__wrapped__)  # type: ignore[attr-defined]
    return type(base.__name__, (base,), {"_request": request})


@contextlib.contextmanager
def _failing(url: Url, what: str) -> Iterator[None]:
    """Turn what the storage library raises into one StorageError line naming `url`."""
    try:
        yield
    except (StorageError, UsageError):
        raise
    except FileNotFoundError as err:
        raise StorageError(f"{url} does not exist ({_reason(err)})") from err
    except PermissionError as err:
        raise StorageError(f"{url}: access denied ({_reason(err)})") from err
    except Exception as err:  # botocore, aiohttp, google, azure: each its own types
        raise StorageError(f"cannot {what} {url}: {_reason(err)}") from err


def _reason(err: BaseException) -> str:
    """Return an error's message on one line, without a long traceback of causes."""
    text = " ".join(str(err).split()) or type(err).__name__
    return text if len(text) <= 200 else text[:197] + "..."


def _ns(value: Any) -> int:
    """Return a store's change time (datetime, ISO text or epoch seconds) in ns; 0: none."""
    if isinstance(value, str):
        with contextlib.suppress(ValueError):
            value = dt.datetime.fromisoformat(value.replace("Z", "+00:00"))
    if isinstance(value, dt.datetime):
        if value.tzinfo is None:
            value = value.replace(tzinfo=dt.UTC)
        return int(value.timestamp() * 1e6) * 1000
    if isinstance(value, int | float):
        return int(value * 1e9)
    return 0
