"""The Backend interface LiveServer drives, and its `auto` backend on `websockets`.

`WebSocketsBackend` accepts both subprotocols (`foxglove.websocket.v1`,
`foxglove.sdk.v1`) on one port and speaks their common core (mcapfuse/live/protocol.py):
producers on any thread put work in an inbox, the event loop's thread keeps each
client's subscriptions and a queue bounded in bytes, and answers playback control
requests through the controller. The `sdk` backend is mcapfuse/live/sdk.py.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import itertools
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

from . import protocol
from .protocol import SUBPROTOCOLS, ChannelSpec, PlaybackRequest, PlaybackState

__all__ = ["Backend", "Controller", "Valid", "WebSocketsBackend"]

_LOG = logging.getLogger("mcapfuse.live")
_LOG.addHandler(logging.NullHandler())  # the websockets library logs each failed handshake
_LOG.propagate = False


Valid = Callable[[], bool]
"""Whether a message sent earlier is still to be delivered (False: the playback moved)."""
Controller = Callable[[PlaybackRequest], PlaybackState]
"""What answers a client's playback control request (called on the server's thread)."""


def _session_id() -> str:
    return str(time.time_ns())


class Backend(Protocol):
    """A Foxglove WebSocket server running in the background."""

    port: int

    def start(self) -> None: ...
    def add_channel(self, spec: ChannelSpec) -> int: ...
    def has_subscribers(self, channel_id: int) -> bool: ...
    def send(
        self, channel_id: int, data: bytes, log_time_ns: int, valid: Valid | None = None
    ) -> None: ...
    def broadcast_time(self, time_ns: int, valid: Valid | None = None) -> None: ...
    def set_controller(self, controller: Controller) -> None: ...
    def broadcast_playback_state(self, state: PlaybackState) -> None: ...
    def clients_seen(self) -> int: ...
    def dropped(self) -> int: ...
    def wait_for_client(self, after: int, timeout_s: float) -> bool: ...
    def close(self) -> None: ...


@dataclass(eq=False)  # hashed by identity, kept in a set
class _Client:
    """One connection of the `auto` backend; touched only on the event loop's thread."""

    ws: Any
    backlog_bytes: int
    subscriptions: dict[int, int] = field(default_factory=dict)  # subscription id -> channel
    by_channel: dict[int, int] = field(default_factory=dict)  # channel -> subscription id
    known: set[int] = field(default_factory=set)  # channels advertised to this client
    counted: bool = False  # in clients_seen
    controls: bool = False  # has sent a playback control request: it reads PlaybackState
    queue: deque[tuple[bool, str | bytes]] = field(default_factory=deque)  # (droppable, message)
    queued_bytes: int = 0  # of the droppable messages in the queue
    dropped: int = 0
    wake: asyncio.Event = field(default_factory=asyncio.Event)

    def push(self, message: str | bytes, *, droppable: bool = False) -> None:
        """Queue a message; over budget, drop the oldest droppable one (never the newest).

        One queue keeps the order: the end of a pass reaches the client before the
        serverInfo of the next. Only data (message data, time) is droppable, and a time
        only where a time follows it: the viewers stamp each message with the last time
        received, so the time before a message kept must be kept too.
        """
        self.queue.append((droppable, message))
        if droppable:
            self.queued_bytes += len(message)
            while self.queued_bytes > self.backlog_bytes and self._drop_oldest():
                pass
        self.wake.set()

    def _drop_oldest(self) -> bool:
        for i, (droppable, message) in enumerate(self.queue):
            if not droppable or i == len(self.queue) - 1:
                continue
            if protocol.is_time(message) and not protocol.is_time(self.queue[i + 1][1]):
                continue  # it stamps what follows
            del self.queue[i]
            self.queued_bytes -= len(message)
            self.dropped += 1
            return True
        return False


