"""Visibility: the compiled cell-list search, hand cases, and agreement with the O(N²) one."""

from __future__ import annotations

import doctest
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import herdsman.controller.navigation.neighbours as neighbours_module
from herdsman.controller.hal.types import BoolArray, FloatArray
from herdsman.controller.navigation.neighbours import (
    Neighbourhood,
    find_neighbours,
)
from tests.navigation.references import find_neighbours_reference

SEARCHES = [find_neighbours, find_neighbours_reference]
SEARCH_IDS = ["compiled", "reference"]


def _line(n: int, spacing_m: float = 1.0) -> FloatArray:
    return np.column_stack([spacing_m * np.arange(n, dtype=np.float64), np.zeros(n)])


def _assert_same(got: Neighbourhood, want: Neighbourhood) -> None:
    np.testing.assert_array_equal(got.index, want.index)
    np.testing.assert_array_equal(got.distance_m, want.distance_m)


def _both(position: FloatArray, **options: object) -> Neighbourhood:
    """Both searches, which must agree exactly; returns the compiled one's result."""
    compiled = find_neighbours(position, **options)  # type: ignore[arg-type]
    reference = find_neighbours_reference(position, **options)  # type: ignore[arg-type]
    _assert_same(compiled, reference)
    return compiled


# --- hand cases (both implementations) ---------------------------------------------------


@pytest.mark.parametrize("search", SEARCHES, ids=SEARCH_IDS)
def test_a_line_of_robots_sees_its_nearest_neighbours_nearest_first(search: object) -> None:
    found = search(_line(5), k=3, view_radius_m=1.5)  # type: ignore[operator]
    assert found.index.tolist() == [
        [1, -1, -1],
        [0, 2, -1],  # tie at 1 m: lower index first
        [1, 3, -1],
        [2, 4, -1],
        [3, -1, -1],
    ]
    np.testing.assert_array_equal(found.distance_m[1], [1.0, 1.0, np.inf])
    assert found.count.tolist() == [1, 2, 2, 2, 1]
    assert found.valid.tolist()[0] == [True, False, False]
    wide = search(_line(5), k=2, view_radius_m=10.0)  # type: ignore[operator]
    assert wide.index.tolist() == [[1, 2], [0, 2], [1, 3], [2, 4], [3, 2]]
    np.testing.assert_array_equal(wide.distance_m[4], [1.0, 2.0])


@pytest.mark.parametrize("search", SEARCHES, ids=SEARCH_IDS)
def test_the_view_radius_is_inclusive(search: object) -> None:
    position = np.array([[0.0, 0.0], [3.0, 4.0], [0.0, -np.nextafter(5.0, np.inf)]])
    found = search(position, k=2, view_radius_m=5.0)  # type: ignore[operator]
    assert found.index.tolist() == [[1, -1], [0, -1], [-1, -1]]
    assert found.distance_m[0, 0] == 5.0


@pytest.mark.parametrize("search", SEARCHES, ids=SEARCH_IDS)
def test_the_field_of_view_is_a_cone_on_the_heading(search: object) -> None:
    # Robot 0 at the origin heading +x with a 90° view: it sees what lies within 45° of +x.
    position = np.array(
        [
            [0.0, 0.0],
            [2.0, 0.0],  # straight ahead
            [1.0, 0.99],  # 44.7° left: inside
            [1.0, -1.01],  # 45.3° right: outside
            [-1.0, 0.0],  # behind
            [0.0, 0.0],  # coincident: visible whatever the heading
        ]
    )
    heading = np.array([0.0, math.pi, 0.0, 0.0, 0.0, math.pi / 2])
    found = search(  # type: ignore[operator]
        position, k=5, view_radius_m=10.0, heading_rad=heading, fov_rad=math.pi / 2
    )
    assert found.index[0].tolist() == [5, 2, 1, -1, -1]
    # Robot 1 looks back (−x): robot 2 at 44.7° (1.41 m), robots 0 and 5 (2 m, by index)
    # and 4 (3 m) straight ahead; robot 3 at 45.3° is outside.
    assert found.index[1].tolist() == [2, 0, 5, 4, -1]
    # The full circle needs no heading; a heading given with it changes nothing.
    full = search(position, k=5, view_radius_m=10.0)  # type: ignore[operator]
    also_full = search(  # type: ignore[operator]
        position, k=5, view_radius_m=10.0, heading_rad=heading, fov_rad=2.0 * math.pi
    )
    _assert_same(full, also_full)
    assert sorted(full.index[0].tolist()) == [1, 2, 3, 4, 5]


