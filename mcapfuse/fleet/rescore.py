"""`mcapfuse fleet rescore`: every fused output of a fleet rescored in place, then its report.

Rescoring reads only the stored metrics and copies the rest (mcapfuse.fuse.rescoring), a
few percent of a fuse, so it runs in this process, one output after the other, with no
cluster. Each output's mcapfuse.fleet record is kept as it was.
"""

from __future__ import annotations

from ..console import warn
from ..errors import McapfuseError, UsageError
from ..fuse.rescoring import RescoreSummary, rescore_in_place
from ..storage import Location, location
from .report import fused_outputs, write_report

__all__ = ["fleet_rescore"]


def fleet_rescore(
    out_dir: Location, *, model: Location | None = None, strict: bool = False
) -> tuple[list[RescoreSummary], dict[str, str]]:
    """Rescore every fused output in `out_dir` onto itself with `model` (None: each its own
    fit) and rebuild the fleet report; return the outputs rescored and the failures (file
    name: one-line reason; a failed output is left as it was).

    Raises UsageError when `out_dir` is not a folder or holds no fused output.
    """
    out_dir = location(out_dir)
    if not out_dir.is_dir():
        raise UsageError(f"{out_dir} is not a folder; expected a fleet's --out-dir")
    outputs = fused_outputs(out_dir)
    if not outputs:
        raise UsageError(f"{out_dir} holds no .mcap file to rescore")
    done: list[RescoreSummary] = []
    failed: dict[str, str] = {}
    for path in outputs:
        try:
            done.append(rescore_in_place(path, model=model, strict=strict))
        except McapfuseError as err:
            failed[path.name] = str(err)
            warn(str(err))
    write_report(out_dir)
    return done, failed
