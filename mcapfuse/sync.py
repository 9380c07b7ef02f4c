"""Pair camera images with LiDAR scans and calibrations by stamp; restore log-time order.

The one streaming core of `fuse` (and `fuse --live`) and `degrade`; pure logic (no MCAP,
no decoding), fed in log-time order. Times are integer nanoseconds: a *stamp* is the
sensor's own (the header stamp where the recording has one), a *log time* the
recorder's, which may lag the stamp (a busy recorder logs raw images a second late).

Pairing. An image pairs with the scan whose stamp is nearest its own (ties: the earlier
stamp, then the scan received first), when it is within max_sync. The image is decided
once no scan still to come can change that, the first of:

- a scan stamped at or after the image has arrived (scans come in stamp order, so no
  later one is nearer) and the stream has moved past the image's log time;
- the stream's log time has passed the image's stamp + max_sync + the LiDAR's lag
  bound (no scan within max_sync can arrive any more: the LiDAR stopped, or never
  started);
- the stream's log time has passed the image's own log time + LAG_LIMIT_NS.

An image stamped more than max_sync after its own log time cannot have been taken then:
its clock is off, and it is unpaired at once (pairing by its stamp would give it the
wrong scan; it still waits for its calibration, see below). A decided image is
released, paired or not, so the core holds no more than the images logged within
LAG_LIMIT_NS (in practice within the LiDAR's lag bound of their stamps), whatever the
sensors do. Decisions come out in the order images arrived.

Scans are kept while an image still to come might want one: stamped after
now - camera lag bound - max_sync (and after every waiting image's stamp - max_sync).
A sensor's lag bound is the largest lag (log time minus stamp) seen on it so far plus
LAG_SLACK_NS, at most LAG_LIMIT_NS, and LAG_LIMIT_NS until its first message. So with
on-time sensors a pass holds about LAG_SLACK_NS + max_sync of scans (11 at 10 Hz), and
with a camera logged L late, L more; lags beyond LAG_LIMIT_NS (or that jump by more than
LAG_SLACK_NS above the largest so far) leave images unpaired, counted and reported.

Calibration. An image added with a calibration key (its camera's calibration stream:
a topic, a frame_id) gets the calibration of that key chosen by stamp, whatever the
order they are logged in:

1. the one stamped nearest the image's stamp, when within max_sync (its own stamp for
   a camera driver that sends one with every image; ties: the earlier stamp, then the
   first received);
2. else the latest stamped before the image (the calibration in force: a latched
   message sent once, or the one before a change mid-drive);
3. else the earliest stamped after it (a latched calibration stamped after the first
   images: nothing earlier says otherwise), when it arrives before the image is decided.

The image is decided only when its calibration is final too, the first of: the chosen
one is stamped with the image's own stamp (nothing can be nearer); the stream's log
time, less the key's lag bound, has passed the image's stamp + the distance to the
chosen one (rule 1) or + max_sync (rule 2), or the chosen one's stamp (rule 3), so no
calibration still to come can be stamped where it would win; the image's log time +
LAG_LIMIT_NS has passed (rule 3 with nothing yet, or none at all: None). Each key
keeps the calibrations stamped after now - camera lag bound - max_sync (and after
every waiting image's stamp - max_sync) and the latest stamped before that, the one
in force; those logged more than 2 LAG_LIMIT_NS ago go but that one: a latched
calibration is held for the whole recording, per-image ones about as long as scans.

Several LiDARs. A pairing made for several LiDARs (`Pairing(max_sync_ns, lidars)`)
pairs each image with each LiDAR's nearest scan by the rules above, each LiDAR with its
own scans and lag bound, and decides the image once every LiDAR's choice is final (or
its log time + LAG_LIMIT_NS has passed). A LiDAR that stops publishing holds images
back by its lag bound at most (LAG_SLACK_NS beyond its largest lag so far), then its
share of each image is decided as missing; the image is paired when any LiDAR is.

Ordering. `ReorderBuffer` takes output keyed by (log time, arrival, ...) in any order
and releases it in key order up to a watermark (the key of the oldest input that may
still produce output), so the output is in log-time order whatever the workers do.
"""

