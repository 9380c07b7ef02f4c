"""Several LiDARs: a rig of two LiDARs cut from KITTI drive 0052's scans (each scan split
by azimuth, each half in its own sensor's frame at its own mount, the extrinsics on
/tf_static) fused with the colour camera. Every figure is checked against OpenCV's
projection of each sensor's points and of their union, counted by hand."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
import pytest
from conftest import DRIVE_0052, RAW_DATE, imdecode, imread, require
from ros2bag import Mount, kitti_camera_pose, write_rig_bag
from test_convert import run_error
from test_fuse import decoded

from mcapfuse.cli import main
from mcapfuse.fuse import FuseOptions, fuse
from mcapfuse.fusion.frame import RenderOptions

W, H = 1242, 375
LEFT, RIGHT = "/lidar_left/points", "/lidar_right/points"


def pose(yaw_deg: float, pitch_deg: float, t: tuple[float, float, float]) -> np.ndarray:
    """Return a 4x4 pose: yaw about z, then pitch about y, at translation t."""
    R_yaw, _ = cv2.Rodrigues(np.array([0.0, 0.0, np.radians(yaw_deg)]))
    R_pitch, _ = cv2.Rodrigues(np.array([0.0, np.radians(pitch_deg), 0.0]))
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R_yaw @ R_pitch, t
    return T


def mounts(**right: object) -> list[Mount]:
    """The rig: the left half of each scan (azimuth 0..180 degrees) on a LiDAR yawed 25
    degrees left, the right half on one yawed 20 degrees right and pitched 3 degrees;
    `right` changes the right one's Mount fields."""
    left_mount = Mount(LEFT, "lidar_left", pose(25.0, 0.0, (0.3, 0.6, 0.1)), 0.0, 180.0)
    fields: dict[str, object] = {
        "topic": RIGHT,
        "frame": "lidar_right",
        "T_velo_sensor": pose(-20.0, 3.0, (0.25, -0.55, -0.08)),
        "azimuth_from": -180.0,
        "azimuth_to": 0.0,
    }
    fields.update(right)
    return [left_mount, Mount(**fields)]  # type: ignore[arg-type]


def rig_bag(tmp_path: Path, frames: int, rig: list[Mount]) -> Path:
    T_velo_cam, K = kitti_camera_pose(RAW_DATE)
    scans = [DRIVE_0052 / f"velodyne_points/data/{i:010d}.bin" for i in range(frames)]
    images = [DRIVE_0052 / f"image_02/data/{i:010d}.png" for i in range(frames)]
    return write_rig_bag(tmp_path / "rig", scans, images, T_velo_cam, K, rig)


