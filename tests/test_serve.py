"""`mcapfuse serve` and the live sink: both subprotocols, schemas, time order, errors.

Every server listens on a free loopback port; every await has a timeout; servers run in
threads that the tests stop and join.
"""

from __future__ import annotations

import asyncio
import base64
import itertools
import json
import os
import random
import signal
import socket
import struct
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
import websockets
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.Log_pb2 import Log
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import make_reader
from mcap.records import Schema
from websockets.exceptions import InvalidStatus
from websockets.typing import Subprotocol

from mcapfuse.errors import RecordingError, UsageError
from mcapfuse.live import SUBPROTOCOLS, LiveServer, LiveSink, PlaybackSummary, ServeOptions, serve
from mcapfuse.messages import AnomalyScore, FusionMetrics
from mcapfuse.recording.build import timestamp
from mcapfuse.recording.sink import Tee
from mcapfuse.recording.writer import McapOutput

T0 = 1_317_000_000_000_000_000  # 2011-09-26, in ns
STEP = 50_000_000  # 20 Hz
FRAMES = 6
TIMEOUT = 5.0
# (backend, subprotocol the client offers): auto takes both names, sdk only its own.
CASES = [("auto", "foxglove.sdk.v1"), ("auto", "foxglove.websocket.v1"), ("sdk", "foxglove.sdk.v1")]
JSON_SCHEMA = b'{"type": "object", "properties": {"frame": {"type": "integer"}}}'


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def recording(tmp_path: Path) -> Path:
    """Six frames of metrics, overlay images and events, and a JSON channel, 50 ms apart."""
    path = tmp_path / "rec.mcap"
    schema = Schema(id=1, name="frame_counter", encoding="jsonschema", data=JSON_SCHEMA)
    with McapOutput(path) as out:
        for i in range(FRAMES):
            t = T0 + i * STEP
            stamp = timestamp(t)
            out.write(
                "/fusion/cam/metrics",
                FusionMetrics(timestamp=stamp, frame_index=i, coverage_pct=10.0 + i),
                t,
            )
            out.write(
                "/fusion/cam/overlay",
                CompressedImage(timestamp=stamp, format="jpeg", data=bytes([i]) * 1000),
                t,
            )
            if i % 2:
                out.write(
                    "/fusion/events", Log(timestamp=stamp, level=Log.WARNING, message=f"f{i}"), t
                )
            out.write_raw("/counter", "json", schema, json.dumps({"frame": i}).encode(), t, t)
    return path


@dataclass
class Session:
    """What a client saw: serverInfo(s), channels by id, (topic, time, decoded), times."""

    subprotocol: str | None
    infos: list[dict[str, Any]] = field(default_factory=list)
    channels: dict[int, dict[str, Any]] = field(default_factory=dict)
    messages: list[tuple[str, int, Any]] = field(default_factory=list)
    times: list[int] = field(default_factory=list)
    order: list[tuple[str, int]] = field(default_factory=list)  # ("time" | "data", ns)


def _decoder(channel: dict[str, Any]) -> Callable[[bytes], Any]:
    """Build a decoder from what the advertisement carries, as a Foxglove client does."""
    if channel["encoding"] == "json":
        assert channel["schemaEncoding"] == "jsonschema"
        assert channel["schema"].encode() == JSON_SCHEMA  # text schemas travel as text
        return json.loads
    assert channel["encoding"] == "protobuf" and channel["schemaEncoding"] == "protobuf"
    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel["schema"]))
    pool = descriptor_pool.DescriptorPool()
    for file in fds.file:
        pool.Add(file)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(channel["schemaName"]))
    return lambda data: cls.FromString(data)


