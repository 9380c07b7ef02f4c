"""The `mcapfuse` command line: argument parsing only; each command builds its options
and calls one function.

The options classes check their values (mcapfuse.validate); the parser only reads text
into values, with choices taken from the registries. A type function that reads a
compound value (A:B frames, NEAR:FAR) calls the options' own check, whose UsageError
`main` prints as the one line of every other error.

Why one module over 600 lines: it is the argparse builders of twelve commands and their
shared option groups, declarative and read top to bottom; split by command, each part
would import the shared groups and the registries back from the others.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn, get_args

from . import __version__
from .anomaly import FEATURE_SETS
from .console import set_quiet
from .convert import IMAGE_FORMATS
from .errors import McapfuseError, UsageError
from .fusion.colour import (
    COLORMAPS,
    DEFAULT_FAR_M,
    DEFAULT_NEAR_M,
    DEFAULT_SCALE,
    DEPTH_NORMS,
    DEPTH_SCALES,
)
from .fusion.frame import (
    DEFAULT_VIEWS,
    MAX_ANNOTATION_SIZE,
    MAX_RADIUS,
    VIEWS,
    check_annotation_size,
    check_depth_range,
    parse_views,
)
from .kitti import FORMATS
from .live.server import PROTOCOLS
from .recording.writer import Compression, check_output
from .storage import location
from .validate import check_contamination, check_frames, check_int

if TYPE_CHECKING:
    from .convert import ConvertOptions
    from .fleet import ClusterOptions
    from .fuse import FuseOptions

__all__ = ["main"]

# A parser or one of its argument groups: what the option groups below add to.
_Container = argparse._ActionsContainer


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line, like every other error of mcapfuse."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"mcapfuse: error: {message} (see {self.prog} --help)\n")


def _frames(text: str) -> tuple[int | None, int | None]:
    start, sep, stop = text.partition(":")
    try:
        a = int(start) if start.strip() else None
        b = int(stop) if stop.strip() else None
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected A:B frame numbers, got {text!r}") from None
    if not sep:
        raise argparse.ArgumentTypeError(f"expected A:B (A included, B excluded), got {text!r}")
    check_frames("--frames", (a, b))
    return a, b


def _cameras(text: str) -> tuple[str, ...]:
    return tuple(c for c in text.split(",") if c.strip())


def _convert_options(args: argparse.Namespace) -> ConvertOptions:
    """Return the ConvertOptions of parsed convert options (convert, fleet convert)."""
    from .convert import ConvertOptions

    return ConvertOptions(
        format=getattr(args, "format", None),
        sequence=getattr(args, "sequence", None),
        frames=args.frames,
        cameras=args.cameras,
        compression=args.compression,
        image_format=args.image_format,
        jpeg_quality=args.jpeg_quality,
        force=args.force,
        point_times=args.point_times,
    )


def _cmd_convert(args: argparse.Namespace) -> int:
    from .convert import convert

    summary = convert(args.src, args.output, _convert_options(args))
    if not args.quiet:
        total = sum(summary.messages.values())
        print(
            f"wrote {summary.output}: {summary.format}, {summary.frames} frames, {total} messages"
        )
    return 0


def _depth_range(text: str) -> tuple[float, float]:
    near, sep, far = text.partition(":")
    try:
        a, b = float(near), float(far)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected NEAR:FAR metres, got {text!r}") from None
    if not sep:
        raise argparse.ArgumentTypeError(f"expected NEAR:FAR metres, got {text!r}")
    check_depth_range(a, b)
    return a, b


def _annotation_size(text: str) -> float:
    try:
        size = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a size in pixels, got {text!r}") from None
    check_annotation_size(size)
    return size


def _cmd_fuse(args: argparse.Namespace) -> int:
    from .fuse import fuse, list_channels

    options = _fuse_options(args)
    if args.list:
        print(list_channels(args.input, options))
        return 0
    if args.output is None:
        raise UsageError("fuse needs -o OUT.mcap (or --list to show the channels)")
    if args.layout is not None:
        check_output(args.layout, force=args.force)  # refuse now, not after the pass
    live, sink = None, None
    if args.live:
        from .live import LiveServer, LiveSink

        live = LiveServer(port=args.live_port).start()
        sink = LiveSink(live)  # beside the file: fuse writes to a Tee of the two
        print(
            f"mcapfuse: streaming to {live.url} (Foxglove or Lichtblick: Open connection, "
            "Foxglove WebSocket)",
            file=sys.stderr,
            flush=True,
        )
    try:
        summary = fuse(args.input, args.output, options, sink=sink)
    finally:
        if live is not None:
            live.close()
    if args.layout is not None:
        from .layout import LayoutOptions, write_layout

        write_layout(summary.output, args.layout, LayoutOptions(force=args.force))
    if not args.quiet:
        fused = ", ".join(
            f"{c.name}: {c.fused}/{c.images} ({c.anomalies} anomalous)"
            if c.images
            else f"{c.name}: no images"  # e.g. none in the --start/--end window
            for c in summary.cameras.values()
        )
        print(f"wrote {summary.output}: fused frames {fused}")
    return 0


def _contamination(text: str) -> float | str:
    if text == "auto":
        return text
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected 'auto' or a number, got {text!r}") from None
    check_contamination(value)
    return value


def _cmd_report(args: argparse.Namespace) -> int:
    from .report import STDOUT, ReportOptions, report

    result = report(args.input, ReportOptions(json=args.json, csv=args.csv, plot=args.plot))
    if result.csv is not None and args.csv == STDOUT:
        sys.stdout.write(result.csv)
    if args.json or args.csv != STDOUT:  # with the CSV on stdout, only JSON goes with it
        print(result.text)
    return 0


def _cmd_degrade(args: argparse.Namespace) -> int:
    from .degrade import GROUND_TRUTH_TOPIC, DegradeOptions, degrade, parse_condition

    summary = degrade(
        args.input,
        args.output,
        DegradeOptions(
            conditions=tuple(parse_condition(c) for c in args.condition),
            frames=args.frames,
            ramp=args.ramp,
            seed=args.seed,
            lidar=args.lidar,
            cameras=tuple(args.camera) if args.camera else None,
            max_sync_ms=args.max_sync_ms,
            workers=args.workers,
            jpeg_quality=args.jpeg_quality,
            compression=args.compression,
            force=args.force,
        ),
    )
    if not args.quiet:
        print(
            f"wrote {summary.output}: {summary.degraded_frames} of {summary.frames} frames "
            f"degraded; ground truth on {GROUND_TRUTH_TOPIC}"
        )
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from .evaluate import (
        EvaluateOptions,
        evaluate,
        evaluation_json,
        format_evaluation,
        write_evaluation_plot,
    )

    options = EvaluateOptions(
        reference=args.reference,
        seed=args.seed,
        contamination=args.contamination,
        deviation=args.deviation,
    )
    result = evaluate(args.input, options)
    if args.plot is not None:
        write_evaluation_plot(result, args.plot)
    print(evaluation_json(result) if args.json else format_evaluation(result))
    return 0


def _cmd_train(args: argparse.Namespace) -> int:
    from .train import TrainOptions, train

    options = TrainOptions(
        features=args.features,
        seed=args.seed,
        contamination=args.contamination,
        deviation=args.deviation,
        force=args.force,
    )
    model = train(args.inputs, args.output, options)
    if not args.quiet:
        print(
            f"wrote {args.output}: {model.feature_set} features ({len(model.features)}), "
            f"{model.summary['frames']} training frames from {len(args.inputs)} recordings, "
            f"a normal per camera ({', '.join(sorted(model.normals))}), rule {model.rule}"
        )
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from .demo import run_demo

    if not isinstance(args.output, Path):
        raise UsageError(f"demo writes a local folder; {args.output} is a URL")
    run_demo(args.output, frames=args.frames, force=args.force)
    return 0


def _live_port(text: str) -> int:
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a port number, got {text!r}") from None
    check_int("--live-port", port, 0, 65535)
    return port


def _cmd_layout(args: argparse.Namespace) -> int:
    from .layout import LayoutOptions, write_layout

    out = write_layout(args.input, args.output, LayoutOptions(force=args.force))
    if not args.quiet:
        print(f"wrote {out}: in Foxglove or Lichtblick, Layouts, Import from file")
    return 0


def _cmd_serve(args: argparse.Namespace) -> int:
    from .live import ServeOptions, serve

    options = ServeOptions(
        host=args.host, port=args.port, rate=args.rate, loop=args.loop, protocol=args.protocol
    )
    summary = serve(args.input, options)
    if not args.quiet:
        print(f"stopped: {summary.passes} passes, {summary.messages} messages sent")
    return 0


# -- option groups: each defined once, shared by every command that takes it


def _add_common(p: _Container) -> None:
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--debug", action="store_true", help="show tracebacks of errors")


def _add_output(
    p: _Container, what: str, *, required: bool = True, default: Path | None = None
) -> None:
    """Add -o/--output (`what` it is) and --force."""
    p.add_argument("-o", "--output", type=location, required=required, default=default, help=what)
    _add_force(p)


def _add_force(p: _Container) -> None:
    p.add_argument("--force", action="store_true", help="overwrite an existing output")


def _add_frames(p: _Container, what: str) -> None:
    p.add_argument("--frames", type=_frames, default=(None, None), metavar="A:B", help=what)


def _add_compression(p: _Container, what: str | None = None) -> None:
    p.add_argument("--compression", choices=get_args(Compression), default="zstd", help=what)


def _add_jpeg_quality(p: _Container, default: int) -> None:
    p.add_argument("--jpeg-quality", type=int, default=default, metavar="1-100")


def _add_conversion(p: _Container) -> None:
    """Add what a KITTI folder's conversion keeps (convert, fleet convert)."""
    _add_frames(p, "KITTI frame numbers A (included) to B (excluded)")
    p.add_argument("--cameras", type=_cameras, metavar="02,03", help="default: all present")
    _add_compression(p)
    p.add_argument(
        "--image-format",
        choices=IMAGE_FORMATS,
        default="png",
        help="png keeps the files' bytes; jpeg re-encodes (smaller, faster to fuse)",
    )
    _add_jpeg_quality(p, 90)
    p.add_argument(
        "--point-times",
        action="store_true",
        help="give raw drives' scans a per-point 'time' field (Velodyne's float32 s from the "
        "stamp) from the spin's start and end files, for fuse --deskew (4 bytes a point)",
    )


