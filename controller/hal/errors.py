"""Errors raised at the HAL seam.

Exception tree::

    HalError
    ├── LifecycleError (RuntimeError)        a call made in the wrong lifecycle state
    ├── SpecError (ValueError)               a PlantSpec, state or command of the wrong shape
    ├── BackendNotFoundError (KeyError)      no backend registered under that name
    └── BackendUnavailableError (ImportError) the backend is registered but cannot be imported

Inside the control loop a robot's failure is not raised: it is recorded in that robot's
health (see :class:`herdsman.controller.hal.types.Health`) and in the cycle's status.
"""

from __future__ import annotations


class HalError(Exception):
    """Base of every error raised by the HAL seam."""


class LifecycleError(HalError, RuntimeError):
    """A plant method was called in a lifecycle state that does not allow it."""


class SpecError(HalError, ValueError):
    """A spec, a state or a command does not have the shape or values the spec requires."""


class BackendNotFoundError(HalError, KeyError):
    """No backend is registered under the requested name."""

    def __str__(self) -> str:
        # KeyError.__str__ quotes its argument; these messages are sentences.
        return str(self.args[0]) if self.args else ""


class BackendUnavailableError(HalError, ImportError):
    """A registered backend could not be imported; the message says what to install."""
