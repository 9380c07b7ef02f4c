"""fusion.sort.stable_argsort: numpy's stable argsort, whatever the values."""

from __future__ import annotations

import numpy as np
import pytest

from mcapfuse.fusion.sort import stable_argsort


@pytest.mark.parametrize(
    "values",
    [
        [3.0, 1.0, 2.0],
        [2.0, 1.0, 2.0, 1.0, 2.0],  # ties: earlier first
        [0.0, -0.0, 1.0, -0.0],  # signed zeros compare equal: a tie
        [np.nan, 1.0, np.nan, 0.5],  # two NaN: last, in input order
        [np.nan, 1.0, 0.5],
        [np.inf, -np.inf, 1.0, np.inf],
        [],
        [7.0],
    ],
)
def test_equals_numpys_stable_sort(values: list[float]) -> None:
    array = np.asarray(values, dtype=np.float64)
    assert stable_argsort(array).tolist() == np.argsort(array, kind="stable").tolist()


def test_random_values_with_and_without_ties() -> None:
    rng = np.random.default_rng(7)
    for _ in range(20):
        distinct = rng.normal(size=3000)
        tied = np.round(distinct, 1)  # many equal values
        for values in (distinct, tied, distinct.astype(np.float32)):
            assert np.array_equal(stable_argsort(values), np.argsort(values, kind="stable"))
