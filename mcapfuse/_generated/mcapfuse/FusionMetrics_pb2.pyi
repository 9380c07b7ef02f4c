import datetime

from google.protobuf import timestamp_pb2 as _timestamp_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class FusionMetrics(_message.Message):
    __slots__ = ("timestamp", "frame_index", "camera_topic", "lidar_topic", "n_total", "n_valid", "coverage_pct", "depth_rmse_m", "depth_mean_m", "sync_offset_ms", "coverage_near_pct", "coverage_mid_pct", "coverage_far_pct", "coverage_delta_pct", "n_nonfinite", "brightness_mean", "saturated_fraction", "contrast_rms", "sharpness", "dark_channel_mean", "intensity_mean", "near_return_fraction", "returns_near_fraction", "returns_mid_fraction", "returns_far_fraction", "edge_alignment", "extrinsic_error_deg", "calibration_suspect", "edge_alignment_peak", "extrinsic_confidence", "extrinsic_evidence", "extrinsic_error_at_limit", "alignment_edge_points", "image_edge_fraction", "alignment_scan_lines", "alignment_line_fraction", "deskew_applied", "deskew_max_correction_m", "deskew_sweep_ms", "lidars")
    TIMESTAMP_FIELD_NUMBER: _ClassVar[int]
    FRAME_INDEX_FIELD_NUMBER: _ClassVar[int]
    CAMERA_TOPIC_FIELD_NUMBER: _ClassVar[int]
    LIDAR_TOPIC_FIELD_NUMBER: _ClassVar[int]
    N_TOTAL_FIELD_NUMBER: _ClassVar[int]
    N_VALID_FIELD_NUMBER: _ClassVar[int]
    COVERAGE_PCT_FIELD_NUMBER: _ClassVar[int]
    DEPTH_RMSE_M_FIELD_NUMBER: _ClassVar[int]
    DEPTH_MEAN_M_FIELD_NUMBER: _ClassVar[int]
    SYNC_OFFSET_MS_FIELD_NUMBER: _ClassVar[int]
    COVERAGE_NEAR_PCT_FIELD_NUMBER: _ClassVar[int]
    COVERAGE_MID_PCT_FIELD_NUMBER: _ClassVar[int]
    COVERAGE_FAR_PCT_FIELD_NUMBER: _ClassVar[int]
    COVERAGE_DELTA_PCT_FIELD_NUMBER: _ClassVar[int]
    N_NONFINITE_FIELD_NUMBER: _ClassVar[int]
    BRIGHTNESS_MEAN_FIELD_NUMBER: _ClassVar[int]
    SATURATED_FRACTION_FIELD_NUMBER: _ClassVar[int]
    CONTRAST_RMS_FIELD_NUMBER: _ClassVar[int]
    SHARPNESS_FIELD_NUMBER: _ClassVar[int]
    DARK_CHANNEL_MEAN_FIELD_NUMBER: _ClassVar[int]
    INTENSITY_MEAN_FIELD_NUMBER: _ClassVar[int]
    NEAR_RETURN_FRACTION_FIELD_NUMBER: _ClassVar[int]
    RETURNS_NEAR_FRACTION_FIELD_NUMBER: _ClassVar[int]
    RETURNS_MID_FRACTION_FIELD_NUMBER: _ClassVar[int]
    RETURNS_FAR_FRACTION_FIELD_NUMBER: _ClassVar[int]
    EDGE_ALIGNMENT_FIELD_NUMBER: _ClassVar[int]
    EXTRINSIC_ERROR_DEG_FIELD_NUMBER: _ClassVar[int]
    CALIBRATION_SUSPECT_FIELD_NUMBER: _ClassVar[int]
    EDGE_ALIGNMENT_PEAK_FIELD_NUMBER: _ClassVar[int]
    EXTRINSIC_CONFIDENCE_FIELD_NUMBER: _ClassVar[int]
    EXTRINSIC_EVIDENCE_FIELD_NUMBER: _ClassVar[int]
    EXTRINSIC_ERROR_AT_LIMIT_FIELD_NUMBER: _ClassVar[int]
    ALIGNMENT_EDGE_POINTS_FIELD_NUMBER: _ClassVar[int]
    IMAGE_EDGE_FRACTION_FIELD_NUMBER: _ClassVar[int]
    ALIGNMENT_SCAN_LINES_FIELD_NUMBER: _ClassVar[int]
    ALIGNMENT_LINE_FRACTION_FIELD_NUMBER: _ClassVar[int]
    DESKEW_APPLIED_FIELD_NUMBER: _ClassVar[int]
    DESKEW_MAX_CORRECTION_M_FIELD_NUMBER: _ClassVar[int]
    DESKEW_SWEEP_MS_FIELD_NUMBER: _ClassVar[int]
    LIDARS_FIELD_NUMBER: _ClassVar[int]
    timestamp: _timestamp_pb2.Timestamp
    frame_index: int
    camera_topic: str
    lidar_topic: str
    n_total: int
    n_valid: int
    coverage_pct: float
    depth_rmse_m: float
    depth_mean_m: float
    sync_offset_ms: float
    coverage_near_pct: float
    coverage_mid_pct: float
    coverage_far_pct: float
    coverage_delta_pct: float
    n_nonfinite: int
    brightness_mean: float
    saturated_fraction: float
    contrast_rms: float
    sharpness: float
    dark_channel_mean: float
    intensity_mean: float
    near_return_fraction: float
    returns_near_fraction: float
    returns_mid_fraction: float
    returns_far_fraction: float
    edge_alignment: float
    extrinsic_error_deg: float
    calibration_suspect: bool
    edge_alignment_peak: float
    extrinsic_confidence: float
    extrinsic_evidence: str
    extrinsic_error_at_limit: bool
    alignment_edge_points: int
    image_edge_fraction: float
    alignment_scan_lines: int
    alignment_line_fraction: float
    deskew_applied: bool
    deskew_max_correction_m: float
    deskew_sweep_ms: float
    lidars: _containers.RepeatedCompositeFieldContainer[LidarContribution]
    def __init__(self, timestamp: _Optional[_Union[datetime.datetime, _timestamp_pb2.Timestamp, _Mapping]] = ..., frame_index: _Optional[int] = ..., camera_topic: _Optional[str] = ..., lidar_topic: _Optional[str] = ..., n_total: _Optional[int] = ..., n_valid: _Optional[int] = ..., coverage_pct: _Optional[float] = ..., depth_rmse_m: _Optional[float] = ..., depth_mean_m: _Optional[float] = ..., sync_offset_ms: _Optional[float] = ..., coverage_near_pct: _Optional[float] = ..., coverage_mid_pct: _Optional[float] = ..., coverage_far_pct: _Optional[float] = ..., coverage_delta_pct: _Optional[float] = ..., n_nonfinite: _Optional[int] = ..., brightness_mean: _Optional[float] = ..., saturated_fraction: _Optional[float] = ..., contrast_rms: _Optional[float] = ..., sharpness: _Optional[float] = ..., dark_channel_mean: _Optional[float] = ..., intensity_mean: _Optional[float] = ..., near_return_fraction: _Optional[float] = ..., returns_near_fraction: _Optional[float] = ..., returns_mid_fraction: _Optional[float] = ..., returns_far_fraction: _Optional[float] = ..., edge_alignment: _Optional[float] = ..., extrinsic_error_deg: _Optional[float] = ..., calibration_suspect: _Optional[bool] = ..., edge_alignment_peak: _Optional[float] = ..., extrinsic_confidence: _Optional[float] = ..., extrinsic_evidence: _Optional[str] = ..., extrinsic_error_at_limit: _Optional[bool] = ..., alignment_edge_points: _Optional[int] = ..., image_edge_fraction: _Optional[float] = ..., alignment_scan_lines: _Optional[int] = ..., alignment_line_fraction: _Optional[float] = ..., deskew_applied: _Optional[bool] = ..., deskew_max_correction_m: _Optional[float] = ..., deskew_sweep_ms: _Optional[float] = ..., lidars: _Optional[_Iterable[_Union[LidarContribution, _Mapping]]] = ...) -> None: ...

