from __future__ import annotations

import numpy as np
import pytest

from herdsman.controller.hal.types import compact_index


@pytest.mark.parametrize(
    ("indices", "expected"),
    [
        ([], slice(0, 0)),
        ([4], slice(4, 5)),
        ([0, 1, 2, 3], slice(0, 4, 1)),
        ([1, 3, 5], slice(1, 6, 2)),
    ],
)
def test_evenly_spaced_indices_become_slices(indices: list[int], expected: slice) -> None:
    array = np.array(indices, dtype=np.intp)
    compact = compact_index(array)
    assert compact == expected
    data = np.arange(10) * 10
    np.testing.assert_array_equal(data[compact], data[array])


@pytest.mark.parametrize("indices", [[0, 1, 3], [3, 2, 1], [2, 2]])
def test_other_indices_are_kept(indices: list[int]) -> None:
    array = np.array(indices, dtype=np.intp)
    assert compact_index(array) is array
