"""`mcapfuse fuse`: metrics against an independent projection, outputs, parallel, bad input."""

from __future__ import annotations

import hashlib
import json
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from conftest import DRIVE_0052, RAW_DATE, RECORDINGS, imdecode, imread, require
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from kitti_reference import odometry_velo_to_image, raw_velo_to_image
from mcap.reader import make_reader
from mcap.writer import Writer
from mcap_protobuf.decoder import DecoderFactory
from ros2bag import kitti_camera_pose, write_bag
from test_convert import run_error

from mcapfuse.cli import main
from mcapfuse.convert import ConvertOptions, convert
from mcapfuse.errors import UsageError
from mcapfuse.fuse import FuseOptions, fuse
from mcapfuse.fusion.frame import VIEWS, RenderOptions
from mcapfuse.recording.build import timestamp
from mcapfuse.recording.writer import McapOutput


def decoded(path: Path, prefix: str = "") -> list[tuple[str, int, Any]]:
    """Return (topic, log time, message) of the protobuf messages on topics under `prefix`.

    Decoded by mcap_protobuf from the schema the file carries: classes built at run time,
    hence `Any`.
    """
    factory = DecoderFactory()
    out = []
    with path.open("rb") as f:
        for schema, ch, m in make_reader(f).iter_messages(log_time_order=True):
            if ch.topic.startswith(prefix) and ch.message_encoding == "protobuf":
                decode = factory.decoder_for("protobuf", schema)
                assert decode is not None, f"{path}: no protobuf schema on {ch.topic}"
                out.append((ch.topic, m.log_time, decode(m.data)))
    return out


