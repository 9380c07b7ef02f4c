"""mcapfuse.sync: which scan each image gets, when it is decided, and what is held meanwhile."""

from __future__ import annotations

import numpy as np
import pytest

from mcapfuse.sync import LAG_LIMIT_NS, LAG_SLACK_NS, Decision, Pairing, ReorderBuffer

MS = 1_000_000
SYNC = 50 * MS


def run(
    events: list[tuple[int, str, int, int]], max_sync_ns: int = SYNC
) -> tuple[dict[int, int | None], list[tuple[int, int]]]:
    """Feed (log time, "scan"|"image", stamp, id) in log-time order; return each image's
    scan id (None: unpaired) and, after every event, (held images, held scans)."""
    pairing: Pairing[int, int, int] = Pairing(max_sync_ns)
    got: dict[int, int | None] = {}
    held = []

    def take(decisions: list[Decision[int, int, int]]) -> None:
        for d in decisions:
            assert d.image not in got, "an image decided twice"
            got[d.image] = d.scan

    for log, kind, stamp, ident in sorted(events):
        take(pairing.advance(log))
        if kind == "scan":
            take(pairing.add_scan(ident, stamp, log))
        else:
            take(pairing.add_image(ident, stamp, log))
        held.append((pairing.held_images, pairing.held_scans))
    take(pairing.finish())
    return got, held


