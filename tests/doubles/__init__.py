"""Independent test doubles of devices, built from third-party libraries and the standards."""
