"""Row kernels over both cores: when to split a pass over robots, and by how much.

The navigation kernels (``_split_kernels`` says which) are loops over robots in which a
robot's results depend only on the inputs, never on another robot's results. A kernel
``K(lo, hi, *args)`` that computes rows ``[lo, hi)`` can therefore run in chunks on several
threads and give the same outputs, to the last bit, as one pass over all rows.
Each such kernel has a companion ``K_split(chunks, n, *args)``, compiled with numba's
``parallel=True``, which runs its chunks with ``prange``. :func:`run_rows` picks between
the two per call.

When a call is split
--------------------
* Only with a thread-safe numba threading layer (OpenMP or TBB). Numba's own "workqueue"
  layer aborts the process when two Python threads run parallel kernels at once, which a
  service with an API thread may do; without a safe layer every call stays serial.
* Not in a child forked from a process that split calls: the GNU OpenMP runtime does not
  survive ``fork`` (a child that used it would hang), so a forked child stays serial.
* Not below :data:`MIN_ROWS_TO_SPLIT` rows: starting and ending a parallel region costs
  more than a small pass saves.
* Not when measuring says serial is faster. Splitting nearly halves a pass on a 2-core
  machine while the other core is idle, but when another process holds that core the pass
  waits for a thread that is not running, and a split pass is then slower than a serial
  one. So each kernel keeps its latest times per row in both modes, runs in the one whose
  median is lower, and now and then tries the other for :data:`PROBE_CALLS` calls in a
  row to follow a change of load (every :data:`PROBE_EVERY` calls after a switch, up to
  :data:`MAX_PROBE_EVERY` while the tries lose; at once when the mode in use has become
  markedly slower than the other was). A try takes the median of its calls, so one call
  that a preemption stalled decides nothing, and it must beat the mode in use by a margin
  (:data:`_SWITCH_MARGIN`). A kernel that goes serial has every kernel still splitting
  try serial at its next call, since what changed (the load on the other core) changed
  for all of them.
* Not while the helper thread builds (:mod:`herdsman.controller.navigation._background`): the
  other core is then the helper's, and a split pass would wait for its second thread.
* Never when switched off: :func:`set_threads` (``1``), or the environment variable
  :data:`THREADS_ENVIRONMENT_VARIABLE` set to ``1`` before the first call.

Either way the outputs are the same, so the choice changes the speed of a run and nothing
else (the tests compare split and serial outputs bit for bit).

How long the pool's threads wait
--------------------------------
At the end of a split pass the thread that finished first busy-waits for the other, and
between passes the pool's thread busy-waits for the next one. GNU OpenMP (libgomp, the
layer numba loads on Linux) spins 300,000 times before it sleeps: about 8 ms on an AMD
EPYC (Zen 3) KVM guest, longer than the gap between two navigation updates. Its second
thread then holds the second core all the time, so the helper thread building candidate
lists, and any other program, compete with it for that core. And where another program
does hold a core, both threads of a pass end up on the one left, each spinning while the
other waits to run: a split pass then costs about twice the spin more than a serial one
(a herding pass over 10,000 robots measured 2.5–8 ms split against 1 ms serial there;
3,000 spins: 1.3 ms; 1,000 or fewer: 0.9–1.1 ms). So, unless the user set
``GOMP_SPINCOUNT`` or ``OMP_WAIT_POLICY``, the pool is started with
:data:`OPENMP_SPIN_COUNT` spins (about 30 µs there), which on an idle core split that pass
as well as the default did (0.7–0.8 ms). The environment is restored afterwards (libgomp
reads it once, as it loads), so child processes do not inherit the setting.
"""

from __future__ import annotations

import importlib
import os
import statistics
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Final

from herdsman.controller.navigation import _background

THREADS_ENVIRONMENT_VARIABLE: Final = "HERDSMAN_THREADS"
"""``auto`` (the default: split where it pays, on every core this process may use) or a
number of threads (``1``: never split)."""

MIN_ROWS_TO_SPLIT: Final = 2048
"""Passes over fewer rows always run serially."""

PROBE_EVERY: Final = 32
"""Calls of a kernel between two tries of the mode it is not using, after a switch."""

MAX_PROBE_EVERY: Final = 256
"""The longest interval between two tries, reached after tries that lost."""

PROBE_CALLS: Final = 3
"""Consecutive calls a try runs the other mode for; their median is that mode's figure."""

_SAMPLES: Final = 8
"""Latest calls of a mode whose median is its figure."""

