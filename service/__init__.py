"""The service layer: assembling a team from its file, running it, telemetry, plots, CLI."""

from __future__ import annotations

if __name__ != "herdsman.service":
    # The folder is installed as herdsman.service; imported under its folder name it would be a
    # second copy with its own state, and a generic top-level name that shadows others.
    raise ImportError(f"import herdsman.service, not {__name__} (pip install -e . first)")
