"""`mcapfuse report`: the paper's Table 2 (coverage) and Table 3 (anomalies), per camera.

The numbers are computed from the metrics and anomaly channels read back from a fused
file (or, during fuse, from the same rows before they are written), so the report always
describes what the file holds. Standard deviations are population ones (ddof = 0).
"""

from __future__ import annotations

import csv
import io
import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypedDict

import numpy as np

from .atomic import save_figure, write_atomic
from .errors import RecordingError
from .report_objects import ObjectTable, format_objects, object_table
from .storage import Location, Url, location
from .validate import check_flag, fail

__all__ = [
    "STDOUT",
    "AnomalyTable",
    "CameraFrames",
    "CameraSummary",
    "CoverageTable",
    "DriveFields",
    "FusedRecording",
    "LidarTable",
    "LostLidarFields",
    "Report",
    "ReportOptions",
    "Summary",
    "format_tables",
    "lidar_entries",
    "message_fields",
    "read_fused",
    "report",
    "report_json",
    "summarise",
    "write_csv",
    "write_plot",
]


@dataclass
class CameraFrames:
    """The per-frame rows of one fused camera, in frame order."""

    camera: str
    metrics: list[dict[str, Any]] = field(default_factory=list)
    anomaly: list[dict[str, Any]] = field(default_factory=list)
    objects: list[dict[str, Any]] = field(default_factory=list)


class CoverageTable(TypedDict):
    """Table 2 of one camera: how much of each scan its fused frames show (percent of the
    scan's points projected into the image), with the frames under mu - 2 sigma."""

    frames: int
    mean_lidar_points: float
    mean_projected_points: float
    coverage_mean_pct: float
    coverage_min_pct: float
    coverage_max_pct: float
    coverage_std_pct: float
    low_coverage_threshold_pct: float
    low_coverage_frames: int
    low_coverage_frame_indices: list[int]


class LidarTable(TypedDict):
    """One LiDAR's share of a camera's frames fused from several: its points, those in
    the image, its coverage (percent of its own points), and the frames it gave none."""

    lidar_topic: str
    mean_lidar_points: float
    mean_projected_points: float
    coverage_mean_pct: float
    coverage_min_pct: float
    coverage_max_pct: float
    frames_without_points: int
    frame_indices_without_points: list[int]


class DriveFields(TypedDict, total=False):
    """What a model's verdicts say of the whole drive (absent when fitted on it)."""

    normal: str
    drive_frames: int
    drive_deviation: float
    drive_reasons: list[str]


class LostLidarFields(TypedDict, total=False):
    """With several LiDARs: the frames flagged because a LiDAR gave them no points
    (absent when there are none, so a one-LiDAR file reads as before)."""

    lost_lidar_frames: int


class _AnomalyScores(TypedDict):
    frames_evaluated: int
    anomalous_frames: int
    anomalous_share_pct: float
    score_mean: float
    score_std: float
    score_min: float
    score_max: float
    threshold: float
    feature_set: str
    rule: str
    deviation_threshold: float
    model: str
    example_anomalous_frames: list[int]


# (Optional keys by inheritance from total=False classes, not NotRequired: under postponed
# annotations, TypedDict's __required_keys__ would not see NotRequired at run time.)
class AnomalyTable(_AnomalyScores, DriveFields, LostLidarFields):
    """Table 3 of one camera: its frames' anomaly scores and verdicts, and the rule."""


class _CameraTables(TypedDict):
    coverage: CoverageTable
    anomaly: AnomalyTable | None


class CameraSummary(_CameraTables, total=False):
    """Both tables of one camera; `anomaly` is None when its frames were not scored.

    The fleet report adds the indices of the frames whose calibration was suspect. With
    several LiDARs, `lidars` holds one table per LiDAR (absent with one).
    """

    calibration_suspect_frames: list[int]
    lidars: list[LidarTable]
    objects: ObjectTable  # for recordings with 3D boxes (report_objects)


# {camera: its tables}, as `mcapfuse report` prints them and --json writes them.
Summary = dict[str, CameraSummary]


