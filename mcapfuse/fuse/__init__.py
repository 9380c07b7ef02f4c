"""`mcapfuse fuse`: project LiDAR into every camera of a recording and measure agreement.

`contract` says what a fused file holds (the channels, their types, the events topic)
for the modules that read one; `results` the options and what a pass reports; `pool`
the worker processes and the shared memory frames go through; `fusepass` the streaming
pass (pairing, frames, drift window, metrics messages) on the engine of
mcapfuse.recording.pipeline; `scoring` the anomaly verdicts; `command` `fuse` itself;
`rescoring` new verdicts for a fused file from its stored metrics.
"""

from __future__ import annotations

from . import contract
from .command import fuse, list_channels
from .contract import *  # noqa: F403 - the contract is public as a whole
from .rescoring import RescoreSummary, rescore, rescore_in_place
from .results import CameraSummary, FusedFrame, FuseOptions, FuseSummary, Unscored
from .scoring import write_scores

__all__ = [
    "CameraSummary",
    "FuseOptions",
    "FuseSummary",
    "FusedFrame",
    "RescoreSummary",
    "Unscored",
    "fuse",
    "list_channels",
    "rescore",
    "rescore_in_place",
    "write_scores",
]
__all__ += contract.__all__
