"""Test helper: wait on the stand-in's state (its vehicle time, its mode), never a fixed sleep.

A loaded 2-core machine can run the simulation slower than real time; a test that sleeps for
the vehicle time it needs races it. These wait until the stand-in *reports* the state, with a
generous wall-clock limit that only turns a hang into a failure.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from typing import Any

LIMIT = 30.0
"""Wall seconds after which a wait fails (never reached on a healthy run)."""


def until(predicate: Callable[[], bool], what: str, limit: float = LIMIT) -> None:
    """Return once ``predicate()`` holds; AssertionError naming ``what`` after ``limit``."""
    deadline = time.monotonic() + limit
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"not within {limit:g} s: {what}")
        time.sleep(0.005)


async def until_async(predicate: Callable[[], bool], what: str, limit: float = LIMIT) -> None:
    """:func:`until` for coroutines (yields to the event loop while waiting)."""
    deadline = time.monotonic() + limit
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"not within {limit:g} s: {what}")
        await asyncio.sleep(0.005)


def vehicle_time(stand_in: Any) -> float:
    """The stand-in's simulated time [s]."""
    return float(stand_in.vehicle.status().time)


def until_vehicle_time(stand_in: Any, t: float) -> None:
    """Wait until the stand-in's simulated time reached ``t`` [s]."""
    until(lambda: vehicle_time(stand_in) >= t, f"vehicle time {t:.2f} s")


async def until_vehicle_time_async(stand_in: Any, t: float) -> None:
    """Wait (async) until the stand-in's simulated time reached ``t`` [s]."""
    await until_async(lambda: vehicle_time(stand_in) >= t, f"vehicle time {t:.2f} s")


def until_estimate_ready(stand_in: Any) -> None:
    """Wait until the stand-in's estimator is initialised (arming is allowed from then on)."""
    until_vehicle_time(stand_in, stand_in.vehicle.config.estimator_init_time)
