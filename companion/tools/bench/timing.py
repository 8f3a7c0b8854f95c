"""Small timing helpers shared by the benchmarks."""

from __future__ import annotations

import platform
import time
from collections.abc import Callable
from typing import Any

import numpy as np


def best_time(fn: Callable[[], Any], repeats: int, min_total: float = 0.2) -> float:
    """Best wall time of one call of ``fn`` [s] over ``repeats`` runs (at least ``min_total`` s)."""
    fn()  # warm up caches and lazy imports
    best = float("inf")
    start = time.perf_counter()
    runs = 0
    while runs < repeats or time.perf_counter() - start < min_total:
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
        runs += 1
    return best


def cpu_model() -> str:
    """The CPU's model name, as ``lscpu`` prints it (from /proc/cpuinfo; else the platform's
    processor string)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as info:
            for line in info:
                key, _, value = line.partition(":")
                if key.strip() in ("model name", "Model name") and value.strip():
                    return value.strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_info() -> dict[str, Any]:
    """What the figures were measured on."""
    return {
        "numpy": np.__version__,
        "python": platform.python_version(),
        "machine": platform.machine(),
        "processor": platform.processor() or platform.machine(),
        "cpu_model": cpu_model(),
    }
