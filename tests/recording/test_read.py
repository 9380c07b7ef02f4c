"""Reading ahead in a thread: same items, same order, errors and early stops handled."""

from __future__ import annotations

import threading
from collections.abc import Iterator

import pytest

from mcapfuse.recording.read import prefetch


def test_items_come_in_order() -> None:
    assert list(prefetch(iter(range(1000)), depth=3)) == list(range(1000))
    assert list(prefetch(iter([]), depth=1)) == []


def test_an_error_comes_after_the_items_before_it() -> None:
    def items() -> Iterator[int]:
        yield 1
        yield 2
        raise ValueError("broken at 3")

    got = []
    with pytest.raises(ValueError, match="broken at 3"):
        for item in prefetch(items(), depth=8):
            got.append(item)
    assert got == [1, 2]


def test_stopping_early_stops_the_thread() -> None:
    produced = []

    def items() -> Iterator[int]:
        for i in range(10_000):
            produced.append(i)
            yield i

    stream = prefetch(items(), depth=2)
    assert next(stream) == 0
    stream.close()  # the consumer gives up: the thread must not run on
    assert not any(t.name == "mcap-reader" for t in threading.enumerate())
    assert len(produced) < 10
