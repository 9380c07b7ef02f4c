"""Decode MCAP messages into typed frames, through a registry keyed by encoding and schema.

`decoder_for(schema_name, message_encoding, schema_encoding)` answers a `Decoder` (a
callable taking the reader's `(schema, channel, message)`) or None, and `kind_of(name)`
classifies a channel from the summary alone. Supported, without ROS installed:

- Foxglove protobuf (`protobuf`): PointCloud, CompressedImage, RawImage,
  CameraCalibration, FrameTransform, FrameTransforms, SceneUpdate (its cubes, as boxes).
- ROS 2 (`cdr`, schemas in `ros2msg`): sensor_msgs PointCloud2, Image, CompressedImage,
  CameraInfo, tf2_msgs TFMessage, and vision_msgs Detection3DArray.
- ROS 1 (`ros1`, schemas in `ros1msg`): the same ROS types, when the optional
  mcap-ros1-support package is installed.

Time is integer nanoseconds from the message's own stamp (the log time when the stamp
is zero). Bad payloads raise RecordingError naming the topic.

By message family: `pointcloud`, `image`, `calibration`, `transforms`, `boxes` (each a
converter per schema from a deserialised message), `common` (times, frames, errors
they share); the encoding families, the registry and its lookups are here.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from typing import Any, Literal, NamedTuple, Protocol, TypeAlias

from google.protobuf.message import DecodeError
from mcap.decoder import DecoderFactory as McapDecoderFactory
from mcap.exceptions import McapError
from mcap.records import Channel, Message, Schema
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory
from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory

from ...errors import RecordingError
from ...types import Boxes, Calibration, Image, PointCloud, Transform
from .boxes import foxglove_scene_update, ros_detection3d_array
from .calibration import foxglove_camera_calibration, ros_camera_info
from .common import topic_error
from .image import foxglove_compressed_image, foxglove_raw_image, ros_compressed_image, ros_image
from .pointcloud import (
    FOXGLOVE_NUMERIC,
    INTENSITY_NAMES,
    ROS_DATATYPE,
    foxglove_point_cloud,
    ros_point_cloud2,
)
from .transforms import foxglove_frame_transform, foxglove_frame_transforms, ros_tf_message

__all__ = [
    "FOXGLOVE_NUMERIC",
    "INTENSITY_NAMES",
    "ROS_DATATYPE",
    "Decoded",
    "Decoder",
    "Kind",
    "decode_message",
    "decoder_for",
    "kind_of",
]

Kind = Literal["pointcloud", "image", "calibration", "transforms", "boxes"]

Decoded: TypeAlias = PointCloud | Image | Calibration | list[Transform] | Boxes
"""What a decoder returns: one frame, every transform of a transforms message, or the
boxes of a boxes message."""


class Decoder(Protocol):
    """Turn one MCAP message into a typed frame; raise RecordingError on bad data."""

    def __call__(self, schema: Schema, channel: Channel, message: Message) -> Decoded: ...


# -- message deserialisers, one family per message encoding ----------------------------


class _Family(NamedTuple):
    schema_encoding: str
    factory: Callable[[], McapDecoderFactory]


_FAMILIES: dict[str, _Family] = {
    "protobuf": _Family("protobuf", ProtobufDecoderFactory),
    "cdr": _Family("ros2msg", Ros2DecoderFactory),
}
try:  # ROS 1 is optional: mcap-ros1-support brings its own vendored genpy
    from mcap_ros1.decoder import (  # type: ignore[import-not-found,unused-ignore]
        DecoderFactory as Ros1DecoderFactory,
    )
except ImportError:
    pass
else:
    _FAMILIES["ros1"] = _Family("ros1msg", Ros1DecoderFactory)

_DESERIALISE_ERRORS = (DecodeError, McapError, struct.error, ValueError, IndexError, EOFError)

# Keyed by the schema's content, not its id: ids are only unique within one file, and
# this cache outlives readers. The reader hands the same Schema object with every
# message, and bytes cache their hash, so the lookup costs next to nothing.
_deserialisers: dict[tuple[str, str, bytes], Callable[[bytes], Any]] = {}


def _deserialiser(schema: Schema, channel: Channel) -> Callable[[bytes], Any]:
    key = (channel.message_encoding, schema.name, schema.data)
    deserialise = _deserialisers.get(key)
    if deserialise is None:
        family = _FAMILIES[channel.message_encoding]
        try:
            deserialise = family.factory().decoder_for(channel.message_encoding, schema)
        except (McapError, DecodeError, ValueError, KeyError) as err:
            raise RecordingError(
                f"topic {channel.topic!r}: cannot parse the {schema.encoding} schema "
                f"{schema.name!r}: {err}"
            ) from err
        if deserialise is None:
            raise RecordingError(
                f"topic {channel.topic!r}: expected a {family.schema_encoding} schema for "
                f"{channel.message_encoding} messages, found {schema.encoding!r}"
            )
        _deserialisers[key] = deserialise
    return deserialise


# -- the registry --------------------------------------------------------------------

_Converter: TypeAlias = Callable[[Any, str, int], Decoded]
"""(deserialised message, topic, log time in ns) -> frame(s)."""

_FOXGLOVE: dict[str, tuple[Kind, _Converter]] = {
    "foxglove.PointCloud": ("pointcloud", foxglove_point_cloud),
    "foxglove.CompressedImage": ("image", foxglove_compressed_image),
    "foxglove.RawImage": ("image", foxglove_raw_image),
    "foxglove.CameraCalibration": ("calibration", foxglove_camera_calibration),
    "foxglove.FrameTransform": ("transforms", foxglove_frame_transform),
    "foxglove.FrameTransforms": ("transforms", foxglove_frame_transforms),
    "foxglove.SceneUpdate": ("boxes", foxglove_scene_update),
}

# ROS types as (package, type); ROS 2 names them "pkg/msg/Type", ROS 1 "pkg/Type".
_ROS: dict[tuple[str, str], tuple[Kind, _Converter]] = {
    ("sensor_msgs", "PointCloud2"): ("pointcloud", ros_point_cloud2),
    ("sensor_msgs", "Image"): ("image", ros_image),
    ("sensor_msgs", "CompressedImage"): ("image", ros_compressed_image),
    ("sensor_msgs", "CameraInfo"): ("calibration", ros_camera_info),
    ("tf2_msgs", "TFMessage"): ("transforms", ros_tf_message),
    ("tf", "tfMessage"): ("transforms", ros_tf_message),  # ROS 1 tf, same layout
    ("vision_msgs", "Detection3DArray"): ("boxes", ros_detection3d_array),
}

_REGISTRY: dict[tuple[str, str], tuple[Kind, _Converter]] = {
    **{("protobuf", name): entry for name, entry in _FOXGLOVE.items()},
    **{("cdr", f"{pkg}/msg/{typ}"): entry for (pkg, typ), entry in _ROS.items()},
    **{("ros1", f"{pkg}/{typ}"): entry for (pkg, typ), entry in _ROS.items()},
}

_KINDS: dict[str, Kind] = {name: kind for (_, name), (kind, _) in _REGISTRY.items()}


class _RegistryDecoder:
    """Deserialise with the family's factory (cached per schema), then convert."""

    def __init__(self, schema_name: str, convert: _Converter) -> None:
        self._schema_name = schema_name
        self._convert = convert

    def __call__(self, schema: Schema, channel: Channel, message: Message) -> Decoded:
        topic = channel.topic
        deserialise = _deserialiser(schema, channel)
        try:
            msg = deserialise(message.data)
        except _DESERIALISE_ERRORS as err:
            raise topic_error(
                topic,
                f"cannot decode {schema.name} message at log time {message.log_time}: {err}",
            ) from err
        try:
            return self._convert(msg, topic, int(message.log_time))
        except AttributeError as err:  # a schema of that name with other fields
            raise topic_error(
                topic, f"message does not have the fields of {schema.name}: {err}"
            ) from err

    def __repr__(self) -> str:
        return f"<Decoder {self._schema_name}>"


