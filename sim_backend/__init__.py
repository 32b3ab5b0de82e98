"""Simulated plants behind the HAL seam.

The controllers never import this package: the backend registry in
:mod:`herdsman.controller.hal.registry` imports it lazily when a team file names ``backend =
"sim"``.

Modules:
    reduced_order: :class:`~herdsman.sim_backend.reduced_order.ReducedOrderPlant`, a vectorised
        reduced-order plant for large groups (differential drive and planar point masses
        with first-order motor lag and mobility limits). Every robot lives in one set of
        numpy arrays; there is no Python loop over robots in ``read``, ``write`` or
        ``advance``. A package by domain: the plant, each model with its compiled passes,
        the footprint contacts (a sorted cell grid, O(N log N)) and the options.
    articulated: :class:`~herdsman.sim_backend.articulated.ArticulatedPlant` (backend ``"mujoco"``),
        one MuJoCo model for the whole group, built from the characters in
        :mod:`herdsman.sim_backend.characters` (bicycle and rider, 3D hopper, wheeled robot);
        its options and model layout in ``articulated_model``, the MJCF document in
        ``articulated_mjcf``, its compiled passes in ``_articulated_kernels``.
    faults: what both sim plants share about faults: each robot's health, fault injection
        and the scheduled-fault option.
    devices: emulated devices that speak the real wire protocols (Dynamixel Protocol 2.0,
        CANopen CiA 402, ODrive CAN Simple, Modbus), backed by simulated motors.
    emulated_hardware: :class:`~herdsman.sim_backend.emulated_hardware.EmulatedHardwarePlant`
        (backend ``"emulated"``, ``--emulate``): the real hardware plant and drivers on top
        of those devices.
"""

from __future__ import annotations

if __name__ != "herdsman.sim_backend":
    # The folder is installed as herdsman.sim_backend; imported under its folder name it would be a
    # second copy with its own state, and a generic top-level name that shadows others.
    raise ImportError(f"import herdsman.sim_backend, not {__name__} (pip install -e . first)")