def _table2(rows: Sequence[dict[str, Any]]) -> CoverageTable:
    cov = np.array([r["coverage_pct"] for r in rows], dtype=np.float64)
    mu, sigma = float(cov.mean()), float(cov.std())
    low = mu - 2 * sigma
    under = [int(r["frame_index"]) for r, c in zip(rows, cov, strict=True) if c < low]
    return {
        "frames": len(rows),
        "mean_lidar_points": float(np.mean([r["n_total"] for r in rows])),
        "mean_projected_points": float(np.mean([r["n_valid"] for r in rows])),
        "coverage_mean_pct": mu,
        "coverage_min_pct": float(cov.min()),
        "coverage_max_pct": float(cov.max()),
        "coverage_std_pct": sigma,
        "low_coverage_threshold_pct": low,
        "low_coverage_frames": len(under),
        "low_coverage_frame_indices": under,
    }


def _table3(rows: Sequence[dict[str, Any]]) -> AnomalyTable | None:
    if not rows:
        return None
    score = np.array([r["score"] for r in rows], dtype=np.float64)
    flagged = [r for r in rows if r["is_anomaly"]]
    worst = sorted(flagged, key=lambda r: (-r["score"], r["frame_index"]))[:10]
    return {
        "frames_evaluated": len(rows),
        "anomalous_frames": len(flagged),
        "anomalous_share_pct": 100.0 * len(flagged) / len(rows),
        "score_mean": float(score.mean()),
        "score_std": float(score.std()),
        "score_min": float(score.min()),
        "score_max": float(score.max()),
        "threshold": float(rows[0]["threshold"]),
        "feature_set": rows[0]["feature_set"],
        # Files fused before the deviation rule carry no rule: theirs was a fixed share.
        "rule": rows[0].get("rule") or "contamination",
        "deviation_threshold": float(rows[0].get("deviation_threshold", 0.0)),
        "model": rows[0].get("model", ""),
        "example_anomalous_frames": sorted(int(r["frame_index"]) for r in worst),
        **_drive_fields(rows[0]),
        **_lost_fields(rows),
    }


def _lost_fields(rows: Sequence[dict[str, Any]]) -> LostLidarFields:
    """Return how many frames a lost LiDAR flagged (nothing when none did)."""
    lost = sum(1 for r in rows if r.get("lost_lidars"))
    return {"lost_lidar_frames": lost} if lost else {}


def _drive_fields(row: dict[str, Any]) -> DriveFields:
    """Return what a model's verdicts say of the whole drive (nothing when fitted on it,
    so a file fused without a model reads as before)."""
    if not row.get("normal"):
        return {}
    return {
        "normal": row["normal"],
        "drive_frames": int(row.get("drive_frames", 0)),
        "drive_deviation": float(row.get("drive_deviation", 0.0)),
        "drive_reasons": list(row.get("drive_reasons") or []),
    }


def _lidar_tables(rows: Sequence[dict[str, Any]]) -> list[LidarTable]:
    """Return the table of each LiDAR the rows' contributions name (none with one LiDAR)."""
    by_topic: dict[str, list[tuple[int, dict[str, Any]]]] = {}
    for r in rows:
        for c in r.get("lidars") or ():
            by_topic.setdefault(c["lidar_topic"], []).append((int(r["frame_index"]), c))
    tables: list[LidarTable] = []
    for topic, frames in by_topic.items():
        cov = np.array([c["coverage_pct"] for _, c in frames], dtype=np.float64)
        empty = [i for i, c in frames if int(c["n_total"]) == 0]
        tables.append(
            {
                "lidar_topic": topic,
                "mean_lidar_points": float(np.mean([c["n_total"] for _, c in frames])),
                "mean_projected_points": float(np.mean([c["n_valid"] for _, c in frames])),
                "coverage_mean_pct": float(cov.mean()),
                "coverage_min_pct": float(cov.min()),
                "coverage_max_pct": float(cov.max()),
                "frames_without_points": len(empty),
                "frame_indices_without_points": empty,
            }
        )
    return tables


def summarise(cameras: Sequence[CameraFrames]) -> Summary:
    """Return {camera: {"coverage": Table 2, "anomaly": Table 3 or None}} (and, with
    several LiDARs, "lidars": a table per LiDAR; with 3D boxes, "objects"))."""
    out: Summary = {}
    for c in cameras:
        if not c.metrics:
            continue
        tables: CameraSummary = {"coverage": _table2(c.metrics), "anomaly": _table3(c.anomaly)}
        lidars = _lidar_tables(c.metrics)
        if lidars:
            tables["lidars"] = lidars
        objects = object_table(c.objects)
        if objects is not None:
            tables["objects"] = objects
        out[c.camera] = tables
    return out


