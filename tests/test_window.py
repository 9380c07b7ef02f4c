"""`fuse --start/--end/--topics`: the frames fused, and the copy, checked against the input
as mcap's own reader gives it (brute force, not the code under test)."""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import pytest
from conftest import missing
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from mcap.reader import make_reader

from mcapfuse.cli import main
from mcapfuse.errors import UsageError
from mcapfuse.fuse import FuseOptions, fuse
from mcapfuse.messages import FusionMetrics
from mcapfuse.recording.window import TimeWindow, check_time, resolve_window

COLOUR = "/kitti/camera_color_left/image"
GRAY = "/kitti/camera_gray_left/image"  # frames 0-9 only: none in the window of 10-19
Raw = tuple[str, int, int, bytes]  # topic, log time, publish time, data


def _read(path: Path) -> tuple[list[Raw], dict[str, str]]:
    """Return every message of `path` in log-time order, and each channel's schema name."""
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        schemas = {
            c.topic: summary.schemas[c.schema_id].name if c.schema_id else ""
            for c in summary.channels.values()
        }
        messages = [
            (c.topic, m.log_time, m.publish_time, bytes(m.data))
            for _, c, m in reader.iter_messages(log_time_order=True)
        ]
    return messages, schemas


def _rfc3339(ns: int) -> str:
    seconds, rest = divmod(ns, 1_000_000_000)
    return datetime.fromtimestamp(seconds, UTC).strftime("%Y-%m-%dT%H:%M:%S") + f".{rest:09d}Z"


def _state_at(messages: list[Raw], start: int) -> list[Raw]:
    """The messages in force at `start`, by hand: the last calibration of each camera, and
    the last /tf holding each child frame, at log time `start`."""
    last: dict[tuple[str, str], tuple[int, Raw]] = {}
    for n, m in enumerate(messages):
        topic, log_time = m[0], m[1]
        if log_time >= start:
            break
        if topic.endswith("/calibration"):
            last[(topic, "")] = (n, m)
        elif topic == "/tf":
            for tf in FrameTransforms.FromString(m[3]).transforms:
                last[(topic, tf.child_frame_id)] = (n, m)
    kept = sorted({n: m for n, m in last.values()}.items())
    return [(t, start, publish, data) for _, (t, _, publish, data) in kept]


