"""LiDAR-camera calibration alignment and a rotation-drift detector.

After Levinson and Thrun, "Automatic Online Calibration of Cameras and Lasers" (RSS
2013): depth edges of the scan should land on image edges. `edge_map` turns an image
into a smooth edge map D, `depth_discontinuities` weights the scan's depth edges
along its scan lines (`scan_lines`: a ring field's, else found from the elevations),
`alignment_score` is their weighted mean of D, and `perturbation_scores` evaluates it
for small rotations of the extrinsic about the camera's axes. `DriftDetector` and
`frame_drift` sum those scores over a window of frames and say whether a rotated
extrinsic scores significantly better than the recorded one; `frame_drift` also weighs
the evidence (`AlignmentEvidence`: depth edges in view, image texture, how much the
best rotation gains) and gives no estimate where it is weak.

By concern: `edges` (the image's edge map), `scanlines` (scan lines and depth edges),
`score` (alignment and perturbation scores), `drift` (estimates, evidence, confidence,
the detector). Every public name is re-exported here.

Pure functions on numpy arrays; no MCAP, KITTI or ROS.
"""

from __future__ import annotations

from .drift import (
    AT_LIMIT_CONFIDENCE,
    MIN_EDGE_FRACTION,
    MIN_EDGE_POINTS,
    MIN_ERROR_DEG,
    MIN_FRAME_GAIN,
    MIN_GAIN_SHARE,
    MIN_LINE_FRACTION,
    MIN_RELATIVE_GAIN,
    MIN_SUPPORTING_GAIN,
    WEAK_CONFIDENCE,
    AlignmentEvidence,
    DriftDetector,
    DriftEstimate,
    alignment_confidence,
    estimate_drift,
    frame_drift,
)
from .edges import (
    EDGE_ALPHA,
    EDGE_EVIDENCE_LEVEL,
    EDGE_GAMMA,
    EDGE_REACH_PX,
    EDGE_SCALE,
    EdgeMap,
    edge_map,
    edge_strength,
    inverse_distance_transform,
)
from .scanlines import (
    DEPTH_GAMMA,
    LASER_OFFSET_RANGE_M,
    LASER_OFFSET_STEP_M,
    LINE_BIN_DEG,
    LINE_CORE_DEG,
    LINE_PROMINENCE,
    LINE_REACH_BINS,
    LINE_SMOOTHING_BINS,
    MIN_LINE_POINTS,
    MIN_SAMPLE,
    ScanLines,
    depth_discontinuities,
    scan_lines,
)
from .score import (
    alignment_score,
    axis_rotation,
    perturbation_scores,
    points_near_view,
    projection_near_view,
)

__all__ = [
    "AT_LIMIT_CONFIDENCE",
    "DEPTH_GAMMA",
    "EDGE_ALPHA",
    "EDGE_EVIDENCE_LEVEL",
    "EDGE_GAMMA",
    "EDGE_REACH_PX",
    "EDGE_SCALE",
    "LASER_OFFSET_RANGE_M",
    "LASER_OFFSET_STEP_M",
    "LINE_BIN_DEG",
    "LINE_CORE_DEG",
    "LINE_PROMINENCE",
    "LINE_REACH_BINS",
    "LINE_SMOOTHING_BINS",
    "MIN_EDGE_FRACTION",
    "MIN_EDGE_POINTS",
    "MIN_ERROR_DEG",
    "MIN_FRAME_GAIN",
    "MIN_GAIN_SHARE",
    "MIN_LINE_FRACTION",
    "MIN_LINE_POINTS",
    "MIN_RELATIVE_GAIN",
    "MIN_SAMPLE",
    "MIN_SUPPORTING_GAIN",
    "WEAK_CONFIDENCE",
    "AlignmentEvidence",
    "DriftDetector",
    "DriftEstimate",
    "EdgeMap",
    "ScanLines",
    "alignment_confidence",
    "alignment_score",
    "axis_rotation",
    "depth_discontinuities",
    "edge_map",
    "edge_strength",
    "estimate_drift",
    "frame_drift",
    "inverse_distance_transform",
    "perturbation_scores",
    "points_near_view",
    "projection_near_view",
    "scan_lines",
]
