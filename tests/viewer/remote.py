"""A second client of `mcapfuse serve` that pauses and resumes the playback the page watches.

Live at --rate 1 with the full layout, a Chromium without a GPU on 2 shared cores is busy
with every message until the next (on a loaded machine it paints a frame every few
seconds, and a screenshot waits that long); paused, it catches up and paints at once. The
playback is one for all clients, so a pause from this client holds the page's stream
too (as the playback bar of a viewer with playback control would). The request's bytes
are written here from foxglove-sdk's PlaybackControlRequest, not by mcapfuse.live.
"""

from __future__ import annotations

import json
import struct
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

PLAY, PAUSE = 0, 1
REQUEST, STATE = 0x03, 0x05  # PlaybackControlRequest (client), PlaybackState (server)
# Messages held unread: the server time broadcast to every client (tens a second) piles up
# between two requests, and a full queue would stop the connection reading (and answering
# the server's pings, which then closes it).
QUEUE = 1 << 16


def _request(command: int, request_id: str) -> bytes:
    """Return a PlaybackControlRequest at speed 1 without a seek (little-endian)."""
    rid = request_id.encode()
    fields = struct.pack("<BfBQI", command, 1.0, 0, 0, len(rid))
    return bytes([REQUEST]) + fields + rid


class Remote:
    """A connection to the server that sends play and pause and waits for each answer."""

    def __init__(self, ws: Any) -> None:
        self.ws = ws
        info = json.loads(self.ws.recv(timeout=30))
        assert info["op"] == "serverInfo", info
        assert "playbackControl" in info.get("capabilities", []), info
        self.asked = 0

    def pause(self) -> int:
        """Pause; return the playback's time then (ns, the time of the messages sent)."""
        return self._ask(PAUSE)

    def play(self) -> int:
        """Play; return the playback's time then (ns)."""
        return self._ask(PLAY)

    def _ask(self, command: int) -> int:
        self.asked += 1
        rid = f"viewer-test-{self.asked}"
        self.ws.send(_request(command, rid))
        while True:
            raw = self.ws.recv(timeout=30)
            if isinstance(raw, bytes) and raw[0] == STATE:
                # opcode, status (1 byte each), current time (uint64), speed, did_seek, id
                (n,) = struct.unpack_from("<I", raw, 15)
                if raw[19 : 19 + n].decode() == rid:
                    return int(struct.unpack_from("<Q", raw, 2)[0])


@contextmanager
def remote(url: str) -> Iterator[Remote]:
    """Connect to `mcapfuse serve` at `url` (sending no pings: a busy server answers late)."""
    from websockets.sync.client import connect
    from websockets.typing import Subprotocol

    with connect(
        url,
        subprotocols=[Subprotocol("foxglove.websocket.v1")],
        ping_interval=None,
        max_queue=QUEUE,
    ) as ws:
        yield Remote(ws)
