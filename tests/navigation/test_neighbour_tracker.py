"""The neighbour search reused between updates: always the answer of the full search."""

from __future__ import annotations

import math
import os
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from herdsman.controller.hal.types import FloatArray
from herdsman.controller.navigation.neighbours import (
    Neighbourhood,
    NeighbourTracker,
    find_neighbours,
)
from tests.navigation.references import find_neighbours_reference


def _assert_same(got: Neighbourhood, want: Neighbourhood) -> None:
    np.testing.assert_array_equal(got.index, want.index)
    np.testing.assert_array_equal(got.distance_m, want.distance_m)


def _lanes(n: int, spacing_m: float = 2.0) -> FloatArray:
    lanes = 5
    row, lane = np.divmod(np.arange(n), lanes)
    return np.column_stack([row * spacing_m, lane * spacing_m]).astype(np.float64)


def _run(
    tracker: NeighbourTracker,
    positions: list[FloatArray],
    *,
    reference: bool,
    fov_rad: float = 2.0 * math.pi,
    seed: int = 0,
) -> None:
    """Every call of the tracker against a fresh search of the same scene."""
    rng = np.random.default_rng(seed)
    for position in positions:
        n = position.shape[0]
        heading = rng.uniform(-math.pi, math.pi, n)
        active = rng.random(n) > 0.1
        options = {
            "k": tracker._k,
            "view_radius_m": tracker._view_radius_m,
            "heading_rad": heading,
            "fov_rad": fov_rad,
            "active": active,
        }
        got = tracker.find(position, heading_rad=heading, active=active)
        search = find_neighbours_reference if reference else find_neighbours
        _assert_same(got, search(position, **options))  # type: ignore[arg-type]


def _walk(start: FloatArray, steps: int, step_m: float, seed: int) -> list[FloatArray]:
    """Positions of robots that each keep a random velocity, plus jitter."""
    rng = np.random.default_rng(seed)
    velocity = rng.normal(0.0, step_m, start.shape)
    out = [start]
    for _ in range(steps):
        out.append(out[-1] + velocity + rng.normal(0.0, 0.1 * step_m, start.shape))
    return out


@pytest.mark.parametrize("fov_deg", [360.0, 200.0, 90.0])
def test_a_wandering_group_gets_the_reference_answer_at_every_call(fov_deg: float) -> None:
    fov_rad = math.radians(fov_deg)
    tracker = NeighbourTracker(k=4, view_radius_m=3.0, fov_rad=fov_rad)
    start = np.random.default_rng(1).uniform(0.0, 20.0, (150, 2))
    _run(tracker, _walk(start, 80, 0.05, seed=2), reference=True, fov_rad=fov_rad)
    assert tracker.builds > 1  # the lists were rebuilt along the way, and still agreed


def test_a_group_moving_together_keeps_its_lists() -> None:
    # A rigid translation and a slow rotation: robots hardly move relative to each other,
    # so the lists stay valid although every robot travels far more than the skin.
    start = _lanes(300)
    positions = []
    for step in range(120):
        angle = 1e-4 * step
        cos, sin = math.cos(angle), math.sin(angle)
        rotation = np.array([[cos, -sin], [sin, cos]])
        positions.append(start @ rotation.T + np.array([0.02 * step, 0.005 * step]))
    tracker = NeighbourTracker(k=6, view_radius_m=5.0)
    _run(tracker, positions, reference=False)
    assert tracker.builds == 1


def test_slow_motion_reuses_the_lists_between_calls() -> None:
    tracker = NeighbourTracker(k=6, view_radius_m=5.0)
    positions = _walk(_lanes(500), 60, 0.002, seed=3)
    _run(tracker, positions, reference=False)
    assert tracker.builds <= 3


def test_robots_too_fast_for_the_lists_are_searched_afresh_and_agree() -> None:
    # 0.5 m per call relative to each other: lists would last a call or two.
    tracker = NeighbourTracker(k=4, view_radius_m=3.0)
    start = np.random.default_rng(9).uniform(0.0, 20.0, (150, 2))
    positions = _walk(start, 12, 0.5, seed=10)
    _run(tracker, positions, reference=True)
    assert tracker._fresh_updates_left > 0
    assert tracker.builds <= 2


def test_jumps_and_teleports_rebuild_the_lists() -> None:
    rng = np.random.default_rng(4)
    positions = _walk(rng.uniform(0.0, 15.0, (120, 2)), 40, 0.02, seed=5)
    for index in range(5, 40, 7):
        positions[index] = positions[index].copy()
        positions[index][rng.integers(120)] += rng.uniform(-8.0, 8.0, 2)
    tracker = NeighbourTracker(k=5, view_radius_m=4.0)
    _run(tracker, positions, reference=True)


def test_ties_and_coincident_robots_break_by_index() -> None:
    rng = np.random.default_rng(6)
    grid = np.round(rng.uniform(0.0, 6.0, (200, 2)))  # many exact ties and coincidences
    positions = [grid, grid, grid + 0.25, np.round(grid + 0.6), grid]
    _run(NeighbourTracker(k=6, view_radius_m=2.5), positions, reference=True)


