"""Which scans fuse moves to their image's stamp (`fuse --deskew`), and why others not.

auto: a scan with per-point times, where /tf shows its LiDAR moving; on: also a scan
without times, moved as one from its stamp; off: none. What stops a LiDAR's scans from
being moved is noted once per topic (`notes`, printed by the command).
"""

from __future__ import annotations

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

    def motion(self, topic: str, scan: PointCloud, image_ns: int) -> ScanMotion | None:
        """Return how `scan` of LiDAR `topic` moves to the image's stamp, or None."""
        if self.mode == "off":
            return None
        times = scan.times_ns
        if scan.time_problem is not None:
            self._note(topic, f"{scan.time_problem}; its scans are not de-skewed")
        if times is None and self.mode == "auto":
            return None
        fixed = self.tree.moving_frame(scan.frame_id)
        if fixed is None:
            if self.mode == "on":
                self._note(
                    topic,
                    f"no ego motion: no frame moves relative to '{scan.frame_id}' on /tf "
                    "(a timestamped transform with two samples or more); nothing moved",
                )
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