def message_fields(msg: Any) -> dict[str, Any]:
    """Return every field of a metrics or anomaly message (zeros included), time as ns;
    a repeated message field (FusionMetrics.lidars) as a list of such dicts."""
    out: dict[str, Any] = {}
    for f in msg.DESCRIPTOR.fields:
        value = getattr(msg, f.name)
        if f.name == "timestamp":
            out["timestamp_ns"] = value.seconds * 1_000_000_000 + value.nanos
        elif f.is_repeated and f.message_type is not None:
            out[f.name] = [message_fields(v) for v in value]
        else:
            out[f.name] = list(value) if f.is_repeated else value
    return out


@dataclass
class FusedRecording:
    """What a fused file says per frame: metrics and verdicts per camera, ground truth.

    `labels` maps a degraded frame's time (ns) to {condition: severity}; empty when the
    recording was not made by `mcapfuse degrade`. `lidars` are the entries of each
    LiDAR in the summary record (`lidar_entries`; empty in a file fused before them).
    """

    cameras: list[CameraFrames]
    labels: dict[int, dict[str, float]] = field(default_factory=dict)
    lidars: dict[str, Any] = field(default_factory=dict)


def lidar_entries(record: Mapping[str, str], path: Location) -> dict[str, Any]:
    """Return the entries of each LiDAR in a mcapfuse.summary record (its keys that are
    topics, "/..."; the others are camera names), decoded: {topic: {"deskew": {...}}}.

    Raises RecordingError for an entry that is not JSON.
    """
    out = {}
    for key, text in sorted(record.items()):
        if key.startswith("/"):
            try:
                out[key] = json.loads(text)
            except ValueError:
                raise RecordingError(
                    f"{path}: its mcapfuse.summary record's entry {key} is not JSON"
                ) from None
    return out


_ROW_SCHEMAS = ("mcapfuse.FusionMetrics", "mcapfuse.AnomalyScore", "mcapfuse.ObjectMetrics")


def read_fused(path: Location | str) -> FusedRecording:
    """Read the metrics, anomaly and ground-truth channels of a fused file in one pass.

    Only those channels are decoded (the images and scans beside them are not). Raises
    RecordingError when the file holds no /fusion/<camera>/metrics channel.
    """
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    from .messages import GROUND_TRUTH_TOPIC
    from .recording.read import messages_in_order, open_binary, read_summary, resolve_input

    path = resolve_input(location(path))
    cams: dict[str, CameraFrames] = {}
    labels: dict[int, dict[str, float]] = {}
    factory = DecoderFactory()
    with open_binary(path) as f:
        summary = read_summary(f, path)
        schemas = summary.schemas
        channels = summary.channels.values()
        topics = [
            c.topic
            for c in channels
            if c.topic == GROUND_TRUTH_TOPIC
            or (
                c.schema_id in schemas
                and schemas[c.schema_id].name in _ROW_SCHEMAS
                and len(c.topic.split("/")) == 4
                and c.topic.startswith("/fusion/")
            )
        ]
        f.seek(0)
        lidars: dict[str, Any] = {}
        for record in make_reader(f).iter_metadata():
            if record.name == "mcapfuse.summary":
                lidars = lidar_entries(record.metadata, path)
        f.seek(0)
        for schema, channel, message in messages_in_order(f, path, topics=topics):
            decoder = factory.decoder_for(channel.message_encoding, schema)
            if decoder is None:
                raise RecordingError(
                    f"{path}: topic {channel.topic!r} has no protobuf schema to decode "
                    f"(encoding {channel.message_encoding!r})"
                )
            msg = decoder(message.data)
            if channel.topic == GROUND_TRUTH_TOPIC:
                t = msg.timestamp.seconds * 1_000_000_000 + msg.timestamp.nanos
                labels[t] = {c.name: c.severity for c in msg.conditions}
                continue
            camera = channel.topic.split("/")[2]
            cam = cams.setdefault(camera, CameraFrames(camera))
            name = schema.name if schema is not None else ""
            if name == _ROW_SCHEMAS[2]:
                cam.objects.append(message_fields(msg))  # its objects as dicts too
                continue
            rows = cam.metrics if name == _ROW_SCHEMAS[0] else cam.anomaly
            rows.append(message_fields(msg))
    if not cams:
        raise RecordingError(
            f"{path} holds no /fusion/<camera>/metrics channel; run mcapfuse fuse first"
        )
    for cam in cams.values():
        cam.metrics.sort(key=lambda r: r["frame_index"])
        cam.anomaly.sort(key=lambda r: r["frame_index"])
        cam.objects.sort(key=lambda r: r["frame_index"])
    return FusedRecording([cams[k] for k in sorted(cams)], labels, lidars)