@pytest.mark.parametrize("search", SEARCHES, ids=SEARCH_IDS)
def test_inactive_robots_see_nobody_but_are_seen(search: object) -> None:
    active = np.array([True, False, True])
    found = search(_line(3), k=2, view_radius_m=5.0, active=active)  # type: ignore[operator]
    assert found.index.tolist() == [[1, 2], [-1, -1], [1, 0]]
    assert np.isinf(found.distance_m[1]).all()


@pytest.mark.parametrize("search", SEARCHES, ids=SEARCH_IDS)
def test_coincident_robots_see_each_other_at_zero_distance(search: object) -> None:
    position = np.array([[1.0, 1.0], [1.0, 1.0], [1.0, 1.0], [1.5, 1.0]])
    found = search(position, k=3, view_radius_m=1.0)  # type: ignore[operator]
    assert found.index.tolist() == [[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]]
    np.testing.assert_array_equal(found.distance_m[0], [0.0, 0.0, 0.5])
    assert np.isfinite(found.distance_m).all()


def test_a_crowd_of_coincident_robots_takes_the_lowest_indices() -> None:
    # Everyone in one cell: the search stops after k, in index order.
    n = 20_000
    found = find_neighbours(np.full((n, 2), 7.0), k=4, view_radius_m=1.0)
    assert found.index[0].tolist() == [1, 2, 3, 4]
    assert found.index[2].tolist() == [0, 1, 3, 4]
    assert (found.index[5:] == [0, 1, 2, 3]).all()
    assert (found.distance_m == 0.0).all()
    small = np.full((300, 2), -2.0)
    _both(small, k=5, view_radius_m=3.0)


@pytest.mark.parametrize("search", SEARCHES, ids=SEARCH_IDS)
def test_k_larger_than_the_group_pads(search: object) -> None:
    found = search(_line(3), k=5, view_radius_m=10.0)  # type: ignore[operator]
    assert found.index.shape == (3, 5)
    assert found.index.tolist()[0] == [1, 2, -1, -1, -1]
    assert np.isinf(found.distance_m[:, 2:]).all()
    assert found.count.tolist() == [2, 2, 2]


@pytest.mark.parametrize("search", SEARCHES, ids=SEARCH_IDS)
@pytest.mark.parametrize("n", [0, 1])
def test_no_robot_or_a_single_robot_sees_nobody(search: object, n: int) -> None:
    found = search(np.zeros((n, 2)), k=3, view_radius_m=2.0)  # type: ignore[operator]
    assert found.index.shape == (n, 3)
    assert found.index.dtype == np.intp
    assert (found.index == -1).all()
    assert np.isinf(found.distance_m).all()


def test_groups_far_apart_and_spread_thinly_keep_memory_small() -> None:
    # Two clusters a million metres apart, and robots strewn over a continent: the cell
    # table keeps only occupied cells (and a sort falls back to merging for the last).
    rng = np.random.default_rng(4)
    clusters = np.concatenate([rng.uniform(0, 20, (400, 2)), rng.uniform(1e6, 1e6 + 20, (400, 2))])
    _both(clusters, k=4, view_radius_m=3.0)
    strewn = rng.uniform(-3e6, 3e6, (300, 2))
    strewn[::3] = strewn[1::3] + rng.normal(0.0, 0.5, strewn[::3].shape)
    _both(strewn, k=2, view_radius_m=1.0)
    huge = np.concatenate([rng.uniform(-1e300, 1e300, (30, 2)), rng.uniform(0, 2, (30, 2))])
    _both(huge, k=3, view_radius_m=1.0)


def test_dense_and_sparse_groups_relative_to_the_view_radius() -> None:
    # Cells are sized from the density: crowds far denser than the view radius, and robots
    # farther apart than it, both searched right.
    rng = np.random.default_rng(5)
    for spacing_m in (0.05, 0.5, 3.0, 30.0):
        position = rng.uniform(0.0, 40.0 * spacing_m, (1600, 2))
        _both(position, k=6, view_radius_m=10.0)
        heading = rng.uniform(-math.pi, math.pi, 1600)
        _both(position, k=3, view_radius_m=10.0, heading_rad=heading, fov_rad=1.0)


