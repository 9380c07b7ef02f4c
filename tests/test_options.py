"""The library's options classes refuse bad values when they are made, before any file is
opened; the command line says the same in one line, exit status 2."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from conftest import copy_raw_drive

import mcapfuse
from mcapfuse.cli import main
from mcapfuse.errors import UsageError

R = mcapfuse.RenderOptions
OUT_DIR = Path("fleet-out")


def _fleet(**kw: Any) -> Any:
    return mcapfuse.FleetOptions(**{"out_dir": OUT_DIR, **kw})


def _degrade(**kw: Any) -> Any:
    return mcapfuse.DegradeOptions(**{"conditions": ("dust",), **kw})


# (options class, field, a bad value, text the message must hold)
BAD: list[tuple[Callable[..., Any], str, object, str]] = [
    (R, "near_m", -1.0, "--depth-range"),
    (R, "near_m", 80.0, "0 <= NEAR < FAR"),  # near = far (default far 80)
    (R, "far_m", math.inf, "0 <= NEAR < FAR"),
    (R, "far_m", "80", "0 <= NEAR < FAR"),
    (R, "depth_scale", "sqrt", "expected one of linear, inverse, log"),
    (R, "near_m", 0.0, "the log depth scale needs NEAR above 0"),  # default scale log
    (R, "depth_norm", "global", "expected one of fixed, frame"),
    (R, "colormap", "no-such-map", "expected one of jet, turbo"),
    (R, "radius", 9, "--point-radius"),
    (R, "radius", -1, "--point-radius"),
    (R, "radius", 2.5, "a whole number 0..8"),
    (R, "alpha", 1.5, "alpha"),
    (R, "jpeg_quality", 0, "--jpeg-quality"),
    (R, "jpeg_quality", 101, "1..100"),
    (R, "annotation_points", -1, "annotation_points"),
    (R, "annotation_thickness", 0.0, "--annotation-size"),
    (R, "annotation_thickness", 33.0, "0 < PX <= 64"),
    (R, "views", (), "views"),
    (R, "views", ("overlay", "overlay"), "distinct"),
    (R, "views", ("overlay", "thermal"), "'thermal'"),
    (R, "views", "overlay", "a non-empty tuple"),
    (mcapfuse.FuseOptions, "lidars", (), "--lidar"),
    (mcapfuse.FuseOptions, "lidars", "/lidar", "--lidar"),
    (mcapfuse.FuseOptions, "lidars", ("/a", " "), "--lidar"),
    (mcapfuse.FuseOptions, "calibration", " ", "--calibration"),
    (mcapfuse.FuseOptions, "cameras", (), "--camera"),
    (mcapfuse.FuseOptions, "cameras", "/cam", "--camera"),
    (mcapfuse.FuseOptions, "max_sync_ms", 0.0, "--max-sync-ms"),
    (mcapfuse.FuseOptions, "max_sync_ms", math.nan, "finite number above 0"),
    (mcapfuse.FuseOptions, "workers", 0, "--workers"),
    (mcapfuse.FuseOptions, "render", {"colormap": "jet"}, "a RenderOptions"),
    (mcapfuse.FuseOptions, "compression", "gzip", "expected one of zstd, lz4, none"),
    (mcapfuse.FuseOptions, "force", "no", "--force"),
    (mcapfuse.FuseOptions, "features", "everything", "paper, lidar, camera, all"),
    (mcapfuse.FuseOptions, "seed", -1, "--seed"),
    (mcapfuse.FuseOptions, "seed", 2**32, "--seed"),
    (mcapfuse.FuseOptions, "contamination", 0.9, "contamination is in (0, 0.5]"),
    (mcapfuse.FuseOptions, "contamination", "half", "contamination is in (0, 0.5]"),
    (mcapfuse.FuseOptions, "deviation", -3.0, "--deviation"),
    (mcapfuse.FuseOptions, "model", 3, "--model"),
    (mcapfuse.ConvertOptions, "format", "nuscenes", "raw, odometry, object, tracking"),
    (mcapfuse.ConvertOptions, "sequence", "", "--sequence"),
    (mcapfuse.ConvertOptions, "frames", (5, 2), "--frames 5:2: empty or reversed"),
    (mcapfuse.ConvertOptions, "frames", (-1, None), "whole numbers >= 0"),
    (mcapfuse.ConvertOptions, "frames", 5, "--frames"),
    (mcapfuse.ConvertOptions, "cameras", ("02", "07"), "unknown camera '07'"),
    (mcapfuse.ConvertOptions, "cameras", "02", "--cameras"),
    (mcapfuse.ConvertOptions, "compression", "zip", "--compression"),
    (mcapfuse.ConvertOptions, "image_format", "webp", "expected one of png, jpeg"),
    (mcapfuse.ConvertOptions, "jpeg_quality", 0, "--jpeg-quality"),
    (mcapfuse.ConvertOptions, "force", 1, "--force"),
    (mcapfuse.ConvertOptions, "threads", 0, "threads"),
    (_degrade, "conditions", ("smoke",), "unknown condition 'smoke'"),
    (_degrade, "conditions", ("dust", "dust:0.2"), "condition dust is given twice"),
    (_degrade, "conditions", (), "degrade needs at least one --condition"),
    (_degrade, "conditions", "dust", "--condition"),
    (_degrade, "conditions", (3,), "--condition"),
    (_degrade, "frames", (3, 1), "--frames 3:1: empty or reversed frame range"),
    (_degrade, "seed", -1, "--seed"),
    (_degrade, "lidar", "", "--lidar"),
    (_degrade, "cameras", (), "--camera"),
    (_degrade, "max_sync_ms", -5.0, "--max-sync-ms"),
    (_degrade, "workers", 0, "--workers"),
    (_degrade, "jpeg_quality", 200, "--jpeg-quality"),
    (_degrade, "compression", "brotli", "--compression"),
    (_degrade, "force", None, "--force"),
    (mcapfuse.ReportOptions, "json", "yes", "--json"),
    (mcapfuse.ReportOptions, "csv", 3, "--csv"),
    (mcapfuse.ReportOptions, "plot", Path("-"), "--plot"),
    (mcapfuse.TrainOptions, "features", "paper4", "--features"),
    (mcapfuse.TrainOptions, "seed", -2, "--seed"),
    (mcapfuse.TrainOptions, "contamination", 0.0, "contamination is in (0, 0.5]"),
    (mcapfuse.TrainOptions, "deviation", 0, "--deviation"),
    (mcapfuse.TrainOptions, "force", "true", "--force"),
    (mcapfuse.EvaluateOptions, "reference", 7, "--reference"),
    (mcapfuse.EvaluateOptions, "seed", 1.5, "--seed"),
    (mcapfuse.EvaluateOptions, "contamination", True, "contamination is in (0, 0.5]"),
    (mcapfuse.EvaluateOptions, "deviation", math.inf, "--deviation"),
    (mcapfuse.LayoutOptions, "force", "no", "--force"),
    (mcapfuse.ServeOptions, "host", "", "--host"),
    (mcapfuse.ServeOptions, "port", 70000, "--port"),
    (mcapfuse.ServeOptions, "port", -1, "0..65535"),
    (mcapfuse.ServeOptions, "rate", 0.0, "--rate"),
    (mcapfuse.ServeOptions, "loop", "always", "--loop"),
    (mcapfuse.ServeOptions, "protocol", "v2", "expected one of auto, sdk"),
    (mcapfuse.ServeOptions, "settle_s", -0.1, "settle_s"),
    (mcapfuse.ClusterOptions, "scheduler", "", "--scheduler"),
    (mcapfuse.ClusterOptions, "workers", 0, "--workers"),
    (mcapfuse.ClusterOptions, "retries", -1, "--retries"),
    (_fleet, "out_dir", None, "--out-dir"),
    (_fleet, "reference", "", "--reference"),
    (_fleet, "cluster", {"workers": 2}, "a ClusterOptions"),
    (_fleet, "force", "no", "--force"),
]


def _name(factory: Callable[..., Any]) -> str:
    return {_degrade: "DegradeOptions", _fleet: "FleetOptions"}.get(factory, factory.__name__)


@pytest.mark.parametrize(
    ("factory", "field", "value", "expect"),
    BAD,
    ids=[f"{_name(f)}.{n}={v!r}" for f, n, v, _ in BAD],
)
def test_a_bad_value_is_one_usage_error_naming_the_option(
    factory: Callable[..., Any], field: str, value: object, expect: str
) -> None:
    good = factory()  # the defaults are valid
    assert field in {f.name for f in dataclasses.fields(good)}
    with pytest.raises(UsageError) as info:
        factory(**{field: value})
    message = str(info.value)
    assert expect in message and "\n" not in message
    with pytest.raises(UsageError):  # dataclasses.replace checks too
        dataclasses.replace(good, **{field: value})


def test_every_options_class_is_checked() -> None:
    """Each options class of the API has at least one validated field in BAD."""
    classes = {n for n in mcapfuse.__all__ if n.endswith("Options")}
    assert classes == {_name(f) for f, *_ in BAD}


def test_two_schedulers_are_refused() -> None:
    with pytest.raises(UsageError, match="give --scheduler or --scheduler-file, not both"):
        mcapfuse.ClusterOptions(scheduler="tcp://h:8786", scheduler_file=Path("s.json"))


def test_the_same_paths_for_csv_and_plot_are_refused() -> None:
    with pytest.raises(UsageError, match="two different files"):
        mcapfuse.ReportOptions(csv=Path("a.png"), plot=Path("a.png"))


def test_good_values_are_kept() -> None:
    o = mcapfuse.FuseOptions(
        workers=1,
        max_sync_ms=5,
        contamination="auto",
        render=R(
            near_m=0, far_m=1e3, depth_scale="linear", colormap="turbo", radius=0, views=("panel",)
        ),
    )
    assert (o.workers, o.max_sync_ms, o.contamination, o.render.views) == (1, 5, "auto", ("panel",))
    assert mcapfuse.DegradeOptions(conditions=("dust:0.5", "fog")).conditions == ("dust:0.5", "fog")
    assert mcapfuse.ServeOptions(port=0, settle_s=0).port == 0


def _in_a_second(call: Callable[[], object]) -> UsageError:
    started = time.perf_counter()
    with pytest.raises(UsageError) as info:
        call()
    assert time.perf_counter() - started < 1.0
    return info.value


# A missing input: had the command opened it, the error would be a RecordingError or
# KittiFormatError ("does not exist"), not the option's UsageError.
CALLS: list[tuple[str, Callable[[Path, Path], object]]] = [
    (
        "fuse",
        lambda i, o: mcapfuse.fuse(i, o, mcapfuse.FuseOptions(render=R(colormap="x"))),
    ),
    ("convert", lambda i, o: mcapfuse.convert(i, o, mcapfuse.ConvertOptions(frames=(4, 4)))),
    ("degrade", lambda i, o: mcapfuse.degrade(i, o, _degrade(max_sync_ms=0))),
    ("report", lambda i, o: mcapfuse.report(i, mcapfuse.ReportOptions(plot=Path("-")))),
    ("train", lambda i, o: mcapfuse.train([i], o, mcapfuse.TrainOptions(seed=-1))),
    ("evaluate", lambda i, o: mcapfuse.evaluate(i, mcapfuse.EvaluateOptions(deviation=0))),
    ("layout", lambda i, o: mcapfuse.layout(i, o, mcapfuse.LayoutOptions(force="yes"))),  # type: ignore[arg-type]
    ("serve", lambda i, o: mcapfuse.serve(i, mcapfuse.ServeOptions(rate=-1))),
    (
        "fleet_fuse",
        lambda i, o: mcapfuse.fleet_fuse(
            [str(i)], mcapfuse.FuseOptions(), _fleet(cluster=mcapfuse.ClusterOptions(retries=-1))
        ),
    ),
]


@pytest.mark.parametrize(("command", "call"), CALLS, ids=[c for c, _ in CALLS])
def test_a_library_call_with_a_bad_option_opens_nothing(
    tmp_path: Path, command: str, call: Callable[[Path, Path], object]
) -> None:
    missing = tmp_path / "missing.mcap"
    error = _in_a_second(lambda: call(missing, tmp_path / "out"))
    assert "does not exist" not in str(error)
    assert list(tmp_path.iterdir()) == []


def test_fuse_of_a_real_recording_with_an_unknown_colormap(tmp_path: Path) -> None:
    """Once a BrokenProcessPool from the workers, now the option's UsageError at once."""
    drive = copy_raw_drive(tmp_path / "kitti", frames=2, sensors=("image_02", "velodyne_points"))
    recording = mcapfuse.convert(drive, tmp_path / "in.mcap").output
    before = sorted(tmp_path.iterdir())
    error = _in_a_second(
        lambda: mcapfuse.fuse(
            recording,
            tmp_path / "out.mcap",
            mcapfuse.FuseOptions(workers=2, render=R(colormap="no-such-map")),
        )
    )
    assert str(error) == "colormap (--colormap): expected one of jet, turbo, got 'no-such-map'"
    assert sorted(tmp_path.iterdir()) == before  # nothing written


