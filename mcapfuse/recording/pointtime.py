"""Per-point times of a LiDAR scan, read by the conventions of the drivers that write them.

A spinning LiDAR takes a sweep (typically 100 ms) to make one scan; drivers publish each
point's time so that a reader can move every point to where it was at one instant. Each
driver has its own field name, datatype, unit and origin. The conventions known here,
recognised from the field's name AND datatype (a name alone is not enough: the legacy
Ouster OS1 point wrote `t` as float32) and checked on the values:

=============  =========  ============================================  ===================
field          datatype   meaning                                       driver
=============  =========  ============================================  ===================
``t``          uint32     ns from the scan start (the header stamp)      Ouster (ouster-ros)
``time``       float32    s relative to the header stamp (may be < 0)    Velodyne
``timestamp``  float64    absolute s (UNIX time)                         Hesai
``offset_time`` uint32    ns from the message's time base (its stamp)    Livox
=============  =========  ============================================  ===================

Sources (read 2026-12-19): ouster-lidar/ouster-ros `ouster_ros::Point` (uint32 `t`,
nanoseconds, from the scan's first column, which stamps the cloud; issue #350 reads it as
"header stamp + t"); ros-drivers/velodyne `velodyne_pointcloud` PointcloudXYZIRT (a
FLOAT32 `time` field, the firing's offset in seconds from the cloud's stamp, which is the
first or the last packet's, so the values may be negative: ros-drivers/velodyne #402,
SJTU-ViSYS/M2DGR #87); HesaiTechnology/HesaiLidar_General_ROS `PointXYZIT` (float64
`timestamp`, absolute seconds); Livox-SDK/livox_ros_driver CustomMsg (`timebase` the
first point's time, uint32 `offset_time` ns from it; point clouds converted from it keep
the time base as the stamp).

A field of one of these names with another datatype, or values no sweep can have (not
finite, or more than MAX_SWEEP_NS from the stamp or apart), is not guessed at: the
scan is given no times and the reason is returned, for a warning. Times are int64
nanoseconds relative to the scan's stamp: absolute float64 seconds keep 0.24 us at
today's epoch, which the subtraction keeps; float32 would keep only 128 s.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

__all__ = [
    "CONVENTIONS",
    "MAX_SWEEP_NS",
    "Convention",
    "PointTimes",
    "looks_like_time",
    "point_times",
]

#: The largest offset of a point's time from its scan's stamp, and the largest span of a
#: scan's times, that a convention's values may have (a 2 Hz sweep): more is a field
#: misread, not a sweep.
MAX_SWEEP_NS = 500_000_000


@dataclass(frozen=True)
class Convention:
    """How one driver writes per-point times: the field's datatype, unit, origin."""

    driver: str
    dtype: str  # numpy dtype name of the field, byte order aside ("uint32", "float32")
    ns_per_unit: float
    absolute: bool  # True: times since the UNIX epoch; False: relative to the stamp

    def describe(self, name: str) -> str:
        unit = {1.0: "ns", 1e9: "s"}[self.ns_per_unit]
        origin = "absolute" if self.absolute else "relative to the stamp"
        return f"{self.driver} '{name}' ({self.dtype} {unit}, {origin})"


#: The conventions by field name, in the order a cloud's fields are looked at.
CONVENTIONS: dict[str, Convention] = {
    "t": Convention("Ouster", "uint32", 1.0, absolute=False),
    "time": Convention("Velodyne", "float32", 1e9, absolute=False),
    "timestamp": Convention("Hesai", "float64", 1e9, absolute=True),
    "offset_time": Convention("Livox", "uint32", 1.0, absolute=False),
}


class PointTimes(NamedTuple):
    """A scan's per-point times: `times_ns` (N,) int64 ns from the stamp, or None and
    `problem` saying why (None with no problem: the cloud has no time field)."""

    times_ns: npt.NDArray[np.int64] | None
    problem: str | None = None
    convention: str = ""


def looks_like_time(name: str) -> bool:
    """Return whether a field's name suggests a per-point time of no known convention."""
    lower = name.lower()
    return "time" in lower or lower in ("ts", "stamp", "t")


def point_times(name: str, values: npt.NDArray[Any], stamp_ns: int) -> PointTimes:
    """Return the times of field `name` (N,) as read by its convention, relative to
    `stamp_ns` (the scan's stamp, ns).

    A name of no convention, a datatype other than the convention's, or values out of
    MAX_SWEEP_NS give no times and the problem, in words naming the field.
    """
    convention = CONVENTIONS.get(name)
    dtype = np.dtype(values.dtype).newbyteorder("=").name
    if convention is None or dtype != convention.dtype:
        known = ", ".join(f"{c.describe(n)}" for n, c in CONVENTIONS.items())
        return PointTimes(
            None,
            f"per-point time field '{name}' ({dtype}) is of no known convention (known: {known})",
        )
    if values.size == 0:
        return PointTimes(np.zeros(0, np.int64), convention=convention.describe(name))
    v = values.astype(np.float64)
    if not np.all(np.isfinite(v)):
        return PointTimes(None, f"per-point time field '{name}' holds NaN or infinite values")
    if convention.absolute:
        # Seconds and nanoseconds apart, so the stamp's 19 digits survive: a float64 of
        # today's UNIX seconds keeps 0.24 us, its difference from the stamp as much.
        stamp_s, stamp_frac_ns = divmod(stamp_ns, 1_000_000_000)
        rel = (v - stamp_s) * convention.ns_per_unit - stamp_frac_ns
    else:
        rel = v * convention.ns_per_unit
    lo, hi = float(rel.min()), float(rel.max())
    if max(abs(lo), abs(hi)) > MAX_SWEEP_NS or hi - lo > MAX_SWEEP_NS:
        what = "from the scan's stamp" if convention.absolute else "relative"
        return PointTimes(
            None,
            f"per-point time field '{name}' read as {convention.describe(name)} spans "
            f"{lo / 1e6:+.1f}..{hi / 1e6:+.1f} ms {what}, beyond the "
            f"{MAX_SWEEP_NS / 1e6:g} ms a sweep can take: not that convention",
        )
    return PointTimes(np.rint(rel).astype(np.int64), convention=convention.describe(name))
