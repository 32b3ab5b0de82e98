"""What every compiled navigation kernel shares: its row chunks and the thread-pool probe.

The navigation kernels (``_neighbour_kernels``, ``_candidate_kernels``, ``_path_kernels``,
``_path_following_kernels``, ``_herding_kernels``, ``_steering_kernels``,
``_obstacle_kernels``) sit beside the modules that use them, which validate inputs,
allocate outputs and call them; nothing in them is public. Each kernel is a plain loop over
robots doing the floating-point operations of the numpy code it replaces (or of the O(N²)
reference it must agree with, kept in ``tests/navigation``) in the same order, so the
results are the same to the last bit (:mod:`herdsman.controller.compiled` says why).

Why numba: the kernels are branchy per-robot loops (a walk along the path, a search over
cells with early exits) that numpy can only express as many passes over the group with
masks and compactions; numba compiles them at run time from a wheel (no C toolchain in the
build), on every platform numpy supports, and caches the machine code, so only the first
use after installing or editing a kernel module compiles.

The kernels are serial loops. Those a navigation update spends most of its time in take a
row range ``(lo, hi)`` first and have a ``*_split(chunks, n, *args)`` companion that runs
the range in chunks over threads (numba ``parallel=True`` and ``prange``, rows cut by
:func:`chunk_rows`); :mod:`herdsman.controller.navigation._split` decides per call whether
splitting pays and guards against numba's thread-pool hazards (a thread-unsafe layer,
``fork``, a busy core). Because a robot's row depends only on the inputs, both give the
same bits.
"""

from __future__ import annotations

from numba import prange

from herdsman.controller.compiled import compiled


@compiled(inline=True)
def chunk_rows(chunk: int, chunks: int, n: int, align: int) -> tuple[int, int]:
    """Rows ``[lo, hi)`` of chunk ``chunk`` of ``chunks`` over n rows.

    Chunks are cut at multiples of ``align`` (the block size of a blocked kernel), so a
    blocked kernel works on the same blocks split or not.
    """
    per_chunk = (n + chunks - 1) // chunks
    per_chunk = (per_chunk + align - 1) // align * align
    lo = min(n, chunk * per_chunk)
    return lo, min(n, lo + per_chunk)


@compiled(parallel=True)
def split_probe(chunks: int) -> int:
    """A trivial parallel loop: its first call starts numba's thread pool (or raises)."""
    total = 0
    for chunk in prange(chunks):
        total += chunk
    return total