class WebSocketsBackend:
    """The `auto` backend: both subprotocols on one port, with the `websockets` library.

    Producers on any thread put work in an inbox (bounded in bytes); the event loop's
    thread moves it to the clients' queues and sends. Channel ids are given out by the
    producer so `add_channel` returns at once.
    """

    def __init__(
        self,
        *,
        host: str,
        port: int,
        name: str,
        time: bool,
        backlog_bytes: int,
        playback_range: tuple[int, int] | None = None,
    ) -> None:
        self.host, self.port, self.name = host, port, name
        self._capabilities = ["time"] if time else []
        if playback_range is not None:
            self._capabilities.append(protocol.PLAYBACK_CONTROL)
        self._range = playback_range
        self._controller: Controller | None = None
        self._backlog_bytes = backlog_bytes
        self._session = _session_id()
        self._ids = itertools.count(1)
        self._lock = threading.Lock()
        self._inbox: deque[tuple[str, Any]] = deque()
        self._inbox_bytes = 0
        self._wake_pending = False
        self._subscribed: dict[int, int] = {}  # channel -> subscriptions, read by producers
        self._clients_seen = 0
        self._new_client = threading.Condition()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._stopped: asyncio.Event | None = None
        self._channels: dict[int, dict[str, Any]] = {}  # id -> advertisement, under _lock
        self._clients: set[_Client] = set()  # loop thread only
        self._dropped = 0

    # producer side (any thread)

    def start(self) -> None:
        ready: concurrent.futures.Future[None] = concurrent.futures.Future()
        self._thread = threading.Thread(
            target=self._run, args=(ready,), name="mcapfuse-websocket", daemon=True
        )
        self._thread.start()
        ready.result()  # re-raises the bind error here, on the caller's thread

    def add_channel(self, spec: ChannelSpec) -> int:
        with self._lock:
            channel_id = next(self._ids)
            self._channels[channel_id] = protocol.channel(channel_id, spec)
        self._put("advertise", channel_id, 0)
        return channel_id

    def has_subscribers(self, channel_id: int) -> bool:
        return self._subscribed.get(channel_id, 0) > 0

    def send(
        self, channel_id: int, data: bytes, log_time_ns: int, valid: Valid | None = None
    ) -> None:
        if self.has_subscribers(channel_id):
            self._put("data", (channel_id, data, log_time_ns, valid), len(data))

    def broadcast_time(self, time_ns: int, valid: Valid | None = None) -> None:
        if self._clients:
            self._put("time", (protocol.time_message(time_ns), valid), 9)

    def set_controller(self, controller: Controller) -> None:
        self._controller = controller

    def broadcast_playback_state(self, state: PlaybackState) -> None:
        """Send a PlaybackState to the clients that control playback (the others, which
        never sent a request, may not know the message: Lichtblick drops the connection's
        data on an unknown opcode)."""
        if self._clients:
            self._put("state", protocol.playback_state(state), 0)

    def clients_seen(self) -> int:
        return self._clients_seen

    def dropped(self) -> int:
        return self._dropped + sum(c.dropped for c in list(self._clients))

    def wait_for_client(self, after: int, timeout_s: float) -> bool:
        with self._new_client:
            return self._new_client.wait_for(lambda: self._clients_seen > after, timeout_s)

    def close(self) -> None:
        loop, stopped = self._loop, self._stopped
        if loop is not None and stopped is not None and not loop.is_closed():
            with contextlib.suppress(RuntimeError):  # the loop ended on its own
                loop.call_soon_threadsafe(stopped.set)
        if self._thread is not None:
            self._thread.join(timeout=5)

    def _put(self, kind: str, item: Any, size: int) -> None:
        loop = self._loop
        if loop is None:
            return
        with self._lock:
            if size and self._inbox_bytes + size > self._backlog_bytes:
                self._dropped += 1  # the loop is behind; never make the producer wait
                return
            self._inbox.append((kind, item))
            self._inbox_bytes += size
            wake = not self._wake_pending
            self._wake_pending = True
        if wake:
            with contextlib.suppress(RuntimeError):  # closed while we were here
                loop.call_soon_threadsafe(self._drain)

    # event loop side

    def _run(self, ready: concurrent.futures.Future[None]) -> None:
        loop = asyncio.new_event_loop()
        try:
            loop.run_until_complete(self._main(ready))
        finally:
            loop.close()

    async def _main(self, ready: concurrent.futures.Future[None]) -> None:
        from websockets.asyncio.server import serve as ws_serve
        from websockets.typing import Subprotocol

        self._stopped = asyncio.Event()
        try:
            server = await ws_serve(
                self._handler,
                self.host,
                self.port,
                subprotocols=[Subprotocol(p) for p in SUBPROTOCOLS],
                compression=None,  # images and clouds are compressed or incompressible
                max_size=16 * 1024 * 1024,
                close_timeout=1,  # a stalled client must not hold up Ctrl-C
                logger=_LOG,
            )
        except OSError as err:
            ready.set_exception(err)
            return
        self.port = int(server.sockets[0].getsockname()[1])
        self._loop = asyncio.get_running_loop()
        ready.set_result(None)
        try:
            await self._stopped.wait()
        finally:
            self._loop = None
            server.close()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(server.wait_closed(), 3)

    def _drain(self) -> None:
        with self._lock:
            items = list(self._inbox)
            self._inbox.clear()
            self._inbox_bytes = 0
            self._wake_pending = False
        for kind, item in items:
            if kind == "data":
                channel_id, data, log_time_ns, valid = item
                if valid is not None and not valid():
                    continue
                for c in self._clients:
                    sub = c.by_channel.get(channel_id)
                    if sub is not None:
                        c.push(protocol.message_data(sub, log_time_ns, data), droppable=True)
            elif kind == "time":
                message, valid = item
                if valid is None or valid():
                    for c in self._clients:
                        c.push(message, droppable=True)
            elif kind == "state":
                for c in self._clients:
                    if c.controls:
                        c.push(item)
            elif kind == "advertise":
                with self._lock:
                    text = protocol.advertise([self._channels[item]])
                for c in self._clients:
                    if item not in c.known:  # a client that connected since knows it already
                        c.known.add(item)
                        c.push(text)

    async def _handler(self, ws: Any) -> None:
        client = _Client(ws, self._backlog_bytes)
        self._clients.add(client)
        client.push(protocol.server_info(self.name, self._capabilities, self._session, self._range))
        with self._lock:
            channels = list(self._channels.values())
        if channels:
            client.known.update(c["id"] for c in channels)
            client.push(protocol.advertise(channels))
        sender = asyncio.create_task(self._sender(client))
        try:
            async for message in ws:
                if isinstance(message, str):
                    self._on_text(client, message)
                else:
                    self._on_binary(client, bytes(message))
        except Exception as err:  # a dropped connection ends the client, not the server
            _LOG.debug("client %s: %s", ws.remote_address, err)
        finally:
            self._clients.discard(client)
            for channel_id in client.subscriptions.values():
                self._subscribed[channel_id] -= 1
            sender.cancel()
            with self._lock:
                self._dropped += client.dropped

    async def _sender(self, client: _Client) -> None:
        with contextlib.suppress(Exception):  # ends when the connection does
            while True:
                await client.wake.wait()
                client.wake.clear()
                while client.queue:
                    droppable, message = client.queue.popleft()
                    if droppable:
                        client.queued_bytes -= len(message)
                    await client.ws.send(message)

    def _on_text(self, client: _Client, text: str) -> None:
        try:
            request = protocol.parse_request(text)
        except ValueError as err:
            client.push(protocol.status(protocol.ERROR, str(err)))
            return
        if isinstance(request, protocol.Subscribe):
            self._subscribe(client, request)
        elif isinstance(request, protocol.Unsubscribe):
            for sub_id in request.subscription_ids:
                gone = client.subscriptions.pop(sub_id, None)
                if gone is not None:
                    del client.by_channel[gone]
                    self._subscribed[gone] -= 1
        else:
            message = f"mcapfuse does not support the {request.op!r} operation"
            client.push(protocol.status(protocol.WARNING, message))

    def _on_binary(self, client: _Client, data: bytes) -> None:
        """Answer a PlaybackControlRequest: what was sent before it reaches every client
        first, then the answer, then (the producer's `valid` tests see to it) only what
        was sent after."""
        try:
            request = protocol.parse_binary(data)
        except ValueError as err:
            client.push(protocol.status(protocol.ERROR, str(err)))
            return
        if self._controller is None:
            client.push(protocol.status(protocol.ERROR, "this server has no playback control"))
            return
        client.controls = True
        state = self._controller(request)
        self._drain()
        answer = protocol.playback_state(state)
        for c in self._clients:
            if c.controls:
                c.push(answer)

    def _subscribe(self, client: _Client, request: protocol.Subscribe) -> None:
        for sub, pair in request.subscriptions:
            if pair is None:
                client.push(protocol.status(protocol.ERROR, f"bad subscription {sub!r}"))
                continue
            sub_id, channel_id = pair
            refusal = None
            if channel_id not in client.known:
                refusal = f"unknown channel {channel_id}"
            elif sub_id in client.subscriptions or channel_id in client.by_channel:
                refusal = f"subscription {sub_id} or channel {channel_id} in use"
            if refusal is not None:
                client.push(protocol.status(protocol.WARNING, refusal))
                continue
            client.subscriptions[sub_id] = channel_id
            client.by_channel[channel_id] = sub_id
            self._subscribed[channel_id] = self._subscribed.get(channel_id, 0) + 1
        if client.subscriptions and not client.counted:
            client.counted = True
            with self._new_client:
                self._clients_seen += 1
                self._new_client.notify_all()
