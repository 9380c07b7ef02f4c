"""`mcapfuse report`'s tables on hand-made rows: numbers worked by hand, keys as typed."""

from __future__ import annotations

import json
from typing import Any

import pytest

from mcapfuse.report import (
    AnomalyTable,
    CameraFrames,
    CameraSummary,
    CoverageTable,
    DriveFields,
    format_tables,
    report_json,
    summarise,
)

# Nine frames at 50 % and one at 0 %: mean 45, population SD sqrt((9 * 5^2 + 45^2) / 10) = 15,
# so mu - 2 sigma = 15 and only frame 9 is under it.
COVERAGE = [50.0] * 9 + [0.0]


def metrics_rows() -> list[dict[str, Any]]:
    return [
        {"frame_index": i, "coverage_pct": c, "n_total": 1000 + i, "n_valid": int(10 * c)}
        for i, c in enumerate(COVERAGE)
    ]


def anomaly_rows(**extra: Any) -> list[dict[str, Any]]:
    scores = [0.1, 0.9, 0.2, 0.3, 0.8, 0.1, 0.1, 0.1, 0.1, 0.3]
    return [
        {
            "frame_index": i,
            "score": s,
            "is_anomaly": s > 0.5,
            "threshold": 0.5,
            "feature_set": "default",
            "rule": "deviation",
            "deviation_threshold": 10.0,
            "model": "",
            **extra,
        }
        for i, s in enumerate(scores)
    ]


def test_coverage_table_by_hand_and_its_keys_are_the_typed_ones() -> None:
    (summary,) = summarise([CameraFrames("cam", metrics_rows())]).values()
    table = summary["coverage"]
    assert set(table) == CoverageTable.__required_keys__
    assert table["frames"] == 10
    assert table["mean_lidar_points"] == pytest.approx(1004.5)
    assert table["mean_projected_points"] == pytest.approx(450.0)
    assert table["coverage_mean_pct"] == pytest.approx(45.0)
    assert table["coverage_std_pct"] == pytest.approx(15.0)
    assert (table["coverage_min_pct"], table["coverage_max_pct"]) == (0.0, 50.0)
    assert table["low_coverage_threshold_pct"] == pytest.approx(15.0)
    assert (table["low_coverage_frames"], table["low_coverage_frame_indices"]) == (1, [9])
    assert summary["anomaly"] is None
    assert set(summary) == CameraSummary.__required_keys__


def test_anomaly_table_by_hand_with_and_without_a_model() -> None:
    fitted = summarise([CameraFrames("cam", metrics_rows(), anomaly_rows())])["cam"]["anomaly"]
    assert fitted is not None
    assert set(fitted) == AnomalyTable.__required_keys__  # no drive fields: fitted on itself
    assert (fitted["frames_evaluated"], fitted["anomalous_frames"]) == (10, 2)
    assert fitted["anomalous_share_pct"] == pytest.approx(20.0)
    assert fitted["score_mean"] == pytest.approx(0.3)
    assert (fitted["score_min"], fitted["score_max"]) == (0.1, 0.9)
    assert fitted["example_anomalous_frames"] == [1, 4]
    model = anomaly_rows(
        normal="cam", drive_frames=10, drive_deviation=2.5, drive_reasons=["coverage_pct"]
    )
    scored = summarise([CameraFrames("cam", metrics_rows(), model)])["cam"]["anomaly"]
    assert scored is not None
    # The drive fields, and no lost LiDAR's count: one LiDAR.
    assert set(scored) == AnomalyTable.__required_keys__ | DriveFields.__optional_keys__
    assert (scored["normal"], scored["drive_deviation"]) == ("cam", 2.5)


def test_terminal_tables_and_json_say_the_same_numbers() -> None:
    summary = summarise([CameraFrames("cam", metrics_rows(), anomaly_rows())])
    text = format_tables(summary)
    assert "frames under it                        1: 9" in text
    assert "anomalous frames          2 (20.00 %)" in text
    assert json.loads(report_json(summary)) == json.loads(json.dumps(summary))
