"""Motion compensation: a KITTI scan skewed by a known ego motion comes back to itself.

The truth is odometry sequence 00's scan 000000 (already motion-compensated by KITTI),
the points S where they are at the image's stamp. A closed-form trajectory (10 m/s
straight, or on a circle) gives the LiDAR's pose T_world_lidar(t) at any t; a point of
azimuth a is measured at t(a) across a 100 ms counter-clockwise sweep centred on the
scan's stamp, at p = T_world_lidar(t(a))^-1 T_world_lidar(t_img) S: the skew, computed
here from the trajectory alone. /tf gets the same trajectory sampled at 10 Hz (100 Hz on
the circle, whose chords the tree interpolates linearly); de-skewing must return S.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
import pytest
from conftest import ODOMETRY_00, require
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from mcapfuse.cli import main
from mcapfuse.fuse import FuseOptions, fuse
from mcapfuse.fusion.motion import apply_motion, scan_motion
from mcapfuse.geometry import TransformTree
from mcapfuse.recording.build import timestamp
from mcapfuse.recording.writer import McapOutput
from mcapfuse.types import Transform

BASE_NS = 1_317_000_000_000_000_000
SWEEP_NS = 100_000_000
IMAGE_DELAY_NS = 20_000_000  # the image 20 ms after the scan's stamp: an offset to remove
SPEED = 10.0  # m/s

Pose = Callable[[npt.NDArray[np.float64]], npt.NDArray[np.float64]]  # t (s) -> (n, 4, 4)


def straight(t: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """T_world_lidar at times t (s): 10 m/s along the world's x, axes parallel."""
    T = np.tile(np.eye(4), (t.size, 1, 1))
    T[:, 0, 3] = SPEED * t
    return T


def circle(t: npt.NDArray[np.float64], yaw_rate: float = 0.5) -> npt.NDArray[np.float64]:
    """T_world_lidar at times t (s): 10 m/s on a circle of radius SPEED / yaw_rate, the
    LiDAR's x along the path (a yaw rate of 0.5 rad/s: a 20 m radius turn)."""
    yaw = yaw_rate * t
    r = SPEED / yaw_rate
    T = np.tile(np.eye(4), (t.size, 1, 1))
    c, s = np.cos(yaw), np.sin(yaw)
    T[:, 0, 0], T[:, 0, 1], T[:, 1, 0], T[:, 1, 1] = c, -s, s, c
    T[:, 0, 3], T[:, 1, 3] = r * s, r * (1 - c)
    return T


def quaternion_z(T: npt.NDArray[np.float64]) -> tuple[float, float, float, float]:
    """Return the quaternion (x, y, z, w) of a rotation about z (by hand: half the angle)."""
    half = np.arctan2(T[1, 0], T[0, 0]) / 2
    return (0.0, 0.0, float(np.sin(half)), float(np.cos(half)))


def sweep_times_ns(xyz: npt.NDArray[Any]) -> npt.NDArray[np.int64]:
    """Each point's time from the scan's stamp: counter-clockwise from behind, centred."""
    a = np.arctan2(xyz[:, 1].astype(np.float64), xyz[:, 0].astype(np.float64))
    return np.rint((a + np.pi) / (2 * np.pi) * SWEEP_NS - SWEEP_NS / 2).astype(np.int64)


def skew(
    S: npt.NDArray[np.float64], times_ns: npt.NDArray[np.int64], pose: Pose, scan_s: float
) -> npt.NDArray[np.float64]:
    """Return where the LiDAR measures each point of S (S: the points at the image's stamp)."""
    T_img = pose(np.array([scan_s + IMAGE_DELAY_NS / 1e9]))[0]
    world = S @ T_img[:3, :3].T + T_img[:3, 3]
    T = pose(scan_s + times_ns / 1e9)  # (N, 4, 4): the pose when each point was taken
    d = world - T[:, :3, 3]
    out: npt.NDArray[np.float64] = np.einsum("nji,nj->ni", T[:, :3, :3], d)
    return out  # R^T (world - t), point by point