def kind_of(schema_name: str) -> Kind | None:
    """Return what a channel of this schema holds, or None when no decoder knows it.

    Accepts Foxglove names ("foxglove.PointCloud"), ROS 2 names
    ("sensor_msgs/msg/PointCloud2") and ROS 1 names ("sensor_msgs/PointCloud2").
    """
    return _KINDS.get(schema_name)


def decoder_for(schema_name: str, message_encoding: str, schema_encoding: str) -> Decoder | None:
    """Return the decoder for messages of this schema and encoding, or None.

    None when the schema is not one we decode, or the encodings are not a pair we can
    read (e.g. `ros2idl` schemas, or `ros1` without mcap-ros1-support installed).
    """
    family = _FAMILIES.get(message_encoding)
    entry = _REGISTRY.get((message_encoding, schema_name))
    if family is None or entry is None or schema_encoding != family.schema_encoding:
        return None
    return _RegistryDecoder(schema_name, entry[1])


def decode_message(schema: Schema | None, channel: Channel, message: Message) -> Decoded | None:
    """Decode one message as a reader yields it, or return None when no decoder fits.

    Raises RecordingError when a decoder fits but the message is malformed.
    """
    if schema is None:
        return None
    decoder = decoder_for(schema.name, channel.message_encoding, schema.encoding)
    return None if decoder is None else decoder(schema, channel, message)
