"""Frame payloads through shared memory: what goes in comes out, slots reused and grown."""

from __future__ import annotations

from multiprocessing.shared_memory import SharedMemory
from pathlib import Path

import numpy as np
import pytest

from mcapfuse import transfer
from mcapfuse.transfer import PayloadSlots, give_back, take


def cloud(n: int, k: int = 4, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).normal(size=(n, k)).astype(np.float32)


def test_payload_round_trip() -> None:
    slots = PayloadSlots()
    try:
        points = cloud(1001)
        image = bytes(range(256)) * 3 + b"\x01"  # 769 bytes: the scan's offset is aligned
        put = slots.put(image, points)
        assert put is not None
        _, payload = put
        assert payload.cloud_offset % 64 == 0 and payload.cloud_offset >= len(image)
        data, (got,) = take(payload)
        assert data == image
        np.testing.assert_array_equal(got, points)
        got[0, 0] = 99.0  # a copy: the segment is untouched
        np.testing.assert_array_equal(take(payload)[1][0], points)
    finally:
        slots.close()


def test_a_non_contiguous_scan_is_copied_in_order() -> None:
    slots = PayloadSlots()
    try:
        wide = cloud(500, 6)
        put = slots.put(b"png", wide[:, ::2])
        assert put is not None
        np.testing.assert_array_equal(take(put[1])[1][0], wide[:, ::2])
    finally:
        slots.close()


def test_several_scans_round_trip_each_aligned() -> None:
    """A frame of several LiDARs: each scan (of its own width) comes back as it went,
    each on a 64-byte boundary after the one before it."""
    slots = PayloadSlots()
    try:
        scans = [cloud(333, 4, seed=1), cloud(0, 5), cloud(1000, 5, seed=2)]
        put = slots.put(b"x" * 100, *scans)
        assert put is not None
        payload = put[1]
        offsets = payload.cloud_offsets
        assert all(o % 64 == 0 for o in offsets) and offsets[0] >= 100
        assert offsets[1] >= offsets[0] + scans[0].nbytes and offsets[2] >= offsets[1]
        data, got = take(payload)
        assert data == b"x" * 100 and len(got) == 3
        for want, have in zip(scans, got, strict=True):
            np.testing.assert_array_equal(have, want)
    finally:
        slots.close()


def test_slots_are_reused_and_grown() -> None:
    slots = PayloadSlots()
    try:
        first = slots.put(b"a", cloud(10))
        second = slots.put(b"b", cloud(10))
        assert first is not None and second is not None
        assert first[0] != second[0]  # both in flight: two slots
        slots.release(first[0])
        again = slots.put(b"c", cloud(10))
        assert again is not None
        assert again[0] == first[0] and again[1].segment == first[1].segment
        slots.release(again[0])
        big = cloud(transfer.MIN_SEGMENT // 8)  # 2 MiB of float32 (N, 4): past the 1 MiB slot
        grown = slots.put(b"d", big)
        assert grown is not None and grown[0] == first[0]
        assert grown[1].segment != first[1].segment
        with pytest.raises(FileNotFoundError):  # the small segment is gone
            SharedMemory(name=first[1].segment)
        np.testing.assert_array_equal(take(grown[1])[1][0], big)
    finally:
        slots.close()
    for put in (second, grown):
        with pytest.raises(FileNotFoundError):
            SharedMemory(name=put[1].segment)


def test_no_room_means_the_pipe(monkeypatch: pytest.MonkeyPatch) -> None:
    class Full:
        f_bavail, f_frsize = 10, 4096  # 40 KiB free

    monkeypatch.setattr("os.statvfs", lambda path: Full())
    slots = PayloadSlots()
    try:
        assert slots.put(b"png", cloud(100)) is None
    finally:
        slots.close()


def test_results_come_back_through_the_slot() -> None:
    slots = PayloadSlots()
    try:
        put = slots.put(b"png bytes", cloud(1000))
        assert put is not None
        slot, payload = put
        take(payload)  # the worker maps the segment and copies the frame out
        parts = [b"jpeg one", b"", b"jpeg three" * 1000, bytes(range(256))]
        lengths = give_back(payload, parts)
        assert lengths == tuple(len(p) for p in parts)
        assert slots.take_back(slot, lengths) == parts
        too_big = [b"x" * (transfer.MIN_SEGMENT + 1)]
        assert give_back(payload, too_big) is None  # the pipe then
    finally:
        slots.close()


@pytest.mark.skipif(not Path("/dev/shm").is_dir(), reason="reserves memory in /dev/shm only")
def test_a_segment_whose_memory_cannot_be_reserved_is_not_used(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    def full(fd: int, offset: int, length: int) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr("os.posix_fallocate", full)
    before = set(Path("/dev/shm").glob("psm_*"))
    slots = PayloadSlots()
    try:
        assert slots.put(b"png", cloud(100)) is None
    finally:
        slots.close()
    assert set(Path("/dev/shm").glob("psm_*")) == before  # made, then removed
