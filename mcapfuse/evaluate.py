"""`mcapfuse evaluate`: how well the anomaly detector catches the degradations applied.

Reads a fused file that holds the ground truth of `mcapfuse degrade` (the
/mcapfuse/ground_truth channel, copied by fuse) and its per-frame metrics, refits the
Isolation Forest for each feature set (paper, lidar, camera, all) from the stored
metrics, on the recording itself or on a clean reference, and reports per condition:
precision, recall, F1 and false-alarm rate of the verdict (the model's rule: deviation by
default, or a fixed share with contamination), AUROC of the score, how each metric
moved from clean to degraded frames, and the drift detector's hits and false alarms.
Frames are matched to their labels by the camera image's timestamp.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from .anomaly import (
    DEFAULT_CONTAMINATION,
    DEFAULT_DEVIATION,
    FEATURE_SETS,
    feature_table,
    fit_model,
    with_lidars,
)
from .atomic import save_figure
from .errors import RecordingError
from .messages import GROUND_TRUTH_TOPIC
from .validate import check_anomaly, fail

__all__ = ["MOVED_METRICS", "EvaluateOptions", "evaluate", "format_evaluation"]

MOVED_METRICS = (
    "coverage_pct",
    "n_valid",
    "depth_rmse_m",
    "intensity_mean",
    "brightness_mean",
    "contrast_rms",
    "sharpness",
    "dark_channel_mean",
    "edge_alignment",
)


def _auroc(scores: npt.NDArray[np.float64], positive: npt.NDArray[np.bool_]) -> float | None:
    if positive.all() or not positive.any():
        return None
    from sklearn.metrics import roc_auc_score

    return float(roc_auc_score(positive, scores))


def _prf(flagged: npt.NDArray[np.bool_], positive: npt.NDArray[np.bool_]) -> dict[str, float]:
    tp = int(np.sum(flagged & positive))
    fp = int(np.sum(flagged & ~positive))
    fn = int(np.sum(~flagged & positive))
    precision = tp / (tp + fp) if tp + fp else 0.0
    recall = tp / (tp + fn) if tp + fn else 0.0
    f1 = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
    negatives = int(np.sum(~positive))
    false_alarms = fp / negatives if negatives else 0.0
    return {"precision": precision, "recall": recall, "f1": f1, "false_alarm_rate": false_alarms}


@dataclass(frozen=True, kw_only=True)
class EvaluateOptions:
    """Options of `mcapfuse evaluate`: `reference` a fused clean recording to fit the
    models on too (beside the recording itself), the Isolation Forest's seed and the
    rule (flag beyond `deviation` robust SDs, or a fixed share `contamination`)."""

    reference: Path | None = None
    seed: int = 0
    contamination: float | str | None = DEFAULT_CONTAMINATION
    deviation: float = DEFAULT_DEVIATION

    def __post_init__(self) -> None:
        """Refuse a bad value (UsageError naming the option) before any file is opened."""
        if self.reference is not None and not isinstance(self.reference, str | os.PathLike):
            fail("--reference", "None or the path of a fused .mcap file", self.reference)
        check_anomaly(seed=self.seed, contamination=self.contamination, deviation=self.deviation)


def evaluate(fused: Path, options: EvaluateOptions = EvaluateOptions()) -> dict[str, Any]:
    """Return the evaluation of every fused camera of `fused` (see the module docstring).

    Raises RecordingError when the file holds no ground truth or no metrics.
    """
    from .report import read_fused

    reference, seed = options.reference, options.seed
    contamination, deviation = options.contamination, options.deviation

    recording = read_fused(fused)
    if not recording.labels:
        raise RecordingError(
            f"{fused} holds no {GROUND_TRUTH_TOPIC} channel; fuse a recording made by "
            "mcapfuse degrade (without --sidecar, so the ground truth is copied)"
        )
    refs = {}
    if reference is not None:
        refs = {c.camera: c.metrics for c in read_fused(reference).cameras}
    out: dict[str, Any] = {}
    for cam in recording.cameras:
        rows = cam.metrics
        cond_of = [recording.labels.get(int(r["timestamp_ns"]), {}) for r in rows]
        clean = np.array([not c for c in cond_of])
        names = sorted({n for c in cond_of for n in c})
        has = {name: np.array([name in c for c in cond_of]) for name in names}
        fits: dict[str, dict[str, Any]] = {}
        for fit_on in ["self", *(["reference"] if cam.camera in refs else [])]:
            for set_name, base in FEATURE_SETS.items():
                features = with_lidars(base, rows)
                table = feature_table(rows, features)
                train = table if fit_on == "self" else feature_table(refs[cam.camera], features)
                model = fit_model(
                    train,
                    feature_set=set_name,
                    features=features,
                    seed=seed,
                    contamination=contamination,
                    deviation_threshold=deviation,
                )
                s = model.score(table)
                per: dict[str, Any] = {}
                for name, mask in has.items():
                    keep = mask | clean  # this condition against the clean frames
                    per[name] = {
                        **_prf(s.is_anomaly[keep], mask[keep]),
                        "auroc": _auroc(s.score[keep], mask[keep]),
                    }
                fits.setdefault(fit_on, {})[set_name] = per
        suspect = np.array([bool(r.get("calibration_suspect", False)) for r in rows])
        conditions: dict[str, Any] = {}
        for name, mask in has.items():
            moved = {}
            for metric in MOVED_METRICS:
                values = np.array([float(r.get(metric, 0.0)) for r in rows])
                before = float(values[clean].mean()) if clean.any() else float("nan")
                after = float(values[mask].mean())
                change = 100.0 * (after - before) / abs(before) if before else float("nan")
                moved[metric] = {"clean": before, "degraded": after, "change_pct": change}
            conditions[name] = {
                "frames": int(mask.sum()),
                "severity": sorted({c[name] for c in cond_of if name in c}),
                "metrics": moved,
                "drift_hit_rate": float(suspect[mask].mean()),
            }
        out[cam.camera] = {
            "frames": len(rows),
            "clean_frames": int(clean.sum()),
            "drift_false_alarm_rate": float(suspect[clean].mean()) if clean.any() else None,
            "rule": _rule(contamination, deviation),
            "conditions": conditions,
            "detection": fits,
        }
    return out


def _rule(contamination: float | str | None, deviation: float) -> str:
    """Return the verdict's rule in words."""
    if contamination is None:
        return f"deviation > {deviation:g} robust standard deviations"
    return f"a fixed share (contamination {contamination})"


