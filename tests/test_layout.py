"""`mcapfuse layout`: the Foxglove layout names only what the file holds, and resolves."""

from __future__ import annotations

import json
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from conftest import DRIVE_0052, RAW_DATE, require
from google.protobuf import descriptor_pb2, descriptor_pool
from google.protobuf.descriptor import FieldDescriptor
from mcap.reader import make_reader
from mcap.writer import Writer

from mcapfuse.convert import convert
from mcapfuse.errors import RecordingError, UsageError
from mcapfuse.fuse import EVENTS_TOPIC, FuseOptions, fuse
from mcapfuse.fusion.frame import DEFAULT_VIEWS, RenderOptions
from mcapfuse.layout import PANEL_TYPES, PLOTS, LayoutOptions, build_layout, write_layout

CAMERAS = ("camera_gray_left", "camera_color_left")
# The panel catalogues of Lichtblick (packages/suite-base/src/panels/index.ts) and Foxglove
# Studio: "RosOut" is the Log panel's id in both ("Log" shows "Unknown panel type").
KNOWN_PANEL_TYPES = {"Image", "3D", "Plot", "RawMessages", "RosOut", "Table", "StateTransitions"}
NUMERIC = {
    FieldDescriptor.TYPE_DOUBLE,
    FieldDescriptor.TYPE_FLOAT,
    FieldDescriptor.TYPE_INT32,
    FieldDescriptor.TYPE_INT64,
    FieldDescriptor.TYPE_UINT32,
    FieldDescriptor.TYPE_UINT64,
    FieldDescriptor.TYPE_BOOL,
}


def _drive(root: Path, frames: int) -> Path:
    """Drive 0052's image_00, image_02 and scans as `frames` frames (the 4 real ones, repeated)."""
    require(DRIVE_0052)
    date = root / "2011_09_26"
    drive = date / DRIVE_0052.name
    date.mkdir(parents=True)
    for f in RAW_DATE.glob("calib_*.txt"):
        shutil.copy(f, date / f.name)
    for sensor, ext in (("image_00", ".png"), ("image_02", ".png"), ("velodyne_points", ".bin")):
        (drive / sensor / "data").mkdir(parents=True)
        for i in range(frames):
            src = DRIVE_0052 / sensor / "data" / f"{i % 4:010d}{ext}"
            shutil.copy(src, drive / sensor / "data" / f"{i:010d}{ext}")
    return drive


