"""mcapfuse: KITTI to MCAP with Foxglove schemas, and LiDAR-camera fusion metrics.

The library has one shape: each command is a function and a frozen options class that
checks its values when it is made (a bad value raises UsageError naming the option,
before any file is opened)::

    import mcapfuse

    options = mcapfuse.FuseOptions(render=mcapfuse.RenderOptions(colormap="turbo"))
    summary = mcapfuse.fuse("drive.mcap", "fused.mcap", options)
    print(mcapfuse.report("fused.mcap").text)

Commands: convert, fuse, rescore, degrade, report, train, evaluate, layout, serve, and
the fleet functions fleet_fuse, fleet_convert, fleet_report, fleet_rescore (Dask is
imported when a fleet runs).
Every error on bad input is a McapfuseError. The names are imported on first use, so
`import mcapfuse` stays cheap (no NumPy, OpenCV, scikit-learn or Dask).
"""

from __future__ import annotations

import sys
import types
from importlib import import_module

from .errors import (
    CalibrationError,
    KittiFormatError,
    McapfuseError,
    ModelError,
    RecordingError,
    UsageError,
)

# typing.TYPE_CHECKING without importing typing (5 ms, most of this file's import time).
TYPE_CHECKING = False
if TYPE_CHECKING:
    from typing import Any

    from .convert import ConvertOptions, convert
    from .degrade import DegradeOptions, degrade
    from .evaluate import EvaluateOptions, evaluate
    from .fleet import (
        ClusterOptions,
        FleetOptions,
        fleet_convert,
        fleet_fuse,
        fleet_report,
        fleet_rescore,
    )
    from .fuse import FuseOptions, fuse, rescore
    from .fusion.frame import RenderOptions
    from .layout import LayoutOptions
    from .layout import write_layout as layout
    from .live import ServeOptions, serve
    from .report import ReportOptions, report
    from .train import TrainOptions, train

__version__ = "0.1.0"

# name: (module, attribute) of the lazily imported API.
_LAZY: dict[str, tuple[str, str]] = {
    "convert": (".convert", "convert"),
    "ConvertOptions": (".convert", "ConvertOptions"),
    "fuse": (".fuse", "fuse"),
    "FuseOptions": (".fuse", "FuseOptions"),
    "RenderOptions": (".fusion.frame", "RenderOptions"),
    "degrade": (".degrade", "degrade"),
    "DegradeOptions": (".degrade", "DegradeOptions"),
    "report": (".report", "report"),
    "ReportOptions": (".report", "ReportOptions"),
    "train": (".train", "train"),
    "TrainOptions": (".train", "TrainOptions"),
    "evaluate": (".evaluate", "evaluate"),
    "EvaluateOptions": (".evaluate", "EvaluateOptions"),
    "layout": (".layout", "write_layout"),
    "LayoutOptions": (".layout", "LayoutOptions"),
    "serve": (".live", "serve"),
    "ServeOptions": (".live", "ServeOptions"),
    "fleet_fuse": (".fleet", "fleet_fuse"),
    "fleet_convert": (".fleet", "fleet_convert"),
    "fleet_report": (".fleet", "fleet_report"),
    "fleet_rescore": (".fleet", "fleet_rescore"),
    "rescore": (".fuse", "rescore"),
    "FleetOptions": (".fleet", "FleetOptions"),
    "ClusterOptions": (".fleet", "ClusterOptions"),
}

__all__ = [
    "CalibrationError",
    "ClusterOptions",
    "ConvertOptions",
    "DegradeOptions",
    "EvaluateOptions",
    "FleetOptions",
    "FuseOptions",
    "KittiFormatError",
    "LayoutOptions",
    "McapfuseError",
    "ModelError",
    "RecordingError",
    "RenderOptions",
    "ReportOptions",
    "ServeOptions",
    "TrainOptions",
    "UsageError",
    "__version__",
    "convert",
    "degrade",
    "evaluate",
    "fleet_convert",
    "fleet_fuse",
    "fleet_report",
    "fleet_rescore",
    "fuse",
    "layout",
    "report",
    "rescore",
    "serve",
    "train",
]


class _Api(types.ModuleType):
    """The package's module type: each name of `_LAZY` is a property that imports it on
    first use.

    A property, not a module `__getattr__`: `fuse`, `convert`, `report`, ... are also
    submodules, and importing a submodule binds its name on the package; a property
    keeps the function there, as `from .fuse import fuse` in this file would, without
    importing every command (and NumPy, OpenCV) with the package.
    """

    def __dir__(self) -> list[str]:
        """List the API (for completion), lazy names included."""
        return sorted(set(super().__dir__()) | set(__all__))


def _lazy(name: str, module: str, attribute: str) -> property:
    """Return the property of `_Api` that gives `attribute` of `module` as `name`."""

    def get(package: types.ModuleType) -> Any:
        if name not in _loaded:
            _loaded[name] = getattr(import_module(module, __name__), attribute)
        return _loaded[name]

    def set_(package: types.ModuleType, value: Any) -> None:
        if not isinstance(value, types.ModuleType):  # a submodule's import binding: keep ours
            _loaded[name] = value

    return property(get, set_, doc=f"{module[1:]}.{attribute} (imported on first use)")


_loaded: dict[str, Any] = {}
for _name, (_module, _attribute) in _LAZY.items():
    setattr(_Api, _name, _lazy(_name, _module, _attribute))
sys.modules[__name__].__class__ = _Api
