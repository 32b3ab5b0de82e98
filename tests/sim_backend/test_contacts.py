"""Contact detection over the cell grid and the Verlet list agrees with brute force."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from herdsman.sim_backend.reduced_order.contacts import (
    ContactTracker,
    ContactWorkspace,
    find_contact_pairs,
    find_contact_pairs_numpy,
)


def brute_force(x: np.ndarray, y: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """All pairs i < j with (x_i − x_j)² + (y_i − y_j)² < (r_i + r_j)², the same arithmetic."""
    i, j = np.triu_indices(x.size, k=1)
    gap_x, gap_y, reach = x[i] - x[j], y[i] - y[j], radius[i] + radius[j]
    touching = gap_x * gap_x + gap_y * gap_y < reach * reach
    return np.stack([i[touching], j[touching]], axis=1)


@st.composite
def groups(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n = draw(st.integers(0, 60))
    scale = draw(st.sampled_from([0.1, 1.0, 10.0, 1e5, 1e12]))  # crowded … sparse … k-d tree
    coordinate = st.floats(-1.0, 1.0, allow_nan=False)
    x = draw(arrays(np.float64, n, elements=coordinate)) * scale
    y = draw(arrays(np.float64, n, elements=coordinate)) * scale
    if n >= 2 and draw(st.booleans()):
        x[1], y[1] = x[0], y[0]  # coincident centres
    radius = draw(arrays(np.float64, n, elements=st.floats(0.0, 1.0, allow_nan=False)))
    return x, y, radius


@settings(max_examples=300, deadline=None)
@given(groups())
def test_grid_pairs_equal_brute_force(group: tuple[np.ndarray, np.ndarray, np.ndarray]) -> None:
    x, y, radius = group
    want = brute_force(x, y, radius)
    for search in (find_contact_pairs, find_contact_pairs_numpy):  # compiled, numpy
        pairs = search(x, y, radius)
        assert pairs.dtype == np.intp
        assert pairs.shape == (want.shape[0], 2)
        np.testing.assert_array_equal(pairs, want)


@pytest.mark.parametrize("spacing_m", [0.3, 1.0, 2.0])
def test_the_compiled_grid_equals_the_numpy_one_on_large_groups(spacing_m: float) -> None:
    rng = np.random.default_rng(int(spacing_m * 10))
    n = 20_000
    side = int(np.sqrt(n))
    x = (np.arange(n) % side) * spacing_m + rng.normal(0.0, 0.2, n)
    y = (np.arange(n) // side) * spacing_m + rng.normal(0.0, 0.2, n)
    radius = rng.uniform(0.1, 0.6 * spacing_m, n)
    compiled = find_contact_pairs(x, y, radius)
    assert compiled.shape[0] > 0
    np.testing.assert_array_equal(compiled, find_contact_pairs_numpy(x, y, radius))


def test_a_reused_workspace_gives_the_same_pairs_as_a_fresh_one() -> None:
    rng = np.random.default_rng(0)
    workspace = ContactWorkspace()
    radius = rng.uniform(0.1, 0.4, 500)
    for spread_m in (5.0, 30.0, 3.0, 1e4, 10.0):  # the cell table grows and is reused
        x, y = rng.uniform(0, spread_m, (2, 500))
        np.testing.assert_array_equal(
            find_contact_pairs(x, y, radius, workspace=workspace), brute_force(x, y, radius)
        )


def test_the_documented_example() -> None:
    x = np.array([0.0, 0.5, 5.0])
    assert find_contact_pairs(x, np.zeros(3), np.full(3, 0.3)).tolist() == [[0, 1]]


@pytest.mark.parametrize("skin_m", [0.0, None, 2.0])
def test_the_verlet_list_stays_exact_while_robots_wander_and_jump(skin_m: float | None) -> None:
    rng = np.random.default_rng(1)
    n = 200
    radius = rng.uniform(0.1, 0.3, n)
    x, y = rng.uniform(0, 8.0, (2, n))
    tracker = ContactTracker(radius, skin_m=skin_m)
    previous: set[tuple[int, int]] = set()
    events = 0
    for step in range(60):
        if step:
            x = x + rng.normal(0, 0.02, n)
            y = y + rng.normal(0, 0.02, n)
        if step % 17 == 16:
            x[rng.integers(n)] += 3.0  # one robot jumps far: the list must be rebuilt
        new = tracker.update(x, y)
        expected = brute_force(x, y, radius)
        np.testing.assert_array_equal(tracker.pairs, expected)
        now = {(int(i), int(j)) for i, j in expected}
        assert new == len(now - previous)
        events += new
        previous = now
    assert tracker.events == events > 0
    if skin_m == 2.0:
        assert tracker.rebuilds < 20  # small moves reuse the list


def test_small_moves_reuse_the_list_and_a_large_one_rebuilds_it() -> None:
    radius = np.full(3, 0.25)
    tracker = ContactTracker(radius, skin_m=0.4)
    x, y = np.array([0.0, 0.45, 5.0]), np.zeros(3)
    assert tracker.update(x, y) == 1  # present at the first check: one event
    tracker.update(x + np.array([0.0, 0.19, 0.0]), y)  # within skin / 2
    assert tracker.rebuilds == 1
    assert tracker.pairs.shape == (0, 2)
    tracker.update(x, y)
    assert tracker.events == 2  # separated and touched again
    tracker.update(x + np.array([0.0, 0.0, 0.21]), y)  # beyond skin / 2
    assert tracker.rebuilds == 2


def test_pairs_are_a_copy() -> None:
    tracker = ContactTracker(np.full(2, 0.5))
    tracker.update(np.zeros(2), np.zeros(2))
    tracker.pairs[...] = 7
    assert tracker.pairs.tolist() == [[0, 1]]


def test_a_negative_skin_is_refused() -> None:
    with pytest.raises(ValueError, match="skin"):
        ContactTracker(np.ones(2), skin_m=-1.0)


def test_the_default_skin_grows_when_every_check_would_rebuild() -> None:
    radius = np.full(3, 0.3)  # default skin 0.15: a list lasts while robots move < 0.075 m
    x, y = np.array([0.0, 0.5, 10.0]), np.zeros(3)
    fixed = ContactTracker(radius, skin_m=0.15)
    adaptive = ContactTracker(radius)
    for step in range(10):  # 0.1 m per check, as at 10 Hz
        moved = x + 0.1 * step * np.array([1.0, 1.0, -1.0])
        assert adaptive.update(moved, y) == fixed.update(moved, y)
        np.testing.assert_array_equal(adaptive.pairs, fixed.pairs)
    assert fixed.rebuilds == 10
    assert adaptive.rebuilds < 7
