"""The mission's phases, what moves it from one to the next, and its ``[mission]`` table.

::

    WAITING ─ring confirmed─► TRACKING ─nose through, room behind─► PASSING ─tail clear─┐
                                │  │                                                    ▼
                                │  └─nose through, no room behind──────────► STOPPING (caught)
                                │                                                │ at rest
                                │                                                ▼
                                │                                              CAUGHT
                                └─missed pass, no plan too long, timeout─► STOPPING (aborted)
                                                                                 │ at rest
                                                                                 ▼
                                                                               ABORTED

TRACKING re-plans every step; without a fresh plan it flies the last one for a short while,
then brakes to rest and turns in place towards the ring (never thrusting along an unchecked
path). STOPPING brakes with reverse thrust until the vehicle is at rest; a catch is counted when
the nose passes through the opening (the simulator's definition), not when the vehicle stops.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from companion.params import (
    require_nonnegative,
    require_positive,
    require_range,
    section_from_mapping,
)


class MissionPhase(enum.Enum):
    """Where the mission is."""

    WAITING = "waiting"
    """No confirmed ring track yet: neutral setpoint."""
    TRACKING = "tracking"
    """Re-planning towards the predicted ring every step."""
    PASSING = "passing"
    """Caught; carrying the hull through the ring (there is water behind it)."""
    STOPPING = "stopping"
    """Caught or aborted; braking to rest with reverse thrust."""
    CAUGHT = "caught"
    """Caught and at rest: done."""
    ABORTED = "aborted"
    """Given up and at rest: done."""

    @property
    def terminal(self) -> bool:
        """Whether the mission is over (the vehicle at rest, neutral setpoints)."""
        return self in (MissionPhase.CAUGHT, MissionPhase.ABORTED)


TRANSITIONS: dict[MissionPhase, tuple[MissionPhase, ...]] = {
    MissionPhase.WAITING: (MissionPhase.TRACKING, MissionPhase.STOPPING),
    MissionPhase.TRACKING: (MissionPhase.PASSING, MissionPhase.STOPPING),
    MissionPhase.PASSING: (MissionPhase.STOPPING,),
    MissionPhase.STOPPING: (MissionPhase.CAUGHT, MissionPhase.ABORTED),
    MissionPhase.CAUGHT: (),
    MissionPhase.ABORTED: (),
}
"""The only phase changes the mission makes (checked on every change)."""


@dataclass(frozen=True)
class MissionParams:
    """The ``[mission]`` table."""

    rate: float = 50.0
    """Control rate [Hz]: one plan and one setpoint per step."""
    start_thrust: float = 4.0
    """Thrust [N] a plan from (near) rest starts with (above feasibility.f_min): the first
    setpoint of the plan applies it, so the plan starts where the vehicle will be. No thrust
    is applied before a plan exists. It sets how fast the plan's thrust may grow at first: the
    body-rate bound ‖Ḟ‖ ≤ ω_max ‖F‖ counts a growing thrust as rotation, so from 1 N almost no
    plan from rest passes (a min-jerk start needs ‖Ḟ(0)‖ ≈ 10–15 N/s)."""
    first_plan_timeout: float = 8.0
    """Abort when no plan was found this long [s] after the ring was confirmed."""
    max_no_plan_time: float = 3.0
    """Abort after this long [s] without a fresh feasible plan (braked to rest, turned towards
    the ring meanwhile)."""
    max_hold_time: float = 0.4
    """Fly the last plan on (closed loop) for at most this long [s] without a fresh one."""
    timeout: float = 60.0
    """Abort the mission after this long [s] from its start."""
    deadline_slip: float = 0.2
    """Largest postponement [s] of the committed arrival in one step."""
    max_total_slip: float = 2.0
    """Largest postponement [s] of the committed arrival in all."""
    catch_sigma: float = 2.0
    """Standard deviations of the ring estimate kept as margin in the catch test [-] (at 1σ
    the campaign saw the companion claim catches the simulator did not: 4 of 400 runs)."""
    max_approach_angle: float = math.radians(45.0)
    """Largest angle [rad] between the tip's velocity relative to the ring and its normal."""
    pass_clearance: float = 0.05
    """How far [m] past the ring plane the tail must be before the brake starts (carry-through)."""
    pass_timeout: float = 3.0
    """Longest PASSING phase [s] (then the brake starts anyway)."""
    min_pass_speed: float = 0.2
    """Speed relative to the ring [m/s] kept at least while carrying the hull through."""
    planning_budget: float = 0.010
    """Wall time [s] the planner may take in one step, all its calls together (0: no limit).
    Past it the planner returns the best proven-feasible candidate found so far, so a step
    never overruns its period because of planning; the lock-step simulation turns it off to
    stay deterministic."""
    terminal_distance: float = 0.6
    """Within this distance [m] in front of the ring plane, with the nose near the ring's axis
    (``terminal_radius``), the mission stops re-planning and steers the hull along the ring's
    axis at the pass speed (terminal guidance), where the last plan ended."""

    terminal_radius: float = 0.2
    """… and the nose within this distance [m] of the ring's axis."""
    terminal_acceleration: float = 1.5
    """Largest lateral acceleration [m/s²] of the terminal guidance."""
    terminal_freeze: float = 0.3
    """No lateral correction in the last this long [s] before the ring plane (it would turn
    the hull, and the nose's velocity with it, just as it crosses)."""
    terminal_tilt: float = math.radians(25.0)
    """Largest angle [rad] between the hull and the ring normal under terminal guidance: the
    hull points along the guidance force only within this cone around the normal (the
    sampler's cap of approach directions); thrust is the force along the hull, so a force
    that would slow the vehicle reverses the rotors instead of turning the hull away."""

    def __post_init__(self) -> None:
        require_positive("mission.rate", self.rate)
        require_nonnegative("mission.terminal_radius", self.terminal_radius)
        require_positive("mission.terminal_acceleration", self.terminal_acceleration)
        require_nonnegative("mission.terminal_freeze", self.terminal_freeze)
        require_range("mission.terminal_tilt", self.terminal_tilt, 0.0, math.pi / 2)
        require_nonnegative("mission.start_thrust", self.start_thrust)
        require_positive("mission.first_plan_timeout", self.first_plan_timeout)
        require_positive("mission.max_no_plan_time", self.max_no_plan_time)
        require_nonnegative("mission.max_hold_time", self.max_hold_time)
        require_positive("mission.timeout", self.timeout)
        require_nonnegative("mission.deadline_slip", self.deadline_slip)
        require_nonnegative("mission.max_total_slip", self.max_total_slip)
        require_nonnegative("mission.catch_sigma", self.catch_sigma)
        require_positive("mission.max_approach_angle", self.max_approach_angle)
        require_nonnegative("mission.pass_clearance", self.pass_clearance)
        require_positive("mission.pass_timeout", self.pass_timeout)
        require_nonnegative("mission.min_pass_speed", self.min_pass_speed)
        require_nonnegative("mission.terminal_distance", self.terminal_distance)
        require_nonnegative("mission.planning_budget", self.planning_budget)

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any], where: str = "mission") -> MissionParams:
        """Build from a TOML table."""
        return section_from_mapping(cls, mapping, where)