def _rows(pairs: Sequence[tuple[str, str]]) -> str:
    width = max(len(k) for k, _ in pairs)
    return "\n".join(f"  {k:<{width}}  {v}" for k, v in pairs)


def _indices(values: Sequence[int], most: int = 12) -> str:
    if not values:
        return "none"
    shown = ", ".join(str(v) for v in values[:most])
    return shown + (f", ... ({len(values)} in all)" if len(values) > most else "")


def _rule_text(table3: AnomalyTable) -> str:
    """Return the rule that flagged Table 3's frames, in words."""
    fitted = "the recording itself" if table3["model"] in ("", "self") else table3["model"]
    if table3["rule"] == "deviation":
        rule = f"a feature > {table3['deviation_threshold']:g} robust SDs from normal"
    else:
        rule = f"score > {table3['threshold']:.4f} (a fixed share)"
    if "lost_lidar_frames" in table3:
        rule += f", or a LiDAR that gave no points ({table3['lost_lidar_frames']} frames)"
    if "normal" in table3:
        return (
            f"{rule}, each frame from its drive's median of {table3['drive_frames']} frames; "
            f"the normal of {table3['normal']} in {fitted}"
        )
    return f"{rule}; fitted on {fitted}"


def format_tables(summary: Summary, lidars: Mapping[str, Any] | None = None) -> str:
    """Return the terminal tables of a summary, then the de-skew of each LiDAR in
    `lidars` (`FusedRecording.lidars`)."""
    blocks = []
    for camera, s in summary.items():
        c = s["coverage"]
        blocks.append(
            f"{camera}: LiDAR-camera coverage (Table 2)\n"
            + _rows(
                [
                    ("frames", f"{c['frames']}"),
                    ("mean LiDAR points", f"{c['mean_lidar_points']:,.0f}"),
                    ("mean projected points", f"{c['mean_projected_points']:,.0f}"),
                    ("coverage mean", f"{c['coverage_mean_pct']:.2f} %"),
                    (
                        "coverage min / max",
                        f"{c['coverage_min_pct']:.2f} / {c['coverage_max_pct']:.2f} %",
                    ),
                    ("coverage std", f"{c['coverage_std_pct']:.2f} %"),
                    (
                        "low-coverage threshold (mu - 2 sigma)",
                        f"{c['low_coverage_threshold_pct']:.2f} %",
                    ),
                    (
                        "frames under it",
                        f"{c['low_coverage_frames']}: {_indices(c['low_coverage_frame_indices'])}",
                    ),
                ]
            )
        )
        if "lidars" in s:
            blocks.append(_format_lidars(camera, s["lidars"]))
        a = s["anomaly"]
        if a is not None:
            blocks.append(
                f"{camera}: anomaly detection (Table 3, features '{a['feature_set']}')\n"
                + _rows(
                    [
                        ("frames evaluated", f"{a['frames_evaluated']}"),
                        (
                            "anomalous frames",
                            f"{a['anomalous_frames']} ({a['anomalous_share_pct']:.2f} %)",
                        ),
                        ("flagged by", _rule_text(a)),
                        ("score mean / std", f"{a['score_mean']:.4f} / {a['score_std']:.4f}"),
                        ("score min / max", f"{a['score_min']:.4f} / {a['score_max']:.4f}"),
                        ("example anomalous frames", _indices(a["example_anomalous_frames"])),
                        *_drive_rows(a),
                    ]
                )
            )
        if "objects" in s:
            blocks.append(format_objects(camera, s["objects"]))
    deskew = _format_deskew(lidars or {})
    if deskew:
        blocks.append(deskew)
    return "\n\n".join(blocks)


