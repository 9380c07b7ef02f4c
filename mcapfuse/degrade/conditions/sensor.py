"""Sensor faults at the message level: dropout (messages lost) and desync (the LiDAR's
stamps shifted off the camera's clock). The data of the messages kept stay as recorded."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import ClassVar

from .base import Condition, Parameter, Params, Sensor, topic_list

__all__ = ["DESYNC", "DROPOUT", "DesyncParams", "DropoutParams"]


@dataclass(frozen=True)
class DropoutParams(Params):
    """The probability (0..1) a message is lost, and which sensors' messages may be."""

    condition: ClassVar[str] = "dropout"

    probability: float
    lidar: bool
    camera: bool

    def __post_init__(self) -> None:
        self.within("probability", 0.0, 1.0)


class _Dropout(Condition[DropoutParams]):
    """
    dropout: sensor messages lost (a saturated link, a driver restart, a full disk).

    Model. Each LiDAR scan and camera image message of a degraded frame is dropped,
    independently, with probability `probability`; calibrations and transforms stay.

    Severity s -> parameters. probability = s. Parameters: probability, sensor (lidar:
    every LiDAR degraded, camera, or both; default both; or the topics of some LiDARs of
    several, joined by "+", e.g. sensor=/lidar_right/points or
    sensor=/lidar_left/points+/lidar_right/points: those alone lose scans). The label
    records what was lost: dropped_lidar and dropped_images, the counts in that frame,
    and the condition's topics, those that lost a message.
    """

    name = "dropout"
    parameters: Mapping[str, Parameter] = MappingProxyType(
        {
            "probability": Parameter("probability a message is lost", minimum=0, maximum=1),
            "sensor": Parameter(
                "which messages (or LiDAR topics joined by +)",
                "both",
                choices=("lidar", "camera", "both"),
                topics=True,
            ),
        }
    )

    def requires(self, options: Mapping[str, float | str]) -> tuple[bool, bool]:
        sensor = self.choice(options, "sensor")
        return sensor == "camera", sensor == "lidar" or bool(self.lidar_topics(options))

    def lidar_topics(self, options: Mapping[str, float | str]) -> tuple[str, ...]:
        return topic_list(self.choice(options, "sensor"))

    def physical(self, severity: float, options: Mapping[str, float | str]) -> DropoutParams:
        sensor = self.choice(options, "sensor")
        return DropoutParams(
            probability=self.option(options, "probability", severity),
            lidar=sensor in ("lidar", "both") or bool(self.lidar_topics(options)),
            camera=sensor in ("camera", "both"),
        )

    def drop_probability(self, p: DropoutParams, sensor: Sensor) -> float:
        return p.probability * float(p.lidar if sensor == "lidar" else p.camera)


@dataclass(frozen=True)
class DesyncParams(Params):
    """How much later the LiDAR's messages are stamped, ms (-10 000..10 000)."""

    condition: ClassVar[str] = "desync"

    offset_ms: float

    def __post_init__(self) -> None:
        self.within("offset_ms", -10_000.0, 10_000.0)


class _Desync(Condition[DesyncParams]):
    """
    desync: the LiDAR's clock runs off the camera's (a lost PTP sync, a driver delay).

    Model. Every LiDAR message of a degraded frame is stamped offset_ms later (earlier
    when negative): its log time, publish time and header stamp move together, the data
    stay. A pass that pairs scans with images by time then pairs the wrong ones, or
    none.

    Severity s -> parameters. offset_ms = 100 s (s = 1: one KITTI scan period).
    Parameter: offset_ms (replaces the mapping, any sign, |offset| <= 10 s).
    """

    name = "desync"
    needs_lidar = True
    parameters: Mapping[str, Parameter] = MappingProxyType(
        {
            "offset_ms": Parameter("stamp shift, milliseconds", minimum=-10_000, maximum=10_000),
        }
    )

    def physical(self, severity: float, options: Mapping[str, float | str]) -> DesyncParams:
        return DesyncParams(offset_ms=self.option(options, "offset_ms", 100.0 * severity))

    def shift_ns(self, p: DesyncParams) -> int:
        return round(p.offset_ms * 1e6)


DROPOUT = _Dropout()
"""The dropout condition."""

DESYNC = _Desync()
"""The desync condition."""
