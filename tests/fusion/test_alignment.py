"""Calibration alignment: edge map, depth edges, scores and the drift detector.

Hand-made inputs check the formulas and the sign conventions; the real frames of KITTI
drive 0052 check that the recorded extrinsic scores best, that a 2 degree drift about any
camera axis is flagged and measured, and that clean windows stay quiet.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt
import pytest
from conftest import DRIVE_0052, RAW_DATE, imdecode, imread, require

from mcapfuse.fusion.alignment import (
    EDGE_ALPHA,
    EDGE_GAMMA,
    EDGE_SCALE,
    MIN_RELATIVE_GAIN,
    AlignmentEvidence,
    DriftDetector,
    DriftEstimate,
    EdgeMap,
    alignment_confidence,
    alignment_score,
    axis_rotation,
    depth_discontinuities,
    edge_map,
    edge_strength,
    estimate_drift,
    frame_drift,
    inverse_distance_transform,
    perturbation_scores,
    scan_lines,
)
from mcapfuse.fusion.frame import FrameResult, FrameTask, LidarScan, RenderOptions, fuse_frame
from mcapfuse.geometry import project_points
from mcapfuse.kitti.calibration import read_raw_calib
from mcapfuse.types import CameraModel, FloatArray, Image

ALPHA, GAMMA = 1.0 / 3.0, 0.98


# --- edge map ---------------------------------------------------------------------------


def test_constants_are_levinson_and_thruns() -> None:
    assert pytest.approx(ALPHA) == EDGE_ALPHA
    assert GAMMA == EDGE_GAMMA


def test_inverse_distance_transform_of_one_edge_pixel() -> None:
    E = np.zeros((15, 15), np.uint8)
    E[7, 7] = 200
    D = inverse_distance_transform(E)
    assert D.dtype == np.float32
    assert D[7, 7] == pytest.approx(ALPHA + (1 - ALPHA), abs=1e-4)
    # Chebyshev distance 1 and 2, along the axes and the diagonals alike.
    for row, col in [(7, 8), (6, 7), (8, 8), (6, 6)]:
        assert D[row, col] == pytest.approx((1 - ALPHA) * GAMMA, abs=1e-4)
    for row, col in [(7, 9), (5, 7), (9, 9), (5, 8)]:
        assert D[row, col] == pytest.approx((1 - ALPHA) * GAMMA**2, abs=1e-4)
    assert D[0, 14] == pytest.approx((1 - ALPHA) * GAMMA**7, abs=1e-4)


def test_inverse_distance_transform_equals_the_formula() -> None:
    rng = np.random.default_rng(3)
    E = np.where(rng.random((24, 70)) < 0.02, rng.uniform(0, 255, (24, 70)), 0.0)
    rows, cols = np.mgrid[0:24, 0:70]
    spread = np.zeros(E.shape)
    for r, c in zip(*np.nonzero(E), strict=True):
        distance = np.maximum(np.abs(rows - r), np.abs(cols - c))
        spread = np.maximum(spread, E[r, c] * GAMMA**distance)
    expected = (ALPHA * E + (1 - ALPHA) * spread) / E.max()
    np.testing.assert_allclose(inverse_distance_transform(E), expected, atol=2e-4)


def test_edges_farther_than_127_px_are_ignored() -> None:
    E = np.zeros((1, 300), np.float32)
    E[0, 0] = 1.0
    D = inverse_distance_transform(E)
    assert D[0, 127] == pytest.approx((1 - ALPHA) * GAMMA**127, abs=1e-4)
    assert D[0, 128] == 0.0


def test_edge_strength_is_the_largest_difference_with_a_neighbour() -> None:
    grey = np.full((5, 6), 10, np.uint8)
    grey[:, 3:] = 50
    grey[0, 0] = 13
    E = edge_strength(np.asarray(cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR), np.uint8))
    assert E.dtype == np.uint8
    np.testing.assert_array_equal(E[2], [0, 0, 40, 40, 0, 0])
    assert E[0, 0] == 3 and E[1, 1] == 3 and E[0, 1] == 3


def test_reach_bounds_the_spread() -> None:
    E = np.zeros((1, 100), np.float32)
    E[0, 0] = 1.0
    D = inverse_distance_transform(E, gamma=GAMMA**2, reach=63)
    assert D[0, 63] == pytest.approx((1 - ALPHA) * GAMMA**126, abs=1e-4)
    assert D[0, 64] == 0.0


def test_edge_map_of_a_uniform_image_is_zero_and_bad_input_raises() -> None:
    for scale in (1, 2):
        assert not edge_map(np.full((4, 5, 3), 77, np.uint8), scale=scale).values.any()
    with pytest.raises(ValueError, match="8-bit"):
        edge_map(np.zeros((4, 5), np.float32))
    with pytest.raises(ValueError, match="shape"):
        edge_map(np.zeros((4, 5, 2), np.uint8))
    with pytest.raises(ValueError, match="scale"):
        edge_map(np.zeros((4, 5), np.uint8), scale=0)


@pytest.mark.parametrize("scale", [1, 2])
def test_edge_fraction_is_the_share_of_textured_pixels(scale: int) -> None:
    """A step of 40 grey levels between columns 4 and 5: columns 4 and 5 are textured."""
    image = np.full((10, 10), 100, np.uint8)
    image[:, 5:] = 140
    assert edge_map(image, scale=scale).edge_fraction == pytest.approx(0.2)
    image[:, 5:] = 115  # a step of 15 levels: under EDGE_EVIDENCE_LEVEL (16)
    assert edge_map(image, scale=scale).edge_fraction == 0.0


@pytest.mark.parametrize("shape", [(40, 90), (41, 91)])
def test_half_resolution_edge_map_is_the_formula_on_2x2_blocks(shape: tuple[int, int]) -> None:
    rng = np.random.default_rng(5)
    grey = rng.integers(0, 256, shape, dtype=np.uint8)
    grey = np.asarray(cv2.GaussianBlur(grey, (5, 5), 0), np.uint8)
    E = edge_strength(grey).astype(np.float64)
    h, w = -(-shape[0] // 2), -(-shape[1] // 2)
    padded = np.zeros((2 * h, 2 * w))
    padded[: shape[0], : shape[1]] = E
    blocks = padded.reshape(h, 2, w, 2).max(axis=(1, 3))  # each 2x2 block's strongest edge
    rows, cols = np.mgrid[0:h, 0:w]
    spread = np.zeros(blocks.shape)
    for r, c in zip(*np.nonzero(blocks), strict=True):
        distance = np.maximum(np.abs(rows - r), np.abs(cols - c))
        spread = np.maximum(spread, blocks[r, c] * (GAMMA**2) ** distance)
    expected = (ALPHA * blocks + (1 - ALPHA) * spread) / blocks.max()
    edge = edge_map(grey, scale=2)
    assert (edge.width, edge.height, edge.scale) == (shape[1], shape[0], 2)
    np.testing.assert_allclose(edge.values, expected, atol=2e-4)
    # A pixel samples the cell of its block: the nearest pixel of (5.4, 2.6) is (5, 3).
    inside, values = edge.sample([(5.4, 2.6), (shape[1] - 0.4, 1.0), (-0.6, 1.0)])
    assert inside.tolist() == [0]
    assert values[0] == pytest.approx(float(edge.values[1, 2]))


# --- depth discontinuities --------------------------------------------------------------


def ring_points(
    azimuth_deg: list[float], range_m: list[float], elevation_deg: float = 0.0
) -> npt.NDArray[np.float32]:
    """Return (N, 3) points of one laser at these azimuths and ranges."""
    az = np.radians(azimuth_deg)
    el = math.radians(elevation_deg)
    r = np.asarray(range_m, dtype=np.float64)
    xyz = np.column_stack(
        [r * math.cos(el) * np.cos(az), r * math.cos(el) * np.sin(az), r * math.sin(el)]
    )
    return xyz.astype(np.float32)


def test_depth_weights_on_a_hand_made_scan_line() -> None:
    azimuth = [10.0 + 0.2 * i for i in range(7)]
    xyz = ring_points(azimuth, [10, 10, 6, 6, 10, 9, 9])
    w = depth_discontinuities(xyz, min_weight=0.0)
    # Points 2 and 3 are 4 m in front of a neighbour; point 5 is 1 m in front of one.
    np.testing.assert_allclose(w, [0, 0, 2, 2, 0, 1, 0], atol=1e-5)
    # The default threshold (1.5 m^0.5) keeps only the real depth edges.
    np.testing.assert_allclose(depth_discontinuities(xyz), [0, 0, 2, 2, 0, 0, 0], atol=1e-5)


def test_no_neighbour_across_a_gap_or_a_ring_change() -> None:
    gap = ring_points([10.0, 10.2, 13.0, 13.2], [20, 20, 5, 5])
    assert not depth_discontinuities(gap, min_weight=0.01).any()
    # Stored one after the other, ring 0 ending just before the +x axis and ring 1
    # starting just after it (KITTI's order), at elevations 0.4 degrees apart; each ring
    # sees ranges that vary a little (so no laser offset lines their elevations up).
    step = np.linspace(0.0, 1.0, 25)
    ring0 = ring_points([355.0 + 0.2 * i for i in range(25)], list(20.0 + step), 1.0)
    ring1 = ring_points([0.2 * (i + 1) for i in range(25)], list(5.0 + 0.5 * step**2), 0.6)
    both = np.vstack([ring0, ring1])
    # Each point's weight: its rise to the next one of its own ring (ranges increase).
    rise = np.concatenate([np.full(24, 1 / 24), [0], 0.5 * np.diff(step**2), [0]])
    by_ring = depth_discontinuities(both, ring=np.repeat([0, 1], 25), min_weight=0.0)
    np.testing.assert_allclose(by_ring, np.sqrt(rise), atol=1e-3)
    found = scan_lines(both)
    assert (found.count, found.source) == (2, "elevation")
    np.testing.assert_array_equal(found.line, np.repeat([1, 0], 25))  # numbered upwards
    np.testing.assert_array_equal(depth_discontinuities(both, min_weight=0.0), by_ring)
    # Told they are one laser, the last point of ring 0 and the first of ring 1 are
    # neighbours, 16 m apart in range.
    one_laser = depth_discontinuities(both, ring=np.zeros(50), min_weight=0.01)
    assert one_laser.max() == pytest.approx(math.sqrt(16), abs=1e-3)


def test_ring_field_gives_the_same_weights_in_any_order() -> None:
    rng = np.random.default_rng(5)
    rings = []
    for laser in range(3):
        ranges = np.repeat(rng.uniform(3, 40, 12), 10)  # steps every 10 points
        azimuth = list(10.0 + 0.2 * np.arange(ranges.size))
        rings.append(ring_points(azimuth, list(ranges), elevation_deg=-laser))
    xyz = np.vstack(rings)
    ring = np.repeat(np.arange(3), 120)
    stored = depth_discontinuities(xyz, ring=ring)
    assert np.count_nonzero(stored) > 10
    order = rng.permutation(xyz.shape[0])
    shuffled = depth_discontinuities(xyz[order], ring=ring[order])
    np.testing.assert_array_equal(shuffled, stored[order])
    # Without ring numbers the lines are found from the elevations, in any order alike.
    np.testing.assert_array_equal(depth_discontinuities(xyz[order]), stored[order])
    np.testing.assert_array_equal(scan_lines(xyz[order]).line, 2 - ring[order])


def test_nonfinite_points_weigh_nothing() -> None:
    xyz = ring_points([10.0 + 0.2 * i for i in range(6)], [10, 10, 10, 4, 10, 10])
    xyz[2] = np.nan
    w = depth_discontinuities(xyz, min_weight=0.0)
    assert w[2] == 0.0
    assert w[3] == pytest.approx(math.sqrt(6))  # compared with point 4, and 1 across the NaN
    assert not depth_discontinuities(np.zeros((0, 3), np.float32)).any()
    with pytest.raises(ValueError, match="ring numbers"):
        depth_discontinuities(xyz, ring=[0, 0])


# --- scores -----------------------------------------------------------------------------


def test_alignment_score_is_the_weighted_mean_of_the_edge_map() -> None:
    values = np.arange(20, dtype=np.float32).reshape(4, 5) / np.float32(20)
    edge = EdgeMap(values, scale=1, width=5, height=4)
    uv = [(1.2, 2.4), (3.6, 0.4), (-3.0, 1.0), (np.nan, 1.0), (4.4, 3.4)]
    w = [1.0, 3.0, 5.0, 7.0, 0.0]
    expected = (1.0 * values[2, 1] + 3.0 * values[0, 4]) / 4.0
    assert alignment_score(edge, uv, w) == pytest.approx(expected)
    assert alignment_score(edge, np.zeros((0, 2)), np.zeros(0)) == 0.0
    assert alignment_score(edge, [(-1.0, -1.0)], [1.0]) == 0.0
    with pytest.raises(ValueError, match="weights"):
        alignment_score(edge, uv, w[:2])


def test_axis_rotation_is_right_handed() -> None:
    R = axis_rotation(2, 90.0)
    np.testing.assert_allclose(R[:3, :3] @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(axis_rotation(0, 90.0)[:3, :3] @ [0, 1, 0], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(axis_rotation(1, 90.0)[:3, :3] @ [0, 0, 1], [1, 0, 0], atol=1e-12)
    with pytest.raises(ValueError, match="axis"):
        axis_rotation(3, 1.0)


def synthetic_scene(camera: CameraModel) -> tuple[EdgeMap, npt.NDArray[np.float64]]:
    """Return the edge map of an image of rectangles and 3D points on its edges (camera frame)."""
    rng = np.random.default_rng(11)
    image = np.zeros((camera.height, camera.width), np.uint8)
    for _ in range(25):
        x, y = rng.integers(0, camera.width - 40), rng.integers(0, camera.height - 40)
        w, h = rng.integers(15, 120), rng.integers(15, 120)
        cv2.rectangle(
            image, (int(x), int(y)), (int(x + w), int(y + h)), int(rng.integers(60, 255)), -1
        )
    E = edge_strength(image)
    rows, cols = np.nonzero(E > 30)
    pick = rng.choice(rows.size, 800, replace=False)
    pixels = np.column_stack([cols[pick], rows[pick], np.ones(800)])
    depth = rng.uniform(5, 30, 800)[:, None]
    xyz = depth * (pixels @ np.linalg.inv(camera.K).T)
    edge = EdgeMap(inverse_distance_transform(E), scale=1, width=camera.width, height=camera.height)
    return edge, xyz


@pytest.mark.parametrize("axis", [0, 1, 2])
@pytest.mark.parametrize("drift_deg", [0.0, 1.0, -1.5])
def test_perturbation_scores_peak_where_the_rotation_undoes_a_drift(
    camera: CameraModel, axis: int, drift_deg: float
) -> None:
    edge, xyz = synthetic_scene(camera)
    T_recorded = axis_rotation(axis, drift_deg)  # LiDAR frame = camera frame, then drifted
    scores = perturbation_scores(edge, xyz, np.ones(len(xyz)), T_recorded, camera)
    assert scores.shape == (3, 9)
    assert np.all(scores[:, 4] == scores[0, 4])  # the centre column: the recorded extrinsic
    assert (np.argmax(scores[axis]) - 4) * 0.5 == pytest.approx(-drift_deg, abs=0.5)
    estimate = estimate_drift(scores)
    assert estimate.axis_errors_deg[axis] == pytest.approx(drift_deg, abs=0.25)
    assert estimate.extrinsic_error_deg == pytest.approx(abs(drift_deg), abs=0.25)
    assert estimate.suspect == (drift_deg != 0.0)


def test_perturbation_scores_count_points_that_a_rotation_brings_into_view(
    camera: CameraModel,
) -> None:
    edge, xyz = synthetic_scene(camera)
    # At the recorded extrinsic the scene is turned 8 deg, its left part out of view; the
    # column that turns it back must score every point, as a plain projection does.
    T = axis_rotation(1, 8.0)
    w = np.ones(len(xyz))
    scores = perturbation_scores(edge, xyz, w, T, camera, step_deg=2.0, steps=4)
    back = project_points(xyz, np.eye(4), camera)
    assert back.index.size == len(xyz)
    assert scores[1, 0] == pytest.approx(alignment_score(edge, back.uv, w))


def test_perturbation_scores_equal_scoring_each_rotated_extrinsic(camera: CameraModel) -> None:
    """The batched rectified path equals projecting with each rotated extrinsic in turn."""
    edge, xyz = synthetic_scene(camera)
    # A camera with a baseline in P (as KITTI's right cameras) and a tilted extrinsic.
    P = np.hstack([camera.K, [[-380.0], [2.0], [0.004]]])
    stereo = CameraModel("right", camera.width, camera.height, camera.K, P=P)
    T = axis_rotation(0, 0.7) @ axis_rotation(2, -0.4)
    T[:3, 3] = [0.3, -0.1, 0.05]
    w = np.random.default_rng(2).uniform(1.5, 4.0, len(xyz))
    scores = perturbation_scores(edge, xyz, w, T, stereo, step_deg=0.75, steps=3)
    for axis in range(3):
        for k in range(-3, 4):
            proj = project_points(xyz, axis_rotation(axis, 0.75 * k) @ T, stereo)
            want = alignment_score(edge, proj.uv, w[proj.index])
            assert scores[axis, k + 3] == pytest.approx(want, rel=1e-9), (axis, k)


# --- drift estimate and detector -----------------------------------------------------------


def scores_peaked_at(
    offsets_deg: tuple[float, float, float], depth: float = 0.1
) -> npt.NDArray[np.float64]:
    """Return (3, 9) parabolic scores (step 0.5 deg) peaked at these offsets, 1 at the centre."""
    grid = 0.5 * np.arange(-4, 5)
    return np.array([1.0 - depth * ((grid - o) ** 2 - o**2) for o in offsets_deg])


def test_estimate_drift_refines_the_peak_with_a_parabola() -> None:
    estimate = estimate_drift(scores_peaked_at((0.8, 0.0, 0.0)))
    np.testing.assert_allclose(estimate.axis_errors_deg, [-0.8, 0.0, 0.0], atol=1e-9)
    assert estimate.extrinsic_error_deg == pytest.approx(0.8)
    assert estimate.relative_gain == pytest.approx(0.1 * (0.8**2 - 0.2**2))
    assert estimate.suspect


def test_estimate_drift_is_bounded_by_the_range_and_quiet_on_target() -> None:
    far = estimate_drift(scores_peaked_at((-3.0, 0.0, 0.0)))
    assert far.axis_errors_deg[0] == pytest.approx(2.0)
    on_target = estimate_drift(scores_peaked_at((0.1, -0.2, 0.0)))
    assert not on_target.suspect
    assert on_target.relative_gain == 0.0
    flat = estimate_drift(np.ones((3, 9)))
    assert (flat.extrinsic_error_deg, flat.suspect) == (0.0, False)
    with pytest.raises(ValueError, match="shape"):
        estimate_drift(np.ones((3, 8)))


def test_estimate_drift_ignores_axes_that_gain_a_small_share() -> None:
    scores = scores_peaked_at((1.5, 0.0, 0.0))
    scores[2] = scores_peaked_at((0.0, 0.0, -1.0), depth=0.004)[2]  # a weak roll row
    estimate = estimate_drift(scores)
    assert estimate.axis_errors_deg[0] == pytest.approx(-1.5)
    assert estimate.axis_errors_deg[2] == 0.0
    assert estimate_drift(scores, min_gain_share=0.0).axis_errors_deg[2] == pytest.approx(1.0)


def test_estimate_drift_thresholds() -> None:
    small = scores_peaked_at((0.6, 0.0, 0.0), depth=0.002)  # gain ~0.07 %
    assert not estimate_drift(small).suspect
    assert estimate_drift(small, min_relative_gain=0.0005).suspect
    assert not estimate_drift(scores_peaked_at((0.4, 0.0, 0.0))).suspect  # error below 0.5


def test_estimate_at_the_end_of_the_range_says_so() -> None:
    assert estimate_drift(scores_peaked_at((-3.0, 0.0, 0.0))).at_limit
    assert not estimate_drift(scores_peaked_at((1.5, 0.0, 0.0))).at_limit
    assert not estimate_drift(np.ones((3, 9))).at_limit


def _estimate(error_deg: float, gain: float) -> DriftEstimate:
    return DriftEstimate(error_deg, np.array([error_deg, 0.0, 0.0]), True, gain, 10)


@pytest.mark.parametrize(
    ("points", "fraction", "error_deg", "gain", "confidence", "why"),
    [
        (100, 0.02, 0.3, 0.0, 0.5, "ok"),  # every kind at its threshold
        (400, 0.5, 1.2, 0.12, 1.0, "ok"),
        (60, 0.5, 0.3, 0.0, 0.3, "sparse LiDAR (60 depth edges in view, 100 wanted)"),
        (400, 0.005, 0.3, 0.0, 0.125, "textureless image (0.5 % textured, 2 % wanted)"),
        (400, 0.5, 1.5, 0.015, 0.25, "flat alignment (best rotation gains 1.5 %, 3 % wanted)"),
        (400, 0.5, 0.4, 0.001, 1.0, "ok"),  # under 0.5 degrees: no gain needed
    ],
)
def test_alignment_confidence_is_the_least_evidence_over_twice_its_threshold(
    points: int,
    fraction: float,
    error_deg: float,
    gain: float,
    confidence: float,
    why: str,
) -> None:
    # The median over the window: one frame far off does not move it.
    evidence = [AlignmentEvidence(points, fraction)] * 4 + [AlignmentEvidence(0, 0.0)]
    score, reason = alignment_confidence(_estimate(error_deg, gain), evidence)
    assert score == pytest.approx(confidence)
    assert reason == why


def test_weak_evidence_gives_no_estimate_and_no_suspect() -> None:
    window = [scores_peaked_at((1.5, 0.0, 0.0))] * 10  # a clear 1.5 degree pitch error
    strong = frame_drift(window, window[0], min_frames=6, evidence=[AlignmentEvidence(400, 0.3)])
    assert strong.suspect and strong.extrinsic_error_deg == pytest.approx(1.5)
    assert (strong.confidence, strong.evidence) == (1.0, "ok")
    weak = frame_drift(window, window[0], min_frames=6, evidence=[AlignmentEvidence(30, 0.3)])
    assert math.isnan(weak.extrinsic_error_deg) and not weak.suspect
    assert weak.confidence == pytest.approx(0.15) and weak.evidence.startswith("sparse LiDAR")


def test_drift_detector_sums_the_last_window_frames() -> None:
    detector = DriftDetector(window=3)
    drifted, clean = scores_peaked_at((1.0, 0.0, 0.0)), scores_peaked_at((0.0, 0.0, 0.0))
    first = detector.update(drifted)
    assert first.frames == 1 and not first.suspect  # too few frames yet
    assert first.axis_errors_deg[0] == pytest.approx(-1.0)
    detector.update(drifted)
    assert detector.update(drifted).suspect
    for _ in range(2):
        detector.update(clean)
    assert detector.update(clean).extrinsic_error_deg == 0.0
    with pytest.raises(ValueError, match="shape"):
        detector.update(np.ones((3, 5)))
    with pytest.raises(ValueError, match="window"):
        DriftDetector(window=0)


# --- real KITTI frames ------------------------------------------------------------------

WINDOW = 10
FRAMES = 40


@dataclass(frozen=True)
class KittiFrames:
    camera: CameraModel
    T_cam_lidar: FloatArray
    edges: list[EdgeMap]
    points: list[tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]]

    def scores(self, T_cam_lidar: FloatArray) -> list[FloatArray]:
        return [
            perturbation_scores(edge, xyz, w, T_cam_lidar, self.camera)
            for edge, (xyz, w) in zip(self.edges, self.points, strict=True)
        ]


@pytest.fixture(scope="module")
def kitti() -> KittiFrames:
    """The 40 frames of drive 0052 (image_02 and velodyne) as edge maps and depth edges."""
    require(DRIVE_0052)
    calib = read_raw_calib(RAW_DATE)
    K = calib.K("02")
    camera = CameraModel("camera_color_left", 1242, 375, K, P=np.hstack([K, np.zeros((3, 1))]))
    edges, points = [], []
    for i in range(FRAMES):
        image = imread(DRIVE_0052 / f"image_02/data/{i:010d}.png")
        scan = np.fromfile(DRIVE_0052 / f"velodyne_points/data/{i:010d}.bin", np.float32)
        xyz = scan.reshape(-1, 4)[:, :3]
        w = depth_discontinuities(xyz)
        edges.append(edge_map(image, scale=EDGE_SCALE))  # as the fuse pass does
        points.append((xyz[w > 0], w[w > 0]))
    return KittiFrames(camera, calib.T_cam_velo("02"), edges, points)


def test_recorded_extrinsic_scores_best_on_clean_frames(kitti: KittiFrames) -> None:
    scores = np.array(kitti.scores(kitti.T_cam_lidar))
    first = scores[:WINDOW].sum(axis=0)
    np.testing.assert_array_equal(np.argmax(first, axis=1), [4, 4, 4])
    # Over the later frames the best yaw and roll move by at most one step (0.5 deg).
    for start in range(0, FRAMES, WINDOW):
        best = np.argmax(scores[start : start + WINDOW].sum(axis=0), axis=1)
        assert np.all(np.abs(best - 4) <= 1), (start, best)


def test_clean_windows_are_not_suspect(kitti: KittiFrames) -> None:
    detector = DriftDetector(window=WINDOW)
    estimates = [detector.update(s) for s in kitti.scores(kitti.T_cam_lidar)]
    assert not any(e.suspect for e in estimates)
    assert max(e.extrinsic_error_deg for e in estimates[WINDOW - 1 :]) < 0.5


@pytest.mark.parametrize("axis", [0, 1, 2])
@pytest.mark.parametrize("drift_deg", [2.0, -2.0])
def test_two_degree_drift_about_each_axis_is_detected(
    kitti: KittiFrames, axis: int, drift_deg: float
) -> None:
    scores = kitti.scores(axis_rotation(axis, drift_deg) @ kitti.T_cam_lidar)
    for start in range(0, FRAMES, WINDOW):
        detector = DriftDetector(window=WINDOW)
        for s in scores[start : start + WINDOW]:
            estimate = detector.update(s)
        assert estimate.suspect, (start, estimate)
        assert estimate.extrinsic_error_deg == pytest.approx(2.0, abs=0.75), (start, estimate)
        assert estimate.axis_errors_deg[axis] == pytest.approx(drift_deg, abs=0.75)


def _fused(
    i: int, kitti: KittiFrames, xyz: npt.NDArray[np.float32], ring: npt.NDArray[np.float32] | None
) -> tuple[FrameResult, EdgeMap]:
    """Fuse frame i of drive 0052 with these points; return the result and the edge map."""
    png = (DRIVE_0052 / f"image_02/data/{i:010d}.png").read_bytes()
    task = FrameTask(
        camera="02",
        frame_index=i,
        image=Image(timestamp_ns=0, frame_id="cam", encoding="png", data=png),
        scans=(LidarScan("velo", xyz, None, kitti.T_cam_lidar, 0.0, ring=ring),),
        model=kitti.camera,
        options=RenderOptions(),
    )
    edge = edge_map(imdecode(png), scale=EDGE_SCALE)
    return fuse_frame(task), edge


def test_fused_frame_scores_equal_those_of_the_whole_scan(kitti: KittiFrames) -> None:
    """fuse_frame looks for depth edges near the camera's view only: with a ring field,
    the very scores of the whole scan; without, those of the lines it finds there, within
    2 % of the whole scan's (ring field's)."""
    for i in (0, 17, 39):
        xyz = _scan(i)
        ring = _kitti_rings(xyz).astype(np.float32)
        fused, edge = _fused(i, kitti, xyz, ring)
        w = depth_discontinuities(xyz, ring=ring)  # over the whole scan
        whole = perturbation_scores(edge, xyz[w > 0], w[w > 0], kitti.T_cam_lidar, kitti.camera)
        np.testing.assert_allclose(fused.alignment, whole, rtol=1e-12)
        # The evidence: the depth edges that land in the image, counted by projecting them.
        inside = project_points(xyz[w > 0], kitti.T_cam_lidar, kitti.camera).index.size
        assert (fused.evidence.edge_points, fused.evidence.edge_fraction) == (
            inside,
            edge.edge_fraction,
        )
        # The rings near the view: not the lowest (the ground under the car) nor all 64.
        assert 50 <= fused.evidence.scan_lines < 64 and fused.evidence.line_fraction == 1.0
        found, _ = _fused(i, kitti, xyz, None)
        np.testing.assert_allclose(found.alignment, whole, rtol=0.02)
        assert 0.9 * fused.evidence.scan_lines <= found.evidence.scan_lines
        assert found.evidence.scan_lines <= 1.3 * fused.evidence.scan_lines
        assert 0.85 < found.evidence.line_fraction < 1.0


def _evidence(kitti: KittiFrames, T_cam_lidar: FloatArray) -> list[AlignmentEvidence]:
    """Each frame's depth-edge points in the image and textured share, counted here."""
    return [
        AlignmentEvidence(
            project_points(xyz, T_cam_lidar, kitti.camera).index.size, edge.edge_fraction
        )
        for edge, (xyz, _) in zip(kitti.edges, kitti.points, strict=True)
    ]


