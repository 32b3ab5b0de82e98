"""Navigation tick + reduced-order plant, 100 → 100,000 robots, against the scaling targets.

Prints one JSON object per line per measured case:

* ``navigation.compile``: numba's compilation of the navigation kernels, measured in a
  child process with an empty cache (what a fresh clone pays once), and the first calls
  in this process (a cache load when the cache is warm);
* ``navigation.neighbours``: the neighbour search alone (the herding term's visibility: k
  nearest within a view radius), compiled cell list against the straightforward O(N²) numpy
  reference (``tests/navigation/references.py``) run in this process (``ratio`` = reference
  time / compiled time, only where the reference fits in time: N ≤ 10,000), whether both
  give the same answer (``agree``, exact equality, also with a limited field of view;
  ``compiled_ms`` with the library's choice of threads), and its ring search alone, serial
  and forced split over the threads the library may use (``parallel_speedup``,
  ``search_threads``; see ``controller.navigation._split``), and serial again, hinted with
  the neighbours of 0.12 m earlier as the tracker's fresh searches are (``hint_speedup``,
  the plain serial search's time over the hinted one's); and ``tracker``: the neighbour
  tracker the herding term uses (candidate lists reused between updates), over a moving
  scene at 100 Hz and at 10 Hz, against the fresh search on the same positions, with its own
  agreement check (see :func:`bench_tracker`);
* ``navigation.tick``: ``NavigationController.update`` + ``LocomotionController.commands``
  + the sim plant's ``read``/``write``/``advance``, in three configurations:
  ``nav_every_tick`` (all at 100 Hz), ``nav_10hz`` (control and plant at 100 Hz,
  navigation every 10th tick) and ``all_10hz`` (everything at 10 Hz, one 0.1 s physics
  step per tick); ``cycle_ms`` is the mean wall time per tick, ``parts_ms`` its breakdown,
  ``real_time_factor`` the tick period over ``cycle_ms``. ``threads`` is how many threads
  the navigation kernels may split a pass over (``controller.navigation._split``: the
  default, every core, each kernel in whichever mode measures faster) and ``split`` which
  kernels ended up split (``pool_spin_count``: how long the thread pool's threads
  busy-wait, see ``controller.navigation._split``). Each configuration also runs
  serially (``threads`` 1) in the same process: ``split_speedup`` is the serial cycle over
  the default one. With
  ``--busy-core``, ``nav_every_tick`` at the largest N up to 10,000 runs again, both ways,
  beside a process that keeps one core busy (``navigation.busy_core``): what the
  measured choice gives when the other core is taken;
* ``navigation.scaling``: the fitted exponent of cost against N (least squares on log–log)
  over all measured N and over the two largest, per configuration, with the targets
  (``TARGETS``).

The scene is that of ``benchmarks/reduced_order.py``: robots 2 m apart in lanes on a
circular course long enough to hold them. When ``controller.navigation.herding`` exists,
navigation includes its terms (herding and velocity matching, default parameters), and
the neighbour search uses its visibility parameters; ``"herding": false`` says it did not.
The machine's load average is printed with every case: other processes on a 2-core
machine slow the figures down (and a parallel kernel much more).

Run: ``python benchmarks/navigation.py [--sizes 100 1000 10000 100000] [--seconds 2]
[--herding auto|off] [--skip-compile] [--busy-core]``
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from machine import describe_machine
from reduced_order import _scene, build_scene

from herdsman.controller.navigation import _neighbour_kernels
from herdsman.controller.navigation._split import (
    pool_spin_count,
    set_threads,
    split_choices,
    split_threads,
)
from herdsman.controller.navigation.neighbours import (
    Neighbourhood,
    NeighbourTracker,
    find_neighbours,
)
from tests.navigation.references import find_neighbours_reference

CONTROL_HZ = 100.0
SLOW_HZ = 10.0
REFERENCE_MAX_N = 10_000
# Visibility when the herding module is absent (its defaults when present).
DEFAULT_K = 6
DEFAULT_VIEW_RADIUS_M = 5.0
TARGETS = {
    "nav_every_tick_10000_real_time_factor": 3.0,
    "all_10hz_100000_real_time_factor": 1.5,
    "max_scaling_exponent": 1.15,
}
# Run in a child process with an empty numba cache: the first call of every kernel.
_COMPILE_PROBE = """
import json, time
start = time.perf_counter()
import numpy as np
from herdsman.controller.navigation.neighbours import NeighbourTracker, find_neighbours
from herdsman.controller.navigation.path import CatmullRomPath
imported = time.perf_counter()
probe = np.random.default_rng(0).random((20, 2))
find_neighbours(probe, k=3, view_radius_m=0.5)
neighbours = time.perf_counter()
tracker = NeighbourTracker(k=3, view_radius_m=0.5)
tracker.find(probe)
tracker.find(probe + 1e-3)
tracked = time.perf_counter()
path = CatmullRomPath([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]], closed=True)
path.project(np.zeros((3, 2)), hint_s_m=np.zeros(3))
path.point_at(np.zeros(3))
path.tangent_at(np.zeros(3))
path.wrap_s(np.zeros(3))
done = time.perf_counter()
print(json.dumps({"import_s": imported - start, "neighbours_s": neighbours - imported,
                  "tracker_s": tracked - neighbours, "path_s": done - tracked}))