def _add_cluster(p: _Container) -> None:
    """Add where a fleet's tasks run and where its outputs go (fleet fuse, fleet convert)."""
    p.add_argument(
        "--out-dir", type=location, required=True, metavar="DIR", help="outputs go here (or a URL)"
    )
    g = p.add_argument_group("Dask cluster")
    where = g.add_mutually_exclusive_group()
    where.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="a running scheduler")
    where.add_argument(
        "--scheduler-file", type=Path, metavar="FILE", help="a running scheduler's file"
    )
    g.add_argument(
        "--workers",
        type=int,
        default=None,
        help="without a scheduler: processes of the local cluster (default: usable cores)",
    )
    g.add_argument(
        "--retries",
        type=int,
        default=2,
        metavar="N",
        help="start a task lost with its worker again up to N times (default 2)",
    )
    _add_force(p)


def _cluster_options(args: argparse.Namespace) -> ClusterOptions:
    from .fleet import ClusterOptions

    return ClusterOptions(
        scheduler=args.scheduler,
        scheduler_file=args.scheduler_file,
        workers=args.workers,
        retries=args.retries,
    )


def _batch_status(summary: Any, what: str, quiet: bool) -> int:
    """Print a fleet batch's summary line; return 1 when a recording failed, else 0."""
    if not quiet:
        print(f"fleet: {summary.line}{what}")
    return 1 if summary.failed else 0


