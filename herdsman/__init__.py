"""herdsman: a control service for groups of robots.

One import package, installed from the project's top-level folders::

    herdsman.config       team files: schema, loader, shipped teams, courses, device maps
    herdsman.controller   the HAL seam, navigation, locomotion, joint control, the loop
    herdsman.sim_backend  simulated plants and emulated devices behind the seam
    herdsman.drivers      bus drivers and the hardware plant
    herdsman.service      the composition root: CLI, assembly, runs, telemetry, plots

Dependency direction: ``config`` ◄ ``controller`` ◄ ``sim_backend`` / ``drivers`` ◄
``service``; ``sim_backend`` may use ``drivers``' wire codecs, never the reverse, and only
``service`` imports every other package.
"""

from __future__ import annotations

__version__ = "0.1.0"