def _centred(scores: list[FloatArray], evidence: list[AlignmentEvidence]) -> list[DriftEstimate]:
    """Each frame's estimate from the window of 10 frames centred on it, as fuse does."""
    half = WINDOW // 2
    out = []
    for n in range(len(scores)):
        frames = range(max(0, n - half), min(len(scores), n + half))
        out.append(
            frame_drift(
                [scores[i] for i in frames],
                scores[n],
                min_frames=half + 1,
                evidence=[evidence[i] for i in frames],
            )
        )
    return out


def _scan(i: int) -> npt.NDArray[np.float32]:
    """Return frame i's (N, 3) points of drive 0052, as stored."""
    scan = np.fromfile(DRIVE_0052 / f"velodyne_points/data/{i:010d}.bin", np.float32)
    return scan.reshape(-1, 4)[:, :3]


def _kitti_rings(xyz: npt.NDArray[np.float32]) -> npt.NDArray[np.int64]:
    """Return each point's laser ring in a KITTI scan as stored: ring after ring, each a
    counter-clockwise turn from the +x axis, so a new ring starts where the azimuth
    (in [0, 2 pi)) drops by more than half a turn."""
    azimuth = np.arctan2(xyz[:, 1].astype(np.float64), xyz[:, 0])
    azimuth[azimuth < 0] += 2 * np.pi
    return np.concatenate([[0], np.cumsum(np.diff(azimuth) < -np.pi)])