def _num(v: float | None, fmt: str = ".2f") -> str:
    return "-" if v is None or (isinstance(v, float) and np.isnan(v)) else format(v, fmt)


def format_evaluation(result: dict[str, Any]) -> str:
    """Return the terminal tables of an evaluation."""
    blocks = []
    for camera, r in result.items():
        lines = [f"{camera}: {r['frames']} frames, {r['clean_frames']} clean"]
        for fit_on, sets in r["detection"].items():
            where = "the recording itself" if fit_on == "self" else "the reference"
            lines.append(f"  detection, fitted on {where}, verdict by {r['rule']}:")
            lines.append(
                f"    {'condition':<11}{'features':<9}{'precision':>10}{'recall':>8}{'F1':>6}"
                f"{'false alarms':>14}{'AUROC':>7}"
            )
            for name in r["conditions"]:
                for set_name, per in sets.items():
                    m = per[name]
                    lines.append(
                        f"    {name:<11}{set_name:<9}{m['precision']:>10.2f}{m['recall']:>8.2f}"
                        f"{m['f1']:>6.2f}{m['false_alarm_rate']:>14.2f}{_num(m['auroc']):>7}"
                    )
        lines.append("  how the metrics moved (mean over clean frames -> degraded frames):")
        for name, c in r["conditions"].items():
            sev = ", ".join(f"{s:g}" for s in c["severity"])
            hits = f", drift detector hit rate {c['drift_hit_rate']:.2f}" if name == "drift" else ""
            lines.append(f"    {name} (severity {sev}, {c['frames']} frames){hits}")
            for metric, m in c["metrics"].items():
                lines.append(
                    f"      {metric:<20}{_num(m['clean'], '.4g'):>10} -> "
                    f"{_num(m['degraded'], '.4g'):>10}  ({_num(m['change_pct'], '+.1f')} %)"
                )
        if "drift" in r["conditions"]:
            rate = _num(r["drift_false_alarm_rate"])
            lines.append(f"  drift detector false-alarm rate on clean frames: {rate}")
        blocks.append("\n".join(lines))
    return "\n\n".join(blocks)


def evaluation_json(result: dict[str, Any]) -> str:
    """Return the evaluation as JSON (NaN written as null)."""

    def clean(v: Any) -> Any:
        if isinstance(v, float) and not np.isfinite(v):
            return None
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, list):
            return [clean(x) for x in v]
        return v

    return json.dumps(clean(result), indent=2, sort_keys=True)


def write_evaluation_plot(result: dict[str, Any], path: Path, names: Sequence[str] = ()) -> None:
    """Bar chart of AUROC per condition and feature set (fitted on the recording itself)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cams = list(result)
    fig, axes = plt.subplots(1, len(cams), figsize=(8 * len(cams), 4), squeeze=False)
    for ax, camera in zip(axes[0], cams, strict=True):
        r = result[camera]
        conds = list(names or r["conditions"])
        sets = list(FEATURE_SETS)
        x = np.arange(len(conds))
        for k, set_name in enumerate(sets):
            vals = [r["detection"]["self"][set_name][c]["auroc"] or 0.0 for c in conds]
            ax.bar(x + (k - 1.5) * 0.2, vals, 0.2, label=set_name)
        ax.set_xticks(x, conds)
        ax.set_ylim(0, 1.05)
        ax.axhline(0.5, color="grey", lw=0.8, ls=":")
        ax.set_ylabel("AUROC")
        ax.set_title(f"{camera}: detection of each condition by feature set")
        ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
