"""What every condition shares: the frame's data types, its random draws, its parameters.

`Condition` is the base class of the registry's entries; `Params` the base of each
condition's physical parameters (a frozen dataclass per condition, checked when made);
`Parameter` a KEY=VALUE option a user may set; `Draw` the random numbers of one frame.
"""

from __future__ import annotations

import math
import zlib
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass, fields
from types import MappingProxyType
from typing import Any, ClassVar, Generic, Literal, NamedTuple, TypeVar

import numpy as np
import numpy.typing as npt

from ...errors import UsageError
from ...types import CameraModel, FloatArray

__all__ = [
    "Condition",
    "Draw",
    "F32Array",
    "Geometry",
    "Parameter",
    "Params",
    "Scan",
    "Sensor",
    "U8Image",
    "outside",
    "to_u8",
    "topic_list",
]

F32Array = npt.NDArray[np.float32]
U8Image = npt.NDArray[np.uint8]
Sensor = Literal["lidar", "camera"]


def to_u8(values: npt.NDArray[np.floating[Any]]) -> U8Image:
    """Return values rounded and clipped to 0..255, as uint8."""
    return np.asarray(np.clip(np.rint(values), 0, 255), dtype=np.uint8)


def outside(condition: str, key: str, value: float, minimum: float, maximum: float) -> UsageError:
    """Return the error of a parameter outside [minimum, maximum] (or not a number)."""
    return UsageError(f"condition {condition}: {key}={value:g} is outside {minimum:g}..{maximum:g}")


class Scan(NamedTuple):
    """A LiDAR scan being degraded.

    `data` (N, k) float32 with columns `fields` (x, y, z first, metres, sensor at the
    origin); `source` (N,) the row of the recorded scan each point comes from, -1 for an
    added point. `source` lets the writer keep the recorded bytes of every point and
    field a condition did not change.
    """

    data: F32Array
    fields: tuple[str, ...]
    source: npt.NDArray[np.intp]

    @classmethod
    def of(cls, data: npt.NDArray[np.float32], fields: tuple[str, ...]) -> Scan:
        """Return the scan of recorded points: every point its own source."""
        return cls(data, fields, np.arange(len(data), dtype=np.intp))

    def take(self, keep: npt.NDArray[np.bool_]) -> Scan:
        """Return the points where `keep` is true."""
        return Scan(self.data[keep], self.fields, self.source[keep])

    def column(self, name: str) -> int | None:
        """Return the column index of field `name`, or None."""
        return self.fields.index(name) if name in self.fields else None


class Geometry(NamedTuple):
    """Where the frame's camera looks from the LiDAR: its model and T_cam_lidar (4, 4)."""

    camera: CameraModel
    T_cam_lidar: FloatArray


@dataclass(frozen=True)
class Draw:
    """The random numbers of one condition on one frame and one stream (topic).

    `rng()` is seeded from (seed, frame index, condition, stream): the same for a frame
    whatever order frames are processed in. `layout()` is seeded from (seed, condition)
    alone, for what stays in place from frame to frame.
    """

    seed: int
    frame_index: int
    condition: str
    stream: str

    def rng(self) -> np.random.Generator:
        """Return a fresh Generator for this frame and stream."""
        return _generator(self.seed, self.frame_index, self.condition, self.stream)

    def layout(self) -> np.random.Generator:
        """Return a fresh Generator that is the same on every frame and stream."""
        return _generator(self.seed, self.condition, "layout")


def _generator(*parts: int | str) -> np.random.Generator:
    words = [p if isinstance(p, int) else zlib.crc32(p.encode()) for p in parts]
    return np.random.default_rng(np.random.SeedSequence(words))


def topic_list(text: str) -> tuple[str, ...]:
    """Return the topics of a "+"-joined list ("/a/points+/b/points"), in order, or ()
    when `text` is not one (a part that does not start with "/", or one given twice)."""
    parts = tuple(part.strip() for part in text.split("+"))
    if not all(part.startswith("/") for part in parts) or len(set(parts)) != len(parts):
        return ()
    return parts


@dataclass(frozen=True)
class Parameter:
    """A parameter a user may set with KEY=VALUE.

    `default` None means the severity maps to it; `choices` makes it a word (or, with
    `topics`, one or several topics: names starting with "/", joined by "+", e.g.
    "/a/points+/b/points"), else a number within [`minimum`, `maximum`].
    """

    doc: str
    default: float | str | None = None
    choices: tuple[str, ...] = ()
    minimum: float = -math.inf
    maximum: float = math.inf
    topics: bool = False

    def parse(self, condition: str, key: str, text: str) -> float | str:
        """Return the value of `text`; raise UsageError naming the condition and key."""
        if self.choices:
            if not (text in self.choices or (self.topics and topic_list(text))):
                topic = " or topics (/a/points+/b/points)" if self.topics else ""
                raise UsageError(
                    f"condition {condition}: {key}={text!r}; expected one of "
                    f"{', '.join(self.choices)}{topic}"
                )
            return text
        try:
            value = float(text)
        except ValueError:
            raise UsageError(f"condition {condition}: {key}={text!r} is not a number") from None
        if not (self.minimum <= value <= self.maximum):
            raise outside(condition, key, value, self.minimum, self.maximum)
        return value


