"""Shared fixtures: where the real KITTI frames are, and small KITTI folders built from them."""

from __future__ import annotations

import contextlib
import importlib
import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType
from typing import NoReturn, TypeVar

import cv2
import numpy as np
import numpy.typing as npt
import pytest
from google.protobuf.message import Message
from mcap.reader import make_reader
from storage_servers import AZURITE, AzuriteServer, GcsServer, S3Server

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
KITTI = DATA / "kitti"
RAW_DATE = KITTI / "raw" / "2011_09_26"
DRIVE_0052 = RAW_DATE / "2011_09_26_drive_0052_sync"
DRIVE_0001 = RAW_DATE / "2011_09_26_drive_0001_sync"
ODOMETRY_00 = KITTI / "odometry" / "sequences" / "00"
RECORDINGS = DATA / "recordings"


# CI runs `.ci/run` with CI set: there a missing prerequisite is a failure, not a skip, so
# a test that did not run is never counted as passed. A developer without it skips.
IN_CI = os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no")


def missing(reason: str) -> NoReturn:
    """Skip the test, saying why; fail it instead when the environment variable CI is set."""
    if IN_CI:
        pytest.fail(f"{reason} (CI is set: a missing prerequisite fails the test)", pytrace=False)
    pytest.skip(reason)


def require_module(name: str, reason: str) -> ModuleType:
    """Import module `name`; skip (fail in CI) with `reason` when it is not installed."""
    try:
        return importlib.import_module(name)
    except ImportError:
        missing(reason)


def require(path: Path) -> Path:
    """Return `path`; skip (fail in CI), saying why, when the shared real data is absent."""
    if not path.exists():
        missing(f"real data not present: {path} (see shared/data/README.md)")
    return path


def _eight_bit(image: cv2.typing.MatLike | None, what: str) -> npt.NDArray[np.uint8]:
    """Return OpenCV's 8-bit image as a numpy array; fail naming `what` otherwise."""
    assert image is not None, f"OpenCV could not read {what}"
    array = np.asarray(image)
    assert array.dtype == np.uint8, f"{what}: a {array.dtype} image, expected 8 bits"
    return np.asarray(array, np.uint8)


def imread(path: Path, flags: int = cv2.IMREAD_COLOR) -> npt.NDArray[np.uint8]:
    """Read an 8-bit image file with OpenCV: (H, W, 3) BGR, or as `flags` say."""
    return _eight_bit(cv2.imread(str(path), flags), str(path))


def imdecode(data: bytes, flags: int = cv2.IMREAD_COLOR) -> npt.NDArray[np.uint8]:
    """Decode an 8-bit PNG or JPEG with OpenCV: (H, W, 3) BGR, or as `flags` say."""
    return _eight_bit(cv2.imdecode(np.frombuffer(data, np.uint8), flags), "the encoded image")


M = TypeVar("M", bound=Message)


def read_messages(path: Path, topic: str, cls: type[M]) -> list[tuple[int, M]]:
    """Return (log time, message) of each message on `topic`, in log-time order, as `cls`.

    Fails unless the channel's schema names `cls`'s message type.
    """
    out = []
    with path.open("rb") as f:
        for schema, _, m in make_reader(f).iter_messages(topics=[topic], log_time_order=True):
            name = schema.name if schema else "no schema"
            assert name == cls.DESCRIPTOR.full_name, f"{path}: {topic} carries {name}"
            out.append((m.log_time, cls.FromString(m.data)))
    return out


RAW_SENSORS = (("image_00", ".png"), ("image_02", ".png"), ("velodyne_points", ".bin"))


def copy_raw_drive(root: Path, frames: int = 4, sensors: tuple[str, ...] | None = None) -> Path:
    """Copy the first `frames` frames of drive 0052's `sensors` (default all) under `root`."""
    require(DRIVE_0052)
    date = root / "2011_09_26"
    drive = date / DRIVE_0052.name
    for f in RAW_DATE.glob("calib_*.txt"):
        date.mkdir(parents=True, exist_ok=True)
        shutil.copy(f, date / f.name)
    for sensor, ext in RAW_SENSORS:
        if sensors is not None and sensor not in sensors:
            continue
        (drive / sensor / "data").mkdir(parents=True)
        for i in range(frames):
            name = f"{i:010d}{ext}"
            shutil.copy(DRIVE_0052 / sensor / "data" / name, drive / sensor / "data" / name)
    return drive