from __future__ import annotations

import bisect
import heapq
import itertools
from collections import deque
from collections.abc import Hashable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

__all__ = [
    "LAG_LIMIT_NS",
    "LAG_SLACK_NS",
    "Decision",
    "Pairing",
    "ReorderBuffer",
]

# The largest lag of log time behind stamp tolerated on a sensor.
LAG_LIMIT_NS = 3_000_000_000
# How far a sensor's lag may grow beyond the largest seen on it so far.
LAG_SLACK_NS = 1_000_000_000
_NEVER = 2**63  # a threshold no log time reaches

ImageT = TypeVar("ImageT")
ScanT = TypeVar("ScanT")
CalibT = TypeVar("CalibT")


@dataclass(frozen=True)
class Decision(Generic[ImageT, ScanT, CalibT]):
    """What became of one image: its scan per LiDAR (None: none of it) and why, and its
    calibration.

    `scans` and `offsets_ns` follow the pairing's LiDARs in order; an offset is the
    image's stamp minus the nearest held scan's of that LiDAR (None when none was held).
    `reason` is "" when paired with at least one scan, else "no scan" (within max_sync)
    or "clock". `calibration` is the one its stamp chose (None: the image named no
    calibration key, or none of its key came in time), whether or not it is paired.
    """

    image: ImageT
    scans: tuple[ScanT | None, ...]
    offsets_ns: tuple[int | None, ...]
    reason: str = ""
    calibration: CalibT | None = None

    @property
    def scan(self) -> ScanT | None:
        """Return the scan of the first LiDAR (the only one of a one-LiDAR pairing)."""
        return self.scans[0]

    @property
    def offset_ns(self) -> int | None:
        """Return the offset of the first LiDAR's nearest scan (see `scans`)."""
        return self.offsets_ns[0]


@dataclass(frozen=True)
class _Held(Generic[CalibT]):
    stamp_ns: int
    seq: int  # arrival order, across keys
    log_time_ns: int
    calibration: CalibT


@dataclass(frozen=True)
class _Choice(Generic[CalibT]):
    """The calibration an image's stamp chooses among those held, and from when on no
    calibration still to come can change that: once now - the key's lag bound reaches
    `final_at_ns` (None: already final)."""

    held: _Held[CalibT] | None
    final_at_ns: int | None


@dataclass
class _Waiting(Generic[ImageT]):
    image: ImageT
    stamp_ns: int
    log_time_ns: int
    key: Hashable | None  # of its calibration stream; None: it needs none
    clock: tuple[int | None, ...] | None = None  # clock off: its nearest offsets, per LiDAR
    choice: _Choice[Any] | None = None
    version: int = -1  # of its key's stream when `choice` was made
    decided: Decision[ImageT, Any, Any] | None = None


class _Lag:
    """The lag bound of one sensor (see the module's docstring)."""

    def __init__(self) -> None:
        self.largest: int | None = None

    def see(self, stamp_ns: int, log_time_ns: int) -> None:
        lag = log_time_ns - stamp_ns
        if self.largest is None or lag > self.largest:
            self.largest = lag

    @property
    def bound(self) -> int:
        if self.largest is None:
            return LAG_LIMIT_NS
        return min(LAG_LIMIT_NS, max(0, self.largest) + LAG_SLACK_NS)


