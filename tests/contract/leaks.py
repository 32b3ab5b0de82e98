"""Fixtures that fail a test which leaks a thread or a file descriptor.

Both are autouse: ``tests/conftest.py`` imports them, so they guard the whole suite. A
resource counts as leaked when it exists after the test (after a short grace period, and
for descriptors after a garbage collection) but did not before it.

Some resources are process-wide by design and created lazily by whichever test first
needs them; they are allowed by a rule, not by a warm-up run:

* threads whose name starts with one of :data:`PROCESS_WIDE_THREAD_PREFIXES`: the
  navigation's single background worker, started at its first submission and kept for
  the life of the process, and the MuJoCo plant's workers that step a split group's
  models side by side, started when first needed and kept likewise;
* descriptors whose target matches one of :data:`PROCESS_WIDE_FD_TARGETS`: ones that a
  library opens once and keeps (each pattern says whose), such as the fonts matplotlib's
  font cache holds open after the first plot.

Native threads (numba's thread pool, MuJoCo's) are not Python threads and are not seen.
Descriptors opened by higher-scoped fixtures (a module's emulator, pytest's own capture
files) exist before the test starts and are not counted.
"""

from __future__ import annotations

import gc
import os
import re
import threading
import time
from collections.abc import Iterator, Mapping
from typing import Final

import pytest

PROCESS_WIDE_THREAD_PREFIXES: Final = ("herdsman-nav", "herdsman-physics")
"""Name prefixes of threads that live for the whole process once started."""

PROCESS_WIDE_FD_TARGETS: Final[tuple[re.Pattern[str], ...]] = (
    # matplotlib's font cache (font_manager.get_font) keeps each font it drew with open.
    re.compile(r"\.(ttf|otf|ttc|pfb)$"),
)
"""Targets (``os.readlink`` of ``/proc/self/fd/N``) of descriptors kept for the process."""

_FD_FOLDER: Final = "/proc/self/fd"


def leaked_threads(before: set[threading.Thread], *, grace_s: float = 1.0) -> list[str]:
    """Names of threads alive now that were not in ``before``, after a short grace period.

    Threads named with a :data:`PROCESS_WIDE_THREAD_PREFIXES` prefix are not counted.
    """
    new = [
        thread
        for thread in threading.enumerate()
        if thread not in before and not thread.name.startswith(PROCESS_WIDE_THREAD_PREFIXES)
    ]
    for thread in new:
        thread.join(timeout=grace_s / len(new))
    return [thread.name for thread in new if thread.is_alive()]


def open_fds() -> dict[int, str]:
    """The descriptors open in this process, each with what it points to.

    Returns an empty mapping where ``/proc/self/fd`` does not exist (not Linux).
    """
    try:
        numbers = [int(name) for name in os.listdir(_FD_FOLDER)]
    except FileNotFoundError:
        return {}
    found: dict[int, str] = {}
    for number in numbers:
        try:
            found[number] = os.readlink(f"{_FD_FOLDER}/{number}")
        except OSError:  # the listing's own descriptor, closed by now
            continue
    return found


def leaked_fds(before: Mapping[int, str], *, grace_s: float = 1.0) -> list[str]:
    """Descriptors open now that were not open (to the same target) in ``before``.

    Waits up to ``grace_s`` for them to close, collects garbage once (an unclosed file
    then warns where the test can see it), and leaves out those matching
    :data:`PROCESS_WIDE_FD_TARGETS`.

    Returns:
        ``"fd N -> TARGET"`` for each leaked descriptor, in descriptor order.
    """

    def new() -> dict[int, str]:
        return {
            number: target
            for number, target in open_fds().items()
            if before.get(number) != target
            and not any(pattern.search(target) for pattern in PROCESS_WIDE_FD_TARGETS)
        }

    deadline_s = time.monotonic() + grace_s
    collected = False
    while True:
        leaked = new()
        if not leaked:
            return []
        if not collected:
            gc.collect()
            collected = True
            continue
        if time.monotonic() >= deadline_s:
            return [f"fd {number} -> {target}" for number, target in sorted(leaked.items())]
        time.sleep(0.02)


@pytest.fixture(autouse=True)
def no_leaked_fds() -> Iterator[None]:
    """Fail a test that leaves a file descriptor open (a file, a socket, a pty, a pipe)."""
    before = open_fds()
    yield
    leaked = leaked_fds(before)
    if leaked:
        pytest.fail(f"test leaked file descriptors: {leaked}")


@pytest.fixture(autouse=True)
def no_leaked_threads(no_leaked_fds: None) -> Iterator[None]:
    """Fail a test that leaves a thread running (a plant must release everything).

    Requests :func:`no_leaked_fds` so that threads are judged (and joined) first: a thread
    that ends during the grace period closes what it held before descriptors are counted.
    """
    before = set(threading.enumerate())
    yield
    leaked = leaked_threads(before)
    if leaked:
        pytest.fail(f"test leaked threads: {leaked}")
