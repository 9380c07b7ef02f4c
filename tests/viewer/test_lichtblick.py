"""Our files in a real viewer: Lichtblick, built from source, in headless Chromium.

Each test opens one view as a user would (a file by URL, or `mcapfuse serve` live) and
looks at every panel of the layout at once (lichtblick.take_look): no page error, no
"Unknown panel type", no panel waiting for messages or with an error in its settings, no
alert, and each panel showing what it is for (panels.py: images decoded, points drawn,
lines plotted, points in 3D, our events, our metrics). The looks of the full layout are
module fixtures, so a check of one more panel is one small test on them.
"""

from __future__ import annotations

import itertools
import json
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import read_messages

from mcapfuse.layout import _image_panel
from mcapfuse.live import LiveServer, ServeOptions, serve

from .lichtblick import RENDER_PROBE, Look, Site, alerts, free_port, open_page, take_look
from .panels import coloured_columns, layout_problems, save_panels
from .remote import Remote, remote

# The Alerts tab's own lines, and the alert Lichtblick raises when its estimate of a topic's
# rate goes over 60 Hz (live only: it counts a looping server's messages over one pass's
# time span, and an estimate taken while the page is busy rendering runs high).
ALERTS_TAB = {"Panel", "Topics", "Alerts", "Layouts", "No alerts found"}
HIGH_FREQUENCY = {
    "High frequency topics detected",
    "The current data source has one or more topics with message frequency higher than 60Hz, "
    "which may impact performance and application memory.",
}
LIVE_LOOKS = 3  # live, the page is looked at again until every panel shows (at most 3 times)
LOOK_EVERY_S = 1.15  # of playback between looks: not a multiple of the 0.8 s pass
# Paused, the page is looked at SETTLE_EVERY_MS apart until its Image panels show the same
# pictures twice (it has drawn what it received; a loaded page takes seconds), at most
# SETTLE_TIMEOUT_S; a picture this close to the one before is the same (mean, 0-255).
SETTLE_EVERY_MS = 500
SETTLE_TIMEOUT_S = 45.0
SAME_PICTURE = 0.5
PLAY_MORE_S = 0.3  # played again when a pause lands on the frame of the look before
# From a file, a 3D panel shows no "Waiting for" while its scene is still being built (on a
# loaded 2-core machine, seconds after the playback bar shows a time): it is looked at again,
# FILE_LOOK_EVERY_MS apart, up to FILE_LOOKS times, until every panel shows.
FILE_LOOKS = 5
FILE_LOOK_EVERY_MS = 2000


def _alerts(lines: list[str], allowed: set[str]) -> list[str]:
    return [s for s in lines if s not in allowed and not s.rstrip("x").isdigit()]


def _assert_clean(
    look: Look,
    problems: dict[str, list[str]],
    alert_lines: list[str],
    allowed: set[str] = ALERTS_TAB,
) -> None:
    where = f"(screenshot: {look.shot})"
    assert look.page_errors == [], where
    assert "Unknown panel type" not in look.text, where
    assert problems == {}, where
    assert _alerts(alert_lines, allowed) == [], where


@dataclass
class LayoutLook:
    """A layout as opened: its config, the looks taken, and what was wrong in the last."""

    layout: dict[str, Any]
    looks: list[Look]
    problems: dict[str, list[str]]
    alerts: list[str]
    seconds: float  # from opening the page to the last look

    @property
    def look(self) -> Look:
        return self.looks[-1]


@dataclass(frozen=True)
class Pass:
    """A looping live recording's pass and frame period as played (ns)."""

    pass_ns: int
    period_ns: int

    def other_frame(self, t0: int, t1: int) -> bool:
        """Whether playback paused at t1 shows another frame than paused at t0: they are
        at least a frame period apart, modulo the pass, either way."""
        shift = (t1 - t0) % self.pass_ns
        return self.period_ns <= shift <= self.pass_ns - self.period_ns


