"""`mcapfuse serve`: play a recording to Foxglove or Lichtblick clients at a rate.

`serve` plays a file through a LiveServer at recorded speed (or `rate` times it),
sending the playback time as server time so every panel shows the same instant.
Foxglove and Lichtblick stamp each message with the last server time received (not the
message's own log time), so each time is sent before the messages of that time.

Where the playback is and how fast it goes is a `Playback`: a small state machine
(playing, paused, ended; play, pause, seek, set_speed) that the playing thread reads
before each message. The server has the playbackControl capability: a client's
PlaybackControlRequest drives the same machine from the server's thread (`control`),
and a seek makes the playing thread send the state in force at the new time
(mcapfuse/live/state.py), stamped with that time, before it goes on from there. A
loop's next pass is played later on the same clock (`Playback.loop`, see `serve`).
"""

from __future__ import annotations

import enum
import math
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, Protocol

from mcap.records import Channel, Message, Schema
from mcap.summary import Summary

from ..console import warn
from ..errors import RecordingError
from ..recording.read import messages_in_order, open_binary, read_summary, resolve_input
from ..validate import check_choice, check_flag, check_int, check_positive, fail, is_number
from .protocol import ChannelSpec, PlaybackRequest, PlaybackState, schema_fields
from .restamp import Restamp, restamp_for
from .server import PROTOCOLS, LiveServer, Valid
from .state import SeekState

__all__ = [
    "Playback",
    "PlaybackStatus",
    "PlaybackSummary",
    "Publisher",
    "ServeOptions",
    "Wake",
    "control",
    "play_pass",
    "serve",
]

_POLL_S = 0.1  # how often waits look at the stop flag and the playback's state (and let Ctrl-C in)
_SPEEDS = (0.01, 100.0)  # the speeds a client may ask for, as foxglove-sdk's example player
_DEFAULT_LEAD_NS = 100_000_000


class PlaybackStatus(enum.Enum):
    """The state of a Playback (the names of the protocol's playback status)."""

    PLAYING = "playing"
    PAUSED = "paused"
    ENDED = "ended"


class Wake(enum.Enum):
    """Why Playback.wait_until returned."""

    DUE = "due"  # the message's time has come: send it
    MOVED = "moved"  # a seek since the pass began reading: read again from where it went
    STOPPED = "stopped"  # the stop flag was set


