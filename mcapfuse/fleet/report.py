"""The fleet report: DIR/fleet.json, DIR/fleet.csv and DIR/fleet.html from the outputs.

fleet.json holds per recording Table 2 (coverage) and Table 3 (anomalies) per camera,
the calibration-suspect frames and its totals, or the one-line error of a recording
that failed; fleet.csv one row per fused frame of the whole fleet; fleet.html one
self-contained page (no network needed): the recordings worst first in a table that
sorts by any column, a small coverage/score plot per recording (inline SVG) and
thumbnails of its most anomalous frames (their three-panel view, else depth and
overlay stacked) with the reasons their Log message gives.
"""

from __future__ import annotations

import base64
import csv
import html
import io
import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..atomic import write_atomic
from ..errors import McapfuseError, UsageError
from ..fuse.contract import EVENTS_TOPIC, output_topics
from ..recording.read import read_summary
from ..report import CameraFrames, read_fused, summarise, write_csv
from ..storage import Location, location

__all__ = ["Entry", "fleet_report", "recording_entry", "write_report"]

# Thumbnails per recording, and their width in pixels.
THUMBNAILS = 3
THUMB_WIDTH = 360
PLOT_W, PLOT_H = 220, 56


@dataclass
class Entry:
    """One recording of the report: its JSON summary, plot series, thumbnails, CSV rows."""

    summary: dict[str, Any]
    series: dict[str, Any] = field(default_factory=dict)
    thumbnails: list[dict[str, Any]] = field(default_factory=list)
    csv: str = ""


def _totals(cameras: list[CameraFrames]) -> dict[str, Any]:
    rows = [r for c in cameras for r in c.metrics]
    verdicts = [r for c in cameras for r in c.anomaly]
    cov = np.array([r["coverage_pct"] for r in rows], dtype=np.float64)
    low = 0
    for c in cameras:
        if c.metrics:
            cc = np.array([r["coverage_pct"] for r in c.metrics])
            low += int(np.sum(cc < cc.mean() - 2 * cc.std()))
    flagged = sum(1 for r in verdicts if r["is_anomaly"])
    return {
        "frames": len(rows),
        "coverage_mean_pct": float(cov.mean()) if len(cov) else 0.0,
        "coverage_min_pct": float(cov.min()) if len(cov) else 0.0,
        "low_coverage_frames": low,
        "anomalous_frames": flagged,
        "anomalous_share_pct": 100.0 * flagged / len(verdicts) if verdicts else 0.0,
        "score_max": max((float(r["score"]) for r in verdicts), default=0.0),
        **_drive_offset(cameras),
        "calibration_suspect_frames": sum(1 for r in rows if r.get("calibration_suspect")),
    }


def _drive_offset(cameras: list[CameraFrames]) -> dict[str, Any]:
    """Return how unlike the model's references the recording is as a whole: the largest
    drive_deviation of its cameras and that camera's furthest feature (not a verdict)."""
    firsts = [(float(c.anomaly[0].get("drive_deviation", 0.0)), c) for c in cameras if c.anomaly]
    if not firsts:
        return {"drive_deviation_max": 0.0, "drive_offset": ""}
    value, cam = max(firsts, key=lambda vc: (vc[0], vc[1].camera))
    reasons = cam.anomaly[0].get("drive_reasons") or []
    return {
        "drive_deviation_max": value,
        "drive_offset": f"{cam.camera}: {reasons[0]}" if reasons else "",
    }


def recording_entry(output: Location) -> Entry:
    """Read a fused output's metrics, verdicts and worst frames into a report entry."""
    fused = read_fused(output)
    cameras = fused.cameras
    tables = summarise(cameras)
    for c in cameras:
        if c.camera in tables:
            tables[c.camera]["calibration_suspect_frames"] = [
                int(r["frame_index"]) for r in c.metrics if r.get("calibration_suspect")
            ]
    summary = {
        "recording": output.name,
        "status": "done",
        "error": None,
        **_totals(cameras),
        "cameras": tables,
    }
    worst = sorted(
        ((r, c.camera) for c in cameras for r in c.anomaly if r["is_anomaly"]),
        key=lambda rc: (-float(rc[0]["score"]), rc[1], rc[0]["frame_index"]),
    )[:THUMBNAILS]
    thumbs = _thumbnails(output, [(cam, r) for r, cam in worst])
    summary["worst_frames"] = [
        {
            "camera": t["camera"],
            "frame_index": t["frame_index"],
            "score": t["score"],
            "reasons": t["reasons"],
        }
        for t in thumbs
    ]
    first = next((c for c in cameras if c.metrics), None)
    series: dict[str, Any] = {}
    if first is not None:
        series = {
            "camera": first.camera,
            "coverage": [float(r["coverage_pct"]) for r in first.metrics],
            "score": [float(r["score"]) for r in first.anomaly],
            "anomalous": [i for i, r in enumerate(first.anomaly) if r["is_anomaly"]],
            "threshold": float(first.anomaly[0]["threshold"]) if first.anomaly else None,
        }
    return Entry(summary, series, thumbs, write_csv(cameras))