def _format_deskew(lidars: Mapping[str, Any]) -> str:
    """Return the terminal block of each LiDAR's de-skew ("" when none is recorded)."""
    rows = []
    modes = set()
    for topic, entry in lidars.items():
        d = entry.get("deskew")
        if not isinstance(d, dict):
            continue
        modes.add(str(d.get("mode", "")))
        text = f"{d.get('deskewed', 0)} of {d.get('paired', 0)} paired scans moved"
        rows.append((topic, text + (f"; {d['note']}" if d.get("note") else "")))
    if not rows:
        return ""
    return f"de-skew per LiDAR (--deskew {', '.join(sorted(modes))})\n" + _rows(rows)


def _format_lidars(camera: str, tables: Sequence[LidarTable]) -> str:
    """Return the terminal block of the per-LiDAR tables of a camera."""
    lines = [f"{camera}: coverage per LiDAR"]
    for t in tables:
        lines.append(
            f"  {t['lidar_topic']}\n"
            + _rows(
                [
                    ("mean LiDAR points", f"{t['mean_lidar_points']:,.0f}"),
                    ("mean projected points", f"{t['mean_projected_points']:,.0f}"),
                    ("coverage mean", f"{t['coverage_mean_pct']:.2f} %"),
                    (
                        "coverage min / max",
                        f"{t['coverage_min_pct']:.2f} / {t['coverage_max_pct']:.2f} %",
                    ),
                    (
                        "frames without points",
                        f"{t['frames_without_points']}: "
                        f"{_indices(t['frame_indices_without_points'])}",
                    ),
                ]
            )
        )
    return "\n".join(lines)


def _drive_rows(table3: AnomalyTable) -> list[tuple[str, str]]:
    """Return the terminal row of the drive's offset from the model's references."""
    if "normal" not in table3:
        return []
    where = ", ".join(table3["drive_reasons"][:1]) or "-"
    return [
        (
            "drive vs the model's references",
            f"{table3['drive_deviation']:.1f} robust SDs ({where}; not a verdict)",
        )
    ]


def write_csv(cameras: Sequence[CameraFrames]) -> str:
    """Return one CSV row per frame and camera: every metric, then the anomaly verdict.

    With several LiDARs each LiDAR's figures are columns "lidars[<topic>].<field>" (a
    LiDAR missing from a frame: empty cells); there is no "lidars" column.
    """
    metric_keys: list[str] = []
    rows = {id(r): _flat(r) for c in cameras for r in c.metrics}
    for c in cameras:
        for r in c.metrics:
            metric_keys.extend(k for k in rows[id(r)] if k not in metric_keys)
    extra = ["score", "is_anomaly", "threshold", "feature_set"]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["camera", *metric_keys, *extra])
    for c in cameras:
        verdicts = {r["frame_index"]: r for r in c.anomaly}
        for r in c.metrics:
            v = verdicts.get(r["frame_index"], {})
            flat = rows[id(r)]
            w.writerow(
                [c.camera, *(flat.get(k, "") for k in metric_keys), *(v.get(k, "") for k in extra)]
            )
    return buf.getvalue()


def _flat(row: dict[str, Any]) -> dict[str, Any]:
    """Return a metrics row with its LiDAR contributions as "lidars[<topic>].<field>"."""
    out = {k: v for k, v in row.items() if k != "lidars"}
    for c in row.get("lidars") or ():
        for k, v in c.items():
            if k != "lidar_topic":
                out[f"lidars[{c['lidar_topic']}].{k}"] = v
    return out


