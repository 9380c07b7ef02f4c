"""Fleets: fuse or convert many recordings on a Dask cluster, with one reference model
and a fleet report (`mcapfuse fleet fuse|convert|report|rescore`).

Dask distributed is an optional extra (`pip install mcapfuse[fleet]`), imported when a
fleet command runs (see `cluster`); `report` needs no Dask.
"""

from __future__ import annotations

from .cluster import ClusterOptions
from .convert import fleet_convert
from .fuse import FLEET_MODEL, FleetOptions, fleet_fuse
from .report import fleet_report, write_report
from .rescore import fleet_rescore

__all__ = [
    "FLEET_MODEL",
    "ClusterOptions",
    "FleetOptions",
    "fleet_convert",
    "fleet_fuse",
    "fleet_report",
    "fleet_rescore",
    "write_report",
]
