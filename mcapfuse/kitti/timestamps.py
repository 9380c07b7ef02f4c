"""KITTI timestamps to integer nanoseconds, with no precision lost.

Raw drives stamp each sensor in its own `timestamps.txt` as `YYYY-MM-DD HH:MM:SS.fffffffff`
(nanosecond digits); we read them as UTC. The Velodyne's has two more, the start and the
end of each spin (`sweep_times_s` spreads a scan's points between them). Odometry's
`times.txt` holds seconds since the sequence start, added here to a fixed base so
conversion is deterministic.
"""

from __future__ import annotations

import calendar
import re
from decimal import Decimal, InvalidOperation
from pathlib import Path

import numpy as np
import numpy.typing as npt

from ..errors import KittiFormatError

__all__ = [
    "ODOMETRY_BASE_NS",
    "parse_kitti_timestamp",
    "read_odometry_times",
    "read_sweeps",
    "read_timestamps",
    "sweep_times_s",
    "synthetic_times",
]

# Odometry and object/tracking frames have no absolute time. Their times are offsets
# from 2011-10-03 00:00:00 UTC (the recording day of odometry sequence 00), a fixed
# base, so that the same input always gives the same bytes.
ODOMETRY_BASE_NS = calendar.timegm((2011, 10, 3, 0, 0, 0)) * 1_000_000_000

_STAMP = re.compile(r"^(\d{4})-(\d{2})-(\d{2})[ T](\d{2}):(\d{2}):(\d{2})(?:\.(\d{1,9}))?$")


def parse_kitti_timestamp(text: str) -> int:
    """Return the UTC nanoseconds of `YYYY-MM-DD HH:MM:SS[.fffffffff]`, exactly.

    Raises ValueError when the text is not such a timestamp.
    """
    m = _STAMP.match(text.strip())
    if m is None:
        raise ValueError(f"not a KITTI timestamp: {text.strip()!r}")
    y, mo, d, h, mi, s = (int(g) for g in m.groups()[:6])
    frac = (m.group(7) or "").ljust(9, "0")
    return calendar.timegm((y, mo, d, h, mi, s)) * 1_000_000_000 + int(frac)


def _lines(path: Path) -> list[str]:
    try:
        lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError as err:
        raise KittiFormatError(f"cannot read {path}: {err.strerror}") from err
    while lines and not lines[-1].strip():  # trailing blank lines are common and harmless
        lines.pop()
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            raise KittiFormatError(
                f"{path}: line {number} is blank; expected one timestamp per frame"
            )
    return lines


def read_timestamps(path: Path, n_frames: int) -> list[int]:
    """Read a raw drive's timestamps.txt, one line per frame, as UTC nanoseconds.

    Raises KittiFormatError naming the file and line for a blank or malformed line, and
    when the file has fewer lines than the `n_frames` the sensor needs.
    """
    lines = _lines(path)
    if len(lines) < n_frames:
        raise KittiFormatError(
            f"{path} has {len(lines)} timestamps, expected at least {n_frames} (one per frame)"
        )
    out = []
    for number, line in enumerate(lines[:n_frames], start=1):
        try:
            out.append(parse_kitti_timestamp(line))
        except ValueError as err:
            raise KittiFormatError(f"{path}: line {number}: {err}") from err
    return out


def read_odometry_times(path: Path, n_frames: int, base_ns: int = ODOMETRY_BASE_NS) -> list[int]:
    """Read odometry times.txt (seconds from the sequence start) as base + offset ns.

    Decimal keeps every printed digit; the offset is rounded to the nearest nanosecond.
    """
    lines = _lines(path)
    if len(lines) < n_frames:
        raise KittiFormatError(
            f"{path} has {len(lines)} times, expected at least {n_frames} (one per frame)"
        )
    out = []
    for number, line in enumerate(lines[:n_frames], start=1):
        try:
            seconds = Decimal(line.strip())
        except InvalidOperation as err:
            raise KittiFormatError(
                f"{path}: line {number}: not a number of seconds: {line.strip()!r}"
            ) from err
        out.append(base_ns + int((seconds * 1_000_000_000).to_integral_value()))
    return out


def synthetic_times(n_frames: int, base_ns: int, period_ns: int = 100_000_000) -> list[int]:
    """Return `n_frames` times at 10 Hz from `base_ns`, for data without timestamps."""
    return [base_ns + i * period_ns for i in range(n_frames)]


def read_sweeps(folder: Path, frames: list[int]) -> tuple[dict[int, tuple[int, int]], str | None]:
    """Read a drive's velodyne_points/timestamps_start.txt and timestamps_end.txt.

    Returns each frame's (start, end) of spin in UTC ns, and a warning when only one of
    the two files is there or a spin ends before it starts (then no frame's sweep is
    known); ({}, None) when neither file is there. Raises KittiFormatError as
    `read_timestamps` does.
    """
    start, end = folder / "timestamps_start.txt", folder / "timestamps_end.txt"
    if not start.is_file() and not end.is_file():
        return {}, None
    if not (start.is_file() and end.is_file()):
        there = start if start.is_file() else end
        return {}, f"{there} without its pair: the scans carry no per-point times"
    n = max(frames) + 1
    starts, ends = read_timestamps(start, n), read_timestamps(end, n)
    for i in frames:
        if ends[i] < starts[i]:
            return {}, (
                f"{end}: line {i + 1}: the spin ends before it starts ({start} line {i + 1}); "
                "the scans carry no per-point times"
            )
    return {i: (starts[i], ends[i]) for i in frames}, None


def sweep_times_s(
    xyz: npt.NDArray[np.float32], start_ns: int, end_ns: int, stamp_ns: int
) -> npt.NDArray[np.float32]:
    """Return each point's time (N,) float32 s from `stamp_ns`, from its azimuth.

    KITTI's HDL-64E spin starts and ends behind the car and faces forward (when it
    triggers the cameras, timestamps.txt) half-way (Geiger et al., IJRR 2013, 3.1). It
    turns counter-clockwise seen from above, as each laser's points are stored in
    drive 0052's scans: azimuth atan2(y, x) rising from -pi to pi. (KISS-ICP's KITTI
    times run the other way; the stored order, the cameras' mid-spin trigger and
    ros-drivers/velodyne #197's observation agree on this one.) So a point at azimuth
    a was taken at start + (a + pi) / 2pi (end - start), linearly in angle, as the
    spin's rate is steady within one turn.
    """
    a = np.arctan2(xyz[:, 1].astype(np.float64), xyz[:, 0].astype(np.float64))
    # Offsets from the stamp before any float: a float64 of UTC ns is 256 ns coarse.
    t_ns = (start_ns - stamp_ns) + (a + np.pi) / (2 * np.pi) * (end_ns - start_ns)
    return (t_ns / 1e9).astype(np.float32)