@pytest.fixture(scope="module")
def cut(both_cameras_0052: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """Drive 0052 (both cameras) fused from its colour frame 10 to frame 19, by RFC 3339."""
    messages, _ = _read(both_cameras_0052)
    images = [m for m in messages if m[0] == COLOUR]
    start, end = images[10][1], images[19][1]
    out = tmp_path_factory.mktemp("cut") / "cut.mcap"
    options = FuseOptions(workers=1, start=_rfc3339(start), end=_rfc3339(end))
    summary = fuse(both_cameras_0052, out, options)
    return {
        "path": both_cameras_0052,
        "out": out,
        "start": start,
        "end": end,
        "input": messages,
        "summary": summary,
    }


def test_exactly_the_frames_in_the_window_are_fused(cut: dict[str, Any]) -> None:
    images = [m for m in cut["input"] if m[0] == COLOUR]
    stamps = [CompressedImage.FromString(m[3]).timestamp.ToNanoseconds() for m in images]
    out, _ = _read(cut["out"])
    metrics = [FusionMetrics.FromString(m[3]) for m in out if m[0].endswith("/metrics")]
    assert [m.frame_index for m in metrics] == list(range(10, 20))  # the input's indexes
    assert [m.timestamp.ToNanoseconds() for m in metrics] == stamps[10:20]
    assert all(cut["start"] <= s <= cut["end"] for s in stamps[10:20])
    assert cut["summary"].cameras["camera_color_left"].fused == 10
    assert cut["summary"].cameras["camera_gray_left"].fused == 0


def test_the_copy_is_the_window_with_the_state_at_its_start_first(cut: dict[str, Any]) -> None:
    start, end = cut["start"], cut["end"]
    state = _state_at(cut["input"], start)
    expected = state + [m for m in cut["input"] if start <= m[1] <= end]
    out, schemas = _read(cut["out"])
    copied = [m for m in out if not m[0].startswith("/fusion/")]
    assert copied == expected
    assert {m[0] for m in state} == {
        "/tf",
        "/kitti/camera_color_left/calibration",
        "/kitti/camera_gray_left/calibration",  # logged with frames 0-9 only
    }
    assert min(m[1] for m in out) == start and max(m[1] for m in out) == end
    # Every channel of the input, the gray camera's without a message in the window too.
    _, input_schemas = _read(cut["path"])
    assert {t: schemas[t] for t in input_schemas} == input_schemas
    assert GRAY not in {m[0] for m in out}


def test_the_cut_opens_in_foxglove_reader(cut: dict[str, Any]) -> None:
    from test_foxglove_reader import NODE, foxglove_read

    if NODE is None:
        missing("node is not on PATH: Foxglove's reader runs in Node")
    report = foxglove_read(cut["out"])
    assert report["errors"] == [] and report["ordered"] is True
    out, schemas = _read(cut["out"])
    counts = {c["topic"]: c["count"] for c in report["channels"]}
    assert counts == {t: sum(m[0] == t for m in out) for t in schemas}
    assert counts[GRAY] == 0 and counts[COLOUR] == 10  # a channel without messages is there
    for channel in report["channels"]:
        assert channel["statisticsCount"] == channel["count"], channel["topic"]
        if channel["count"]:
            assert channel["decoded"] is not None, channel["topic"]


def test_topics_keep_only_those_channels(clean_0052: Path, tmp_path: Path) -> None:
    out = tmp_path / "topics.mcap"
    keep = (COLOUR, "/kitti/camera_color_left/calibration")
    fuse(clean_0052, out, FuseOptions(workers=1, topics=keep))
    messages, schemas = _read(out)
    source, _ = _read(clean_0052)
    assert {t for t in schemas if not t.startswith("/fusion/")} == set(keep)
    assert [m for m in messages if not m[0].startswith("/fusion/")] == [
        m for m in source if m[0] in keep
    ]
    assert sum(m[0].endswith("/metrics") for m in messages) == 40  # fused from all topics


def test_seconds_from_the_start_are_the_same_window(clean_0052: Path, tmp_path: Path) -> None:
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    source, _ = _read(clean_0052)
    first = source[0][1]
    fuse(clean_0052, a, FuseOptions(workers=1, start="+1.0", end="1.9"))
    fuse(clean_0052, b, FuseOptions(workers=1, start=_rfc3339(first + 10**9), end=1.9))
    assert _read(a) == _read(b)
    assert sum(m[0].endswith("/metrics") for m in _read(a)[0]) == 10


def test_times_parse_to_nanoseconds() -> None:
    from mcap.records import Statistics
    from mcap.summary import Summary

    summary = Summary()
    summary.statistics = Statistics(
        message_count=5,
        schema_count=0,
        channel_count=0,
        attachment_count=0,
        metadata_count=0,
        chunk_count=0,
        message_start_time=1_000_000_000,
        message_end_time=9_000_000_000,
        channel_message_counts={},
    )
    path = Path("x.mcap")
    w = resolve_window(summary, path, "1970-01-01T00:00:02.123456789Z", "+2.5")
    assert w == TimeWindow(2_123_456_789, 3_500_000_000)
    w = resolve_window(summary, path, "1970-01-01T01:00:03+01:00", None)
    assert w == TimeWindow(3_000_000_000, 9_000_000_000)


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--start", "1.5", "--end", "1.0"], r"--start 1\.5 .* comes after --end 1\.0"),
        (["--start", "10", "--end", "5"], r"--start 10 .* comes after --end 5 "),
        (["--start", "100"], r"window of --start 100 \(.*\) holds none of the recording"),
        (["--end", "1999-01-01T00:00:00Z"], r"window of --end 1999-01-01T00:00:00Z .* holds none"),
        (["--start", "noon"], r"--start: expected an RFC 3339 time"),
        (["--end", "2011-09-26T25:00:00Z"], r"--end: expected an RFC 3339 time"),
        (["--topics", "/nope"], r"has no topic /nope \(--topics\)"),
    ],
)
def test_bad_windows_are_one_line_and_write_nothing(
    clean_0052: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    args: list[str],
    expected: str,
) -> None:
    import re

    out = tmp_path / "out.mcap"
    assert main(["fuse", str(clean_0052), "-o", str(out), "--workers", "1", *args]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("mcapfuse: error: "), err
    assert re.search(expected, err), err
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_options_refuse_bad_times() -> None:
    with pytest.raises(UsageError, match="--start"):
        FuseOptions(start="yesterday")
    with pytest.raises(UsageError, match="--topics"):
        FuseOptions(topics=("/a",), sidecar=True)
    check_time("--end", 1.5)


def test_fleet_fuse_takes_the_window_options(
    clean_0052: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    argv = ["fleet", "fuse", str(clean_0052), "--out-dir", str(out), "--start", "noon"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("mcapfuse: error: --start: expected an RFC 3339 time"), err
    assert not out.exists()


def test_a_camera_without_images_in_the_window_says_so(
    both_cameras_0052: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # Colour frames 10-15 by index; the gray camera logs frames 0-9 only.
    messages, _ = _read(both_cameras_0052)
    colour = [m[1] for m in messages if m[0] == COLOUR]
    start, end = colour[10], colour[15]
    assert not [m for m in messages if m[0] == GRAY and start <= m[1] <= end]
    out = tmp_path / "cut.mcap"
    args = ["--start", _rfc3339(start), "--end", _rfc3339(end), "--workers", "1"]
    assert main(["fuse", str(both_cameras_0052), "-o", str(out), *args]) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert "camera_gray_left: no images" in line, line
    assert "camera_color_left: 6/6 (" in line, line