def _play_to_another_frame(page: Any, remote: Remote, paused_at: int, loop: Pass) -> int:
    """Play LOOK_EVERY_S (then PLAY_MORE_S at a time, at most 10 times) until paused at
    another frame than at `paused_at` (the server's time says so: a loaded machine
    answers late, and a pause 1.6 s after the play would be the same frame of a 0.8 s
    pass); return the time paused at."""
    play_s = LOOK_EVERY_S
    for _ in range(10):
        remote.play()
        page.wait_for_timeout(play_s * 1000)
        t = remote.pause()
        if loop.other_frame(paused_at, t):
            return t
        play_s = PLAY_MORE_S
    raise AssertionError(f"the playback never paused at another frame than at {paused_at}")


def _same_pictures(a: Look, b: Look) -> bool:
    """Whether every Image panel shows the same picture in looks `a` and `b`."""
    for panel_id, p in a.panels.items():
        if panel_id.startswith("Image!"):
            q = b.panels.get(panel_id)
            if q is None or q.pixels.shape != p.pixels.shape:
                return False
            if float(np.abs(p.pixels.astype(int) - q.pixels.astype(int)).mean()) > SAME_PICTURE:
                return False
    return True


def _settled_look(page: Any, errors: list[str], shot: Path) -> Look:
    """Look at the paused page until its Image panels show the same pictures twice (at
    most SETTLE_TIMEOUT_S); return the last look."""
    deadline = time.monotonic() + SETTLE_TIMEOUT_S
    look = take_look(page, errors, shot)
    while time.monotonic() < deadline:
        page.wait_for_timeout(SETTLE_EVERY_MS)
        again = take_look(page, errors, shot)
        if _same_pictures(look, again):
            return again
        look = again
    return look


def _open_layout(
    browser: Any,
    url: str,
    layout: dict[str, Any],
    bare: float,
    shot: Path,
    remote: Remote | None = None,
    loop: Pass | None = None,
) -> LayoutLook:
    """Open `url` and look at the layout. From a file, look up to FILE_LOOKS times until
    every panel shows. Live (with a `remote` on the server and the `loop` it plays), look
    up to LIVE_LOOKS times, each paused (see remote.py) at another frame of the pass than
    the one before and once the page has drawn it, until every panel shows and two looks
    were taken."""
    start = time.monotonic()
    taken: list[Look] = []
    with open_page(browser, url) as (page, errors):
        paused_at = remote.pause() if remote is not None else 0
        for k in range(FILE_LOOKS if remote is None else LIVE_LOOKS):
            name = shot.with_name(f"{shot.stem}{k}.png")
            if remote is None:
                if k:
                    page.wait_for_timeout(FILE_LOOK_EVERY_MS)
                taken.append(take_look(page, errors, name))
            else:
                assert loop is not None, "a live look needs the pass it plays"
                if k:
                    paused_at = _play_to_another_frame(page, remote, paused_at, loop)
                taken.append(_settled_look(page, errors, name))
            problems = layout_problems(taken[-1], layout, bare)
            if not problems and (remote is None or k >= 1):
                break
        lines = alerts(page)
    save_panels(taken[-1])
    return LayoutLook(layout, taken, problems, lines, time.monotonic() - start)


def _layout(site: Site, name: str) -> dict[str, Any]:
    return dict(json.loads((site.data / name).read_text(encoding="utf-8")))


@pytest.fixture(scope="module")
def file_look(
    browser: Any,
    site: Site,
    drive: dict[str, str],
    bare_saturation: float,
    tmp_path_factory: pytest.TempPathFactory,
) -> LayoutLook:
    """The fused drive opened from the file with its full layout (`mcapfuse layout`)."""
    shot = tmp_path_factory.mktemp("file") / "fused.png"
    url = site.file_view([drive["fused"]], drive["fused_layout"])
    return _open_layout(browser, url, _layout(site, drive["fused_layout"]), bare_saturation, shot)