class _Calibrations(Generic[CalibT]):
    """The calibrations held for one key, by stamp, and that key's lag bound."""

    def __init__(self) -> None:
        self.held: list[_Held[CalibT]] = []  # sorted by (stamp, arrival)
        self.lag = _Lag()
        self.version = 0  # counts arrivals: a choice made before one may be stale

    def add(self, held: _Held[CalibT]) -> None:
        bisect.insort(self.held, held, key=lambda h: (h.stamp_ns, h.seq))
        self.lag.see(held.stamp_ns, held.log_time_ns)
        self.version += 1

    def choose(self, stamp_ns: int, max_sync_ns: int) -> _Choice[CalibT]:
        """Choose by the rules of the module's docstring among those held."""
        t = stamp_ns
        near = [h for h in self.held if abs(h.stamp_ns - t) <= max_sync_ns]
        if near:
            best = min(near, key=lambda h: (abs(h.stamp_ns - t), h.stamp_ns, h.seq))
            distance = abs(best.stamp_ns - t)
            return _Choice(best, None if distance == 0 else t + distance)
        before = [h for h in self.held if h.stamp_ns < t]
        if before:  # the first received of the latest stamp
            latest = max(h.stamp_ns for h in before)
            best = min((h for h in before if h.stamp_ns == latest), key=lambda h: h.seq)
            return _Choice(best, t + max_sync_ns + 1)
        if self.held:  # all stamped after: sorted, so the first is the earliest
            return _Choice(self.held[0], self.held[0].stamp_ns)
        return _Choice(None, _NEVER)

    def release(self, cutoff_ns: int, stale_ns: int) -> None:
        """Drop those stamped before cutoff_ns but the latest of them (the one in force),
        and those logged before stale_ns but that one."""
        held = self.held
        while len(held) > 1 and held[1].stamp_ns < cutoff_ns:
            # Of equal stamps the first received is the one chosen: keep it.
            del held[1 if held[1].stamp_ns == held[0].stamp_ns else 0]
        in_force = 1 if held and held[0].stamp_ns < cutoff_ns else 0
        if any(h.log_time_ns < stale_ns for h in held[in_force:]):
            held[in_force:] = [h for h in held[in_force:] if h.log_time_ns >= stale_ns]


class _Scans(Generic[ScanT]):
    """The scans held of one LiDAR, in arrival order, its newest stamp and lag bound."""

    def __init__(self) -> None:
        self.held: deque[tuple[int, int, ScanT]] = deque()  # (stamp, log time, scan)
        self.newest_ns: int | None = None
        self.lag = _Lag()

    def add(self, scan: ScanT, stamp_ns: int, log_time_ns: int) -> None:
        self.lag.see(stamp_ns, log_time_ns)
        self.held.append((stamp_ns, log_time_ns, scan))
        if self.newest_ns is None or stamp_ns > self.newest_ns:
            self.newest_ns = stamp_ns

    def nearest(self, stamp_ns: int) -> tuple[int, int, ScanT] | None:
        """Return the held scan nearest `stamp_ns` (ties: the earlier stamp, then the
        first received), or None."""
        return min(self.held, key=lambda s: (abs(s[0] - stamp_ns), s[0]), default=None)

    def release(self, cutoff_ns: int, stale_ns: int) -> None:
        """Drop the scans stamped before cutoff_ns, or logged before stale_ns."""
        held = self.held
        while held and (held[0][0] < cutoff_ns or held[0][1] < stale_ns):
            held.popleft()


