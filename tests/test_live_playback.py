"""The live package's pieces on their own: the wire format, and the Playback state machine
(on a clock the test moves) driving a pass with a seek in the middle."""

from __future__ import annotations

import json
import struct
import threading
from collections.abc import Callable
from pathlib import Path

import pytest
from mcap.records import Schema
from mcap.summary import Summary

from mcapfuse.live import Playback, PlaybackStatus, PlaybackSummary, protocol
from mcapfuse.live.playback import Wake, play_pass
from mcapfuse.recording.writer import McapOutput

T0 = 1_317_000_000_000_000_000
STEP = 50_000_000  # 50 ms


class Clock:
    """A monotonic clock that moves only when told (seconds)."""

    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_message_data_and_time_are_the_spec_layouts() -> None:
    # ws-protocol spec: opcode u8, subscription id u32 LE, log time u64 LE, payload.
    frame = protocol.message_data(7, T0, b"xyz")
    assert frame == b"\x01" + (7).to_bytes(4, "little") + T0.to_bytes(8, "little") + b"xyz"
    assert protocol.time_message(T0) == b"\x02" + struct.pack("<Q", T0)


def test_advertisement_carries_binary_schemas_base64_and_text_schemas_as_text() -> None:
    pb = protocol.ChannelSpec("/a", "protobuf", "pkg.M", "protobuf", b"\x00\xff")
    js = protocol.ChannelSpec("/b", "json", "counter", "jsonschema", b'{"type": "object"}')
    assert protocol.channel(1, pb)["schema"] == "AP8="  # base64 of 00 ff, by hand
    assert protocol.channel(2, js)["schema"] == '{"type": "object"}'
    assert json.loads(protocol.advertise([protocol.channel(2, js)]))["channels"][0]["id"] == 2


def test_client_requests_are_read_or_refused() -> None:
    with pytest.raises(ValueError, match="'op' field"):
        protocol.parse_request("[1, 2]")
    sub = protocol.parse_request(
        json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": "4"}, {"id": 2}]})
    )
    assert sub == protocol.Subscribe([({"id": 1, "channelId": "4"}, (1, 4)), ({"id": 2}, None)])
    assert protocol.parse_request('{"op": "unsubscribe", "subscriptionIds": [3]}') == (
        protocol.Unsubscribe([3])
    )
    assert protocol.parse_request('{"op": "fly"}') == protocol.Unsupported("fly")


def test_playback_clock_plays_pauses_changes_speed_and_seeks() -> None:
    clock = Clock()
    p = Playback(T0, speed=2.0, clock=clock)
    # Compared as a pair: an `is` here would narrow p.status for mypy past the play() below.
    assert (p.status, p.due_in(T0 + 10**9)) == (PlaybackStatus.PAUSED, None)
    p.play()
    assert p.due_in(T0 + 10**9) == pytest.approx(0.5)  # 1 s of recording at 2x
    clock.now += 0.25  # half a recording second
    assert p.position_ns() == T0 + 500_000_000
    p.pause()
    clock.now += 60.0  # paused: the recording time stands still
    assert p.position_ns() == T0 + 500_000_000
    p.play()
    p.set_speed(0.5)
    assert p.due_in(T0 + 10**9) == pytest.approx(1.0)  # 0.5 s left at 0.5x
    clock.now += 0.5
    assert p.position_ns() == T0 + 750_000_000
    p.seek(T0 + 3 * 10**9)
    assert p.sought() == (1, T0 + 3 * 10**9) and p.status is PlaybackStatus.PLAYING
    assert p.position_ns() == T0 + 3 * 10**9
    with pytest.raises(ValueError, match="> 0"):
        p.set_speed(0)


def test_wait_until_says_due_moved_or_stopped() -> None:
    clock, stop = Clock(), threading.Event()
    p = Playback(T0, clock=clock)
    p.play()
    assert p.wait_until(T0, stop, 0) == (Wake.DUE, 0)
    due_then = p.unchanged(0)
    p.seek(T0 + STEP)
    assert p.wait_until(T0 + 10 * STEP, stop, 0) == (Wake.MOVED, 1)  # a seek since count 0
    assert not due_then()  # what was due before the seek is no longer
    p.seek(T0, cut=False)  # the playing thread's own jump back: no cut
    assert p.unchanged(1)() and not p.not_moved(1)()
    stop.set()
    assert p.wait_until(T0 + STEP, stop, 2)[0] is Wake.STOPPED


class Recorder:
    """What play_pass sends, in order: ("time", t) and ("data", channel id, t); seeks the
    playback back to `seek_to` when the `seek_at`-th message is sent."""

    def __init__(self, playback: Playback, seek_at: int, seek_to: int) -> None:
        self.sent: list[tuple[str, int]] = []
        self.playback, self.seek_at, self.seek_to = playback, seek_at, seek_to

    def broadcast_time(self, t: int, valid: object = None) -> None:
        self.sent.append(("time", t))

    def publish_to(self, channel_id: int, data: bytes, t: int, valid: object = None) -> None:
        self.sent.append(("data", t))
        if sum(kind == "data" for kind, _ in self.sent) == self.seek_at:
            self.playback.seek(self.seek_to)