@contextmanager
def _serving(path: Path, options: ServeOptions | None = None) -> Iterator[str]:
    """`mcapfuse serve PATH --loop` (at --rate 1 unless `options` say) on a free port;
    yield its URL."""
    stop, ready = threading.Event(), threading.Event()
    urls: list[str] = []

    def on_ready(server: LiveServer) -> None:
        urls.append(server.url)
        ready.set()

    thread = threading.Thread(
        target=serve,
        args=(path, options or ServeOptions(port=free_port(), loop=True)),
        kwargs={"stop": stop, "on_ready": on_ready},
    )
    thread.start()
    try:
        assert ready.wait(30), "serve did not start"
        yield urls[0]
    finally:
        stop.set()
        thread.join(30)


@pytest.fixture(scope="module")
def live_look(
    browser: Any,
    site: Site,
    drive: dict[str, str],
    bare_saturation: float,
    tmp_path_factory: pytest.TempPathFactory,
) -> LayoutLook:
    """The same drive and layout live: `mcapfuse serve --loop` at --rate 1."""
    shot = tmp_path_factory.mktemp("live") / "live.png"
    layout = _layout(site, drive["fused_layout"])
    loop = _pass_of(site.data / drive["fused"], "/kitti/camera_color_left/image")
    with _serving(site.data / drive["fused"]) as ws, remote(ws) as control:
        url = site.live_view(ws, drive["fused_layout"])
        return _open_layout(browser, url, layout, bare_saturation, shot, control, loop)


def _pass_of(path: Path, camera: str) -> Pass:
    """The pass `serve --loop` plays `path` in: its camera's frames, a frame period each
    (the period: the median gap between the frames' log times)."""
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

    times = [t for t, _ in read_messages(path, camera, CompressedImage)]
    period = int(np.median(np.diff(times)))
    return Pass(len(times) * period, period)


def test_every_panel_of_the_layout_from_the_file(file_look: LayoutLook) -> None:
    _assert_clean(file_look.look, file_look.problems, file_look.alerts)
    assert {p.split("!")[0] for p in file_look.layout["configById"]} == {
        "Image",
        "3D",
        "Plot",
        "RosOut",
        "RawMessages",
    }
    metrics = next(p for p in file_look.look.panels if p.startswith("RawMessages!"))
    assert "coverage_pct" in file_look.look.panels[metrics].text


def test_every_panel_of_the_layout_live_at_rate_1(live_look: LayoutLook) -> None:
    # The pass of 0.8 s loops many times while the page loads: each loop a seek, never
    # "Data went back in time", and every panel shows its data between the seeks.
    _assert_clean(live_look.look, live_look.problems, live_look.alerts, ALERTS_TAB | HIGH_FREQUENCY)
    assert set(live_look.look.panels) == set(live_look.layout["configById"])


def test_live_playback_moves_on(live_look: LayoutLook) -> None:
    # Live playback works as before in the shared build (which predates playback control):
    # the looks, 1.15 s apart, show other frames in the camera panels.
    assert len(live_look.looks) >= 2
    cameras = [
        p
        for p, c in live_look.layout["configById"].items()
        if c.get("imageMode", {}).get("imageTopic", "").startswith("/kitti/")
    ]
    assert cameras
    for panel_id in cameras:
        first, last = (look.panel(panel_id).pixels for look in live_look.looks[:2])
        moved = float(np.abs(first.astype(int) - last.astype(int)).mean())
        assert moved > 2.0, (
            f"{panel_id}: the same picture {moved:.2f} apart ({live_look.look.shot})"
        )


def _by_hand() -> dict[str, dict[str, Any]]:
    """The README's panels "by hand" on a converted drive: the viewer's own projection."""
    cam = "camera_color_left"
    preload = {"transforms": {"enablePreloading": True}}
    image = {
        "imageMode": {
            "imageTopic": f"/kitti/{cam}/image",
            "calibrationTopic": f"/kitti/{cam}/calibration",
        },
        "topics": {"/kitti/velo/points": {"visible": True, "pointSize": 2}},
        "scene": preload,
    }
    scene = {"topics": {"/kitti/velo/points": {"visible": True}, "/tf": {"visible": True}}}
    return {"Image!byhand": image, "3D!byhand": {**scene, "scene": preload}}