class Pairing(Generic[ImageT, ScanT, CalibT]):
    """Pair images with each LiDAR's scans and with calibrations as the module's
    docstring says; bounded memory.

    `lidars` names the LiDARs (any hashable keys; one, None, by default). Feed every
    scan (with its LiDAR's key), calibration and image in log-time order (`add_scan`,
    `add_calibration`, `add_image`) and tell it the time when any other message arrives
    (`advance`); each returns the decisions made, in arrival order. `finish` decides
    the rest.
    """

    CLOCK = "clock"
    NO_SCAN = "no scan"

    def __init__(self, max_sync_ns: int, lidars: Sequence[Hashable] = (None,)) -> None:
        if not lidars or len(set(lidars)) != len(lidars):
            raise ValueError(f"a pairing needs distinct LiDARs, got {lidars!r}")
        self.max_sync_ns = max_sync_ns
        self.lidars = tuple(lidars)
        self._scans: dict[Hashable, _Scans[ScanT]] = {k: _Scans() for k in self.lidars}
        self._waiting: deque[_Waiting[ImageT]] = deque()
        self._calibrations: dict[Hashable, _Calibrations[CalibT]] = {}
        self._arrivals = itertools.count()
        self._camera = _Lag()
        self._now = -(2**63)

    @property
    def held_scans(self) -> int:
        """Return how many scans are held, over every LiDAR."""
        return sum(len(s.held) for s in self._scans.values())

    @property
    def held_images(self) -> int:
        """Return how many images are held (waiting, or decided behind one waiting)."""
        return len(self._waiting)

    @property
    def held_calibrations(self) -> int:
        """Return how many calibrations are held, over every key."""
        return sum(len(c.held) for c in self._calibrations.values())

    def waiting(self) -> Iterator[ImageT]:
        """Yield the images not released yet, in arrival order."""
        return (w.image for w in self._waiting)

    def advance(self, now_ns: int) -> list[Decision[ImageT, ScanT, CalibT]]:
        """Note that the stream has reached log time now_ns; return what that decides."""
        self._now = max(self._now, now_ns)
        return self._decide(final=False)

    def add_scan(
        self, scan: ScanT, stamp_ns: int, log_time_ns: int, lidar: Hashable = None
    ) -> list[Decision[ImageT, ScanT, CalibT]]:
        """Take a scan of LiDAR `lidar` (one of the pairing's); return what it decides.

        Raises KeyError for a LiDAR the pairing was not made for.
        """
        self._now = max(self._now, log_time_ns)
        self._scans[lidar].add(scan, stamp_ns, log_time_ns)
        return self._decide(final=False)

    def add_calibration(
        self, calibration: CalibT, key: Hashable, stamp_ns: int, log_time_ns: int
    ) -> list[Decision[ImageT, ScanT, CalibT]]:
        """Take a calibration for the images of `key`; return what it decides.

        A message that serves several keys (its topic, its frame_id) is added once per key.
        """
        self._now = max(self._now, log_time_ns)
        stream = self._calibrations.setdefault(key, _Calibrations())
        stream.add(_Held(stamp_ns, next(self._arrivals), log_time_ns, calibration))
        return self._decide(final=False)

    def add_image(
        self,
        image: ImageT,
        stamp_ns: int,
        log_time_ns: int,
        calibration_key: Hashable | None = None,
    ) -> list[Decision[ImageT, ScanT, CalibT]]:
        """Take an image, and the key of its calibrations (None: it needs none); return
        what is decided now (it, possibly, among others)."""
        self._now = max(self._now, log_time_ns)
        waiting = _Waiting(image, stamp_ns, log_time_ns, calibration_key)
        if stamp_ns - log_time_ns > max(self.max_sync_ns, 0):  # taken after it was logged
            waiting.clock = self._nearest_offsets(stamp_ns)
        else:
            self._camera.see(stamp_ns, log_time_ns)
        self._waiting.append(waiting)
        return self._decide(final=False)

    def finish(self) -> list[Decision[ImageT, ScanT, CalibT]]:
        """Decide every image still waiting (the recording has ended)."""
        return self._decide(final=True)

    # -- the rules

    def _ready(self, w: _Waiting[ImageT]) -> bool:
        if self._now > w.log_time_ns + LAG_LIMIT_NS:
            return True
        return self._scan_final(w) and self._calibration_final(w)

    def _scan_final(self, w: _Waiting[ImageT]) -> bool:
        if w.clock is not None:
            return True
        return all(self._lidar_final(w, scans) for scans in self._scans.values())

    def _lidar_final(self, w: _Waiting[ImageT], scans: _Scans[ScanT]) -> bool:
        """Return whether no scan of this LiDAR still to come can be nearer w's stamp."""
        if self._now > w.log_time_ns and (
            scans.newest_ns is not None and scans.newest_ns >= w.stamp_ns
        ):
            return True
        return self._now > w.stamp_ns + self.max_sync_ns + scans.lag.bound

    def _calibration_final(self, w: _Waiting[ImageT]) -> bool:
        choice = self._choice(w)
        if choice is None or choice.final_at_ns is None:
            return True
        stream = self._calibrations.get(w.key)
        bound = LAG_LIMIT_NS if stream is None else stream.lag.bound
        return self._now - bound >= choice.final_at_ns

    def _choice(self, w: _Waiting[ImageT]) -> _Choice[CalibT] | None:
        """Return the calibration w's stamp chooses now (None: it needs none)."""
        if w.key is None:
            return None
        stream = self._calibrations.get(w.key)
        if stream is None:
            return _Choice(None, _NEVER)
        if w.version != stream.version:
            w.choice = stream.choose(w.stamp_ns, self.max_sync_ns)
            w.version = stream.version
        return w.choice

    def _pair(self, w: _Waiting[ImageT]) -> Decision[ImageT, ScanT, CalibT]:
        choice = self._choice(w)
        calibration = None if choice is None or choice.held is None else choice.held.calibration
        none = (None,) * len(self.lidars)
        if w.clock is not None:
            return Decision(w.image, none, w.clock, self.CLOCK, calibration)
        t = w.stamp_ns
        chosen: list[ScanT | None] = []
        offsets: list[int | None] = []
        for scans in self._scans.values():
            best = scans.nearest(t)
            offsets.append(None if best is None else t - best[0])
            near = best is not None and abs(t - best[0]) <= self.max_sync_ns
            chosen.append(best[2] if near and best is not None else None)
        reason = "" if any(s is not None for s in chosen) else self.NO_SCAN
        return Decision(w.image, tuple(chosen), tuple(offsets), reason, calibration)

    def _nearest_offsets(self, stamp_ns: int) -> tuple[int | None, ...]:
        nearest = (scans.nearest(stamp_ns) for scans in self._scans.values())
        return tuple(None if best is None else stamp_ns - best[0] for best in nearest)

    def _decide(self, *, final: bool) -> list[Decision[ImageT, ScanT, CalibT]]:
        for w in self._waiting:
            if w.decided is None and (final or self._ready(w)):
                w.decided = self._pair(w)
        out = []
        while self._waiting and self._waiting[0].decided is not None:
            decided = self._waiting.popleft().decided
            assert decided is not None
            out.append(decided)
        self._release()
        return out

    def _release(self) -> None:
        """Drop the scans and calibrations no image still to come, nor any waiting, can
        want."""
        cutoff = self._now - self._camera.bound - self.max_sync_ns
        scan_cutoff = cutoff
        by_key: dict[Hashable, int] = {}
        for w in self._waiting:
            if w.decided is None:
                wants = w.stamp_ns - self.max_sync_ns
                scan_cutoff = min(scan_cutoff, wants)
                if w.key is not None:
                    by_key[w.key] = min(by_key.get(w.key, cutoff), wants)
        stale = self._now - 2 * LAG_LIMIT_NS  # whatever its stamp says
        for scans in self._scans.values():
            scans.release(scan_cutoff, stale)
        for key, stream in self._calibrations.items():
            stream.release(by_key.get(key, cutoff), stale)


KeyT = TypeVar("KeyT", bound=tuple[int, ...])
ItemT = TypeVar("ItemT")


class ReorderBuffer(Generic[KeyT, ItemT]):
    """Output items pushed in any order, released in key order up to a watermark."""

    def __init__(self) -> None:
        self._heap: list[tuple[KeyT, int, ItemT]] = []
        self._order = itertools.count()  # equal keys: first pushed, first out

    def __len__(self) -> int:
        return len(self._heap)

    def push(self, key: KeyT, item: ItemT) -> None:
        """Add an item to be released at `key`."""
        heapq.heappush(self._heap, (key, next(self._order), item))

    def release(self, mark: KeyT | None) -> Iterator[tuple[KeyT, ItemT]]:
        """Yield (key, item) of every item keyed below `mark` (all of them for None),
        in key order, removing them."""
        while self._heap and (mark is None or self._heap[0][0] < mark):
            key, _, item = heapq.heappop(self._heap)
            yield key, item