_SWITCH_MARGIN: Final = 0.9
"""A try switches modes only when its median is below this fraction of the mode in use's."""

_DRIFT: Final = 1.25
"""A mode in use whose median has become this many times the other's figure tries the
other at the next call."""

OPENMP_SPIN_COUNT: Final = 1000
"""Spins of a GNU OpenMP thread waiting at a barrier before it sleeps (``GOMP_SPINCOUNT``),
set for numba's thread pool unless the environment chooses (see the module docstring)."""

_SPIN_COUNT_VARIABLE: Final = "GOMP_SPINCOUNT"
_WAIT_POLICY_VARIABLE: Final = "OMP_WAIT_POLICY"

_SAFE_LAYERS: Final = frozenset({"omp", "tbb"})

RowKernel = Callable[..., Any]
"""``K(lo, hi, *args)``: a compiled pass over rows ``[lo, hi)``."""
SplitKernel = Callable[..., Any]
"""``K_split(chunks, n, *args)``: the same pass over rows ``[0, n)`` in ``chunks`` chunks."""


def _median(samples: deque[float]) -> float | None:
    return statistics.median(samples) if samples else None


@dataclass
class _Timing:
    """One kernel's latest times per row, serial and split, and when to try the other mode.

    The mode in use adds every call's time to its :data:`_SAMPLES` latest; a try of the
    other mode (:data:`PROBE_CALLS` calls in a row) replaces that mode's. A try that loses
    doubles the calls to the next one, up to :data:`MAX_PROBE_EVERY` (a try on a busy core
    costs a few slow passes); one that wins switches modes and resets the interval to
    :data:`PROBE_EVERY`.
    """

    serial_s_per_row: deque[float] = field(default_factory=lambda: deque(maxlen=_SAMPLES))
    split_s_per_row: deque[float] = field(default_factory=lambda: deque(maxlen=_SAMPLES))
    warm_split: bool = False
    probe_every: int = PROBE_EVERY
    calls_to_probe: int = PROBE_EVERY
    split_in_use: bool = True
    probe_left: int = 0  # calls of the try under way

    def prefers_split(self) -> bool:
        """Whether the next call should be split; measures each mode once first."""
        if not self.warm_split or not self.split_s_per_row:
            return True
        if not self.serial_s_per_row:
            return False
        if self.probe_left == 0:
            self.calls_to_probe -= 1
            if self.calls_to_probe <= 0:
                self.probe_left = PROBE_CALLS
                self._samples(not self.split_in_use).clear()
        return self.split_in_use != (self.probe_left > 0)

    def record(self, split: bool, seconds_per_row: float) -> bool:
        """Add one call's time to its mode's, and choose the mode.

        The first split call is not counted: it compiles the split form (or loads it from
        the cache) and may start the thread pool.

        Returns:
            Whether the kernel switched modes (after a try, or the first measurements).
        """
        if split and not self.warm_split:
            self.warm_split = True
            return False
        self._samples(split).append(seconds_per_row)
        if self.probe_left > 0 and split != self.split_in_use:
            self.probe_left -= 1
            return self.probe_left == 0 and self._choose()
        serial = _median(self.serial_s_per_row)
        parallel = _median(self.split_s_per_row)
        if serial is None or parallel is None:
            return False
        if not split and len(self.serial_s_per_row) == 1 and len(self.split_s_per_row) == 1:
            return self._choose(first=True)  # both measured once
        in_use, other = (parallel, serial) if self.split_in_use else (serial, parallel)
        if in_use > _DRIFT * other and len(self._samples(self.split_in_use)) >= PROBE_CALLS:
            self.nudge()
        return False

    def nudge(self) -> None:
        """Try the other mode at the next call (unless a try is under way)."""
        self.calls_to_probe = min(self.calls_to_probe, 1)

    def _samples(self, split: bool) -> deque[float]:
        return self.split_s_per_row if split else self.serial_s_per_row

    def _choose(self, *, first: bool = False) -> bool:
        """Run in the mode of the lower median from now on; whether that is a switch.

        ``first``: the first choice, which is no try (the interval stays as it is).
        """
        serial = _median(self.serial_s_per_row)
        parallel = _median(self.split_s_per_row)
        if serial is None or parallel is None:  # not reached: both measured before a choice
            return False
        if first:
            faster_split = parallel < serial
        elif self.split_in_use:  # the other mode must win by a margin: no flapping on noise
            faster_split = not serial < _SWITCH_MARGIN * parallel
        else:
            faster_split = parallel < _SWITCH_MARGIN * serial
        switched = faster_split != self.split_in_use
        if switched or first:
            self.probe_every = PROBE_EVERY
        else:
            self.probe_every = min(2 * self.probe_every, MAX_PROBE_EVERY)
        self.calls_to_probe = self.probe_every
        self.split_in_use = faster_split
        return switched