async def _client(
    url: str,
    subprotocol: str,
    *,
    want: int,
    topics: set[str] | None = None,
    on_message: Callable[[Session], None] | None = None,
    settle_s: float = 0.0,
) -> Session:
    """Connect, subscribe to every channel (or `topics`), and read until `want` messages."""
    async with websockets.connect(
        url, subprotocols=[Subprotocol(subprotocol)], open_timeout=TIMEOUT, close_timeout=1
    ) as ws:
        session = Session(ws.subprotocol)
        subs: dict[int, int] = {}
        decoders: dict[int, Callable[[bytes], Any]] = {}
        deadline = time.monotonic() + TIMEOUT
        while len(session.messages) < want:
            left = deadline - time.monotonic()
            raw = await asyncio.wait_for(ws.recv(), max(left, 0.01))
            if isinstance(raw, str):
                msg = json.loads(raw)
                if msg["op"] == "serverInfo":
                    session.infos.append(msg)
                elif msg["op"] == "advertise":
                    new = []
                    for ch in msg["channels"]:
                        session.channels[ch["id"]] = ch
                        if topics is None or ch["topic"] in topics:
                            sub_id = len(subs) + 100
                            subs[sub_id] = ch["id"]
                            decoders[ch["id"]] = _decoder(ch)
                            new.append({"id": sub_id, "channelId": ch["id"]})
                    if new:
                        await asyncio.sleep(settle_s)
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
                continue
            if raw[0] == 0x02:
                (t,) = struct.unpack_from("<Q", raw, 1)
                session.times.append(t)
                session.order.append(("time", t))
            elif raw[0] == 0x05:  # PlaybackState: opcode, status u8, time u64, ...
                (t,) = struct.unpack_from("<Q", raw, 2)
                session.order.append(("state", t))
            else:
                assert raw[0] == 0x01
                sub_id, t = struct.unpack_from("<IQ", raw, 1)
                channel_id = subs[sub_id]
                topic = session.channels[channel_id]["topic"]
                session.messages.append((topic, t, decoders[channel_id](raw[13:])))
                session.order.append(("data", t))
                if on_message is not None:
                    on_message(session)
        return session


@dataclass
class Running:
    url: str
    stop: threading.Event
    thread: threading.Thread
    result: list[PlaybackSummary | BaseException]


def _start_serve(path: Path, **kwargs: Any) -> Running:
    ready = threading.Event()
    urls: list[str] = []
    result: list[PlaybackSummary | BaseException] = []
    stop = threading.Event()

    def on_ready(live: LiveServer) -> None:
        urls.append(live.url)
        ready.set()

    def run() -> None:
        try:
            options = ServeOptions(port=free_port(), **kwargs)
            result.append(serve(path, options, stop=stop, on_ready=on_ready))
        except BaseException as err:
            result.append(err)
            ready.set()

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    assert ready.wait(TIMEOUT), "serve did not start"
    if result:
        raise AssertionError(f"serve failed: {result[0]!r}")
    return Running(urls[0], stop, thread, result)


@pytest.fixture
def served(recording: Path) -> Iterator[Callable[..., Running]]:
    running: list[Running] = []

    def start(**kwargs: Any) -> Running:
        r = _start_serve(recording, **kwargs)
        running.append(r)
        return r

    yield start
    for r in running:
        r.stop.set()
        r.thread.join(TIMEOUT)
        assert not r.thread.is_alive(), "serve did not stop"


@pytest.mark.parametrize(("backend", "subprotocol"), CASES)
def test_serve_plays_every_channel_with_its_schema_in_time_order(
    served: Callable[..., Running], backend: str, subprotocol: str
) -> None:
    run = served(protocol=backend, rate=2.0, settle_s=0.2)
    n = FRAMES * 3 + FRAMES // 2
    started = time.monotonic()
    session = asyncio.run(_client(run.url, subprotocol, want=n))
    elapsed = time.monotonic() - started
    assert session.subprotocol == subprotocol
    assert session.infos[0]["op"] == "serverInfo" and "time" in session.infos[0]["capabilities"]
    advertised = {
        ch["topic"]: (ch["schemaName"], ch["encoding"]) for ch in session.channels.values()
    }
    assert advertised == {
        "/fusion/cam/metrics": ("mcapfuse.FusionMetrics", "protobuf"),
        "/fusion/cam/overlay": ("foxglove.CompressedImage", "protobuf"),
        "/fusion/events": ("foxglove.Log", "protobuf"),
        "/counter": ("frame_counter", "json"),
    }
    times = [t for _, t, _ in session.messages]
    assert times == sorted(times) and times[0] == T0 and times[-1] == T0 + (FRAMES - 1) * STEP
    metrics = [m for topic, _, m in session.messages if topic == "/fusion/cam/metrics"]
    assert [m.frame_index for m in metrics] == list(range(FRAMES))
    assert [m.coverage_pct for m in metrics] == [10.0 + i for i in range(FRAMES)]
    counters = [m for topic, _, m in session.messages if topic == "/counter"]
    assert counters == [{"frame": i} for i in range(FRAMES)]
    events = [m.message for topic, _, m in session.messages if topic == "/fusion/events"]
    assert events == ["f1", "f3", "f5"]
    # Server time says where playback is. Ours sends it in line with the data, so each message
    # comes after the time of its instant; the SDK sends time on its control queue, apart.
    assert session.times == sorted(session.times)
    assert set(session.times) <= set(times)
    now = None
    for kind, t in session.order:
        if kind == "time":
            now = t
        elif backend == "auto":
            assert now == t
    if backend == "auto":
        assert set(session.times) == set(times)
    # Recorded speed scaled by the rate: never faster (a lower bound only; machines are noisy).
    assert elapsed >= (FRAMES - 1) * STEP / 1e9 / 2.0