def test_sidecar_beside_its_recording_with_panels_by_hand(
    browser: Any, site: Site, drive: dict[str, str], bare_saturation: float, tmp_path: Path
) -> None:
    # One view for two checks: the converted recording in panels made by hand (as the
    # README says), and the sidecar opened beside it (the remote-file source merges the
    # files of a comma-separated ds.url) with the sidecar's layout.
    layout = _layout(site, drive["sidecar_layout"])
    panels = _by_hand()
    layout["configById"].update(panels)
    for panel_id in panels:
        layout["layout"] = {
            "direction": "column",
            "first": layout["layout"],
            "second": panel_id,
            "splitPercentage": 70,
        }
    site.put_layout("beside.json", layout)
    url = site.file_view([drive["converted"], drive["sidecar"]], "beside.json")
    seen = _open_layout(browser, url, layout, bare_saturation, tmp_path / "sidecar.png")
    _assert_clean(seen.look, seen.problems, seen.alerts)
    assert {p.split("!")[0] for p in layout["configById"]} == {
        "Image",
        "3D",
        "Plot",
        "RosOut",
        "RawMessages",
    }


def test_layout_image_panels_synchronize_their_annotations(
    site: Site, drive: dict[str, str]
) -> None:
    # Unsynchronized, the Image panel draws the newest annotation over the image it has
    # decoded, and live the points of one frame sit on the image of another.
    layout = json.loads((site.data / drive["fused_layout"]).read_text(encoding="utf-8"))
    images = {p: c for p, c in layout["configById"].items() if p.startswith("Image!")}
    assert any(c["imageMode"].get("annotations") for c in images.values())
    assert {p: c["imageMode"].get("synchronize") for p, c in images.items()} == dict.fromkeys(
        images, True
    )


MARK_FRAMES = 20  # 2 s at 10 Hz
MARK_W, MARK_H = 640, 160
MARK_BLOCK, MARK_STEP = 40, 60  # the white block's width, and how far it moves a frame (px)
RIM_PX = 4  # at most, the blended rim of the red point drawn on the white block
ANNOTATION_LAG_NS = 60_000_000  # each points annotation sent 60 ms after its image
PAUSES = 8  # looks at rest; the control is caught in its 60 ms lag 6 of 10 times
PLAY_MS = 700  # of playback before each pause
REST_TIMEOUT_S = 15  # for a loaded page to draw what it has after a pause
MIN_SHOWN = 10  # frames the synchronized panel draws, moving, with no image decoding


def _offsets(samples: list[dict[str, Any]]) -> dict[str, dict[str, list[int]]]:
    """Return, per panel, the frame offsets of the frames drawn with no image decoding
    ("shown") and of those drawn while one decodes ("decoding")."""
    out: dict[str, dict[str, list[int]]] = {
        p: {"shown": [], "decoding": []} for p in ("Image!synced", "Image!unsynced")
    }
    for sample in samples:
        offset = frame_offset(sample)
        if offset is not None and sample["panel"] in out:
            out[sample["panel"]]["decoding" if sample["pending"] else "shown"].append(offset)
    return out


def _mark_x(i: int) -> int:
    """The column of frame i's white block and of its red point (centre)."""
    return MARK_BLOCK + MARK_STEP * (i % 10)


