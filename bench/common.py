"""Helpers shared by the benchmark modules: machine description, timing, result rows."""

from __future__ import annotations

import math
import os
import platform
import time
from collections.abc import Callable
from functools import lru_cache

FORMAT_VERSION = 1


@lru_cache(maxsize=1)
def machine() -> str:
    """CPU model and core count (from /proc/cpuinfo when there is one) and the Python version."""
    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{model}, {os.cpu_count()} cores, Python {platform.python_version()}"


def best_time(fn: Callable[[], object], repeat: int = 3) -> tuple[float, object]:
    """Smallest wall time of ``repeat`` calls (s) and the last call's result."""
    best, out = math.inf, None
    for _ in range(max(repeat, 1)):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def result(
    name: str,
    value: float,
    unit: str,
    reference: str,
    reference_value: float,
    ratio: float | None = None,
    **extra,
) -> dict:
    """One measurement row; ``ratio`` defaults to value / reference_value."""
    if ratio is None:
        ratio = value / reference_value if reference_value else math.nan
    return {
        "name": name,
        "value": float(value),
        "unit": unit,
        "reference": reference,
        "reference_value": float(reference_value),
        "ratio": float(ratio),
        "machine": machine(),
        "format_version": FORMAT_VERSION,
        **extra,
    }
