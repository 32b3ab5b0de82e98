"""Independent device doubles: built only from third-party libraries and protocol documents."""