class Playback:
    """Which recording time is due at which wall time: the clock of a playback.

    While PLAYING the recording time advances `speed` times as fast as `clock`
    (seconds, time.monotonic by default); PAUSED and ENDED it stands still. It starts
    PAUSED at `start_ns`. `seek` moves to a recording time in any state and counts in
    `sought`, so the thread that plays can tell it must read again from there. A pause
    or a seek is a cut: `unchanged` tells what was decided before one from what after.
    Thread-safe: one thread plays (wait_until), another may call play, pause, seek,
    set_speed and end; a waiting thread sees a change within its poll (0.1 s).
    """

    def __init__(
        self, start_ns: int, *, speed: float = 1.0, clock: Callable[[], float] = time.monotonic
    ) -> None:
        if not speed > 0:
            raise ValueError(f"playback speed must be > 0, got {speed:g}")
        self.start_ns = start_ns
        self._clock = clock
        self._lock = threading.Lock()
        self._status = PlaybackStatus.PAUSED
        self._speed = speed
        # The recording time at wall time _anchor_s; they move together while playing.
        self._anchor_ns = start_ns
        self._anchor_s = clock()
        self._seeks = 0
        self._sought_ns = start_ns  # where the last seek went: where reading starts again
        self._cuts = 0  # pauses and seeks: what was due before one is no longer
        self._offset_ns = 0  # how much later than the recording's the times sent are (loop)

    @property
    def status(self) -> PlaybackStatus:
        return self._status

    @property
    def speed(self) -> float:
        return self._speed

    @property
    def offset_ns(self) -> int:
        """How much later than their recording time the messages of this pass are sent
        (ns): 0 until `loop`, and again after a seek."""
        return self._offset_ns

    def position_ns(self) -> int:
        """Return the recording time (ns) the playback is at now."""
        with self._lock:
            return self._position(self._clock())

    def play(self) -> None:
        """Advance from where the playback is (from the end too: it plays on from there)."""
        self._change(PlaybackStatus.PLAYING)

    def pause(self) -> None:
        """Stand still at the current position."""
        with self._lock:
            self._cuts += 1
        self._change(PlaybackStatus.PAUSED)

    def end(self, seeks: int, at_ns: int) -> bool:
        """Mark the end of the recording reached at `at_ns`, the last message's time (by
        the thread that plays), unless there has been a seek since `seeks`: False then
        (read again from where it went)."""
        with self._lock:
            if self._seeks != seeks:
                return False
            self._anchor_ns, self._anchor_s = at_ns, self._clock()
            self._status = PlaybackStatus.ENDED
            return True

    def set_speed(self, speed: float) -> None:
        """Play `speed` times the recorded speed from now on; raise ValueError unless > 0."""
        if not speed > 0:
            raise ValueError(f"playback speed must be > 0, got {speed:g}")
        with self._lock:
            self._reanchor(self._clock())
            self._speed = speed

    def seek(self, time_ns: int, *, cut: bool = True) -> None:
        """Move to recording time `time_ns` (ns), keeping the state (see `sought`).

        `cut=False` for the playing thread's own jump back at the end of a pass, which
        leaves what it sent before valid. The times sent are the recording's again.
        """
        with self._lock:
            self._anchor_ns, self._anchor_s = time_ns, self._clock()
            self._sought_ns = time_ns
            self._seeks += 1
            self._cuts += cut
            self._offset_ns = 0

    def loop(self, period_ns: int, lead_ns: int) -> None:
        """Play the recording again from its start on the same clock: its times sent
        `period_ns` later than those of the pass before (offset_ns), reading from `lead_ns`
        before the start (so the first message comes that long after the last). A seek
        for the thread that plays (it reads again), not a cut, and not for the viewers."""
        with self._lock:
            self._anchor_ns = self._sought_ns = max(0, self.start_ns - lead_ns)
            self._anchor_s = self._clock()
            self._seeks += 1
            self._offset_ns += period_ns

    def sought(self) -> tuple[int, int]:
        """Return (how many seeks so far, the recording time the last one went to)."""
        with self._lock:
            return self._seeks, self._sought_ns

    def restart_clock(self, seeks: int) -> None:
        """Count the time from now again from where the last seek went, unless there has
        been a seek since `seeks`: reading the state there is not playing time."""
        with self._lock:
            if self._seeks == seeks:
                self._anchor_ns, self._anchor_s = self._sought_ns, self._clock()

    def unchanged(self, cuts: int) -> Valid:
        """Return a test of whether there has been no pause or seek since count `cuts`."""
        return lambda: self._cuts == cuts

    def not_moved(self, seeks: int) -> Valid:
        """Return a test of whether there has been no seek since count `seeks`."""
        return lambda: self._seeks == seeks

    def state(self, *, did_seek: bool = False, request_id: str | None = None) -> PlaybackState:
        """Return the protocol's PlaybackState of this playback now (its time the one
        sent: the recording's plus offset_ns)."""
        with self._lock:
            position = self._position(self._clock()) + self._offset_ns
            return PlaybackState(self._status.value, position, self._speed, did_seek, request_id)

    def due_in(self, time_ns: int) -> float | None:
        """Return the seconds until recording time `time_ns` is due (<= 0: it is), or None
        while the playback is not playing."""
        with self._lock:
            if self._status is not PlaybackStatus.PLAYING:
                return None
            return self._anchor_s + (time_ns - self._anchor_ns) / 1e9 / self._speed - self._clock()

    def wait_until(self, time_ns: int, stop: threading.Event, seeks: int) -> tuple[Wake, int]:
        """Wait until recording time `time_ns` is due, `stop` is set, or there has been a
        seek since `seeks` (the count when the caller began reading). Return why, and
        the count of cuts when it was decided (for `unchanged`)."""
        while not stop.is_set():
            with self._lock:
                cuts = self._cuts
                if self._seeks != seeks:
                    return Wake.MOVED, cuts
                left = None
                if self._status is PlaybackStatus.PLAYING:
                    elapsed = (time_ns - self._anchor_ns) / 1e9 / self._speed
                    left = self._anchor_s + elapsed - self._clock()
                    if left <= 0:
                        return Wake.DUE, cuts
            stop.wait(_POLL_S if left is None else min(left, _POLL_S))
        return Wake.STOPPED, self._cuts

    def _change(self, status: PlaybackStatus) -> None:
        with self._lock:
            self._reanchor(self._clock())
            self._status = status

    def _position(self, now_s: float) -> int:
        if self._status is not PlaybackStatus.PLAYING:
            return self._anchor_ns
        return self._anchor_ns + round((now_s - self._anchor_s) * 1e9 * self._speed)

    def _reanchor(self, now_s: float) -> None:
        self._anchor_ns, self._anchor_s = self._position(now_s), now_s