def tf_samples(pose: Pose, scan_s: float, rate_hz: float, until_s: float) -> list[Transform]:
    """Return /tf world -> lidar sampled at rate_hz from 0.5 s before the scan to until_s."""
    times = np.arange(scan_s - 0.5, until_s + 1e-9, 1 / rate_hz)
    out = []
    for t, T in zip(times, pose(times), strict=True):
        out.append(
            Transform(
                timestamp_ns=BASE_NS + round(t * 1e9),
                parent_frame_id="world",
                child_frame_id="lidar",
                translation=T[:3, 3].copy(),
                rotation=np.array(quaternion_z(T)),
            )
        )
    return out


@pytest.fixture(scope="module")
def scan() -> npt.NDArray[np.float64]:
    path = require(ODOMETRY_00 / "velodyne" / "000000.bin")
    return np.fromfile(path, np.float32).reshape(-1, 4)[:, :3].astype(np.float64)


def test_the_hand_made_quaternions_are_the_trajectory_rotations() -> None:
    # The check of the helper the recordings are built with: R(q) by the textbook formula.
    T = circle(np.array([0.7]))[0]
    x, y, z, w = quaternion_z(T)
    R = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    np.testing.assert_allclose(R, T[:3, :3], atol=1e-15)


@pytest.mark.parametrize(
    ("pose", "rate_hz", "until_s", "tolerance_m"),
    [
        (straight, 10, 1.0, 1e-4),
        # /tf ends at the scan's stamp: the last 50 ms are extrapolated (as when a frame is
        # fused before the next pose is read); constant velocity continues exactly.
        (straight, 10, 0.0, 1e-4),
        # A 20 m turn: the chord of 10 ms of arc is 0.06 mm off it, a 100 ms chord 6 mm.
        (circle, 100, 1.0, 1e-3),
        (circle, 10, 1.0, 1e-2),
    ],
    ids=["straight", "straight-extrapolated", "turn-100Hz", "turn-10Hz"],
)
def test_a_skewed_scan_comes_back_to_the_unskewed_points(
    scan: npt.NDArray[np.float64], pose: Pose, rate_hz: float, until_s: float, tolerance_m: float
) -> None:
    scan_s = 0.0
    times = sweep_times_ns(scan)
    skewed = skew(scan, times, pose, scan_s)
    moved_by = np.linalg.norm(skewed - scan, axis=1)
    assert moved_by.max() > 0.6  # the skew (0.5 m) and the offset (0.2 m) are there
    tree = TransformTree()
    for tf in tf_samples(pose, scan_s, rate_hz, until_s):
        tree.add(tf)
    assert tree.moving_frame("lidar") == "world"
    motion = scan_motion(
        tree, "lidar", "world", BASE_NS, BASE_NS + IMAGE_DELAY_NS, times, samples=16
    )
    back, largest = apply_motion(skewed.astype(np.float32), motion)
    error = np.linalg.norm(back - scan, axis=1)
    near = np.linalg.norm(scan, axis=1) <= 20
    # Every point within 1 cm at 20 m range (here far tighter; farther, the rotation's
    # error grows with range, as the points' float32 ulp does).
    assert error[near].max() < tolerance_m
    assert np.all(error < tolerance_m * np.maximum(1, np.linalg.norm(scan, axis=1) / 20))
    assert largest == pytest.approx(moved_by.max(), abs=2 * tolerance_m)
    assert motion.sweep_ms == pytest.approx(SWEEP_NS / 1e6, abs=0.01)


def test_a_scan_without_times_moves_as_one_by_the_offset(scan: npt.NDArray[np.float64]) -> None:
    tree = TransformTree()
    for tf in tf_samples(straight, 0.0, 10, 1.0):
        tree.add(tf)
    motion = scan_motion(tree, "lidar", "world", BASE_NS, BASE_NS + IMAGE_DELAY_NS, None)
    back, largest = apply_motion(scan.astype(np.float32), motion)
    # At 10 m/s for 20 ms the LiDAR moved 0.2 m forward: the world stands 0.2 m nearer.
    np.testing.assert_allclose(back - scan, np.tile([-0.2, 0, 0], (len(scan), 1)), atol=1e-5)
    assert largest == pytest.approx(0.2, abs=1e-5) and motion.sweep_ms == 0


