"""One frame of fusion, as a picklable task for a worker process.

`fuse_frame` is pure: the same task gives the same bytes, in whichever process, so the
output of a parallel run equals that of `--workers 1`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import cv2
import numpy as np
import numpy.typing as npt
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

from ..errors import RecordingError, UsageError
from ..geometry import Projection, project_points
from ..imaging import decode_image
from ..messages import timestamp
from ..types import Box3D, CameraModel, FloatArray, Image
from ..validate import (
    check_choice,
    check_int,
    check_optional_int,
    check_range,
    fail,
    is_number,
)
from .alignment import (
    EDGE_SCALE,
    AlignmentEvidence,
    depth_discontinuities,
    edge_map,
    perturbation_scores,
    projection_near_view,
    scan_lines,
)
from .annotations import points_annotation_bytes
from .colored import colored_points_bytes
from .colour import (
    COLORMAPS,
    DEFAULT_FAR_M,
    DEFAULT_NEAR_M,
    DEFAULT_SCALE,
    DEPTH_NORMS,
    DEPTH_SCALES,
    depth_colours,
    depth_limits,
)
from .colourbar import draw_colour_bar
from .lidars import (
    LidarContribution,
    LidarScan,
    contributions,
    union_points,
    union_projection,
    union_quality,
)
from .metrics import (
    FrameMetrics,
    ImageQuality,
    LidarQuality,
    count_nonfinite,
    frame_metrics,
    image_quality,
)
from .motion import MotionResult, apply_motion
from .objects import BoxCount, draw_objects
from .render import (
    encode_jpeg,
    label_panel,
    panel_views,
    point_footprint,
    render_depth,
    render_overlay,
)

__all__ = [
    "DEFAULT_VIEWS",
    "VIEWS",
    "FrameResult",
    "FrameTask",
    "LidarContribution",
    "LidarScan",
    "RenderOptions",
    "fuse_frame",
    "parse_views",
]

#: The views a fused frame can hold (`fuse --views`), each a channel `/fusion/C/<view>`:
#: JPEG images of the overlay, the depth view and the three-panel view, the points
#: as foxglove.ImageAnnotations, and the points the camera sees in its colours as a
#: foxglove.PointCloud (fusion.colored).
VIEWS = ("overlay", "depth", "panel", "points", "colored_points")
#: How far beyond the image (degrees of rotation) depth edges are looked for: the largest
#: rotation the alignment tries (4 steps of 0.5 degrees) and a scan-line neighbour's
#: largest gap (1 degree, `depth_discontinuities`), and half a degree to spare.
ALIGNMENT_MARGIN_DEG = 3.5
#: The views written by default. The panel repeats the camera, depth and overlay views
#: (which a layout shows side by side) at 2.6x their size: bench/size.py measures it.
#: The coloured points are 16 bytes a point the camera sees (drive 0052: 16,300 a frame,
#: 260 KB, 192 KB in the zstd chunks, +8.6 % on the fused file): by default they would
#: take the fused file past the size target (1.25x its input; 1.24x without them, 1.35x
#: with), so they are written when named (or with `all`, and by the demo).
DEFAULT_VIEWS = ("overlay", "depth", "points")


#: Largest --point-radius (pixels): a disc of radius r covers (2r + 1)^2 pixels a point.
MAX_RADIUS = 8
#: Largest --annotation-size (image pixels).
MAX_ANNOTATION_SIZE = 64.0


def check_depth_range(near_m: object, far_m: object) -> None:
    """Refuse a colormap depth range that is not 0 <= near_m < far_m (finite, metres)."""
    if not (
        is_number(near_m) and is_number(far_m) and math.isfinite(far_m) and 0 <= near_m < far_m
    ):
        fail("--depth-range NEAR:FAR (near_m, far_m)", "0 <= NEAR < FAR metres", (near_m, far_m))


def check_annotation_size(size_px: object) -> None:
    """Refuse an annotation point side (image pixels, 2 x annotation_thickness) outside
    (0, MAX_ANNOTATION_SIZE]."""
    if not (is_number(size_px) and 0 < size_px <= MAX_ANNOTATION_SIZE):
        fail(
            "--annotation-size (2 x annotation_thickness)",
            f"a size in pixels, 0 < PX <= {MAX_ANNOTATION_SIZE:g}",
            size_px,
        )


def _check_views(views: object) -> None:
    """Refuse views that are not a non-empty tuple of distinct names of `VIEWS`."""
    expected = f"a non-empty tuple of distinct views of {', '.join(VIEWS)}"
    if not (isinstance(views, tuple) and views and len(set(views)) == len(views)):
        fail("views (--views)", expected, views)
    unknown = [v for v in views if v not in VIEWS]
    if unknown:
        fail("views (--views)", expected, unknown[0])


def parse_views(text: str) -> tuple[str, ...]:
    """Return the views named in `text` ("overlay,depth", "all" for every one), in
    `VIEWS` order; raise UsageError naming the known views for an unknown or no view."""
    names = [n.strip() for n in text.split(",") if n.strip()]
    if names == ["all"]:
        return VIEWS
    unknown = sorted(set(names) - set(VIEWS))
    if unknown or not names:
        what = f"unknown view '{unknown[0]}'" if unknown else "no view named"
        raise UsageError(f"{what} (expected a comma-separated list of: {', '.join(VIEWS)}, or all)")
    return tuple(v for v in VIEWS if v in names)


@dataclass(frozen=True, kw_only=True)
class RenderOptions:
    """How fused images look; see `mcapfuse fuse --help`."""

    near_m: float = DEFAULT_NEAR_M
    far_m: float = DEFAULT_FAR_M
    depth_scale: str = DEFAULT_SCALE
    depth_norm: str = "fixed"
    colormap: str = "jet"
    radius: int = 2
    alpha: float = 0.85
    jpeg_quality: int = 85
    annotation_points: int | None = None
    # Viewers draw an annotation point as a square of 2 x thickness image pixels.
    annotation_thickness: float = 1.0
    views: tuple[str, ...] = DEFAULT_VIEWS

    def __post_init__(self) -> None:
        """Refuse a bad value (UsageError naming the option) before any file is opened."""
        check_depth_range(self.near_m, self.far_m)
        check_choice("depth_scale (--depth-scale)", self.depth_scale, DEPTH_SCALES)
        if self.depth_scale != "linear" and not self.near_m > 0:
            raise UsageError(
                f"--depth-range {self.near_m:g}:{self.far_m:g}: the {self.depth_scale} depth "
                "scale needs NEAR above 0 (or --depth-scale linear)"
            )
        check_choice("depth_norm (--depth-norm)", self.depth_norm, DEPTH_NORMS)
        check_choice("colormap (--colormap)", self.colormap, COLORMAPS)
        check_int("radius (--point-radius)", self.radius, 0, MAX_RADIUS)
        check_range("alpha", self.alpha, 0.0, 1.0)
        check_int("--jpeg-quality", self.jpeg_quality, 1, 100)
        check_optional_int("annotation_points", self.annotation_points, 0)
        thickness = self.annotation_thickness
        check_annotation_size(2 * thickness if is_number(thickness) else thickness)
        _check_views(self.views)


@dataclass(frozen=True, eq=False)
class FrameTask:
    """Everything a worker needs to fuse one camera image with the LiDARs' scans.

    `scans` are those paired with the image (at least one), in the order of
    `lidar_topics`, every LiDAR of the pass; with more than one LiDAR the result holds a
    `LidarContribution` of each of them, paired or not (an empty `lidar_topics` is one
    LiDAR: no contributions). boxes: the 3D boxes paired with the image, in the first
    scan's frame, or None when the recording has none (fusion.objects). A scan's motion,
    when set, moves its points to the image's stamp first (mcapfuse.fusion.motion), so
    that its T_cam_lidar projects them.
    """

    camera: str
    frame_index: int
    image: Image
    scans: tuple[LidarScan, ...]
    model: CameraModel
    options: RenderOptions
    lidar_topics: tuple[str, ...] = ()
    boxes: tuple[Box3D, ...] | None = None

    @property
    def sync_offset_ms(self) -> float:
        """Return the largest offset in size of the scans (the first of equal sizes)."""
        return max((s.sync_offset_ms for s in self.scans), key=abs)


@dataclass(frozen=True, eq=False)
class FrameResult:
    """The serialised messages and the numbers of one fused frame."""

    camera: str
    frame_index: int
    timestamp_ns: int
    # Serialised messages, ready for the file: foxglove.CompressedImage (JPEG) of the
    # overlay, depth and panel views, foxglove.ImageAnnotations of the points; empty
    # for a view not in the options' `views`.
    overlay: bytes
    depth: bytes
    panel: bytes
    points: bytes
    metrics: FrameMetrics
    lidar: LidarQuality
    quality: ImageQuality
    sync_offset_ms: float
    alignment: FloatArray  # (3, 2k+1) edge-alignment scores of rotated extrinsics
    evidence: AlignmentEvidence  # what those scores rest on
    # One per LiDAR of the pass, with several (see FrameTask); empty with one.
    contributions: tuple[LidarContribution, ...] = ()
    # foxglove.PointCloud of the coloured points (empty unless the view is asked for).
    colored_points: bytes = b""
    # foxglove.ImageAnnotations of the boxes in view, and their counts (the task's
    # boxes None: empty, and None).
    boxes: bytes = b""
    objects: tuple[BoxCount, ...] | None = None
    motion: MotionResult = field(default_factory=MotionResult)  # what motion compensation did


def metric_lines(frame_index: int, m: FrameMetrics, sync_offset_ms: float) -> list[str]:
    """Return the lines written on the three-panel view."""
    return [
        f"frame {frame_index}   points {m.n_total:,}   valid {m.n_valid:,}   "
        f"coverage {m.coverage_pct:.2f} %",
        f"depth mean {m.depth_mean_m:.1f} m   rmse {m.depth_rmse_m:.1f} m   "
        f"sync {sync_offset_ms:+.1f} ms",
        f"near {m.coverage_near_pct:.2f} %   mid {m.coverage_mid_pct:.2f} %   "
        f"far {m.coverage_far_pct:.2f} %",
    ]


def fuse_frame(task: FrameTask) -> FrameResult:
    """Decode the image, move each scan (its motion), project it through its own
    extrinsic, draw the views of all their points (one depth scale) and measure the frame
    (over the union of the points, and per LiDAR with several).

    Raises ValueError for a task without scans, RecordingError when the image does not
    decode or its size differs from the calibration's.
    """
    scans, motion = _moved(task.scans)
    task = replace(task, scans=scans)
    image = decode_image(task.image)
    height, width = image.shape[:2]
    model = task.model
    if (model.width, model.height) != (width, height) and model.width and model.height:
        raise RecordingError(
            f"camera {task.camera} frame {task.frame_index}: image is {width}x{height} but "
            f"its calibration says {model.width}x{model.height}"
        )
    if not (model.width and model.height):
        model = replace(model, width=width, height=height)
    o = task.options
    if not task.scans:
        raise ValueError(f"camera {task.camera} frame {task.frame_index}: no scan to fuse")
    projections = [project_points(s.xyz, s.T_cam_lidar, model) for s in task.scans]
    proj = union_projection(projections, [len(s.xyz) for s in task.scans])
    colours = depth_colours(
        proj.depth_m,
        near_m=o.near_m,
        far_m=o.far_m,
        colormap=o.colormap,
        scale=o.depth_scale,
        norm=o.depth_norm,
    )
    nonfinite = [count_nonfinite(s.xyz) for s in task.scans]
    n_total = sum(len(s.xyz) for s in task.scans)
    metrics = frame_metrics(n_total, proj, n_nonfinite=sum(nonfinite))
    stamp = timestamp(task.image.timestamp_ns)
    # Coloured points and boxes are in the first scan's frame, every LiDAR's points too.
    first = task.scans[0]
    wanted = "colored_points" in o.views or task.boxes is not None
    xyz = union_points(task.scans) if wanted else first.xyz
    colored = b""
    if "colored_points" in o.views:  # before the views are drawn: the image as decoded
        colored = colored_points_bytes(task.image.timestamp_ns, first.frame_id, xyz, proj, image)

    def jpeg(view: npt.NDArray[np.uint8] | None) -> bytes:
        if view is None:
            return b""
        data = encode_jpeg(view, o.jpeg_quality)
        message = CompressedImage(
            timestamp=stamp, frame_id=task.image.frame_id, format="jpeg", data=data
        )
        return bytes(message.SerializeToString())

    views = _draw(image, proj, colours, o)
    overlay, depth = jpeg(views.overlay), jpeg(views.depth)
    # Scan lines are a sensor's own: the alignment is of the LiDAR with the most points
    # in the image (the first of equals), whose edges weigh most in the overlay.
    best = max(range(len(projections)), key=lambda i: len(projections[i].index))
    # One grey image for the edge map and the image quality.
    grey = np.asarray(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY), np.uint8)
    alignment, evidence = _alignment(grey, task.scans[best], model, projections[best])
    if views.panel is not None:  # labelled once its lower thirds are encoded
        label_panel(views.panel, metric_lines(task.frame_index, metrics, task.sync_offset_ms))
    points = b""
    if "points" in o.views:
        points = points_annotation_bytes(
            task.image.timestamp_ns,
            proj,
            colours,
            max_points=o.annotation_points,
            thickness=o.annotation_thickness,
        )
    boxes, objects = b"", None
    if task.boxes is not None:
        boxes, objects = draw_objects(
            task.image.timestamp_ns, xyz, proj, task.boxes, first.T_cam_lidar, model
        )
    return FrameResult(
        camera=task.camera,
        frame_index=task.frame_index,
        timestamp_ns=task.image.timestamp_ns,
        overlay=overlay,
        depth=depth,
        panel=jpeg(views.panel),
        points=points,
        metrics=metrics,
        lidar=union_quality(task.scans),
        quality=image_quality(image, grey=grey),
        sync_offset_ms=task.sync_offset_ms,
        alignment=alignment,
        evidence=evidence,
        contributions=contributions(task.lidar_topics, task.scans, projections, nonfinite),
        colored_points=colored,
        boxes=boxes,
        objects=objects,
        motion=motion,
    )


def _moved(scans: tuple[LidarScan, ...]) -> tuple[tuple[LidarScan, ...], MotionResult]:
    """Return the scans with each one's motion applied, and what was done: applied when
    any was moved, the largest correction and the longest sweep of those moved."""
    if all(s.motion is None for s in scans):
        return scans, MotionResult()
    moved, largest, sweep = [], 0.0, 0.0
    for s in scans:
        if s.motion is None:
            moved.append(s)
            continue
        xyz, largest_m = apply_motion(s.xyz, s.motion)
        moved.append(replace(s, xyz=xyz, motion=None))
        largest, sweep = max(largest, largest_m), max(sweep, s.motion.sweep_ms)
    return tuple(moved), MotionResult(True, largest, sweep)


@dataclass(frozen=True)
class _Views:
    """The drawn images of the views asked for (None for the others)."""

    overlay: npt.NDArray[np.uint8] | None = None
    depth: npt.NDArray[np.uint8] | None = None
    panel: npt.NDArray[np.uint8] | None = None


def _draw(
    image: npt.NDArray[np.uint8], proj: Projection, colours: npt.NDArray[np.uint8], o: RenderOptions
) -> _Views:
    """Draw the depth view, the overlay and the (unlabelled) panel that `o.views` asks for.

    With the panel, the views are drawn in its lower thirds and encoded from there: one
    image buffer for the three outputs, no copies. The overlay is blended from the
    depth view, so the depth view is drawn whenever an image view is asked for; the
    colour bar (`draw_colour_bar`) is drawn into the depth view once the overlay is.
    """
    wanted = set(o.views) & {"overlay", "depth", "panel"}
    if not wanted:
        return _Views()
    footprint = point_footprint(image.shape, proj, radius=o.radius)
    panel = depth_out = overlay_out = None
    if "panel" in wanted:
        panel, depth_out, overlay_out = panel_views(image)
    depth = render_depth(image.shape, proj, colours, footprint=footprint, out=depth_out)
    overlay = None
    if wanted & {"overlay", "panel"}:
        overlay = render_overlay(
            image,
            proj,
            colours,
            alpha=o.alpha,
            footprint=footprint,
            depth_view=depth,
            out=overlay_out,
        )
    # After the overlay, which is blended from the depth view: the scale is the depth
    # view's alone.
    near_m, far_m = depth_limits(proj.depth_m, near_m=o.near_m, far_m=o.far_m, norm=o.depth_norm)
    draw_colour_bar(depth, near_m=near_m, far_m=far_m, colormap=o.colormap, scale=o.depth_scale)
    return _Views(
        overlay=overlay if "overlay" in wanted else None,
        depth=depth if "depth" in wanted else None,
        panel=panel,
    )


def _alignment(
    grey: npt.NDArray[np.uint8], scan: LidarScan, model: CameraModel, proj: Projection
) -> tuple[FloatArray, AlignmentEvidence]:
    """Score the recorded extrinsic and small rotations of it (Levinson and Thrun 2013),
    on the image's (H, W) grey levels.

    Returns the `perturbation_scores` and what they rest on. Depth edges are looked for
    only among the points that land in the image widened by ALIGNMENT_MARGIN_DEG (about
    a third of a KITTI scan): farther ones no rotation tried brings into view, and the
    scan-line neighbours of those it can are within the margin too. The scan lines are
    the scan's `ring` numbers, else found from those points' elevations (`scan_lines`),
    whatever order the points are stored in.
    """
    # Of the points in front of the camera (proj.front, whose camera-frame coordinates
    # the projection keeps): the others are nowhere near.
    near = projection_near_view(proj, model, ALIGNMENT_MARGIN_DEG)
    pts = scan.xyz[near]
    lines = scan_lines(pts, ring=None if scan.ring is None else scan.ring[near])
    weights = depth_discontinuities(pts, lines=lines)
    edges = weights > 0
    edge = edge_map(grey, scale=EDGE_SCALE)
    # proj.index (the points in the image) is a subset of near, both ascending.
    in_view = np.zeros(pts.shape[0], dtype=bool)
    in_view[np.searchsorted(near, proj.index)] = True
    evidence = AlignmentEvidence(
        edge_points=int(np.count_nonzero(edges & in_view)),
        edge_fraction=edge.edge_fraction,
        scan_lines=lines.count,
        line_fraction=lines.on_line_fraction,
    )
    scores = perturbation_scores(edge, pts[edges], weights[edges], scan.T_cam_lidar, model)
    return scores, evidence