def control(playback: Playback, request: PlaybackRequest, end_ns: int) -> PlaybackState:
    """Apply a client's playback control request to `playback`; return the answer.

    A seek goes to the recording's span [start, `end_ns`]; play at the end starts again
    from the start (a seek); a speed that is not a number or not > 0 leaves the speed
    as it is, others are held to 0.01-100. Pause at the end leaves it ended.
    """
    did_seek = request.seek_ns is not None
    if request.seek_ns is not None:
        playback.seek(min(max(request.seek_ns, playback.start_ns), end_ns))
    elif request.command == "play" and playback.status is PlaybackStatus.ENDED:
        playback.seek(playback.start_ns)
        did_seek = True
    if math.isfinite(request.speed) and request.speed > 0:
        playback.set_speed(min(max(request.speed, _SPEEDS[0]), _SPEEDS[1]))
    if request.command == "play":
        playback.play()
    elif did_seek or playback.status is not PlaybackStatus.ENDED:
        playback.pause()
    return playback.state(did_seek=did_seek, request_id=request.request_id)


class Publisher(Protocol):
    """What a pass sends to: a LiveServer with the time capability."""

    def broadcast_time(self, time_ns: int, valid: Valid | None = None) -> None: ...
    def publish_to(
        self, channel_id: int, data: bytes, log_time_ns: int, valid: Valid | None = None
    ) -> None: ...


@dataclass
class PlaybackSummary:
    """What `serve` did."""

    url: str
    channels: int
    passes: int = 0
    messages: int = 0


@dataclass
class _Recording:
    """An open recording: its file, channels (file id, spec) and time span (ns)."""

    file: BinaryIO
    specs: list[tuple[int, ChannelSpec]]
    start_ns: int
    end_ns: int
    first_ns: int  # where a pass starts: the first message's log time
    state: SeekState
    restamp: Restamp | None  # None: a loop starts again with a seek (why: `fixed_clock`)
    fixed_clock: str
    lead_ns: int  # a loop's wait from one pass's last message to the next's first


def _open_recording(path: Path) -> _Recording:
    """Open `path`; raise RecordingError for a file that is missing, unreadable or empty."""
    path = resolve_input(Path(path))
    f = open_binary(path)
    try:
        summary = read_summary(f, path)
        specs = []
        for cid, ch in sorted(summary.channels.items()):
            name, encoding, data = schema_fields(summary.schemas.get(ch.schema_id))
            specs.append((cid, ChannelSpec(ch.topic, ch.message_encoding, name, encoding, data)))
        stats = summary.statistics
        if not specs or (stats is not None and stats.message_count == 0):
            raise RecordingError(f"{path}: the recording holds no messages")
        start, end = (stats.message_start_time, stats.message_end_time) if stats else (0, 0)
        first = start if stats else _first_time(f, path)
        restamp, fixed = restamp_for(summary) if stats else (None, "no statistics")
    except BaseException:
        f.close()
        raise
    state = SeekState(path, summary)
    return _Recording(f, specs, start, end, first, state, restamp, fixed, _lead(summary))


def _lead(summary: Summary) -> int:
    """Return the mean interval between the messages of the recording's busiest channel
    (ns; 0.1 s without two of them): a loop's next pass comes that long after the last,
    as one more message would."""
    stats = summary.statistics
    counts = list(stats.channel_message_counts.values()) if stats else []
    span = stats.message_end_time - stats.message_start_time if stats else 0
    most = max(counts, default=0)
    return span // (most - 1) if most > 1 and span > 0 else _DEFAULT_LEAD_NS


def _first_time(f: BinaryIO, path: Path) -> int:
    """Return the earliest log time of a recording whose summary has no statistics."""
    for _, _, message in _messages(f, path, None):
        return int(message.log_time)
    raise RecordingError(f"{path}: the recording holds no messages")


def _messages(
    f: BinaryIO, path: Path, start_ns: int | None
) -> Iterator[tuple[Schema | None, Channel, Message]]:
    """Yield the messages in log-time order, from `start_ns` (included) on; None: all."""
    f.seek(0)
    return messages_in_order(f, path, start_ns=start_ns)


def _sleep_until(deadline: float, stop: threading.Event) -> bool:
    """Sleep until time.monotonic() reaches `deadline`; False when `stop` was set first."""
    while (left := deadline - time.monotonic()) > 0:
        if stop.wait(min(left, _POLL_S)):
            return False
    return not stop.is_set()


def _wait_for_client(live: LiveServer, after: int, stop: threading.Event) -> bool:
    while not stop.is_set():
        if live.wait_for_client(after, _POLL_S):
            return True
    return False


