"""The simulated vehicle as the MAVLink endpoint sees it: the model, its latest state, the
time since boot and whether the (simulated) estimate is valid yet."""

from __future__ import annotations

from typing import Any, Protocol


class VehicleModel(Protocol):
    """What the endpoint needs from the simulation (``sitl.simulation.sim.Simulation`` provides
    it)."""

    @property
    def time(self) -> float: ...

    @property
    def state(self) -> Any: ...

    @property
    def world(self) -> Any: ...

    def step(self, setpoint: Any, dt: float) -> Any: ...


class Onboard:
    """The model behind the endpoint, shared by the loop, the telemetry and the commands.

    ``state`` is the copy taken by the latest :meth:`refresh` (the loop refreshes it at start
    and after every control step); boot is when this object was built.
    """

    def __init__(self, model: VehicleModel, estimator_init_time: float) -> None:
        self.model = model
        self.state: Any = None
        self._boot_time = model.time
        self._estimator_init_time = estimator_init_time

    def refresh(self) -> None:
        """Take the model's current state."""
        self.state = self.model.state

    def vehicle_time(self) -> float:
        """Vehicle time since boot [s]."""
        return self.model.time - self._boot_time

    def estimator_ready(self) -> bool:
        """Whether ``estimator_init_time`` [s, vehicle time] has passed since boot."""
        return self.vehicle_time() >= self._estimator_init_time


__all__ = ["Onboard", "VehicleModel"]
