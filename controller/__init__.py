"""herdsman's controllers: the HAL seam, navigation, locomotion, the runtime loop, the service.

``controller`` depends on ``config`` and numpy, scipy and numba only. It reaches the simulated and
hardware backends through :mod:`herdsman.controller.hal.registry`, never by importing them.
"""

from __future__ import annotations

if __name__ != "herdsman.controller":
    # The folder is installed as herdsman.controller; imported under its folder name it would be a
    # second copy with its own state, and a generic top-level name that shadows others.
    raise ImportError(f"import herdsman.controller, not {__name__} (pip install -e . first)")