@dataclass(frozen=True, kw_only=True)
class ServeOptions:
    """Options of `mcapfuse serve`: where to listen (`host`, `port`; 0 picks a free
    port), the speed (`rate` times the recorded), whether to `loop`, the server
    `protocol` (of PROTOCOLS), and `settle_s`, how long after the first subscription
    playback starts."""

    host: str = "127.0.0.1"
    port: int = 8765
    rate: float = 1.0
    loop: bool = False
    protocol: str = "auto"
    settle_s: float = 0.5

    def __post_init__(self) -> None:
        """Refuse a bad value (UsageError naming the option) before any file is opened."""
        if not (isinstance(self.host, str) and self.host.strip()):
            fail("--host", "an address to listen on", self.host)
        check_int("--port", self.port, 0, 65535)
        check_positive("--rate", self.rate)
        check_flag("--loop", self.loop)
        check_choice("--protocol", self.protocol, PROTOCOLS)
        if not (is_number(self.settle_s) and 0 <= self.settle_s < math.inf):
            fail("settle_s", "a finite number of seconds >= 0", self.settle_s)


def serve(
    path: Path,
    options: ServeOptions = ServeOptions(),
    *,
    stop: threading.Event | None = None,
    on_ready: Callable[[LiveServer], None] | None = None,
) -> PlaybackSummary:
    """Play a recording to Foxglove / Lichtblick clients until Ctrl-C (or `stop` is set).

    Every channel is advertised with its own schema. Playback starts `settle_s` after the
    first client subscribes (so it can subscribe to all it wants) and runs at `rate`
    times the recorded speed, the playback time broadcast as server time. A client's
    playback controls (the playbackControl capability, the recording's span in
    serverInfo) pause, play, seek and change the speed. At the end it starts again with
    `loop`, else when a new client subscribes or a client seeks or plays. Every pass is
    in the one session. A new pass goes on on the same clock: the recording again, every
    time in it (the messages' and the stamps inside them, mcapfuse/live/restamp.py) one
    period later (its span and one mean interval of its busiest channel), as if it went
    on. A clock that went back would be a seek to Lichtblick, whose live Plot panels keep
    what they drew through a seek (they clear only with a file's preloaded range) and so
    draw a line from the end of the drive back to its start on every pass. A recording
    whose stamps cannot be moved (a channel not in protobuf: a ROS 2 bag's CDR, JSON)
    starts each pass again at its first time, a seek, with a warning; a client that
    controls playback is told so by a PlaybackState with did-seek set. (A new session
    per pass, a new serverInfo sessionId, makes the viewers rebuild every panel, seconds
    on a small machine, and clears their clock, so the jump back read as "Data went back
    in time".) A client's seek goes to a time of the recording, and from there the times
    are the recording's again. Ctrl-C ends it cleanly.
    `on_ready` is called with the started server before the first client is awaited.

    Raises RecordingError for a missing file or one that is not a readable indexed MCAP
    file, UsageError for a port in use.
    """
    host, port, rate, protocol = options.host, options.port, options.rate, options.protocol
    loop, settle_s = options.loop, options.settle_s
    stop = stop or threading.Event()
    rec = _open_recording(Path(path))
    playback = Playback(rec.first_ns, speed=rate)
    span = (rec.start_ns, rec.end_ns) if rec.end_ns >= rec.start_ns > 0 else None
    try:
        live = LiveServer(
            host=host, port=port, protocol=protocol, time=True, playback_range=span
        ).start()
    except BaseException:
        rec.file.close()
        raise
    live.set_playback_controller(lambda request: control(playback, request, rec.end_ns))
    ids = {cid: live.advertise(spec) for cid, spec in rec.specs}
    summary = PlaybackSummary(live.url, len(ids))
    span_s = (rec.end_ns - rec.start_ns) / 1e9
    note = f"{len(ids)} channels, {span_s:.1f} s"
    print(
        f"mcapfuse: serving {Path(path).name} ({note}) on {live.url}; open it in Foxglove or "
        "Lichtblick (Open connection, Foxglove WebSocket); Ctrl-C stops",
        file=sys.stderr,
        flush=True,
    )
    if loop and rec.restamp is None:
        warn(
            f"--loop: {rec.fixed_clock} in {Path(path).name}: serve cannot move its times on, "
            "so each pass starts again with a seek to the start (a live Plot panel draws a "
            "line back to it)"
        )
    try:
        if on_ready is not None:
            on_ready(live)
        _play(rec, Path(path), live, ids, playback, stop, summary, loop=loop, settle_s=settle_s)
    except KeyboardInterrupt:
        pass  # Ctrl-C is how a server is stopped
    finally:
        live.close()
        rec.file.close()
    return summary