def test_non_finite_points_stay_so_and_do_not_count() -> None:
    tree = TransformTree()
    for tf in tf_samples(straight, 0.0, 10, 1.0):
        tree.add(tf)
    xyz = np.array([[10, 0, 0], [np.nan, 0, 0], [0, 10, 0]], np.float32)
    times = np.array([0, 10_000_000, -25_000_000], np.int64)
    motion = scan_motion(tree, "lidar", "world", BASE_NS, BASE_NS, times)
    back, largest = apply_motion(xyz, motion)
    assert np.isnan(back[1]).all()
    assert largest == pytest.approx(0.25, abs=1e-5)  # the third point's 25 ms at 10 m/s


def test_repeated_static_extrinsics_on_tf_are_no_ego_motion() -> None:
    tree = TransformTree()
    for i in range(3):
        tree.add(
            Transform(i * 10**8, "base", "lidar", np.array([1.0, 0, 2]), np.array([0, 0, 0, 1.0]))
        )
    assert tree.moving_frame("lidar") is None
    tree.add(Transform(0, "world", "base", np.zeros(3), np.array([0, 0, 0, 1.0])))
    assert tree.moving_frame("lidar") is None  # one sample: no motion
    tree.add(Transform(10**8, "world", "base", np.array([1.0, 0, 0]), np.array([0, 0, 0, 1.0])))
    assert tree.moving_frame("lidar") == "world"


# ------------------------------------------------------------------ through fuse

W, H = 1242, 375
K = np.array([[720.0, 0, 621], [0, 720.0, 187.5], [0, 0, 1]])
# The camera 'cam' at the LiDAR, looking along its x: cam x = -lidar y, cam y = -lidar z.
R_CAM_LIDAR = np.array([[0.0, -1, 0], [0, 0, -1], [1, 0, 0]])
Q_LIDAR_CAM = (-0.5, 0.5, -0.5, 0.5)  # R_CAM_LIDAR^T as (x, y, z, w), worked by hand
FRAMES = 3


def _texture() -> bytes:
    rng = np.random.default_rng(0)
    img = (rng.random((H, W)) * 255).astype(np.uint8)
    return cv2.imencode(".png", cv2.GaussianBlur(img, (0, 0), 3))[1].tobytes()


def _write(
    path: Path,
    clouds: list[npt.NDArray[np.float32]],
    fields: list[tuple[str, int]],
    *,
    moving: bool = True,
    second: tuple[list[npt.NDArray[np.float32]], list[tuple[str, int]]] | None = None,
) -> Path:
    """Write the rig: /tf (world -> lidar at 10 Hz from the straight trajectory, lidar ->
    cam static), scans on /lidar/points, images on /cam/image 20 ms after them; `second`
    (clouds, fields): a second LiDAR's scans on /lidar2/points, in the same frame."""
    image = _texture()
    tfs = tf_samples(straight, 0.0, 10, FRAMES * 0.1 + 0.5)
    with McapOutput(path) as w:
        static = FrameTransforms()
        static.transforms.append(
            FrameTransform(
                timestamp=timestamp(BASE_NS),
                parent_frame_id="lidar",
                child_frame_id="cam",
                rotation=Quaternion(
                    x=Q_LIDAR_CAM[0], y=Q_LIDAR_CAM[1], z=Q_LIDAR_CAM[2], w=Q_LIDAR_CAM[3]
                ),
            )
        )
        w.write("/tf_static", static, BASE_NS - 10**9)
        for tf in tfs if moving else tfs[:1]:
            msg = FrameTransforms()
            msg.transforms.append(
                FrameTransform(
                    timestamp=timestamp(tf.timestamp_ns),
                    parent_frame_id="world",
                    child_frame_id="lidar",
                    translation=Vector3(x=tf.translation[0], y=0, z=0),
                    rotation=Quaternion(w=1),
                )
            )
            w.write("/tf", msg, tf.timestamp_ns)
        lidars = [("/lidar/points", clouds, fields)]
        if second is not None:
            lidars.append(("/lidar2/points", *second))
        for i in range(len(clouds)):
            t = BASE_NS + i * 10**8
            for topic, topic_clouds, topic_fields in lidars:
                w.write(topic, _cloud(topic_clouds[i], topic_fields, t), t)
            t_img = t + IMAGE_DELAY_NS
            w.write(
                "/cam/image",
                CompressedImage(
                    timestamp=timestamp(t_img), frame_id="cam", format="png", data=image
                ),
                t_img,
            )
            w.write(
                "/cam/calibration",
                CameraCalibration(
                    timestamp=timestamp(t_img),
                    frame_id="cam",
                    width=W,
                    height=H,
                    K=K.ravel().tolist(),
                    P=np.hstack([K, np.zeros((3, 1))]).ravel().tolist(),
                ),
                t_img,
            )
    return path


