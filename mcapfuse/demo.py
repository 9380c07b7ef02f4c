"""`mcapfuse demo`: the whole pipeline on a generated KITTI-format drive; no download.

Generate a drive, convert it, degrade a third of it (dust, then sun glare), fuse the
degraded recording, print the report and the evaluation against the ground truth.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from .errors import UsageError

__all__ = ["run_demo"]


def run_demo(
    out_dir: Path, *, frames: int = 30, force: bool = False, workers: int | None = None
) -> dict[str, Path]:
    """Run the demo into `out_dir`; return the files it made."""
    from .convert import ConvertOptions, convert
    from .degrade import DegradeOptions, degrade, parse_condition
    from .evaluate import evaluate, format_evaluation
    from .fuse import FuseOptions, fuse
    from .fusion.frame import DEFAULT_VIEWS, RenderOptions
    from .report import format_tables, read_fused, summarise, write_plot
    from .synthetic import generate_drive

    if frames < 12:
        raise UsageError(f"--frames {frames}: the demo needs at least 12 frames")
    out_dir = Path(out_dir)
    if out_dir.exists():
        # A previous demo's folder is replaced; anything else needs --force.
        previous = (out_dir / "drive.mcap").exists() or not any(out_dir.iterdir())
        if not (force or previous):
            raise UsageError(
                f"{out_dir} exists and is not a demo folder; pass --force to replace it"
            )
        shutil.rmtree(out_dir)
    out_dir.mkdir(parents=True)
    third = frames // 3
    dust, glare = (third, third + third // 2), (third + third // 2, 2 * third)

    print(f"mcapfuse demo: generating a {frames}-frame KITTI raw drive in {out_dir / 'kitti'}")
    drive = generate_drive(out_dir / "kitti", n_frames=frames, seed=0, cameras=("02",))
    recording = out_dir / "drive.mcap"
    dusty, degraded = out_dir / ".dust.mcap", out_dir / "drive_degraded.mcap"
    fused = out_dir / "drive_fused.mcap"
    plot = out_dir / "report.png"
    print(f"converting {drive.drive_dir.name} -> {recording}")
    convert(drive.drive_dir, recording, ConvertOptions())
    print(
        f"degrading frames {dust[0]}-{dust[1] - 1} with dust and {glare[0]}-{glare[1] - 1} "
        f"with sun glare -> {degraded}"
    )
    degrade(
        recording, dusty, DegradeOptions(conditions=(parse_condition("dust:0.6"),), frames=dust)
    )
    degrade(
        dusty, degraded, DegradeOptions(conditions=(parse_condition("glare:0.6"),), frames=glare)
    )
    dusty.unlink()
    print(f"fusing LiDAR and camera -> {fused}")
    # The demo shows everything fuse makes: the coloured points too (not a default view).
    views = (*DEFAULT_VIEWS, "colored_points")
    fuse(degraded, fused, FuseOptions(workers=workers, render=RenderOptions(views=views)))
    cameras = read_fused(fused).cameras
    summary = summarise(cameras)
    write_plot(cameras, summary, plot)
    print()
    print(format_tables(summary))
    print()
    print(format_evaluation(evaluate(fused)))
    print()
    topic = "/fusion/camera_color_left"
    print(f"Open {fused} in Foxglove Studio (or Lichtblick): File > Open local file.")
    print(f"Image panel: {topic}/overlay or /depth; Plot panel: {topic}/metrics.coverage_pct")
    print(f"and {topic}/anomaly.score. Coverage and anomaly plot: {plot}")
    return {
        "drive": drive.drive_dir,
        "recording": recording,
        "degraded": degraded,
        "fused": fused,
        "plot": plot,
    }