"""


def _load() -> float:
    return round(os.getloadavg()[0], 2)


def _herding_terms() -> tuple[Callable[[], Sequence[Any]] | None, dict[str, Any], str]:
    """A factory of the herding terms, their visibility parameters, and what was found."""
    try:
        herding = importlib.import_module("herdsman.controller.navigation.herding")
    except ImportError as err:
        return None, {}, f"herdsman.controller.navigation.herding not importable: {err}"
    parameters = herding.HerdingParameters()
    visibility = {
        "k": parameters.n_neighbours,
        "view_radius_m": parameters.view_radius_m,
        "fov_deg": parameters.fov_deg,
    }
    if hasattr(herding, "herding_terms"):
        return (lambda: tuple(herding.herding_terms(parameters))), visibility, "herding_terms"
    return (lambda: (herding.HerdingTerm(parameters),)), visibility, "HerdingTerm"


def _timed(run: Callable[[], object], *, seconds: float, min_repeats: int = 3) -> list[float]:
    """Wall times of repeated calls, about ``seconds`` in all."""
    times: list[float] = []
    deadline = time.perf_counter() + seconds
    while len(times) < min_repeats or time.perf_counter() < deadline:
        start = time.perf_counter()
        run()
        times.append(time.perf_counter() - start)
    return times


def _same(a: Neighbourhood, b: Neighbourhood) -> bool:
    return bool(np.array_equal(a.index, b.index) and np.array_equal(a.distance_m, b.distance_m))


def compile_times() -> dict[str, Any]:
    """First calls of the kernels in a child process, with an empty numba cache, then with
    the project's cache (``__pycache__``, warm once this machine has compiled)."""
    with tempfile.TemporaryDirectory() as cache:
        environment = dict(os.environ, NUMBA_CACHE_DIR=cache)
        root = Path(__file__).resolve().parent.parent
        done = subprocess.run(
            [sys.executable, "-c", _COMPILE_PROBE],
            cwd=root,
            env=environment,
            capture_output=True,
            text=True,
            check=True,
        )
    cold = json.loads(done.stdout.strip().splitlines()[-1])
    done = subprocess.run(
        [sys.executable, "-c", _COMPILE_PROBE], cwd=root, capture_output=True, text=True, check=True
    )
    warm = json.loads(done.stdout.strip().splitlines()[-1])
    return {
        "name": "navigation.compile",
        "cold_cache_s": {key: round(value, 3) for key, value in cold.items()},
        "cold_total_s": round(sum(cold.values()), 3),
        "warm_cache_s": {key: round(value, 3) for key, value in warm.items()},
        "warm_total_s": round(sum(warm.values()), 3),
        "note": "cold: empty NUMBA_CACHE_DIR (once per machine and source change); warm: "
        "cache in __pycache__ (every later start)",
    }


