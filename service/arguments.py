"""Command-line value parsers the subcommands share (``type=`` of argparse arguments).

Each raises :class:`argparse.ArgumentTypeError` with what was wrong and what was given, so
argparse prints one line naming the option.
"""

from __future__ import annotations

import argparse
import math

__all__ = ["at_least_one", "positive_seconds", "seed_number"]


def _whole_number(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a whole number; got {text!r}") from None


def positive_seconds(text: str) -> float:
    """A positive, finite number of seconds."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number of seconds; got {text!r}") from None
    if not (value > 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"must be a positive number of seconds; got {text}")
    return value


def seed_number(text: str) -> int:
    """A seed: a whole number ≥ 0."""
    value = _whole_number(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be 0 or more; got {value}")
    return value


def at_least_one(text: str) -> int:
    """A count: a whole number ≥ 1."""
    value = _whole_number(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1; got {value}")
    return value
