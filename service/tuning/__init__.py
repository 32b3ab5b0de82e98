"""Tuning of controller gains on simulated scenarios run side by side (``herdsman tune``)."""