def bench_neighbours(
    n: int, visibility: dict[str, Any], seconds: float, machine: dict[str, Any]
) -> dict[str, Any]:
    _, position3, yaw = _scene(n)
    position = np.ascontiguousarray(position3[:, :2])
    k, radius = int(visibility["k"]), float(visibility["view_radius_m"])
    fov_rad = math.radians(float(visibility["fov_deg"]))
    heading = yaw if fov_rad < 2.0 * math.pi - 1e-12 else None
    options = {"k": k, "view_radius_m": radius, "heading_rad": heading, "fov_rad": fov_rad}
    compiled = find_neighbours(position, **options)
    times = _timed(lambda: find_neighbours(position, **options), seconds=seconds)
    compiled_s = float(np.median(times))
    result: dict[str, Any] = {
        "name": "navigation.neighbours",
        "n_robots": n,
        "k": k,
        "view_radius_m": radius,
        "fov_deg": visibility["fov_deg"],
        "compiled_ms": round(compiled_s * 1e3, 4),
        "compiled_min_ms": round(min(times) * 1e3, 4),
        "robots_per_s": round(n / compiled_s),
        "mean_neighbours": round(float(compiled.count.mean()), 3),
    }
    if n <= REFERENCE_MAX_N:
        start = time.perf_counter()
        reference = find_neighbours_reference(position, **options)
        reference_s = time.perf_counter() - start
        narrow = {**options, "heading_rad": yaw, "fov_rad": math.radians(270.0)}
        small = slice(0, min(n, 1000))
        result.update(
            reference_ms=round(reference_s * 1e3, 3),
            ratio=round(reference_s / compiled_s, 1),
            agree=_same(compiled, reference),
            agree_fov_270=_same(
                find_neighbours(position[small], **{**narrow, "heading_rad": yaw[small]}),
                find_neighbours_reference(position[small], **{**narrow, "heading_rad": yaw[small]}),
            ),
        )
    else:
        result.update(reference_ms=None, ratio=None, agree=None, note="reference O(N²) skipped")
    result.update(tracker=bench_tracker(position, yaw, options, seconds))
    # The ring search alone, serial and split over this process's threads (the library's
    # split form, forced: find_neighbours above chose by measuring).
    x = np.ascontiguousarray(position[:, 0])
    y = np.ascontiguousarray(position[:, 1])
    active = np.ones(n, dtype=np.bool_)
    cell = _neighbour_kernels.choose_cell_size(x, y, float(k), radius)
    order, fx, fy, key, start, n_y = _neighbour_kernels.build_cell_list(x, y, cell)
    sx, sy = x[order], y[order]
    out_index = np.full((n, k), -1, dtype=np.intp)
    out_distance = np.full((n, k), np.inf)

    no_hints = np.empty((0, 0), dtype=np.intp)
    arguments = (fx, fy, key, start, n_y, sx, sy, x, y, False, -1.0, active, radius, cell)
    arguments += (x, y, no_hints, out_index, out_distance)

    def serial() -> None:
        _neighbour_kernels.search_cells(0, n, order, *arguments)

    threads = max(split_threads(), 2)

    def threaded() -> None:
        _neighbour_kernels.search_cells_split(threads, n, order, *arguments)

    # The same serial search hinted with the neighbours of a moment before (robots moved
    # along their heading by 0.12 m, as between two updates at 10 Hz), as the tracker's
    # fresh searches are: the same answer, from fewer cells.
    earlier = position - 0.12 * np.stack([np.cos(yaw), np.sin(yaw)], axis=1)
    hints = find_neighbours(earlier, **options).index
    hinted_arguments = (*arguments[:-3], hints, out_index, out_distance)

    def hinted() -> None:
        _neighbour_kernels.search_cells(0, n, order, *hinted_arguments)

    threaded()
    serial_s = float(np.median(_timed(serial, seconds=seconds / 2)))
    threaded_s = float(np.median(_timed(threaded, seconds=seconds / 2)))
    hinted_s = float(np.median(_timed(hinted, seconds=seconds / 2)))
    result.update(
        cell_m=round(cell, 4),
        search_serial_ms=round(serial_s * 1e3, 4),
        search_split_ms=round(threaded_s * 1e3, 4),
        search_threads=threads,
        parallel_speedup=round(serial_s / threaded_s, 2),
        search_hinted_ms=round(hinted_s * 1e3, 4),
        hint_speedup=round(serial_s / hinted_s, 2),
        load_average=_load(),
        machine=machine,
    )
    return result