def _image(data: bytes) -> Any:
    import cv2

    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)


def _thumbnails(output: Location, frames: list[tuple[str, dict[str, Any]]]) -> list[dict[str, Any]]:
    """Return each frame's thumbnail (base64 JPEG) and its Log message's text."""
    import cv2
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from foxglove_schemas_protobuf.Log_pb2 import Log
    from mcap.reader import make_reader

    out = []
    with output.open("rb") as f:
        summary = read_summary(f, output)
        reader = make_reader(f)
        # Topics whose messages are foxglove.CompressedImage: the views, a camera's images.
        images_on = {
            c.topic
            for c in summary.channels.values()
            if c.schema_id in summary.schemas
            and summary.schemas[c.schema_id].name == "foxglove.CompressedImage"
        }
        for camera, row in frames:
            t = int(row["timestamp_ns"])
            names = output_topics(camera)
            views = (
                [names["panel"]]
                if names["panel"] in images_on
                else [row.get("camera_topic", ""), names["depth"], names["overlay"]]
            )
            wanted = [v for v in views if v in images_on]
            images: dict[str, Any] = {}
            reasons = ", ".join(row.get("reasons", []))
            for _, channel, message in reader.iter_messages(
                topics=[*wanted, EVENTS_TOPIC], starting_at=t, ending_at=t
            ):
                if channel.topic == EVENTS_TOPIC:
                    text = Log.FromString(message.data).message
                    if text.startswith(f"{camera} frame {row['frame_index']}:"):
                        reasons = text
                elif channel.topic not in images:
                    images[channel.topic] = _image(CompressedImage.FromString(message.data).data)
            shown = [images[v] for v in wanted if images.get(v) is not None]
            data = ""
            if shown:
                width = min(im.shape[1] for im in shown)
                picture = np.vstack([im[:, :width] for im in shown])
                scale = THUMB_WIDTH / picture.shape[1]
                small = cv2.resize(
                    picture,
                    (THUMB_WIDTH, max(1, round(picture.shape[0] * scale))),
                    interpolation=cv2.INTER_AREA,
                )
                ok, jpeg = cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, 80])
                data = base64.b64encode(jpeg.tobytes()).decode() if ok else ""
            out.append(
                {
                    "camera": camera,
                    "frame_index": int(row["frame_index"]),
                    "score": float(row["score"]),
                    "reasons": reasons,
                    "jpeg": data,
                }
            )
    return out


def _failed_entry(name: str, error: str) -> Entry:
    return Entry({"recording": name, "status": "failed", "error": error, "cameras": {}})


def _worst_first(e: Entry) -> tuple[Any, ...]:
    s = e.summary
    return (
        s["status"] != "failed",
        -s.get("anomalous_share_pct", 0.0),
        s.get("coverage_mean_pct", 0.0),
        s["recording"],
    )


def fused_outputs(out_dir: Location) -> list[Location]:
    """Return the fused outputs of a fleet folder (not the hidden partial files)."""
    return sorted((p for p in out_dir.glob("*.mcap") if not p.name.startswith(".")), key=str)


def write_report(
    out_dir: Location, *, client: Any = None, failed: dict[str, str] | None = None
) -> list[Entry]:
    """Write fleet.json, fleet.csv and fleet.html of the fused outputs in `out_dir`.

    `failed` maps recordings that failed to their error; None keeps the failures of the
    previous fleet.json whose recording still has no output. With a Dask `client`, the
    outputs are read in its tasks.
    """
    outputs = fused_outputs(out_dir)
    if failed is None:
        failed = _previous_failures(out_dir)
    failed = {n: e for n, e in failed.items() if not (out_dir / n).exists()}
    entries = []
    if client is not None:
        futures = client.map(recording_entry, outputs, pure=False)
        results = [(p, f) for p, f in zip(outputs, futures, strict=True)]
    else:
        results = [(p, None) for p in outputs]
    for path, future in results:
        try:
            entry = future.result() if future is not None else recording_entry(path)
        except Exception as err:  # not a fused file, or unreadable: say so in its row
            entry = _failed_entry(path.name, f"{path}: cannot be reported ({err})")
        entries.append(entry)
    entries.extend(_failed_entry(n, e) for n, e in sorted(failed.items()))
    entries.sort(key=_worst_first)
    write_atomic(out_dir / "fleet.json", _json(entries))
    write_atomic(out_dir / "fleet.csv", _csv(entries))
    write_atomic(out_dir / "fleet.html", _html(entries))
    return entries