class LidarContribution(_message.Message):
    __slots__ = ("lidar_topic", "paired", "n_total", "n_valid", "coverage_pct", "n_nonfinite", "sync_offset_ms", "intensity_mean", "near_return_fraction", "returns_near_fraction", "returns_mid_fraction", "returns_far_fraction")
    LIDAR_TOPIC_FIELD_NUMBER: _ClassVar[int]
    PAIRED_FIELD_NUMBER: _ClassVar[int]
    N_TOTAL_FIELD_NUMBER: _ClassVar[int]
    N_VALID_FIELD_NUMBER: _ClassVar[int]
    COVERAGE_PCT_FIELD_NUMBER: _ClassVar[int]
    N_NONFINITE_FIELD_NUMBER: _ClassVar[int]
    SYNC_OFFSET_MS_FIELD_NUMBER: _ClassVar[int]
    INTENSITY_MEAN_FIELD_NUMBER: _ClassVar[int]
    NEAR_RETURN_FRACTION_FIELD_NUMBER: _ClassVar[int]
    RETURNS_NEAR_FRACTION_FIELD_NUMBER: _ClassVar[int]
    RETURNS_MID_FRACTION_FIELD_NUMBER: _ClassVar[int]
    RETURNS_FAR_FRACTION_FIELD_NUMBER: _ClassVar[int]
    lidar_topic: str
    paired: bool
    n_total: int
    n_valid: int
    coverage_pct: float
    n_nonfinite: int
    sync_offset_ms: float
    intensity_mean: float
    near_return_fraction: float
    returns_near_fraction: float
    returns_mid_fraction: float
    returns_far_fraction: float
    def __init__(self, lidar_topic: _Optional[str] = ..., paired: _Optional[bool] = ..., n_total: _Optional[int] = ..., n_valid: _Optional[int] = ..., coverage_pct: _Optional[float] = ..., n_nonfinite: _Optional[int] = ..., sync_offset_ms: _Optional[float] = ..., intensity_mean: _Optional[float] = ..., near_return_fraction: _Optional[float] = ..., returns_near_fraction: _Optional[float] = ..., returns_mid_fraction: _Optional[float] = ..., returns_far_fraction: _Optional[float] = ...) -> None: ...