def bench_tracker(
    position: np.ndarray, yaw: np.ndarray, options: dict[str, Any], seconds: float
) -> dict[str, Any]:
    """The neighbour tracker the herding term uses, over a moving scene, per update rate.

    Robots move along their heading at 1.2 m/s plus a fixed random velocity of 0.2 m/s
    r.m.s. (seeded: neighbourhoods change, as in a herd that is settling), one call per
    navigation update. ``ms`` is the mean wall time per call (rebuilds included) against
    ``fresh_ms`` for :func:`find_neighbours` on the same positions; ``agree`` says whether
    every one of the first calls gave exactly the fresh search's answer, and, where the
    O(N²) reference fits in time, the reference's on the last of them.
    """
    n = position.shape[0]
    drift = np.random.default_rng(0).normal(0.0, 0.2 / math.sqrt(2.0), (n, 2))
    velocity = 1.2 * np.stack([np.cos(yaw), np.sin(yaw)], axis=1) + drift
    k, radius = options["k"], options["view_radius_m"]
    heading, fov = options["heading_rad"], options["fov_rad"]
    out: dict[str, Any] = {}
    for rate_hz in (CONTROL_HZ, SLOW_HZ):
        step = velocity / rate_hz
        tracker = NeighbourTracker(k=k, view_radius_m=radius, fov_rad=fov)
        moving = position.copy()
        agree = True
        for _ in range(8):  # checked calls (a rebuild among them at 10 Hz)
            moving += step
            got = tracker.find(moving, heading_rad=heading)
            agree &= _same(got, find_neighbours(moving, **options))
        if n <= REFERENCE_MAX_N:
            agree &= _same(got, find_neighbours_reference(moving, **options))
        calls = 0
        deadline = time.perf_counter() + seconds / 2
        start = time.perf_counter()
        while calls < 3 or time.perf_counter() < deadline:
            moving += step
            tracker.find(moving, heading_rad=heading)
            calls += 1
        tracked_s = (time.perf_counter() - start) / calls
        fresh_s = float(
            np.median(_timed(lambda at=moving: find_neighbours(at, **options), seconds=0.2))
        )
        out[f"{rate_hz:g}hz"] = {
            "ms": round(tracked_s * 1e3, 4),
            "fresh_ms": round(fresh_s * 1e3, 4),
            "ratio": round(fresh_s / tracked_s, 2),
            "calls": calls + 8,
            "builds": tracker.builds,
            "skin_m": round(tracker.skin_m, 3),
            "agree": bool(agree),
        }
    return out


def bench_tick(
    n: int,
    configuration: str,
    terms: Callable[[], Sequence[Any]] | None,
    seconds: float,
    machine: dict[str, Any],
    threads: int | None = None,
) -> dict[str, Any]:
    """One tick configuration at n robots; ``threads`` as ``_split.set_threads`` takes."""
    set_threads(threads)
    control_hz, navigation_hz = {
        "nav_every_tick": (CONTROL_HZ, CONTROL_HZ),
        "nav_10hz": (CONTROL_HZ, SLOW_HZ),
        "all_10hz": (SLOW_HZ, SLOW_HZ),
    }[configuration]
    every = round(control_hz / navigation_hz)
    period_s = 1.0 / control_hz
    _, plant, navigation, locomotion = build_scene(
        n, control_hz=control_hz, terms=() if terms is None else terms()
    )
    parts = dict.fromkeys(("read", "navigation", "locomotion", "write", "advance"), 0.0)
    with plant:
        time_s = plant.read().time_s
        desired = None

        def tick(index: int, record: bool) -> None:
            nonlocal time_s, desired
            t0 = time.perf_counter()
            state = plant.read()
            t1 = time.perf_counter()
            if desired is None or index % every == 0:
                desired = navigation.update(state, period_s=1.0 / navigation_hz)
            t2 = time.perf_counter()
            commands = locomotion.commands(state, desired)
            t3 = time.perf_counter()
            plant.write(commands)
            t4 = time.perf_counter()
            time_s += period_s
            plant.advance(time_s)
            t5 = time.perf_counter()
            if record:
                for name, begin, end in (
                    ("read", t0, t1),
                    ("navigation", t1, t2),
                    ("locomotion", t2, t3),
                    ("write", t3, t4),
                    ("advance", t4, t5),
                ):
                    parts[name] += end - begin

        # Warm up for a quarter of the measuring time (at least two navigation updates):
        # first projection, caches, the allocator's steady state and the split choices,
        # so that the figures are those of a long run.
        warm_until = time.perf_counter() + seconds / 4
        index = 0
        while index < 2 * every or time.perf_counter() < warm_until or index % every:
            tick(index, record=False)
            index += 1
        cycles = 0
        cycle_times: list[float] = []
        deadline = time.perf_counter() + seconds
        while cycles < 2 * every or time.perf_counter() < deadline or cycles % every:
            start = time.perf_counter()
            tick(cycles, record=True)
            cycle_times.append(time.perf_counter() - start)
            cycles += 1
    cycle_s = float(np.mean(cycle_times))
    return {
        "name": "navigation.tick",
        "configuration": configuration,
        "n_robots": n,
        "rate_hz": control_hz,
        "navigation_hz": navigation_hz,
        "herding": terms is not None,
        "terms": [type(term).__name__ for term in navigation.terms]
        if hasattr(navigation, "terms")
        else None,
        "cycles": cycles,
        "cycle_ms": round(cycle_s * 1e3, 4),
        "cycle_p95_ms": round(float(np.percentile(cycle_times, 95)) * 1e3, 4),
        "parts_ms": {name: round(total / cycles * 1e3, 4) for name, total in parts.items()},
        "robot_steps_per_s": round(n / cycle_s),
        "real_time_factor": round(period_s / cycle_s, 3),
        "threads": split_threads(),
        "split": {name: choice["split"] for name, choice in split_choices().items()},
        "pool_spin_count": pool_spin_count(),
        "load_average": _load(),
        "machine": machine,
    }