@pytest.fixture(scope="module")
def fused_files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A full fused file of 8 frames (so with anomaly scores and events) and a sidecar one."""
    root = tmp_path_factory.mktemp("layout")
    full_in, side_in = root / "full_in.mcap", root / "side_in.mcap"
    convert(_drive(root / "eight", 8), full_in)
    convert(_drive(root / "four", 4), side_in)
    out = {"full": root / "full.mcap", "sidecar": root / "sidecar.mcap", "unfused": side_in}
    # 0.2: a share of 8 frames that flags at least one, so /fusion/events exists.
    render = RenderOptions(views=(*DEFAULT_VIEWS, "colored_points"))
    fuse(full_in, out["full"], FuseOptions(workers=1, contamination=0.2, render=render))
    fuse(side_in, out["sidecar"], FuseOptions(workers=1, sidecar=True, render=render))
    return out


def _summary(path: Path) -> Any:
    with path.open("rb") as f:
        return make_reader(f).get_summary()


def _leaves(node: Any) -> Iterator[str]:
    if isinstance(node, str):
        yield node
    else:
        assert set(node) == {"direction", "first", "second", "splitPercentage"}
        assert node["direction"] in ("row", "column") and 0 < node["splitPercentage"] < 100
        yield from _leaves(node["first"])
        yield from _leaves(node["second"])


def _named_topics(layout: dict[str, Any]) -> set[str]:
    """Every topic a panel config names (message paths cut at their topic)."""
    topics = set()
    for config in layout["configById"].values():
        mode = config.get("imageMode", {})
        topics |= {mode.get("imageTopic"), mode.get("calibrationTopic")}
        topics |= set(mode.get("annotations", {})) | set(config.get("topics", {}))
        topics |= {config.get("topicPath"), config.get("topicToRender")}
        topics |= {p["value"].split(".")[0] for p in config.get("paths", [])}
    return topics - {None}


def _panels(layout: dict[str, Any], panel_type: str) -> list[dict[str, Any]]:
    return [c for pid, c in layout["configById"].items() if pid.split("!")[0] == panel_type]


@pytest.mark.parametrize("kind", ["full", "sidecar"])
def test_layout_is_a_mosaic_of_known_panels_naming_only_present_topics(
    fused_files: dict[str, Path], kind: str, tmp_path: Path
) -> None:
    out = write_layout(fused_files[kind], tmp_path / "layout.json")
    layout = json.loads(out.read_text(encoding="utf-8"))
    assert set(layout) == {"configById", "globalVariables", "userNodes", "playbackConfig", "layout"}
    leaves = list(_leaves(layout["layout"]))
    assert sorted(leaves) == sorted(layout["configById"])  # every panel placed, once
    assert {pid.split("!")[0] for pid in leaves} <= set(PANEL_TYPES) <= KNOWN_PANEL_TYPES
    present = {ch.topic for ch in _summary(fused_files[kind]).channels.values()}
    assert _named_topics(layout) <= present
    assert _named_topics(layout)  # and it does name some


def test_layout_is_deterministic(fused_files: dict[str, Path], tmp_path: Path) -> None:
    a = write_layout(fused_files["full"], tmp_path / "a.json").read_bytes()
    b = write_layout(
        fused_files["full"], tmp_path / "a.json", LayoutOptions(force=True)
    ).read_bytes()
    assert a == b
    assert build_layout(fused_files["full"]) == json.loads(a)


def _message_fields(path: Path) -> dict[str, dict[str, int]]:
    """Topic -> {field name: protobuf type} of each protobuf channel's top-level message."""
    summary = _summary(path)
    out = {}
    for ch in summary.channels.values():
        schema = summary.schemas.get(ch.schema_id)
        if schema is None or schema.encoding != "protobuf":
            continue
        fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
        pool = descriptor_pool.DescriptorPool()
        for file in fds.file:
            pool.Add(file)
        message = pool.FindMessageTypeByName(schema.name)
        out[ch.topic] = {f.name: f.type for f in message.fields}
    return out


def test_plot_paths_resolve_to_numeric_fields_of_the_schema(fused_files: dict[str, Path]) -> None:
    layout = build_layout(fused_files["full"])
    fields = _message_fields(fused_files["full"])
    plots = _panels(layout, "Plot")
    assert [p["lichtblickPanelTitle"] for p in plots] == [spec.title for spec in PLOTS]
    for plot, spec in zip(plots, PLOTS, strict=True):
        # One quantity (so one unit) per panel, one series per camera.
        values = [p["value"] for p in plot["paths"]]
        assert values == [f"/fusion/{cam}/{spec.key}.{spec.field}" for cam in CAMERAS]
        for path in plot["paths"]:
            assert path["enabled"] is True and path["timestampMethod"] == "receiveTime"
            topic, field = path["value"].split(".", 1)
            assert field in fields[topic], f"{path['value']}: no field {field} in {topic}"
            assert fields[topic][field] in NUMERIC
    score = plots[-1]
    assert (score["minYValue"], score["maxYValue"]) == (0.0, 1.0)
    assert "minYValue" not in plots[0]


def test_full_file_with_two_cameras(fused_files: dict[str, Path]) -> None:
    layout = build_layout(fused_files["full"])
    images = {c["imageMode"]["imageTopic"]: c for c in _panels(layout, "Image")}
    for cam in CAMERAS:
        camera = images[f"/kitti/{cam}/image"]
        assert camera["imageMode"]["calibrationTopic"] == f"/kitti/{cam}/calibration"
        # One projection of the LiDAR per panel: our annotations, not also the viewer's own.
        assert camera["imageMode"]["annotations"] == {f"/fusion/{cam}/points": {"visible": True}}
        assert camera["topics"] == {}
        assert {f"/fusion/{cam}/depth", f"/fusion/{cam}/overlay"} <= set(images)
        assert f"/fusion/{cam}/panel" not in images  # the same three pictures, stacked
    # Each Image panel draws the annotations of its image's own timestamp (Lichtblick's
    # and Foxglove's imageMode.synchronize), not the newest one over an older image.
    assert len(images) == 3 * len(CAMERAS)
    assert all(panel["imageMode"]["synchronize"] is True for panel in images.values())
    for panel in [*images.values(), *_panels(layout, "3D")]:
        assert panel["scene"]["transforms"]["enablePreloading"] is True
    (three_d,) = _panels(layout, "3D")
    assert {"/kitti/velo/points", "/tf"} <= set(three_d["topics"])
    assert {f"/kitti/{cam}/calibration" for cam in CAMERAS} <= set(three_d["topics"])  # frustums
    for cam in CAMERAS:  # in the camera's colours: the fields red, green, blue, alpha
        colored = three_d["topics"][f"/fusion/{cam}/colored_points"]
        assert colored["colorMode"] == "rgba-fields" and colored["visible"] is True
    assert [c["topicToRender"] for c in _panels(layout, "RosOut")] == [EVENTS_TOPIC]
    raw = sorted(c["topicPath"] for c in _panels(layout, "RawMessages"))
    assert raw == sorted(f"/fusion/{cam}/metrics" for cam in CAMERAS)