def _cli(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    """Run the command line; return its one error line, checking exit status 2."""
    try:
        status: int | str | None = main(argv)
    except SystemExit as exit_:  # argparse, or a type function's check
        status = exit_.code
    assert status == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("mcapfuse: error: ")
    return err[0]


@pytest.mark.parametrize(
    ("args", "expect"),
    [
        (["fuse", "{missing}", "-o", "{out}", "--point-radius", "9"], "--point-radius"),
        (["fuse", "{missing}", "-o", "{out}", "--colormap", "x"], "invalid choice: 'x'"),
        (["fuse", "{missing}", "-o", "{out}", "--max-sync-ms", "-1"], "--max-sync-ms"),
        (["fuse", "{missing}", "-o", "{out}", "--annotation-size", "65"], "0 < PX <= 64"),
        (["fuse", "{missing}", "-o", "{out}", "--views", "overlay,x"], "unknown view 'x'"),
        (["convert", "{missing}", "-o", "{out}", "--jpeg-quality", "0"], "--jpeg-quality"),
        (["convert", "{missing}", "-o", "{out}", "--cameras", "02,09"], "unknown camera '09'"),
        (["convert", "{missing}", "-o", "{out}", "--frames=-3:"], "whole numbers >= 0"),
        (["degrade", "{missing}", "-o", "{out}", "--condition", "smoke"], "unknown condition"),
        (
            ["degrade", "{missing}", "-o", "{out}", "--condition", "dust", "--workers", "0"],
            "--workers",
        ),
        (["train", "{missing}", "-o", "{out}", "--seed", "-1"], "--seed"),
        (["evaluate", "{missing}", "--deviation", "0"], "--deviation"),
        (["serve", "{missing}", "--rate", "0"], "--rate"),
        (["serve", "{missing}", "--port", "70000"], "--port"),
        (["fuse", "{missing}", "-o", "{out}", "--live", "--live-port", "-1"], "--live-port"),
        (["fleet", "fuse", "{missing}", "--out-dir", "{out}", "--retries", "-1"], "--retries"),
        (["fleet", "convert", "{missing}", "--out-dir", "{out}", "--workers", "0"], "--workers"),
    ],
)
def test_the_cli_gives_the_same_errors_in_one_line(
    tmp_path: Path, args: list[str], expect: str, capsys: pytest.CaptureFixture[str]
) -> None:
    names = {"missing": str(tmp_path / "missing.mcap"), "out": str(tmp_path / "out.mcap")}
    line = _cli([a.format(**names) for a in args], capsys)
    assert expect in line and "does not exist" not in line
    assert list(tmp_path.iterdir()) == []


def test_import_mcapfuse_is_cheap_and_lazy() -> None:
    """The package imports no command (nor NumPy, OpenCV, scikit-learn, Dask) until used."""
    code = (
        "import sys, mcapfuse\n"
        "heavy = [m for m in ('numpy', 'cv2', 'sklearn', 'dask', 'mcapfuse.fuse') "
        "if m in sys.modules]\n"
        "assert not heavy, heavy\n"
        "import mcapfuse.report\n"  # the submodule's import must not hide the function
        "assert callable(mcapfuse.report) and mcapfuse.report.__module__ == 'mcapfuse.report'\n"
        "assert mcapfuse.fleet_fuse.__name__ == 'fleet_fuse' and 'dask' not in sys.modules\n"
        "assert mcapfuse.layout.__name__ == 'write_layout'\n"
        "assert all(hasattr(mcapfuse, n) for n in mcapfuse.__all__)\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