def test_sdk_server_refuses_the_older_subprotocol(served: Callable[..., Running]) -> None:
    """foxglove-sdk 0.30 answers foxglove.websocket.v1 with HTTP 400: why `auto` exists."""
    run = served(protocol="sdk")

    async def connect() -> None:
        async with websockets.connect(
            run.url,
            subprotocols=[Subprotocol("foxglove.websocket.v1")],
            open_timeout=TIMEOUT,
        ):
            pass

    with pytest.raises(InvalidStatus) as err:
        asyncio.run(connect())
    assert err.value.response.status_code == 400


def test_auto_prefers_the_sdk_name_when_a_client_offers_both(
    served: Callable[..., Running],
) -> None:
    run = served(rate=10.0)

    async def connect() -> str | None:
        offered = [Subprotocol("foxglove.websocket.v1"), Subprotocol("foxglove.sdk.v1")]
        async with websockets.connect(
            run.url, subprotocols=offered, open_timeout=TIMEOUT, close_timeout=1
        ) as ws:
            return ws.subprotocol

    assert asyncio.run(connect()) == SUBPROTOCOLS[0] == "foxglove.sdk.v1"


def _viewer_clock(session: Session) -> tuple[list[int | None], list[int]]:
    """Replay what Foxglove and Lichtblick do with server time: (each message's stamp, seeks).

    Their WebSocket player stamps a message with the last server time received, not with
    its own log time, and takes a time earlier than the last as a seek.
    """
    clock: int | None = None
    stamps: list[int | None] = []
    seeks = []
    for kind, t in session.order:
        if kind == "data":
            stamps.append(clock)
        elif clock is not None and t < clock:
            seeks.append(t)
            clock = t
        else:
            clock = t
    return stamps, seeks


def test_loop_replays_in_one_session_each_pass_a_seek(served: Callable[..., Running]) -> None:
    run = served(rate=20.0, loop=True, settle_s=0.05)
    topics = {"/fusion/cam/metrics"}
    session = asyncio.run(_client(run.url, "foxglove.websocket.v1", want=2 * FRAMES, topics=topics))
    frames = [m.frame_index for _, _, m in session.messages]
    assert frames == list(range(FRAMES)) * 2
    # One serverInfo: a new session would make the viewer rebuild its panels and drop its
    # clock, so that the second pass "went back in time".
    assert len(session.infos) == 1
    stamps, seeks = _viewer_clock(session)
    assert stamps == [t for _, t, _ in session.messages]  # the viewer's stamp is the log time
    assert seeks == [T0]  # the second pass starts with a seek to the start


def test_a_client_that_connects_after_the_end_gets_a_new_pass(
    served: Callable[..., Running],
) -> None:
    run = served(rate=20.0, settle_s=0.05)
    topics = {"/fusion/cam/metrics"}
    first = asyncio.run(_client(run.url, "foxglove.sdk.v1", want=FRAMES, topics=topics))
    second = asyncio.run(_client(run.url, "foxglove.websocket.v1", want=FRAMES, topics=topics))
    for session in (first, second):
        assert [m.frame_index for _, _, m in session.messages] == list(range(FRAMES))
        assert len(session.infos) == 1
        assert _viewer_clock(session) == ([t for _, t, _ in session.messages], [])


def test_live_server_streams_while_the_producer_runs() -> None:
    """A fuse-like producer publishes; the client gets messages before the producer ends."""
    received = threading.Event()
    produced_before: list[int] = []
    with LiveServer(port=free_port()) as live:
        sent = 0

        def producer() -> None:
            nonlocal sent
            for i in range(1000):
                msg = FusionMetrics(timestamp=timestamp(T0 + i * STEP), frame_index=i)
                live.publish_protobuf("/fusion/cam/metrics", msg, T0 + i * STEP)
                live.publish(
                    "/raw",
                    "frame_counter",
                    "jsonschema",
                    JSON_SCHEMA,
                    "json",
                    json.dumps({"frame": i}).encode(),
                    T0 + i * STEP,
                )
                sent = i + 1
                if received.wait(0.02):
                    return

        def on_message(session: Session) -> None:
            if len(session.messages) >= 6:
                produced_before.append(sent)
                received.set()

        thread = threading.Thread(target=producer, daemon=True)
        thread.start()
        session = asyncio.run(_client(live.url, "foxglove.sdk.v1", want=6, on_message=on_message))
        thread.join(TIMEOUT)
        assert not thread.is_alive()
    assert produced_before and produced_before[0] < 1000  # streamed, not after the end
    metrics = [m.frame_index for t, _, m in session.messages if t == "/fusion/cam/metrics"]
    assert metrics == sorted(metrics) and metrics
    raw = [m["frame"] for t, _, m in session.messages if t == "/raw"]
    assert raw == sorted(raw) and raw


