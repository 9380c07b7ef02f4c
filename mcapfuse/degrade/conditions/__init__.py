"""Degradations keyed by condition name: the physics, as pure functions of one frame's data.

A condition maps a severity in 0..1 (and optional explicit parameters) to physical
parameters (`Condition.physical`: a frozen dataclass per condition, checked when made),
then applies them to one frame's typed data:

- `points(scan, p, draw, geometry)`: a LiDAR scan (`Scan`, (N, k) float32) to a new scan;
- `image(pixels, p, draw, distance_m=..., camera=...)`: a BGR (H, W, 3) uint8 image, with
  a per-pixel distance estimate in metres when `needs_distance`, to a new image; called
  only where `affects_image(p)` holds (the caller checks);
- `rotation(p)`: a (3, 3) rotation applied to the LiDAR-to-camera extrinsic (drift);
- `drop_probability(p, sensor)` and `shift_ns(p)`: message-level effects (dropout, desync).

The point and message hooks return their input unchanged when they have nothing to do at
these parameters, and `affects_image` is false then (severity 0 is always the identity),
so the caller copies such messages byte for byte.

Condition syntax on the command line: ``NAME[:SEVERITY][,KEY=VALUE...]``, e.g.
``dust:0.5``, ``glare:0.7,sun_x=0.2,sun_y=0.15``, ``drift,angle_deg=2``,
``occlusion:0.6,target=lens``. A parameter given explicitly replaces the value the
severity maps to, on every frame (``--ramp`` ramps the severity, so only the parameters
derived from it). Severity defaults to 0.5.

Random numbers come from `Draw`: a numpy Generator seeded from (seed, frame index,
condition, stream), so a frame's result does not depend on processing order; and a
`layout` Generator seeded without the frame, for things that stay put (sand on a lens).

The modules, by physics: `scattering` (dust, fog), `glare`, `drift` (calibration),
`occlusion` (sand on the window or the lens), `sensor` (dropout, desync); `base` holds
what they share and `returns` the false LiDAR returns two of them add. This module holds
the registry and the parsing of a condition's command-line syntax.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from ...errors import UsageError
from .base import Condition, Draw, Geometry, Parameter, Params, Scan, Sensor
from .drift import DRIFT, DriftParams, axis_rotation
from .glare import GLARE, GlareParams, glare_image, solar_noise_returns, sun_direction_deg
from .occlusion import OCCLUSION, OcclusionParams, lens_blotches, lens_layout, occlude_sector
from .scattering import (
    DUST,
    FOG,
    KOSCHMIEDER_CONTRAST,
    DustParams,
    FogParams,
    ScatteringParams,
    attenuate_returns,
    backscatter_returns,
    extinction_per_m,
    haze_image,
)
from .sensor import DESYNC, DROPOUT, DesyncParams, DropoutParams

__all__ = [
    "CONDITIONS",
    "DESYNC",
    "DRIFT",
    "DROPOUT",
    "DUST",
    "FOG",
    "GLARE",
    "KOSCHMIEDER_CONTRAST",
    "OCCLUSION",
    "Condition",
    "ConditionSpec",
    "DesyncParams",
    "Draw",
    "DriftParams",
    "DropoutParams",
    "DustParams",
    "FogParams",
    "Geometry",
    "GlareParams",
    "OcclusionParams",
    "Parameter",
    "Params",
    "Scan",
    "ScatteringParams",
    "Sensor",
    "attenuate_returns",
    "axis_rotation",
    "backscatter_returns",
    "extinction_per_m",
    "glare_image",
    "haze_image",
    "lens_blotches",
    "lens_layout",
    "occlude_sector",
    "parse_condition",
    "solar_noise_returns",
    "sun_direction_deg",
]

_SEVERITY_DEFAULT = 0.5

CONDITIONS: dict[str, Condition[Any]] = {
    c.name: c for c in (DUST, FOG, GLARE, DRIFT, OCCLUSION, DROPOUT, DESYNC)
}
"""Every condition, by name."""


@dataclass(frozen=True)
class ConditionSpec:
    """One requested condition: its name, severity (0..1) and explicit parameters."""

    name: str
    severity: float = _SEVERITY_DEFAULT
    options: tuple[tuple[str, float | str], ...] = field(default=())

    def __post_init__(self) -> None:
        condition = CONDITIONS.get(self.name)
        if condition is None:
            raise UsageError(f"unknown condition {self.name!r}; known: {', '.join(CONDITIONS)}")
        if not (0.0 <= self.severity <= 1.0):
            raise UsageError(f"condition {self.name}: severity {self.severity:g} is outside 0..1")
        for key, _ in self.options:
            if key not in condition.parameters:
                known = ", ".join(condition.parameters) or "none"
                raise UsageError(
                    f"condition {self.name}: unknown parameter {key!r}; known: {known}"
                )
        # The parameters at the spec's own severity, checked now rather than mid-pass.
        condition.physical(self.severity, self.option_map)

    @property
    def condition(self) -> Condition[Any]:
        """Return the registered condition."""
        return CONDITIONS[self.name]

    @property
    def option_map(self) -> dict[str, float | str]:
        """Return the explicit parameters as a dict."""
        return dict(self.options)

    @property
    def lidar_topics(self) -> tuple[str, ...]:
        """Return the LiDAR topics the options name (none: every LiDAR degraded)."""
        return self.condition.lidar_topics(self.option_map)

    def physical(self, severity: float) -> Params:
        """Return the physical parameters at `severity` with this spec's options."""
        params: Params = self.condition.physical(severity, self.option_map)
        return params

    def to_json(self) -> dict[str, Any]:
        """Return a JSON-ready description."""
        return {"name": self.name, "severity": self.severity, "options": self.option_map}

    def __str__(self) -> str:
        extra = "".join(
            f",{k}={v:g}" if isinstance(v, float) else f",{k}={v}" for k, v in self.options
        )
        return f"{self.name}:{self.severity:g}{extra}"


def parse_condition(text: str) -> ConditionSpec:
    """Parse ``NAME[:SEVERITY][,KEY=VALUE...]``; raise UsageError saying what is wrong.

    Examples: "dust", "dust:0.5", "glare:0.7,sun_x=0.2,sun_y=0.15", "drift,angle_deg=2".
    """
    head, *rest = [part.strip() for part in text.split(",")]
    name, sep, severity_text = head.partition(":")
    name = name.strip().lower()
    if name not in CONDITIONS:
        raise UsageError(f"unknown condition {name!r}; known: {', '.join(CONDITIONS)}")
    severity = _SEVERITY_DEFAULT
    if sep:
        try:
            severity = float(severity_text)
        except ValueError:
            raise UsageError(
                f"condition {name}: severity {severity_text!r} is not a number in 0..1"
            ) from None
    condition = CONDITIONS[name]
    options: dict[str, float | str] = {}
    for part in rest:
        key, eq, value = part.partition("=")
        key = key.strip()
        if not eq or not key:
            raise UsageError(f"condition {name}: expected KEY=VALUE, got {part!r} in {text!r}")
        if key not in condition.parameters:
            known = ", ".join(condition.parameters) or "none"
            raise UsageError(f"condition {name}: unknown parameter {key!r}; known: {known}")
        options[key] = condition.parameters[key].parse(name, key, value.strip())
    return ConditionSpec(name, severity, tuple(sorted(options.items())))
