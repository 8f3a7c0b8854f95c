"""Python's cyclic garbage collector kept out of the control steps.

CPython frees most objects by reference counting; the cyclic collector runs on its own when
enough container objects were allocated, inside whatever code allocates next — a planning
step, as often as not. Measured in ``hippo bench replan`` (AMD EPYC, lock step): the young
generation took up to 0.5 ms there, the middle one up to 2.5 ms and a full collection 107 ms,
each counted into the step it fell in.

:class:`StepCollector` takes the automatic collections away for the duration of a run and
collects at the point of a step where the setpoint is already out: the young generation
after every step, the middle one every ``middle_every`` steps and the whole heap every
``full_every`` steps; what was alive when the run began (configuration, compiled kernels,
warm-up) is frozen out of the collector's way once (:meth:`StepCollector.freeze`, before the
run: after compiling the kernels that collection takes most of a second). Used by the
service's control loop and by the lock-step simulation, so that the planning times measured in
simulation are those the vehicle sees.
"""

from __future__ import annotations

import gc
import time
from types import TracebackType


class StepCollector:
    """Garbage collection between control steps (module docstring); a context manager.

    ``middle_every``/``full_every``: steps between collections of generation 1 / 2 (0: not
    during the run).
    """

    def __init__(self, middle_every: int = 10, full_every: int = 1500) -> None:
        if middle_every < 0 or full_every < 0:
            raise ValueError("middle_every and full_every must be >= 0")
        self.middle_every = middle_every
        self.full_every = full_every
        self.steps = 0
        self.seconds = 0.0
        """Time spent collecting after steps [s]."""
        self.longest = 0.0
        """The longest collection after a step [s]."""
        self._was_enabled: bool | None = None
        self._frozen = False

    @property
    def active(self) -> bool:
        return self._was_enabled is not None

    def freeze(self) -> None:
        """Collect the whole heap once and freeze what is alive: out of every later
        collection's way. Slow after a kernel compilation (a heap of compiler objects: most
        of a second), so the service calls it before arming, not in the control loop."""
        if self._frozen:
            return
        gc.collect()
        gc.freeze()
        self._frozen = True

    def start(self) -> None:
        """:meth:`freeze` (unless done), then turn the automatic collections off."""
        if self.active:
            return
        self.freeze()
        self._was_enabled = gc.isenabled()
        gc.disable()

    def after_step(self) -> float:
        """The collection due after this step (its setpoint sent); its duration [s]."""
        if not self.active:
            return 0.0
        self.steps += 1
        generation = 0
        if self.middle_every and self.steps % self.middle_every == 0:
            generation = 1
        if self.full_every and self.steps % self.full_every == 0:
            generation = 2
        t0 = time.perf_counter()
        gc.collect(generation)
        took = time.perf_counter() - t0
        self.seconds += took
        self.longest = max(self.longest, took)
        return took

    def stop(self) -> None:
        """Automatic collections as before :meth:`start`; the frozen objects collectable again."""
        if self._frozen:
            gc.unfreeze()
            self._frozen = False
        if self._was_enabled is None:
            return
        if self._was_enabled:
            gc.enable()
        self._was_enabled = None

    def __enter__(self) -> StepCollector:
        self.start()
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        value: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.stop()