def test_live_tee_writes_the_file_and_streams_a_declared_burst(tmp_path: Path) -> None:
    """Declared up front, a channel written in one burst (the anomaly scores) loses nothing."""
    path = tmp_path / "out.mcap"
    schema = Schema(id=1, name="frame_counter", encoding="jsonschema", data=JSON_SCHEMA)
    with LiveServer(port=free_port()) as live:
        live.declare_protobuf("/fusion/cam/anomaly", AnomalyScore)

        def producer() -> None:
            assert live.wait_for_client(0, TIMEOUT)
            with McapOutput(path) as out:
                tee = Tee(out, LiveSink(live))
                for i in range(FRAMES):
                    tee.write(
                        "/fusion/cam/anomaly", AnomalyScore(frame_index=i, score=i / 10), T0 + i
                    )
                tee.write_raw("/counter", "json", schema, b'{"frame": 0}', T0 + FRAMES, T0)

        thread = threading.Thread(target=producer, daemon=True)
        thread.start()
        session = asyncio.run(
            _client(live.url, "foxglove.websocket.v1", want=FRAMES, topics={"/fusion/cam/anomaly"})
        )
        thread.join(TIMEOUT)
        assert not thread.is_alive()
    assert [m.frame_index for _, _, m in session.messages] == list(range(FRAMES))
    with path.open("rb") as f:
        written = [(c.topic, m.log_time) for _, c, m in make_reader(f).iter_messages()]
    assert len(written) == FRAMES + 1


def test_live_server_never_blocks_the_producer() -> None:
    """No subscriber: dropped at once. A client that stops reading: its oldest are dropped."""
    big = CompressedImage(format="jpeg", data=os.urandom(200_000))
    with LiveServer(port=free_port(), backlog_bytes=2_000_000) as live:
        for i in range(500):  # 100 MB with nobody listening
            live.publish_protobuf("/fusion/cam/overlay", big, T0 + i)

        async def stalled_client() -> None:
            async with websockets.connect(
                live.url,
                subprotocols=[Subprotocol("foxglove.sdk.v1")],
                open_timeout=TIMEOUT,
                close_timeout=0.5,  # it reads nothing, so it never sees the server's close
                max_size=None,
            ) as ws:
                await asyncio.wait_for(ws.recv(), TIMEOUT)  # serverInfo
                ad = json.loads(await asyncio.wait_for(ws.recv(), TIMEOUT))
                sub = [{"id": 1, "channelId": ad["channels"][0]["id"]}]
                await ws.send(json.dumps({"op": "subscribe", "subscriptions": sub}))
                assert await asyncio.to_thread(live.wait_for_client, 0, TIMEOUT)  # subscribed
                started = time.monotonic()
                for i in range(500):  # 100 MB to a client that reads nothing
                    live.publish_protobuf("/fusion/cam/overlay", big, T0 + i)
                assert time.monotonic() - started < TIMEOUT
                deadline = time.monotonic() + TIMEOUT
                while live.dropped == 0 and time.monotonic() < deadline:
                    await asyncio.sleep(0.05)

        asyncio.run(stalled_client())
        assert live.dropped > 0


def test_a_client_behind_keeps_the_time_of_every_message_it_gets() -> None:
    """Over budget, the oldest data go, and a time only where another time follows it:
    every message the client gets is stamped (the last time before it, as a viewer does)
    with the time pushed before it, by hand over a random run of pushes and sends."""
    from mcapfuse.live import protocol
    from mcapfuse.live.backend import _Client

    rng = random.Random(7)
    client = _Client(ws=None, backlog_bytes=2_000)
    sent_after: dict[bytes, int] = {}  # each data message -> the time pushed before it
    got: list[str | bytes] = []  # what the connection sent, in order
    now = 0
    for k in range(3_000):
        if rng.random() < 0.4:
            now += 1
            client.push(protocol.time_message(now), droppable=True)
        else:
            data = k.to_bytes(4, "little") * rng.randint(10, 60)
            sent_after[data] = now
            client.push(data, droppable=True)
        if rng.random() < 0.05:  # the connection sends a few (a slow reader)
            for _ in range(min(rng.randint(1, 8), len(client.queue))):
                got.append(client.queue.popleft()[1])
    got += [message for _, message in client.queue]
    assert client.dropped > 100
    clock, stamped = 0, []
    for message in got:
        assert isinstance(message, bytes)
        if protocol.is_time(message):
            clock = int.from_bytes(message[1:], "little")
        else:
            stamped.append((clock, sent_after[message]))
    assert len(stamped) > 50
    assert [viewer for viewer, _ in stamped] == [pushed for _, pushed in stamped]


