"""A cut (`fuse --start/--end`) in Lichtblick: it opens with its layout, clean, its data shown."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from mcapfuse.fuse import FuseOptions, fuse
from mcapfuse.layout import write_layout

from .lichtblick import Site
from .test_lichtblick import _assert_clean, _layout, _open_layout


def test_a_cut_opens_with_its_layout(
    browser: Any, site: Site, drive: dict[str, str], bare_saturation: float, tmp_path: Path
) -> None:
    root = Path(site.data)
    # Frames 2-7 of the 8: the transforms and calibration of frame 1 come first, at 0.2 s.
    options = FuseOptions(workers=1, contamination=0.34, start="0.2", end="0.7")
    fuse(root / drive["converted"], root / "cut.mcap", options)
    write_layout(root / "cut.mcap", root / "cut.json")
    layout = _layout(site, "cut.json")
    url = site.file_view(["cut.mcap"], "cut.json")
    seen = _open_layout(browser, url, layout, bare_saturation, tmp_path / "cut.png")
    _assert_clean(seen.look, seen.problems, seen.alerts)
    assert {p.split("!")[0] for p in layout["configById"]} >= {"Image", "3D", "Plot"}
    assert "mcapfuse.FusionMetrics" in seen.look.text
