"""A scan's lines (its ring field, else its elevations) and its depth edges along them.

`scan_lines` numbers each point's scan line, from the cloud's ring field or recovered
from the histogram of the points' elevations; `depth_discontinuities` walks each line
by azimuth and weighs the foreground side of each depth jump (Levinson and Thrun's X).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import numpy.typing as npt
from scipy.signal import find_peaks

__all__ = [
    "DEPTH_GAMMA",
    "LASER_OFFSET_RANGE_M",
    "LASER_OFFSET_STEP_M",
    "LINE_BIN_DEG",
    "LINE_CORE_DEG",
    "LINE_PROMINENCE",
    "LINE_REACH_BINS",
    "LINE_SMOOTHING_BINS",
    "MIN_LINE_POINTS",
    "MIN_SAMPLE",
    "ScanLines",
    "depth_discontinuities",
    "scan_lines",
]

#: Levinson & Thrun's exponent of a depth jump (metres) in a point's edge weight.
DEPTH_GAMMA = 0.5


def depth_discontinuities(
    xyz: npt.ArrayLike,
    *,
    ring: npt.ArrayLike | None = None,
    lines: ScanLines | None = None,
    min_weight: float = 1.5,
    max_gap_deg: float = 1.0,
) -> npt.NDArray[np.float32]:
    """Return Levinson & Thrun's depth-edge weight of each point of a scan.

    `xyz` (N, 3) metres in the LiDAR frame. Along each scan line, point i weighs
    X_i = max(r_{i-1} - r_i, r_{i+1} - r_i, 0) ** 0.5 (r the range, so X is in m^0.5):
    a point nearer than a neighbour is on the foreground side of a depth edge. Weights
    not above `min_weight` are set to 0, so `w > 0` selects the depth edges (the
    default, a 2.25 m jump, keeps ~1,600 of KITTI's 120k points, ~300 in camera 2's
    view; lower thresholds let foliage and slanted surfaces in, which made clean KITTI
    windows look drifted). Returns (N,) float32 in the input's order.

    The scan lines are `lines`, else `scan_lines(xyz, ring)`: by the `ring` field (N,)
    where there is one, else recovered from the points' elevations, never from the
    order the points are stored in, so a permutation of the points permutes the
    weights alike. Along a line the points are walked by azimuth (ties by range, then
    height); neighbours more than `max_gap_deg` apart in azimuth (no return between
    them) are not compared. Non-finite points and points at the origin get weight 0
    and are no one's neighbour. Raises ValueError when `ring` or `lines` does not have
    one entry per point.
    """
    pts = np.asarray(xyz, dtype=np.float32).reshape(-1, 3)
    if lines is None:
        lines = scan_lines(pts, ring=ring)
    if lines.line.size != pts.shape[0]:
        raise ValueError(f"{pts.shape[0]} points but {lines.line.size} scan-line numbers")
    weights = np.zeros(pts.shape[0], np.float32)
    valid = np.flatnonzero(lines.line >= 0)
    if valid.size < 2:
        return weights
    x, y, z = pts[valid, 0], pts[valid, 1], pts[valid, 2]
    range_m = np.sqrt(x * x + y * y + z * z)
    azimuth = np.arctan2(y, x)
    line = lines.line[valid]
    # One sort key: the line, then the azimuth shifted to [0, 2 pi] < 8.
    key = line * 8.0 + (azimuth + np.pi)
    # Stable: the points come mostly in order along their lines, which numpy's stable
    # sort (timsort for floats) walks 3x faster than its default one.
    order = _break_ties(np.argsort(key, kind="stable"), key, range_m, z)
    range_m, line = range_m[order], line[order]
    step = _wrap(np.diff(azimuth[order]))
    jump = np.diff(range_m)  # r_{i+1} - r_i
    jump[(np.abs(step) > math.radians(max_gap_deg)) | (line[1:] != line[:-1])] = 0.0
    # Point i sees r_{i+1} - r_i = jump[i] ahead and r_{i-1} - r_i = -jump[i-1] behind.
    rise = np.zeros(range_m.size, np.float32)
    rise[:-1] = jump
    np.maximum(rise[1:], -jump, out=rise[1:])
    np.maximum(rise, 0.0, out=rise)
    x_i = np.sqrt(rise) if DEPTH_GAMMA == 0.5 else np.power(rise, DEPTH_GAMMA)
    x_i[x_i <= min_weight] = 0.0
    weights[valid[order]] = x_i
    return weights


def _break_ties(
    order: npt.NDArray[np.intp],
    key: npt.NDArray[np.float64],
    range_m: npt.NDArray[np.float32],
    z: npt.NDArray[np.float32],
) -> npt.NDArray[np.intp]:
    """Return `order` (an argsort of `key`) with points of equal key put in order of
    range, then z, so the walk does not depend on the order the points came in."""
    tied = np.flatnonzero(np.diff(key[order]) == 0)
    if tied.size:  # rare (duplicated points): re-sort just those
        places = np.union1d(tied, tied + 1)
        members = order[places]
        order = order.copy()
        order[places] = members[np.lexsort((z[members], range_m[members], key[members]))]
    return order


@dataclasses.dataclass(frozen=True, eq=False)
class ScanLines:
    """Which scan line each point of a scan is on.

    `line` (N,) intp: the line number (0, 1, ... by elevation when recovered), -1 for a
    non-finite point or one at the origin. `count`: how many lines. `source`: "ring"
    (the cloud's ring field) or "elevation" (recovered, see `scan_lines`).
    `on_line_fraction`: the share of the valid points within LINE_CORE_DEG of their
    line's elevation (1 with a ring field): near 1 where the cloud has scan lines, low
    where its elevations do not bunch into lines (a non-repetitive or noisy pattern),
    whose "lines" then mix points from all over.
    """

    line: npt.NDArray[np.intp]
    count: int
    source: str
    on_line_fraction: float


#: The elevation histogram's bin (degrees) and smoothing (bins) for finding lines.
LINE_BIN_DEG = 0.02
LINE_SMOOTHING_BINS = 5
#: A histogram peak is a line when it rises this share of its height above the valleys
#: and holds this many points within its smoothing (KITTI's lowest lasers scatter a few
#: points each, that would otherwise be lines of 1 to 4 points).
LINE_PROMINENCE = 0.5
MIN_LINE_POINTS = 10
#: A point within this of its line's elevation peak is on the line (`on_line_fraction`).
LINE_CORE_DEG = 0.05
#: The vertical offsets of a laser's origin from the LiDAR frame's that are tried (m):
#: up to this far either side of it, to this step.
LASER_OFFSET_RANGE_M = 0.3
LASER_OFFSET_STEP_M = 0.02
#: How far (bins) from a line's mean elevation its points count when its offset is tried.
LINE_REACH_BINS = 64
#: The fewest points the offsets are tried on (a sample of a larger scan, see `_sample`).
MIN_SAMPLE = 2000


def scan_lines(xyz: npt.ArrayLike, *, ring: npt.ArrayLike | None = None) -> ScanLines:
    """Return the scan line of each point of a scan, by its ring field or its elevations.

    `xyz` (N, 3) metres in the LiDAR frame; `ring` (N,) laser numbers (a PointCloud2
    "ring" field) or None. Without one, the lines are the peaks of the histogram of the
    points' elevations seen from the laser (`_elevation_lines`), adaptive to any number
    and spacing of beams and independent of the points' storage order: a multi-beam
    LiDAR's laser sits off the sensor's origin, by h metres (KITTI's HDL-64: 0.21 m for
    its upper block, 0.12 m for its lower), so its line's elevation seen from the origin
    is theta + h / r, spread over degrees by the range r (rings 0.33 degrees apart).
    Each line's h is the offset (within LASER_OFFSET_RANGE_M) under which its points'
    elevations bunch most (the largest sum of squared histogram counts), found first for
    the whole scan, then for each line found under that (the median of 5 neighbouring
    lines', so a line with few points takes its neighbours'), and the lines are found
    again under their own offsets. The offsets are tried on a sample of the points
    picked by their coordinates (`_sample`), so any order of the same points gives the
    same lines. On drive 0052, 98-99 % of the points land on a line whose other points
    are mostly their own laser's (64 lasers: 64-70 lines; every second: 35-40).
    Raises ValueError when `ring` does not have one number per point.
    """
    pts = np.asarray(xyz, dtype=np.float32).reshape(-1, 3)
    x, y, z = pts[:, 0], pts[:, 1], pts[:, 2]
    with np.errstate(invalid="ignore", over="ignore"):
        rho = np.hypot(x, y)
        range_m = np.sqrt(rho * rho + z * z)
        ok = np.isfinite(range_m) & (range_m > 0)
    line = np.full(pts.shape[0], -1, np.intp)
    if ring is not None:
        rings = np.asarray(ring).reshape(-1)
        if rings.size != pts.shape[0]:
            raise ValueError(f"{pts.shape[0]} points but {rings.size} ring numbers")
        ok &= np.isfinite(rings)
        numbers, line[ok] = np.unique(rings[ok], return_inverse=True)
        return ScanLines(line, int(numbers.size), "ring", 1.0)
    every = bool(ok.all())
    valid = slice(None) if every else np.flatnonzero(ok)
    elevation = np.arctan2(z[valid], rho[valid])
    if elevation.size == 0:
        return ScanLines(line, 0, "elevation", 0.0)
    inverse_range = np.float32(1.0) / range_m[valid]
    sample = _sample(pts if every else pts[valid])
    seen, near = elevation[sample], inverse_range[sample]
    # The whole scan's offset first (every elevation within 90 degrees of the mean),
    # then each line's, from the lines under the whole scan's.
    whole = math.ceil(90 / LINE_BIN_DEG)
    offset = _offsets(seen, near, np.zeros(seen.size, np.intp), 1, whole)[0]
    first, peaks = _elevation_lines(elevation - offset * inverse_range)
    offsets = _median5(_offsets(seen, near, first[sample], peaks.size, LINE_REACH_BINS))
    corrected = elevation - offsets[first] * inverse_range
    found, peaks = _elevation_lines(corrected)
    line[valid] = found
    core = np.abs(corrected - peaks[found]) <= np.float32(math.radians(LINE_CORE_DEG))
    return ScanLines(line, int(peaks.size), "elevation", float(np.count_nonzero(core) / found.size))


def _sample(pts: npt.NDArray[np.float32]) -> npt.NDArray[np.bool_]:
    """Return one point in 2, 4, 8 or 16 (as many as leave MIN_SAMPLE), picked by their
    coordinates' low bits (so the same points whatever order they come in), or all of
    them when there are few."""
    every = 16
    while every > 1 and pts.shape[0] < every * MIN_SAMPLE:
        every //= 2
    if every == 1:
        return np.ones(pts.shape[0], dtype=bool)
    bits = np.ascontiguousarray(pts).view(np.uint32)
    picked = ((bits[:, 0] ^ bits[:, 1] ^ bits[:, 2]) & (every - 1)) == 0
    return picked if np.count_nonzero(picked) >= MIN_SAMPLE else np.ones(pts.shape[0], dtype=bool)


def _offsets(
    elevation: npt.NDArray[np.float32],
    inverse_range: npt.NDArray[np.float32],
    line: npt.NDArray[np.intp],
    count: int,
    reach: int,
) -> npt.NDArray[np.float32]:
    """Return each line's laser offset (m), to LASER_OFFSET_STEP_M in LASER_OFFSET_RANGE_M:
    the one under which the elevations of its points bunch most in the histogram (the
    largest sum of squared counts of the bins within `reach` bins of the line's mean
    elevation under that offset). Tried every 3 steps, then a step or two either side
    of each line's best; on a tie the first tried wins."""
    bin_rad = np.float32(math.radians(LINE_BIN_DEG))
    base, slope = elevation / bin_rad, inverse_range / bin_rad  # in bins, and bins per m
    sizes = np.maximum(np.bincount(line, minlength=count), 1)
    means = np.bincount(line, base, count) / sizes, np.bincount(line, slope, count) / sizes
    step, top = LASER_OFFSET_STEP_M, LASER_OFFSET_RANGE_M
    coarse = np.repeat(np.arange(-top, top + step / 2, 3 * step)[:, None], count, axis=1)
    scores = _sharpness(coarse, base, slope, line, means, reach)
    pick = np.argmax(scores, axis=0)
    lines = np.arange(count)
    chosen, best = coarse[pick, lines], scores[pick, lines]
    shifts = np.array([-2 * step, -step, step, 2 * step])[:, None]
    around = np.clip(chosen + shifts, -top, top)
    scores = _sharpness(around, base, slope, line, means, reach)
    pick = np.argmax(scores, axis=0)
    better = scores[pick, lines] > best
    chosen[better] = around[pick, lines][better]
    return np.asarray(np.round(chosen, 6), dtype=np.float32)


def _sharpness(
    offsets: npt.NDArray[np.float64],
    base: npt.NDArray[np.float32],
    slope: npt.NDArray[np.float32],
    line: npt.NDArray[np.intp],
    means: tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]],
    reach: int,
) -> npt.NDArray[np.float64]:
    """Return (k, lines) the sum of squared histogram counts of each line's points under
    each of its k `offsets` (k, lines), in the 2 `reach` + 1 bins about their mean."""
    tries, count = offsets.shape
    width = 2 * reach + 1
    centre = np.rint(means[0] - offsets * means[1]).astype(np.intp)
    # Per (try, line): the bin a cell's count goes to is cell + first, where cell is the
    # bin's place in its line's window (0 .. 2 reach when near) and first is the window's
    # first bin in the flat histogram. One line (the whole scan) broadcasts, not gathers.
    low = centre - reach
    first = (np.arange(tries)[:, None] * count + np.arange(count)) * width
    off32 = offsets.astype(np.float32)
    by_line: slice | npt.NDArray[np.intp] = slice(0, 1) if count == 1 else line
    drop = off32[:, by_line] * slope
    np.subtract(base, drop, out=drop)
    np.floor(drop, out=drop)
    cell = drop.astype(np.intp)
    cell -= low[:, by_line]
    # The cells within reach, 0 .. 2 reach (a negative one is past it as unsigned).
    near = cell.view(np.uintp) <= 2 * reach
    cell += first[:, by_line]
    counts = np.bincount(cell[near], minlength=tries * count * width)
    squares = np.square(counts, dtype=np.float64).reshape(tries, count, width)
    return np.asarray(squares.sum(axis=2), dtype=np.float64)


