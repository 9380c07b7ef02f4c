import datetime

from google.protobuf import timestamp_pb2 as _timestamp_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class AnomalyScore(_message.Message):
    __slots__ = ("timestamp", "frame_index", "camera_topic", "score", "is_anomaly", "threshold", "feature_set", "model", "reasons", "deviation", "deviation_threshold", "rule", "normal", "drive_deviation", "drive_reasons", "drive_frames", "lost_lidars")
    TIMESTAMP_FIELD_NUMBER: _ClassVar[int]
    FRAME_INDEX_FIELD_NUMBER: _ClassVar[int]
    CAMERA_TOPIC_FIELD_NUMBER: _ClassVar[int]
    SCORE_FIELD_NUMBER: _ClassVar[int]
    IS_ANOMALY_FIELD_NUMBER: _ClassVar[int]
    THRESHOLD_FIELD_NUMBER: _ClassVar[int]
    FEATURE_SET_FIELD_NUMBER: _ClassVar[int]
    MODEL_FIELD_NUMBER: _ClassVar[int]
    REASONS_FIELD_NUMBER: _ClassVar[int]
    DEVIATION_FIELD_NUMBER: _ClassVar[int]
    DEVIATION_THRESHOLD_FIELD_NUMBER: _ClassVar[int]
    RULE_FIELD_NUMBER: _ClassVar[int]
    NORMAL_FIELD_NUMBER: _ClassVar[int]
    DRIVE_DEVIATION_FIELD_NUMBER: _ClassVar[int]
    DRIVE_REASONS_FIELD_NUMBER: _ClassVar[int]
    DRIVE_FRAMES_FIELD_NUMBER: _ClassVar[int]
    LOST_LIDARS_FIELD_NUMBER: _ClassVar[int]
    timestamp: _timestamp_pb2.Timestamp
    frame_index: int
    camera_topic: str
    score: float
    is_anomaly: bool
    threshold: float
    feature_set: str
    model: str
    reasons: _containers.RepeatedScalarFieldContainer[str]
    deviation: float
    deviation_threshold: float
    rule: str
    normal: str
    drive_deviation: float
    drive_reasons: _containers.RepeatedScalarFieldContainer[str]
    drive_frames: int
    lost_lidars: _containers.RepeatedScalarFieldContainer[str]
    def __init__(self, timestamp: _Optional[_Union[datetime.datetime, _timestamp_pb2.Timestamp, _Mapping]] = ..., frame_index: _Optional[int] = ..., camera_topic: _Optional[str] = ..., score: _Optional[float] = ..., is_anomaly: _Optional[bool] = ..., threshold: _Optional[float] = ..., feature_set: _Optional[str] = ..., model: _Optional[str] = ..., reasons: _Optional[_Iterable[str]] = ..., deviation: _Optional[float] = ..., deviation_threshold: _Optional[float] = ..., rule: _Optional[str] = ..., normal: _Optional[str] = ..., drive_deviation: _Optional[float] = ..., drive_reasons: _Optional[_Iterable[str]] = ..., drive_frames: _Optional[int] = ..., lost_lidars: _Optional[_Iterable[str]] = ...) -> None: ...
