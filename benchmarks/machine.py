"""Description of the machine a benchmark ran on, printed with every figure."""

from __future__ import annotations

import os
import platform
from pathlib import Path
from typing import Any

import numpy as np

# CPU features that change what numpy's kernels (and so the figures) can do.
_FLAGS_THAT_MATTER = (
    "sse4_2",
    "avx",
    "avx2",
    "fma",
    "bmi2",
    "sha_ni",
    "avx512f",
    "avx512bw",
    "avx512vl",
    "avx512dq",
    "avx512_vnni",
)


def describe_machine() -> dict[str, Any]:
    """CPU model, its vector features and cache, core count, OS, Python and numpy versions."""
    cpu = platform.processor() or "unknown"
    flags: list[str] = []
    cache = None
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.exists():
        for line in cpuinfo.read_text().splitlines():
            key, _, value = line.partition(":")
            key, value = key.strip(), value.strip()
            if key == "model name":
                cpu = value
            elif key == "flags":
                present = set(value.split())
                flags = [flag for flag in _FLAGS_THAT_MATTER if flag in present]
            elif key == "cache size":
                cache = value
            elif not line.strip() and cpu != "unknown":
                break  # the first processor's block is enough
    return {
        "cpu": cpu,
        "cpu_flags": flags,
        "avx512": any(flag.startswith("avx512") for flag in flags),
        "cache": cache,
        "cores": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "numpy": np.__version__,
    }


def rounded(value: object) -> object:
    """A float to four significant digits for a JSON line; anything else unchanged."""
    if isinstance(value, float):
        return float(f"{value:.4g}")
    return value
