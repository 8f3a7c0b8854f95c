"""Keep numpy's bundled OpenBLAS to one thread on the vehicle and in the benchmarks.

The planner's matrix products are small; a threaded BLAS call gains nothing there and, when
the other core is busy (the camera pipeline, the simulator), can stall for a whole scheduler
slice waiting for a descheduled worker thread — a missed control step.
"""

from __future__ import annotations

import ctypes
import glob
import os

import numpy as np


def limit_blas_threads(count: int = 1) -> int | None:
    """Best effort: limit numpy's bundled OpenBLAS to ``count`` threads; returns the new count.

    The figures are meant for one core. A threaded BLAS call for the small products here
    gains little and, on a loaded machine, can stall for a whole scheduler slice waiting for
    a descheduled worker thread. Returns None if no OpenBLAS control was found.
    """
    libdir = os.path.join(os.path.dirname(np.__file__), os.pardir, "numpy.libs")
    for path in sorted(glob.glob(os.path.join(libdir, "lib*openblas*.so*"))):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for suffix in ("64_", "_64_", ""):
            for prefix in ("scipy_openblas", "openblas"):
                setter = getattr(lib, f"{prefix}_set_num_threads{suffix}", None)
                getter = getattr(lib, f"{prefix}_get_num_threads{suffix}", None)
                if setter is not None and getter is not None:
                    setter(ctypes.c_int(count))
                    return int(getter())
    return None
