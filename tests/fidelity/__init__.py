"""Fidelity of the emulated devices, checked only through independent client libraries."""
