"""The Foxglove WebSocket protocol's wire format, as the `auto` backend speaks it.

The spec is foxglove/ws-protocol's docs/spec.md (subprotocol `foxglove.websocket.v1`);
`foxglove.sdk.v1`, which foxglove-sdk servers require, is the same protocol today: the
same JSON text messages (`op` names the message) and binary messages (the first byte is
the opcode). This module builds the server's messages and reads the client's; it knows
nothing of connections or threads.

Playback control (the `playbackControl` capability) is defined by foxglove-sdk
(rust/foxglove/src/protocol/common: client/playback_control_request.rs and
server/playback_state.rs), the same bytes on both subprotocols: the client's
PlaybackControlRequest is binary opcode 0x03 (command u8: 0 play, 1 pause; speed f32;
had-seek u8; seek time u64 ns; request id: u32 length + UTF-8), the server's
PlaybackState binary opcode 0x05 (status u8: 0 playing, 1 paused, 2 buffering, 3 ended;
current time u64 ns; speed f32; did-seek u8; request id: u32 length + UTF-8, empty when
not an answer), all little-endian. serverInfo then carries `dataStartTime` and
`dataEndTime` as {"sec", "nsec"}.
"""

from __future__ import annotations

import base64
import json
import struct
from dataclasses import dataclass
from typing import Any

from mcap.records import Schema

__all__ = [
    "ERROR",
    "INFO",
    "PLAYBACK_CONTROL",
    "SUBPROTOCOLS",
    "WARNING",
    "ChannelSpec",
    "ClientRequest",
    "PlaybackRequest",
    "PlaybackState",
    "Subscribe",
    "Unsubscribe",
    "Unsupported",
    "advertise",
    "channel",
    "message_data",
    "parse_binary",
    "parse_request",
    "playback_state",
    "schema_fields",
    "server_info",
    "status",
    "time_message",
]

SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")
"""The subprotocols the `auto` backend accepts, preferred first."""

# Binary opcodes the server sends, and the client's.
MESSAGE_DATA = 0x01
TIME = 0x02
PLAYBACK_STATE = 0x05
PLAYBACK_CONTROL_REQUEST = 0x03
PLAYBACK_CONTROL = "playbackControl"
"""The capability of a server that answers playback control requests."""
STATUS_CODES = {"playing": 0, "paused": 1, "buffering": 2, "ended": 3}
COMMANDS = {0: "play", 1: "pause"}
# Status levels.
INFO, WARNING, ERROR = 0, 1, 2
# Encodings whose schemas are binary: the protocol carries them base64-encoded.
_BINARY_SCHEMAS = {"protobuf", "flatbuffer"}
# Bytes before the payload of a message data message: opcode, subscription id, log time.
_DATA_HEADER = struct.Struct("<BIQ")
_TIME = struct.Struct("<BQ")
_REQUEST = struct.Struct("<BfBQI")  # command, speed, had seek, seek time, request id length
_STATE = struct.Struct("<BBQfBI")  # opcode, status, time, speed, did seek, request id length


@dataclass(frozen=True)
class ChannelSpec:
    """A channel as advertised: topic, message encoding and schema."""

    topic: str
    message_encoding: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes


def schema_fields(schema: Schema | None) -> tuple[str, str, bytes]:
    """Return an MCAP schema's (name, encoding, data); empty for a schemaless channel."""
    if schema is None:
        return "", "", b""
    return schema.name, schema.encoding, bytes(schema.data)


def channel(channel_id: int, spec: ChannelSpec) -> dict[str, Any]:
    """Return the advertisement of one channel (an element of advertise's `channels`)."""
    schema = (
        base64.b64encode(spec.schema_data).decode("ascii")
        if spec.schema_encoding in _BINARY_SCHEMAS
        else spec.schema_data.decode("utf-8", errors="replace")
    )
    return {
        "id": channel_id,
        "topic": spec.topic,
        "encoding": spec.message_encoding,
        "schemaName": spec.schema_name,
        "schema": schema,
        "schemaEncoding": spec.schema_encoding,
    }


def server_info(
    name: str,
    capabilities: list[str],
    session_id: str,
    data_range: tuple[int, int] | None = None,
) -> str:
    """Return the serverInfo message, the first a client receives; `data_range` (first and
    last time, ns) is the recording's span, which playback control requires."""
    info: dict[str, Any] = {
        "op": "serverInfo",
        "name": name,
        "capabilities": capabilities,
        "metadata": {"fg-library": "mcapfuse"},
        "sessionId": session_id,
    }
    if data_range is not None:
        info["dataStartTime"] = _sec_nsec(data_range[0])
        info["dataEndTime"] = _sec_nsec(data_range[1])
    return json.dumps(info)