def test_bad_arguments_are_refused() -> None:
    position = _line(3)
    for search in SEARCHES:
        with pytest.raises(ValueError, match="k must be"):
            search(position, k=0, view_radius_m=1.0)
        with pytest.raises(ValueError, match="k must be"):
            search(position, k=True, view_radius_m=1.0)
        with pytest.raises(ValueError, match="view_radius_m"):
            search(position, k=1, view_radius_m=0.0)
        with pytest.raises(ValueError, match="view_radius_m"):
            search(position, k=1, view_radius_m=math.inf)
        with pytest.raises(ValueError, match="fov_rad"):
            search(position, k=1, view_radius_m=1.0, fov_rad=7.0)
        with pytest.raises(ValueError, match="needs heading_rad"):
            search(position, k=1, view_radius_m=1.0, fov_rad=1.0)
        with pytest.raises(ValueError, match="heading_rad must be finite"):
            search(
                position, k=1, view_radius_m=1.0, fov_rad=1.0, heading_rad=np.array([0, np.nan, 0])
            )
        with pytest.raises(ValueError, match="heading_rad must have shape"):
            search(position, k=1, view_radius_m=1.0, fov_rad=1.0, heading_rad=np.zeros(2))
        with pytest.raises(ValueError, match="finite"):
            search(np.array([[0.0, 0.0], [np.nan, 1.0]]), k=1, view_radius_m=1.0)
        with pytest.raises(ValueError, match="spreads beyond"):
            search(np.array([[-1e308, 0.0], [1e308, 1.0]]), k=1, view_radius_m=1.0)
        with pytest.raises(ValueError, match="shape"):
            search(np.zeros((3, 3)), k=1, view_radius_m=1.0)
        with pytest.raises(ValueError, match="active must have shape"):
            search(position, k=1, view_radius_m=1.0, active=np.ones(2, dtype=bool))


def test_the_docstring_example_runs() -> None:
    assert doctest.testmod(neighbours_module).failed == 0


# --- the compiled search against the O(N²) reference ---------------------------------------

# Coordinates on a coarse grid make exact ties and coincident robots common; the floats
# between them make everything else.
_coordinate = st.one_of(
    st.integers(-20, 20).map(lambda v: v * 0.5),
    st.floats(-12.0, 12.0, allow_nan=False, allow_subnormal=False),
)


@st.composite
def _scenes(draw: st.DrawFn) -> dict[str, object]:
    n = draw(st.integers(0, 60))
    position = np.array(
        [[draw(_coordinate), draw(_coordinate)] for _ in range(n)], dtype=np.float64
    ).reshape(n, 2)
    scale = draw(st.sampled_from([1.0, 1.0, 1e-3, 40.0]))
    options: dict[str, object] = {
        "position_xy_m": position * scale,
        "k": draw(st.integers(1, 8)),
        "view_radius_m": draw(st.floats(0.1, 30.0)) * scale,
    }
    if draw(st.booleans()):
        options["fov_rad"] = draw(st.floats(0.05, 2.0 * math.pi))
        options["heading_rad"] = np.array(
            [draw(st.floats(-4.0, 4.0)) for _ in range(n)], dtype=np.float64
        )
    if draw(st.booleans()):
        options["active"] = np.array([draw(st.booleans()) for _ in range(n)], dtype=np.bool_)
    return options


@settings(max_examples=300, deadline=None)
@given(scene=_scenes())
def test_compiled_search_equals_the_reference(scene: dict[str, object]) -> None:
    position = scene.pop("position_xy_m")
    found = _both(position, **scene)  # type: ignore[arg-type]
    n = found.index.shape[0]
    # Invariants: never itself, nearest first, padding last, no NaN.
    assert not np.isnan(found.distance_m).any()
    assert not (found.index == np.arange(n)[:, None]).any()
    padded = np.where(found.valid, found.distance_m, np.finfo(np.float64).max)
    assert (np.diff(padded, axis=1) >= 0).all()
    valid = found.valid
    assert (np.isfinite(found.distance_m) == valid).all()
    assert (np.sort(~valid, axis=1, kind="stable") == ~valid).all()
    active = scene.get("active")
    if isinstance(active, np.ndarray):
        assert (found.index[~active] == -1).all()


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(200, 1500),
    spread_m=st.sampled_from([5.0, 60.0, 600.0]),
    k=st.integers(1, 10),
)
def test_compiled_search_equals_the_reference_on_larger_groups(
    seed: int, n: int, spread_m: float, k: int
) -> None:
    rng = np.random.default_rng(seed)
    position = rng.uniform(0.0, spread_m, (n, 2))
    position[: n // 4] = np.round(position[: n // 4])  # ties and coincident robots
    heading = rng.uniform(-math.pi, math.pi, n)
    active: BoolArray = rng.random(n) > 0.1
    _both(position, k=k, view_radius_m=6.0, active=active)
    _both(position, k=k, view_radius_m=6.0, heading_rad=heading, fov_rad=2.5, active=active)
