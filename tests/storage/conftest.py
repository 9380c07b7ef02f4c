"""Storage fixtures: a short real recording and its local fuse, made once for every
store's tests (each compares its URL's outputs with these)."""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import DRIVE_0052, require

from mcapfuse.cli import main


@pytest.fixture(scope="session")
def clean_0052(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The first 10 real frames of drive 0052, colour camera only (quick to fuse)."""
    from mcapfuse.convert import ConvertOptions, convert

    require(DRIVE_0052)
    out = tmp_path_factory.mktemp("short_0052") / "clean.mcap"
    convert(DRIVE_0052, out, ConvertOptions(cameras=("02",), frames=(0, 10)))
    return out


@pytest.fixture(scope="session")
def local_fused(clean_0052: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Those frames fused locally, as d52_fused.mcap (the name every store's output has)."""
    local = tmp_path_factory.mktemp("local") / "d52_fused.mcap"
    assert main(["fuse", str(clean_0052), "-o", str(local), "--quiet"]) == 0
    return local