def opencv_valid(xyz: npt.NDArray[np.float32], mount: Mount) -> tuple[np.ndarray, np.ndarray]:
    """Return the pixels (M, 2) and depths (M,) of a sensor's points that land in the
    image, by cv2.projectPoints through T_cam_sensor and a count by hand."""
    T_velo_cam, K = kitti_camera_pose(RAW_DATE)
    T = np.linalg.inv(T_velo_cam) @ mount.T_velo_sensor
    rvec, _ = cv2.Rodrigues(T[:3, :3])
    pts = xyz.astype(np.float64)
    z = pts @ T[2, :3] + T[2, 3]
    front = z > 0
    uv = np.full((len(pts), 2), np.nan)
    if front.any():
        uv[front] = cv2.projectPoints(pts[front], rvec, T[:3, 3], K, None)[0].reshape(-1, 2)
    ok = front & (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
    return uv[ok], z[ok]


def sensor_points(i: int, mount: Mount) -> npt.NDArray[np.float32]:
    raw = np.fromfile(DRIVE_0052 / f"velodyne_points/data/{i:010d}.bin", np.float32)
    return mount.points(raw.reshape(-1, 4)[:, :3])


def annotation_pixels(annotations: Any) -> set[tuple[int, int]]:
    """Return the pixels (column, row) of every point of an ImageAnnotations message."""
    return {(int(p.x - 0.5), int(p.y - 0.5)) for g in annotations.points for p in g.points}


FRAMES = 4


def test_two_lidars_equal_opencv_projection_of_each_and_their_union(tmp_path: Path) -> None:
    require(DRIVE_0052)
    rig = mounts()
    out = tmp_path / "fused.mcap"
    fuse(rig_bag(tmp_path, FRAMES, rig), out, FuseOptions(workers=1))
    metrics = [m for _, _, m in decoded(out, "/fusion/front/metrics")]
    points = [m for _, _, m in decoded(out, "/fusion/front/points")]
    overlays = [m for _, _, m in decoded(out, "/fusion/front/overlay")]
    assert len(metrics) == len(points) == len(overlays) == FRAMES
    for i, m in enumerate(metrics):
        assert m.lidar_topic == f"{LEFT}, {RIGHT}"
        assert [c.lidar_topic for c in m.lidars] == [LEFT, RIGHT]
        n_total = n_valid = 0
        depths, pixels = [], []
        for c, mount in zip(m.lidars, rig, strict=True):
            xyz = sensor_points(i, mount)
            uv, z = opencv_valid(xyz, mount)
            assert c.paired and c.sync_offset_ms == 0.0
            assert (c.n_total, c.n_valid) == (len(xyz), len(z)), (i, mount.topic)
            assert c.coverage_pct == pytest.approx(100.0 * len(z) / len(xyz), abs=1e-12)
            assert len(z) > 1000, "each sensor sees the camera's view"
            n_total, n_valid = n_total + len(xyz), n_valid + len(z)
            depths.append(z)
            pixels.append({(int(u), int(v)) for u, v in np.floor(uv)})
        d = np.concatenate(depths)
        assert (m.n_total, m.n_valid) == (n_total, n_valid)
        # The union's coverage: its valid points over its points, not a sum of the two.
        assert m.coverage_pct == pytest.approx(100.0 * n_valid / n_total, abs=1e-12)
        assert m.depth_mean_m == pytest.approx(float(d.mean()), abs=1e-6)
        assert m.depth_rmse_m == pytest.approx(float(np.sqrt(np.mean((d - d.mean()) ** 2))), 1e-6)
        assert m.coverage_near_pct == pytest.approx(100.0 * np.sum(d < 20) / n_total, 1e-12)
        # The points annotation holds exactly the pixels of both sensors' points.
        drawn = annotation_pixels(points[i])
        assert drawn == pixels[0] | pixels[1]
        assert pixels[0] - pixels[1] and pixels[1] - pixels[0]
        # The overlay is drawn over the pixels of each sensor's points (and not elsewhere).
        overlay = imdecode(overlays[i].data).astype(np.int16)
        camera = imread(DRIVE_0052 / f"image_02/data/{i:010d}.png").astype(np.int16)
        changed = np.abs(overlay - camera).sum(axis=2) > 60
        for own in (pixels[0] - pixels[1], pixels[1] - pixels[0]):
            cols, rows = np.array(sorted(own)).T
            assert changed[rows, cols].mean() > 0.9


def test_the_left_sensor_alone_is_fused_with_lidar(tmp_path: Path) -> None:
    """--lidar A fuses A alone (no contributions: one LiDAR); --lidar A --lidar B both."""
    require(DRIVE_0052)
    rig = mounts()
    bag = rig_bag(tmp_path, 2, rig)
    one, both = tmp_path / "one.mcap", tmp_path / "both.mcap"
    assert main(["fuse", str(bag), "-o", str(one), "--workers", "1", "--lidar", LEFT]) == 0
    args = ["fuse", str(bag), "-o", str(both), "--workers", "1", "--lidar", LEFT, "--lidar", RIGHT]
    assert main(args) == 0
    alone = [m for _, _, m in decoded(one, "/fusion/front/metrics")]
    pair = [m for _, _, m in decoded(both, "/fusion/front/metrics")]
    for i, (a, b) in enumerate(zip(alone, pair, strict=True)):
        _, z = opencv_valid(sensor_points(i, rig[0]), rig[0])
        assert a.lidar_topic == LEFT and not a.lidars and a.n_valid == len(z)
        assert [c.lidar_topic for c in b.lidars] == [LEFT, RIGHT]
        assert b.n_valid == sum(c.n_valid for c in b.lidars) > a.n_valid


def test_an_unknown_lidar_is_one_error_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    require(DRIVE_0052)
    bag = rig_bag(tmp_path, 1, mounts())
    out = tmp_path / "fused.mcap"
    line = run_error(
        capsys, ["fuse", str(bag), "-o", str(out), "--lidar", LEFT, "--lidar", "/lidar_rear/points"]
    )
    assert "--lidar /lidar_rear/points: no such topic" in line
    assert not out.exists()


def verdicts(path: Path) -> list[Any]:
    return [m for _, _, m in decoded(path, "/fusion/front/anomaly")]


def test_a_lidar_lost_from_frame_20_is_flagged_and_named_on_every_frame_from_20(
    tmp_path: Path,
) -> None:
    """The right LiDAR publishes nothing from frame 20 of 40: from 20 on its share is
    recorded as 0 points and every frame is flagged, its reason naming it first; no
    frame before 20 is flagged."""
    require(DRIVE_0052)
    rig = mounts(lost_from=20)
    out = tmp_path / "fused.mcap"
    summary = fuse(rig_bag(tmp_path, 40, rig), out, FuseOptions(workers=1))
    assert summary.cameras["front"].fused == 40
    assert summary.cameras["front"].lidar_missing == {RIGHT: 20}
    assert summary.tables["front"]["anomaly"]["lost_lidar_frames"] == 20
    metrics = [m for _, _, m in decoded(out, "/fusion/front/metrics")]
    scores = verdicts(out)
    assert len(metrics) == len(scores) == 40
    for i, (m, v) in enumerate(zip(metrics, scores, strict=True)):
        right = m.lidars[1]
        _, z_left = opencv_valid(sensor_points(i, rig[0]), rig[0])
        assert m.lidars[0].n_valid == len(z_left)
        if i < 20:
            assert right.paired and right.n_valid > 1000
            assert not v.is_anomaly and list(v.lost_lidars) == [], (i, list(v.reasons))
        else:
            assert (right.paired, right.n_total, right.n_valid) == (False, 0, 0)
            assert m.n_valid == len(z_left)  # the frame is fused with the left one alone
            assert v.is_anomaly and list(v.lost_lidars) == [RIGHT], i
            assert v.reasons[0].startswith(f"lidar {RIGHT} n_total=0 (z="), v.reasons[0]


def test_empty_scans_are_fused_as_zero_points_and_flag_the_lidar(tmp_path: Path) -> None:
    require(DRIVE_0052)
    rig = mounts(empty_from=5)
    out = tmp_path / "fused.mcap"
    fuse(rig_bag(tmp_path, 10, rig), out, FuseOptions(workers=1))
    metrics = [m for _, _, m in decoded(out, "/fusion/front/metrics")]
    scores = verdicts(out)
    for i, (m, v) in enumerate(zip(metrics, scores, strict=True)):
        _, z_left = opencv_valid(sensor_points(i, rig[0]), rig[0])
        right = m.lidars[1]
        if i >= 5:
            assert (right.paired, right.n_total, right.coverage_pct) == (True, 0, 0.0)
            assert m.n_valid == len(z_left) and v.is_anomaly and list(v.lost_lidars) == [RIGHT]
        else:
            assert right.n_total > 0 and not v.is_anomaly, (i, list(v.reasons))


def test_a_lidar_without_a_transform_is_left_out_and_reported_once(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    require(DRIVE_0052)
    rig = mounts(tf=False)
    out = tmp_path / "fused.mcap"
    assert main(["fuse", str(rig_bag(tmp_path, 3, rig)), "-o", str(out), "--workers", "1"]) == 0
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if RIGHT in line]
    assert len(lines) == 1, err
    assert "3 of 3 fused frames without LiDAR /lidar_right/points" in lines[0]
    assert "no transform chain from frame 'lidar_right'" in lines[0]
    for i, m in enumerate(decoded(out, "/fusion/front/metrics")):
        _, z_left = opencv_valid(sensor_points(i, rig[0]), rig[0])
        assert m[2].n_valid == len(z_left) and m[2].lidars[1].paired is False


def test_degrade_dropout_names_one_lidar_and_fuse_flags_it(tmp_path: Path) -> None:
    """dropout,sensor=/lidar_right/points drops that LiDAR's scans alone (frames 3-4 of
    10); fuse then records it as lost on those frames, and only there."""
    require(DRIVE_0052)
    bag = rig_bag(tmp_path, 10, mounts())
    out, fused = tmp_path / "degraded.mcap", tmp_path / "fused.mcap"
    condition = f"dropout,sensor={RIGHT},probability=1"
    assert (
        main(["degrade", str(bag), "-o", str(out), "--condition", condition, "--frames", "3:5"])
        == 0
    )
    with out.open("rb") as f:
        from mcap.reader import make_reader

        counts: dict[str, int] = {}
        for _, channel, _ in make_reader(f).iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    assert (counts[LEFT], counts[RIGHT]) == (10, 8)
    fuse(out, fused, FuseOptions(workers=1))
    scores = verdicts(fused)
    lost = [v.frame_index for v in scores if list(v.lost_lidars) == [RIGHT]]
    assert lost == [3, 4]
    assert [v.frame_index for v in scores if v.is_anomaly] == [3, 4]


def degraded_scans(path: Path, topic: str) -> list[npt.NDArray[np.float32]]:
    """Return the xyz (N, 3) of every scan on `topic` of a degraded bag, in log-time order."""
    from mcap.reader import make_reader

    from mcapfuse.recording.decode import decode_message
    from mcapfuse.types import PointCloud

    out = []
    with path.open("rb") as f:
        for s, c, m in make_reader(f).iter_messages(topics=[topic], log_time_order=True):
            cloud = decode_message(s, c, m)
            assert isinstance(cloud, PointCloud), topic
            out.append(np.asarray(cloud.xyz))
    return out


def ground_truth(path: Path) -> list[Any]:
    return [m for _, _, m in decoded(path, "/mcapfuse/ground_truth")]


def test_degrade_occludes_every_lidars_window_counted_by_hand(tmp_path: Path) -> None:
    """With several LiDARs and no --lidar, occlusion (target=lidar, a 60 degree sector
    ahead) takes from each LiDAR's scan the points within 30 degrees of its own +x
    axis: x > 0 and |y| < x tan 30 degrees, counted by hand; the rest stay as recorded,
    in order. Each frame's label names both LiDARs."""
    require(DRIVE_0052)
    rig = mounts()
    bag = rig_bag(tmp_path, FRAMES, rig)
    out = tmp_path / "degraded.mcap"
    condition = "occlusion,target=lidar,sector_deg=60"
    assert main(["degrade", str(bag), "-o", str(out), "--condition", condition]) == 0
    for mount in rig:
        scans = degraded_scans(out, mount.topic)
        assert len(scans) == FRAMES
        for i, got in enumerate(scans):
            xyz = sensor_points(i, mount).astype(np.float64)
            blocked = (xyz[:, 0] > 0) & (np.abs(xyz[:, 1]) < xyz[:, 0] * np.tan(np.radians(30)))
            assert 1000 < blocked.sum() < len(xyz) - 1000, (mount.topic, i)  # both kinds
            assert len(got) == len(xyz) - blocked.sum(), (mount.topic, i)
            np.testing.assert_array_equal(got, xyz[~blocked].astype(np.float32))
    labels = ground_truth(out)
    assert [label.frame_index for label in labels] == list(range(FRAMES))
    for label in labels:
        (c,) = label.conditions
        assert (c.name, list(c.topics)) == ("occlusion", [LEFT, RIGHT])
        assert c.parameters["sector_deg"] == 60


@pytest.mark.parametrize("sensor", [f"{LEFT}+{RIGHT}", "lidar"])
def test_degrade_dropout_of_several_lidars(tmp_path: Path, sensor: str) -> None:
    """dropout,probability=1 on frames 3-4 of 10 drops both LiDARs' scans, named with
    sensor=A+B or, for every LiDAR, sensor=lidar; the images stay; each label counts 2
    scans lost and names both LiDARs; fuse then finds no scan for those images."""
    require(DRIVE_0052)
    bag = rig_bag(tmp_path, 10, mounts())
    out, fused = tmp_path / "degraded.mcap", tmp_path / "fused.mcap"
    condition = f"dropout,sensor={sensor},probability=1"
    argv = ["degrade", str(bag), "-o", str(out), "--condition", condition, "--frames", "3:5"]
    assert main(argv) == 0
    assert [len(degraded_scans(out, t)) for t in (LEFT, RIGHT)] == [8, 8]
    labels = ground_truth(out)
    assert [label.frame_index for label in labels] == [3, 4]
    for label in labels:
        (c,) = label.conditions
        assert list(c.topics) == [LEFT, RIGHT]
        assert (c.parameters["dropped_lidar"], c.parameters["dropped_images"]) == (2, 0)
    summary = fuse(out, fused, FuseOptions(workers=1))
    assert summary.cameras["front"].unpaired == 2
    metrics = [m for _, _, m in decoded(fused, "/fusion/front/metrics")]
    assert [m.frame_index for m in metrics] == [0, 1, 2, 5, 6, 7, 8, 9]


def test_degrade_conditions_each_on_their_lidars(tmp_path: Path) -> None:
    """occlusion (every LiDAR) with dropout,sensor=RIGHT on frames 1-2 of 3: the right
    scans are lost there, the left ones occluded (by hand), and each label names the
    LiDARs each condition changed: occlusion the left alone where the right is lost."""
    require(DRIVE_0052)
    rig = mounts()
    bag = rig_bag(tmp_path, 3, rig)
    out = tmp_path / "degraded.mcap"
    argv = ["degrade", str(bag), "-o", str(out), "--frames", "1:3"]
    argv += ["--condition", "occlusion,target=lidar,sector_deg=60,azimuth_deg=90"]
    argv += ["--condition", f"dropout,sensor={RIGHT},probability=1"]
    assert main(argv) == 0
    assert len(degraded_scans(out, RIGHT)) == 1
    for i, got in enumerate(degraded_scans(out, LEFT)):
        xyz = sensor_points(i, rig[0]).astype(np.float64)
        # Within 30 degrees of +y: y > 0 and |x| < y tan 30 degrees.
        blocked = (xyz[:, 1] > 0) & (np.abs(xyz[:, 0]) < xyz[:, 1] * np.tan(np.radians(30)))
        expected = xyz if i == 0 else xyz[~blocked]
        np.testing.assert_array_equal(got, expected.astype(np.float32))
    for label in ground_truth(out):
        topics = {c.name: list(c.topics) for c in label.conditions}
        assert topics == {"occlusion": [LEFT], "dropout": [RIGHT]}, label.frame_index


def test_degrade_refuses_a_sensor_lidar_left_out(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    require(DRIVE_0052)
    bag = rig_bag(tmp_path, 1, mounts())
    argv = ["degrade", str(bag), "-o", str(tmp_path / "d.mcap")]
    line = run_error(capsys, [*argv, "--lidar", LEFT, "--condition", f"dropout,sensor={RIGHT}"])
    assert f"condition dropout: sensor={RIGHT} names a LiDAR --lidar {LEFT} leaves out" in line
    line = run_error(capsys, [*argv, "--condition", f"dropout,sensor={LEFT}+/lidar_rear/points"])
    assert "sensor=/lidar_rear/points is not a point cloud channel" in line
    line = run_error(capsys, [*argv, "--condition", f"dropout,sensor={LEFT}+lidar"])
    assert f"sensor='{LEFT}+lidar'; expected one of lidar, camera, both or topics" in line
    line = run_error(capsys, [*argv, "--condition", f"dropout,sensor={LEFT}+{LEFT}"])
    assert "expected one of" in line
    assert not (tmp_path / "d.mcap").exists()


def test_layout_and_report_show_each_lidar(tmp_path: Path) -> None:
    """The layout's 3D panel shows both clouds and a Plot panel each LiDAR's coverage;
    the report has a table per LiDAR whose figures are the frames' contributions."""
    require(DRIVE_0052)
    from mcapfuse.layout import build_layout
    from mcapfuse.report import read_fused, summarise, write_csv

    rig = mounts(lost_from=2)
    out = tmp_path / "fused.mcap"
    fuse(rig_bag(tmp_path, 4, rig), out, FuseOptions(workers=1))
    layout = build_layout(out)
    panels = layout["configById"]
    (three_d,) = [c for pid, c in panels.items() if pid.startswith("3D!")]
    assert {LEFT, RIGHT} <= set(three_d["topics"])
    (per_lidar,) = [
        c for c in panels.values() if c.get("foxglovePanelTitle") == "coverage per LiDAR (%)"
    ]
    assert [p["value"] for p in per_lidar["paths"]] == [
        f'/fusion/front/metrics.lidars[:]{{lidar_topic=="{t}"}}.coverage_pct' for t in (LEFT, RIGHT)
    ]
    cameras = read_fused(out).cameras
    (tables,) = summarise(cameras).values()
    left, right = tables["lidars"]
    expected = [len(opencv_valid(sensor_points(i, rig[0]), rig[0])[1]) for i in range(4)]
    assert left["lidar_topic"] == LEFT and left["mean_projected_points"] == np.mean(expected)
    assert (right["frames_without_points"], right["frame_indices_without_points"]) == (2, [2, 3])
    header = write_csv(cameras).splitlines()[0].split(",")
    assert f"lidars[{RIGHT}].n_valid" in header and "lidars" not in header


def test_a_model_trained_on_a_rig_carries_each_lidars_features(tmp_path: Path) -> None:
    """train writes the per-LiDAR features into the model file; fuse --model then flags
    the frames a LiDAR is lost from, naming it."""
    require(DRIVE_0052)
    from mcapfuse.anomaly import load_model
    from mcapfuse.train import train

    clean, lost = tmp_path / "clean", tmp_path / "lost"
    clean.mkdir()
    lost.mkdir()
    reference = clean / "fused.mcap"
    fuse(rig_bag(clean, 10, mounts()), reference, FuseOptions(workers=1))
    model_path = tmp_path / "rig.model.json"
    train([reference], model_path)
    features = load_model(model_path).features
    assert f"lidars[{RIGHT}].n_valid" in features and f"d_lidars[{LEFT}].n_valid" in features
    out = lost / "fused.mcap"
    fuse(rig_bag(lost, 10, mounts(lost_from=8)), out, FuseOptions(workers=1, model=model_path))
    scores = verdicts(out)
    assert [v.frame_index for v in scores if list(v.lost_lidars) == [RIGHT]] == [8, 9]
    assert all(
        v.is_anomaly and v.reasons[0].startswith(f"lidar {RIGHT} n_total=0") for v in scores[8:]
    )
    assert not any(v.is_anomaly for v in scores[:8]), [list(v.reasons) for v in scores[:8]]


@pytest.mark.usefixtures("workers_from_the_start")
def test_two_workers_write_the_bytes_of_one(tmp_path: Path) -> None:
    """Several scans a frame go to the workers through shared memory: the output of two
    workers is that of one, byte for byte."""
    require(DRIVE_0052)
    bag = rig_bag(tmp_path, 6, mounts(lost_from=4))
    one, two = tmp_path / "one.mcap", tmp_path / "two.mcap"
    fuse(bag, one, FuseOptions(workers=1))
    fuse(bag, two, FuseOptions(workers=2))
    assert one.read_bytes() == two.read_bytes()


def test_coloured_points_hold_both_sensors_in_the_first_ones_frame(tmp_path: Path) -> None:
    """With two LiDARs the coloured points are every sensor's points that land in the
    image, expressed in the first LiDAR's frame (its frame_id), each in the camera's
    colour at OpenCV's pixel of it."""
    require(DRIVE_0052)
    rig = mounts()
    out = tmp_path / "fused.mcap"
    views = ("points", "colored_points")
    fuse(rig_bag(tmp_path, 2, rig), out, FuseOptions(workers=1, render=RenderOptions(views=views)))
    clouds = [m for _, _, m in decoded(out, "/fusion/front/colored_points")]
    metrics = [m for _, _, m in decoded(out, "/fusion/front/metrics")]
    assert len(clouds) == len(metrics) == 2
    left = rig[0]
    for i, (cloud, m) in enumerate(zip(clouds, metrics, strict=True)):
        assert cloud.frame_id == left.frame and cloud.point_stride == 16
        raw = np.frombuffer(cloud.data, np.uint8).reshape(-1, 16)
        xyz = raw[:, :12].copy().view(np.float32).reshape(-1, 3)
        rgb = raw[:, 12:15].astype(np.int64)
        assert len(xyz) == m.n_valid == sum(c.n_valid for c in m.lidars)
        # Each sensor's in-image points, moved into the left sensor's frame by hand.
        expected = []
        for mount in rig:
            xyz32 = sensor_points(i, mount)
            pts = xyz32.astype(np.float64)
            M = np.linalg.inv(left.T_velo_sensor) @ mount.T_velo_sensor
            moved = pts @ M[:3, :3].T + M[:3, 3]
            uv, _ = opencv_valid(xyz32, mount)
            expected.append((moved[_in_image(pts, mount)], uv))
        want_xyz = np.concatenate([e[0] for e in expected])
        np.testing.assert_allclose(xyz, want_xyz, atol=2e-4)
        uv = np.floor(np.concatenate([e[1] for e in expected])).astype(np.int64)
        bgr = imread(DRIVE_0052 / f"image_02/data/{i:010d}.png")
        np.testing.assert_array_equal(rgb, bgr[uv[:, 1], uv[:, 0]][:, ::-1].astype(np.int64))


def _in_image(pts: np.ndarray, mount: Mount) -> np.ndarray:
    """Return which of a sensor's points land in the image (opencv_valid's test)."""
    T_velo_cam, K = kitti_camera_pose(RAW_DATE)
    T = np.linalg.inv(T_velo_cam) @ mount.T_velo_sensor
    rvec, _ = cv2.Rodrigues(T[:3, :3])
    z = pts @ T[2, :3] + T[2, 3]
    front = z > 0
    uv = np.full((len(pts), 2), np.nan)
    uv[front] = cv2.projectPoints(pts[front], rvec, T[:3, 3], K, None)[0].reshape(-1, 2)
    inside: npt.NDArray[np.bool_] = (
        front & (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
    )
    return inside


def test_two_lidars_through_a_fisheye_equal_opencvs_fisheye_projection(tmp_path: Path) -> None:
    """The rig seen through an equidistant (Kannala-Brandt) lens: each LiDAR's n_valid,
    and the union's, equal cv2.fisheye.projectPoints of its own points counted by hand."""
    require(DRIVE_0052)
    rig = mounts()
    T_velo_cam, K = kitti_camera_pose(RAW_DATE)
    D = np.array([-0.05, 0.01, -0.002, 0.0005])
    scans = [DRIVE_0052 / f"velodyne_points/data/{i:010d}.bin" for i in range(2)]
    images = [DRIVE_0052 / f"image_02/data/{i:010d}.png" for i in range(2)]
    bag = write_rig_bag(
        tmp_path / "rig", scans, images, T_velo_cam, K, rig, distortion_model="equidistant", D=D
    )
    out = tmp_path / "fused.mcap"
    fuse(bag, out, FuseOptions(workers=1))
    metrics = [m for _, _, m in decoded(out, "/fusion/front/metrics")]
    assert len(metrics) == 2
    for i, m in enumerate(metrics):
        total = 0
        for c, mount in zip(m.lidars, rig, strict=True):
            T = np.linalg.inv(T_velo_cam) @ mount.T_velo_sensor
            pts = sensor_points(i, mount).astype(np.float64)
            z = pts @ T[2, :3] + T[2, 3]
            front = pts[z > 0]  # in front of the lens: under 90 degrees off its axis
            rvec, _ = cv2.Rodrigues(T[:3, :3])
            uv = cv2.fisheye.projectPoints(
                front.reshape(-1, 1, 3), rvec, np.ascontiguousarray(T[:3, 3]), K, D
            )[0].reshape(-1, 2)
            inside = (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
            assert c.n_valid == int(inside.sum()), (i, mount.topic)
            total += int(inside.sum())
        assert m.n_valid == total
