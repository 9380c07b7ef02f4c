"""The report's table of labelled objects with too few LiDAR points in a camera.

Read from /fusion/<camera>/objects (mcapfuse.ObjectMetrics): per object id, the frames a
camera saw it in and its fewest points that land in the image; the objects whose fewest
are under MIN_POINTS are the rows.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, TypedDict

__all__ = [
    "MIN_POINTS",
    "FewPoints",
    "ObjectTable",
    "format_objects",
    "object_table",
]

#: Fewer LiDAR points in the camera than this on an object, in some frame, puts it in
#: the table: 10 is about what a detector's LiDAR branch needs to place a car's box.
MIN_POINTS = 10


class FewPoints(TypedDict):
    """One object that had fewer than MIN_POINTS points in the camera in some frame."""

    id: str
    label: str
    frames: int  # frames the camera saw it in
    frames_under: int  # of those, frames with fewer than MIN_POINTS points in the image
    min_points_in_camera: int
    frame_index: int  # the first frame with that fewest
    points_in_box: int  # in that frame
    distance_m: float  # in that frame


class ObjectTable(TypedDict):
    """The objects table of one camera."""

    min_points: int
    objects: int  # distinct ids seen
    few_points: list[FewPoints]  # fewest points first


def object_table(rows: Sequence[dict[str, Any]]) -> ObjectTable | None:
    """Return the table of a camera's ObjectMetrics rows (in frame order), or None."""
    if not rows:
        return None
    seen: dict[str, FewPoints] = {}
    for row in rows:
        for o in row["objects"]:
            entry = seen.get(o["id"])
            under = int(o["points_in_camera"] < MIN_POINTS)
            if entry is None or o["points_in_camera"] < entry["min_points_in_camera"]:
                entry = FewPoints(
                    id=o["id"],
                    label=o["label"],
                    frames=entry["frames"] if entry else 0,
                    frames_under=entry["frames_under"] if entry else 0,
                    min_points_in_camera=o["points_in_camera"],
                    frame_index=row["frame_index"],
                    points_in_box=o["points_in_box"],
                    distance_m=o["distance_m"],
                )
                seen[o["id"]] = entry
            entry["frames"] += 1
            entry["frames_under"] += under
    few = [e for e in seen.values() if e["min_points_in_camera"] < MIN_POINTS]
    few.sort(key=lambda e: (e["min_points_in_camera"], e["id"]))
    return ObjectTable(min_points=MIN_POINTS, objects=len(seen), few_points=few)


def format_objects(camera: str, table: ObjectTable) -> str:
    """Return the terminal text of a camera's objects table."""
    head = (
        f"{camera}: objects with fewer than {table['min_points']} LiDAR points in the image "
        f"({len(table['few_points'])} of {table['objects']})"
    )
    if not table["few_points"]:
        return head + "\n  none"
    lines = [
        f"  {'id':<16} {'label':<12} {'fewest':>6} {'frame':>5} {'in box':>7} "
        f"{'distance':>9} {'frames under':>12}"
    ]
    for e in table["few_points"]:
        lines.append(
            f"  {e['id']:<16} {e['label']:<12} {e['min_points_in_camera']:>6} "
            f"{e['frame_index']:>5} {e['points_in_box']:>7} {e['distance_m']:>7.1f} m "
            f"{e['frames_under']:>5} of {e['frames']}"
        )
    return "\n".join([head, *lines])