def _write_marked(path: Path) -> None:
    """Frames whose image (a white block) and points annotation (a red point) sit at the
    same, frame-dependent column: drawn with the annotation of another frame, the red point
    lands beside the block. Each annotation is logged ANNOTATION_LAG_NS after its image (its
    stamp is the image's), as a busy fuse or network delivers it: a panel that draws the
    newest annotation over the newest image draws the previous frame's for that long."""
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
    from mcap_protobuf.writer import Writer

    from mcapfuse.fusion import encode_jpeg, points_annotation_bytes
    from mcapfuse.geometry import Projection
    from mcapfuse.messages import timestamp

    with path.open("wb") as f, Writer(f) as writer:
        for i in range(MARK_FRAMES):
            ns = 1_000_000_000 + i * 100_000_000
            image = np.zeros((MARK_H, MARK_W, 3), np.uint8)
            half = MARK_BLOCK // 2
            image[:, _mark_x(i) - half : _mark_x(i) + half] = 255
            jpeg = CompressedImage(
                timestamp=timestamp(ns), frame_id="cam", format="jpeg", data=encode_jpeg(image)
            )
            writer.write_message("/cam/image", jpeg, log_time=ns, publish_time=ns)
            proj = Projection(
                index=np.zeros(1, np.intp),
                front=np.zeros(1, np.intp),
                uv=np.array([[_mark_x(i), MARK_H / 2]]),
                depth_m=np.array([5.0]),
            )
            red = np.array([[0, 0, 255]], np.uint8)
            points = ImageAnnotations.FromString(
                points_annotation_bytes(ns, proj, red, thickness=12.0)
            )
            lagged = ns + ANNOTATION_LAG_NS
            writer.write_message("/cam/points", points, log_time=lagged, publish_time=lagged)


def frame_offset(sample: dict[str, Any]) -> int | None:
    """Return how many frames the drawn red point is ahead of the drawn white block (mod 10,
    the period of the marks' columns), from one render sample of render_probe.js (runs of
    red, and of white or red, on the canvas's middle row); None unless the frame drew one
    block and one point. The block's drawn width gives the image's scale."""
    if len(sample["red"]) != 1 or not sample["block"]:
        return None
    merged: list[list[int]] = []
    for run in sample["block"]:  # the point's blended rim (pink) splits the block's run
        if merged and run[0] - merged[-1][1] <= RIM_PX:
            merged[-1][1] = run[1]
        else:
            merged.append(list(run))
    blocks = sorted(merged, key=lambda run: run[1] - run[0])
    (r0, r1), (w0, w1) = sample["red"][0], blocks[-1]  # the widest run is the block
    scale = (w1 - w0 + 1) / MARK_BLOCK
    if len(blocks) > 2 or scale < 0.2:  # not the marks (a frame being drawn, the page)
        return None
    shift: float = ((r0 + r1) / 2 - (w0 + w1) / 2) / (MARK_STEP * scale)
    return round(shift) % 10


def test_frame_offset_reads_the_marks() -> None:
    # Drawn at scale 1.5: block of frame 3 at 1.5 * (220 +- 20), the point of frame 4 / 3 / 2.
    block = [round(1.5 * 200), round(1.5 * 240) - 1]
    for frame, expected in ((4, 1), (3, 0), (2, 9)):
        x = round(1.5 * _mark_x(frame))
        point = [x - 9, x + 9]
        # On its block, the point's rim splits the block's run in three.
        runs = [block, point] if frame != 3 else [[300, x - 12], point, [x + 12, 359]]
        assert frame_offset({"red": [point], "block": sorted(runs)}) == expected
    assert frame_offset({"red": [], "block": [block]}) is None


def _at_rest(page: Any) -> list[dict[str, Any]]:
    """Wait until the page draws no new frame for 0.75 s with no image decoding (at most
    REST_TIMEOUT_S); return every frame drawn so far."""
    deadline, count, still = time.monotonic() + REST_TIMEOUT_S, -1, 0
    while time.monotonic() < deadline and still < 3:
        page.wait_for_timeout(250)
        n = page.evaluate("window.__mcapfuseRenders.length")
        idle = n == count and page.evaluate("window.__mcapfuseDecoding()") == 0
        still, count = (still + 1 if idle else 0), n
    return list(page.evaluate("window.__mcapfuseRenders"))


def _last_offset(samples: list[dict[str, Any]], panel: str) -> int | None:
    drawn = [s for s in samples if s["panel"] == panel]
    return frame_offset(drawn[-1]) if drawn else None