def _cmd_fleet_fuse(args: argparse.Namespace) -> int:
    from .fleet import FleetOptions, fleet_fuse

    fleet = FleetOptions(
        out_dir=args.out_dir,
        reference=args.reference,
        cluster=_cluster_options(args),
        force=args.force,
    )
    summary = fleet_fuse(args.inputs, _fuse_options(args), fleet)
    return _batch_status(summary, f"; report {args.out_dir / 'fleet.html'}", args.quiet)


def _cmd_fleet_convert(args: argparse.Namespace) -> int:
    from .fleet import fleet_convert

    summary = fleet_convert(args.root, args.out_dir, _convert_options(args), _cluster_options(args))
    return _batch_status(summary, "", args.quiet)


def _cmd_rescore(args: argparse.Namespace) -> int:
    from .fuse import rescore

    summary = rescore(
        args.input, args.output, model=args.model, strict=args.strict, force=args.force
    )
    if not args.quiet:
        scored = ", ".join(
            f"{camera}: {n} frames ({summary.anomalies[camera]} anomalous)"
            for camera, n in summary.frames.items()
        )
        print(f"wrote {summary.output}: rescored {scored}")
    return 0


def _cmd_fleet_rescore(args: argparse.Namespace) -> int:
    from .fleet import fleet_rescore

    done, failed = fleet_rescore(args.dir, model=args.model, strict=args.strict)
    if not args.quiet:
        print(
            f"fleet: rescored {len(done)} outputs, {len(failed)} failed; "
            f"report {args.dir / 'fleet.html'}"
        )
    return 1 if failed else 0