@dataclass(frozen=True)
class Params:
    """The physical parameters of one condition at one severity.

    Each condition subclasses it as a frozen dataclass whose fields are the parameters
    its label records (their names are the label's keys), and checks them in
    `__post_init__` with `within`: a bad value raises UsageError naming the condition.
    """

    condition: ClassVar[str] = ""

    def within(self, key: str, minimum: float, maximum: float = math.inf) -> None:
        """Raise UsageError when field `key` is not a number in [minimum, maximum]."""
        value = float(getattr(self, key))
        if not (minimum <= value <= maximum):
            raise outside(self.condition, key, value, minimum, maximum)

    def label(self) -> dict[str, float]:
        """Return the parameters as the ground-truth label records them: name -> number."""
        return {f.name: float(getattr(self, f.name)) for f in fields(self)}


P = TypeVar("P", bound=Params)


class Condition(ABC, Generic[P]):
    """A degradation: severity to physical parameters `P`, and what it does to one frame.

    Subclasses set `name`, `needs_camera`, `needs_lidar`, `needs_distance`, `parameters`,
    implement `physical` and override the hooks they use; the base hooks change nothing.
    The class docstring is the condition's documentation (`doc`).
    """

    name: str = ""
    needs_camera: bool = False
    needs_lidar: bool = False
    needs_distance: bool = False
    parameters: Mapping[str, Parameter] = MappingProxyType({})

    @property
    def doc(self) -> str:
        """Return the documentation: model, parameters, severity mapping, reference."""
        return (type(self).__doc__ or "").strip()

    def requires(self, options: Mapping[str, float | str]) -> tuple[bool, bool]:
        """Return (needs a camera, needs a LiDAR) for these explicit options."""
        return self.needs_camera, self.needs_lidar

    def lidar_topics(self, options: Mapping[str, float | str]) -> tuple[str, ...]:
        """Return the LiDAR topics these explicit options name (none: every LiDAR the
        pass degrades)."""
        return ()

    def option(self, options: Mapping[str, float | str], key: str, derived: float) -> float:
        """Return the numeric option `key`, or `derived` (from the severity) when not given."""
        value = options.get(key, self.parameters[key].default)
        return derived if value is None else float(value)

    def choice(self, options: Mapping[str, float | str], key: str) -> str:
        """Return the word option `key` (its default when not given)."""
        return str(options.get(key, self.parameters[key].default))

    @abstractmethod
    def physical(self, severity: float, options: Mapping[str, float | str]) -> P:
        """Return the physical parameters of `severity` (0..1) and the explicit options.

        Raises UsageError when they are out of their range.
        """

    def needs_geometry(self, p: P) -> bool:
        """Return whether `points` uses the camera's `Geometry` at these parameters."""
        return False

    def points(self, scan: Scan, p: P, draw: Draw, geometry: Geometry | None) -> Scan:
        """Return the degraded scan (`scan` itself when nothing changes).

        `geometry` is given where `needs_geometry(p)` holds and the calibration is known.
        """
        return scan

    def affects_image(self, p: P) -> bool:
        """Return whether `image` changes anything at these parameters."""
        return False

    def image(
        self,
        pixels: U8Image,
        p: P,
        draw: Draw,
        *,
        distance_m: F32Array | None,
        camera: CameraModel | None,
    ) -> U8Image:
        """Return the degraded BGR image (H, W, 3) uint8.

        Called only where `affects_image(p)` holds: the caller checks, so no hook does.
        `distance_m` (H, W) is the distance along each pixel's ray, in metres, when
        `needs_distance`; `camera` the image's calibration when known.
        """
        return pixels

    def rotation(self, p: P) -> FloatArray | None:
        """Return R (3, 3) such that the drifted T_cam_lidar is R @ T_cam_lidar, or None."""
        return None

    def drop_probability(self, p: P, sensor: Sensor) -> float:
        """Return the probability a message of `sensor` in the frame is lost."""
        return 0.0

    def shift_ns(self, p: P) -> int:
        """Return how much later LiDAR messages are stamped (log time and header), in ns."""
        return 0
