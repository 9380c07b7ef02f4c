"""The per-frame features of the anomaly model: FusionMetrics fields and their changes."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = [
    "DELTA_FRAMES",
    "FEATURE_SETS",
    "LIDAR_FIELDS",
    "feature_label",
    "feature_table",
    "lidar_feature",
    "lidar_features",
    "lost_lidars",
    "split_lidar_feature",
    "with_lidars",
]

# Frames on each side whose median a "d_" feature subtracts.
DELTA_FRAMES = 5

# Features are FusionMetrics fields; "d_<field>" is the change from the previous frame.
_PAPER = ("n_total", "n_valid", "coverage_pct", "depth_rmse_m")
_LIDAR = (
    "n_total",
    "intensity_mean",
    "near_return_fraction",
    "returns_near_fraction",
    "returns_far_fraction",
    "d_n_total",
    "d_intensity_mean",
)
_CAMERA = (
    "brightness_mean",
    "saturated_fraction",
    "contrast_rms",
    "sharpness",
    "dark_channel_mean",
    "d_brightness_mean",
    "d_sharpness",
)
# The fused set is kept lean on purpose: an Isolation Forest picks a feature at random
# for each split, so every redundant feature dilutes the ones that see a fault.
_ALL = (
    *_PAPER,
    "intensity_mean",
    "near_return_fraction",
    "d_n_total",
    "brightness_mean",
    "saturated_fraction",
    "contrast_rms",
    "sharpness",
    "dark_channel_mean",
    "d_coverage_pct",
    "edge_alignment_peak",
)

# With several LiDARs, each one's own figures (LidarContribution fields) are features too,
# named "lidars[<topic>].<field>", so a failing LiDAR stands out and is named even when
# the union's figures move little. Its point counts see a lost or blocked LiDAR; the
# change of its valid points a glitch.
LIDAR_FIELDS = ("n_total", "n_valid", "coverage_pct", "near_return_fraction", "d_n_valid")

FEATURE_SETS: dict[str, tuple[str, ...]] = {
    "paper": _PAPER,  # the paper's [N_total, N_valid, Coverage, RMSE]
    "lidar": _LIDAR,  # what the LiDAR alone says
    "camera": _CAMERA,  # what the camera alone says
    "all": _ALL,  # both sensors, and how well they agree
}


def lidar_feature(topic: str, field: str) -> str:
    """Return the feature name of LiDAR `topic`'s `field` ("d_" prefix kept in front)."""
    if field.startswith("d_"):
        return f"d_lidars[{topic}].{field[2:]}"
    return f"lidars[{topic}].{field}"


def split_lidar_feature(name: str) -> tuple[str, str] | None:
    """Return (topic, field) of a per-LiDAR feature name (without any "d_"), else None."""
    base = name[2:] if name.startswith("d_") else name
    if not (base.startswith("lidars[") and "]." in base):
        return None
    topic, _, field = base[len("lidars[") :].rpartition("].")
    return topic, field


def feature_label(name: str) -> str:
    """Return how a reason names a feature: "lidar <topic> <field>" for a LiDAR's own."""
    split = split_lidar_feature(name)
    if split is None:
        return name
    prefix = "d_" if name.startswith("d_") else ""
    return f"lidar {split[0]} {prefix}{split[1]}"


def lidar_features(rows: Sequence[Mapping[str, Any]]) -> tuple[str, ...]:
    """Return the per-LiDAR features of frames fused from several LiDARs (none with
    one): LIDAR_FIELDS of each LiDAR their contributions name, in first-seen order."""
    topics: dict[str, None] = {}
    for row in rows:
        for c in row.get("lidars") or ():
            topics.setdefault(str(c["lidar_topic"]), None)
    return tuple(lidar_feature(t, f) for t in topics for f in LIDAR_FIELDS)


def with_lidars(features: Sequence[str], rows: Sequence[Mapping[str, Any]]) -> tuple[str, ...]:
    """Return `features` followed by the per-LiDAR features of `rows` (`lidar_features`)."""
    return (*features, *lidar_features(rows))


def lost_lidars(row: Mapping[str, Any]) -> list[str]:
    """Return the LiDARs that contributed no points to a frame (no scan or an empty one)."""
    return [str(c["lidar_topic"]) for c in row.get("lidars") or () if int(c["n_total"]) == 0]


def _value(row: Mapping[str, Any], name: str) -> float:
    """Return a row's value of feature `name` (no "d_"); a LiDAR missing from it is 0."""
    split = split_lidar_feature(name)
    if split is None:
        return float(row.get(name, 0.0))
    topic, field = split
    for c in row.get("lidars") or ():
        if c["lidar_topic"] == topic:
            return float(c.get(field, 0.0))
    return 0.0


def feature_table(
    rows: Sequence[Mapping[str, Any]], features: Sequence[str]
) -> npt.NDArray[np.float64]:
    """Return the (frames, features) table of per-frame metrics rows, in frame order.

    A "d_<name>" feature is how much a frame differs from its neighbours: row[name] minus
    the median of the DELTA_FRAMES rows before it, or minus that of the DELTA_FRAMES rows
    after it, whichever is smaller in size (one side only at the ends; 0 for a single
    row). A frame unlike both its past and its future stands out (a glitch); the frames
    on either side of a step, like both sides of a degraded stretch, do not, so a
    stretch's clean neighbours are not flagged for the change back (the stretch itself
    is seen by the features' own values). Missing or non-finite values become 0 (a
    per-LiDAR feature of a frame without that LiDAR's contribution too).
    """
    out = np.zeros((len(rows), len(features)))
    for j, name in enumerate(features):
        base = name[2:] if name.startswith("d_") else name
        col = np.array([_value(r, base) for r in rows], dtype=np.float64)
        out[:, j] = _change(col) if name.startswith("d_") else col
    out[~np.isfinite(out)] = 0.0
    return out


def _change(col: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Return each value minus the nearer of the medians of its neighbours before and after."""
    out = np.zeros_like(col)
    for i, value in enumerate(col):
        sides = [
            s
            for s in (col[max(0, i - DELTA_FRAMES) : i], col[i + 1 : i + 1 + DELTA_FRAMES])
            if s.size
        ]
        if sides:
            out[i] = min((value - float(np.median(s)) for s in sides), key=abs)
    return out