def _without(src: Path, out: Path, drop: set[str]) -> Path:
    """Copy `src` to `out` without the channels of topics `drop` (metadata kept)."""
    with src.open("rb") as f, out.open("wb") as g:
        reader, writer = make_reader(f), Writer(g)
        writer.start()
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for schema, channel, message in reader.iter_messages():
            if channel.topic in drop:
                continue
            if schema is not None and schema.id not in schemas:
                schemas[schema.id] = writer.register_schema(
                    schema.name, schema.encoding, schema.data
                )
            if channel.id not in channels:
                channels[channel.id] = writer.register_channel(
                    channel.topic, channel.message_encoding, schemas.get(channel.schema_id, 0)
                )
            writer.add_message(
                channels[channel.id], message.log_time, message.data, message.publish_time
            )
        for record in reader.iter_metadata():
            writer.add_metadata(record.name, dict(record.metadata))
        writer.finish()
    return out


def test_without_points_annotations_the_viewer_projects_the_cloud(
    fused_files: dict[str, Path], tmp_path: Path
) -> None:
    drop = {f"/fusion/{cam}/points" for cam in CAMERAS}
    layout = build_layout(_without(fused_files["full"], tmp_path / "no_points.mcap", drop))
    images = {c["imageMode"]["imageTopic"]: c for c in _panels(layout, "Image")}
    for cam in CAMERAS:
        camera = images[f"/kitti/{cam}/image"]
        assert "annotations" not in camera["imageMode"]
        assert list(camera["topics"]) == ["/kitti/velo/points"]
        assert camera["topics"]["/kitti/velo/points"]["visible"] is True


def test_sidecar_file_gets_only_the_fused_channels(fused_files: dict[str, Path]) -> None:
    layout = build_layout(fused_files["sidecar"])
    images = sorted(c["imageMode"]["imageTopic"] for c in _panels(layout, "Image"))
    assert images == sorted(f"/fusion/{c}/{k}" for c in CAMERAS for k in ("depth", "overlay"))
    # No point cloud, transforms or calibration in a sidecar: its 3D panel shows the
    # coloured points alone (in the LiDAR's frame, which the recording beside it has).
    (three_d,) = _panels(layout, "3D")
    assert set(three_d["topics"]) == {f"/fusion/{c}/colored_points" for c in CAMERAS}
    assert not _panels(layout, "RosOut")  # 4 frames: no anomaly model, so no events
    plots = _panels(layout, "Plot")  # no scores: no score plot
    assert [p["lichtblickPanelTitle"] for p in plots] == [s.title for s in PLOTS[:2]]
    # Opened beside its recording, the sidecar's panels see the recording's transforms too.
    assert all(c["scene"]["transforms"]["enablePreloading"] for c in _panels(layout, "Image"))


def test_bad_inputs_and_existing_output(fused_files: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "layout.json"
    out.write_text("{}", encoding="utf-8")
    with pytest.raises(UsageError, match="exists; pass --force"):
        write_layout(fused_files["full"], out)
    assert out.read_text(encoding="utf-8") == "{}"
    with pytest.raises(RecordingError, match="no fused channels"):
        build_layout(fused_files["unfused"])
    (tmp_path / "notes.mcap").write_text("not a recording", encoding="utf-8")
    with pytest.raises(RecordingError, match="not an MCAP file"):
        build_layout(tmp_path / "notes.mcap")
    with pytest.raises(RecordingError, match="does not exist"):
        build_layout(tmp_path / "missing.mcap")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["layout.json", "notes.mcap"]  # no temp
