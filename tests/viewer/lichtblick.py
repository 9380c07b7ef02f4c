"""Open a recording in the built Lichtblick (../shared/tools/lichtblick) in headless Chromium.

The app and the files are served on 127.0.0.1 by the harness's `rangeserver.py` (the
remote-file source reads an .mcap by HTTP Range requests); Playwright drives Debian's
Chromium, with SwiftShader standing in for a GPU so the 3D and Image panels render.

A Look is what a user sees once the data has loaded, taken at once rather than panel by
panel (the shared harness clicks each panel's settings and waits for the page to paint,
which a page busy with a live source at --rate 1 does not do for seconds): one full-page
screenshot, cut into each panel's picture, and one call into the page (probe.js) that
reads each panel's box, text, settings-tree errors and logs from the app's own state.
"""

from __future__ import annotations

import json
import shutil
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

LAUNCH_ARGS = [
    "--no-sandbox",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--ignore-gpu-blocklist",
    "--enable-webgl",
]
WAITING = "Waiting for"  # "Waiting for messages…", "Waiting for image messages…"
LOAD_TIMEOUT_MS = 120_000  # 2 shared cores, software GL: a 8-frame drive takes 15-40 s
ACT_TIMEOUT_MS = 30_000  # a click while a live source keeps the page busy


def chromium() -> str | None:
    """Return the path of Debian's Chromium, or None."""
    return shutil.which("chromium") or shutil.which("chromium-browser")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def rfc3339(ns: int) -> str:
    """Return `ns` (since the epoch, UTC) as RFC 3339 with nanoseconds."""
    seconds, frac = divmod(ns, 1_000_000_000)
    day = datetime.fromtimestamp(seconds, UTC).strftime("%Y-%m-%dT%H:%M:%S")
    return f"{day}.{frac:09d}Z"


@dataclass
class Site:
    """The app at `base`, and `data` (a folder) served under `base`/data/."""

    base: str
    data: Path

    def url(self, name: str) -> str:
        return f"{self.base}/data/{urllib.parse.quote(name)}"

    def put_layout(self, name: str, layout: dict[str, Any]) -> str:
        (self.data / name).write_text(json.dumps(layout), encoding="utf-8")
        return self.url(name)

    def file_view(self, files: list[str], layout: str, at_ns: int | None = None) -> str:
        """Return the app URL opening `files` (names under data/, merged) with a layout,
        at the time `at_ns` (ns since the epoch; the viewer reads RFC 3339 in `time=`)
        or at the files' start."""
        urls = ",".join(self.url(f) for f in files)
        query = {"ds": "remote-file", "ds.url": urls, "layoutUrl": self.url(layout)}
        if at_ns is not None:
            query["time"] = rfc3339(at_ns)
        return self._app(query)

    def live_view(self, ws_url: str, layout: str) -> str:
        """Return the app URL connecting to a Foxglove WebSocket server."""
        return self._app(
            {"ds": "foxglove-websocket", "ds.url": ws_url, "layoutUrl": self.url(layout)}
        )

    def _app(self, query: dict[str, str]) -> str:
        return f"{self.base}/?{urllib.parse.urlencode(query)}"