def fleet_report(out_dir: Location | str) -> list[Entry]:
    """Rebuild the fleet report of `out_dir` (a folder or a URL; `mcapfuse fleet
    report`); return its rows.

    Raises UsageError when `out_dir` is not a folder, StorageError when it cannot be
    reached.
    """
    out_dir = location(out_dir)
    if not out_dir.is_dir():
        raise UsageError(f"{out_dir} is not a folder; expected a fleet's --out-dir")
    return write_report(out_dir)


def _previous_failures(out_dir: Location) -> dict[str, str]:
    try:
        doc = json.loads((out_dir / "fleet.json").read_text(encoding="utf-8"))
        return {
            r["recording"]: r["error"] for r in doc["recordings"] if r.get("status") == "failed"
        }
    except (OSError, McapfuseError, ValueError, KeyError, TypeError):
        return {}


def _json(entries: list[Entry]) -> str:
    done = [e.summary for e in entries if e.summary["status"] == "done"]
    frames = sum(s["frames"] for s in done)
    flagged = sum(s["anomalous_frames"] for s in done)
    totals = {
        "recordings": len(entries),
        "done": len(done),
        "failed": len(entries) - len(done),
        "frames": frames,
        "anomalous_frames": flagged,
        "anomalous_share_pct": 100.0 * flagged / frames if frames else 0.0,
        "calibration_suspect_frames": sum(s["calibration_suspect_frames"] for s in done),
    }
    doc = {"recordings": [e.summary for e in entries], "totals": totals}
    return json.dumps(doc, indent=1, sort_keys=True) + "\n"


def _csv(entries: list[Entry]) -> str:
    columns: list[str] = []
    rows: list[dict[str, str]] = []
    for e in entries:
        if not e.csv:
            continue
        reader = csv.DictReader(io.StringIO(e.csv))
        columns.extend(c for c in reader.fieldnames or [] if c not in columns)
        rows.extend({"recording": e.summary["recording"], **r} for r in reader)
    buf = io.StringIO()
    w = csv.DictWriter(buf, ["recording", *columns], lineterminator="\n", restval="")
    w.writeheader()
    w.writerows(rows)
    return buf.getvalue()


# (header, summary key, format) of the table's sortable columns
_COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("recording", "recording", "text"),
    ("status", "status", "text"),
    ("frames", "frames", "{:d}"),
    ("coverage mean %", "coverage_mean_pct", "{:.2f}"),
    ("coverage min %", "coverage_min_pct", "{:.2f}"),
    ("low-coverage frames", "low_coverage_frames", "{:d}"),
    ("anomalous frames", "anomalous_frames", "{:d}"),
    ("anomalous %", "anomalous_share_pct", "{:.1f}"),
    ("max score", "score_max", "{:.3f}"),
    ("drive vs references (SDs)", "drive_deviation_max", "{:.1f}"),
    ("drive furthest off in", "drive_offset", "text"),
    ("calibration-suspect frames", "calibration_suspect_frames", "{:d}"),
)


def _cell(value: Any, fmt: str) -> str:
    if value is None:
        return '<td data-v=""></td>'
    if fmt == "text":
        text = html.escape(str(value))
        return f'<td data-v="{text}">{text}</td>'
    return f'<td data-v="{value}">{fmt.format(value)}</td>'


def _scale(values: list[float], lo: float, hi: float) -> list[float]:
    span = hi - lo if hi > lo else 1.0
    return [PLOT_H - 4 - (PLOT_H - 8) * (v - lo) / span for v in values]


def _plot(series: dict[str, Any]) -> str:
    """Return an inline SVG of coverage (blue) and anomaly score (purple) over frames."""
    cov, score = series.get("coverage", []), series.get("score", [])
    if not cov:
        return ""
    n = max(len(cov), 2)

    def xs(k: int) -> float:
        return 2 + (PLOT_W - 4) * k / (n - 1)

    def line(ys: list[float], colour: str) -> str:
        pts = " ".join(f"{xs(k):.1f},{y:.1f}" for k, y in enumerate(ys))
        return f'<polyline fill="none" stroke="{colour}" stroke-width="1.2" points="{pts}"/>'

    parts = [line(_scale(cov, min(cov), max(cov)), "#1f77b4")]
    threshold = series.get("threshold")
    if score:
        lo = min(*score, threshold or score[0])
        hi = max(*score, threshold or score[0])
        ys = _scale(score, lo, hi)
        parts.append(line(ys, "#9467bd"))
        if threshold is not None:
            (ty,) = _scale([threshold], lo, hi)
            parts.append(
                f'<line x1="0" x2="{PLOT_W}" y1="{ty:.1f}" y2="{ty:.1f}" stroke="#d62728" '
                'stroke-dasharray="3,2" stroke-width="0.8"/>'
            )
        parts.extend(
            f'<circle cx="{xs(k):.1f}" cy="{ys[k]:.1f}" r="2.2" fill="#d62728"/>'
            for k in series.get("anomalous", [])
        )
    title = (
        f"{series['camera']}: coverage {min(cov):.2f}-{max(cov):.2f} % (blue), "
        "anomaly score (purple), threshold (red)"
    )
    return (
        f'<svg class="plot" width="{PLOT_W}" height="{PLOT_H}" viewBox="0 0 {PLOT_W} {PLOT_H}" '
        f'role="img"><title>{html.escape(title)}</title>{"".join(parts)}</svg>'
    )


