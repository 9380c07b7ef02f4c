"""`fuse` through every lens model: a ROS 2 bag of real KITTI scans whose CameraInfo is a
fisheye (or a pinhole with distortion) gives the metrics of OpenCV's own projection, and
a calibration the camera cannot be projected with is one error line, exit 2, no file."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import DRIVE_0052, RAW_DATE, require
from ros2bag import kitti_camera_pose, write_bag
from test_convert import run_error
from test_fuse import cloud, decoded, write_recording
from test_lens import COEFFICIENTS, K_FISHEYE, in_camera, opencv_pixels, valid_by_hand

from mcapfuse.cli import main
from mcapfuse.fuse import FuseOptions, fuse
from mcapfuse.layout import build_layout
from mcapfuse.types import CameraModel

FRAMES = 2


def expected(scan: Path, T_cam_velo: np.ndarray, camera: CameraModel) -> dict[str, float]:
    """Every depth metric from OpenCV's projection and the valid-field rule by hand."""
    xyz = np.fromfile(scan, np.float32).reshape(-1, 4)[:, :3]
    pts = in_camera(xyz, T_cam_velo)
    front = pts[:, 2] > 0
    uv = np.full((len(pts), 2), np.nan)
    uv[front] = opencv_pixels(pts[front], camera)
    ok = valid_by_hand(pts, uv, camera)
    d = pts[ok, 2]
    n = len(pts)
    return {
        "n_valid": int(ok.sum()),
        "coverage_pct": 100.0 * ok.sum() / n,
        "depth_mean_m": float(d.mean()),
        "depth_rmse_m": float(np.sqrt(np.mean((d - d.mean()) ** 2))),
        "coverage_near_pct": 100.0 * np.sum(d < 20) / n,
        "coverage_mid_pct": 100.0 * np.sum((d >= 20) & (d < 40)) / n,
        "coverage_far_pct": 100.0 * np.sum(d >= 40) / n,
    }


def bag_of(tmp_path: Path, model: str, D: list[float], K: np.ndarray) -> Path:
    T_velo_cam, _ = kitti_camera_pose(RAW_DATE)
    scans = [DRIVE_0052 / f"velodyne_points/data/{i:010d}.bin" for i in range(FRAMES)]
    images = [DRIVE_0052 / f"image_02/data/{i:010d}.png" for i in range(FRAMES)]
    return write_bag(
        tmp_path / "bag",
        scans,
        images,
        T_velo_cam,
        K,
        compressed=True,
        distortion_model=model,
        D=D,
    )


@pytest.mark.parametrize(
    "model", ["equidistant", "kannala_brandt", "rational_polynomial", "plumb_bob"]
)
def test_fused_metrics_equal_opencv_projection(tmp_path: Path, model: str) -> None:
    require(DRIVE_0052)
    T_velo_cam, K_kitti = kitti_camera_pose(RAW_DATE)
    fisheye = model in ("equidistant", "kannala_brandt")
    K = K_FISHEYE if fisheye else K_kitti
    D = COEFFICIENTS[model]
    out = tmp_path / "fused.mcap"
    fuse(bag_of(tmp_path, model, D, K), out, FuseOptions(workers=1))
    metrics = [d for t, _, d in decoded(out, "/fusion/front/metrics")]
    assert len(metrics) == FRAMES
    camera = CameraModel("c", 1242, 375, K, D=np.array(D), distortion_model=model)
    for i, m in enumerate(metrics):
        want = expected(
            DRIVE_0052 / f"velodyne_points/data/{i:010d}.bin", np.linalg.inv(T_velo_cam), camera
        )
        assert m.n_valid == want["n_valid"]
        for name in ("coverage_pct", "coverage_near_pct", "coverage_mid_pct", "coverage_far_pct"):
            assert getattr(m, name) == pytest.approx(want[name], abs=1e-9), name
        assert m.depth_mean_m == pytest.approx(want["depth_mean_m"], abs=1e-6)
        assert m.depth_rmse_m == pytest.approx(want["depth_rmse_m"], abs=1e-6)
    if fisheye:
        # The camera panel shows our points and gives the viewer no fisheye to project.
        (panel,) = [
            c
            for c in build_layout(out)["configById"].values()
            if c.get("imageMode", {}).get("imageTopic", "").startswith("/camera/front/image")
        ]
        assert panel["imageMode"]["annotations"] == {"/fusion/front/points": {"visible": True}}
        assert "calibrationTopic" not in panel["imageMode"] and panel["topics"] == {}
        assert f"{model} lens" in panel["foxglovePanelTitle"]
    # The 3D panel draws a frustum only from a calibration the viewer can model.
    assert (CAMERA_INFO in three_d_topics(out)) is not fisheye


