"""The ring-catching mission, one control step at a time (pure logic, no I/O).

Each call of :meth:`RingCatchingMission.step` takes the time and PX4's vehicle estimate and
returns the setpoint to send plus a log record. Phases:

* ``WAITING`` — no confirmed ring track: neutral setpoint (no thrust, hold attitude).
* ``TRACKING`` — re-plan every step from the measured state (implicit feedback, thesis 3.6).
  The start acceleration is the one the applied thrust gives (docs/design.md §7). Once a plan is
  chosen its arrival time is a deadline later steps may only bring forward. When a step finds
  no feasible candidate, the remainder of the last feasible plan is followed; without one the
  vehicle holds its attitude with ``idle_thrust`` (which also gives the next plan a
  well-defined thrust direction at t = 0). After ``max_no_plan_time`` without any plan the
  mission aborts.
* ``CAUGHT`` — the nose crossed the predicted ring plane inside the inner radius while moving
  forward: neutral setpoint, done.
* ``ABORTED`` — no plan for too long, or the mission timeout: neutral setpoint, done.

Units SI, world NED, body FRD, quaternions (w, x, y, z).
"""

from __future__ import annotations

import dataclasses
import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.control.controller import (
    AttitudeThrustCommand,
    TrajectoryController,
    start_acceleration,
)
from companion.estimation.ring_estimator import RingEstimator, TrackState
from companion.model.rotations import to_rotation_matrix
from companion.params import require_nonnegative, require_positive, section_from_mapping
from companion.planning.planner import Plan, Planner, PlanStatus, StartState
from companion.planning.primitive import Primitive

FloatArray = NDArray[np.float64]

_GOLDEN = math.pi * (3.0 - math.sqrt(5.0))


@dataclass(frozen=True)
class MissionParams:
    """The ``[mission]`` table."""

    rate: float = 50.0
    """Control rate [Hz]: one plan and one setpoint per step."""
    idle_thrust: float = 1.0
    """Forward thrust [N] while tracking without any plan (must exceed feasibility.f_min)."""
    max_no_plan_time: float = 1.5
    """Abort after this long [s] without a feasible plan to follow."""
    timeout: float = 60.0
    """Abort the mission after this long [s] from its start."""

    def __post_init__(self) -> None:
        require_positive("mission.rate", self.rate)
        require_nonnegative("mission.idle_thrust", self.idle_thrust)
        require_positive("mission.max_no_plan_time", self.max_no_plan_time)
        require_positive("mission.timeout", self.timeout)

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any], where: str = "mission") -> MissionParams:
        """Build from a TOML table."""
        return section_from_mapping(cls, mapping, where)


class MissionPhase(enum.Enum):
    """Where the mission is."""

    WAITING = "waiting"
    TRACKING = "tracking"
    CAUGHT = "caught"
    ABORTED = "aborted"

    @property
    def terminal(self) -> bool:
        """Whether the mission is over."""
        return self in (MissionPhase.CAUGHT, MissionPhase.ABORTED)


@dataclass(frozen=True)
class VehicleSnapshot:
    """The vehicle as the mission sees it (world NED, body FRD, SI)."""

    position: FloatArray  # (3,) [m]
    velocity: FloatArray  # (3,) [m/s]
    quaternion: FloatArray  # (4,) body → world
    angular_velocity: FloatArray  # (3,) [rad/s] body

    @classmethod
    def of(cls, state: Any) -> VehicleSnapshot:
        """From anything with these four attributes (PX4's estimate, the simulator's state)."""
        return cls(
            position=np.asarray(state.position, dtype=np.float64),
            velocity=np.asarray(state.velocity, dtype=np.float64),
            quaternion=np.asarray(state.quaternion, dtype=np.float64),
            angular_velocity=np.asarray(state.angular_velocity, dtype=np.float64),
        )


