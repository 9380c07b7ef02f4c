"""Find the recordings and KITTI folders a fleet command names, and name their outputs."""

from __future__ import annotations

import glob
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from ..errors import KittiFormatError, UsageError
from ..kitti.source import KittiFormat, detect_format
from ..storage import Location, Url, expand, is_url, listing

__all__ = ["KittiUnit", "Recording", "find_kitti", "find_recordings", "output_names"]

_GLOB = set("*?[")


@dataclass(frozen=True)
class Recording:
    """One recording of a fleet: `path` as the user's tree names it (an .mcap file or a
    ROS 2 bag folder; a path or a URL)."""

    path: Location


@dataclass(frozen=True)
class KittiUnit:
    """One thing `mcapfuse convert` converts: a folder, its format, a tracking sequence."""

    path: Path
    format: KittiFormat
    sequence: str | None = None

    @property
    def label(self) -> str:
        """Return a name for the unit's output: the drive, or format, folder and sequence."""
        if self.format == "raw":
            return self.path.name
        return "_".join(p for p in (self.format, self.path.name, self.sequence) if p)


def _is_bag(folder: Path) -> bool:
    return (folder / "metadata.yaml").is_file() and any(folder.glob("*.mcap"))


def _search(folder: Path, skip: Path | None) -> Iterable[Path]:
    """Yield the recordings below a folder: .mcap files and ROS 2 bag folders (whole)."""
    for root, dirs, files in os.walk(folder):
        here = Path(root)
        dirs[:] = sorted(
            d for d in dirs if not d.startswith(".") and (skip is None or here / d != skip)
        )
        if _is_bag(here) and here != folder:
            dirs[:] = []
            yield here
            continue
        yield from (here / f for f in sorted(files) if f.endswith(".mcap") and f[0] != ".")


def _search_url(folder: Url, skip: Location | None) -> list[Location]:
    """Return the recordings below a folder of objects, in the order `_search` gives a
    local tree's: .mcap objects and bag folders, none below a hidden name or `skip`."""
    depth = len(folder.parts)
    files = [
        u
        for u in listing(folder)
        if not any(n.startswith(".") for n in u.parts[depth:])
        and not (isinstance(skip, Url) and u.url.startswith(skip.url + "/"))
    ]
    mcaps = {u.parent for u in files if u.suffix == ".mcap"}
    bags = {u.parent for u in files if u.name == "metadata.yaml"} & mcaps - {folder}
    found: dict[Url, None] = {}
    # os.walk's order: a folder's files (sorted) before its subfolders (sorted).
    for u in sorted(files, key=lambda u: [*((1, d) for d in u.parts[depth:-1]), (0, u.name)]):
        bag = next((b for b in bags if u.url.startswith(b.url + "/")), None)
        if bag is not None:
            found.setdefault(bag)
        elif u.suffix == ".mcap":
            found.setdefault(u)
    return list(found)


def _expand_url(url: Url, skip: Location | None) -> list[Location]:
    if _GLOB & set(url.key):
        matches = expand(url)
        if not matches:
            raise UsageError(f"{url} matches no object")
        return [p for m in matches for p in _expand_url(m, skip)]
    if url.is_file():
        return [url]
    if url.is_dir():
        names = {u.name for u in url.glob("*")}
        if "metadata.yaml" in names and any(n.endswith(".mcap") for n in names):
            return [url]  # a ROS 2 bag
        return _search_url(url, skip)
    raise UsageError(f"{url} does not exist; expected a recording, a folder or a pattern")


def _expand(item: str, skip: Location | None) -> list[Location]:
    if is_url(item):
        return _expand_url(Url.parse(item), skip)
    if _GLOB & set(item):
        matches = [Path(m) for m in sorted(glob.glob(item, recursive=True))]
        if not matches:
            raise UsageError(f"{item} matches no file")
        return [p for m in matches for p in _expand(str(m), skip)]
    path = Path(item)
    if not path.exists():
        raise UsageError(f"{path} does not exist; expected a recording, a folder or a pattern")
    if path.is_dir() and not _is_bag(path):
        return list(_search(path, skip if isinstance(skip, Path) else None))
    return [path]


def find_recordings(items: Sequence[str], *, skip: Location | None = None) -> list[Recording]:
    """Return the recordings that files, bag folders, searched folders and glob patterns
    name, each once, in the order given (a folder's in sorted order); `skip` is a folder
    not searched (the fleet's own outputs).

    Raises UsageError for a name that does not exist, a pattern that matches nothing,
    or when nothing is found.
    """
    seen: dict[Location, Recording] = {}
    for item in items:
        for path in _expand(item, skip.resolve() if skip is not None else None):
            seen.setdefault(path.resolve(), Recording(path))
    if not seen:
        raise UsageError(f"no recording (.mcap file or ROS 2 bag folder) in {', '.join(items)}")
    return list(seen.values())


def output_names(paths: Sequence[Location], suffix: str) -> list[str]:
    """Return a distinct output file name per path: its stem plus `suffix`, with as many
    parent folder names in front as it takes to tell two apart."""
    parts = [
        [p.stem if p.suffix == ".mcap" else p.name, *reversed(p.resolve().parent.parts)]
        for p in paths
    ]
    depth = [1] * len(paths)
    while True:
        names = ["_".join(reversed(q[:d])) + suffix for q, d in zip(parts, depth, strict=True)]
        clash = {n for n in names if names.count(n) > 1}
        if not clash:
            return names
        grown = False
        for i, n in enumerate(names):
            if n in clash and depth[i] < len(parts[i]):
                depth[i] += 1
                grown = True
        if not grown:
            raise UsageError(f"two inputs would write the same output {sorted(clash)[0]}")


def _tracking_sequences(path: Path) -> list[str]:
    base = path / "velodyne" if (path / "velodyne").is_dir() else path / "image_02"
    return sorted(p.name for p in base.iterdir() if p.is_dir()) if base.is_dir() else []


def find_kitti(root: Path) -> list[KittiUnit]:
    """Return every raw drive, odometry sequence, object split and tracking sequence
    below a KITTI tree, in sorted order; UsageError when there is none."""
    if not root.is_dir():
        raise UsageError(f"{root} is not a folder; expected a KITTI download tree")
    units: list[KittiUnit] = []
    for here, dirs, _files in os.walk(root):
        path = Path(here)
        dirs.sort()
        try:
            fmt = detect_format(path)
        except KittiFormatError:
            dirs[:] = [d for d in dirs if not d.startswith(".")]
            continue
        dirs[:] = []
        if fmt == "tracking":
            units.extend(KittiUnit(path, fmt, s) for s in _tracking_sequences(path))
        else:
            units.append(KittiUnit(path, fmt))
    if not units:
        raise UsageError(
            f"{root} holds no KITTI raw drive, odometry sequence, object or tracking split"
        )
    return units