@dataclass
class _Splitter:
    """The process-wide choice of how many threads a row kernel may use."""

    requested: int | None = None  # None: auto
    adaptive: bool = True  # False: split every large pass (benchmarks, tests)
    threads: int | None = None  # decided at the first call (1: never split)
    forked_from_pool: bool = False  # a forked child of a process whose pool ran
    spin_count: str | None = None  # GOMP_SPINCOUNT the pool started with (None: its own)
    spin_count_known: bool = False
    timings: dict[str, _Timing] = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def chunks(self) -> int:
        """Threads to split a large pass over (1: serial)."""
        threads = self.threads
        if threads is None:
            with self.lock:
                if self.threads is None:
                    self.threads = 1 if self.forked_from_pool else _usable_threads(self.requested)
                threads = self.threads
        return threads


_SPLITTER = _Splitter()


def requested_threads() -> int | None:
    """The threads :data:`THREADS_ENVIRONMENT_VARIABLE` asks for (None: ``auto`` or unset).

    Raises:
        ValueError: a value that is neither ``auto`` nor a whole number of at least 1,
            with the variable's name.
    """
    value = os.environ.get(THREADS_ENVIRONMENT_VARIABLE, "auto").strip().lower()
    if value in ("", "auto"):
        return None
    try:
        threads = int(value)
    except ValueError:
        raise ValueError(
            f"{THREADS_ENVIRONMENT_VARIABLE} must be 'auto' or a whole number of threads, "
            f"got {value!r}"
        ) from None
    if threads < 1:
        raise ValueError(f"{THREADS_ENVIRONMENT_VARIABLE} must be at least 1, got {threads}")
    return threads


def _usable_threads(requested: int | None) -> int:
    """How many threads to split over: the request, capped by cores and numba's pool.

    1 when no thread-safe threading layer loads (see the module docstring).
    """
    if requested is None:
        requested = requested_threads()
    wanted = _cores() if requested is None else requested
    if wanted <= 1:
        return 1
    numba = _numba()
    wanted = min(wanted, int(numba.config.NUMBA_NUM_THREADS))
    if wanted <= 1 or not _safe_layer_loads():
        return 1
    numba.set_num_threads(wanted)
    return wanted


def _cores() -> int:
    """Cores this process may run on (at least 1)."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return cores or 1


def _numba() -> Any:
    # numba's config and thread-pool functions carry no type information.
    return importlib.import_module("numba")


def _safe_layer_loads() -> bool:
    """Start numba's thread pool on a thread-safe layer, if one is installed."""
    numba = _numba()
    from herdsman.controller.navigation import _split_kernels

    configured = numba.config.THREADING_LAYER
    if configured == "default" and "NUMBA_THREADING_LAYER" not in os.environ:
        numba.config.THREADING_LAYER = "threadsafe"
    short_spin = not (
        {_SPIN_COUNT_VARIABLE, _WAIT_POLICY_VARIABLE} & os.environ.keys()
        or _libgomp_loaded()  # too late: it read the environment as it loaded
    )
    if short_spin:
        os.environ[_SPIN_COUNT_VARIABLE] = str(OPENMP_SPIN_COUNT)
    try:
        _split_kernels.split_probe(2)
    except ValueError:  # no layer of the kind asked for could be loaded
        numba.config.THREADING_LAYER = configured
        return False
    finally:
        if short_spin:  # read by libgomp as it loaded: children need not inherit it
            os.environ.pop(_SPIN_COUNT_VARIABLE, None)
    if not _SPLITTER.spin_count_known:  # what the pool started with, at its first start
        _SPLITTER.spin_count_known = True
        _SPLITTER.spin_count = (
            str(OPENMP_SPIN_COUNT) if short_spin else os.environ.get(_SPIN_COUNT_VARIABLE)
        )
    return numba.threading_layer() in _SAFE_LAYERS


def _libgomp_loaded() -> bool:
    """Whether GNU OpenMP is mapped into this process already (Linux; False elsewhere)."""
    try:
        with open("/proc/self/maps", encoding="utf-8", errors="replace") as maps:
            return any("libgomp" in line for line in maps)
    except OSError:
        return False