def drive(
    n: int,
    *,
    camera_lag_ns: int = 0,
    lidar_until: int | None = None,
    camera_every_ns: int = 100 * MS,
    camera_offset_ns: int = 0,
) -> list[tuple[int, str, int, int]]:
    """Scans k every 100 ms (id k, up to lidar_until), images i (id 1000 + i)."""
    events = []
    for k in range(n if lidar_until is None else lidar_until):
        events.append((k * 100 * MS, "scan", k * 100 * MS, k))
    for i in range(n * 100 * MS // camera_every_ns):
        stamp = i * camera_every_ns + camera_offset_ns
        events.append((i * camera_every_ns + camera_lag_ns, "image", stamp, 1000 + i))
    return events


def nearest(stamp: int, scans: range) -> int | None:
    """The scan nearest `stamp` among scans k (stamped k * 100 ms), by brute force."""
    best = min(scans, key=lambda k: (abs(k * 100 * MS - stamp), k), default=None)
    return best if best is not None and abs(best * 100 * MS - stamp) <= SYNC else None


@pytest.mark.parametrize("lag_ms", [0, 450, 1000, 2000])
def test_images_logged_late_get_the_scan_their_stamp_says(lag_ms: int) -> None:
    got, _ = run(drive(60, camera_lag_ns=lag_ms * MS))
    assert got == {1000 + i: i for i in range(60)}


def test_a_camera_faster_than_the_lidar() -> None:
    every = 100 * MS // 3
    got, _ = run(drive(30, camera_every_ns=every))
    assert got == {1000 + i: nearest(i * every, range(30)) for i in range(90)}
    assert [i for i, v in got.items() if v is None] == [1089]  # 66.7 ms after the last scan


def test_a_lidar_that_stops_leaves_images_unpaired_and_held_memory_flat() -> None:
    n = 3000  # five minutes at 10 Hz, the LiDAR lost after 5 s
    got, held = run(drive(n, lidar_until=50))
    assert [got[1000 + i] for i in range(50)] == list(range(50))
    assert all(got[1000 + i] is None for i in range(50, n))
    # Once the LiDAR has been seen, an image is decided within max_sync plus the slack.
    bound = (SYNC + LAG_SLACK_NS) // (100 * MS) + 2
    assert max(images for images, _ in held[200:]) <= bound
    assert max(scans for _, scans in held[200:]) <= bound


def test_a_lidar_that_starts_late() -> None:
    events = [e for e in drive(60) if e[1] == "image" or e[2] >= 2000 * MS]
    got, held = run(events)
    assert got == {1000 + i: (i if i >= 20 else None) for i in range(60)}
    # Before its first scan, images wait at most LAG_LIMIT_NS for one.
    assert max(images for images, _ in held) <= LAG_LIMIT_NS // (100 * MS) + 2


def test_a_camera_clock_ahead_is_reported_not_mispaired() -> None:
    pairing: Pairing[str, int, int] = Pairing(SYNC)
    for k in range(10):
        pairing.add_scan(k, k * 100 * MS, k * 100 * MS)
    # Stamped 300 ms after it was logged: scan 8 is nearest its stamp, but is not its scan.
    (decision,) = pairing.add_image("img", 800 * MS, 500 * MS)
    assert decision.scan is None and decision.reason == Pairing.CLOCK
    assert decision.offset_ns == 0


def test_ties_go_to_the_earlier_scan_and_duplicates_to_the_first() -> None:
    got, _ = run(
        [
            (0, "scan", 0, 1),
            (100 * MS, "scan", 100 * MS, 2),
            (100 * MS, "scan", 100 * MS, 3),  # the same stamp again
            (200 * MS, "image", 50 * MS, 10),
            (200 * MS, "image", 100 * MS, 11),
        ],
        max_sync_ns=SYNC,
    )
    assert got == {10: 1, 11: 2}


def test_decisions_come_in_arrival_order() -> None:
    pairing: Pairing[int, int, int] = Pairing(SYNC)
    pairing.add_scan(0, 0, 0)
    out = pairing.add_image(1, 200 * MS, 200 * MS)  # waits for a scan near its stamp
    out += pairing.add_image(2, 0, 210 * MS)  # could be decided at once: waits behind 1
    assert out == [] and pairing.held_images == 2
    out = pairing.add_scan(2, 200 * MS, 220 * MS)
    assert [(d.image, d.scan) for d in out] == [(1, 2), (2, 0)]


def test_scans_older_than_any_image_to_come_are_released() -> None:
    pairing: Pairing[int, int, int] = Pairing(SYNC)
    pairing.add_image(0, 0, 0)  # the camera is on time: its lag bound is the slack
    for k in range(100):
        pairing.add_scan(k, k * 100 * MS, k * 100 * MS)
    assert pairing.held_scans <= (LAG_SLACK_NS + SYNC) // (100 * MS) + 1


def test_reorder_buffer_releases_in_key_order_up_to_the_mark() -> None:
    buf: ReorderBuffer[tuple[int, ...], str] = ReorderBuffer()
    for key, item in [((3, 1), "c"), ((1, 2), "a"), ((2, 0, 1), "b1"), ((2, 0), "b0")]:
        buf.push(key, item)
    assert [i for _, i in buf.release((2, 0, 5))] == ["a", "b0", "b1"]
    assert len(buf) == 1
    buf.push((3, 1), "c2")  # an equal key: after the first pushed
    assert [i for _, i in buf.release(None)] == ["c", "c2"]


# -- calibrations ------------------------------------------------------------------------

S = 1_000_000_000
# An event: (log time, order, kind, stamp, id, key); kind "scan", "image" or "calib".
Event = tuple[int, int, str, int, int, str]


def run_calibrated(
    events: list[Event], max_sync_ns: int = SYNC
) -> tuple[dict[int, tuple[int | None, int | None]], list[tuple[int, int]]]:
    """Feed the events in (log time, order) order; return each image's (scan id,
    calibration id) and, after every event, (held images, held calibrations)."""
    pairing: Pairing[int, int, int] = Pairing(max_sync_ns)
    got: dict[int, tuple[int | None, int | None]] = {}
    held = []

    def take(decisions: list[Decision[int, int, int]]) -> None:
        for d in decisions:
            assert d.image not in got, "an image decided twice"
            got[d.image] = (d.scan, d.calibration)

    for log, _, kind, stamp, ident, key in sorted(events):
        take(pairing.advance(log))
        if kind == "scan":
            take(pairing.add_scan(ident, stamp, log))
        elif kind == "calib":
            take(pairing.add_calibration(ident, key, stamp, log))
        else:
            take(pairing.add_image(ident, stamp, log, key))
        held.append((pairing.held_images, pairing.held_calibrations))
    take(pairing.finish())
    return got, held


def reference(
    events: list[Event], max_sync_ns: int = SYNC
) -> dict[int, tuple[int | None, int | None]]:
    """Each image's scan and calibration by brute force over the whole recording.

    Scan: the nearest stamp within max_sync (ties: the earlier). Calibration, among those
    of its key logged at most LAG_LIMIT_NS after the image: the nearest stamp within
    max_sync (ties: the earlier stamp, then the first logged); else the latest stamped
    before it (the first logged of that stamp); else the earliest stamped after it.
    """
    ordered = sorted(events)
    scans = [(stamp, ident) for _, _, kind, stamp, ident, _ in ordered if kind == "scan"]
    out: dict[int, tuple[int | None, int | None]] = {}
    for log, _, kind, t, ident, key in ordered:
        if kind != "image":
            continue
        scan = None
        if scans:
            d, _, s_id = min((abs(s - t), s, i) for s, i in scans)
            scan = s_id if d <= max_sync_ns else None
        seen = [
            (stamp, rank, c_id)
            for rank, (c_log, _, c_kind, stamp, c_id, c_key) in enumerate(ordered)
            if c_kind == "calib" and c_key == key and c_log <= log + LAG_LIMIT_NS
        ]
        within = [
            (abs(stamp - t), stamp, rank, c)
            for stamp, rank, c in seen
            if abs(stamp - t) <= max_sync_ns
        ]
        before = [(-stamp, rank, c) for stamp, rank, c in seen if stamp < t]
        after = [(stamp, rank, c) for stamp, rank, c in seen if stamp > t]
        if within:
            calib: int | None = min(within)[3]
        elif before:
            calib = min(before)[2]
        elif after:
            calib = min(after)[2]
        else:
            calib = None
        out[ident] = (scan, calib)
    return out


def random_drive(seed: int, seconds: float = 6.0) -> list[Event]:
    """On-time scans at 10 Hz; cameras "a" and "b" at 10 Hz logged 0 to 2.4 s late (the
    same base lag: the core keeps scans by one camera lag bound);
    each camera's calibrations either per image (none, one or two: its stamp, or within
    40 ms of it, logged up to 250 ms before or after the image) or a few, stamped
    anywhere and logged up to 0.9 s out of stamp order (a latched one long before the
    drive, one after its first images, changes mid-drive).
    Lags stay within LAG_LIMIT_NS and jump by less than LAG_SLACK_NS above the first
    of each sensor's (the core's contract)."""
    rng = np.random.default_rng(seed)
    events: list[Event] = []
    n = round(seconds * 10)
    for k in range(n):
        events.append((k * 100 * MS, len(events), "scan", k * 100 * MS, k, ""))
    base = int(rng.integers(0, 2_000)) * MS  # one lag bound holds for every camera
    for c, key in enumerate("ab"):
        per_image = bool(rng.integers(0, 2))
        exact = bool(rng.integers(0, 2))
        for i in range(n):
            t = i * 100 * MS + c * 7 * MS
            log = t + base + int(rng.integers(0, 400)) * MS
            ident = 1000 * (c + 1) + i
            events.append((log, len(events), "image", t, ident, key))
            if not per_image:
                continue
            # A few images lack their own calibration, some get two.
            for j in range(int(rng.choice([0, 1, 1, 1, 2]))):
                stamp = t if exact and j == 0 else t + int(rng.integers(-40, 41)) * MS
                c_log = log + int(rng.integers(-250, 251)) * MS
                events.append((c_log, len(events), "calib", stamp, 10_000 * (j + 1) + ident, key))
        if not per_image:
            c_base = int(rng.integers(0, 2_000)) * MS
            stamps = [int(rng.integers(-500, 1_000)) * MS]
            if rng.random() < 0.5:
                stamps[0] = -10 * S  # latched: stamped long before, logged at the start
            if rng.random() < 0.5:  # one stamped just before, possibly logged after it
                stamps.append(max(stamps[0], 0) - int(rng.integers(0, 400)) * MS)
            stamps += [int(rng.integers(0, n * 100)) * MS for _ in range(int(rng.integers(0, 6)))]
            for j, stamp in enumerate(stamps):
                c_log = max(stamp, 0) + c_base + int(rng.integers(0, 900)) * MS
                events.append((c_log, len(events), "calib", stamp, 20_000 + 100 * c + j, key))
    return events


@pytest.mark.parametrize("seed", range(60))
def test_calibrations_by_stamp_equal_a_brute_force_over_random_log_orders(seed: int) -> None:
    events = random_drive(seed)
    got, _ = run_calibrated(events)
    assert got == reference(events)


def frames(
    n: int, lag_ns: int, calib_after_ns: int | None, change_at: int | None = None
) -> list[Event]:
    """Scans and images k every 100 ms (images logged lag_ns late), each image's own
    calibration logged calib_after_ns after it (None: none); calibration ids 1 (before
    image change_at) and 2 (from it on)."""
    events: list[Event] = []
    for k in range(n):
        t = k * 100 * MS
        events.append((t, len(events), "scan", t, k, ""))
        events.append((t + lag_ns, len(events), "image", t, 1000 + k, "cam"))
        if calib_after_ns is not None:
            ident = 2 if change_at is not None and k >= change_at else 1
            events.append((t + lag_ns + calib_after_ns, len(events), "calib", t, ident, "cam"))
    return events


@pytest.mark.parametrize("after_ms", [-20, 0, 20])
def test_each_image_gets_its_own_calibration_logged_late_before_or_after_it(after_ms: int) -> None:
    # The camera's messages logged 1.5 s after their stamps; a calibration change at 20.
    events = frames(40, 1500 * MS, after_ms * MS, change_at=20)
    got, _ = run_calibrated(events)
    assert got == {1000 + k: (k, 1 if k < 20 else 2) for k in range(40)}


def test_an_image_is_decided_once_its_own_calibration_is_in() -> None:
    pairing: Pairing[int, int, str] = Pairing(SYNC)
    pairing.add_calibration("old", "cam", 0, 0)
    pairing.add_scan(0, 100 * MS, 100 * MS)
    pairing.add_scan(1, 200 * MS, 200 * MS)
    # Its scan is final, but a calibration stamped nearer may still come: it waits.
    assert pairing.add_image(10, 100 * MS, 150 * MS, "cam") == []
    assert pairing.advance(300 * MS) == []
    (d,) = pairing.add_calibration("own", "cam", 100 * MS, 310 * MS)
    assert (d.image, d.scan, d.calibration) == (10, 0, "own")


def test_a_latched_calibration_serves_the_whole_drive() -> None:
    events = frames(100, 0, None)
    # Stamped 60 s before the drive, logged at its start (latched by the recorder).
    events.append((0, -1, "calib", -60 * S, 7, "cam"))
    got, held = run_calibrated(events)
    assert got == {1000 + k: (k, 7) for k in range(100)}
    assert max(c for _, c in held) == 1


def test_a_calibration_stamped_after_the_first_images_serves_them() -> None:
    events = frames(40, 0, None)
    events.append((1500 * MS, -1, "calib", 1500 * MS, 7, "cam"))  # nothing stamped earlier
    events.append((3000 * MS, -1, "calib", 3000 * MS, 8, "cam"))
    got, _ = run_calibrated(events)
    want = {1000 + k: (k, 7 if k * 100 * MS < 3000 * MS - SYNC else 8) for k in range(40)}
    assert got == want


def test_an_image_whose_key_never_gets_a_calibration_waits_at_most_the_lag_limit() -> None:
    events = frames(100, 0, None)
    got, held = run_calibrated(events)
    assert got == {1000 + k: (k, None) for k in range(100)}
    assert max(images for images, _ in held) <= LAG_LIMIT_NS // (100 * MS) + 2


def test_held_calibrations_and_images_stay_bounded_on_a_long_drive() -> None:
    n = 3000  # five minutes at 10 Hz, camera and calibrations 1.5 s late
    events = frames(n, 1500 * MS, 10 * MS)
    events.append((0, -1, "calib", -60 * S, 7, "other"))  # a latched one, another key
    for k in range(n):  # a second key, calibrated once a second, 200 ms late
        if k % 10 == 0:
            events.append((k * 100 * MS + 200 * MS, -1, "calib", k * 100 * MS, 50_000 + k, "b"))
    got, held = run_calibrated(events)
    assert got == {1000 + k: (k, 1) for k in range(n)}
    # Images wait for their calibration, logged with them: no more than the scans'
    # lag allows (1.5 s late: 15 images, plus the slack); calibrations per key about
    # camera lag bound + max_sync (25 at 10 Hz on "cam", 3 on "b") plus the one in force.
    assert max(images for images, _ in held[200:]) <= (1500 * MS + LAG_SLACK_NS) // (100 * MS) + 2
    per_key_cam = (1500 * MS + LAG_SLACK_NS + SYNC) // (100 * MS) + 2
    assert max(c for _, c in held[200:]) <= per_key_cam + 4 + 1


@pytest.mark.parametrize(
    ("held", "late", "want"),
    [
        # (stamp of the one held, (stamp, log time) of one logged as late as the key's lag
        # bound allows (1 s: lag 0 seen, plus the slack), the one the image must get).
        # Rule 1: held 30 ms after the image; one 10 ms after it comes 999 ms late.
        (1030 * MS, (1010 * MS, 2009 * MS), "late"),
        # Rule 2: held long before; one within max_sync comes 1 s late.
        (0, (1040 * MS, 2040 * MS), "late"),
        # Rule 3: held stamped 500 ms after; an earlier one, still after, comes 1 s late.
        (1500 * MS, (1200 * MS, 2200 * MS), "late"),
        # Each: one that is later than the bound allows is not waited for.
        (1030 * MS, (1010 * MS, 2041 * MS), "held"),
        (0, (1040 * MS, 2100 * MS), "held"),
        (1500 * MS, (1200 * MS, 2701 * MS), "held"),
    ],
)
def test_a_calibration_as_late_as_its_lag_bound_allows_still_counts(
    held: int, late: tuple[int, int], want: str
) -> None:
    pairing: Pairing[str, int, str] = Pairing(SYNC)
    pairing.add_calibration("held", "cam", held, max(held, 0))  # logged on time: bound 1 s
    pairing.add_scan(0, 1000 * MS, 1000 * MS)
    pairing.add_scan(1, 1100 * MS, 1100 * MS)
    out = pairing.add_image("img", 1000 * MS, 1000 * MS, "cam")
    stamp, log = late
    out += pairing.advance(log)
    out += pairing.add_calibration("late", "cam", stamp, log)
    out += pairing.finish()
    (d,) = out
    assert (d.scan, d.calibration) == (0, want)


# -- several LiDARs ----------------------------------------------------------------------


def two_lidar_drive(seed: int) -> tuple[list[Event], dict[str, list[tuple[int, int]]]]:
    """A drive of two LiDARs at other rates, phases and log lags (one dropping scans,
    the other lost for good part way), a camera at 10 Hz logged late; return the events
    (kind "scan:<lidar>" or "image") and each LiDAR's scans as (stamp, id)."""
    rng = np.random.default_rng(seed)
    events: list[Event] = []
    scans: dict[str, list[tuple[int, int]]] = {"left": [], "right": []}
    lost_from = int(rng.integers(10, 60))
    for lidar, period_ms, phase_ms, until in (("left", 100, 0, 60), ("right", 50, 25, lost_from)):
        lag = int(rng.integers(0, 300)) * MS
        for k in range(60 * 100 // period_ms):
            stamp = (k * period_ms + phase_ms + int(rng.integers(-5, 6))) * MS
            if stamp >= until * 100 * MS:
                break
            if lidar == "left" and rng.random() < 0.3:  # dropped scans: gaps of 200 ms
                continue
            ident = len(events)
            log = stamp + lag + int(rng.integers(0, 50)) * MS
            events.append((log, ident, f"scan:{lidar}", stamp, ident, ""))
            scans[lidar].append((stamp, ident))
    camera_lag = int(rng.integers(0, 1_500)) * MS
    phase = int(rng.integers(0, 100))
    for i in range(60):
        t = (i * 100 + phase) * MS
        log = t + camera_lag + int(rng.integers(0, 100)) * MS
        events.append((log, len(events), "image", t, 100_000 + i, ""))
    return events, scans


@pytest.mark.parametrize("seed", range(30))
def test_each_lidar_pairs_by_stamp_as_a_brute_force_says(seed: int) -> None:
    """Every image gets, of each LiDAR, the scan nearest its stamp within max_sync
    (ties: the earlier stamp), whatever the LiDARs' rates, lags and losses."""
    events, scans = two_lidar_drive(seed)
    pairing: Pairing[int, int, int] = Pairing(SYNC, ("left", "right"))
    got: dict[int, tuple[int | None, ...]] = {}

    def take(decisions: list[Decision[int, int, int]]) -> None:
        for d in decisions:
            assert d.image not in got, "an image decided twice"
            got[d.image] = d.scans

    for log, _, kind, stamp, ident, _ in sorted(events):
        take(pairing.advance(log))
        if kind == "image":
            take(pairing.add_image(ident, stamp, log))
        else:
            take(pairing.add_scan(ident, stamp, log, kind.split(":")[1]))
    take(pairing.finish())

    def nearest_of(lidar: str, t: int) -> int | None:
        d, _, ident = min((abs(s - t), s, i) for s, i in scans[lidar])
        return ident if d <= SYNC else None

    images = [(ident, t) for _, _, kind, t, ident, _ in events if kind == "image"]
    assert got == {i: (nearest_of("left", t), nearest_of("right", t)) for i, t in images}
    assert any(s[1] is None for s in got.values()), "the lost LiDAR leaves images without it"