def _ring_subset(xyz: npt.NDArray[np.float32], every: int) -> npt.NDArray[np.float32]:
    """Keep every `every`-th laser ring of a KITTI scan (firing order: a ring per turn)."""
    kept: npt.NDArray[np.float32] = xyz[_kitti_rings(xyz) % every == 0]
    return kept


def test_clean_frames_have_confident_small_estimates(kitti: KittiFrames) -> None:
    evidence = _evidence(kitti, kitti.T_cam_lidar)
    assert 200 < np.median([e.edge_points for e in evidence]) < 400
    estimates = _centred(kitti.scores(kitti.T_cam_lidar), evidence)
    assert all(e.confidence >= 0.5 and e.extrinsic_error_deg < 0.5 for e in estimates)
    assert not any(e.suspect for e in estimates)


@pytest.mark.parametrize("weakness", ["16 rings", "32 rings", "blurred"])
def test_correct_calibration_never_reads_a_degree_without_saying_it_is_weak(
    kitti: KittiFrames, weakness: str
) -> None:
    """Issue 11: sparse LiDAR or textureless images must not give a confident error."""
    frames = kitti
    if weakness == "blurred":
        edges = []
        for i in range(FRAMES):
            image = imread(DRIVE_0052 / f"image_02/data/{i:010d}.png")
            blurred = np.asarray(cv2.GaussianBlur(image, (0, 0), 8), np.uint8)
            edges.append(edge_map(blurred, scale=EDGE_SCALE))
        frames = KittiFrames(kitti.camera, kitti.T_cam_lidar, edges, kitti.points)
    else:
        points = []
        for i in range(FRAMES):
            scan = np.fromfile(DRIVE_0052 / f"velodyne_points/data/{i:010d}.bin", np.float32)
            xyz = _ring_subset(scan.reshape(-1, 4)[:, :3], 4 if weakness == "16 rings" else 2)
            w = depth_discontinuities(xyz)
            points.append((xyz[w > 0], w[w > 0]))
        frames = KittiFrames(kitti.camera, kitti.T_cam_lidar, kitti.edges, points)
    evidence = _evidence(frames, frames.T_cam_lidar)
    estimates = _centred(frames.scores(frames.T_cam_lidar), evidence)
    for n, e in enumerate(estimates):
        assert not e.suspect, (n, e)
        if e.confidence >= 0.5:
            assert e.extrinsic_error_deg < 1.0, (n, e)
        else:
            assert math.isnan(e.extrinsic_error_deg) and e.evidence != "ok", (n, e)
    weak = sum(e.confidence < 0.5 for e in estimates)
    if weakness != "32 rings":  # 150 depth edges in view: enough on these frames
        assert weak == FRAMES, [e.evidence for e in estimates]


