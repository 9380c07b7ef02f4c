"""Which scans fuse moves to their image's stamp (`fuse --deskew`), and why others not.

auto: a scan with per-point times, where /tf shows its LiDAR moving; on: also a scan
without times, moved as one from its stamp; off: none. What stops a LiDAR's scans from
being moved is noted once per topic (`notes`, printed by the command); `records` says,
per LiDAR, how many of its scans paired with an image were moved, and the note: the
summary record's entry of each LiDAR (docs/design.md, "Metadata").
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from ..errors import CalibrationError
from ..fusion.motion import ScanMotion, scan_motion
from ..geometry import TransformTree
from ..types import PointCloud

__all__ = ["Deskew"]


class Deskew:
    """The de-skew choice of one pass (mode of DESKEW_MODES) over its transform tree."""

    def __init__(self, mode: str, tree: TransformTree) -> None:
        self.mode = mode
        self.tree = tree
        # Why a LiDAR's scans were not (all) motion-compensated, once per topic.
        self.notes: dict[str, str] = {}
        # Why a LiDAR's scans were not moved where that is no news worth a warning
        # (--deskew off; auto on a LiDAR without per-point times): for the record alone.
        self.quiet: dict[str, str] = {}
        # Per LiDAR: its scans paired with an image, and of those the ones moved.
        self.paired: dict[str, int] = {}
        self.moved: dict[str, int] = {}

    def motion(self, topic: str, scan: PointCloud, image_ns: int) -> ScanMotion | None:
        """Return how `scan` of LiDAR `topic` moves to the image's stamp, or None."""
        motion = self._motion(topic, scan, image_ns)
        self.paired[topic] = self.paired.get(topic, 0) + 1
        if motion is not None:
            self.moved[topic] = self.moved.get(topic, 0) + 1
        return motion

    def records(self, topics: Sequence[str]) -> dict[str, dict[str, Any]]:
        """Return each LiDAR's summary entry, keyed by its topic: {"deskew": {"mode",
        "paired" (its scans paired with an image), "deskewed" (of those, the ones moved
        to the image's stamp), "note" (why not all were, or how: "" when nothing to say)}}."""
        return {
            t: {
                "deskew": {
                    "mode": self.mode,
                    "paired": self.paired.get(t, 0),
                    "deskewed": self.moved.get(t, 0),
                    "note": self.notes.get(t) or self.quiet.get(t, ""),
                }
            }
            for t in topics
        }

    def _motion(self, topic: str, scan: PointCloud, image_ns: int) -> ScanMotion | None:
        if self.mode == "off":
            self.quiet.setdefault(topic, "--deskew off")
            return None
        times = scan.times_ns
        if scan.time_problem is not None:
            self._note(topic, f"{scan.time_problem}; its scans are not de-skewed")
        if times is None and self.mode == "auto":
            self.quiet.setdefault(
                topic, "no per-point times; auto moves only scans that have them (on: as one)"
            )
            return None
        fixed = self.tree.moving_frame(scan.frame_id)
        if fixed is None:
            why = (
                f"no ego motion: no frame moves relative to '{scan.frame_id}' on /tf "
                "(a timestamped transform with two samples or more); nothing moved"
            )
            if self.mode == "on":
                self._note(topic, why)
            else:
                self.quiet.setdefault(topic, why)
            return None
        if times is None:
            self._note(
                topic, "no per-point times: each scan moved as one from its stamp to the image's"
            )
        try:
            return scan_motion(self.tree, scan.frame_id, fixed, scan.timestamp_ns, image_ns, times)
        except CalibrationError as err:
            self._note(topic, f"not de-skewed: {err}")
            return None

    def _note(self, topic: str, note: str) -> None:
        self.notes.setdefault(topic, note)
