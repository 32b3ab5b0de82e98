"""The base class of every model of a team file."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict

__all__ = ["ConfigModel"]


class ConfigModel(BaseModel):
    """Frozen, unknown keys are errors, strict types, finite floats.

    Strict: a string is never taken for a number (``count = "10"`` is an error, not 10).
    """

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)