def test_port_in_use_is_a_clear_error(recording: Path) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        for protocol in ("auto", "sdk"):
            with pytest.raises(UsageError, match=f"127.0.0.1:{port}: the port is in use.*--port"):
                serve(recording, ServeOptions(port=port, protocol=protocol))
            with pytest.raises(UsageError, match="cannot listen"):
                LiveServer(port=port, protocol=protocol).start()


def test_missing_and_non_mcap_files_are_clear_errors(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="does not exist"):
        serve(tmp_path / "missing.mcap", ServeOptions(port=free_port()))
    (tmp_path / "notes.mcap").write_text("hello", encoding="utf-8")
    with pytest.raises(RecordingError, match="not an MCAP file"):
        serve(tmp_path / "notes.mcap", ServeOptions(port=free_port()))
    with pytest.raises(UsageError, match="rate"):
        serve(tmp_path / "notes.mcap", ServeOptions(rate=0))
    with pytest.raises(UsageError, match="unknown protocol"):
        LiveServer(protocol="v2")


def test_ctrl_c_stops_cleanly(recording: Path) -> None:
    """SIGINT while serving (here, waiting for a client): serve returns, the port is free."""
    port = free_port()
    timer: list[threading.Timer] = []

    def interrupt_soon(live: LiveServer) -> None:
        timer.append(threading.Timer(0.3, os.kill, (os.getpid(), signal.SIGINT)))
        timer[0].start()

    # Python's own handler, whatever this process inherited: a runner started in the
    # background of a non-interactive shell ignores SIGINT, and serve would wait forever.
    inherited = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        summary = serve(recording, ServeOptions(port=port), on_ready=interrupt_soon)
    finally:
        signal.signal(signal.SIGINT, inherited)
    timer[0].join(TIMEOUT)
    assert summary.passes == 0 and summary.messages == 0 and summary.channels == 4
    with socket.socket() as s:
        s.bind(("127.0.0.1", port))  # released


def test_fuse_live_streams_the_fused_channels_and_writes_the_whole_file(
    small_raw_drive: Path, tmp_path: Path
) -> None:
    """fuse --live: fused messages (serialised in the workers) reach a client; the file
    still holds every input message (copied message by message when live)."""
    from mcapfuse.convert import convert
    from mcapfuse.fuse import FuseOptions, fuse

    src, out = tmp_path / "in.mcap", tmp_path / "out.mcap"
    convert(small_raw_drive, src)
    topic = "/fusion/camera_color_left/overlay"
    with LiveServer(port=free_port()) as live:
        live.declare_protobuf(topic, CompressedImage)  # as fuse does, before its first frame
        result: list[BaseException | None] = []

        def producer() -> None:
            try:
                assert live.wait_for_client(0, TIMEOUT)
                fuse(src, out, FuseOptions(workers=1), sink=LiveSink(live))
                result.append(None)
            except BaseException as err:
                result.append(err)

        thread = threading.Thread(target=producer, daemon=True)
        thread.start()
        session = asyncio.run(_client(live.url, "foxglove.sdk.v1", want=4, topics={topic}))
        thread.join(TIMEOUT)
        assert result == [None]
    images = [m for t, _, m in session.messages if t == topic]
    assert len(images) == 4 and all(
        m.format == "jpeg" and m.data[:2] == b"\xff\xd8" for m in images
    )
    with src.open("rb") as f:
        want = Counter((c.topic, m.data) for _, c, m in make_reader(f).iter_messages())
    with out.open("rb") as f:
        got = Counter(
            (c.topic, m.data)
            for _, c, m in make_reader(f).iter_messages()
            if not c.topic.startswith("/fusion/")
        )
    assert got == want