def _cloud(cloud: npt.NDArray[np.float32], fields: list[tuple[str, int]], t: int) -> PointCloud:
    """Return a PointCloud of frame "lidar" stamped t: `cloud`'s columns are `fields`
    (name, bytes: 4 float32, 8 float64)."""
    offsets = np.cumsum([0] + [size for _, size in fields])
    types = {4: PackedElementField.FLOAT32, 8: PackedElementField.FLOAT64}
    return PointCloud(
        timestamp=timestamp(t),
        frame_id="lidar",
        point_stride=sum(size for _, size in fields),
        data=cloud.tobytes(),
        fields=[
            PackedElementField(name=n, offset=int(o), type=types[size])
            for (n, size), o in zip(fields, offsets, strict=False)
        ],
    )


def _metrics(path: Path) -> list[Any]:
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        return [m for _, _, _, m in reader.iter_decoded_messages(topics=["/fusion/cam/metrics"])]


def _independent(xyz: npt.NDArray[np.float64]) -> tuple[int, float, float]:
    """n_valid, coverage_pct and mean depth of points at the image's stamp, by hand."""
    cam = xyz @ R_CAM_LIDAR.T
    z = cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = K[0, 0] * cam[:, 0] / z + K[0, 2]
        v = K[1, 1] * cam[:, 1] / z + K[1, 2]
    ok = (z > 0) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
    return int(ok.sum()), 100.0 * ok.sum() / len(xyz), float(z[ok].mean())