def test_a_crowd_too_dense_for_the_lists_is_searched_afresh() -> None:
    crowd = np.zeros((400, 2))
    crowd[::2] += 1e-6 * np.arange(200)[:, None]
    tracker = NeighbourTracker(k=3, view_radius_m=5.0)
    _run(tracker, [crowd, crowd + 1e-7, crowd], reference=True)
    assert tracker._fresh_updates_left > 0  # the lists did not fit: fresh searches


def test_an_array_updated_in_place_between_calls() -> None:
    # A plant's state may be one array updated in place: the lists must keep their own
    # copy of the positions they were built from.
    position = np.asfortranarray(_lanes(200))
    tracker = NeighbourTracker(k=4, view_radius_m=4.5)
    rng = np.random.default_rng(7)
    for _ in range(30):
        got = tracker.find(position)
        _assert_same(got, find_neighbours(position, k=4, view_radius_m=4.5))
        position += rng.normal(0.0, 0.4, position.shape)


def test_the_group_may_change_size_between_calls() -> None:
    tracker = NeighbourTracker(k=3, view_radius_m=3.0)
    rng = np.random.default_rng(8)
    for n in (50, 50, 80, 1, 0, 2, 80):
        position = rng.uniform(0.0, 10.0, (n, 2))
        want = find_neighbours_reference(position, k=3, view_radius_m=3.0)
        _assert_same(tracker.find(position), want)


def test_bad_arguments_are_refused() -> None:
    with pytest.raises(ValueError, match="k must be"):
        NeighbourTracker(k=0, view_radius_m=1.0)
    with pytest.raises(ValueError, match="view_radius_m"):
        NeighbourTracker(k=2, view_radius_m=math.inf)
    with pytest.raises(ValueError, match="fov_rad"):
        NeighbourTracker(k=2, view_radius_m=1.0, fov_rad=7.0)
    tracker = NeighbourTracker(k=2, view_radius_m=1.0, fov_rad=1.0)
    with pytest.raises(ValueError, match="heading_rad"):
        tracker.find(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="finite"):
        tracker.find(np.array([[0.0, 0.0], [np.nan, 1.0]]), heading_rad=np.zeros(2))


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(2, 60),
    k=st.integers(1, 7),
    radius_m=st.floats(0.3, 8.0),
    step_m=st.floats(0.0, 1.0),
    full_view=st.booleans(),
)
def test_any_motion_gives_the_reference_answer(
    seed: int, n: int, k: int, radius_m: float, step_m: float, full_view: bool
) -> None:
    rng = np.random.default_rng(seed)
    fov_rad = 2.0 * math.pi if full_view else float(rng.uniform(0.2, 6.0))
    start = rng.uniform(0.0, float(rng.uniform(1.0, 30.0)), (n, 2))
    positions = _walk(start, 12, step_m, seed=seed)
    tracker = NeighbourTracker(k=k, view_radius_m=radius_m, fov_rad=fov_rad)
    _run(tracker, positions, reference=True, fov_rad=fov_rad, seed=seed)


# --- lists built on the helper thread ---------------------------------------------------


def _slow_builds(monkeypatch: pytest.MonkeyPatch, delay_s: float, error: bool = False) -> None:
    """Make every build on the helper thread (``split`` False) slow, or fail."""
    build = NeighbourTracker._build

    def slow(self: NeighbourTracker, *args: object) -> object:
        if args[-1] is False:  # the helper thread's build
            time.sleep(delay_s)
            if error:
                raise RuntimeError("the build failed")
        return build(self, *args)  # type: ignore[arg-type]

    monkeypatch.setattr(NeighbourTracker, "_build", slow)


@pytest.mark.parametrize("fov_deg", [360.0, 120.0])
def test_lists_built_in_the_background_give_the_reference_answer(fov_deg: float) -> None:
    fov_rad = math.radians(fov_deg)
    tracker = NeighbourTracker(k=4, view_radius_m=3.0, fov_rad=fov_rad, background=True)
    start = np.random.default_rng(11).uniform(0.0, 30.0, (300, 2))
    _run(tracker, _walk(start, 100, 0.004, seed=12), reference=False, fov_rad=fov_rad)
    assert tracker._taken_from_background >= 2  # the helper's lists answered, and agreed


def test_lists_late_from_the_background_are_waited_for(monkeypatch: pytest.MonkeyPatch) -> None:
    # Builds slower than the lists' life: a call whose lists ran out waits for the next.
    _slow_builds(monkeypatch, 0.02)
    tracker = NeighbourTracker(k=4, view_radius_m=3.0, background=True)
    start = np.random.default_rng(13).uniform(0.0, 25.0, (200, 2))
    _run(tracker, _walk(start, 60, 0.006, seed=14), reference=False)
    assert tracker._taken_from_background >= 1