def set_threads(threads: int | None, *, adaptive: bool = True) -> None:
    """Choose how many threads the navigation kernels may split a pass over.

    Args:
        threads: A number of threads (1: every pass serial), or None for the default
            (:data:`THREADS_ENVIRONMENT_VARIABLE`, else every core this process may use).
        adaptive: Whether each kernel runs in whichever mode measures faster (the
            default), or splits every pass of :data:`MIN_ROWS_TO_SPLIT` rows or more.

    Raises:
        ValueError: ``threads`` below 1.
    """
    if threads is not None and threads < 1:
        raise ValueError(f"threads must be at least 1, got {threads}")
    with _SPLITTER.lock:
        _SPLITTER.requested = threads
        _SPLITTER.adaptive = adaptive
        _SPLITTER.threads = None
        _SPLITTER.timings.clear()


def helper_threads_allowed() -> bool:
    """Whether navigation may run work on a thread of its own beside the caller's.

    False on a single core, and when one thread was asked for (:func:`set_threads` ``(1)``
    or :data:`THREADS_ENVIRONMENT_VARIABLE` ``=1``): "one thread" means one. Unlike
    splitting, this needs no thread-safe numba layer (the helper runs serial kernels).

    Raises:
        ValueError: a bad value of :data:`THREADS_ENVIRONMENT_VARIABLE`.
    """
    requested = _SPLITTER.requested
    if requested is None:
        requested = requested_threads()
    return _cores() >= 2 and requested != 1


def split_threads() -> int:
    """Threads a large pass may be split over in this process (1: never split)."""
    return _SPLITTER.chunks()


def pool_spin_count() -> str | None:
    """The ``GOMP_SPINCOUNT`` numba's thread pool was started with, for benchmarks.

    None before the pool started, and where the environment chose the wait policy
    (``OMP_WAIT_POLICY``) or libgomp's own default applies.
    """
    return _SPLITTER.spin_count


def run_rows(kernel: RowKernel, split: SplitKernel, n: int, *args: Any) -> Any:
    """Run a row kernel over rows ``[0, n)``, split over threads where that pays.

    Args:
        kernel: ``K(lo, hi, *args)``.
        split: Its ``K_split(chunks, n, *args)``.
        n: Number of rows.
        *args: The kernel's arguments after the row range.

    Returns:
        What the kernel returns (the split form returns the same).
    """
    if n < MIN_ROWS_TO_SPLIT:
        return kernel(0, n, *args)
    chunks = _SPLITTER.chunks()
    if chunks <= 1 or (_background.busy() and _SPLITTER.adaptive):
        return kernel(0, n, *args)
    if not _SPLITTER.adaptive:
        return split(chunks, n, *args)
    timing = _SPLITTER.timings.get(kernel.__name__)
    if timing is None:
        timing = _SPLITTER.timings.setdefault(kernel.__name__, _Timing())
    split_now = timing.prefers_split()
    start = time.perf_counter()
    result = split(chunks, n, *args) if split_now else kernel(0, n, *args)
    if timing.record(split_now, (time.perf_counter() - start) / n) and not timing.split_in_use:
        # What made this kernel go serial (the other core taken) holds for the others too:
        # each still splitting tries serial at its next call. A switch back to split is
        # not passed on: a split try on a busy core costs a few slow passes, and each
        # kernel finds out by its own tries.
        for other in list(_SPLITTER.timings.values()):
            if other.split_in_use:
                other.nudge()
    return result


def split_choices() -> dict[str, dict[str, Any]]:
    """Per kernel run so far: its mean time per 1,000 rows in each mode and the faster one.

    Returns:
        ``{kernel name: {"serial_us_per_1000_rows", "split_us_per_1000_rows", "split"}}``,
        the medians of the latest times, None where a mode was not measured yet
        (benchmarks report this).
    """

    def per_thousand_us(samples: deque[float]) -> float | None:
        seconds_per_row = _median(samples)
        return None if seconds_per_row is None else round(seconds_per_row * 1e9, 2)

    return {
        name: {
            "serial_us_per_1000_rows": per_thousand_us(timing.serial_s_per_row),
            "split_us_per_1000_rows": per_thousand_us(timing.split_s_per_row),
            "split": timing.split_in_use,
        }
        for name, timing in list(_SPLITTER.timings.items())
    }


def _after_fork_in_child() -> None:
    # The child of a process whose thread pool ran must not touch that pool again.
    if _SPLITTER.threads is not None and _SPLITTER.threads > 1:
        _SPLITTER.forked_from_pool = True
        _SPLITTER.threads = 1
    _SPLITTER.lock = threading.Lock()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_after_fork_in_child)
