"""Where the navigation tick's time goes: per part and per compiled kernel, 10,000 robots.

The tick of ``benchmarks/navigation.py`` (``nav_every_tick``: plant read, navigation,
locomotion, plant write and advance at 100 Hz, herding on), run for ``--ticks`` ticks after
a warm-up, first with the library's default choice of threads, then on one thread
(``--threads 1`` runs only that). Prints one JSON line per run: the mean cycle, the parts,
and the mean wall time per tick of every navigation kernel called from Python (its split
form listed separately), with how many calls per tick.

The kernels are timed by wrappers put in place of the attributes of the navigation kernel
modules (``controller.navigation._*_kernels``) after the warm-up, and only where the kernel
and its split form are compiled already (a kernel compiled later would bind the wrapper):
each costs about a microsecond per call, so ``cycle_ms`` here is a little above the
benchmark's.

Run: ``python benchmarks/navigation_parts.py [--robots 10000] [--ticks 400] [--threads 1]``
"""

from __future__ import annotations

import argparse
import collections
import functools
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from machine import describe_machine
from reduced_order import build_scene

from herdsman.controller.navigation import (
    _candidate_kernels,
    _herding_kernels,
    _neighbour_kernels,
    _obstacle_kernels,
    _path_following_kernels,
    _path_kernels,
    _steering_kernels,
    _trig,
)
from herdsman.controller.navigation._split import set_threads, split_threads
from herdsman.controller.navigation.herding import HerdingParameters, herding_terms

PERIOD_S = 0.01
WARM_UP_TICKS = 60
PARTS = ("read", "navigation", "locomotion", "write", "advance")
KERNEL_MODULES = (
    _neighbour_kernels,
    _candidate_kernels,
    _path_kernels,
    _path_following_kernels,
    _herding_kernels,
    _steering_kernels,
    _obstacle_kernels,
    _trig,
)


def _called_from_python() -> dict[str, Any]:
    """The kernels the navigation modules call by attribute (and their split forms), by name,
    each with the module it is an attribute of."""
    names = [
        "usable_readings",
        "advance_hints",
        "query_candidates",
        "choose_cell_size",
        "build_cell_list",
        "candidates_by_robot",
        "tile_neighbours",
    ]
    for module in KERNEL_MODULES:
        for name in dir(module):
            if name.endswith("_split"):
                base = name.removesuffix("_split")
                names += [base, name] if hasattr(module, base) else [name]
    return {name: module for module in KERNEL_MODULES for name in names if hasattr(module, name)}


def _safe_to_wrap(kernels: dict[str, Any]) -> list[str]:
    """The kernels already compiled whose callers are too.

    numba binds a kernel's callees when it compiles it: a split form compiled while its
    serial kernel is wrapped would find the wrapper. So a kernel is wrapped only once it
    and its split form (if any) have been compiled (or loaded from the cache).
    """

    def ready(name: str) -> bool:
        return bool(getattr(kernels.get(name), "signatures", None))

    return [
        name
        for name in kernels
        if ready(name) and (f"{name}_split" not in kernels or ready(f"{name}_split"))
    ]


def _wrapped(function: Callable[..., Any], name: str, spent: dict[str, float], calls: Any) -> Any:
    @functools.wraps(function)
    def timed(*args: Any) -> Any:
        start = time.perf_counter()
        result = function(*args)
        spent[name] += time.perf_counter() - start
        calls[name] += 1
        return result

    return timed


def run(n: int, ticks: int, threads: int | None, wrap: bool) -> dict[str, Any]:
    """One measured run of ``ticks`` ticks at n robots (kernels timed when ``wrap``)."""
    set_threads(threads)
    _, plant, navigation, locomotion = build_scene(
        n, control_hz=1.0 / PERIOD_S, terms=herding_terms(HerdingParameters())
    )
    spent: dict[str, float] = collections.defaultdict(float)
    calls: collections.Counter[str] = collections.Counter()
    parts = dict.fromkeys(PARTS, 0.0)
    modules = _called_from_python()
    originals = {name: getattr(module, name) for name, module in modules.items()}
    with plant:
        time_s = plant.read().time_s

        def tick(record: bool) -> None:
            nonlocal time_s
            t0 = time.perf_counter()
            state = plant.read()
            t1 = time.perf_counter()
            desired = navigation.update(state, period_s=PERIOD_S)
            t2 = time.perf_counter()
            commands = locomotion.commands(state, desired)
            t3 = time.perf_counter()
            plant.write(commands)
            t4 = time.perf_counter()
            time_s += PERIOD_S
            plant.advance(time_s)
            t5 = time.perf_counter()
            if record:
                marks = (t0, t1, t2, t3, t4, t5)
                for name, begin, end in zip(PARTS, marks[:-1], marks[1:], strict=True):
                    parts[name] += end - begin

        for _ in range(WARM_UP_TICKS):
            tick(record=False)
        try:
            if wrap:
                for name in _safe_to_wrap(originals):
                    setattr(modules[name], name, _wrapped(originals[name], name, spent, calls))
            start = time.perf_counter()
            for _ in range(ticks):
                tick(record=True)
            cycle_s = (time.perf_counter() - start) / ticks
        finally:
            for name, function in originals.items():
                setattr(modules[name], name, function)
    kernels = {
        name: {"ms": round(spent[name] / ticks * 1e3, 4), "calls_per_tick": calls[name] / ticks}
        for name in sorted(spent, key=spent.__getitem__, reverse=True)
    }
    return {
        "name": "navigation.parts",
        "n_robots": n,
        "threads": split_threads(),
        "ticks": ticks,
        "cycle_ms": round(cycle_s * 1e3, 4),
        "real_time_factor": round(PERIOD_S / cycle_s, 3),
        "parts_ms": {name: round(total / ticks * 1e3, 4) for name, total in parts.items()},
        "kernels_ms": kernels,
        "kernels_total_ms": round(sum(spent.values()) / ticks * 1e3, 4),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, default=10_000)
    parser.add_argument("--ticks", type=int, default=400)
    parser.add_argument("--threads", type=int, help="1: only the one-thread run")
    args = parser.parse_args()
    machine = describe_machine()
    # Compile or load the kernels of a tick, split forms included, before any wrapper.
    run(max(3000, args.robots // 4), ticks=5, threads=None, wrap=False)
    for threads in (None, 1) if args.threads is None else (args.threads,):
        print(json.dumps({**run(args.robots, args.ticks, threads, True), "machine": machine}))
    set_threads(None)


if __name__ == "__main__":
    main()
