"""Errors of mcapfuse: one root, a few kinds, messages that say what was expected."""

from __future__ import annotations

__all__ = [
    "CalibrationError",
    "KittiFormatError",
    "McapfuseError",
    "ModelError",
    "RecordingError",
    "StorageError",
    "UsageError",
]


class McapfuseError(Exception):
    """Root of every error mcapfuse raises on bad input; the CLI prints it as one line."""


class UsageError(McapfuseError):
    """An option or argument is wrong (existing output without --force, bad range...)."""


class KittiFormatError(McapfuseError):
    """A KITTI folder or file is missing, empty or malformed."""


class CalibrationError(McapfuseError):
    """Calibration is missing, incomplete or inconsistent."""


class RecordingError(McapfuseError):
    """An MCAP recording cannot be read, or lacks the channels a command needs."""


class ModelError(McapfuseError):
    """An anomaly model file is missing, truncated, or does not fit the recording."""


class StorageError(McapfuseError):
    """A URL cannot be read or written: missing bucket or key, access denied, an
    endpoint that does not answer, or a storage library that is not installed."""
