"""The ring-catching mission, one control step at a time (pure logic, no I/O).

* :mod:`companion.mission.phases` — the phases, their table of transitions and the ``[mission]``
  parameters;
* :mod:`companion.mission.catch_test` — the nose against the estimated ring (the catch test);
* :mod:`companion.mission.ring_catching` — :class:`RingCatchingMission`, one method a phase.
"""

from companion.mission.phases import TRANSITIONS, MissionParams, MissionPhase
from companion.mission.ring_catching import (
    RingCatchingMission,
    StepResult,
    VehicleSnapshot,
    plan_ok,
)

__all__ = [
    "TRANSITIONS",
    "MissionParams",
    "MissionPhase",
    "RingCatchingMission",
    "StepResult",
    "VehicleSnapshot",
    "plan_ok",
]