@pytest.mark.parametrize(("drift_deg", "at_limit"), [(1.0, False), (2.5, True)])
def test_drift_from_mid_drive_on_is_caught_on_every_frame_after_the_first_few(
    kitti: KittiFrames, drift_deg: float, at_limit: bool
) -> None:
    """A drift that starts at frame 20 and stays: suspect from frame 22 on, none before.

    Beyond the searched range (2 degrees) the error is the bound, and not confident."""
    drifted = axis_rotation(1, drift_deg) @ kitti.T_cam_lidar
    scores = kitti.scores(kitti.T_cam_lidar)[:20] + kitti.scores(drifted)[20:]
    evidence = _evidence(kitti, kitti.T_cam_lidar)[:20] + _evidence(kitti, drifted)[20:]
    estimates = _centred(scores, evidence)
    assert not any(e.suspect for e in estimates[:20])
    for n, e in enumerate(estimates[22:], start=22):
        assert e.suspect, (n, e)
        if at_limit:
            assert e.confidence == 0.25 and e.evidence.startswith("at the search limit"), (n, e)
        else:
            assert e.confidence >= 0.5 and e.evidence == "ok", (n, e)
        assert e.extrinsic_error_deg == pytest.approx(min(drift_deg, 2.0), abs=0.6), (n, e)
        assert e.at_limit == at_limit, (n, e)


