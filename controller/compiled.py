"""The options of every numba-compiled function in herdsman, in one place.

``cache=True`` keeps the machine code in ``__pycache__`` beside the sources, so a process
compiles a kernel only the first time it is called on a machine (compilation is lazy: a
kernel that a team never calls is never compiled). ``nogil=True`` lets other Python
threads (the service's API, telemetry, a bus's reader) run while a kernel does.
``error_model="numpy"`` drops the zero-divisor check Python semantics would put before
every division; kernels keep their divisors away from zero themselves.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar, cast, overload

from numba import njit

__all__ = ["compiled"]

_Function = TypeVar("_Function", bound=Callable[..., Any])


@overload
def compiled(function: _Function, /) -> _Function: ...


@overload
def compiled(
    *, inline: bool = False, parallel: bool = False
) -> Callable[[_Function], _Function]: ...


def compiled(
    function: _Function | None = None, /, *, inline: bool = False, parallel: bool = False
) -> _Function | Callable[[_Function], _Function]:
    """``numba.njit`` with herdsman's options, typed so that a kernel keeps its signature.

    Use as ``@compiled`` or ``@compiled(inline=True)``.

    Args:
        function: The function to compile (when used without arguments).
        inline: Inline the function into its compiled callers (numba IR level), so a small
            helper costs no call.
        parallel: Compile ``prange`` loops to run on numba's thread pool.

    Returns:
        The compiled function, or a decorator that compiles one.
    """
    options: dict[str, Any] = {"cache": True, "nogil": True, "error_model": "numpy"}
    if inline:
        options["inline"] = "always"
    if parallel:
        options["parallel"] = True
    decorator = cast(Callable[[_Function], _Function], njit(**options))
    return decorator if function is None else decorator(function)
