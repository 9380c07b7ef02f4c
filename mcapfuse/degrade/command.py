"""`mcapfuse degrade`: GCC-like degradations of a recording, with a ground-truth channel.

One streaming pass in log-time order. Frames are the messages of the frame clock (the
first camera's images, or the first LiDAR's scans when there is no camera), numbered
from 0. The LiDARs degraded are every point cloud channel (--lidar: that one alone); a
LiDAR condition changes each of them, or those its sensor= names (dropout). Every
LiDAR scan, camera image and (for drift) transform message belongs to the frame whose
clock message is nearest in time (the midpoint between two clock messages splits them;
a message more than 1 s from every clock message belongs to none). A frame is degraded
once the stream has passed it and each of its images has been paired with its scan, or
decided unpaired, and with its calibration, by the same core as fuse's (mcapfuse.sync:
each LiDAR's scan nearest the image's stamp, within max_sync_ms; the first LiDAR's that
has one gives the image its distance estimate; the calibration its stamp says,
of the calibration topic fuse matches to the camera, else by frame_id), so memory holds
a few frames whatever the recording's length and whatever the sensors do.

Messages outside --frames, and on channels no condition touches, are copied byte for
byte; changed ones are re-encoded in their own schema (degrade.codec). Everything goes
through the reorder buffer (mcapfuse.sync) keyed by (log time, arrival), released up to
the oldest message still waiting, so the output is in log-time order. Each degraded frame gets a
`mcapfuse.DegradationLabel` on /mcapfuse/ground_truth at its clock message's time; the
metadata record `mcapfuse.degrade` holds the run's parameters; the input's attachments
and metadata are copied.
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence

from .. import __version__
from ..console import warn
from ..errors import UsageError
from ..messages import GROUND_TRUTH_TOPIC
from ..recording.pipeline import finish_output, open_output, open_recording, run
from ..storage import Location, location
from ..validate import frames_text
from .channels import (
    Channels,
    DegradeOptions,
    DegradeSummary,
    select,
    specs_of,
)
from .conditions import ConditionSpec
from .framepass import DegradePass

__all__ = ["GROUND_TRUTH_TOPIC", "METADATA_NAME", "DegradeOptions", "DegradeSummary", "degrade"]

METADATA_NAME = "mcapfuse.degrade"


def _run_metadata(
    path: Location,
    specs: Sequence[ConditionSpec],
    options: DegradeOptions,
    channels: Channels,
    first: int,
    stop: int,
) -> dict[str, str]:
    return {
        "command": "degrade",
        "version": __version__,
        "input": path.name,
        "conditions": json.dumps([s.to_json() for s in specs], sort_keys=True),
        "frames": f"{first}:{stop}",
        "ramp": json.dumps(options.ramp),
        "seed": str(options.seed),
        "frame_clock": channels.clock,
        # Several LiDARs: "a, b" as FusionMetrics.lidar_topic says them, and the list.
        "lidar_topic": ", ".join(channels.lidars),
        "lidar_topics": json.dumps(list(channels.lidars)),
        "camera_topics": json.dumps(list(channels.cameras)),
        "max_sync_ms": f"{options.max_sync_ms:g}",
        "ground_truth_topic": GROUND_TRUTH_TOPIC,
    }


def degrade(
    input_path: Location | str, out: Location | str, options: DegradeOptions
) -> DegradeSummary:
    """Write `out`: the recording with the conditions applied to frames A:B, and labels.

    Raises McapfuseError subclasses on bad input or options (UsageError, RecordingError,
    CalibrationError); nothing is written then, and the input is never changed.
    """
    started = time.perf_counter()
    specs = specs_of(options)  # DegradeOptions checked them: this parses the text ones
    out = location(out)
    with open_recording(input_path, out, force=options.force) as rec:
        channels = select(rec.summary, rec.path, options, specs)
        summary = DegradeSummary(out, channels.clock, channels.lidars, channels.cameras)
        with open_output(rec, out, compression=options.compression) as writer:
            pass_ = DegradePass(channels, specs, options, writer, summary)
            run(rec, pass_, desc="degrade")
            if pass_.first >= summary.frames:
                raise UsageError(
                    f"--frames {frames_text(options.frames)} selects no frame of {rec.path} "
                    f"(frames 0..{summary.frames - 1} of {channels.clock})"
                )
            stop = min(pass_.stop, summary.frames)
            record = _run_metadata(rec.path, specs, options, channels, pass_.first, stop)
            finish_output(writer, rec, {METADATA_NAME: record}, copy_records=True)
    for topic, reason in pass_.bad.items():
        warn(f"{rec.path}: malformed messages on {topic} copied as recorded ({reason})")
    for topic, n in pass_.unpaired.items():
        warn(
            f"{topic}: {n} images had no scan within {options.max_sync_ms:g} ms; their "
            "distance estimate is the ground plane and the sky alone"
        )
    summary.seconds = time.perf_counter() - started
    return summary
