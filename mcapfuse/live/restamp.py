"""Move the times inside a recording's messages: what `serve --loop` sends on each pass.

A looping `serve` plays each pass later on one clock rather than jumping back to the
start (mcapfuse/live/playback.py says why). The viewers match what they draw by the
stamps inside the messages, not by the time they received them: the Image panel pairs
an image with the annotations of the same stamp, the 3D panel places a point cloud with
the transform at the cloud's stamp. So every stamp inside a message must move with the
clock: for protobuf, each set `google.protobuf.Timestamp` field at any depth (the
foxglove schemas' and ours). A stamp of 0 is left as it is: it says "always" (a static
transform), not a time. Other encodings (a ROS 2 bag's CDR, JSON) are not read here.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from google.protobuf.descriptor import Descriptor, FieldDescriptor
from mcap.exceptions import McapError
from mcap.records import Schema
from mcap.summary import Summary
from mcap_protobuf.decoder import DecoderFactory

__all__ = ["Restamp", "restamp_for"]

_TIMESTAMP = "google.protobuf.Timestamp"
_NS = 1_000_000_000

# Per message type, its fields that are or hold a Timestamp: (field, is a Timestamp).
_Paths = list[tuple[FieldDescriptor, bool]]


class Restamp:
    """Add a time to every stamp inside the messages of a recording's protobuf channels.

    Build it with `restamp_for`. `shift(channel_id, data, offset_ns)` returns the message
    with each set Timestamp field moved `offset_ns` later (bytes as they were for a
    channel whose schema holds no Timestamp, or an offset of 0).
    """

    def __init__(self) -> None:
        self._parsers: dict[int, Callable[[bytes], Any]] = {}
        self._paths: dict[str, _Paths] = {}

    def add(self, channel_id: int, parse: Callable[[bytes], Any]) -> None:
        """Move the stamps of `channel_id`'s messages, read with `parse` (bytes -> message),
        unless its type holds no Timestamp."""
        if self._paths_of(parse(b"").DESCRIPTOR):
            self._parsers[channel_id] = parse

    def shift(self, channel_id: int, data: bytes, offset_ns: int) -> bytes:
        parse = self._parsers.get(channel_id)
        if parse is None or offset_ns == 0:
            return data
        message = parse(data)
        self._shift(message, offset_ns)
        return bytes(message.SerializeToString())

    def _shift(self, message: Any, offset_ns: int) -> None:
        for field, is_stamp in self._paths_of(message.DESCRIPTOR):
            if field.is_repeated:
                values = list(getattr(message, field.name))
            elif message.HasField(field.name):
                values = [getattr(message, field.name)]
            else:
                continue
            for value in values:
                if not is_stamp:
                    self._shift(value, offset_ns)
                elif value.seconds or value.nanos:
                    total = value.seconds * _NS + value.nanos + offset_ns
                    value.seconds, value.nanos = divmod(total, _NS)

    def _paths_of(self, descriptor: Descriptor) -> _Paths:
        """Return the fields of a message type that are, or lead to, a Timestamp."""
        known = self._paths.get(descriptor.full_name)
        if known is None:
            known = self._paths[descriptor.full_name] = []  # a type that holds itself ends here
            known.extend(
                (f, f.message_type.full_name == _TIMESTAMP)
                for f in descriptor.fields
                if f.message_type is not None
                and not f.message_type.GetOptions().map_entry
                and (f.message_type.full_name == _TIMESTAMP or self._paths_of(f.message_type))
            )
        return known


def restamp_for(summary: Summary) -> tuple[Restamp | None, str]:
    """Return a Restamp for the channels of `summary`, or None and the first channel (topic
    and encoding) whose stamps it cannot move: one not in protobuf, or whose schema does
    not build."""
    factory = DecoderFactory()
    restamp = Restamp()
    for cid, channel in sorted(summary.channels.items()):
        schema: Schema | None = summary.schemas.get(channel.schema_id)
        what = f"{channel.topic} ({channel.message_encoding or 'no encoding'})"
        try:
            parse = factory.decoder_for(channel.message_encoding, schema)
        except (McapError, ValueError, TypeError, KeyError):
            parse = None
        if parse is None:
            return None, what
        restamp.add(cid, parse)
    return restamp, ""
