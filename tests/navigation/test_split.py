"""Navigation kernels split over threads (``controller.navigation._split``).

The split forms must give the serial forms' outputs to the bit, whatever the chunking;
the choice between them must follow the measurements, switch off where it is unsafe
(a forked child, a request for one thread) and refuse bad settings.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from benchmarks.reduced_order import build_scene
from herdsman.controller.hal.types import PlantState
from herdsman.controller.navigation import (
    _background,
    _candidate_kernels,
    _herding_kernels,
    _neighbour_kernels,
    _split,
    _split_kernels,
)
from herdsman.controller.navigation.desired import DesiredVelocity
from herdsman.controller.navigation.herding import HerdingParameters, herding_terms
from herdsman.controller.navigation.neighbours import NeighbourTracker, find_neighbours
from tests.navigation.test_fused_navigation import _herd_arguments, _herd_outputs

N_ROBOTS = 2 * _split.MIN_ROWS_TO_SPLIT + 37  # above the threshold, not a multiple of 64


@pytest.fixture(autouse=True)
def _default_threads() -> Iterator[None]:
    yield
    _split.set_threads(None)


def _needs_threads() -> None:
    _split.set_threads(2, adaptive=False)
    if _split.split_threads() < 2:
        pytest.skip("no thread-safe numba threading layer (OpenMP or TBB) on this machine")


def _run_group(ticks: int) -> tuple[list[DesiredVelocity], PlantState]:
    """A herding group on the reduced-order plant: every desired velocity, the last state."""
    _, plant, navigation, locomotion = build_scene(
        N_ROBOTS, control_hz=100.0, terms=herding_terms(HerdingParameters())
    )
    desired: list[DesiredVelocity] = []
    with plant:
        state = plant.read()
        for _ in range(ticks):
            wanted = navigation.update(state, period_s=0.01)
            desired.append(wanted)
            plant.write(locomotion.commands(state, wanted))
            plant.advance(state.time_s + 0.01)
            state = plant.read()
    return desired, state


def test_a_split_group_moves_exactly_as_a_serial_one() -> None:
    _needs_threads()
    split_desired, split_state = _run_group(ticks=30)
    choices = _split.split_choices()
    assert choices == {}  # not adaptive: nothing timed, every large pass split
    _split.set_threads(1)
    serial_desired, serial_state = _run_group(ticks=30)
    for got, expected in zip(split_desired, serial_desired, strict=True):
        np.testing.assert_array_equal(got.heading_rad, expected.heading_rad)
        np.testing.assert_array_equal(got.speed_m_s, expected.speed_m_s)
    np.testing.assert_array_equal(split_state.position_world_m, serial_state.position_world_m)


def test_every_split_kernel_runs_in_the_group_update() -> None:
    _needs_threads()
    _split.set_threads(2)  # adaptive: the first calls of each kernel are timed
    _run_group(ticks=6)
    assert set(_split.split_choices()) == {
        "collect_candidates_range",
        "hint_segments",
        "scan_candidates",
        "herd_neighbourhood",
        "herding_vote_sums",
        "steer_and_clamp",
        "project",
        "follow_path",
        "wanted_headings",
        "sin_cos_rows",
    }
    # Each ran split at least once (the first split call of a kernel is not timed).
    assert all(timing.warm_split for timing in _split._SPLITTER.timings.values())


@given(
    n=st.integers(0, 5000),
    chunks=st.integers(1, 9),
    align=st.sampled_from([1, 2, 64]),
)
def test_chunks_cover_every_row_once_cut_at_the_alignment(n: int, chunks: int, align: int) -> None:
    bounds = [_split_kernels.chunk_rows.py_func(c, chunks, n, align) for c in range(chunks)]
    covered = np.concatenate([np.arange(lo, hi) for lo, hi in bounds])
    np.testing.assert_array_equal(covered, np.arange(n))
    assert all(lo % align == 0 or lo == n for lo, _ in bounds)


@pytest.mark.parametrize("crowded", [False, True])
def test_the_blocked_herding_pass_splits_on_block_boundaries(crowded: bool) -> None:
    _needs_threads()
    n, k = 3 * 64 + 5, 6
    # Crowded: coincident robots, whose blocks take the per-robot code.
    arguments = _herd_arguments(np.random.default_rng(3), n, k, crowded=crowded)
    serial = _herd_outputs(n, k)
    _herding_kernels.herd_neighbourhood(0, n, *arguments, *serial)
    for chunks in (2, 3, 5):
        split = _herd_outputs(n, k)
        _herding_kernels.herd_neighbourhood_split(chunks, n, *arguments, *split)
        for got, expected in zip(split, serial, strict=True):
            np.testing.assert_array_equal(got, expected)


def _calls(timing: _split._Timing, count: int, split_s: float, serial_s: float) -> list[bool]:
    """Which mode each of ``count`` calls ran in, each taking the given time per row."""
    modes = []
    for _ in range(count):
        split = timing.prefers_split()
        timing.record(split, split_s if split else serial_s)
        modes.append(split)
    return modes


def test_the_faster_mode_is_chosen_and_the_other_probed() -> None:
    timing = _split._Timing()
    # Split twice (the first, compiling, not timed), serial once, then the faster.
    assert _calls(timing, 4, split_s=1.0, serial_s=2.0) == [True, True, False, True]
    modes = _calls(timing, 10 * _split.PROBE_EVERY, split_s=1.0, serial_s=2.0)
    # Losing tries of serial, PROBE_CALLS calls each, come ever rarer: 64, 128, … apart.
    tries = [i for i, split in enumerate(modes) if not split and (i == 0 or modes[i - 1])]
    assert all(modes[i : i + _split.PROBE_CALLS] == [False] * _split.PROBE_CALLS for i in tries)
    assert np.all(np.diff(tries) > _split.PROBE_EVERY)
    assert 2 <= len(tries) <= 4
    assert timing.probe_every > _split.PROBE_EVERY
    # The other core gets busy: split calls stall. The mode in use is now far slower than
    # serial was: serial is tried at once, and takes over.
    modes = _calls(timing, 10, split_s=10.0, serial_s=2.0)
    assert modes[:2] == [True, True]
    assert modes[-5:] == [False] * 5
    # Split is tried now and then, at most every MAX_PROBE_EVERY calls once it keeps losing.
    modes = _calls(timing, 6 * _split.MAX_PROBE_EVERY, split_s=10.0, serial_s=2.0)
    assert 6 * _split.PROBE_CALLS <= modes.count(True) <= 12 * _split.PROBE_CALLS
    assert timing.probe_every == _split.MAX_PROBE_EVERY
    # The core is free again: a try wins, and split is back in use; serial is tried
    # PROBE_EVERY calls later.
    modes = _calls(
        timing, _split.MAX_PROBE_EVERY + 2 * _split.PROBE_EVERY, split_s=1.0, serial_s=2.0
    )
    back = modes.index(True)
    assert modes[back : back + _split.PROBE_EVERY] == [True] * _split.PROBE_EVERY
    assert modes[back : back + _split.PROBE_CALLS + _split.PROBE_EVERY - 1].count(False) == 0
    assert modes[back + _split.PROBE_CALLS + _split.PROBE_EVERY - 1] is False


def test_one_call_out_of_line_does_not_switch_modes() -> None:
    timing = _split._Timing()
    _calls(timing, 4, split_s=1.0, serial_s=2.0)
    serial_s = iter([2.0, 0.1, 2.0])  # one call of serial's try far faster than the others
    modes = []
    for _ in range(2 * _split.PROBE_EVERY):
        split = timing.prefers_split()
        timing.record(split, 1.0 if split else next(serial_s, 2.0))
        modes.append(split)
    assert modes.count(False) == _split.PROBE_CALLS  # one try, lost on its median
    assert timing.split_in_use
    assert timing.probe_every == 2 * _split.PROBE_EVERY


def test_a_kernel_going_serial_has_the_splitting_ones_try_serial(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    _split.set_threads(2)
    monkeypatch.setattr(_split._SPLITTER, "threads", 2)
    cost = {"split": 1.0, "serial": 2.0}
    clock = [0.0]
    monkeypatch.setattr(_split.time, "perf_counter", lambda: clock[0])

    def kernel(lo: int, hi: int) -> None:
        clock[0] += cost["serial"]

    def split(chunks: int, n: int) -> None:
        clock[0] += cost["split"]

    def other(lo: int, hi: int) -> None:
        clock[0] += cost["serial"]

    def other_split(chunks: int, n: int) -> None:
        clock[0] += cost["split"]

    n = _split.MIN_ROWS_TO_SPLIT
    for _ in range(10):
        _split.run_rows(kernel, split, n)
        _split.run_rows(other, other_split, n)
    assert _split.split_choices()["kernel"]["split"]
    assert _split.split_choices()["other"]["split"]
    cost.update(split=10.0)  # the other core is taken
    # Once the median of its latest split calls is far above what serial took, the first
    # kernel tries serial at once, and switches.
    calls = 0
    while _split.split_choices()["kernel"]["split"] and calls < 2 * _split._SAMPLES:
        _split.run_rows(kernel, split, n)
        calls += 1
    assert calls <= _split._SAMPLES // 2 + 1 + _split.PROBE_CALLS
    assert not _split.split_choices()["kernel"]["split"]
    # The other kernel tries serial at its next call, before its own split times tell it.
    _split.run_rows(other, other_split, n)
    assert _split._SPLITTER.timings["other"].probe_left == _split.PROBE_CALLS - 1
    calls = 0
    while _split.split_choices()["other"]["split"] and calls < 4 * _split._SAMPLES:
        _split.run_rows(other, other_split, n)  # its own split calls stall: serial next
        calls += 1
    assert not _split.split_choices()["other"]["split"]
    # The core is free again: the first kernel finds out by its own tries, and going back
    # to split tells the other nothing.
    cost.update(split=1.0)
    waiting = _split._SPLITTER.timings["other"].calls_to_probe
    calls = 0
    while not _split.split_choices()["kernel"]["split"] and calls < 4 * _split.MAX_PROBE_EVERY:
        _split.run_rows(kernel, split, n)
        calls += 1
    assert _split.split_choices()["kernel"]["split"]
    assert _split._SPLITTER.timings["other"].calls_to_probe == waiting


def test_a_try_must_beat_the_mode_in_use_by_a_margin() -> None:
    timing = _split._Timing()
    _calls(timing, 4, split_s=1.0, serial_s=2.0)
    modes = _calls(timing, 4 * _split.PROBE_EVERY, split_s=1.0, serial_s=0.95)  # 5 % faster
    assert modes[-5:] == [True] * 5
    assert timing.split_in_use
    modes = _calls(timing, 4 * _split.PROBE_EVERY, split_s=1.0, serial_s=0.8)  # 20 % faster
    assert not timing.split_in_use


def test_small_passes_stay_serial(monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[str] = []

    def kernel(lo: int, hi: int, out: list[int]) -> None:
        calls.append("serial")
        out.extend(range(lo, hi))

    def split(chunks: int, n: int, out: list[int]) -> None:
        calls.append("split")

    _split.set_threads(2, adaptive=False)
    monkeypatch.setattr(_split._SPLITTER, "threads", 2)
    rows: list[int] = []
    _split.run_rows(kernel, split, _split.MIN_ROWS_TO_SPLIT - 1, rows)
    assert calls == ["serial"]
    assert len(rows) == _split.MIN_ROWS_TO_SPLIT - 1
    _split.run_rows(kernel, split, _split.MIN_ROWS_TO_SPLIT, rows)
    assert calls == ["serial", "split"]
    _split.set_threads(1)
    _split.run_rows(kernel, split, 10 * _split.MIN_ROWS_TO_SPLIT, rows)
    assert calls == ["serial", "split", "serial"]


def test_passes_stay_serial_while_the_helper_thread_builds(monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[str] = []

    def kernel(lo: int, hi: int) -> None:
        calls.append("serial")

    def split(chunks: int, n: int) -> None:
        calls.append("split")

    _split.set_threads(2, adaptive=False)
    monkeypatch.setattr(_split._SPLITTER, "threads", 2)
    release = threading.Event()
    pending = _background.submit(release.wait)
    try:
        assert _background.busy()
        _split.run_rows(kernel, split, _split.MIN_ROWS_TO_SPLIT)  # forced: splits anyway
        _split.set_threads(2)
        monkeypatch.setattr(_split._SPLITTER, "threads", 2)
        for _ in range(3):  # adaptive: serial while the helper works, nothing timed
            _split.run_rows(kernel, split, _split.MIN_ROWS_TO_SPLIT)
        assert _split.split_choices() == {}
    finally:
        release.set()
        pending.settle()
    assert calls == ["split", "serial", "serial", "serial"]
    deadline = time.monotonic() + 5.0
    while _background.busy() and time.monotonic() < deadline:  # its callback runs after
        time.sleep(0.001)
    assert not _background.busy()


@pytest.mark.parametrize(("value", "threads"), [("auto", None), ("", None), ("1", 1), ("3", 3)])
def test_the_environment_variable_sets_the_threads(
    monkeypatch: pytest.MonkeyPatch, value: str, threads: int | None
) -> None:
    monkeypatch.setenv(_split.THREADS_ENVIRONMENT_VARIABLE, value)
    assert _split.requested_threads() == threads


@pytest.mark.parametrize(
    ("value", "set_to", "allowed"),
    [("auto", None, True), ("1", None, False), ("auto", 1, False), ("1", 2, True)],
)
def test_one_thread_means_no_helper_thread_either(
    monkeypatch: pytest.MonkeyPatch, value: str, set_to: int | None, allowed: bool
) -> None:
    monkeypatch.setattr(os, "sched_getaffinity", lambda _: {0, 1}, raising=False)
    monkeypatch.setenv(_split.THREADS_ENVIRONMENT_VARIABLE, value)
    if set_to is not None:
        _split.set_threads(set_to)
    assert _split.helper_threads_allowed() is allowed
    tracker = NeighbourTracker(k=6, view_radius_m=5.0)
    assert tracker._builds_in_background(_split.MIN_ROWS_TO_SPLIT) is allowed
    assert not tracker._builds_in_background(_split.MIN_ROWS_TO_SPLIT - 1)
    monkeypatch.setattr(os, "sched_getaffinity", lambda _: {0}, raising=False)
    assert not _split.helper_threads_allowed()


@pytest.mark.parametrize("value", ["two", "0", "-1", "1.5"])
def test_a_bad_thread_count_is_refused_with_its_name(
    monkeypatch: pytest.MonkeyPatch, value: str
) -> None:
    monkeypatch.setenv(_split.THREADS_ENVIRONMENT_VARIABLE, value)
    with pytest.raises(ValueError, match=_split.THREADS_ENVIRONMENT_VARIABLE):
        _split.requested_threads()
    with pytest.raises(ValueError, match="at least 1"):
        _split.set_threads(0)


_SPIN_PROBE = """
import os
from herdsman.controller.navigation import _split
threads = _split.split_threads()
print(threads, _split.pool_spin_count(), os.environ.get("GOMP_SPINCOUNT"))
"""


@pytest.mark.parametrize(
    ("environment", "pool_spins", "left"),
    [
        ({}, str(_split.OPENMP_SPIN_COUNT), "None"),  # set for the pool, then restored
        ({"GOMP_SPINCOUNT": "5"}, "5", "5"),  # the user's choice
        ({"OMP_WAIT_POLICY": "active"}, "None", "None"),  # the user's policy
    ],
)
def test_the_thread_pool_spins_briefly_unless_the_environment_says(
    environment: dict[str, str], pool_spins: str, left: str
) -> None:
    # A fresh process: libgomp reads the environment once, when it loads.
    clean = {
        key: value
        for key, value in os.environ.items()
        if key not in ("GOMP_SPINCOUNT", "OMP_WAIT_POLICY", _split.THREADS_ENVIRONMENT_VARIABLE)
    }
    done = subprocess.run(
        [sys.executable, "-c", _SPIN_PROBE],
        env={**clean, **environment},
        capture_output=True,
        text=True,
        check=True,
        timeout=60,
    )
    threads, spins, inherited = done.stdout.split()
    if threads == "1":
        pytest.skip("no thread-safe numba threading layer (OpenMP or TBB) on this machine")
    assert (spins, inherited) == (pool_spins, left)


def test_a_forked_child_navigates_serially() -> None:
    _needs_threads()
    _split.set_threads(2)
    _run_group(ticks=3)  # the thread pool has run in this process
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: must not touch the inherited pool (it would hang)
        os.close(read)
        try:
            threads = _split.split_threads()
            _run_group(ticks=3)
            os.write(write, str(threads).encode())
        finally:
            os._exit(0)
    os.close(write)
    with os.fdopen(read) as pipe:
        reported = pipe.read()
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0
    assert reported == "1"


def test_two_threads_may_navigate_at_once() -> None:
    # With numba's thread-unsafe "workqueue" layer this would abort the process; the
    # splitter only splits on a thread-safe layer.
    _needs_threads()
    results: list[PlantState] = []
    errors: list[BaseException] = []

    def run() -> None:
        try:
            results.append(_run_group(ticks=5)[1])
        except BaseException as error:  # reported below, in the test's thread
            errors.append(error)

    workers = [threading.Thread(target=run) for _ in range(2)]
    for worker in workers:
        worker.start()
    for worker in workers:
        worker.join()
    assert not errors
    np.testing.assert_array_equal(results[0].position_world_m, results[1].position_world_m)


@pytest.mark.parametrize("crowded", [False, True])
def test_split_candidate_lists_equal_the_serial_ones(crowded: bool) -> None:
    _needs_threads()
    rng = np.random.default_rng(11)
    n = 3001
    position = rng.uniform(0.0, 120.0, (n, 2))
    if crowded:  # one dense corner: its chunk's share overflows, so the pass runs serially
        position[: n // 10] = rng.uniform(0.0, 3.0, (n // 10, 2))
    x, y = np.ascontiguousarray(position[:, 0]), np.ascontiguousarray(position[:, 1])
    cell_m = _neighbour_kernels.choose_cell_size(x, y, 6.0, 5.0)
    order, fraction_x, fraction_y, cell_key, cell_start, n_y = _neighbour_kernels.build_cell_list(
        x, y, cell_m
    )
    inputs = (order, fraction_x, fraction_y, cell_key, cell_start, n_y, x[order], y[order])
    inputs += (6, True, 5.0, 0.5, cell_m, 1e-9)
    capacity = 64 * n

    def outputs() -> tuple[np.ndarray, ...]:
        return (
            np.full(n + 1, -7, dtype=np.intp),
            np.full(capacity, -7, dtype=np.int32),
            np.full(capacity, -7.0),
        )

    serial = outputs()
    total = _candidate_kernels.collect_candidates_range(0, n, *inputs, *serial)
    assert total > 0
    for chunks in (2, 3, 7):
        split = outputs()
        assert _candidate_kernels.collect_candidates_split(chunks, n, *inputs, *split) == total
        np.testing.assert_array_equal(split[0], serial[0])
        np.testing.assert_array_equal(split[1][:total], serial[1][:total])
        np.testing.assert_array_equal(split[2][:total], serial[2][:total])


@pytest.mark.parametrize("fov_deg", [360.0, 200.0])
def test_a_split_fresh_search_equals_the_serial_one(fov_deg: float) -> None:
    _needs_threads()
    rng = np.random.default_rng(5)
    position = rng.uniform(0.0, 150.0, (N_ROBOTS, 2))
    position[:40] = position[0]  # coincident robots
    heading = rng.uniform(-np.pi, np.pi, N_ROBOTS)
    active = rng.random(N_ROBOTS) < 0.95
    options = {"k": 6, "view_radius_m": 5.0, "fov_rad": np.radians(fov_deg)}
    split = find_neighbours(position, heading_rad=heading, active=active, **options)
    _split.set_threads(1)
    serial = find_neighbours(position, heading_rad=heading, active=active, **options)
    np.testing.assert_array_equal(split.index, serial.index)
    np.testing.assert_array_equal(split.distance_m, serial.distance_m)
