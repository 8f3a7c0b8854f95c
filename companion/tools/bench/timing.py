"""Small timing helpers shared by the benchmarks."""

from __future__ import annotations

import functools
import os
import platform
import shutil
import subprocess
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


def reference_ms(repeats: int = 15) -> float:
    """The machine's speed right now, as the median time [ms] of a fixed workload: argsort of
    51,840 seeded random doubles (a planning step's sort, numpy only). Shared or throttled
    machines (a cloud VM's neighbours) change it by tens of percent from hour to hour; a
    benchmark that reports it beside its figures can be compared with another run's."""
    values = np.random.default_rng(0).random(51_840)
    np.argsort(values)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        np.argsort(values)
        times.append(time.perf_counter() - t0)
    return float(np.median(times)) * 1e3


@functools.cache
def cpu_model() -> str:
    """The CPU's model name as ``lscpu`` prints it ("Model name", one per core type joined
    by " + "; on ARM boards, whose /proc/cpuinfo has none, ``lscpu`` names the core, e.g.
    Cortex-A72); without ``lscpu``, /proc/cpuinfo's "model name"; else the platform's
    processor string."""
    lscpu = shutil.which("lscpu")
    if lscpu is not None:
        try:
            out = subprocess.run(
                [lscpu],
                capture_output=True,
                text=True,
                timeout=5.0,
                check=False,
                env={**os.environ, "LC_ALL": "C"},
            ).stdout
        except (OSError, subprocess.SubprocessError):
            out = ""
        names: list[str] = []  # one per core type (big.LITTLE boards list two)
        for line in out.splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "Model name" and value.strip() and value.strip() not in names:
                names.append(value.strip())
        if names:
            return " + ".join(names)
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