def _add_rescore_model(p: _Container) -> None:
    """Add the model a rescore applies (rescore, fleet rescore)."""
    p.add_argument(
        "--model",
        type=location,
        help="the model file (mcapfuse train) to score with (default: each file's own fit, "
        "with the options it was fused with)",
    )
    p.add_argument(
        "--strict",
        action="store_true",
        help="refuse a model made with library versions that could give other trees",
    )


def _cmd_fleet_report(args: argparse.Namespace) -> int:
    from .fleet import fleet_report

    entries = fleet_report(args.dir)
    if not args.quiet:
        print(f"wrote {args.dir / 'fleet.html'}, fleet.json, fleet.csv: {len(entries)} recordings")
    return 0


def _add_fleet(sub: Any, common: argparse.ArgumentParser) -> None:
    """Add `fleet fuse|convert|report`."""
    fleet = sub.add_parser("fleet", help="fuse or convert many recordings on a Dask cluster")
    fsub = fleet.add_subparsers(
        dest="fleet_command", required=True, metavar="FLEET_COMMAND", parser_class=_Parser
    )
    f = fsub.add_parser(
        "fuse", parents=[common], help="fuse recordings, one Dask task each, with one model"
    )
    f.add_argument(
        "inputs",
        nargs="+",
        metavar="INPUT",
        help="MCAP files, ROS 2 bag folders, folders to search, glob patterns",
    )
    _add_cluster(f)
    f.add_argument(
        "--reference",
        metavar="PATTERN",
        help="the inputs that define normal for the fleet's model (default: all)",
    )
    _add_discovery(f)
    _add_fused_output(f)
    _add_window(f)
    _add_rendering(f)
    _add_deskew(f)
    _add_anomaly(f)
    f.set_defaults(run=_cmd_fleet_fuse)

    c = fsub.add_parser(
        "convert", parents=[common], help="every KITTI drive, sequence and split under a tree"
    )
    c.add_argument("root", type=Path, help="a KITTI download tree")
    _add_cluster(c)
    _add_conversion(c)
    c.set_defaults(run=_cmd_fleet_convert)

    rs = fsub.add_parser(
        "rescore", parents=[common], help="new verdicts for a fleet's outputs, in place"
    )
    rs.add_argument("dir", type=location, help="a fleet's --out-dir (a folder or a URL)")
    _add_rescore_model(rs)
    rs.set_defaults(run=_cmd_fleet_rescore)

    r = fsub.add_parser("report", parents=[common], help="rebuild a fleet's report")
    r.add_argument("dir", type=location, help="a fleet's --out-dir (a folder or a URL)")
    r.set_defaults(run=_cmd_fleet_report)


def _add_discovery(
    p: _Container,
    *,
    lidar: str = "a point cloud topic to fuse (repeat; default: every one)",
    camera: str = "an image topic (repeat)",
    calibration: bool = True,
    lidars: bool = True,
) -> None:
    """Add the options that choose the recording's channels (fuse, degrade, fleet fuse);
    `lidars`: --lidar may be repeated (fuse), else it names one LiDAR (degrade)."""
    g = p.add_argument_group("channels")
    g.add_argument("--lidar", metavar="TOPIC", action="append" if lidars else "store", help=lidar)
    g.add_argument("--camera", metavar="TOPIC", action="append", help=camera)
    if calibration:
        g.add_argument("--calibration", metavar="TOPIC", help="the calibration topic")
    g.add_argument(
        "--max-sync-ms",
        type=float,
        default=50.0,
        metavar="MS",
        help="pair an image with the nearest scan within this (default 50)",
    )


