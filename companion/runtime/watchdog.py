"""The control-loop watchdog: a thread that makes the vehicle safe when the loop stalls.

Why a thread, and why not PX4's own failsafe alone: MAVSDK re-sends the last offboard
setpoint at 20 Hz from its own (native) thread, so a stalled Python control loop keeps the
last attitude and thrust indefinitely and PX4's ``COM_OF_LOSS_T`` never fires. Whatever
stalls the asyncio loop (a blocking call, a runaway computation, a deadlock in a callback)
also stalls anything scheduled on it, so the watchdog cannot be a task of that loop.

:class:`ControlWatchdog` runs in its own thread. The control loop calls :meth:`kick` once per
produced step; when no step came for ``timeout`` seconds the watchdog calls ``on_trip(stall)``
once, in its thread, and sets :attr:`tripped`. The service's ``on_trip`` uses
:meth:`companion.runtime.link.MavsdkLink.emergency_stop`, which reaches PX4 without the
stalled loop:

* It calls MAVSDK's *blocking* plugin API (``mavsdk.plugins.offboard.Offboard``,
  ``mavsdk.plugins.action.Action``, ctypes over libcmavsdk) directly from the watchdog
  thread. That is what ``mavsdk.asyncio`` does itself: every ``await offboard.set_attitude``
  runs the same blocking call in an executor worker thread, so the C library is called from
  threads other than the loop by design; MAVSDK-C++ guards each plugin's state with a mutex
  and its command queue is thread-safe. The link uses *one* Offboard plugin instance for both
  paths (a second instance would stream a second, competing setpoint at 20 Hz), and a lock
  plus a latch in the link order the two: once the watchdog has latched, the loop's next
  setpoint is refused instead of overwriting the neutral one.
* It sets the neutral setpoint (zero thrust, hold the attitude: MAVSDK's 20 Hz re-send now
  repeats *that*), stops offboard (PX4 holds) and disarms if the service armed the vehicle.
  Should even that fail (the MAVSDK instance wedged), the setpoint stream is the only thing
  PX4 hears from us; the process is then left to systemd's watchdog (``WatchdogSec``: the
  stalled loop stops sending ``WATCHDOG=1``), whose kill ends MAVSDK's re-send so that PX4's
  ``COM_OF_LOSS_T`` (0.5 s in ``px4_params/``) and ``COM_OBL_RC_ACT`` (hold) take over.

A thread is only as independent as the GIL allows: a loop stalled in pure Python or in a
blocking system call leaves the watchdog running (CPython switches threads every 5 ms); a C
extension that holds the GIL for a long time delays it, and a deadlock that holds the GIL
stops it — the systemd watchdog and PX4's offboard-loss failsafe cover that case.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from companion.params import require_positive, section_from_mapping

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class WatchdogParams:
    """The ``[watchdog]`` table."""

    enabled: bool = True
    """Run the watchdog thread while the vehicle is in offboard under the service."""
    timeout: float = 0.5
    """No control step for this long [s] makes the vehicle safe: the silence PX4 itself
    tolerates on a lost setpoint stream (COM_OF_LOSS_T = 0.5 s in px4_params/), which
    MAVSDK's 20 Hz re-send keeps from ever firing. On a laptop or a loaded 2-core machine
    single steps of 0.3 s happen (a core saturated by other processes); the vehicle's
    configuration, with a core of its own, uses 0.3 s."""

    def __post_init__(self) -> None:
        require_positive("watchdog.timeout", self.timeout)

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any], where: str = "watchdog") -> WatchdogParams:
        """Build from a TOML table."""
        return section_from_mapping(cls, mapping, where)


class ControlWatchdog:
    """Calls ``on_trip(stall_seconds)`` once if :meth:`kick` is not called for ``timeout`` s."""

    def __init__(
        self,
        timeout: float,
        on_trip: Callable[[float], None],
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        require_positive("watchdog.timeout", timeout)
        self.timeout = timeout
        self._on_trip = on_trip
        self._clock = clock
        self._last = clock()
        self._stop = threading.Event()
        self.tripped = threading.Event()
        """Set once ``on_trip`` has run (whether or not it succeeded)."""
        self.stall = 0.0
        """How long the loop had been silent when the watchdog tripped [s]."""
        self.reacted_after = 0.0
        """Time from the last step to the end of ``on_trip`` [s] (the reaction time)."""
        self._thread = threading.Thread(target=self._run, name="control-watchdog", daemon=True)

    def start(self) -> None:
        """Start watching; the timeout counts from now."""
        self._last = self._clock()
        self._thread.start()

    def kick(self) -> None:
        """The control loop produced a step (one float store: cheap, thread-safe)."""
        self._last = self._clock()

    def stop(self) -> None:
        """Stop watching (idempotent); waits for a running ``on_trip`` to finish."""
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join()

    def _run(self) -> None:
        check = min(0.1 * self.timeout, 0.02)
        while not self._stop.wait(check):
            last = self._last
            silent = self._clock() - last
            if silent <= self.timeout:
                continue
            self.stall = silent
            log.error("control loop produced no step for %.3f s: making the vehicle safe", silent)
            try:
                self._on_trip(silent)
            except Exception:  # the trip itself must not die silently
                log.exception("watchdog action failed")
            self.reacted_after = self._clock() - last
            self.tripped.set()
            return
