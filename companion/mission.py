"""The ring-catching mission, one control step at a time (pure logic, no I/O).

Each call of :meth:`RingCatchingMission.step` takes the time and PX4's vehicle estimate and
returns the setpoint to send plus a log record. Phases (docs/design.md §10):

* ``WAITING`` — no confirmed ring track: neutral setpoint (no thrust, hold attitude).
* ``TRACKING`` — re-plan every step from the measured state (implicit feedback, thesis 3.6)
  towards the ring *predicted* at each horizon. Only horizons whose predicted centre lies
  inside the tank are offered (an extrapolated ring never leaves it). The start acceleration is
  the one the applied thrust gives (docs/design.md §7). Once a plan is chosen its arrival time
  is a deadline later steps may only bring forward; when nothing meets it the deadline may slip by
  at most ``deadline_slip`` per step and ``max_total_slip`` in all, and the committed end state
  (moved with the ring's prediction) is offered again every step, so the choice stays
  continuous. Without a feasible plan the last plan is flown on — closed loop, with the
  controller's tracking feedback — for at most ``max_hold_time``; then the vehicle idles
  (``idle_thrust`` along its attitude); after ``max_no_plan_time`` without a plan it aborts.
* ``PASSING`` — the nose crossed the predicted ring plane inside the opening (the catch test
  below): the vehicle carries its hull through the ring at the crossing's speed relative to the
  ring, steered onto the ring's axis (the rim is an obstacle for the hull once the tip is
  inside), until the tail is ``pass_clearance`` past the plane.
* ``CAUGHT`` — the hull is through: thrust cut, attitude held; the vehicle coasts to rest on
  the water's damping (the planner's stop check proved that stop inside the walls).
* ``ABORTED`` — no plan for too long, a missed pass, or the mission timeout: neutral, done.

**Catch test** (the simulator's, seen through the estimate; docs/design.md §13): the nose tip
crosses the estimated ring plane in the direction of the normal, inside the opening with a
margin of ``catch_sigma`` standard deviations of the estimate in the ring plane
(ρ + k σ < inner radius), and the tip's velocity relative to the ring is within
``max_approach_angle`` of the normal. (The hull's own clearance of the rim is the sampler's
business: it aims the tip at a disc of radius inner − hull_radius − catch_margin.)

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
from companion.planning.goal_sampler import GoalSet
from companion.planning.planner import Plan, Planner, PlanStatus, StartState
from companion.planning.primitive import Primitive

FloatArray = NDArray[np.float64]

_GOLDEN = math.pi * (3.0 - math.sqrt(5.0))


@dataclass(frozen=True)
class MissionParams:
    """The ``[mission]`` table."""

    rate: float = 50.0
    """Control rate [Hz]: one plan and one setpoint per step."""
    idle_thrust: float = 2.0
    """Forward thrust [N] while tracking without any plan (must exceed feasibility.f_min)."""
    creep_thrust: float = 1.0
    """Forward thrust [N] before the first plan (must exceed feasibility.f_min, so that a plan
    can start from it; ≈ 0.1 m/s)."""
    first_plan_timeout: float = 6.0
    """Abort when no plan was found this long [s] after the ring was confirmed."""
    max_no_plan_time: float = 1.5
    """Abort after this long [s] without a fresh feasible plan."""
    max_hold_time: float = 0.4
    """Fly the last plan on (closed loop) for at most this long [s] without a fresh one."""
    timeout: float = 60.0
    """Abort the mission after this long [s] from its start."""
    deadline_slip: float = 0.2
    """Largest postponement [s] of the committed arrival in one step."""
    max_total_slip: float = 2.0
    """Largest postponement [s] of the committed arrival in all."""
    catch_sigma: float = 1.0
    """Standard deviations of the ring estimate kept as margin in the catch test [-]."""
    max_approach_angle: float = math.radians(45.0)
    """Largest angle [rad] between the tip's velocity relative to the ring and its normal."""
    pass_clearance: float = 0.05
    """How far [m] past the ring plane the tail must be before the thrust is cut."""
    pass_timeout: float = 3.0
    """Longest PASSING phase [s] (then the thrust is cut anyway)."""
    min_pass_speed: float = 0.2
    """Speed relative to the ring [m/s] kept at least while carrying the hull through."""
    planning_budget: float = 0.010
    """Wall time [s] the planner may take in one step, all its calls together (0: no limit).
    Past it the planner returns the best proven-feasible candidate found so far, so a step
    never overruns its period because of planning; the lock-step simulation turns it off to
    stay deterministic."""
    terminal_distance: float = 0.6
    """Within this distance [m] in front of the ring plane (and half of it beyond the outer
    radius off the axis) the mission stops re-planning and steers the hull onto the ring's
    axis at the pass speed (terminal guidance)."""

    def __post_init__(self) -> None:
        require_positive("mission.rate", self.rate)
        require_nonnegative("mission.idle_thrust", self.idle_thrust)
        require_nonnegative("mission.creep_thrust", self.creep_thrust)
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