def test_a_seek_during_a_pass_reads_again_from_where_it_went(tmp_path: Path) -> None:
    path = tmp_path / "rec.mcap"
    schema = Schema(id=1, name="counter", encoding="jsonschema", data=b"{}")
    with McapOutput(path) as out:
        for i in range(6):
            out.write_raw("/c", "json", schema, b"{}", T0 + i * STEP, T0 + i * STEP)
    playback = Playback(T0, speed=1000.0)  # 0.25 s of recording in 0.25 ms
    live = Recorder(playback, seek_at=3, seek_to=T0 + STEP)
    summary = PlaybackSummary("ws://test", 1)
    playback.play()
    with path.open("rb") as f:
        done = play_pass(f, path, live, {1: 1}, playback, threading.Event(), summary)
    times = [(t - T0) // STEP for kind, t in live.sent if kind == "data"]
    assert done and times == [0, 1, 2, 1, 2, 3, 4, 5]
    # Each reading starts with its time: the jump back is a seek to the viewer.
    assert [(t - T0) // STEP for kind, t in live.sent if kind == "time"] == times
    assert summary.messages == 8 and playback.status is PlaybackStatus.ENDED


def test_playback_loop_moves_the_times_sent_on_and_a_seek_brings_them_back() -> None:
    clock = Clock()
    p = Playback(T0, speed=2.0, clock=clock)
    p.play()
    p.loop(10 * STEP, STEP)  # a pass of 9 steps and one more
    assert p.offset_ns == 10 * STEP and p.sought() == (1, T0 - STEP)
    clock.now += 0.5  # at speed 2: one second of the recording
    assert p.state().time_ns == T0 - STEP + 10**9 + 10 * STEP  # the clock the viewer sees
    p.loop(10 * STEP, STEP)
    assert p.offset_ns == 20 * STEP
    assert p.due_in(T0) == pytest.approx(STEP / 1e9 / 2.0)  # the lead, at speed 2
    p.seek(T0 + 3 * STEP)  # a client's seek: to a time of the recording
    assert p.offset_ns == 0 and p.state().time_ns == T0 + 3 * STEP


def _summary_of(tmp_path: Path, write: Callable[[McapOutput], None]) -> Summary:
    from mcapfuse.recording.read import open_binary, read_summary

    path = tmp_path / "r.mcap"
    with McapOutput(path) as out:
        write(out)
    with open_binary(path) as f:
        return read_summary(f, path)


def test_restamp_moves_every_set_stamp_and_leaves_zero_and_other_channels(
    tmp_path: Path,
) -> None:
    from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
    from foxglove_schemas_protobuf.Vector3_pb2 import Vector3

    from mcapfuse.live.restamp import restamp_for

    notes = ImageAnnotations()
    notes.points.add().timestamp.FromNanoseconds(1_900_000_000)  # 1.9 s
    notes.points.add()  # no stamp set: stays unset
    notes.circles.add().timestamp.FromNanoseconds(0)  # 0: "always", stays 0
    notes.texts.add().timestamp.FromNanoseconds(5)

    def write(out: McapOutput) -> None:
        out.write("/notes", notes, T0)
        out.write("/v", Vector3(x=1.0), T0)

    summary = _summary_of(tmp_path, write)
    restamp, why = restamp_for(summary)
    assert restamp is not None and why == ""
    ids = {c.topic: cid for cid, c in summary.channels.items()}
    moved = ImageAnnotations.FromString(
        restamp.shift(ids["/notes"], notes.SerializeToString(), 300_000_000)
    )
    # By hand: 1.9 s + 0.3 s = 2 s + 200_000_000 ns (the nanoseconds carry into seconds).
    stamp = moved.points[0].timestamp
    assert (stamp.seconds, stamp.nanos) == (2, 200_000_000)
    assert not moved.points[1].HasField("timestamp")
    assert moved.circles[0].timestamp.ToNanoseconds() == 0
    assert moved.texts[0].timestamp.ToNanoseconds() == 300_000_005
    vector = Vector3(x=1.0).SerializeToString()
    assert restamp.shift(ids["/v"], vector, 300_000_000) is vector  # no stamp in it


def test_restamp_refuses_a_recording_with_a_channel_in_another_encoding(tmp_path: Path) -> None:
    from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations

    from mcapfuse.live.restamp import restamp_for

    schema = Schema(id=1, name="counter", encoding="jsonschema", data=b'{"type": "object"}')

    def write(out: McapOutput) -> None:
        out.write("/notes", ImageAnnotations(), T0)
        out.write_raw("/counter", "json", schema, b'{"frame": 1}', T0, T0)

    assert restamp_for(_summary_of(tmp_path, write)) == (None, "/counter (json)")
