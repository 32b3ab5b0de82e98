"""Worker threads that step the models of a group side by side.

A group split into several MuJoCo models (:mod:`herdsman.sim_backend.articulated_section`)
steps them at once: the calling thread steps the first, one worker thread each of the
others. MuJoCo's step and the plant's compiled passes run without Python's global
interpreter lock, so the models' physics run on separate cores; the little Python between
them takes turns.

The workers are the process's, shared by every plant and started when first needed (a
process that never splits a group has none); each is named ``herdsman-physics-<k>`` and
lives as long as the process. A task is handed over through a queue and its outcome comes
back through another, a few microseconds each way. On a machine with one usable core
(:func:`usable_cores`) the tasks run one after another on the calling thread instead:
the results are the same either way, since the models share nothing.

Side by side is faster only while a second core is free: on a machine busy with other
work the models' threads wait for each other's core, and stepping the models in turn on
one thread is faster. :class:`SideBySideOrInTurn` runs a plant's tasks whichever way has
been faster lately, trying the other way now and then; the results are the same either
way, so the choice changes how fast a run goes, never what it computes.

A child process forked while work was running gets no worker (threads are not forked): it
forgets the parent's and starts its own when it needs them.
"""

from __future__ import annotations

import os
import queue
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any, Final, TypeVar

__all__ = ["THREAD_NAME_PREFIX", "SideBySideOrInTurn", "run_side_by_side", "usable_cores"]

THREAD_NAME_PREFIX: Final = "herdsman-physics"
"""Name prefix of the worker threads (process-wide, like the navigation's helper)."""

_Result = TypeVar("_Result")
# A task, the place of its result, and the queue the outcome goes to.
_Job = tuple[Callable[[], Any], int, "queue.SimpleQueue[tuple[int, bool, Any]]"]

_lock = threading.Lock()
_inboxes: list[queue.SimpleQueue[_Job]] = []


def usable_cores() -> int:
    """Cores this process may run on (its CPU affinity where the platform tells it)."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)


def _work(inbox: queue.SimpleQueue[_Job]) -> None:
    """A worker's life: run each task it is given and send back its outcome."""
    while True:
        task, place, outbox = inbox.get()
        try:
            outcome: tuple[int, bool, Any] = (place, True, task())
        except BaseException as err:  # handed to the caller, which raises it
            outcome = (place, False, err)
        outbox.put(outcome)


def _workers(count: int) -> list[queue.SimpleQueue[_Job]]:
    """The inboxes of the first ``count`` workers, starting those not yet running."""
    with _lock:
        while len(_inboxes) < count:
            inbox: queue.SimpleQueue[_Job] = queue.SimpleQueue()
            thread = threading.Thread(
                target=_work,
                args=(inbox,),
                name=f"{THREAD_NAME_PREFIX}-{len(_inboxes) + 1}",
                daemon=True,
            )
            thread.start()
            _inboxes.append(inbox)
        return _inboxes[:count]


def run_side_by_side(tasks: Sequence[Callable[[], _Result]]) -> list[_Result]:
    """Run tasks at once, the first on this thread, each other on a worker of its own.

    The tasks must share no mutable state (each steps its own model). With one task, or
    one usable core, they run one after another here.

    Args:
        tasks: The tasks.

    Returns:
        Their results, in order.

    Raises:
        BaseException: the first task's exception if it raised, else the exception of the
            first other task that did (all tasks have ended by then).
    """
    if len(tasks) <= 1 or usable_cores() < 2:
        return [task() for task in tasks]
    inboxes = _workers(len(tasks) - 1)
    outbox: queue.SimpleQueue[tuple[int, bool, Any]] = queue.SimpleQueue()
    for place, (task, inbox) in enumerate(zip(tasks[1:], inboxes, strict=True), start=1):
        inbox.put((task, place, outbox))
    results: list[Any] = [None] * len(tasks)
    errors: dict[int, BaseException] = {}
    try:
        results[0] = tasks[0]()
    except BaseException as err:  # the others still run to their end first
        errors[0] = err
    for _ in range(len(tasks) - 1):
        place, ok, value = outbox.get()
        if ok:
            results[place] = value
        else:
            errors[place] = value
    if errors:
        raise errors[min(errors)]
    return results


class SideBySideOrInTurn:
    """Runs tasks side by side or one after another, whichever has been faster lately.

    Each call is timed per unit of work (the caller says how much: physics steps); each
    way keeps a running mean of its recent calls. The slower way is tried again every
    :attr:`PROBE_EVERY` calls, so a change of the machine's load is noticed within a few
    dozen calls. With one usable core the tasks always run in turn.
    """

    PROBE_EVERY: Final = 50
    """Calls between two tries of the way that is slower now."""
    _SMOOTHING: Final = 0.2
    """Weight of the latest call in a way's running mean."""

    def __init__(self) -> None:
        # Seconds per unit of work, by way (True: side by side); None until timed.
        self._mean_s: dict[bool, float | None] = {True: None, False: None}
        self._calls = 0
        self.side_by_side_calls = 0
        """How many calls ran their tasks side by side."""

    def run(self, tasks: Sequence[Callable[[], _Result]], work: float) -> list[_Result]:
        """Run the tasks (see :func:`run_side_by_side`); ``work`` (> 0) is their size."""
        side_by_side = self._choose() if len(tasks) > 1 and usable_cores() >= 2 else False
        start_s = time.perf_counter()
        results = run_side_by_side(tasks) if side_by_side else [task() for task in tasks]
        elapsed_s = (time.perf_counter() - start_s) / work
        last = self._mean_s[side_by_side]
        self._mean_s[side_by_side] = (
            elapsed_s if last is None else last + self._SMOOTHING * (elapsed_s - last)
        )
        self.side_by_side_calls += int(side_by_side)
        return results

    def _choose(self) -> bool:
        self._calls += 1
        together, in_turn = self._mean_s[True], self._mean_s[False]
        if together is None:
            return True
        if in_turn is None:
            return False
        faster = together <= in_turn
        return (not faster) if self._calls % self.PROBE_EVERY == 0 else faster


def _after_fork_in_child() -> None:
    # The workers were not copied into the child: forget them.
    global _lock
    _inboxes.clear()
    _lock = threading.Lock()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_after_fork_in_child)