class MissionPhase(enum.Enum):
    """Where the mission is."""

    WAITING = "waiting"
    TRACKING = "tracking"
    PASSING = "passing"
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


def plan_ok(plan: Plan | None) -> bool:
    """Whether ``plan`` is a plan to fly."""
    return plan is not None and plan.status is PlanStatus.OK and plan.primitive is not None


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
        self._slip = 0.0
        self._committed: GoalSet | None = None
        self._committed_ring: FloatArray | None = None  # (2, 3) ring centre, velocity then
        self._pass_start: float | None = None
        self._pass_speed = 0.0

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
            if self.phase is MissionPhase.PASSING:
                command = self._pass(now, vehicle, q, record)
            elif track is not TrackState.CONFIRMED:
                if self.phase is MissionPhase.TRACKING:
                    # the ring was seen before: keep following the last plan while it lasts
                    command = self._fallback(now, vehicle, q, record)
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
        side, radial = self._nose_offset(vehicle, q, centre, normal)
        crossing = self._crossing(vehicle, side, radial, normal, ring_now)
        if crossing is not None:
            ok, why = crossing
            if not ok:
                return self._finish(MissionPhase.ABORTED, f"missed the ring: {why}", q), None
            self.catch_time = now
            self.phase = MissionPhase.PASSING
            self._pass_start = now
            rel = np.asarray(vehicle.velocity) - ring_now.velocities[0]
            self._pass_speed = max(
                float(rel @ normal), self._pass_speed, self.params.min_pass_speed
            )
            self.reason = "nose passed through the ring"
            return self._pass(now, vehicle, q, record), None
        if self._last_plan is not None and self._in_terminal_zone(side, radial):
            if self._pass_start is None:
                rel = np.asarray(vehicle.velocity) - ring_now.velocities[0]
                self._pass_speed = max(float(rel @ normal), self.params.min_pass_speed)
                self._pass_start = now
            record["source"] = "terminal"
            return self._steer_through(vehicle, q, centre, normal, ring_now.velocities[0]), None
        start = StartState(
            position=np.asarray(vehicle.position, dtype=np.float64),
            velocity=np.asarray(vehicle.velocity, dtype=np.float64),
            acceleration=start_acceleration(
                vehicle.velocity, q, self._applied_thrust, self.controller.vehicle
            ),
        )
        plan = None
        attempts = 0
        budget = self.params.planning_budget
        deadline = self.planner.clock() + budget if budget > 0 else None
        for attempt in ("deadline", "slip", "afresh"):
            if attempt != "deadline" and (self._deadline is None or plan_ok(plan)):
                break
            if attempt == "slip":
                # the vehicle lags its committed arrival (model mismatch): let it slip, a little
                slip = min(self.params.deadline_slip, self.params.max_total_slip - self._slip)
                if slip <= 0.0:
                    continue
                horizons = self._step_horizons(now, slip)
                record["deadline_relaxed"] = True
            else:
                if attempt == "afresh":
                    self._release_commitment()  # nothing near the old arrival: start afresh
                    record["commitment_released"] = True
                horizons = self._step_horizons(now, 0.0)
            if horizons is None:
                continue
            elapsed = 0.0 if plan is None else plan.calculation_duration
            plan = self._plan(start, now, horizons, deadline)
            plan = dataclasses.replace(
                plan, calculation_duration=plan.calculation_duration + elapsed
            )
            attempts += 1
        record["planner_calls"] = attempts
        if plan is not None:
            record["plan"] = {
                "status": plan.status.name,
                "candidates": plan.candidates,
                "evaluated": plan.evaluated,
                "budget_exhausted": plan.budget_exhausted,
                "feasible": plan.feasible,
                "counts": plan.counts,
                "cost": plan.cost,
                "horizon": plan.horizon,
                "tip": plan.tip,
                "direction": plan.direction,
                "min_clearance": plan.min_clearance,
                "calculation_duration": plan.calculation_duration,
            }
        if plan is not None and plan.status is PlanStatus.OK and plan.primitive is not None:
            arrival = now + plan.horizon
            if self._deadline is not None and arrival > self._deadline:
                self._slip += arrival - self._deadline
            self._deadline = arrival
            self._commit(now, plan)
            record["source"] = "plan"
            command = self.controller.command(
                plan.primitive, q, position=vehicle.position, velocity=vehicle.velocity
            )
            return command, plan
        return self._fallback(now, vehicle, q, record), plan

    def _commit(self, now: float, plan: Plan) -> None:
        """Remember the chosen plan and its end state, to offer it again next step."""
        assert plan.primitive is not None
        self._last_plan = plan.primitive
        self._last_plan_time = now
        self._last_ok_time = now
        if self._deadline is None:
            return
        self._committed = self.planner.last_goals
        ring = self.estimator.predict(np.array([self._deadline]))
        self._committed_ring = np.stack([ring.positions[0], ring.velocities[0]])

    def _release_commitment(self) -> None:
        self._deadline = None
        self._slip = 0.0
        self._committed = None
        self._committed_ring = None

    def _committed_goal(self, now: float) -> GoalSet | None:
        """The committed end state, moved with the ring's new prediction for the same arrival."""
        if self._committed is None or self._deadline is None or self._committed_ring is None:
            return None
        remaining = self._deadline - now
        if remaining < 1.0 / self.params.rate:
            return None
        ring = self.estimator.predict(np.array([self._deadline]))
        shift = ring.positions[0] - self._committed_ring[0]
        dv = ring.velocities[0] - self._committed_ring[1]
        g = self._committed
        m, d = self.planner.vehicle.planning_mass, self.planner.vehicle.planning_damping
        return dataclasses.replace(
            g,
            position=g.position + shift,
            velocity=g.velocity + dv,
            acceleration=g.acceleration - d * dv / m,  # keeps F = m̃ a + d v at the end
            tip=g.tip + shift,
            duration=np.array([remaining]),
        )

    def _plan(
        self, start: StartState, now: float, horizons: FloatArray, deadline: float | None
    ) -> Plan:
        """One planner call towards the ring predicted at now + horizons."""
        assert self.start_time is not None
        positions, normals, velocities = self._shrunk_prediction(now, horizons)
        return self.planner.plan(
            start,
            positions,
            normals,
            horizons,
            rotation=(self.steps * _GOLDEN) % (2 * math.pi),
            environment_time=now - self.start_time,
            ring_velocities=velocities,
            extra_goals=self._committed_goal(now),
            deadline=deadline,
        )

    def _shrunk_prediction(
        self, now: float, horizons: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Ring centres, normals, velocities (K, 3) at now + horizons, the motion since now
        shrunk by how well the ring's velocity is known.

        The filter's velocity is noisy (σ_v ≈ 0.1 m/s after a second); extrapolated over a few
        seconds a static ring's noise becomes 0.2–0.3 m of invented motion that the cheapest
        candidate then exploits. The extrapolation is kept only where the ring's speed is
        significant, ‖v‖² > σ_v² (σ_v² from the growth of the prediction covariance); a ring
        whose motion is within its noise is predicted where it is now.
        """
        prediction = self.estimator.predict(np.concatenate([[now], now + horizons]))
        p0, c0 = prediction.positions[0], prediction.covariances[0]
        v = prediction.velocities[1:]  # (K, 3)
        T = np.maximum(horizons, 1e-3)
        growth = np.trace(prediction.covariances[1:], axis1=1, axis2=2) - np.trace(c0)
        var_v = np.maximum(growth, 0.0) / T**2  # (K,) ≈ trace of the velocity covariance
        speed2 = np.einsum("ki,ki->k", v, v)
        w = (speed2 > var_v).astype(np.float64)  # motion only where it is significant
        positions = p0 + w[:, None] * (prediction.positions[1:] - p0)
        return positions, prediction.normals[1:], w[:, None] * v

    def _step_horizons(self, now: float, slip: float) -> FloatArray | None:
        """This step's horizons [s]: the grid, capped by the committed arrival (+ ``slip``),
        limited to plausible predictions (inside the tank, uncertainty within the limit).

        Once a plan was chosen, the arrival never recedes by more than the allowed slip
        (otherwise the cheapest candidate drifts to the longest horizon and the goal keeps
        moving away). None when no useful horizon is left.
        """
        sampling = self.planner.sampling
        upper = sampling.horizon_max
        if self._deadline is not None:
            upper = min(upper, self._deadline - now + slip)
        if upper < 1.0 / self.params.rate:
            return None
        lower = min(sampling.horizon_min, upper)
        horizons = np.linspace(lower, upper, sampling.horizon_count)
        prediction = self.estimator.predict(now + horizons)
        tank = self.planner.environment.tank
        room = self.planner.ring.outer_radius
        inside = np.all(
            (prediction.positions > np.asarray(tank.lower) + room)
            & (prediction.positions < np.asarray(tank.upper) - room),
            axis=1,
        )
        if not inside.any():
            return None
        return horizons[inside]

    def _fallback(
        self, now: float, vehicle: VehicleSnapshot, q: FloatArray, record: dict[str, Any]
    ) -> AttitudeThrustCommand:
        """No fresh plan: fly the last one on (closed loop, briefly), else idle, else abort.

        Before the first plan the vehicle creeps (``creep_thrust``) and waits up to
        ``first_plan_timeout`` for the ring to come within reach (a fast ring in a far corner
        comes back); after a plan the stricter ``max_no_plan_time`` applies.
        """
        since = now - (self._last_ok_time if self._last_ok_time is not None else now)
        if self._last_plan is None:
            if since > self.params.first_plan_timeout:
                return self._finish(
                    MissionPhase.ABORTED, f"no feasible plan for {since:.2f} s (none yet)", q
                )
            record["source"] = "creep"
            return self.controller.thrust_setpoint(self.params.creep_thrust, q)
        if since > self.params.max_no_plan_time:
            return self._finish(MissionPhase.ABORTED, f"no feasible plan for {since:.2f} s", q)
        if self._last_plan is not None:
            age = now - self._last_plan_time
            if age <= self.params.max_hold_time and age < float(self._last_plan.duration[0]):
                record["source"] = "previous_plan"
                return self.controller.command(
                    self._last_plan,
                    q,
                    at=age,
                    position=vehicle.position,
                    velocity=vehicle.velocity,
                )
        record["source"] = "idle"
        return self.controller.thrust_setpoint(self.params.idle_thrust, q)

    def _nose_offset(
        self, vehicle: VehicleSnapshot, q: FloatArray, centre: FloatArray, normal: FloatArray
    ) -> tuple[float, float]:
        """(side, radial) [m] of the nose tip against the ring: its signed distance along the
        normal (< 0 in front) and its distance from the ring's axis."""
        x_body = to_rotation_matrix(q)[:, 0]
        offset = np.asarray(vehicle.position) + self.controller.vehicle.tip_length * x_body - centre
        side = float(offset @ normal)
        return side, float(np.linalg.norm(offset - side * normal))

    def _crossing(
        self,
        vehicle: VehicleSnapshot,
        side: float,
        radial: float,
        normal: FloatArray,
        ring: Any,
    ) -> tuple[bool, str] | None:
        """None unless the nose (at ``side``, ``radial`` of :meth:`_nose_offset`) crossed the
        estimated ring plane since the last step; then (whether the pass counts as a catch,
        why not)."""
        previous, self._previous_side = self._previous_side, side
        if previous is None or not (previous < 0.0 <= side):
            return None
        cov = np.asarray(ring.covariances[0])
        sigma = math.sqrt(max(float(np.trace(cov) - normal @ cov @ normal), 0.0))
        reach = radial + self.params.catch_sigma * sigma
        if reach >= self.planner.ring.inner_radius:
            inner = self.planner.ring.inner_radius
            return False, f"nose {reach:.3f} m from the centre (opening {inner} m)"
        rel = np.asarray(vehicle.velocity) - np.asarray(ring.velocities[0])
        speed = float(np.linalg.norm(rel))
        along = float(rel @ normal)
        if along <= 0.0 or speed == 0.0:
            return False, "not moving through the ring"
        angle = math.acos(min(1.0, along / speed))
        if angle > self.params.max_approach_angle:
            return False, f"approach angle {math.degrees(angle):.0f}°"
        return True, ""

    def _pass(
        self, now: float, vehicle: VehicleSnapshot, q: FloatArray, record: dict[str, Any]
    ) -> AttitudeThrustCommand:
        """Carry the hull through the ring; cut the thrust once the tail is clear."""
        ring = self.estimator.predict(np.array([now]))
        centre, normal, ring_v = ring.positions[0], ring.normals[0], ring.velocities[0]
        record["ring_position"] = centre
        record["ring_normal"] = normal
        v_params = self.controller.vehicle
        x_body = to_rotation_matrix(q)[:, 0]
        tail = np.asarray(vehicle.position) - (v_params.length - v_params.tip_length) * x_body
        assert self._pass_start is not None
        if (
            float((tail - centre) @ normal) > self.params.pass_clearance
            or now - self._pass_start > self.params.pass_timeout
        ):
            return self._finish(MissionPhase.CAUGHT, "nose passed through the ring", q)
        record["source"] = "passing"
        return self._steer_through(vehicle, q, centre, normal, ring_v)

    def _in_terminal_zone(self, side: float, radial: float) -> bool:
        """Whether the nose (:meth:`_nose_offset`) is in front of the ring plane, near its axis
        (terminal guidance)."""
        reach = self.planner.ring.outer_radius + self.params.terminal_distance / 2.0
        return -self.params.terminal_distance <= side < 0.0 and radial < reach

    def _steer_through(
        self,
        vehicle: VehicleSnapshot,
        q: FloatArray,
        centre: FloatArray,
        normal: FloatArray,
        ring_velocity: FloatArray,
    ) -> AttitudeThrustCommand:
        """Fly along the ring's axis at the pass speed relative to the ring, the CoG steered
        onto the axis: F = d v_des + f_b + feedback (the hull follows the nose through)."""
        v_params = self.controller.vehicle
        v_des = ring_velocity + self._pass_speed * normal
        to_axis = centre - np.asarray(vehicle.position)
        lateral = to_axis - float(to_axis @ normal) * normal
        force = (
            v_params.planning_damping * v_des
            + np.asarray(v_params.planning_force_offset)
            + self.controller.correction(lateral, v_des - np.asarray(vehicle.velocity))
        )
        return self.controller.force_setpoint(force, q)

    def _finish(self, phase: MissionPhase, reason: str, q: FloatArray) -> AttitudeThrustCommand:
        self.phase = phase
        self.reason = reason
        return self.controller.neutral(q)