def test_live_points_are_those_of_the_displayed_image(
    browser: Any, site: Site, tmp_path: Path
) -> None:
    # Two Image panels on one live stream at --rate 1: the layout's (synchronized) and an
    # unsynchronized control. The stream is paused (remote.py) PAUSES times at phases that
    # walk through the frame period, and once the page is at rest the frame each panel
    # drew last must show the point on its block. The control, which draws the newest
    # annotation on the newest image, shows the last frame's point for the 60 ms lag: the
    # check can fail. Every frame drawn in between is sampled too (render_probe.js) and
    # its offset counted, not judged: Lichtblick 66adecb updates the annotations at once
    # and the image when its decode resolves (ImageMode, createImageBitmap), so while the
    # stream moves it draws points of frames ahead of the image, synchronized or not.
    path = site.data / "marked.mcap"
    _write_marked(path)
    synced = _image_panel("marked", "/cam/image", annotations=["/cam/points"])
    unsynced = {**synced, "imageMode": {**synced["imageMode"], "synchronize": False}}
    layout = {
        "configById": {"Image!synced": synced, "Image!unsynced": unsynced},
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1.0},
        "layout": {"direction": "column", "first": "Image!synced", "second": "Image!unsynced"},
    }
    site.put_layout("marked.json", layout)
    rest: dict[str, list[int | None]] = {"Image!synced": [], "Image!unsynced": []}
    with (
        _serving(path) as ws,
        remote(ws) as control,
        open_page(
            browser,
            site.live_view(ws, "marked.json"),
            viewport=(900, 700),
            init_script=RENDER_PROBE,
        ) as (page, errors),
    ):
        for k in range(PAUSES):
            if k:
                control.play()
            page.wait_for_timeout(PLAY_MS + 37 * k)  # 37 ms: the pauses walk the period
            control.pause()
            samples = _at_rest(page)
            for panel, offsets in rest.items():
                offsets.append(_last_offset(samples, panel))
        page.screenshot(path=str(tmp_path / "marked.png"))
    moving = _offsets(samples)
    where = f"(screenshot {tmp_path / 'marked.png'}; at rest {rest}; moving {moving})"
    assert errors == [], where
    # None: the panel drew no point, as the synchronized one does after the loop's seek
    # to the start until the first frame's annotation (60 ms late) has come.
    assert set(rest["Image!synced"]) <= {0, None}, f"a point beside its image {where}"
    assert rest["Image!synced"].count(0) >= PAUSES - 2, f"too few points drawn {where}"
    assert 9 in rest["Image!unsynced"], f"the control never drew the last point {where}"
    # Moving, every frame drawn is counted: most frames of the synchronized panel are right.
    assert len(moving["Image!synced"]["shown"]) >= MIN_SHOWN, f"too few frames drawn {where}"


STEP_FRAMES = 10  # 1 s at 10 Hz: coverage 0 for the first half, 100 for the second
LOOP_RATE = 2.0  # a pass of 0.5 s
LOOP_TIMEOUT_S = 60.0  # for a loaded page to draw two passes (looked at until it has)
MIN_RUN_GAP_PX = 3  # two runs of line pixels in a column this far apart are two lines
BACK_LINE_COLUMNS = 0.05  # the share of the chart's columns a line back in time would cross


def _write_step(path: Path) -> None:
    """A metrics channel whose coverage is 0 for the first half of the frames and 100 for
    the second: one pass plots as a step up, and a line from its end back to its start is
    a diagonal across the chart, where the step has one line per column."""
    from mcap_protobuf.writer import Writer

    from mcapfuse.messages import FusionMetrics, timestamp

    with path.open("wb") as f, Writer(f) as writer:
        for i in range(STEP_FRAMES):
            ns = 1_000_000_000 + i * 100_000_000
            coverage = 0.0 if i < STEP_FRAMES // 2 else 100.0
            metrics = FusionMetrics(timestamp=timestamp(ns), frame_index=i, coverage_pct=coverage)
            writer.write_message("/fusion/cam/metrics", metrics, log_time=ns, publish_time=ns)