def write_plot(cameras: Sequence[CameraFrames], summary: Summary, path: Location) -> None:
    """Plot coverage across frames with its mean and mu - 2 sigma line, anomalies marked,
    and the anomaly score below (the paper's Figure 5), one column per camera."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cams = [c for c in cameras if c.metrics]
    fig, axes = plt.subplots(2, len(cams), figsize=(10 * len(cams), 6), sharex="col", squeeze=False)
    for k, c in enumerate(cams):
        s = summary[c.camera]["coverage"]
        idx = np.array([r["frame_index"] for r in c.metrics])
        cov = np.array([r["coverage_pct"] for r in c.metrics])
        top, bottom = axes[0, k], axes[1, k]
        top.plot(idx, cov, color="tab:blue", lw=1, label="coverage")
        top.axhline(
            s["coverage_mean_pct"],
            color="tab:green",
            ls="--",
            lw=1,
            label=f"mean {s['coverage_mean_pct']:.2f} %",
        )
        top.axhline(
            s["low_coverage_threshold_pct"],
            color="tab:orange",
            ls=":",
            lw=1.5,
            label=f"mu - 2 sigma {s['low_coverage_threshold_pct']:.2f} %",
        )
        if c.anomaly:
            flagged = {r["frame_index"] for r in c.anomaly if r["is_anomaly"]}
            mask = np.array([i in flagged for i in idx])
            if mask.any():
                top.scatter(
                    idx[mask], cov[mask], color="tab:red", s=18, zorder=3, label="anomalous"
                )
            score = np.array([r["score"] for r in c.anomaly])
            aidx = np.array([r["frame_index"] for r in c.anomaly])
            bottom.plot(aidx, score, color="tab:purple", lw=1, label="anomaly score")
            bottom.axhline(
                c.anomaly[0]["threshold"], color="tab:red", ls="--", lw=1, label="threshold"
            )
            bottom.legend(loc="upper right", fontsize=8)
        top.set_title(f"{c.camera}: LiDAR points projected into the image")
        top.set_ylabel("coverage (%)")
        top.legend(loc="upper right", fontsize=8)
        bottom.set_ylabel("anomaly score")
        bottom.set_xlabel("frame")
        top.grid(alpha=0.3)
        bottom.grid(alpha=0.3)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def report_json(summary: Summary, lidars: Mapping[str, Any] | None = None) -> str:
    """Return the summary as JSON text (same numbers as the tables), with each LiDAR's
    entry of `lidars` under its topic, as the summary record has them."""
    return json.dumps({**summary, **(lidars or {})}, indent=2, sort_keys=True)


#: `ReportOptions.csv` that asks for the CSV text alone (`mcapfuse report --csv -`).
STDOUT = Path("-")


@dataclass(frozen=True, kw_only=True)
class ReportOptions:
    """Options of `mcapfuse report`: `json` gives the tables as JSON text; `csv` writes
    one row per frame to that file (STDOUT: only into `Report.csv`); `plot` writes
    coverage and the anomaly score over frames to that image (PNG by default, the
    format its suffix names)."""

    json: bool = False
    csv: Location | None = None
    plot: Location | None = None

    def __post_init__(self) -> None:
        """Refuse a bad value (UsageError naming the option) before any file is opened."""
        check_flag("--json", self.json)
        for name, value in (("--csv", self.csv), ("--plot", self.plot)):
            if value is not None and not (
                isinstance(value, str | os.PathLike | Url) and str(value)
            ):
                fail(name, "None or a file path or URL", value)
        plot = None if self.plot is None else location(self.plot)
        if plot == STDOUT:
            fail("--plot", "an image file path (not '-')", str(self.plot))
        if plot is not None and self.csv is not None and plot == location(self.csv):
            fail("--csv, --plot", "two different files", str(self.plot))


@dataclass(frozen=True)
class Report:
    """What `report` found: `summary` the tables' numbers (per camera), `text` the tables
    (or their JSON, with `ReportOptions.json`), `csv` the per-frame rows when asked for."""

    summary: Summary
    text: str
    csv: str | None


def report(path: Location | str, options: ReportOptions = ReportOptions()) -> Report:
    """Read the fused file `path` and return its report; write the CSV and plot asked for.

    Raises RecordingError when `path` is not a fused file; nothing is written then.
    """
    fused = read_fused(path)
    cameras = fused.cameras
    summary = summarise(cameras)
    lidars = fused.lidars
    text = report_json(summary, lidars) if options.json else format_tables(summary, lidars)
    rows = None
    if options.csv is not None:
        rows = write_csv(cameras)
        if location(options.csv) != STDOUT:
            write_atomic(location(options.csv), rows)
    if options.plot is not None:
        write_plot(cameras, summary, location(options.plot))
    return Report(summary, text, rows)