# --- scan lines whatever the storage order (issue 17) ---------------------------------


def _frames_from(
    kitti: KittiFrames,
    points: list[npt.NDArray[np.float32]],
    rings: list[npt.NDArray[np.int64]] | None = None,
) -> KittiFrames:
    """Return drive 0052's frames with these scans' depth edges (found with `rings`)."""
    edges = []
    for n, xyz in enumerate(points):
        w = depth_discontinuities(xyz, ring=None if rings is None else rings[n])
        edges.append((xyz[w > 0], w[w > 0]))
    return KittiFrames(kitti.camera, kitti.T_cam_lidar, kitti.edges, edges)


def _estimates(frames: KittiFrames, T_cam_lidar: FloatArray) -> list[DriftEstimate]:
    return _centred(frames.scores(T_cam_lidar), _evidence(frames, T_cam_lidar))


def _firing_order(ring: npt.NDArray[np.int64]) -> npt.NDArray[np.intp]:
    """Return the order that interleaves the rings: point i of ring 0, of ring 1, ..."""
    within = np.arange(ring.size) - np.searchsorted(ring, ring)  # index within its ring
    return np.lexsort((ring, within))


def test_scan_lines_found_from_the_elevations_are_kittis_lasers() -> None:
    """Brute-force count: each line's points are (nearly all) one laser's, for 64, 32
    and 16 lasers; shuffling the points shuffles the lines alike."""
    require(DRIVE_0052)
    rng = np.random.default_rng(17)
    for i in (0, 20, 39):
        xyz = _scan(i)
        ring = _kitti_rings(xyz)
        assert ring.max() == 63
        for every in (1, 2, 4):
            keep = ring % every == 0
            lines = scan_lines(xyz[keep])
            lasers = ring[keep]
            majority = sum(np.bincount(lasers[lines.line == k]).max() for k in range(lines.count))
            assert majority / lasers.size > 0.95, (i, every, majority / lasers.size)
            assert 0.9 * 64 / every <= lines.count <= 1.3 * 64 / every, (i, every, lines.count)
            assert lines.on_line_fraction > 0.85
            order = rng.permutation(lasers.size)
            np.testing.assert_array_equal(scan_lines(xyz[keep][order]).line, lines.line[order])