def _sec_nsec(time_ns: int) -> dict[str, int]:
    return {"sec": time_ns // 1_000_000_000, "nsec": time_ns % 1_000_000_000}


def advertise(channels: list[dict[str, Any]]) -> str:
    """Return an advertise message for `channels` (each built by `channel`)."""
    return json.dumps({"op": "advertise", "channels": channels})


def status(level: int, message: str) -> str:
    """Return a status message (level INFO, WARNING or ERROR) shown to the user."""
    return json.dumps({"op": "status", "level": level, "message": message})


def message_data(subscription_id: int, log_time_ns: int, data: bytes) -> bytes:
    """Return a message data message: one message for one of a client's subscriptions."""
    return _DATA_HEADER.pack(MESSAGE_DATA, subscription_id, log_time_ns) + data


def time_message(time_ns: int) -> bytes:
    """Return a time message: the server's (playback) time, for the time capability."""
    return _TIME.pack(TIME, time_ns)


def is_time(message: str | bytes) -> bool:
    """Return whether a server message is a time message (time_message's)."""
    return isinstance(message, bytes) and len(message) == _TIME.size and message[0] == TIME


@dataclass(frozen=True)
class PlaybackRequest:
    """A client's PlaybackControlRequest: "play" or "pause", at `speed`, after a seek to
    `seek_ns` (None: no seek); answered with a PlaybackState carrying `request_id`."""

    command: str
    speed: float
    seek_ns: int | None
    request_id: str


@dataclass(frozen=True)
class PlaybackState:
    """The server's PlaybackState: status ("playing", "paused", "buffering" or "ended"),
    time (ns), speed, whether a seek (a jump in time) made it, and the request it answers
    (None when the playback changed by itself, e.g. at the end)."""

    status: str
    time_ns: int
    speed: float
    did_seek: bool
    request_id: str | None


def parse_binary(data: bytes) -> PlaybackRequest:
    """Read a client's binary message; only PlaybackControlRequest is one the server reads.

    Raises ValueError for another opcode, a short message, an unknown command or a
    request id that is not UTF-8.
    """
    if not data or data[0] != PLAYBACK_CONTROL_REQUEST:
        opcode = f"0x{data[0]:02x}" if data else "none"
        raise ValueError(f"unsupported binary message (opcode {opcode})")
    if len(data) < 1 + _REQUEST.size:
        raise ValueError("PlaybackControlRequest too short")
    command, speed, had_seek, seek_ns, id_len = _REQUEST.unpack_from(data, 1)
    request_id = data[1 + _REQUEST.size :]
    if command not in COMMANDS:
        raise ValueError(f"PlaybackControlRequest with unknown command {command}")
    if len(request_id) < id_len:
        raise ValueError("PlaybackControlRequest too short for its request id")
    try:
        rid = request_id[:id_len].decode("utf-8")
    except UnicodeDecodeError as err:
        raise ValueError("PlaybackControlRequest request id is not UTF-8") from err
    return PlaybackRequest(COMMANDS[command], speed, seek_ns if had_seek else None, rid)


def playback_state(state: PlaybackState) -> bytes:
    """Return a PlaybackState message."""
    rid = (state.request_id or "").encode("utf-8")
    head = _STATE.pack(
        PLAYBACK_STATE,
        STATUS_CODES[state.status],
        state.time_ns,
        state.speed,
        int(state.did_seek),
        len(rid),
    )
    return head + rid


@dataclass(frozen=True)
class Subscribe:
    """A subscribe request: each entry as sent, with its (subscription id, channel id),
    or None when the entry is not a pair of integers (answered with an error status)."""

    subscriptions: list[tuple[Any, tuple[int, int] | None]]


@dataclass(frozen=True)
class Unsubscribe:
    """An unsubscribe request: the subscription ids to end."""

    subscription_ids: list[Any]


@dataclass(frozen=True)
class Unsupported:
    """A request with an op this server does not support."""

    op: Any


ClientRequest = Subscribe | Unsubscribe | Unsupported


def parse_request(text: str) -> ClientRequest:
    """Read a client's text message.

    Raises ValueError when it is not a JSON object with an `op` field.
    """
    try:
        request = json.loads(text)
        op = request["op"]
    except (ValueError, KeyError, TypeError) as err:
        raise ValueError("expected a JSON object with an 'op' field") from err
    if op == "subscribe":
        return Subscribe([(sub, _pair(sub)) for sub in request.get("subscriptions", [])])
    if op == "unsubscribe":
        return Unsubscribe(list(request.get("subscriptionIds", [])))
    return Unsupported(op)


def _pair(sub: Any) -> tuple[int, int] | None:
    try:
        return int(sub["id"]), int(sub["channelId"])
    except (KeyError, TypeError, ValueError):
        return None