def expected(scan: Path, P_velo: np.ndarray, width: int, height: int) -> dict[str, float]:
    """The metrics by hand: KITTI's matrix on the .bin points; valid: in front, in the image."""
    pts = np.fromfile(scan, np.float32).reshape(-1, 4)[:, :3].astype(np.float64)
    h = np.hstack([pts, np.ones((len(pts), 1))]) @ P_velo.T
    z = h[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u, v = h[:, 0] / z, h[:, 1] / z
    ok = (z > 0) & (u >= 0) & (u < width) & (v >= 0) & (v < height)
    d = z[ok]
    return {
        "n_total": len(pts),
        "n_valid": int(ok.sum()),
        "coverage_pct": 100.0 * ok.sum() / len(pts),
        "depth_mean_m": float(d.mean()),
        "depth_rmse_m": float(np.sqrt(np.mean((d - d.mean()) ** 2))),
        "coverage_far_pct": 100.0 * np.sum(d >= 40) / len(pts),
    }


def check_metrics(m: Any, want: dict[str, float]) -> None:
    assert m.n_total == want["n_total"]
    assert m.n_valid == want["n_valid"]
    assert m.coverage_pct == pytest.approx(want["coverage_pct"], abs=1e-9)
    assert m.depth_mean_m == pytest.approx(want["depth_mean_m"], abs=1e-6)
    assert m.depth_rmse_m == pytest.approx(want["depth_rmse_m"], abs=1e-6)
    assert m.coverage_far_pct == pytest.approx(want["coverage_far_pct"], abs=1e-9)


@pytest.fixture
def converted(small_raw_drive: Path, tmp_path: Path) -> Path:
    out = tmp_path / "in.mcap"
    convert(small_raw_drive, out)
    return out


def test_raw_metrics_equal_kitti_projection(
    converted: Path, small_raw_drive: Path, tmp_path: Path
) -> None:
    out = tmp_path / "fused.mcap"
    # The hand-made colours below are those of the linear scale over 1-80 m.
    linear = RenderOptions(near_m=1.0, far_m=80.0, depth_scale="linear")
    fuse(converted, out, FuseOptions(workers=1, render=linear))
    for cam, name in (("02", "camera_color_left"), ("00", "camera_gray_left")):
        metrics = [d for _, _, d in decoded(out, f"/fusion/{name}/metrics")]
        assert len(metrics) == 4
        P = raw_velo_to_image(RAW_DATE, cam)
        for i, m in enumerate(metrics):
            assert m.frame_index == i
            check_metrics(
                m, expected(small_raw_drive / f"velodyne_points/data/{i:010d}.bin", P, 1242, 375)
            )
        points = [d for _, _, d in decoded(out, f"/fusion/{name}/points")]
        scan = small_raw_drive / "velodyne_points/data/0000000003.bin"
        check_points(points[3], *kitti_point_pixels(scan, P, 1242, 375))


# (column, row, (r, g, b)) of a point drawn on an image.
Pixel = tuple[int, int, tuple[int, int, int]]


def kitti_point_pixels(
    scan: Path, P_velo: np.ndarray, width: int, height: int
) -> tuple[set[Pixel], int]:
    """(column, row, (r, g, b)) of each valid point by hand: KITTI's matrix, the jet colour
    of its depth over 1-80 m (near red), leaving out the points within 1e-4 of a pixel or
    colour boundary, where a rounding of either projection decides; and how many were."""
    pts = np.fromfile(scan, np.float32).reshape(-1, 4)[:, :3].astype(np.float64)
    h = np.hstack([pts, np.ones((len(pts), 1))]) @ P_velo.T
    z = h[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u, v = h[:, 0] / z, h[:, 1] / z
    ok = (z > 0) & (u >= 0) & (u < width) & (v >= 0) & (v < height)
    u, v, z = u[ok], v[ok], z[ok]
    level = 255.0 - (np.clip(z, 1.0, 80.0) - 1.0) * 255.0 / 79.0
    jet = cv2.applyColorMap(np.arange(256, dtype=np.uint8).reshape(-1, 1), cv2.COLORMAP_JET)
    bgr = jet.reshape(256, 3)[np.rint(level).astype(int)]
    near_edge = (
        (np.abs(u - np.rint(u)) < 1e-4)
        | (np.abs(v - np.rint(v)) < 1e-4)
        | (np.abs(level - np.floor(level) - 0.5) < 1e-4)
    )
    return {
        (int(c), int(r), (int(x[2]), int(x[1]), int(x[0])))
        for c, r, x, edge in zip(np.floor(u), np.floor(v), bgr, near_edge, strict=True)
        if not edge
    }, int(near_edge.sum())


def check_points(annotations: Any, want: set[Pixel], n_edge: int) -> None:
    """The decoded points sit on the pixel centres of the hand-projected points, one
    annotation per colour, far colours (blue) first and near (red) last."""
    got = set()
    hues = []
    for ann in annotations.points:
        assert not ann.outline_colors and ann.thickness == 1.0
        c = ann.outline_color
        rgb = (round(255 * c.r), round(255 * c.g), round(255 * c.b))
        hues.append(rgb)
        xy = np.array([(p.x, p.y) for p in ann.points])
        np.testing.assert_array_equal(xy - np.floor(xy), 0.5)
        got |= {(int(x), int(y), rgb) for x, y in xy}
    assert len(set(hues)) == len(hues) > 50
    assert hues[0][2] > hues[0][0] and hues[-1][0] > hues[-1][2]  # blue first, red last
    assert want <= got and len(got - want) <= n_edge


def test_odometry_metrics_equal_p2_tr(small_odometry: Path, tmp_path: Path) -> None:
    src = tmp_path / "odo.mcap"
    convert(small_odometry, src)
    out = tmp_path / "fused.mcap"
    fuse(src, out, FuseOptions(workers=1, cameras=("/kitti/camera_color_left/image",)))
    metrics = [d for _, _, d in decoded(out, "/fusion/camera_color_left/metrics")]
    assert len(metrics) == 2  # two images, six scans
    P = odometry_velo_to_image(small_odometry / "calib.txt", 2)
    for i, m in enumerate(metrics):
        check_metrics(m, expected(small_odometry / f"velodyne/{i:06d}.bin", P, 1241, 376))
    # The paper reports 12.97-19.91 % coverage over sequence 00; these frames are typical.
    assert all(12.0 < m.coverage_pct < 20.0 for m in metrics)


@pytest.mark.usefixtures("workers_from_the_start")
@pytest.mark.parametrize(("compressed", "padded"), [(False, True), (True, False)])
def test_ros2_bag_gives_the_same_numbers(tmp_path: Path, compressed: bool, padded: bool) -> None:
    require(DRIVE_0052)
    T_velo_cam, K = kitti_camera_pose(RAW_DATE)
    yaw = np.radians(30)
    T_base_velo = np.eye(4)
    T_base_velo[:3, :3] = [[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]]
    T_base_velo[:3, 3] = [1.2, -0.3, 1.7]
    scans = [DRIVE_0052 / f"velodyne_points/data/{i:010d}.bin" for i in range(3)]
    images = [DRIVE_0052 / f"image_02/data/{i:010d}.png" for i in range(3)]
    bag = write_bag(
        tmp_path / "bag",
        scans,
        images,
        T_velo_cam,
        K,
        compressed=compressed,
        padded=padded,
        T_base_velo=T_base_velo,
    )
    out = tmp_path / "fused.mcap"
    fuse(bag, out, FuseOptions(workers=1))
    metrics = [d for t, _, d in decoded(out, "/fusion/") if t.endswith("/metrics")]
    assert len(metrics) == 3
    P = raw_velo_to_image(RAW_DATE, "02")
    for i, m in enumerate(metrics):
        check_metrics(m, expected(scans[i], P, 1242, 375))
    topics = {t for t, _, _ in decoded(out, "/fusion/")}
    assert "/fusion/front/overlay" in topics  # camera name from /camera/front/image_raw
    # Raw or compressed images and PointCloud2 scans reach the workers intact.
    parallel = tmp_path / "parallel.mcap"
    fuse(bag, parallel, FuseOptions(workers=2))
    assert parallel.read_bytes() == out.read_bytes()


@pytest.mark.usefixtures("workers_from_the_start")
def test_ring_field_reaches_the_alignment(tmp_path: Path) -> None:
    """A PointCloud2 with a uint16 ring field, points in firing order across the rings
    (issue 17): the alignment walks KITTI's lasers (every point on one), through the
    workers' shared memory too, and estimates what the plain bag, in KITTI's own order
    and without a ring field, does from the elevations: within 0.1 degrees."""
    require(DRIVE_0052)
    T_velo_cam, K = kitti_camera_pose(RAW_DATE)
    frames = 12
    scans = [DRIVE_0052 / f"velodyne_points/data/{i:010d}.bin" for i in range(frames)]
    images = [DRIVE_0052 / f"image_02/data/{i:010d}.png" for i in range(frames)]
    runs = {}
    for name, ring in (("plain", False), ("ring", True)):
        bag = write_bag(tmp_path / name, scans, images, T_velo_cam, K, ring=ring)
        out = tmp_path / f"{name}.mcap"
        fuse(bag, out, FuseOptions(workers=1))
        runs[name] = [d for t, _, d in decoded(out, "/fusion/") if t.endswith("/metrics")]
        assert len(runs[name]) == frames
    fuse(bag, tmp_path / "parallel.mcap", FuseOptions(workers=2))  # the ring bag
    assert (tmp_path / "parallel.mcap").read_bytes() == out.read_bytes()
    for plain, ring in zip(runs["plain"], runs["ring"], strict=True):
        # KITTI's lasers near the camera's view (not the lowest, under the car), all on a line.
        assert 50 <= ring.alignment_scan_lines < 64 and ring.alignment_line_fraction == 1.0
        lines = plain.alignment_scan_lines
        assert 0.9 * ring.alignment_scan_lines <= lines <= 1.3 * ring.alignment_scan_lines
        assert 0.85 < plain.alignment_line_fraction < 1.0
        assert ring.calibration_suspect == plain.calibration_suspect is False
        assert ring.extrinsic_error_deg == pytest.approx(plain.extrinsic_error_deg, abs=0.1)
        assert ring.extrinsic_confidence >= 0.5 and plain.extrinsic_confidence >= 0.5


@pytest.mark.parametrize(
    ("views", "written"),
    [
        (None, ("overlay", "depth", "points")),
        (VIEWS, ("overlay", "depth", "panel", "points", "colored_points")),
    ],
)
def test_outputs_follow_the_contract(
    converted: Path, tmp_path: Path, views: tuple[str, ...] | None, written: tuple[str, ...]
) -> None:
    out = tmp_path / "fused.mcap"
    render = RenderOptions() if views is None else RenderOptions(views=views)
    fuse(converted, out, FuseOptions(workers=1, render=render))
    msgs = decoded(out)
    stamps = [
        (d.timestamp.seconds, d.timestamp.nanos)
        for t, _, d in msgs
        if t == "/kitti/camera_color_left/image"
    ]
    assert stamps
    with out.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    topics = {c.topic for c in summary.channels.values()}
    for kind in (*VIEWS, "metrics"):
        got = [d for t, _, d in msgs if t == f"/fusion/camera_color_left/{kind}"]
        if kind in VIEWS and kind not in written:  # no channel, not an empty one
            assert not got and f"/fusion/camera_color_left/{kind}" not in topics, kind
            continue
        assert [(d.timestamp.seconds, d.timestamp.nanos) for d in got] == stamps, kind
    overlays = [d for t, _, d in msgs if t == "/fusion/camera_color_left/overlay"]
    points = [d for t, _, d in msgs if t == "/fusion/camera_color_left/points"]
    metrics = [d for t, _, d in msgs if t == "/fusion/camera_color_left/metrics"]
    assert overlays[0].format == "jpeg" and overlays[0].frame_id == "camera_color_left"
    img = imdecode(overlays[0].data)
    assert img.shape == (375, 1242, 3)
    if "panel" in written:
        panel = next(d for t, _, d in msgs if t == "/fusion/camera_color_left/panel")
        pan = imdecode(panel.data)
        assert pan.shape == (3 * 375, 1242, 3)
        # The panel's lower third is the overlay (each a JPEG of its own), not the camera.
        below_labels = np.s_[100:, 600:]
        fusion = pan[2 * 375 :][below_labels].astype(int)
        assert np.abs(fusion - img[below_labels]).mean() < 10
        assert np.abs(fusion - pan[:375][below_labels]).mean() > 20
    drawn = sum(len(a.points) for a in points[0].points)
    assert drawn == metrics[0].n_valid  # no two points of a frame share a pixel and colour
    times = [t for _, t, _ in msgs]
    assert times == sorted(times)


def raw_messages(path: Path) -> Counter[tuple[str, bytes]]:
    """Return how many times each (topic, data) is in a file, the fused channels left out."""
    with path.open("rb") as f:
        return Counter(
            (c.topic, hashlib.sha256(m.data).digest())
            for _, c, m in make_reader(f).iter_messages()
            if not c.topic.startswith("/fusion/")
        )


def test_full_copy_keeps_every_input_message(converted: Path, tmp_path: Path) -> None:
    out = tmp_path / "fused.mcap"
    fuse(converted, out, FuseOptions(workers=1))
    assert raw_messages(out) == raw_messages(converted)
    with out.open("rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert "kitti" in meta and meta["mcapfuse.run"]["command"] == "fuse"


def test_full_copy_of_a_file_without_statistics(converted: Path, tmp_path: Path) -> None:
    """Without a summary that counts its messages, the input is copied message by message."""
    bare = tmp_path / "bare.mcap"
    with converted.open("rb") as f, bare.open("wb") as g:
        w = Writer(g, use_statistics=False)
        w.start()
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
            if channel.id not in channels:
                assert schema is not None
                if schema.id not in schemas:
                    schemas[schema.id] = w.register_schema(
                        schema.name, schema.encoding, schema.data
                    )
                channels[channel.id] = w.register_channel(
                    channel.topic, channel.message_encoding, schemas[schema.id]
                )
            w.add_message(
                channels[channel.id], message.log_time, message.data, message.publish_time
            )
        w.finish()
    with bare.open("rb") as f:
        bare_summary = make_reader(f).get_summary()
        assert bare_summary is not None and bare_summary.statistics is None
    out = tmp_path / "out.mcap"
    fuse(bare, out, FuseOptions(workers=1))
    assert raw_messages(out) == raw_messages(converted)
    with out.open("rb") as f:
        out_summary = make_reader(f).get_summary()
        assert out_summary is not None and out_summary.statistics is not None
        assert out_summary.statistics.message_count > 0


def test_a_fused_file_is_not_fused_again_into_itself(converted: Path, tmp_path: Path) -> None:
    once = tmp_path / "once.mcap"
    fuse(converted, once, FuseOptions(workers=1))
    with pytest.raises(UsageError, match=r"already holds fused channels \(/fusion/"):
        fuse(once, tmp_path / "twice.mcap", FuseOptions(workers=1))
    assert not (tmp_path / "twice.mcap").exists()
    fuse(once, tmp_path / "side.mcap", FuseOptions(workers=1, sidecar=True))  # apart: fine


def test_sidecar_holds_only_new_channels(converted: Path, tmp_path: Path) -> None:
    out = tmp_path / "side.mcap"
    fuse(converted, out, FuseOptions(workers=1, sidecar=True))
    topics = {t for t, _, _ in decoded(out)}
    assert topics and all(t.startswith("/fusion/") for t in topics)


@pytest.mark.usefixtures("workers_from_the_start")
def test_workers_give_identical_bytes(converted: Path, tmp_path: Path) -> None:
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    fuse(converted, a, FuseOptions(workers=1))
    fuse(converted, b, FuseOptions(workers=2))
    assert a.read_bytes() == b.read_bytes()


@pytest.mark.usefixtures("workers_from_the_start")
def test_workers_without_shared_memory_give_identical_bytes(
    converted: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """With no room in /dev/shm, frames go to the workers through the pipe: same bytes."""
    from mcapfuse import transfer

    made: list[int] = []
    monkeypatch.setattr(transfer, "_create", lambda size: made.append(size))  # always None
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    fuse(converted, a, FuseOptions(workers=1))
    fuse(converted, b, FuseOptions(workers=2))
    assert made, "the pass never asked for shared memory"
    assert a.read_bytes() == b.read_bytes()


def test_frames_fused_here_while_the_workers_start_give_identical_bytes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Until a worker has started, the main process fuses the frames itself; held back
    for the first 3 of drive 0052's 40 frames here, then the workers take the others:
    the same bytes as one worker, and both kinds of frames seen."""
    from mcapfuse import transfer
    from mcapfuse.fuse import pool

    require(DRIVE_0052)
    converted = tmp_path / "in.mcap"
    convert(DRIVE_0052, converted, ConvertOptions(cameras=("02",)))
    here = 0
    held = threading.Event()
    fuse_here, start = pool._fuse_or_skip, pool.FramePool._start

    def counted(task: Any) -> Any:
        nonlocal here
        here += 1
        if here == 3:
            held.set()
        return fuse_here(task)

    def late(self: Any) -> None:
        held.wait(timeout=60)  # not forever: a pool that never fuses here must still end
        start(self)

    sent: list[int] = []
    share = transfer.PayloadSlots.put

    def put(self: Any, *args: Any) -> Any:
        sent.append(1)
        return share(self, *args)

    monkeypatch.setattr(pool, "_fuse_or_skip", counted)
    monkeypatch.setattr(pool.FramePool, "_start", late)
    monkeypatch.setattr(transfer.PayloadSlots, "put", put)
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    fuse(converted, b, FuseOptions(workers=2))
    assert here >= 3 and sent, f"{here} frames fused here, {len(sent)} sent to the workers"
    fuse(converted, a, FuseOptions(workers=1))
    assert a.read_bytes() == b.read_bytes()


def _children(pid: int) -> list[int]:
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def _alive(pid: int) -> bool:
    """Whether `pid` runs (a zombie nobody reaps has ended)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2] != "Z"


def _segments() -> set[str]:
    """The shared-memory segments Python made on this machine (POSIX, Linux's /dev/shm)."""
    return {p.name for p in Path("/dev/shm").glob("psm_*")}


def _mapped_segments(pids: list[int]) -> set[str]:
    """The shared-memory segments that these processes have mapped (other passes' are not)."""
    names: set[str] = set()
    for pid in pids:
        try:
            maps = Path(f"/proc/{pid}/maps").read_text()
        except OSError:
            continue
        names.update(m.rsplit("/", 1)[1] for m in re.findall(r"/dev/shm/psm_\w+", maps))
    return names


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs Linux's /proc")
def test_workers_end_when_the_main_process_is_killed(tmp_path: Path) -> None:
    """kill -9 of the main process mid-pass (as the OOM killer does it) ends its workers
    too, so none waits for work forever, and the shared-memory slots go with them."""
    require(DRIVE_0052)
    src, out = tmp_path / "in.mcap", tmp_path / "out.mcap"
    convert(DRIVE_0052, src, ConvertOptions(cameras=("02",), compression="none"))
    cmd = [sys.executable, "-m", "mcapfuse", "fuse", str(src), "-o", str(out)]
    proc = subprocess.Popen([*cmd, "--workers", "2", "--quiet"], stderr=subprocess.DEVNULL)
    workers: list[int] = []
    deadline = time.monotonic() + 60
    while len(workers) < 2 and proc.poll() is None and time.monotonic() < deadline:
        # The pool's workers are children of the forkserver, a child of the main process.
        workers = [w for server in _children(proc.pid) for w in _children(server)]
        time.sleep(0.01)
    assert len(workers) == 2, "the pass ended before its two workers were seen"
    time.sleep(0.3)  # a few of the 40 frames in: every slot made (1 s for all of them)
    # Its own segments only: other passes on the machine may make and keep theirs.
    ours = _mapped_segments([proc.pid, *workers])
    proc.kill()
    assert proc.wait() == -signal.SIGKILL, "the pass ended before it was killed"
    assert ours, "the pass had mapped no shared-memory segment"
    deadline = time.monotonic() + 10
    while (any(_alive(w) for w in workers) or ours & _segments()) and (time.monotonic() < deadline):
        time.sleep(0.05)
    assert not any(_alive(w) for w in workers)
    assert not ours & _segments()  # removed by the resource tracker, once alone
    assert not out.exists()


def test_input_never_changed_and_list(
    converted: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    before = hashlib.sha256(converted.read_bytes()).digest()
    assert main(["fuse", str(converted), "--list"]) == 0
    out = capsys.readouterr().out
    assert "lidar: /kitti/velo/points" in out
    assert "camera camera_color_left: /kitti/camera_color_left/image" in out
    assert "same namespace /kitti/camera_color_left" in out
    assert (
        main(["fuse", str(converted), "-o", str(tmp_path / "f.mcap"), "--workers", "1", "--quiet"])
        == 0
    )
    assert hashlib.sha256(converted.read_bytes()).digest() == before


# ------------------------------------------------------------------ hand-made recordings

K_SMALL = np.array([[100.0, 0, 32], [0, 100.0, 24], [0, 0, 1]])


def png(width: int = 64, height: int = 48) -> bytes:
    img = np.zeros((height, width, 3), np.uint8)
    img[::4] = 200
    return cv2.imencode(".png", img)[1].tobytes()


def write_recording(
    path: Path,
    points: list[np.ndarray],
    *,
    K: np.ndarray = K_SMALL,
    image: bytes | None = None,
    calib_size: tuple[int, int] = (64, 48),
    fields: tuple[str, ...] = ("x", "y", "z", "intensity"),
    with_tf: bool = True,
    with_camera: bool = True,
    with_calibration: bool = True,
    extra: bool = False,
    distortion_model: str = "",
    D: tuple[float, ...] = (),
    other: tuple[str, tuple[float, ...]] | None = None,
    image_delay_ns: int = 0,
) -> Path:
    """A Foxglove-protobuf recording: camera 'cam' looking along the LiDAR's +z.

    `other` (distortion model, D) adds a second camera, /other/image with /other/calibration;
    'cam' images are stamped and logged `image_delay_ns` after their scans.
    """
    image = png() if image is None else image
    with McapOutput(path) as w:
        for i, pts in enumerate(points):
            t = 10**18 + i * 10**8
            if with_tf:
                tf = FrameTransforms()
                tf.transforms.add(
                    timestamp=timestamp(t),
                    parent_frame_id="lidar",
                    child_frame_id="cam",
                    rotation=Quaternion(w=1),
                )
                w.write("/tf", tf, t)
            data = np.ascontiguousarray(pts, np.float32).tobytes()
            w.write(
                "/lidar/points",
                PointCloud(
                    timestamp=timestamp(t),
                    frame_id="lidar",
                    point_stride=4 * len(fields),
                    data=data,
                    fields=[
                        PackedElementField(name=n, offset=4 * k, type=PackedElementField.FLOAT32)
                        for k, n in enumerate(fields)
                    ],
                ),
                t,
            )
            if with_camera:
                t_image = t + image_delay_ns
                w.write(
                    "/cam/image",
                    CompressedImage(
                        timestamp=timestamp(t_image), frame_id="cam", format="png", data=image
                    ),
                    t_image,
                )
            cameras = [("cam", distortion_model, D)] if with_calibration else []
            if other is not None:
                cameras.append(("other", *other))
                w.write(
                    "/other/image",
                    CompressedImage(
                        timestamp=timestamp(t), frame_id="other", format="png", data=image
                    ),
                    t,
                )
            for name, model, coefficients in cameras:
                w.write(
                    f"/{name}/calibration",
                    CameraCalibration(
                        timestamp=timestamp(t),
                        frame_id=name,
                        width=calib_size[0],
                        height=calib_size[1],
                        distortion_model=model,
                        D=list(coefficients),
                        K=K.ravel().tolist(),
                        P=np.hstack([K, np.zeros((3, 1))]).ravel().tolist(),
                    ),
                    t,
                )
            if extra:
                w.write_raw("/custom", "json", None, b'{"a": 1}', t, t)
    return path


def cloud(n: int = 100, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    xyz = np.column_stack([rng.uniform(-3, 3, n), rng.uniform(-2, 2, n), rng.uniform(2, 30, n)])
    return np.column_stack([xyz, rng.uniform(0, 1, n)]).astype(np.float32)


def test_known_points_land_on_known_pixels(tmp_path: Path) -> None:
    pts = np.array(
        [[0, 0, 10, 1], [1, 0.5, 5, 1], [-4, 0, 12.5, 1], [4, 0, 12.5, 1], [0, 0, -5, 1]],
        np.float32,
    )
    src = write_recording(tmp_path / "in.mcap", [pts])
    out = tmp_path / "out.mcap"
    fuse(src, out, FuseOptions(workers=1))
    ann = next(d for t, _, d in decoded(out, "/fusion/cam/points"))
    uv = sorted((p.x, p.y) for a in ann.points for p in a.points)
    # (0,0,10) -> (32, 24); (1,0.5,5) -> (52, 34); (-4,0,12.5) -> u = 0, valid;
    # (4,0,12.5) -> u = 64 = W, invalid; z < 0 invalid; each at its pixel centre
    assert uv == [(0.5, 24.5), (32.5, 24.5), (52.5, 34.5)]
    m = next(d for t, _, d in decoded(out, "/fusion/cam/metrics"))
    assert (m.n_total, m.n_valid) == (5, 3)


def test_nan_inf_and_empty_clouds(tmp_path: Path) -> None:
    bad = cloud(50)
    bad[:5, 0] = np.nan
    bad[5:8, 2] = np.inf
    empty = np.zeros((0, 4), np.float32)
    src = write_recording(tmp_path / "in.mcap", [bad, empty, cloud(50, 1)])
    out = tmp_path / "out.mcap"
    fuse(src, out, FuseOptions(workers=1))
    ms = [d for _, _, d in decoded(out, "/fusion/cam/metrics")]
    assert [m.n_total for m in ms] == [50, 0, 50]
    assert ms[0].n_nonfinite == 8
    assert ms[1].n_valid == 0 and ms[1].coverage_pct == 0.0
    assert np.isfinite(ms[0].depth_mean_m)


def test_unknown_schemas_are_copied(tmp_path: Path) -> None:
    src = write_recording(tmp_path / "in.mcap", [cloud()], extra=True)
    out = tmp_path / "out.mcap"
    fuse(src, out, FuseOptions(workers=1))
    with out.open("rb") as f:
        custom = [m.data for _, c, m in make_reader(f).iter_messages(topics=["/custom"])]
    assert custom == [b'{"a": 1}']


@pytest.mark.parametrize(
    ("kwargs", "expect"),
    [
        ({"with_camera": False}, "no camera image channel"),
        ({"with_calibration": False}, "no camera calibration channel"),
        ({"with_tf": False}, "no transform chain from frame 'lidar' to frame 'cam'"),
        ({"K": np.zeros((3, 3))}, "uncalibrated"),
        ({"fields": ("a", "b", "c", "intensity")}, "x"),
        ({"calib_size": (1242, 375)}, "image is 64x48 but its calibration says 1242x375"),
    ],
)
def test_bad_recordings(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], kwargs: dict[str, Any], expect: str
) -> None:
    src = write_recording(tmp_path / "in.mcap", [cloud(), cloud(seed=1)], **kwargs)
    line = run_error(capsys, ["fuse", str(src), "-o", str(tmp_path / "out.mcap"), "--workers", "1"])
    assert expect in line
    assert not (tmp_path / "out.mcap").exists() and not list(tmp_path.glob(".out.mcap.*"))


def test_no_lidar(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with McapOutput(tmp_path / "in.mcap") as w:
        w.write(
            "/cam/image",
            CompressedImage(timestamp=timestamp(1), frame_id="cam", format="png", data=png()),
            1,
        )
    line = run_error(capsys, ["fuse", str(tmp_path / "in.mcap"), "-o", str(tmp_path / "o.mcap")])
    assert (
        "no LiDAR point cloud channel" in line and "/cam/image (foxglove.CompressedImage)" in line
    )


def test_truncated_missing_and_not_mcap(
    converted: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cut = tmp_path / "cut.mcap"
    data = converted.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    line = run_error(capsys, ["fuse", str(cut), "-o", str(tmp_path / "o.mcap")])
    assert "cut.mcap" in line and ("truncated" in line or "summary" in line)
    line = run_error(capsys, ["fuse", str(tmp_path / "nope.mcap"), "-o", str(tmp_path / "o.mcap")])
    assert "does not exist" in line
    text = tmp_path / "text.mcap"
    text.write_text("hello")
    line = run_error(capsys, ["fuse", str(text), "-o", str(tmp_path / "o.mcap")])
    assert "not an MCAP file" in line
    assert not (tmp_path / "o.mcap").exists()


@pytest.mark.parametrize(
    "command",
    [
        ["fuse", "{cut}", "-o", "{out}"],
        ["fuse", "{cut}", "--list"],
        ["report", "{cut}"],
        ["train", "{cut}", "-o", "{out}"],
        ["layout", "{cut}", "-o", "{out}"],
        ["evaluate", "{cut}"],
        ["degrade", "{cut}", "-o", "{out}", "--condition", "dust:0.5"],
    ],
    ids=lambda c: "-".join(a for a in c if not a.startswith("{")),
)
def test_every_command_says_a_cut_file_ends_early(
    command: list[str], converted: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A recording cut short (a copy stopped, a logger killed) is named as such by every
    command that reads one, rather than as a parse error deep in the file."""
    fused = tmp_path / "fused.mcap"
    fuse(converted, fused, FuseOptions(workers=1))
    cut, out = tmp_path / "cut.mcap", tmp_path / "o.out"
    data = fused.read_bytes()
    cut.write_bytes(data[: len(data) * 2 // 3])
    argv = [a.format(cut=cut, out=out) for a in command]
    line = run_error(capsys, argv)
    assert f"{cut}: the file ends early ({len(data) * 2 // 3:,} bytes" in line
    assert "mcap recover" in line
    assert not out.exists()


def test_unpaired_images_are_reported(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    src = write_recording(tmp_path / "in.mcap", [cloud()], image_delay_ns=10_000_000)
    line = run_error(
        capsys, ["fuse", str(src), "-o", str(tmp_path / "o.mcap"), "--max-sync-ms", "5"]
    )
    assert "1 without a scan within 5 ms, nearest +10.0 ms" in line  # image - scan stamp


@pytest.mark.parametrize(
    ("name", "expect"),
    [
        ("rerun-ros2-sensor-msgs/rosbag2_2025_09_10-13_03_56_0.mcap", None),
        # Its messages are logged 3.6 to 14.7 s after their stamps, beyond the 3 s that
        # pairing waits (mcapfuse.sync.LAG_LIMIT_NS), and its images are junk anyway.
        ("rosbags-rs-synthetic/test_bag_mcap", "2 without a scan within 50 ms"),
        ("rosbags-rs-synthetic/test_bag_sqlite3", "sqlite3 storage; convert it to MCAP first"),
        ("ouster-sdk-packets-ros1/512x10_raw.bag", "is a ROS 1 bag; convert it to MCAP first"),
    ],
)
def test_shared_recordings_fuse_or_say_why(
    name: str, expect: str | None, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src = require(RECORDINGS / name)
    out = tmp_path / "o.mcap"
    if expect is None:
        assert main(["fuse", str(src), "-o", str(out), "--workers", "1", "--quiet"]) == 0
        topics = {t for t, _, _ in decoded(out, "/fusion/")}
        assert "/fusion/image/metrics" in topics and "/fusion/compressed_image/overlay" in topics
    else:
        line = run_error(capsys, ["fuse", str(src), "-o", str(out), "--workers", "1"])
        assert expect in line and not out.exists()


def test_copy_of_input_elsewhere_is_not_needed(converted: Path, tmp_path: Path) -> None:
    """The output may not be the input."""
    with pytest.raises(Exception, match="the input is never modified"):
        fuse(converted, converted, FuseOptions(workers=1, force=True))
    shutil.copy(converted, tmp_path / "copy.mcap")
    assert (tmp_path / "copy.mcap").read_bytes() == converted.read_bytes()


def test_synthetic_depth_matches_ground_truth(tmp_path: Path) -> None:
    """Depth at the projected pixels equals the generator's depth map of the same scene."""
    from mcapfuse import synthetic

    drive = synthetic.generate_drive(tmp_path / "kitti", n_frames=2, cameras=("02",))
    rec, out = tmp_path / "syn.mcap", tmp_path / "syn_fused.mcap"
    convert(drive.drive_dir, rec)
    fuse(rec, out, FuseOptions(workers=1))
    metrics = [d for _, _, d in decoded(out, "/fusion/camera_color_left/metrics")]
    points = [d for _, _, d in decoded(out, "/fusion/camera_color_left/points")]
    assert len(metrics) == 2
    for frame, (m, ann) in enumerate(zip(metrics, points, strict=True)):
        truth = synthetic.depth_map(drive, frame, "02")
        uv = np.array([(p.x, p.y) for a in ann.points for p in a.points])
        rows, cols = np.floor(uv[:, 1]).astype(int), np.floor(uv[:, 0]).astype(int)
        true_depth = truth[rows, cols]
        # A pixel once per colour: a few points of a frame share one.
        assert m.n_valid > 10_000 and 0.95 * m.n_valid <= len(uv) <= m.n_valid
        assert np.isfinite(true_depth).mean() > 0.99  # every drawn point is on a surface
        xyz = synthetic.lidar_scan(drive, frame)[:, :3].astype(np.float64)
        from mcapfuse.kitti.calibration import read_raw_calib

        calib = read_raw_calib(drive.root)
        cam = np.hstack([xyz, np.ones((len(xyz), 1))]) @ calib.T_cam_velo("02").T
        K = calib.K("02")
        z = cam[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u, v = K[0, 0] * cam[:, 0] / z + K[0, 2], K[1, 1] * cam[:, 1] / z + K[1, 2]
        ok = (z > 0) & (u >= 0) & (u < 1242) & (v >= 0) & (v < 375)
        assert ok.sum() == m.n_valid
        # One pixel spans ~0.3 m of depth on the road at 20 m: compare the median error.
        err = np.abs(truth[np.floor(v[ok]).astype(int), np.floor(u[ok]).astype(int)] - z[ok])
        assert np.median(err[np.isfinite(err)]) < 0.05
        assert m.depth_mean_m == pytest.approx(z[ok].mean(), abs=1e-6)


def messages_and_records(path: Path) -> tuple[list[tuple[Any, ...]], list[tuple[str, Any]]]:
    """Return every message of a file in file order (topic, schema, times, bytes), and its
    metadata records in order."""
    with path.open("rb") as f:
        reader = make_reader(f)
        messages = [
            (c.topic, s.name if s else None, m.log_time, m.publish_time, m.data)
            for s, c, m in reader.iter_messages(log_time_order=False)
        ]
        return messages, [(r.name, dict(r.metadata)) for r in reader.iter_metadata()]


@pytest.mark.parametrize("sidecar", [False, True])
def test_deferred_scores_equal_a_pass_with_the_model(
    converted: Path, tmp_path: Path, sidecar: bool
) -> None:
    """fuse(defer_scores) then write_scores give, message for message, fuse --model."""
    from mcapfuse.fuse import write_scores
    from mcapfuse.train import TrainOptions, train

    first = tmp_path / "first.mcap"
    fuse(converted, first, FuseOptions(workers=1))
    train([first], tmp_path / "model.json", TrainOptions(contamination=0.25))
    options = FuseOptions(workers=1, sidecar=sidecar, model=tmp_path / "model.json")
    direct, partial, final = (
        tmp_path / "direct.mcap",
        tmp_path / "partial.mcap",
        tmp_path / "out.mcap",
    )
    fuse(converted, direct, options)
    summary = fuse(converted, partial, options, defer_scores=True)
    assert summary.unscored is not None and summary.tables == {}
    assert not any(t.endswith("/anomaly") for t, *_ in messages_and_records(partial)[0])
    done = write_scores(
        partial, summary.unscored, summary, final, options, metadata={"x": {"k": "v"}}
    )
    want, got = messages_and_records(direct), messages_and_records(final)
    assert got[0] == want[0]
    assert any(t.endswith("/anomaly") for t, *_ in got[0])
    assert got[1] == [*want[1], ("x", {"k": "v"})]
    assert (
        json.loads(dict(got[1])["mcapfuse.summary"]["camera_color_left"])
        == done.tables["camera_color_left"]
    )


def test_panel_alone_and_written_to_a_file(converted: Path, tmp_path: Path) -> None:
    """`--sidecar --views panel` then tools/panel.py: the way to docs/panel.jpg."""
    out, jpg = tmp_path / "panel.mcap", tmp_path / "panel.jpg"
    fuse(
        converted, out, FuseOptions(workers=1, sidecar=True, render=RenderOptions(views=("panel",)))
    )
    topics = {t for t, _, _ in decoded(out)}
    cameras = ("camera_color_left", "camera_gray_left")
    assert topics == {f"/fusion/{c}/{k}" for c in cameras for k in ("panel", "metrics")}
    tool = Path(__file__).resolve().parents[1] / "tools" / "panel.py"
    run = [sys.executable, str(tool), str(out), "--frame", "2", "-o", str(jpg)]
    subprocess.run(run, check=True)
    panel = imread(jpg)
    assert panel.shape == (3 * 375, 1242, 3)
    missing = subprocess.run([*run[:3], "--frame", "9", "-o", str(jpg)], capture_output=True)
    assert missing.returncode != 0 and b"no frame 9" in missing.stderr


def test_depth_view_carries_the_colour_bar_and_the_overlay_does_not(
    converted: Path, tmp_path: Path
) -> None:
    out = tmp_path / "fused.mcap"
    fuse(converted, out, FuseOptions(workers=1, cameras=("/kitti/camera_color_left/image",)))
    views = {}
    for topic, _, msg in decoded(out, "/fusion/camera_color_left/"):
        leaf = topic.rsplit("/", 1)[-1]
        if leaf in ("depth", "overlay") and leaf not in views:
            views[leaf] = imdecode(msg.data)
    # The bar: near the right edge, from dark blue (80 m) at the top to dark red (3 m) at
    # the bottom through OpenCV's jet, as JPEG keeps it (within 40 of each channel).
    jet = cv2.applyColorMap(np.arange(256, dtype=np.uint8).reshape(-1, 1), cv2.COLORMAP_JET)
    column = views["depth"][:, 1242 - 12].astype(int)  # inside the bar, 5 px from the edge
    top, bottom = column[40], column[350]
    assert np.abs(top - jet[int(255 * 14 / 337)][0]).max() < 40  # far: blue
    assert np.abs(bottom - jet[255 - int(255 * 13 / 337)][0]).max() < 40  # near: red
    assert top[0] > 150 > top[2] and bottom[2] > 150 > bottom[0]
    # The overlay's right edge is the camera image, untouched by the bar: not that blue.
    assert not (views["overlay"][30:60, 1230:1238, 0] > 150).all()
