"""The viewer tests' fixtures: the Lichtblick build, one browser, and small drives to open."""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest
from conftest import DATA, copy_raw_drive, imdecode, missing, read_messages, require_module

from mcapfuse.convert import convert
from mcapfuse.fuse import FuseOptions, fuse
from mcapfuse.layout import write_layout

from .lichtblick import LAUNCH_ARGS, Site, chromium, serve_site

LICHTBLICK = DATA.parent / "tools" / "lichtblick"
FRAMES = 8  # enough for an anomaly model (so /fusion/events), small enough to load fast


@pytest.fixture(scope="session")
def lichtblick() -> Path:
    """The built Lichtblick and its harness; skip (fail in CI) without it or Chromium."""
    if not (LICHTBLICK / "web" / "index.html").is_file():
        missing(f"no Lichtblick build at {LICHTBLICK}/web (see its README)")
    if chromium() is None:
        missing("chromium is not installed (apt-get install chromium)")
    return LICHTBLICK


@pytest.fixture(scope="module")
def browser(lichtblick: Path) -> Iterator[Any]:
    """One headless Chromium for every view of a module (each view gets its own context).

    Not for the session: Playwright's sync API runs an event loop on the main thread
    until it is closed, and asyncio.run in the tests that come after would refuse to start.
    """
    sync_api = require_module("playwright.sync_api", "pip install playwright")
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=chromium(), headless=True, args=LAUNCH_ARGS)
        yield b
        b.close()


@pytest.fixture(scope="module")
def site(lichtblick: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Site]:
    """The app, and a folder served beside it for the recordings and layouts."""
    data = tmp_path_factory.mktemp("site")
    with serve_site(lichtblick, data) as s:
        yield s


@pytest.fixture(scope="module")
def drive(site: Site) -> dict[str, str]:
    """Drive 0052's colour camera and LiDAR, 8 frames: converted, fused, and as a sidecar."""
    root = Path(os.fspath(site.data))
    src = copy_raw_drive(root / "kitti", FRAMES, sensors=("image_02", "velodyne_points"))
    convert(src, root / "drive.mcap")
    # A share of 0.2 of 8 frames flags at least one, so /fusion/events exists.
    options = FuseOptions(workers=1, contamination=0.2)
    fuse(root / "drive.mcap", root / "fused.mcap", options)
    write_layout(root / "fused.mcap", root / "fused.json")
    fuse(root / "drive.mcap", root / "sidecar.mcap", replace(options, sidecar=True))
    write_layout(root / "sidecar.mcap", root / "sidecar.json")
    return {
        "converted": "drive.mcap",
        "fused": "fused.mcap",
        "fused_layout": "fused.json",
        "sidecar": "sidecar.mcap",
        "sidecar_layout": "sidecar.json",
    }


@pytest.fixture(scope="module")
def bare_saturation(site: Site, drive: dict[str, str]) -> float:
    """The largest share of saturated pixels in a bare camera frame of the drive (the
    reference the Image panels' points must rise above; see panels.saturated_share)."""
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

    from .panels import saturated_share

    topic = "/kitti/camera_color_left/image"
    frames = read_messages(site.data / drive["fused"], topic, CompressedImage)
    assert frames, f"no {topic} in {drive['fused']}"
    return max(saturated_share(imdecode(m.data)) for _, m in frames)