def _add_deskew(p: _Container) -> None:
    """Add --deskew, motion compensation through /tf (fuse, fleet fuse)."""
    p.add_argument(
        "--deskew",
        choices=("auto", "on", "off"),
        default="auto",
        help="move each point to where it was at the image's stamp through the /tf ego "
        "motion: auto (default) where the scans have per-point times, on (also scans "
        "without them, moved as one), off; without ego motion on /tf nothing moves",
    )


def _add_rendering(p: _Container) -> None:
    """Add the options of the fused images (fuse, fleet fuse)."""
    g = p.add_argument_group("rendering")
    g.add_argument(
        "--depth-range",
        type=_depth_range,
        default=(DEFAULT_NEAR_M, DEFAULT_FAR_M),
        metavar="NEAR:FAR",
        help=f"metres spanned by the colormap (default {DEFAULT_NEAR_M:g}:{DEFAULT_FAR_M:g})",
    )
    g.add_argument(
        "--depth-scale",
        choices=sorted(DEPTH_SCALES),
        default=DEFAULT_SCALE,
        help="how colours are spread over the range: log (default; each doubling of "
        "distance the same share), inverse (1/depth: most colours near), linear",
    )
    g.add_argument(
        "--depth-norm",
        choices=list(DEPTH_NORMS),
        default="fixed",
        help="fixed: a colour is the same distance in every frame; frame: per-frame min/max",
    )
    g.add_argument("--colormap", choices=list(COLORMAPS), default="jet")
    g.add_argument("--point-radius", type=int, default=2, metavar=f"0-{MAX_RADIUS}")
    g.add_argument(
        "--annotation-size",
        type=_annotation_size,
        default=2.0,
        metavar="PX",
        help="side of the points viewers draw over the camera image, image pixels, at most "
        f"{MAX_ANNOTATION_SIZE:g} (default 2)",
    )
    g.add_argument(
        "--views",
        type=parse_views,
        default=DEFAULT_VIEWS,
        metavar="VIEW,...",
        help=f"fused views to write, of {', '.join(VIEWS)}, or all "
        f"(default {','.join(DEFAULT_VIEWS)})",
    )
    _add_jpeg_quality(g, 85)


def _add_fused_output(p: _Container) -> None:
    """Add what a fused file holds beside the new channels (fuse, fleet fuse)."""
    p.add_argument("--sidecar", action="store_true", help="write only the new channels")
    _add_compression(
        p, "of the new channels' chunks (a full copy keeps the input's chunks as they are)"
    )


def _topic_list(text: str) -> tuple[str, ...]:
    return tuple(t.strip() for t in text.split(",") if t.strip())


def _add_window(p: _Container) -> None:
    """Add the part of the input fused and copied (fuse, fleet fuse)."""
    g = p.add_argument_group("window (of log time; docs: Time windows)")
    when = "an RFC 3339 time (2011-09-26T13:02:25.5Z) or seconds from the recording's start"
    g.add_argument("--start", metavar="TIME", help=f"{when} (included; default the first)")
    g.add_argument("--end", metavar="TIME", help=f"{when} (included; default the last)")
    g.add_argument(
        "--topics",
        type=_topic_list,
        metavar="TOPIC,...",
        help="the input topics the full copy keeps (default all; the fused ones are "
        "chosen by --lidar and --camera)",
    )


def _add_anomaly(p: _Container, *, features: bool = True, model: bool = True) -> None:
    """Add the anomaly model's options (fuse, train, evaluate, fleet fuse)."""
    from .anomaly import DEFAULT_DEVIATION

    g = p.add_argument_group("anomaly model")
    if features:
        g.add_argument(
            "--features",
            choices=list(FEATURE_SETS),
            default="all",
            help="anomaly features: the paper's four, LiDAR-only, camera-only, or all",
        )
    g.add_argument("--seed", type=int, default=0, help="Isolation Forest random_state")
    g.add_argument(
        "--deviation",
        type=float,
        default=DEFAULT_DEVIATION,
        metavar="Z",
        help="flag a frame with a feature more than Z robust standard deviations from "
        f"normal (default {DEFAULT_DEVIATION:g})",
    )
    g.add_argument(
        "--contamination",
        type=_contamination,
        default=None,
        metavar="auto|FLOAT",
        help="flag a fixed share of the frames instead (auto: scikit-learn's threshold)",
    )
    if model:
        g.add_argument(
            "--model",
            type=location,
            help="score with this model file (mcapfuse train) instead of fitting",
        )
        g.add_argument(
            "--strict",
            action="store_true",
            help="refuse a model made with library versions that could give other trees",
        )