def _median5(values: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
    """Return the running median of 5 (the ends repeated)."""
    padded = np.pad(values, 2, mode="edge")
    windows = np.lib.stride_tricks.sliding_window_view(padded, 5)
    # The middle of each sorted window: np.median's value for an odd count (the offsets
    # are never NaN), without its partition and mean per window.
    return np.sort(windows, axis=1)[:, 2].astype(np.float32)


def _elevation_lines(
    elevation: npt.NDArray[np.float32],
) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.float32]]:
    """Return each point's line (0, 1, ... upwards) and the lines' peak elevations (rad).

    The lines are the peaks of the elevations' histogram (LINE_BIN_DEG bins, smoothed
    over LINE_SMOOTHING_BINS) that rise at least LINE_PROMINENCE of their height above
    the valleys either side and hold MIN_LINE_POINTS; each point belongs to the peak
    between the lowest bins that separate it from the next peaks.
    """
    bin_rad = np.float32(math.radians(LINE_BIN_DEG))
    pad = LINE_SMOOTHING_BINS  # empty bins either side, so a line at an end is a peak
    low = float(elevation.min())
    cell = ((elevation - np.float32(low)) / bin_rad).astype(np.intp) + pad
    counts = np.bincount(cell, minlength=int(cell.max()) + 1 + pad).astype(np.float64)
    kernel = np.ones(LINE_SMOOTHING_BINS) / LINE_SMOOTHING_BINS
    smooth = np.convolve(counts, kernel, mode="same")
    peaks, props = find_peaks(smooth, prominence=0)
    high = smooth[peaks]
    peaks = peaks[
        (props["prominences"] >= LINE_PROMINENCE * high)
        & (high * LINE_SMOOTHING_BINS >= MIN_LINE_POINTS)
    ]
    if peaks.size == 0:  # one point, or all in one bin
        peaks = np.array([int(np.argmax(smooth))])
    valleys = _valleys(smooth, peaks)
    line_of_cell = np.searchsorted(valleys, np.arange(counts.size), side="right")
    centres = low + (peaks - pad + 0.5) * float(bin_rad)
    return line_of_cell.astype(np.intp)[cell], centres.astype(np.float32)


def _valleys(smooth: npt.NDArray[np.float64], peaks: npt.NDArray[np.intp]) -> npt.NDArray[np.intp]:
    """Return the first lowest bin between each two neighbouring peaks (ascending)."""
    if peaks.size < 2:
        return np.zeros(0, np.intp)
    span = smooth[peaks[0] : peaks[-1]]
    lowest = np.minimum.reduceat(span, peaks[:-1] - peaks[0])
    segment = np.searchsorted(peaks[1:], np.arange(peaks[0], peaks[-1]), side="right")
    at_low = np.flatnonzero(span == lowest[segment])
    _, first = np.unique(segment[at_low], return_index=True)
    return np.asarray(peaks[0] + at_low[first], dtype=np.intp)


def _wrap(angle_rad: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
    """Return angles in (-2 pi, 2 pi) wrapped to [-pi, pi]."""
    wrapped = angle_rad.copy()
    wrapped[wrapped > np.pi] -= np.float32(2 * np.pi)
    wrapped[wrapped < -np.pi] += np.float32(2 * np.pi)
    return wrapped