def _thumbs(entry: Entry) -> str:
    items = []
    for t in entry.thumbnails:
        caption = html.escape(f"{t['camera']} frame {t['frame_index']}, score {t['score']:.3f}")
        img = (
            f'<img class="thumb" alt="{caption}" src="data:image/jpeg;base64,{t["jpeg"]}">'
            if t["jpeg"]
            else ""
        )
        items.append(
            f"<figure>{img}<figcaption><b>{caption}</b><br>{html.escape(t['reasons'])}"
            "</figcaption></figure>"
        )
    return "".join(items)


def _row(e: Entry) -> str:
    s = e.summary
    cells = [_cell(s.get(key), fmt) for _, key, fmt in _COLUMNS]
    if s["status"] == "failed":
        cells.append(f'<td class="error" colspan="2">{html.escape(s["error"] or "")}</td>')
    else:
        cells.append(f'<td>{_plot(e.series)}</td><td class="worst">{_thumbs(e)}</td>')
    return f'<tr class="{s["status"]}">{"".join(cells)}</tr>'


_STYLE = """
body{font:14px system-ui,sans-serif;margin:1.5em;color:#222}
table{border-collapse:collapse}th,td{border:1px solid #ccc;padding:4px 6px;vertical-align:top}
th[data-col]{cursor:pointer;background:#f3f3f3;user-select:none}
th[aria-sort=ascending]::after{content:" \\25B2"}th[aria-sort=descending]::after{content:" \\25BC"}
tr.failed{background:#fdecea}td.error{color:#a00}
td.worst{display:flex;flex-wrap:wrap;gap:6px;border:0}
figure{margin:0;width:240px}figcaption{font-size:11px}img.thumb{display:block;width:240px}
"""

_SCRIPT = """
function sortTable(th){
  const table=th.closest('table'),body=table.tBodies[0],col=th.cellIndex;
  const numeric=th.dataset.type==='num',asc=th.getAttribute('aria-sort')!=='ascending';
  table.querySelectorAll('th').forEach(h=>h.removeAttribute('aria-sort'));
  const key=r=>r.cells[col].dataset.v;
  const rows=Array.from(body.rows);
  rows.sort((a,b)=>{
    let c;
    if(numeric){
      const x=parseFloat(key(a)),y=parseFloat(key(b));
      if(isNaN(x)||isNaN(y)) return isNaN(x)-isNaN(y);
      c=x-y;
    }else{c=key(a).localeCompare(key(b));}
    return asc?c:-c;
  });
  rows.forEach(r=>body.appendChild(r));
  th.setAttribute('aria-sort',asc?'ascending':'descending');
}
document.querySelectorAll('th[data-col]').forEach(th=>th.addEventListener('click',()=>sortTable(th)));
"""


def _html(entries: list[Entry]) -> str:
    totals = json.loads(_json(entries))["totals"]
    head = "".join(
        f'<th data-col="{key}" data-type="{"text" if fmt == "text" else "num"}">'
        f"{html.escape(name)}</th>"
        for name, key, fmt in _COLUMNS
    )
    rows = "\n".join(_row(e) for e in entries)
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>mcapfuse fleet report</title>
<link rel="icon" href="data:,"><style>{_STYLE}</style></head><body>
<h1>mcapfuse fleet report</h1>
<p>{totals["recordings"]} recordings: {totals["done"]} fused, {totals["failed"]} failed;
{totals["frames"]} frames, {totals["anomalous_frames"]} anomalous
({totals["anomalous_share_pct"]:.1f} %), {totals["calibration_suspect_frames"]}
calibration-suspect. Worst first; click a column to sort by it. A frame is anomalous
when it lies far from its own drive's median, in the spread its camera shows within the
reference drives; "drive vs references" is how far the drive's median lies from the
references' (another place lies far off too: it says where, it is not a verdict).</p>
<table id="fleet"><thead><tr>{head}<th>coverage / score</th><th>most anomalous frames</th></tr>
</thead><tbody>
{rows}
</tbody></table>
<script>{_SCRIPT}</script>
</body></html>
"""
