"""``python -m herdsman``: the ``herdsman`` command line."""

from __future__ import annotations

import sys

from herdsman.service.cli import main

if __name__ == "__main__":
    sys.exit(main())