# -- playback control: a client of our own, from foxglove-sdk's message definitions -------
# PlaybackControlRequest (client, binary): 0x03, command u8 (0 play, 1 pause), speed f32,
# had seek u8, seek time u64, request id length u32 + UTF-8. PlaybackState (server,
# binary): 0x05, status u8 (0 playing, 1 paused, 2 buffering, 3 ended), time u64, speed
# f32, did seek u8, request id length u32 + UTF-8. Little-endian throughout.
PLAY, PAUSE = 0, 1
PLAYING, PAUSED, ENDED = 0, 1, 3


def _request(command: int, speed: float, request_id: str, seek_ns: int | None = None) -> bytes:
    rid = request_id.encode()
    return (
        bytes([0x03, command])
        + struct.pack("<f", speed)
        + bytes([seek_ns is not None])
        + struct.pack("<Q", seek_ns or 0)
        + struct.pack("<I", len(rid))
        + rid
    )


@dataclass
class Frame:
    """One message a controlling client received, as it came."""

    kind: str  # "data", "time", "state"
    time_ns: int
    wall_s: float
    topic: str = ""
    data: bytes = b""
    status: int = -1
    speed: float = 0.0
    did_seek: bool = False
    request_id: str = ""


class Controller:
    """A client that subscribes to every channel, records what comes, and sends requests."""

    def __init__(self, ws: Any) -> None:
        self.ws, self.frames, self.info = ws, list[Frame](), dict[str, Any]()
        self.topics: dict[int, str] = {}  # subscription id -> topic

    async def read(self) -> None:
        async for raw in self.ws:
            now = time.monotonic()
            if isinstance(raw, str):
                msg = json.loads(raw)
                if msg["op"] == "serverInfo":
                    self.info = msg
                elif msg["op"] == "advertise":
                    subs = []
                    for ch in msg["channels"]:
                        self.topics[len(self.topics) + 1] = ch["topic"]
                        subs.append({"id": len(self.topics), "channelId": ch["id"]})
                    await self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            elif raw[0] == 0x01:
                sub, t = struct.unpack_from("<IQ", raw, 1)
                self.frames.append(Frame("data", t, now, self.topics[sub], bytes(raw[13:])))
            elif raw[0] == 0x02:
                self.frames.append(Frame("time", struct.unpack_from("<Q", raw, 1)[0], now))
            elif raw[0] == 0x05:
                status, t, speed, seek, n = struct.unpack_from("<BQfBI", raw, 1)
                rid = bytes(raw[19 : 19 + n]).decode()
                self.frames.append(Frame("state", t, now, "", b"", status, speed, bool(seek), rid))

    async def until(self, test: Callable[[], bool], what: str, timeout: float = 20.0) -> None:
        deadline = time.monotonic() + timeout
        while not test():
            assert time.monotonic() < deadline, f"timed out waiting for {what}"
            await asyncio.sleep(0.02)

    async def ask(self, command: int, speed: float, rid: str, seek_ns: int | None = None) -> int:
        """Send a request; wait for its answer; return the answer's index in frames."""
        await self.ws.send(_request(command, speed, rid, seek_ns))
        await self.until(lambda: any(f.request_id == rid for f in self.frames), f"answer {rid}")
        return next(i for i, f in enumerate(self.frames) if f.request_id == rid)

    async def keep_only(self, topic: str) -> None:
        """Unsubscribe from every other topic (so that the client, not the server, is no
        bottleneck: a loaded machine reads 36 MB/s of clouds and images slower than 2x)."""
        ids = [sub for sub, t in self.topics.items() if t != topic]
        await self.ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": ids}))


def _scan_state(path: Path, t_ns: int) -> dict[str, bytes]:
    """The state in force just before `t_ns`, by a plain scan: per child frame the latest
    /tf message, and the latest image, cloud and calibration (topic -> data)."""
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms

    latest: dict[str, bytes] = {}
    by_child: dict[str, bytes] = {}
    with path.open("rb") as f:
        for _, channel, message in make_reader(f).iter_messages(log_time_order=True):
            if message.log_time >= t_ns:
                break
            if channel.topic == "/tf":
                for tf in FrameTransforms.FromString(message.data).transforms:
                    by_child[tf.child_frame_id] = bytes(message.data)
            else:
                latest[channel.topic] = bytes(message.data)
    (tf_data,) = set(by_child.values())  # one /tf message sets every frame of a KITTI drive
    return {**latest, "/tf": tf_data}


def _rate(frames: list[Frame]) -> float:
    """Recording seconds per wall second over these data messages."""
    return (frames[-1].time_ns - frames[0].time_ns) / (frames[-1].wall_s - frames[0].wall_s) / 1e9