@pytest.fixture(scope="module")
def rig(scan: npt.NDArray[np.float64], tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """The unskewed scans (each S at its image's stamp) and the skewed ones with a
    Velodyne `time` field, over three frames of the straight drive."""
    root = tmp_path_factory.mktemp("deskew")
    times = sweep_times_ns(scan)
    skewed = [skew(scan, times, straight, i * 0.1) for i in range(FRAMES)]
    xyzi = [("x", 4), ("y", 4), ("z", 4)]
    timed = [
        np.column_stack([s, times / 1e9]).astype(np.float32) for s in skewed
    ]  # float32 seconds from the stamp: ros-drivers/velodyne's convention
    out: dict[str, Any] = {"scan": scan, "skewed": skewed, "root": root}
    out["unskewed"] = _write(root / "unskewed.mcap", [scan.astype(np.float32)] * FRAMES, xyzi)
    out["timed"] = _write(root / "timed.mcap", timed, [*xyzi, ("time", 4)])
    out["untimed"] = _write(root / "untimed.mcap", [s.astype(np.float32) for s in skewed], xyzi)
    return out


def _fuse(rig: dict[str, Any], name: str, deskew: str) -> list[Any]:
    out = rig["root"] / f"{name}-{deskew}-fused.mcap"
    fuse(rig[name], out, FuseOptions(workers=1, deskew=deskew, contamination=None, force=True))
    return _metrics(out)


def test_deskewed_metrics_equal_the_unskewed_scans(rig: dict[str, Any]) -> None:
    reference = _fuse(rig, "unskewed", "auto")
    deskewed = _fuse(rig, "timed", "auto")
    n_valid, coverage, depth = _independent(rig["scan"])
    assert len(reference) == len(deskewed) == FRAMES
    for ref, got in zip(reference, deskewed, strict=True):
        assert (ref.n_valid, ref.coverage_pct) == (n_valid, pytest.approx(coverage, abs=1e-12))
        assert not ref.deskew_applied
        # Exactly: the de-skewed points are within 0.1 mm of S, no point that near the
        # image's border; depths to float32 rounding.
        assert got.n_valid == ref.n_valid and got.coverage_pct == ref.coverage_pct
        assert got.depth_mean_m == pytest.approx(depth, abs=1e-4)
        assert got.depth_rmse_m == pytest.approx(ref.depth_rmse_m, abs=1e-4)
        assert got.deskew_applied
        assert got.deskew_sweep_ms == pytest.approx(100, abs=0.01)
        # The largest move: half a sweep behind the car plus the 20 ms offset, 0.7 m.
        assert got.deskew_max_correction_m == pytest.approx(0.7, abs=1e-3)


def test_skewed_scans_fused_without_deskew_are_where_they_were_measured(
    rig: dict[str, Any],
) -> None:
    off = _fuse(rig, "timed", "off")
    for i, m in enumerate(off):
        n_valid, coverage, _ = _independent(rig["skewed"][i])
        assert (m.n_valid, m.coverage_pct) == (n_valid, pytest.approx(coverage, abs=1e-12))
        assert not m.deskew_applied and m.deskew_max_correction_m == 0
    unskewed = _independent(rig["scan"])[0]
    assert off[0].n_valid != unskewed  # the skew is visible in the metrics


def test_deskew_off_writes_what_a_scan_without_times_gives(rig: dict[str, Any]) -> None:
    """--deskew off ignores the time field: the fused images and annotations are byte for
    byte those of the same scans without it (as fuse wrote before --deskew)."""
    _fuse(rig, "timed", "off")
    _fuse(rig, "untimed", "auto")

    def fused(name: str) -> list[tuple[str, int, bytes]]:
        with (rig["root"] / name).open("rb") as f:
            return [
                (c.topic, m.log_time, m.data)
                for _, c, m in make_reader(f).iter_messages()
                if c.topic.startswith("/fusion/")
            ]

    assert fused("timed-off-fused.mcap") == fused("untimed-auto-fused.mcap")


def test_deskew_on_moves_a_scan_without_times_as_one(rig: dict[str, Any]) -> None:
    on = _fuse(rig, "untimed", "on")
    assert all(m.deskew_applied and m.deskew_sweep_ms == 0 for m in on)
    # 20 ms at 10 m/s.
    assert all(m.deskew_max_correction_m == pytest.approx(0.2, abs=1e-5) for m in on)
    auto = _fuse(rig, "untimed", "auto")
    assert not any(m.deskew_applied for m in auto)


def test_an_unknown_time_convention_warns_once_and_is_not_deskewed(
    rig: dict[str, Any], capsys: pytest.CaptureFixture[str]
) -> None:
    root: Path = rig["root"]
    # The legacy Ouster OS1 `t`, float32: a name known, its type not.
    clouds = [
        np.column_stack([s, sweep_times_ns(rig["scan"]) / 1e9]).astype(np.float32)
        for s in rig["skewed"]
    ]
    path = _write(root / "unknown.mcap", clouds, [("x", 4), ("y", 4), ("z", 4), ("t", 4)])
    out = root / "unknown-fused.mcap"
    assert main(["fuse", str(path), "-o", str(out), "--workers", "1", "--deskew", "on"]) == 0
    err = capsys.readouterr().err
    assert err.count("per-point time field 't' (float32) is of no known convention") == 1
    assert "/lidar/points" in err and "not de-skewed" in err
    # on: no usable times, so the scans move as one, by the 20 ms offset only.
    assert all(m.deskew_max_correction_m == pytest.approx(0.2, abs=1e-5) for m in _metrics(out))


def test_without_ego_motion_nothing_moves_and_on_says_so(
    rig: dict[str, Any], capsys: pytest.CaptureFixture[str]
) -> None:
    root: Path = rig["root"]
    times = sweep_times_ns(rig["scan"])
    clouds = [np.column_stack([s, times / 1e9]).astype(np.float32) for s in rig["skewed"]]
    fields = [("x", 4), ("y", 4), ("z", 4), ("time", 4)]
    path = _write(root / "still.mcap", clouds, fields, moving=False)
    out = root / "still-fused.mcap"
    assert main(["fuse", str(path), "-o", str(out), "--workers", "1", "--deskew", "on"]) == 0
    err = capsys.readouterr().err
    assert err.count("no ego motion") == 1 and "nothing moved" in err
    assert not any(m.deskew_applied for m in _metrics(out))


def _summary_record(path: Path) -> dict[str, Any]:
    """Return the mcapfuse.summary record of a fused file, each value decoded."""
    with path.open("rb") as f:
        (record,) = [r for r in make_reader(f).iter_metadata() if r.name == "mcapfuse.summary"]
    return {k: json.loads(v) for k, v in record.metadata.items()}


def test_the_summary_record_says_which_lidars_were_deskewed_and_why_not(
    rig: dict[str, Any], capsys: pytest.CaptureFixture[str]
) -> None:
    """Two LiDARs, auto: /lidar/points has Velodyne times (its 3 scans moved),
    /lidar2/points the legacy Ouster `t` of no known type (none moved, and why, as the
    warning says it). The summary record has an entry per LiDAR under its topic, the
    report prints it, and rescore keeps it."""
    from mcapfuse.fuse import rescore
    from mcapfuse.report import ReportOptions, report

    root: Path = rig["root"]
    times = sweep_times_ns(rig["scan"]) / 1e9
    timed = [np.column_stack([s, times]).astype(np.float32) for s in rig["skewed"]]
    xyz = [("x", 4), ("y", 4), ("z", 4)]
    path = _write(root / "two.mcap", timed, [*xyz, ("time", 4)], second=(timed, [*xyz, ("t", 4)]))
    out = root / "two-fused.mcap"
    assert main(["fuse", str(path), "-o", str(out), "--workers", "1"]) == 0
    (warning,) = [line for line in capsys.readouterr().err.splitlines() if "/lidar2" in line]
    note = "per-point time field 't' (float32) is of no known convention"
    assert note in warning
    record = _summary_record(out)
    assert set(record) == {"cam", "/lidar/points", "/lidar2/points"}
    assert record["/lidar/points"] == {
        "deskew": {"mode": "auto", "paired": FRAMES, "deskewed": FRAMES, "note": ""}
    }
    second = record["/lidar2/points"]["deskew"]
    assert (second["paired"], second["deskewed"]) == (FRAMES, 0)
    assert note in second["note"] and warning.endswith(second["note"])
    text = report(out).text
    assert "de-skew per LiDAR (--deskew auto)" in text
    assert f"/lidar/points   {FRAMES} of {FRAMES} paired scans moved\n" in text
    assert f"/lidar2/points  0 of {FRAMES} paired scans moved; {second['note']}" in text
    as_json = json.loads(report(out, ReportOptions(json=True)).text)
    assert as_json["/lidar2/points"] == record["/lidar2/points"]
    rescored = root / "two-rescored.mcap"
    rescore(out, rescored)
    again = _summary_record(rescored)
    assert {k: v for k, v in again.items() if k.startswith("/")} == {
        k: v for k, v in record.items() if k.startswith("/")
    }


@pytest.mark.parametrize(
    ("deskew", "moving", "why"),
    [("off", True, "--deskew off"), ("auto", False, "no ego motion"), ("on", False, "no ego")],
)
def test_the_summary_record_says_why_nothing_moved(
    rig: dict[str, Any], deskew: str, moving: bool, why: str
) -> None:
    """Off, and no ego motion on /tf (auto quietly, on with its warning): 0 of 3 moved,
    and why."""
    root: Path = rig["root"]
    times = sweep_times_ns(rig["scan"]) / 1e9
    timed = [np.column_stack([s, times]).astype(np.float32) for s in rig["skewed"]]
    path = _write(
        root / f"still-{deskew}.mcap",
        timed,
        [("x", 4), ("y", 4), ("z", 4), ("time", 4)],
        moving=moving,
    )
    out = root / f"still-{deskew}-fused.mcap"
    fuse(path, out, FuseOptions(workers=1, deskew=deskew, force=True))
    entry = _summary_record(out)["/lidar/points"]["deskew"]
    assert (entry["mode"], entry["paired"], entry["deskewed"]) == (deskew, FRAMES, 0)
    assert entry["note"].startswith(why), entry