@pytest.mark.parametrize("storage", ["shuffled", "firing order"])
def test_storage_order_does_not_move_the_estimate(kitti: KittiFrames, storage: str) -> None:
    """The same points stored in another order: the very same estimates, clean or drifted."""
    rng = np.random.default_rng(3)
    points = []
    for i in range(FRAMES):
        xyz = _scan(i)
        if storage == "shuffled":
            order = rng.permutation(xyz.shape[0])
        else:
            order = _firing_order(_kitti_rings(xyz))
            assert np.all(np.diff(_kitti_rings(xyz)[order][:64]) == 1)  # ring after ring
        points.append(xyz[order])
    stored = _frames_from(kitti, points)
    for T in (kitti.T_cam_lidar, axis_rotation(1, 1.5) @ kitti.T_cam_lidar):
        ordered, other = _estimates(kitti, T), _estimates(stored, T)
        for n, (a, b) in enumerate(zip(ordered, other, strict=True)):
            np.testing.assert_array_equal(a.axis_errors_deg, b.axis_errors_deg, err_msg=str(n))
            assert (a.suspect, a.confidence, a.evidence) == (b.suspect, b.confidence, b.evidence)


@pytest.mark.parametrize("every", [1, 2, 4])
def test_ring_field_and_recovered_lines_give_the_same_estimate(
    kitti: KittiFrames, every: int
) -> None:
    """64, 32 and 16 rings (KITTI's rings from its storage order's azimuth wraps): the
    estimates with the ring field and from the elevations agree within 0.1 degrees, or
    are both no estimate (16 rings: sparse). On 32 rings 3 clean frames' roll differs by
    up to 0.65 degrees where neither gains MIN_RELATIVE_GAIN (the score surface is flat
    to a fraction of a percent): there both must stay under 0.5 degrees."""
    points, rings = [], []
    for i in range(FRAMES):
        xyz = _scan(i)
        ring = _kitti_rings(xyz)
        points.append(xyz[ring % every == 0])
        rings.append(ring[ring % every == 0] // every)
    by_ring = _frames_from(kitti, points, rings)
    found = kitti if every == 1 else _frames_from(kitti, points)
    for T in (kitti.T_cam_lidar, axis_rotation(0, 1.5) @ kitti.T_cam_lidar):
        for n, (a, b) in enumerate(zip(_estimates(by_ring, T), _estimates(found, T), strict=True)):
            assert a.suspect == b.suspect, (every, n, a, b)
            if math.isnan(a.extrinsic_error_deg) or math.isnan(b.extrinsic_error_deg):
                assert math.isnan(a.extrinsic_error_deg) and math.isnan(b.extrinsic_error_deg)
            elif max(a.relative_gain, b.relative_gain) >= MIN_RELATIVE_GAIN or every == 1:
                assert np.abs(a.axis_errors_deg - b.axis_errors_deg).max() <= 0.1, (n, a, b)
            else:
                assert max(a.extrinsic_error_deg, b.extrinsic_error_deg) < 0.5, (n, a, b)


def test_scan_without_lines_gives_no_confident_estimate(kitti: KittiFrames) -> None:
    """A LiDAR whose elevations do not bunch into lines (drive 0052's points moved up or
    down by up to 3 degrees at random): its "depth edges" are noise; no estimate."""
    rng = np.random.default_rng(8)
    points, fractions = [], []
    for i in range(FRAMES):
        xyz = _scan(i).astype(np.float64)
        r = np.linalg.norm(xyz, axis=1)
        azimuth = np.arctan2(xyz[:, 1], xyz[:, 0])
        elevation = np.arcsin(xyz[:, 2] / r) + np.radians(rng.uniform(-3, 3, r.size))
        moved = np.column_stack(
            [
                r * np.cos(elevation) * np.cos(azimuth),
                r * np.cos(elevation) * np.sin(azimuth),
                r * np.sin(elevation),
            ]
        ).astype(np.float32)
        points.append(moved)
        fractions.append(scan_lines(moved).on_line_fraction)
    assert max(fractions) < 0.05
    frames = _frames_from(kitti, points)
    evidence = [
        dataclasses.replace(e, line_fraction=f)
        for e, f in zip(_evidence(frames, kitti.T_cam_lidar), fractions, strict=True)
    ]
    for n, e in enumerate(_centred(frames.scores(kitti.T_cam_lidar), evidence)):
        assert e.confidence < 0.5 and e.evidence.startswith("no scan lines"), (n, e)
        assert math.isnan(e.extrinsic_error_deg) and not e.suspect


def test_estimate_at_the_search_limit_is_a_bound_not_a_confident_number() -> None:
    window = [scores_peaked_at((-3.0, 0.0, 0.0))] * 10  # 3 degrees: beyond the 2 searched
    good = [AlignmentEvidence(400, 0.3, 64, 0.95)]
    e = frame_drift(window, window[0], min_frames=6, evidence=good)
    assert e.at_limit and e.axis_errors_deg[0] == pytest.approx(2.0)
    assert (
        e.confidence == 0.25 and e.evidence == "at the search limit (the error is at least 2 deg)"
    )
    assert e.suspect  # the recorded extrinsic scores worse than one rotated 2 degrees
    # With weak evidence besides, no estimate at all.
    sparse = frame_drift(window, window[0], min_frames=6, evidence=[AlignmentEvidence(30, 0.3)])
    assert math.isnan(sparse.extrinsic_error_deg) and not sparse.suspect and not sparse.at_limit


@pytest.mark.parametrize(
    ("axis", "drift_deg"),
    [(1, 1.5), (1, -1.5), ("lidar z", 1.5), ("lidar z", -1.5), (0, 1.5), (0, -1.5)],
)
def test_mid_drive_drift_about_a_camera_axis_is_caught(
    kitti: KittiFrames, axis: int | str, drift_deg: float
) -> None:
    """A 1.5 degree drift from frame 20 on, about the camera's vertical axis (y; or the
    LiDAR's, z: the vehicle's yaw) or its horizontal one (x, pitch): suspect on at least
    90 % of frames 23-39 (16 of 17; pitch: 15), on at most one of frames 0-19, with the
    injected angle about the axis measured."""
    if axis == "lidar z":
        drifted = kitti.T_cam_lidar @ axis_rotation(2, drift_deg)
        # The same rotation in the camera frame: about -y, nearly (KITTI's LiDAR z is up).
        R = drifted[:3, :3] @ kitti.T_cam_lidar[:3, :3].T
        camera_axis, angle = 1, -drift_deg
        assert math.degrees(math.asin(R[0, 2])) == pytest.approx(angle, abs=0.05)
    else:
        drifted = axis_rotation(int(axis), drift_deg) @ kitti.T_cam_lidar
        camera_axis, angle = int(axis), drift_deg
    scores = kitti.scores(kitti.T_cam_lidar)[:20] + kitti.scores(drifted)[20:]
    evidence = _evidence(kitti, kitti.T_cam_lidar)[:20] + _evidence(kitti, drifted)[20:]
    estimates = _centred(scores, evidence)
    assert sum(e.suspect for e in estimates[:20]) <= 1
    caught = [e for e in estimates[23:] if e.suspect]
    assert len(caught) >= (15 if camera_axis == 0 else 16), [e.suspect for e in estimates[23:]]
    for e in caught:
        assert e.axis_errors_deg[camera_axis] == pytest.approx(angle, abs=0.6), e