def _fuse_options(args: argparse.Namespace) -> FuseOptions:
    """Return the FuseOptions of parsed fuse options (fuse, fleet fuse)."""
    from .fuse import FuseOptions
    from .fusion.frame import RenderOptions

    return FuseOptions(
        lidars=tuple(args.lidar) if args.lidar else None,
        cameras=tuple(args.camera) if args.camera else None,
        calibration=args.calibration,
        max_sync_ms=args.max_sync_ms,
        workers=args.workers,
        sidecar=args.sidecar,
        render=RenderOptions(
            near_m=args.depth_range[0],
            far_m=args.depth_range[1],
            depth_scale=args.depth_scale,
            depth_norm=args.depth_norm,
            colormap=args.colormap,
            radius=args.point_radius,
            jpeg_quality=args.jpeg_quality,
            annotation_thickness=args.annotation_size / 2,
            views=args.views,
        ),
        compression=args.compression,
        force=args.force,
        features=args.features,
        seed=args.seed,
        contamination=args.contamination,
        deviation=args.deviation,
        model=args.model,
        strict=args.strict,
        start=args.start,
        end=args.end,
        topics=args.topics or None,
        deskew=args.deskew,
    )


def _parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="mcapfuse",
        description="KITTI to MCAP with Foxglove schemas, and LiDAR-camera fusion metrics.",
    )
    p.add_argument("--version", action="version", version=f"mcapfuse {__version__}")
    common = _Parser(add_help=False)
    _add_common(common)
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=_Parser)

    c = sub.add_parser("convert", parents=[common], help="a KITTI folder to MCAP")
    c.add_argument("src", type=Path, help="raw drive, odometry sequence, or object/tracking split")
    _add_output(c, "the .mcap file to write")
    c.add_argument("--format", choices=FORMATS)
    c.add_argument("--sequence", help="tracking: the sequence to convert (e.g. 0001)")
    _add_conversion(c)
    c.set_defaults(run=_cmd_convert)

    f = sub.add_parser("fuse", parents=[common], help="project LiDAR into the cameras, measure")
    f.add_argument(
        "input", type=location, help="an MCAP recording (ours, ROS 2, Foxglove protobuf), or a URL"
    )
    _add_output(f, "the .mcap file to write", required=False)
    f.add_argument("--list", action="store_true", help="print the channels found and exit")
    _add_discovery(f)
    f.add_argument("--workers", type=int, default=None, help="processes (default: usable cores)")
    _add_fused_output(f)
    _add_window(f)
    _add_rendering(f)
    _add_deskew(f)
    _add_anomaly(f)
    f.add_argument("--layout", type=location, metavar="JSON", help="also write a layout for -o")
    f.add_argument(
        "--live",
        action="store_true",
        help="stream the output to Foxglove / Lichtblick while it is written",
    )
    f.add_argument(
        "--live-port",
        type=_live_port,
        default=8765,
        metavar="PORT",
        help="port for --live (default 8765, loopback)",
    )
    f.set_defaults(run=_cmd_fuse)

    rs = sub.add_parser(
        "rescore", parents=[common], help="new verdicts for a fused file, without fusing again"
    )
    rs.add_argument(
        "input", type=location, help="a fused .mcap file (full copy or sidecar), or a URL"
    )
    _add_output(rs, "the .mcap file to write")
    _add_rescore_model(rs)
    rs.set_defaults(run=_cmd_rescore)

    g = sub.add_parser("degrade", parents=[common], help="GCC-like degradations with ground truth")
    g.add_argument("input", type=Path, help="an MCAP recording (ours, ROS 2, Foxglove protobuf)")
    _add_output(g, "the .mcap file to write")
    g.add_argument(
        "--condition",
        action="append",
        required=True,
        metavar="NAME[:SEVERITY][,KEY=VALUE...]",
        help="dust, fog, glare, drift, occlusion, dropout, desync (repeat); severity 0..1, "
        "default 0.5; e.g. dust:0.5, glare:0.7,sun_x=0.2,sun_y=0.15, drift,angle_deg=2",
    )
    _add_frames(g, "camera frames A (included) to B (excluded); default all")
    g.add_argument(
        "--ramp", action="store_true", help="grow each severity from 0 at A to its value at B-1"
    )
    g.add_argument(
        "--seed", type=int, default=0, help="random seed (default 0): same seed, same bytes"
    )
    _add_discovery(
        g,
        lidar="the one point cloud topic to degrade (default: every one)",
        lidars=False,
        camera="an image topic to degrade (repeat; default all; the first is the frame clock)",
        calibration=False,
    )
    g.add_argument(
        "--workers", type=int, default=None, help="threads (default: usable cores, at most 4)"
    )
    _add_jpeg_quality(g, 95)
    _add_compression(g)
    g.set_defaults(run=_cmd_degrade)

    r = sub.add_parser("report", parents=[common], help="summary tables of a fused file")
    r.add_argument("input", type=location, help="a fused .mcap file (or a URL)")
    r.add_argument("--json", action="store_true", help="print the tables as JSON")
    r.add_argument(
        "--csv", type=location, metavar="FILE", help="one row per frame ('-' for stdout)"
    )
    r.add_argument(
        "--plot", type=location, metavar="PNG", help="coverage and anomaly score over frames"
    )
    r.set_defaults(run=_cmd_report)

    e = sub.add_parser(
        "evaluate", parents=[common], help="detection quality against the ground truth"
    )
    e.add_argument("input", type=Path, help="a fused file of a degraded recording")
    e.add_argument("--reference", type=Path, help="a fused clean recording to fit the models on")
    e.add_argument("--json", action="store_true")
    e.add_argument("--plot", type=Path, metavar="PNG", help="AUROC per condition and feature set")
    _add_anomaly(e, features=False, model=False)
    e.set_defaults(run=_cmd_evaluate)

    t = sub.add_parser(
        "train", parents=[common], help="fit an anomaly model on clean fused recordings"
    )
    t.add_argument(
        "inputs", type=location, nargs="+", help="fused .mcap files of clean drives (or URLs)"
    )
    _add_output(t, "the model file to write")
    _add_anomaly(t, model=False)
    t.set_defaults(run=_cmd_train)

    lo = sub.add_parser("layout", parents=[common], help="a Foxglove layout for a fused file")
    lo.add_argument("input", type=location, help="a fused .mcap file")
    _add_output(lo, "the layout .json to write")
    lo.set_defaults(run=_cmd_layout)

    s = sub.add_parser("serve", parents=[common], help="play a recording to Foxglove or Lichtblick")
    s.add_argument("input", type=Path, help="an MCAP recording")
    s.add_argument("--rate", type=float, default=1.0, help="speed, times the recorded (default 1)")
    s.add_argument("--loop", action="store_true", help="start again at the end")
    s.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    s.add_argument("--port", type=int, default=8765, help="default 8765")
    s.add_argument(
        "--protocol",
        choices=PROTOCOLS,
        default="auto",
        help="auto: foxglove.sdk.v1 and foxglove.websocket.v1 (Lichtblick, older "
        "Studio) on one port; sdk: foxglove-sdk's server, foxglove.sdk.v1 only",
    )
    s.set_defaults(run=_cmd_serve)

    d = sub.add_parser("demo", parents=[common], help="the whole pipeline on a generated drive")
    _add_output(d, "a folder", required=False, default=Path("mcapfuse-demo"))
    d.add_argument("--frames", type=int, default=30, help="frames to generate (default 30)")
    d.set_defaults(run=_cmd_demo)

    _add_fleet(sub, common)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; return the exit status (0 ok, 2 usage or input error)."""
    parser = _parser()
    try:
        args = parser.parse_args(argv)
    except McapfuseError as err:  # a type function's check: the options' own message
        parser.exit(2, f"mcapfuse: error: {err}\n")
    set_quiet(args.quiet)
    run: Callable[[argparse.Namespace], int] = args.run
    try:
        return run(args)
    except McapfuseError as err:
        if args.debug:
            raise
        print(f"mcapfuse: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("mcapfuse: interrupted", file=sys.stderr)
        return 130
    except Exception as err:  # a bug, not bad input: say so in one line
        if args.debug:
            raise
        print(
            f"mcapfuse: error: internal error {type(err).__name__}: {err} "
            "(a bug in mcapfuse; --debug shows the traceback)",
            file=sys.stderr,
        )
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
