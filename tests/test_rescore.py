"""`rescore` and `fleet rescore`: the result equals `fuse --model`, message for message and
record for record, as mcap's own reader reads both files."""

from __future__ import annotations

import re
import shutil
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from mcapfuse.cli import main
from mcapfuse.fleet import fleet_rescore
from mcapfuse.fuse import FuseOptions, fuse, rescore
from mcapfuse.train import TrainOptions, train

Messages = dict[str, list[tuple[int, int, int, bytes]]]


def _contents(path: Path) -> tuple[Messages, list[tuple[str, dict[str, str]]]]:
    """Return each topic's messages (log time, publish time, sequence, bytes) in log-time
    order, and the metadata records in file order."""
    topics: Messages = {}
    with path.open("rb") as f:
        reader = make_reader(f)
        for _, channel, m in reader.iter_messages(log_time_order=True):
            topics.setdefault(channel.topic, []).append(
                (m.log_time, m.publish_time, m.sequence, bytes(m.data))
            )
        records = [(r.name, dict(r.metadata)) for r in reader.iter_metadata()]
    return topics, records


@pytest.fixture(scope="module")
def fused(clean_0052: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Drive 0052 fused with its own fit, and with models A (deviation 3) and B (a fixed
    share of 0.2): their verdicts differ."""
    root = tmp_path_factory.mktemp("rescore")
    files = {"self": root / "self.mcap", "A": root / "fA.mcap", "B": root / "fB.mcap"}
    fuse(clean_0052, files["self"], FuseOptions(workers=1))
    files["model A"], files["model B"] = root / "A.json", root / "B.json"
    train([files["self"]], files["model A"], TrainOptions(deviation=3.0))
    train([files["self"]], files["model B"], TrainOptions(contamination=0.2))
    for name in ("A", "B"):
        fuse(clean_0052, files[name], FuseOptions(workers=1, model=files[f"model {name}"]))
    return files


def _anomalies(contents: tuple[Messages, Any]) -> int:
    return len(contents[0].get("/fusion/events", []))


def test_rescore_equals_fuse_with_the_model(fused: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "rescored.mcap"
    summary = rescore(fused["A"], out, model=fused["model B"])
    a, b, r = _contents(fused["A"]), _contents(fused["B"]), _contents(out)
    assert _anomalies(a) != _anomalies(b)  # the two models disagree, so the test can fail
    assert r == b  # every message of every topic, and the metadata records
    assert summary.anomalies == {"camera_color_left": _anomalies(b)}


def test_rescore_without_a_model_is_the_own_fit(fused: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "own.mcap"
    rescore(fused["B"], out)
    assert _contents(out) == _contents(fused["self"])


def test_rescore_copies_the_chunks_without_verdicts(fused: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "rescored.mcap"
    rescore(fused["A"], out, model=fused["model B"])

    def chunks(path: Path) -> set[bytes]:
        data = path.read_bytes()
        with path.open("rb") as f:
            summary = make_reader(f).get_summary()
        assert summary is not None
        return {
            data[c.chunk_start_offset : c.chunk_start_offset + c.chunk_length]
            for c in summary.chunk_indexes
        }

    source, copy = chunks(fused["A"]), chunks(out)
    # The images, scans and fused views are in chunks of their own: copied byte for byte.
    assert len(source & copy) >= len(source) - 3, (len(source), len(source & copy))


def test_fleet_rescore_rewrites_each_output(fused: dict[str, Path], tmp_path: Path) -> None:
    fleet = tmp_path / "fleet"
    fleet.mkdir()
    for name in ("one", "two"):
        shutil.copy(fused["A"], fleet / f"{name}.mcap")
    done, failed = fleet_rescore(fleet, model=fused["model B"])
    assert failed == {} and len(done) == 2
    expected = _contents(fused["B"])
    for name in ("one", "two"):
        assert _contents(fleet / f"{name}.mcap") == expected
    assert (fleet / "fleet.html").is_file()
    assert sorted(p.name for p in fleet.glob("*.mcap")) == ["one.mcap", "two.mcap"]


def test_fleet_rescore_reports_a_file_that_is_not_fused(
    clean_0052: Path, fused: dict[str, Path], tmp_path: Path
) -> None:
    fleet = tmp_path / "fleet"
    fleet.mkdir()
    shutil.copy(fused["A"], fleet / "good.mcap")
    shutil.copy(clean_0052, fleet / "raw.mcap")
    before = (fleet / "raw.mcap").read_bytes()
    done, failed = fleet_rescore(fleet, model=fused["model B"])
    assert [d.output.name for d in done] == ["good.mcap"]
    assert list(failed) == ["raw.mcap"] and "not a fused output" in failed["raw.mcap"]
    assert (fleet / "raw.mcap").read_bytes() == before


@pytest.fixture(scope="module")
def gray_model(both_cameras_0052: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A model with a normal of the gray camera only."""
    root = tmp_path_factory.mktemp("gray")
    options = FuseOptions(workers=1, sidecar=True, cameras=("/kitti/camera_gray_left/image",))
    fuse(both_cameras_0052, root / "gray.mcap", options)
    train([root / "gray.mcap"], root / "gray.json")
    return root / "gray.json"


@pytest.mark.parametrize("case", ["not fused", "other cameras", "output exists"])
def test_bad_input_is_one_line_and_writes_nothing(
    case: str,
    clean_0052: Path,
    fused: dict[str, Path],
    gray_model: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    out = tmp_path / "out.mcap"
    src, model, expected = {
        "not fused": (clean_0052, fused["model B"], r"is not a fused output"),
        "other cameras": (fused["A"], gray_model, r"camera_color_left"),
        "output exists": (fused["A"], fused["model B"], r"exists; pass --force"),
    }[case]
    if case == "output exists":
        out.write_bytes(b"keep")
    assert main(["rescore", str(src), "--model", str(model), "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("mcapfuse: error: "), err
    assert re.search(expected, err), err
    assert [p.name for p in tmp_path.iterdir()] == (["out.mcap"] if case == "output exists" else [])
    if case == "output exists":
        assert out.read_bytes() == b"keep"