def _play(
    rec: _Recording,
    path: Path,
    live: LiveServer,
    ids: dict[int, int],
    playback: Playback,
    stop: threading.Event,
    summary: PlaybackSummary,
    *,
    loop: bool,
    settle_s: float,
) -> None:
    """Play passes from the start for each new client (or in a loop) until stopped."""
    seen = live.clients_seen
    if not (_wait_for_client(live, seen, stop) and _sleep_until(time.monotonic() + settle_s, stop)):
        return
    while True:
        seen = live.clients_seen
        summary.passes += 1
        playback.play()
        if summary.passes > 1 and rec.restamp is not None:  # later, on the same clock
            playback.loop(rec.end_ns - rec.first_ns + rec.lead_ns, rec.lead_ns)
            at_ns = playback.sought()[1] + playback.offset_ns  # the time the pass sends first
            live.broadcast_playback_state(
                PlaybackState("playing", at_ns, playback.speed, False, None)
            )
        elif summary.passes > 1:  # the jump back to the start: a seek to the viewer
            playback.seek(rec.first_ns, cut=False)
            restart = PlaybackState("playing", rec.first_ns, playback.speed, True, None)
            live.broadcast_playback_state(restart)
        if not play_pass(
            rec.file, path, live, ids, playback, stop, summary, rec.state, rec.restamp
        ):
            return  # stopped
        if loop:
            continue
        while True:
            live.broadcast_playback_state(playback.state())  # ended
            wake = _wait_after_end(live, seen, playback, stop)
            if wake != "moved":
                break
            # A client sought or played after the end: go on from there.
            if not play_pass(
                rec.file, path, live, ids, playback, stop, summary, rec.state, rec.restamp
            ):
                return
        if wake is None or not _sleep_until(time.monotonic() + settle_s, stop):
            return


def _wait_after_end(
    live: LiveServer, seen: int, playback: Playback, stop: threading.Event
) -> str | None:
    """Wait at the end of the recording: "client" when a new client subscribes, "moved"
    when a client seeks (or plays, a seek to the start), None when stopped."""
    seeks, _ = playback.sought()
    while not stop.is_set():
        if playback.sought()[0] != seeks:
            return "moved"
        if live.wait_for_client(seen, _POLL_S):
            return "client"
    return None


def play_pass(
    f: BinaryIO,
    path: Path,
    live: Publisher,
    ids: dict[int, int],
    playback: Playback,
    stop: threading.Event,
    summary: PlaybackSummary,
    state: SeekState | None = None,
    restamp: Restamp | None = None,
) -> bool:
    """Send the recording from where `playback` was last sought to its end, as `playback`
    says when; False when stopped. `ids` maps the file's channel ids to the server's
    (others are not sent).

    Each reading begins with its time and, after a seek, the `state` in force there,
    stamped with that time. A seek during the pass (from another thread) reads again
    from the new position. What was due before a pause or a seek and has not yet
    reached the server is dropped there (Playback.unchanged). Every time is sent
    Playback.offset_ns later than recorded, the stamps inside the messages too
    (`restamp`, which a pass with an offset needs).
    """
    while True:
        seeks, start_ns = playback.sought()
        offset = playback.offset_ns
        moved = playback.not_moved(seeks)

        live.broadcast_time(start_ns + offset, moved)
        last_time = start_ns
        if state is not None and start_ns > playback.start_ns:
            for held in state.at(f, start_ns):
                channel_id = ids.get(held.channel_id)
                if channel_id is not None:
                    held_data = _shifted(restamp, held.channel_id, held.data, offset)
                    live.publish_to(channel_id, held_data, start_ns + offset, moved)
            playback.restart_clock(seeks)
        for _, channel, message in _messages(f, path, start_ns):
            t = int(message.log_time)
            wake, cuts = playback.wait_until(t, stop, seeks)
            if wake is Wake.STOPPED:
                return False
            if wake is Wake.MOVED:
                break
            valid = playback.unchanged(cuts)
            if t != last_time:
                live.broadcast_time(t + offset, valid)
                last_time = t
            channel_id = ids.get(channel.id)
            if channel_id is not None:
                live.publish_to(
                    channel_id,
                    _shifted(restamp, channel.id, bytes(message.data), offset),
                    t + offset,
                    valid,
                )
                summary.messages += 1
        else:
            if playback.end(seeks, last_time):
                return True


def _shifted(restamp: Restamp | None, channel_id: int, data: bytes, offset_ns: int) -> bytes:
    """Return a message of the file's channel `channel_id` with its stamps `offset_ns` later."""
    return data if restamp is None else restamp.shift(channel_id, data, offset_ns)