@pytest.fixture
def workers_from_the_start(monkeypatch: pytest.MonkeyPatch) -> None:
    """Make every pass with a pool wait for its first worker before its first frame, so
    the workers fuse every frame (a pass fuses frames in its own process until a worker
    has started, mcapfuse.fuse.pool): tests of what crosses to the workers need that."""
    from mcapfuse.fuse import pool

    init = pool.FramePool.__init__

    def waiting(self: pool.FramePool[object], workers: int) -> None:
        init(self, workers)
        if self.parallel:  # one worker: no pool to wait for
            self.started.wait()

    monkeypatch.setattr(pool.FramePool, "__init__", waiting)


@pytest.fixture
def small_raw_drive(tmp_path: Path) -> Path:
    """A copy of frames 0-3 of drive 0052 (image_00, image_02, velodyne) with its calibration."""
    return copy_raw_drive(tmp_path)


@pytest.fixture
def small_odometry(tmp_path: Path) -> Path:
    """A copy of odometry sequence 00 (sequences/00 and poses/00.txt)."""
    require(ODOMETRY_00)
    root = tmp_path / "dataset"
    shutil.copytree(ODOMETRY_00, root / "sequences" / "00")
    (root / "poses").mkdir()
    shutil.copy(KITTI / "odometry" / "poses" / "00.txt", root / "poses" / "00.txt")
    return root / "sequences" / "00"


@pytest.fixture(scope="session")
def clean_0052(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The 40 real frames of drive 0052, colour camera only, converted once."""
    from mcapfuse.convert import ConvertOptions, convert

    require(DRIVE_0052)
    out = tmp_path_factory.mktemp("clean_0052") / "clean.mcap"
    convert(DRIVE_0052, out, ConvertOptions(cameras=("02",)))
    return out


@pytest.fixture(scope="session")
def both_cameras_0052(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Drive 0052 with both its cameras (image_00 frames 0-9, image_02 frames 0-39)."""
    from mcapfuse.convert import ConvertOptions, convert

    require(DRIVE_0052)
    out = tmp_path_factory.mktemp("both_0052") / "d0052.mcap"
    convert(DRIVE_0052, out, ConvertOptions(cameras=("00", "02")))
    return out


@contextlib.contextmanager
def environment(env: dict[str, str]) -> Iterator[None]:
    """Set `env` in this process's environment while the block lasts, as a user's would."""
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        yield
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


@pytest.fixture(scope="session")
def s3(tmp_path_factory: pytest.TempPathFactory) -> Iterator[S3Server]:
    """moto's S3 server, its own process on 127.0.0.1, with a bucket `fleet`; this
    process's environment points botocore at it (AWS_ENDPOINT_URL, test credentials)
    while the session lasts, as a user's would."""
    require_module("s3fs", "s3fs is not installed (pip install 'mcapfuse[s3]')")
    require_module("moto.server", "moto's server is not installed (pip install 'moto[server]')")

    with S3Server(tmp_path_factory.mktemp("moto") / "moto.log") as server, environment(server.env):
        server.client().create_bucket(Bucket="fleet")
        yield server


@pytest.fixture(scope="session")
def gcs(tmp_path_factory: pytest.TempPathFactory) -> Iterator[GcsServer]:
    """gcp-storage-emulator, its own process on 127.0.0.1, with a bucket `fleet`; this
    process's environment points gcsfs at it (STORAGE_EMULATOR_HOST) while the session
    lasts."""
    require_module("gcsfs", "gcsfs is not installed (pip install 'mcapfuse[gcs]')")
    require_module(
        "gcp_storage_emulator", "the GCS emulator is not installed (pip install -e '.[test]')"
    )
    with (
        GcsServer(tmp_path_factory.mktemp("gcs") / "gcs.log", "fleet") as server,
        environment(server.env),
    ):
        yield server


@pytest.fixture(scope="session")
def azure(tmp_path_factory: pytest.TempPathFactory) -> Iterator[AzuriteServer]:
    """Azurite's blob service, its own process on 127.0.0.1, with a container `fleet`;
    this process's environment points adlfs at it (AZURE_STORAGE_CONNECTION_STRING)
    while the session lasts."""
    require_module("adlfs", "adlfs is not installed (pip install 'mcapfuse[azure]')")
    if shutil.which("node") is None or not (AZURITE / "azurite-blob").exists():
        missing("Azurite is not installed (npm ci --prefix tools/azurite; .ci/run does it)")
    with (
        AzuriteServer(tmp_path_factory.mktemp("azurite") / "azurite.log", "fleet") as server,
        environment(server.env),
    ):
        yield server
