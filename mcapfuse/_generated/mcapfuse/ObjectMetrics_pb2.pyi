import datetime

from google.protobuf import timestamp_pb2 as _timestamp_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class ObjectCount(_message.Message):
    __slots__ = ("id", "label", "points_in_box", "points_in_camera", "distance_m")
    ID_FIELD_NUMBER: _ClassVar[int]
    LABEL_FIELD_NUMBER: _ClassVar[int]
    POINTS_IN_BOX_FIELD_NUMBER: _ClassVar[int]
    POINTS_IN_CAMERA_FIELD_NUMBER: _ClassVar[int]
    DISTANCE_M_FIELD_NUMBER: _ClassVar[int]
    id: str
    label: str
    points_in_box: int
    points_in_camera: int
    distance_m: float
    def __init__(self, id: _Optional[str] = ..., label: _Optional[str] = ..., points_in_box: _Optional[int] = ..., points_in_camera: _Optional[int] = ..., distance_m: _Optional[float] = ...) -> None: ...

class ObjectMetrics(_message.Message):
    __slots__ = ("timestamp", "frame_index", "camera_topic", "lidar_topic", "boxes_topic", "objects")
    TIMESTAMP_FIELD_NUMBER: _ClassVar[int]
    FRAME_INDEX_FIELD_NUMBER: _ClassVar[int]
    CAMERA_TOPIC_FIELD_NUMBER: _ClassVar[int]
    LIDAR_TOPIC_FIELD_NUMBER: _ClassVar[int]
    BOXES_TOPIC_FIELD_NUMBER: _ClassVar[int]
    OBJECTS_FIELD_NUMBER: _ClassVar[int]
    timestamp: _timestamp_pb2.Timestamp
    frame_index: int
    camera_topic: str
    lidar_topic: str
    boxes_topic: str
    objects: _containers.RepeatedCompositeFieldContainer[ObjectCount]
    def __init__(self, timestamp: _Optional[_Union[datetime.datetime, _timestamp_pb2.Timestamp, _Mapping]] = ..., frame_index: _Optional[int] = ..., camera_topic: _Optional[str] = ..., lidar_topic: _Optional[str] = ..., boxes_topic: _Optional[str] = ..., objects: _Optional[_Iterable[_Union[ObjectCount, _Mapping]]] = ...) -> None: ...