@dataclass(frozen=True)
class StepResult:
    """What one control step decided."""

    command: AttitudeThrustCommand
    phase: MissionPhase
    plan: Plan | None
    record: dict[str, Any]


class RingCatchingMission:
    """State of one ring-catching run; call :meth:`step` at the control rate."""

    def __init__(
        self,
        planner: Planner,
        controller: TrajectoryController,
        estimator: RingEstimator,
        params: MissionParams | None = None,
    ) -> None:
        self.planner = planner
        self.controller = controller
        self.estimator = estimator
        self.params = params or MissionParams()
        self.phase = MissionPhase.WAITING
        self.reason = ""
        self.steps = 0
        self.start_time: float | None = None
        self.catch_time: float | None = None
        self._applied_thrust = 0.0
        self._last_plan: Primitive | None = None
        self._last_plan_time = -math.inf
        self._last_ok_time: float | None = None
        self._previous_side: float | None = None
        self._deadline: float | None = None

    # ------------------------------------------------------------------------------------
    def step(self, now: float, vehicle: VehicleSnapshot) -> StepResult:
        """Decide the setpoint for time ``now`` [s] (the detections' clock)."""
        if self.start_time is None:
            self.start_time = now
        self.steps += 1
        q = np.asarray(vehicle.quaternion, dtype=np.float64)
        record: dict[str, Any] = {
            "step": self.steps,
            "time": now,
            "position": vehicle.position,
            "velocity": vehicle.velocity,
            "quaternion": q,
            "angular_velocity": vehicle.angular_velocity,
        }
        plan: Plan | None = None
        if self.phase.terminal:
            command = self.controller.neutral(q)
        elif now - self.start_time > self.params.timeout:
            command = self._finish(MissionPhase.ABORTED, "mission timeout", q)
        else:
            track = self.estimator.state(now)
            record["track"] = track.name
            if track is not TrackState.CONFIRMED:
                if self.phase is MissionPhase.TRACKING:
                    # the ring was seen before: keep following the last plan while it lasts
                    command = self._fallback(now, q, record)
                else:
                    command = self.controller.neutral(q)
            else:
                self.phase = MissionPhase.TRACKING
                if self._last_ok_time is None:
                    self._last_ok_time = now
                command, plan = self._track(now, vehicle, q, record)
        self._applied_thrust = command.thrust
        record.update(
            phase=self.phase.name,
            reason=self.reason,
            command_quaternion=command.quaternion,
            command_thrust=command.thrust,
            command_thrust_normalised=command.thrust_command,
            command_body_rates=command.body_rates,
            command_saturated=command.saturated,
        )
        return StepResult(command=command, phase=self.phase, plan=plan, record=record)

    # ------------------------------------------------------------------------------------
    def _track(
        self, now: float, vehicle: VehicleSnapshot, q: FloatArray, record: dict[str, Any]
    ) -> tuple[AttitudeThrustCommand, Plan | None]:
        ring_now = self.estimator.predict(np.array([now]))
        centre, normal = ring_now.positions[0], ring_now.normals[0]
        record["ring_position"] = centre
        record["ring_normal"] = normal
        if self._caught(vehicle, q, centre, normal):
            self.catch_time = now
            return self._finish(MissionPhase.CAUGHT, "nose passed through the ring", q), None
        start = StartState(
            position=np.asarray(vehicle.position, dtype=np.float64),
            velocity=np.asarray(vehicle.velocity, dtype=np.float64),
            acceleration=start_acceleration(
                vehicle.velocity, q, self._applied_thrust, self.controller.vehicle
            ),
        )
        horizons = self._step_horizons(now)
        plan = None if horizons is None else self._plan(start, now, horizons)
        if (plan is None or plan.status is not PlanStatus.OK) and self._deadline is not None:
            # the vehicle lags its committed arrival (model mismatch): let the arrival slip
            elapsed = 0.0 if plan is None else plan.calculation_duration
            plan = self._plan(start, now, self.planner.sampling.horizons())
            plan = dataclasses.replace(
                plan, calculation_duration=plan.calculation_duration + elapsed
            )
            record["deadline_relaxed"] = True
        assert plan is not None
        record["plan"] = {
            "status": plan.status.name,
            "candidates": plan.candidates,
            "feasible": plan.feasible,
            "counts": plan.counts,
            "cost": plan.cost,
            "horizon": plan.horizon,
            "tip": plan.tip,
            "direction": plan.direction,
            "min_clearance": plan.min_clearance,
            "calculation_duration": plan.calculation_duration,
        }
        if plan.status is PlanStatus.OK and plan.primitive is not None:
            self._last_plan = plan.primitive
            self._last_plan_time = now
            self._last_ok_time = now
            self._deadline = now + plan.horizon
            record["source"] = "plan"
            return self.controller.command(plan.primitive, q), plan
        return self._fallback(now, q, record), plan

    def _plan(self, start: StartState, now: float, horizons: FloatArray) -> Plan:
        """One planner call towards the ring predicted at now + horizons."""
        assert self.start_time is not None
        prediction = self.estimator.predict(now + horizons)
        return self.planner.plan(
            start,
            prediction.positions,
            prediction.normals,
            horizons,
            rotation=(self.steps * _GOLDEN) % (2 * math.pi),
            environment_time=now - self.start_time,
        )

    def _step_horizons(self, now: float) -> FloatArray | None:
        """This step's horizons [s]: the sampling grid, capped by the committed arrival time.

        Once a plan was chosen, the arrival never recedes: later steps may arrive earlier, not
        later (otherwise the cheapest candidate is always the longest horizon and the goal
        keeps moving away, since the min-jerk cost falls with T). None when the committed
        arrival is closer than the shortest useful horizon (one control step). When nothing
        meets the deadline (the vehicle lags the plan) the step re-plans with the full grid.
        """
        sampling = self.planner.sampling
        upper = sampling.horizon_max
        if self._deadline is not None:
            upper = min(upper, self._deadline - now)
        if upper < 1.0 / self.params.rate:
            return None
        lower = min(sampling.horizon_min, upper)
        return np.linspace(lower, upper, sampling.horizon_count)

    def _fallback(self, now: float, q: FloatArray, record: dict[str, Any]) -> AttitudeThrustCommand:
        """No fresh plan: follow the rest of the last one, else idle, else abort."""
        if self._last_plan is not None:
            age = now - self._last_plan_time
            if age < float(self._last_plan.duration[0]):
                record["source"] = "previous_plan"
                return self.controller.command(self._last_plan, q, at=age)
        since = now - (self._last_ok_time if self._last_ok_time is not None else now)
        if since > self.params.max_no_plan_time:
            return self._finish(MissionPhase.ABORTED, f"no feasible plan for {since:.2f} s", q)
        record["source"] = "idle"
        return self.controller.thrust_setpoint(self.params.idle_thrust, q)

    def _caught(
        self, vehicle: VehicleSnapshot, q: FloatArray, centre: FloatArray, normal: FloatArray
    ) -> bool:
        """Whether the nose crossed the ring plane inside the inner radius since the last step."""
        x_body = to_rotation_matrix(q)[:, 0]
        tip = np.asarray(vehicle.position) + self.controller.vehicle.tip_length * x_body
        offset = tip - centre
        side = float(offset @ normal)
        previous, self._previous_side = self._previous_side, side
        if previous is None or previous == 0.0 or np.sign(previous) == np.sign(side):
            return False
        radial = float(np.linalg.norm(offset - side * normal))
        moving_forward = float(np.asarray(vehicle.velocity) @ x_body) > 0.0
        return radial < self.planner.ring.inner_radius and moving_forward

    def _finish(self, phase: MissionPhase, reason: str, q: FloatArray) -> AttitudeThrustCommand:
        self.phase = phase
        self.reason = reason
        return self.controller.neutral(q)
