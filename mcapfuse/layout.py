"""`mcapfuse layout`: a Foxglove layout file for the channels of a fused recording.

The layout is the JSON that Foxglove Studio's and Lichtblick's "Import from file..."
read (`LayoutData`): `configById` (panel id -> panel config), `layout` (a
react-mosaic tree of `{direction, first, second, splitPercentage}` whose leaves are
panel ids), `globalVariables`, `userNodes` and `playbackConfig` (without it, Lichtblick
opening a layout by URL keeps its default layout, silently). A panel id is
`"<PanelType>!<suffix>"`; the type picks the panel. The types are the ids both
viewers register in their panel catalogues ("Image", "3D", "Plot", "RawMessages", "Table",
and "RosOut" for the Log panel: the legacy id both keep; "Log" is only the name of the newer
Foxglove format). Suffixes here are hashes of the panel's role and topic, so the same
recording always gives the same bytes.

foxglove-sdk 0.30 has a `foxglove.layouts` module, but it writes the newer
`{"version": 1, "content": ...}` format of the current Foxglove app, which Lichtblick
and Foxglove Studio builds do not import; the panel configs below are the same objects
in both formats.

Only the summary section, the `mcapfuse.run` metadata record and the first message of
each calibration topic (its lens model: the viewer projects a point cloud through
plumb_bob and rational_polynomial only) are read, and only topics present in the file are
named: a sidecar file gets no camera-image or 3D panel,
a file without anomaly scores no score plot and no Log panel.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, BinaryIO

from mcap.reader import make_reader

from .atomic import write_atomic
from .errors import RecordingError
from .fuse.contract import EVENTS_TOPIC, output_topics
from .lens import VIEWER_MODELS
from .recording.decode import decode_message, kind_of
from .recording.discover import camera_name, match_calibration
from .recording.read import open_binary, read_summary, resolve_input
from .recording.writer import check_output
from .storage import Location, location
from .types import Calibration
from .validate import check_flag

__all__ = ["PANEL_TYPES", "PLOTS", "LayoutOptions", "build_layout", "write_layout"]

PANEL_TYPES = ("Image", "3D", "Plot", "RawMessages", "RosOut", "Table")
"""The panel type ids the layout uses: each in Lichtblick's and Foxglove's catalogue."""


@dataclass(frozen=True)
class PlotSpec:
    """One Plot panel: a field of one channel of every camera, in one unit."""

    title: str
    key: str  # channel key of output_topics
    field: str  # numeric field of that channel's schema
    y_range: tuple[float, float] | None = None  # fixed y axis, for a bounded quantity


# One quantity per Plot panel: an axis in % beside one in metres or a 0..1 score would
# flatten the smaller ones into a line at the bottom.
PLOTS: tuple[PlotSpec, ...] = (
    PlotSpec("LiDAR coverage (%)", "metrics", "coverage_pct"),
    PlotSpec("depth RMSE (m)", "metrics", "depth_rmse_m"),
    PlotSpec("anomaly score (0..1)", "anomaly", "score", (0.0, 1.0)),
)
_FUSION_PREFIX = "/fusion/"
_GRID_LAYER_ID = "mcapfuse-grid"

Node = str | dict[str, Any]
"""A react-mosaic node: a panel id, or a split of two nodes."""


@dataclass(frozen=True)
class _Recording:
    """What the summary says: each topic's schema name, and the fuse pass's choices."""

    schemas: dict[str, str]
    lidar_topics: list[str]  # those fused, when in the file
    camera_images: dict[str, str]  # camera name C -> its image topic, when in the file
    cameras: list[str]  # fused cameras, in the order of their first channel
    # Each calibration topic's distortion model when the viewer cannot project with it
    # (lens.VIEWER_MODELS), from its first message; topics it can project are absent.
    unprojectable: dict[str, str]

    def has(self, topic: str) -> bool:
        return topic in self.schemas

    def of_kind(self, kind: str) -> list[str]:
        return [t for t, s in self.schemas.items() if kind_of(s) == kind]


def _read(path: Location) -> _Recording:
    path = resolve_input(path)
    with open_binary(path) as f:
        summary = read_summary(f, path)
        try:
            metadata = list(make_reader(f).iter_metadata())
        except Exception as err:  # mcap raises several unrelated types on a damaged file
            raise RecordingError(f"{path}: not a readable MCAP file ({err})") from err
        runs: list[dict[str, str]] = [
            dict(m.metadata) for m in metadata if m.name == "mcapfuse.run"
        ]
        schemas: dict[str, str] = {}
        for _, ch in sorted(summary.channels.items()):
            schema = summary.schemas.get(ch.schema_id)
            schemas.setdefault(ch.topic, schema.name if schema is not None else "")
        calibrations = [t for t, s in schemas.items() if kind_of(s) == "calibration"]
        unprojectable = _unprojectable(f, calibrations)
    cameras: list[str] = []
    for topic in schemas:
        parts = topic[len(_FUSION_PREFIX) :].split("/") if topic.startswith(_FUSION_PREFIX) else []
        if len(parts) == 2 and parts[0] not in cameras:
            name, leaf = parts
            if output_topics(name).get(leaf) == topic:
                cameras.append(name)
    if not cameras:
        raise RecordingError(
            f"{path}: no fused channels (/fusion/C/...); run mcapfuse fuse on it first"
        )
    fuse_run: dict[str, str] = next((r for r in reversed(runs) if r.get("command") == "fuse"), {})
    try:
        recorded: dict[str, str] = json.loads(fuse_run.get("cameras", "{}"))
    except ValueError:
        recorded = {}
    images = [t for t, s in schemas.items() if kind_of(s) == "image" and not _is_fusion(t)]
    camera_images = {}
    for cam in cameras:
        found = recorded.get(cam) or next((t for t in images if camera_name(t) == cam), None)
        if found is not None and found in schemas:
            camera_images[cam] = found
    # The run names the LiDARs fused as FusionMetrics.lidar_topic does: joined by ", ".
    lidars = [t for t in fuse_run.get("lidar_topic", "").split(", ") if t in schemas]
    if not lidars:
        clouds = [t for t, s in schemas.items() if kind_of(s) == "pointcloud" and not _is_fusion(t)]
        lidars = clouds[:1] if len(clouds) == 1 else []
    return _Recording(schemas, lidars, camera_images, cameras, unprojectable)


def _unprojectable(f: BinaryIO, topics: list[str]) -> dict[str, str]:
    """Return the distortion model of each calibration topic in `topics` whose first
    message the viewer cannot project a point cloud with ("?" when it does not decode)."""
    out: dict[str, str] = {}
    for topic in topics:
        try:
            f.seek(0)
            first = next(make_reader(f).iter_messages(topics=[topic]), None)
        except Exception as err:  # mcap raises several unrelated types on a damaged file
            raise RecordingError(f"{topic}: its first message does not read ({err})") from err
        try:
            calib = None if first is None else decode_message(*first)
        except RecordingError:
            out[topic] = "?"
            continue
        model = calib.model if isinstance(calib, Calibration) else None
        lens = model.distortion_model if model is not None else ""
        # By its name alone: the viewer refuses the model whatever D holds (a zero D too).
        if lens not in VIEWER_MODELS:
            out[topic] = lens
    return out


def _is_fusion(topic: str) -> bool:
    return topic.startswith(_FUSION_PREFIX)


def _panel_id(panel_type: str, role: str, key: str) -> str:
    digest = hashlib.sha1(f"{panel_type}|{role}|{key}".encode()).hexdigest()[:10]
    return f"{panel_type}!{digest}"


def _titled(config: dict[str, Any], title: str) -> dict[str, Any]:
    # Foxglove reads its own key, Lichtblick its own; each ignores the other's.
    return {**config, "foxglovePanelTitle": title, "lichtblickPanelTitle": title}


def _point_cloud_settings() -> dict[str, Any]:
    # Coloured by x, the LiDAR's forward axis: near is one end of the colormap, far the other.
    return {
        "visible": True,
        "pointSize": 2,
        "colorMode": "colormap",
        "colorField": "x",
        "colorMap": "turbo",
    }


def _colored_settings() -> dict[str, Any]:
    # The camera's own colours (fields red, green, blue, alpha: the panel's "RGBA
    # (separate fields)" mode), drawn larger than the scan's points they lie on.
    return {"visible": True, "pointSize": 4, "colorMode": "rgba-fields"}


def _scene_settings() -> dict[str, Any]:
    # With transform topics in the data, the viewer advises (once per 3D or Image panel)
    # preloading them, so that a transform is known at every time, seeking included. Set
    # even without them in the file: a sidecar is opened beside a recording that has them.
    return {"transforms": {"enablePreloading": True}}


def _image_panel(
    title: str,
    image_topic: str,
    *,
    calibration: str | None = None,
    annotations: Sequence[str] = (),
    scene_topics: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    # Synchronized, the panel draws an image with the annotations of its own timestamp;
    # without, it draws the newest annotation over whatever image it has decoded, and
    # live the points of one frame land on the image of another (issue 21).
    mode: dict[str, Any] = {"imageTopic": image_topic, "synchronize": True}
    if calibration is not None:
        mode["calibrationTopic"] = calibration
    if annotations:
        mode["annotations"] = {t: {"visible": True} for t in annotations}
    config = {"imageMode": mode, "topics": dict(scene_topics or {}), "scene": _scene_settings()}
    return _titled(config, title)


def _split(direction: str, nodes: list[Node]) -> Node:
    """Return nodes side by side ("row") or stacked ("column"), each given the same room."""
    if len(nodes) == 1:
        return nodes[0]
    half = len(nodes) // 2
    return {
        "direction": direction,
        "first": _split(direction, nodes[:half]),
        "second": _split(direction, nodes[half:]),
        "splitPercentage": round(100 * half / len(nodes), 3),
    }


def _weighted(direction: str, first: Node | None, second: Node | None, pct: float) -> Node | None:
    if first is None or second is None:
        return first if second is None else second
    return {"direction": direction, "first": first, "second": second, "splitPercentage": pct}


def _plot_config(spec: PlotSpec, rec: _Recording) -> dict[str, Any] | None:
    """Return a Plot panel config of spec.field of every camera, or None when none has it."""
    paths = []
    for cam in rec.cameras:
        topic = output_topics(cam)[spec.key]
        if rec.has(topic):
            paths.append(
                {
                    "value": f"{topic}.{spec.field}",
                    "enabled": True,
                    "timestampMethod": "receiveTime",
                    "label": cam,
                }
            )
    if not paths:
        return None
    config: dict[str, Any] = {
        "paths": paths,
        "showLegend": True,
        "legendDisplay": "left",  # floating, it hides most of a short plot
        "showPlotValuesInLegend": False,  # a value's 16 digits would not fit beside it
        "showXAxisLabels": True,
        "showYAxisLabels": True,
        "isSynced": True,
        "xAxisVal": "timestamp",
        "sidebarDimension": 160,
    }
    if spec.y_range is not None:
        config["minYValue"], config["maxYValue"] = spec.y_range
    return _titled(config, spec.title)


def _lidar_plot_config(rec: _Recording) -> dict[str, Any] | None:
    """Return a Plot panel of each LiDAR's coverage on every camera (FusionMetrics.lidars,
    picked by topic with a message-path filter), or None without metrics."""
    paths: list[dict[str, Any]] = []
    for cam in rec.cameras:
        topic = output_topics(cam)["metrics"]
        if rec.has(topic):
            paths.extend(
                {
                    "value": f'{topic}.lidars[:]{{lidar_topic=="{lidar}"}}.coverage_pct',
                    "enabled": True,
                    "timestampMethod": "receiveTime",
                    "label": f"{cam} {lidar}",
                }
                for lidar in rec.lidar_topics
            )
    if not paths:
        return None
    config = _plot_config(PLOTS[0], rec)
    assert config is not None  # the same metrics channels
    config["paths"] = paths
    return _titled(config, "coverage per LiDAR (%)")


def build_layout(path: Location) -> dict[str, Any]:
    """Return a Foxglove layout (Studio / Lichtblick import format) for a fused recording.

    Per fused camera C, one above the other: the camera image with its calibration and one
    projection of the LiDAR drawn over it (`/fusion/C/points` when the file has it, else
    the viewer's own projection of the point cloud; for a lens the viewer cannot project
    with, such as a fisheye, our points alone and no calibration, or the bare image with a
    title saying so), `/fusion/C/depth` and
    `/fusion/C/overlay` (the three-panel view, as three panels); a Raw Messages panel on
    `/fusion/C/metrics`. Once: a 3D panel (point clouds, transforms, the frustums of the
    cameras the viewer can model), one
    Plot panel per entry of PLOTS (with several LiDARs, one more of each one's coverage
    under the coverage's), a Log panel on `/fusion/events`. Raises RecordingError
    when the file is not a readable indexed MCAP file or holds no fused channels.
    """
    rec = _read(location(path))
    config: dict[str, dict[str, Any]] = {}

    def add(panel_type: str, role: str, key: str, panel: dict[str, Any]) -> str:
        pid = _panel_id(panel_type, role, key)
        config[pid] = panel
        return pid

    transforms = rec.of_kind("transforms")
    lidar_scene = {topic: _point_cloud_settings() for topic in rec.lidar_topics}
    calibrations = rec.of_kind("calibration")
    camera_columns: list[Node] = []
    raw_panels: list[Node] = []
    for cam in rec.cameras:
        topics = output_topics(cam)
        row: list[Node] = []
        image = rec.camera_images.get(cam)
        if image is not None:
            calib, _ = match_calibration(image, calibrations) if calibrations else (None, "")
            # One projection per panel: two of the same points hide the image and each other.
            ours = rec.has(topics["points"])
            title = f"{cam}: LiDAR on camera"
            lens = rec.unprojectable.get(calib or "")
            if lens is not None:
                # The viewer rejects the model ("Unrecognized distortion_model"): it gets
                # no calibration to project with, only our annotations when there are some.
                calib = None
                title = (
                    f"{cam}: LiDAR on camera (mcapfuse's projection: {lens} lens)"
                    if ours
                    else f"{cam}: camera ({lens} lens: the viewer cannot project the LiDAR; "
                    "fuse with --views points)"
                )
            boxes = [topics["boxes"]] if rec.has(topics["boxes"]) else []
            panel = _image_panel(
                title,
                image,
                calibration=calib,
                annotations=([topics["points"]] if ours else []) + boxes,
                scene_topics=lidar_scene if calib and not ours else {},
            )
            row.append(add("Image", "camera", image, panel))
        for key, title in (("depth", "LiDAR depth"), ("overlay", "fused overlay")):
            if rec.has(topics[key]):
                panel = _image_panel(f"{cam}: {title}", topics[key])
                row.append(add("Image", key, topics[key], panel))
        if row:
            # Stacked: a camera image is about three times as wide as it is high.
            camera_columns.append(_split("column", row))
        if rec.has(topics["metrics"]):
            raw = {
                "topicPath": topics["metrics"],
                "diffEnabled": False,
                "diffMethod": "custom",
                "diffTopicPath": "",
                "showFullMessageForDiff": False,
                "expansion": "all",
            }
            raw_panels.append(
                add("RawMessages", "metrics", topics["metrics"], _titled(raw, f"{cam}: metrics"))
            )
        if rec.has(topics["objects"]):
            # One row per box in view: its points in the box and in the camera, its distance.
            table = {"topicPath": f"{topics['objects']}.objects"}
            raw_panels.append(
                add("Table", "objects", topics["objects"], _titled(table, f"{cam}: objects"))
            )

    scene: dict[str, Any] = dict(lidar_scene)
    for cam in rec.cameras:
        colored = output_topics(cam)["colored_points"]
        if rec.has(colored):
            scene[colored] = _colored_settings()
    # A camera's frustum is drawn from its calibration, and one the viewer cannot build a
    # camera model from is an error in the 3D panel's settings: such cameras get none.
    frustums = [t for t in calibrations if t not in rec.unprojectable]
    for topic in [*transforms, *frustums]:
        scene[topic] = (
            {"visible": True, "distance": 1.0} if topic in frustums else {"visible": True}
        )
    three_d = None
    if scene:
        grid = {
            "visible": True,
            "frameLocked": True,
            "label": "Grid",
            "instanceId": _GRID_LAYER_ID,
            "layerId": "foxglove.Grid",
            "size": 50,
            "divisions": 25,
            "lineWidth": 1,
            "color": "#248eff",
            "position": [0, 0, 0],
            "rotation": [0, 0, 0],
            "order": 1,
        }
        settings = _scene_settings()
        settings["transforms"].update(showLabel=True, axisScale=1)
        three = {"topics": scene, "layers": {_GRID_LAYER_ID: grid}, "scene": settings}
        three_d = add(
            "3D", "scene", ",".join(sorted(scene)), _titled(three, "LiDAR, transforms, cameras")
        )

    plots: list[Node] = []
    for spec in PLOTS:
        plot_configs = [("metrics", _plot_config(spec, rec))]
        if spec.field == "coverage_pct" and len(rec.lidar_topics) > 1:
            plot_configs.append(("lidars", _lidar_plot_config(rec)))  # under the union's
        for role, plot_config in plot_configs:
            if plot_config is not None:
                key = ",".join(p["value"] for p in plot_config["paths"])
                plots.append(add("Plot", role, key, plot_config))
    log = None
    if rec.has(EVENTS_TOPIC):
        log = add(
            "RosOut",
            "events",
            EVENTS_TOPIC,
            _titled(
                {"topicToRender": EVENTS_TOPIC, "minLogLevel": 1, "searchTerms": []},
                "anomaly events",
            ),
        )

    bottom_row: list[Node] = [n for n in [log, *raw_panels] if n is not None]
    bottom = _split("row", bottom_row) if bottom_row else None
    plot_column = _split("column", plots) if plots else None
    right = _weighted("column", _weighted("column", three_d, plot_column, 40), bottom, 70)
    left = _split("row", camera_columns) if camera_columns else None
    mosaic = _weighted("row", left, right, 60)
    return {
        "configById": config,
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1.0},
        "layout": mosaic,
    }


@dataclass(frozen=True, kw_only=True)
class LayoutOptions:
    """Options of `mcapfuse layout`: whether an existing layout file is overwritten."""

    force: bool = False

    def __post_init__(self) -> None:
        """Refuse a bad value (UsageError naming the option) before any file is opened."""
        check_flag("--force", self.force)


def write_layout(
    fused: Location | str, out: Location | str, options: LayoutOptions = LayoutOptions()
) -> Location:
    """Write build_layout(fused) to `out` as JSON (temporary file beside it, then renamed).

    Raises UsageError for an existing output without force, RecordingError for a bad input.
    """
    fused, out = location(fused), location(out)
    check_output(out, force=options.force, inputs=(fused,))
    text = json.dumps(build_layout(fused), indent=2, sort_keys=True) + "\n"
    write_atomic(out, text)
    return out