def test_a_failed_background_build_is_raised_by_the_next_call_that_needs_it(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    _slow_builds(monkeypatch, 0.0, error=True)
    tracker = NeighbourTracker(k=4, view_radius_m=3.0, background=True)
    start = np.random.default_rng(15).uniform(0.0, 25.0, (200, 2))
    positions = _walk(start, 60, 0.006, seed=16)

    def walk() -> None:
        for position in positions:
            tracker.find(position)

    with pytest.raises(RuntimeError, match="the build failed"):
        walk()


def test_reset_waits_for_a_background_build(monkeypatch: pytest.MonkeyPatch) -> None:
    _slow_builds(monkeypatch, 0.05)
    tracker = NeighbourTracker(k=4, view_radius_m=3.0, background=True)
    positions = _walk(np.random.default_rng(17).uniform(0.0, 25.0, (200, 2)), 40, 0.006, 18)
    for position in positions[:20]:
        tracker.find(position)
        if tracker._pending is not None:
            break
    assert tracker._pending is not None
    tracker.reset()
    assert tracker._pending is None
    _run(tracker, positions[20:], reference=False)


def test_a_child_forked_during_a_background_build_answers_without_it(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    _slow_builds(monkeypatch, 0.3)
    tracker = NeighbourTracker(k=4, view_radius_m=3.0, background=True)
    positions = _walk(np.random.default_rng(19).uniform(0.0, 25.0, (200, 2)), 40, 0.006, 20)
    first = 0
    while tracker._pending is None:
        tracker.find(positions[first])
        first += 1
    assert not tracker._pending.done()
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: the helper thread and its build did not come along
        os.close(read)
        code = 1
        try:
            lost = tracker._pending is not None and tracker._pending.lost()
            for position in positions[first:]:
                got = tracker.find(position)
                _assert_same(got, find_neighbours(position, k=4, view_radius_m=3.0))
            os.write(write, str(lost).encode())
            code = 0
        finally:
            os._exit(code)
    os.close(write)
    with os.fdopen(read) as pipe:
        reported = pipe.read()
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0
    assert reported == "True"  # the child knew its build was lost, and built its own
    _run(tracker, positions[first:], reference=False)  # the parent still gets its build


# --- fresh searches that start from the latest answer -------------------------------------


def _fresh_search(position: FloatArray, hint: np.ndarray, **options: object) -> Neighbourhood:
    """The fresh search of ``neighbours`` with the given hints (robot indices per robot)."""
    from herdsman.controller.navigation.neighbours import _search_afresh, _validated

    query = _validated(position, **options)  # type: ignore[arg-type]
    return _search_afresh(query, query.empty(), np.ascontiguousarray(hint, dtype=np.intp))


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(2, 80),
    k=st.integers(1, 7),
    radius_m=st.floats(0.3, 8.0),
    full_view=st.booleans(),
    kind=st.sampled_from(["moved", "garbage", "coincident"]),
)
def test_hints_never_change_the_fresh_answer(
    seed: int, n: int, k: int, radius_m: float, full_view: bool, kind: str
) -> None:
    # Hints are only where to look first: the neighbours a moment ago, robots that are
    # nobody's neighbours, repeated robots, the robot itself, -1 and indices past the
    # group (skipped); and a crowd of coincident robots, whose answer is the lowest indices.
    rng = np.random.default_rng(seed)
    spread_m = float(rng.uniform(1.0, 30.0))
    position = rng.uniform(0.0, spread_m, (n, 2))
    if kind == "coincident":
        position[: n // 2] = position[0]
    options = {
        "k": k,
        "view_radius_m": radius_m,
        "heading_rad": rng.uniform(-math.pi, math.pi, n),
        "fov_rad": 2.0 * math.pi if full_view else float(rng.uniform(0.2, 6.0)),
        "active": rng.random(n) > 0.1,
    }
    if kind == "garbage":
        hint = rng.integers(-2, n + 3, (n, int(rng.integers(1, 9))))
    else:
        before = position + rng.normal(0.0, 0.05 * radius_m, position.shape)
        hint = find_neighbours(before, **options).index  # type: ignore[arg-type]
    want = find_neighbours_reference(position, **options)  # type: ignore[arg-type]
    _assert_same(_fresh_search(position, hint, **options), want)


def test_a_tracker_searching_afresh_starts_from_its_latest_answer() -> None:
    # Robots too fast for candidate lists: every call is a fresh search, hinted with the
    # previous call's neighbours, and still the reference answer, also when the robots
    # change rows between calls (the hints then point at other robots).
    tracker = NeighbourTracker(k=4, view_radius_m=3.0)
    start = np.random.default_rng(21).uniform(0.0, 25.0, (200, 2))
    positions = _walk(start, 10, 0.5, seed=22)
    positions.insert(6, positions[5][::-1].copy())
    _run(tracker, positions, reference=True)
    assert tracker._fresh_updates_left > 0
    assert tracker._hint.shape == (200, 4)
    tracker.reset()
    assert tracker._hint.size == 0