@pytest.mark.parametrize(("backend", "subprotocol"), CASES)
def test_playback_control_pauses_seeks_and_changes_speed(
    clean_0052: Path, backend: str, subprotocol: str
) -> None:
    with clean_0052.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    stats = summary.statistics
    start, end = stats.message_start_time, stats.message_end_time
    middle = start + 2_050_000_000  # between frames 20 (2.0 s) and 21 (2.1 s)
    run = _start_serve(clean_0052, rate=1.0, settle_s=0.1, protocol=backend)
    try:
        asyncio.run(_control_session(run.url, subprotocol, clean_0052, start, end, middle))
    finally:
        run.stop.set()
        run.thread.join(TIMEOUT)
    assert not run.thread.is_alive()


async def _control_session(
    url: str, subprotocol: str, path: Path, start: int, end: int, middle: int
) -> None:
    async with websockets.connect(
        url, subprotocols=[Subprotocol(subprotocol)], open_timeout=TIMEOUT, max_size=None
    ) as ws:
        c = Controller(ws)
        reader = asyncio.create_task(c.read())
        try:
            await c.until(lambda: sum(f.kind == "data" for f in c.frames) >= 12, "data")
            info = c.info
            assert "playbackControl" in info["capabilities"] and "time" in info["capabilities"]
            assert info["dataStartTime"] == {"sec": start // 10**9, "nsec": start % 10**9}
            assert info["dataEndTime"] == {"sec": end // 10**9, "nsec": end % 10**9}

            # Pause: the answer, then nothing but state.
            i = await c.ask(PAUSE, 1.0, "pause-1")
            paused = c.frames[i]
            assert (paused.status, paused.did_seek) == (PAUSED, False)
            await asyncio.sleep(0.8)
            assert [f.kind for f in c.frames[i + 1 :]] == []
            assert max(f.time_ns for f in c.frames[:i] if f.kind == "data") <= paused.time_ns

            # Seek to the middle, paused: the state in force there, stamped there, first.
            i = await c.ask(PAUSE, 1.0, "seek-1", middle)
            sought = c.frames[i]
            assert (sought.status, sought.time_ns, sought.did_seek) == (PAUSED, middle, True)
            want = _scan_state(path, middle)
            await c.until(lambda: len(c.frames) >= i + 2 + len(want), "the state")
            await asyncio.sleep(0.8)
            after = c.frames[i + 1 :]
            assert (after[0].kind, after[0].time_ns) == ("time", middle)
            state = after[1:]
            assert all(f.kind == "data" and f.time_ns == middle for f in state)
            assert {f.topic: f.data for f in state} == want and len(state) == len(want)

            # Play at speed 2: messages from the middle on, twice as fast as at speed 1.
            await c.keep_only("/tf")
            rates = {}
            for speed, seek in ((2.0, None), (1.0, middle)):
                i = await c.ask(PLAY, speed, f"play-{speed}", seek)
                assert (c.frames[i].status, c.frames[i].speed) == (PLAYING, speed)
                await c.until(lambda: c.frames[-1].status == ENDED, "the end", timeout=30)
                ended = c.frames[-1]
                assert (ended.request_id, ended.did_seek, ended.time_ns) == ("", False, end)
                played = [f for f in c.frames[i + 1 : -1] if f.kind == "data"]
                assert {f.topic for f in played} == {"/tf"}
                times = [f.time_ns for f in played]
                assert times == sorted(times) and times[-1] == end
                assert times[0] == (middle if seek else start + 2_100_000_000)
                assert len(times) == 19 + bool(seek)  # frames 21-39, and 20 re-sent as state
                rates[speed] = _rate(played[3:])  # past the state and a start's catching up
            # Loose: the two rates' ratio, over 0.8 and 1.6 wall seconds.
            assert 1.5 < rates[2.0] / rates[1.0] < 2.7, rates
        finally:
            reader.cancel()


def test_loop_tells_a_controlling_client_each_restart_is_a_seek(recording: Path) -> None:
    """With --loop, a client that controls playback gets a PlaybackState with did-seek
    set before each pass's first time: it clears its plots instead of drawing a line back."""
    run = _start_serve(recording, rate=20.0, loop=True, settle_s=0.05)

    async def session() -> list[Frame]:
        async with websockets.connect(
            run.url, subprotocols=[Subprotocol("foxglove.sdk.v1")], open_timeout=TIMEOUT
        ) as ws:
            c = Controller(ws)
            reader = asyncio.create_task(c.read())
            try:
                await c.until(lambda: bool(c.topics), "advertise")
                await c.ask(PLAY, 20.0, "play")
                await c.until(lambda: sum(f.did_seek for f in c.frames) >= 3, "three loops")
            finally:
                reader.cancel()
            return c.frames

    try:
        frames = asyncio.run(session())
    finally:
        run.stop.set()
        run.thread.join(TIMEOUT)
    # Every jump back in time comes right after a did-seek state at the start.
    last = None
    for prev, f in itertools.pairwise(frames):
        if f.kind == "time":
            if last is not None and f.time_ns < last:
                assert (prev.kind, prev.did_seek, prev.time_ns) == ("state", True, T0)
                assert f.time_ns == T0
            last = f.time_ns
    seeks = [f for f in frames if f.did_seek]
    assert all(f.status == PLAYING and f.request_id == "" for f in seeks)


def _protobuf_recording(tmp_path: Path) -> Path:
    """FRAMES frames STEP apart, all in protobuf: metrics, points annotations (their stamps
    nested in repeated points), and transforms, one of them static (stamped 0)."""
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
    from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations

    path = tmp_path / "proto.mcap"
    with McapOutput(path) as out:
        for i in range(FRAMES):
            t = T0 + i * STEP
            out.write(
                "/fusion/cam/metrics", FusionMetrics(timestamp=timestamp(t), frame_index=i), t
            )
            notes = ImageAnnotations()
            notes.points.add().timestamp.CopyFrom(timestamp(t))
            out.write("/fusion/cam/points", notes, t)
            tf = FrameTransforms()
            tf.transforms.add(parent_frame_id="base", child_frame_id="velo")  # static: 0
            tf.transforms.add(parent_frame_id="world", child_frame_id="base").timestamp.CopyFrom(
                timestamp(t)
            )
            out.write("/tf", tf, t)
    return path


def _ns(stamp: Any) -> int:
    return int(stamp.seconds) * 1_000_000_000 + int(stamp.nanos)


@pytest.mark.parametrize(
    ("backend", "subprotocol"), [("auto", "foxglove.websocket.v1"), ("sdk", "foxglove.sdk.v1")]
)
def test_loop_plays_each_pass_later_on_one_clock(
    tmp_path: Path, backend: str, subprotocol: str
) -> None:
    # A recording all in protobuf loops on one clock: each pass one period later (its span
    # and one more interval of its busiest channel: FRAMES steps), the stamps inside the
    # messages moved with it, so the viewer never sees time go back (Lichtblick's live
    # Plot draws a line back to the start on a seek) and still pairs image, annotations
    # and transforms by stamp.
    run = _start_serve(
        _protobuf_recording(tmp_path), protocol=backend, rate=20.0, loop=True, settle_s=0.05
    )
    try:
        session = asyncio.run(_client(run.url, subprotocol, want=3 * 3 * FRAMES))
    finally:
        run.stop.set()
        run.thread.join(TIMEOUT)
    assert len(session.infos) == 1
    stamps, seeks = _viewer_clock(session)
    assert seeks == []
    if backend == "auto":  # foxglove-sdk sends the time apart from the data (sdk.py)
        assert stamps == [t for _, t, _ in session.messages]
    period = FRAMES * STEP
    sent = {
        topic: [(t, msg) for topic_, t, msg in session.messages if topic_ == topic]
        for topic in ("/fusion/cam/metrics", "/fusion/cam/points", "/tf")
    }
    expected = [T0 + p * period + i * STEP for p in range(3) for i in range(FRAMES)]
    metrics = sent["/fusion/cam/metrics"]
    assert [t for t, _ in metrics] == expected
    assert [_ns(m.timestamp) for _, m in metrics] == expected
    assert [m.frame_index for _, m in metrics] == list(range(FRAMES)) * 3
    assert [_ns(m.points[0].timestamp) for _, m in sent["/fusion/cam/points"]] == expected
    tfs = sent["/tf"]
    assert [t for t, _ in tfs] == expected
    assert [_ns(m.transforms[1].timestamp) for _, m in tfs] == expected
    assert {_ns(m.transforms[0].timestamp) for _, m in tfs} == {0}  # static stays static


def test_loop_of_a_recording_with_json_warns_it_restarts_with_a_seek(
    recording: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    run = _start_serve(recording, rate=20.0, loop=True, settle_s=0.05)
    run.stop.set()
    run.thread.join(TIMEOUT)
    err = capfd.readouterr().err
    assert "mcapfuse: warning: --loop: /counter (json)" in err, err