@contextmanager
def serve_site(lichtblick: Path, data: Path) -> Iterator[Site]:
    """Run the harness's range server on a free port for the app and `data`."""
    port = free_port()
    cmd = [sys.executable, str(lichtblick / "rangeserver.py"), str(port), str(lichtblick / "web")]
    proc = subprocess.Popen([*cmd, str(data)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 20
        while True:
            try:
                with urllib.request.urlopen(base + "/", timeout=2):
                    break
            except (urllib.error.URLError, ConnectionError):
                if time.monotonic() > deadline or proc.poll() is not None:
                    raise RuntimeError("the Lichtblick range server did not start") from None
                time.sleep(0.2)
        yield Site(base, data)
    finally:
        proc.terminate()
        proc.wait(10)


PANEL_SELECTOR = '[data-testid^="panel-mouseenter-container"]'
# Loaded: the layout's panels are on the page and none waits for messages. Live, the page
# shows no "Waiting for" before the layout (fetched from layoutUrl) has put its panels
# there either, and a look taken then finds no panel.
WAIT_LOADED = (
    f"document.querySelector({json.dumps(PANEL_SELECTOR)}) !== null"
    f" && !document.body.innerText.includes({json.dumps(WAITING)})"
)
PROBE = (Path(__file__).parent / "probe.js").read_text(encoding="utf-8").strip().rstrip(";")
RENDER_PROBE = Path(__file__).parent / "render_probe.js"
HEADER_PX = 30  # a panel's title bar, above what it draws


@dataclass
class PanelLook:
    """One panel as shown: its picture (BGR, title bar cut off), text, settings errors, logs."""

    pixels: npt.NDArray[np.uint8]
    text: str
    errors: list[str]
    logs: list[str]


@dataclass
class Look:
    """The page at one moment: its panels by id, its text, its errors, and where it is saved."""

    panels: dict[str, PanelLook]
    text: str
    page_errors: list[str]
    shot: Path

    def panel(self, panel_id: str) -> PanelLook:
        assert panel_id in self.panels, f"no panel {panel_id} on the page (see {self.shot})"
        return self.panels[panel_id]


def _dismiss_dialogs(page: Any) -> None:
    dialog = page.get_by_test_id("DataSourceDialog")
    if dialog.count() and dialog.is_visible():
        dialog.get_by_test_id("CloseIcon").click(timeout=2000)


@contextmanager
def open_page(
    browser: Any,
    url: str,
    *,
    viewport: tuple[int, int] = (1600, 1000),
    init_script: Path | None = None,
) -> Iterator[tuple[Any, list[str]]]:
    """Open `url` in a fresh context; yield the page once the layout's panels are on it and
    none waits for messages, and the list the page's uncaught errors go to. A file has
    loaded when the playback bar shows a time; a live source has no such moment, so waiting
    ends when the panels are there and nothing waits. Raises playwright's TimeoutError when
    no panel is there, or one still waits, after LOAD_TIMEOUT_MS."""
    context = browser.new_context(viewport={"width": viewport[0], "height": viewport[1]})
    errors: list[str] = []
    try:
        if init_script is not None:
            context.add_init_script(path=str(init_script))
        page = context.new_page()
        page.on("pageerror", lambda e: errors.append(str(e)[:500]))
        page.goto(url, wait_until="load", timeout=LOAD_TIMEOUT_MS)
        if "ds=remote-file" in url:
            page.get_by_test_id("PlaybackTime-text").wait_for(timeout=LOAD_TIMEOUT_MS)
        _dismiss_dialogs(page)
        page.wait_for_function(WAIT_LOADED, timeout=LOAD_TIMEOUT_MS, polling=250)
        yield page, errors
    finally:
        context.close()


def take_look(page: Any, errors: list[str], shot: Path) -> Look:
    """Screenshot the page to `shot` and read every panel's state in the same moment."""
    page.screenshot(path=str(shot), timeout=60_000)
    state = page.evaluate(f"({PROBE})()")
    image = cv2.imread(str(shot), cv2.IMREAD_COLOR)
    assert image is not None, f"OpenCV could not read the screenshot {shot}"
    panels = {}
    for panel_id, p in state["panels"].items():
        x, y, w, h = p["box"]
        panels[panel_id] = PanelLook(
            np.asarray(image[y + HEADER_PX : y + h, x : x + w]),
            p["text"],
            p["errors"] or [],  # None: a panel without settings (the Table panel)
            p["logs"],
        )
    assert state["store"], "the app's panel-state store was not found (another Lichtblick?)"
    return Look(panels, state["text"], list(errors), shot)


def alerts(page: Any) -> list[str]:
    """Return the lines of the Alerts tab (one click)."""
    page.get_by_test_id("alerts-left").click(timeout=ACT_TIMEOUT_MS, force=True)
    page.wait_for_timeout(500)
    text = str(page.get_by_test_id("sidebar-left").inner_text(timeout=ACT_TIMEOUT_MS))
    return [line.strip() for line in text.splitlines() if line.strip()]