def two_line_columns(pixels: np.ndarray[Any, np.dtype[np.uint8]]) -> int:
    """Return how many columns of a Plot panel's picture cross the plotted line twice: hold
    coloured pixels (panels.coloured_columns' test) in runs at least MIN_RUN_GAP_PX apart.
    A line whose time never goes back crosses each column once (in one run, however
    steep); a line drawn back from a pass's end to its start crosses again."""
    p = pixels.astype(int)
    coloured = (p.max(axis=2) - p.min(axis=2)) > 40
    count = 0
    for column in coloured.T:
        rows = np.flatnonzero(column)
        if rows.size and int(np.diff(rows).max(initial=0)) >= MIN_RUN_GAP_PX:
            count += 1
    return count


def high_runs(pixels: np.ndarray[Any, np.dtype[np.uint8]]) -> int:
    """Return how many separate runs of columns hold coloured pixels in the top fifth of
    the picture: the passes of the step drawn (at 100 of a -10..110 axis)."""
    p = pixels[: pixels.shape[0] // 5].astype(int)
    columns = ((p.max(axis=2) - p.min(axis=2)) > 40).any(axis=0).astype(np.int8)
    return int(np.count_nonzero(np.diff(columns, prepend=0) == 1))


def test_two_line_columns_counts_a_second_line() -> None:
    # A step (one run per column, the riser one tall run) and the same step with a
    # diagonal drawn back across it, in red on grey.
    step = np.full((100, 200, 3), 128, np.uint8)
    step[80:82, :100] = (0, 0, 255)
    step[10:82, 99:101] = (0, 0, 255)
    step[10:12, 100:] = (0, 0, 255)
    assert two_line_columns(step) == 0
    back = step.copy()
    for x in range(200):
        y = 81 - round(71 * x / 199)
        back[y : y + 2, x] = (0, 0, 255)
    # The diagonal meets the step near both ends (a run there, not two).
    assert 150 < two_line_columns(back) < 200
    assert high_runs(step) == 1
    assert high_runs(np.concatenate([step, step], axis=1)) == 2


def test_live_loop_plots_draw_no_line_back(browser: Any, site: Site, tmp_path: Path) -> None:
    # `serve --loop` on a step of coverage, several passes into the page: each pass's line
    # must go on to the right, not draw back from the end of the drive to its start.
    path = site.data / "step.mcap"
    _write_step(path)
    plot = {
        "paths": [
            {
                "value": "/fusion/cam/metrics.coverage_pct",
                "enabled": True,
                "timestampMethod": "receiveTime",
                "label": "cam",
            }
        ],
        "showLegend": False,
        "showXAxisLabels": True,
        "showYAxisLabels": True,
        "xAxisVal": "timestamp",
        "minYValue": -10.0,
        "maxYValue": 110.0,
    }
    layout = {
        "configById": {"Plot!step": plot},
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1.0},
        "layout": "Plot!step",
    }
    site.put_layout("step.json", layout)
    options = ServeOptions(port=free_port(), loop=True, rate=LOOP_RATE)
    limit = BACK_LINE_COLUMNS * (900 - 70)  # the chart's width, about
    with (
        _serving(path, options) as ws,
        open_page(browser, site.live_view(ws, "step.json"), viewport=(900, 500)) as (page, errors),
    ):
        # Look until the chart shows two passes (or a line back): a loaded page draws late.
        deadline = time.monotonic() + LOOP_TIMEOUT_S
        for k in itertools.count():
            look = take_look(page, errors, tmp_path / f"step{k}.png")
            # The chart: right of the y axis's labels, above the x axis's (the plot's margins).
            chart = look.panel("Plot!step").pixels[10:-40, 60:-10]
            crossed, passes = two_line_columns(chart), high_runs(chart)
            if passes >= 2 or crossed > limit or time.monotonic() > deadline:
                break
            page.wait_for_timeout(500)
    where = f"(screenshot {look.shot})"
    assert look.page_errors == [], where
    assert crossed <= BACK_LINE_COLUMNS * chart.shape[1], f"{crossed} columns cross twice {where}"
    assert passes >= 2, f"fewer than two passes drawn {where}"
    assert coloured_columns(chart) > chart.shape[1] // 2, f"no line drawn {where}"
