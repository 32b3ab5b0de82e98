"""One helper thread for work that can run beside the navigation update.

The neighbour tracker builds its next candidate lists here while the update goes on with
the current ones (:class:`herdsman.controller.navigation.neighbours.NeighbourTracker`). The work
submitted must not share mutable state with the caller while it runs; its result (or its
exception) is taken by the caller with :meth:`Pending.result`.

One worker for the whole process: the work is one build at a time, each a few
milliseconds of one core, and a second worker would only compete with the caller for the
other core. The worker is started at the first submission, so a process that never
builds in the background has no extra thread. A child forked while work was pending
never gets that work's result (the worker thread does not exist in the child):
:meth:`Pending.lost` tells, and the child starts a worker of its own when it submits.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any, Generic, TypeVar

_Result = TypeVar("_Result")

_lock = threading.Lock()
_executor: ThreadPoolExecutor | None = None
_generation = 0  # bumped in a forked child: work submitted before the fork is lost
_running = 0  # work submitted and not yet ended (in this process)


class Pending(Generic[_Result]):
    """Work submitted to the helper thread."""

    def __init__(self, future: Future[_Result], generation: int) -> None:
        self._future = future
        self._generation = generation

    def lost(self) -> bool:
        """Whether the work can never finish (this process was forked after submitting)."""
        return self._generation != _generation

    def done(self) -> bool:
        """Whether the work has finished (or was lost)."""
        return self.lost() or self._future.done()

    def result(self) -> _Result:
        """The work's result, waiting for it; re-raises the work's exception.

        Raises:
            RuntimeError: the work was lost in a fork (check :meth:`lost` first).
        """
        if self.lost():
            raise RuntimeError("background work submitted before a fork is lost in the child")
        return self._future.result()

    def settle(self) -> None:
        """Wait for the work to end, whatever its outcome (nothing raised)."""
        if not self.lost():
            self._future.exception()


def submit(function: Callable[..., _Result], *args: object) -> Pending[_Result]:
    """Run ``function(*args)`` on the helper thread.

    Args:
        function: The work; it must not touch state the caller changes meanwhile.
        *args: Its arguments.

    Returns:
        The pending work.
    """
    global _executor, _running
    with _lock:
        if _executor is None:
            _executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="herdsman-nav")
        _running += 1
        future = _executor.submit(function, *args)
        pending = Pending(future, _generation)
    future.add_done_callback(_ended)
    return pending


def busy() -> bool:
    """Whether the helper thread has work (it then holds a core).

    The row kernels stay serial meanwhile (:func:`herdsman.controller.navigation._split.run_rows`):
    a split pass would wait for a thread sharing the other core with the helper.
    """
    return _running > 0


def _ended(_: Future[Any]) -> None:
    global _running
    with _lock:
        _running -= 1


def _after_fork_in_child() -> None:
    # The worker thread was not copied into the child: forget it, and its work.
    global _executor, _generation, _lock, _running
    _executor = None
    _generation += 1
    _running = 0
    _lock = threading.Lock()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_after_fork_in_child)