CAMERA_INFO = "/camera/front/camera_info"


def three_d_topics(path: Path) -> set[str]:
    """The topics the layout's 3D panel of `path` shows."""
    (scene,) = [c for p, c in build_layout(path)["configById"].items() if p.startswith("3D!")]
    return set(scene["topics"])


def test_fisheye_with_zero_distortion_is_still_not_given_to_the_viewer(tmp_path: Path) -> None:
    # Lichtblick refuses the model by its name, whatever D holds: a zero D is no different.
    require(DRIVE_0052)
    out = tmp_path / "fused.mcap"
    fuse(bag_of(tmp_path, "equidistant", [0.0] * 4, K_FISHEYE), out, FuseOptions(workers=1))
    (panel,) = [
        c
        for c in build_layout(out)["configById"].values()
        if c.get("imageMode", {}).get("imageTopic", "").startswith("/camera/front/image")
    ]
    assert "calibrationTopic" not in panel["imageMode"] and panel["topics"] == {}
    assert panel["imageMode"]["annotations"] == {"/fusion/front/points": {"visible": True}}
    assert CAMERA_INFO not in three_d_topics(out)


def test_fisheye_without_annotations_gets_the_bare_image(tmp_path: Path) -> None:
    require(DRIVE_0052)
    out = tmp_path / "fused.mcap"
    bag = bag_of(tmp_path, "equidistant", COEFFICIENTS["equidistant"], K_FISHEYE)
    assert main(["fuse", str(bag), "-o", str(out), "--workers", "1", "--views", "overlay"]) == 0
    layout = build_layout(out)
    (panel,) = [
        c
        for c in layout["configById"].values()
        if c.get("imageMode", {}).get("imageTopic", "").startswith("/camera/front/image")
    ]
    assert panel["topics"] == {} and "annotations" not in panel["imageMode"]
    assert "calibrationTopic" not in panel["imageMode"]
    assert "the viewer cannot project the LiDAR" in panel["foxglovePanelTitle"]


BAD: list[tuple[dict[str, Any], str]] = [
    (
        {"distortion_model": "omni", "D": (0.1, 0.0, 0.0, 0.0)},
        "topic '/cam/calibration': unknown distortion_model 'omni' (known: equidistant, fisheye62",
    ),
    (
        {"distortion_model": "equidistant", "D": (0.1, 0.0, 0.0, 0.0, 0.0)},
        "topic '/cam/calibration': equidistant distortion takes 4 coefficients, found 5",
    ),
    (
        {"distortion_model": "plumb_bob", "D": (0.1, 0.0, 0.0)},
        "topic '/cam/calibration': plumb_bob distortion takes 5 coefficients, found 3",
    ),
    ({"K": np.zeros((3, 3))}, "topic '/cam/calibration': camera is uncalibrated"),
    ({"K": np.diag([np.inf, 100.0, 1.0])}, "topic '/cam/calibration': camera is uncalibrated"),
]


@pytest.mark.parametrize(("kwargs", "message"), BAD)
def test_unusable_calibration_is_one_error_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], kwargs: dict[str, Any], message: str
) -> None:
    src = write_recording(tmp_path / "in.mcap", [cloud(), cloud(seed=1)], **kwargs)
    out = tmp_path / "out.mcap"
    line = run_error(capsys, ["fuse", str(src), "-o", str(out), "--workers", "1"])
    assert message in line
    assert not out.exists() and not list(tmp_path.glob(".out.mcap.*"))


def test_unusable_calibration_of_a_camera_not_fused_is_ignored(tmp_path: Path) -> None:
    src = write_recording(tmp_path / "in.mcap", [cloud(), cloud(seed=1)], other=("omni", (0.1,)))
    out = tmp_path / "out.mcap"
    assert main(["fuse", str(src), "-o", str(out), "--workers", "1", "--camera", "/cam/image"]) == 0
    assert len([d for _, _, d in decoded(out, "/fusion/cam/metrics")]) == 2


def test_unusable_calibration_of_a_fused_camera_matched_by_frame_is_an_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # Fused without naming a camera, /other/image is fused too: its calibration counts.
    src = write_recording(tmp_path / "in.mcap", [cloud(), cloud(seed=1)], other=("omni", (0.1,)))
    line = run_error(capsys, ["fuse", str(src), "-o", str(tmp_path / "o.mcap"), "--workers", "1"])
    assert "'/other/calibration': unknown distortion_model 'omni'" in line
    assert not (tmp_path / "o.mcap").exists()
