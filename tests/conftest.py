"""Fixtures of the whole suite: every test fails if it leaks a thread or a file descriptor.

The checks and the rule for process-wide resources are in :mod:`tests.contract.leaks`.
"""

from __future__ import annotations

from tests.contract.leaks import no_leaked_fds, no_leaked_threads

__all__ = ["no_leaked_fds", "no_leaked_threads"]