def bench_busy_core(
    n: int, terms: Callable[[], Sequence[Any]] | None, seconds: float, machine: dict[str, Any]
) -> dict[str, Any]:
    """``nav_every_tick`` beside a process that keeps one core busy: default and serial."""
    busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        time.sleep(0.5)
        default = bench_tick(n, "nav_every_tick", terms, seconds, machine)
        serial = bench_tick(n, "nav_every_tick", terms, seconds, machine, threads=1)
    finally:
        busy.kill()
        busy.wait()
    return {
        "name": "navigation.busy_core",
        "n_robots": n,
        "cycle_ms": default["cycle_ms"],
        "cycle_p95_ms": default["cycle_p95_ms"],
        "split": default["split"],
        "serial_cycle_ms": serial["cycle_ms"],
        "serial_cycle_p95_ms": serial["cycle_p95_ms"],
        "split_speedup": round(serial["cycle_ms"] / default["cycle_ms"], 3),
        "real_time_factor": default["real_time_factor"],
        "load_average": _load(),
        "machine": machine,
    }


def _exponent(sizes: Sequence[int], costs: Sequence[float]) -> float | None:
    if len(sizes) < 2:
        return None
    slope = np.polyfit(np.log(np.asarray(sizes, float)), np.log(np.asarray(costs, float)), 1)[0]
    return round(float(slope), 3)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[100, 1000, 10_000, 100_000])
    parser.add_argument("--seconds", type=float, default=2.0, help="wall time per case")
    parser.add_argument("--skip-compile", action="store_true", help="no cold-cache probe")
    parser.add_argument(
        "--busy-core",
        action="store_true",
        help="also run nav_every_tick beside a process that keeps one core busy",
    )
    parser.add_argument(
        "--herding",
        choices=["auto", "off"],
        default="auto",
        help="auto: include the herding terms when controller.navigation.herding exists",
    )
    args = parser.parse_args()
    machine = describe_machine()
    terms, visibility, found = _herding_terms()
    if args.herding == "off":
        terms, found = None, "switched off (--herding off)"
    herding = terms is not None
    if not herding:
        visibility = {"k": DEFAULT_K, "view_radius_m": DEFAULT_VIEW_RADIUS_M, "fov_deg": 360.0}
    if not args.skip_compile:
        print(json.dumps({**compile_times(), "machine": machine}), flush=True)
    costs: dict[str, list[float]] = {}
    for n in args.sizes:
        line = bench_neighbours(n, visibility, args.seconds, machine)
        line.update(herding=herding, herding_source=found)
        print(json.dumps(line), flush=True)
        costs.setdefault("neighbours", []).append(line["compiled_ms"])
        for configuration in ("nav_every_tick", "nav_10hz", "all_10hz"):
            tick = bench_tick(n, configuration, terms, args.seconds, machine)
            tick["herding_source"] = found
            serial = bench_tick(n, configuration, terms, args.seconds, machine, threads=1)
            tick["serial_cycle_ms"] = serial["cycle_ms"]
            tick["split_speedup"] = round(serial["cycle_ms"] / tick["cycle_ms"], 3)
            print(json.dumps(tick), flush=True)
            costs.setdefault(configuration, []).append(tick["cycle_ms"])
    busy_sizes = [n for n in args.sizes if n <= 10_000]
    if args.busy_core and busy_sizes:
        line = bench_busy_core(max(busy_sizes), terms, args.seconds, machine)
        print(json.dumps(line), flush=True)
    set_threads(None)
    sizes = args.sizes
    summary: dict[str, Any] = {
        "name": "navigation.scaling",
        "sizes": sizes,
        "herding": herding,
        "exponent_all_sizes": {name: _exponent(sizes, c) for name, c in costs.items()},
        "exponent_two_largest": {name: _exponent(sizes[-2:], c[-2:]) for name, c in costs.items()},
        "targets": TARGETS,
        "machine": machine,
    }
    print(json.dumps(summary), flush=True)


if __name__ == "__main__":
    main()
