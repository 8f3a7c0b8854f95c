"""The ring-catching mission: :class:`RingCatchingMission`, one method a phase.

Each call of :meth:`RingCatchingMission.step` takes the time and PX4's vehicle estimate and
returns the setpoint to send plus a log record; the phase decides which method makes the
setpoint (:data:`~companion.mission.phases.TRANSITIONS`, diagram in docs/design.md §10):

* ``WAITING`` (:meth:`_wait`) — neutral setpoint (no thrust, hold attitude).
* ``TRACKING`` (:meth:`_track`) — re-plan every step from the measured state (implicit
  feedback, thesis 3.6) towards the ring *predicted* at each horizon. Only horizons whose
  predicted centre lies inside the tank are offered. The start acceleration is the one the
  applied thrust gives (docs/design.md §7), at least ``start_thrust`` along the body axis (a plan
  from rest applies it with its first setpoint). Once a plan is chosen its arrival is a deadline
  later steps may only bring forward (slipping by at most ``deadline_slip`` a step and
  ``max_total_slip`` in all); the committed end state (moved with the ring's prediction) is
  offered again every step, so the choice stays continuous. Close in front of the ring
  (``terminal_distance``, the nose within ``terminal_radius`` of the axis, the opening's
  radius: where the last plan ended) the mission stops re-planning and steers the nose into
  the opening (terminal guidance, :meth:`_terminal_guidance`).
  **Without a feasible plan** (:meth:`_without_plan`) the last plan is flown on — closed loop —
  for at most ``max_hold_time``; then the vehicle brakes to rest and turns in place towards the
  ring with zero collective thrust: it never thrusts along a path no check has proven clear.
  After ``max_no_plan_time`` without a plan (``first_plan_timeout`` before the first) it aborts.
* ``PASSING`` (:meth:`_pass`) — the nose crossed the ring plane inside the opening (the catch,
  :mod:`companion.mission.catch_test`; claimed only if it holds with the test's margins, see
  :meth:`_crossed`) and the straight path of the hull's carry-through and its stop is clear of
  walls and obstacles (:meth:`~companion.planning.planner.Planner.path_clear`): the hull is
  carried through on the ring's axis until the tail is ``pass_clearance`` past the plane.
  Without that room the nose goes on into the ring until it is surely through (or the brake
  must begin), then the vehicle brakes with its nose in the ring (:meth:`_nose_into_ring`).
* ``STOPPING`` (:meth:`_stop`) — after a catch or an abort: brake to rest with reverse thrust
  (:mod:`companion.planning.braking`), then ``CAUGHT`` or ``ABORTED`` with neutral setpoints.

Units SI, world NED, body FRD, quaternions (w, x, y, z).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.control.controller import (
    AttitudeThrustCommand,
    TrajectoryController,
    direction_within_cone,
    start_acceleration,
)
from companion.estimation.ring_estimator import NoTrackError, RingEstimator, TrackState
from companion.mission.catch_test import (
    NoseOffset,
    RingUncertainty,
    crossing_depth,
    crossing_verdict,
    nose_offset,
)
from companion.mission.phases import TRANSITIONS, MissionParams, MissionPhase
from companion.model.rotations import from_axis_angle, multiply, to_rotation_matrix
from companion.planning.goal_sampler import GoalSet
from companion.planning.planner import Plan, Planner, PlanStatus, StartState
from companion.planning.primitive import Primitive
from companion.planning.two_segment import Detour
from companion.planning.via_sampler import SIDE_NAMES

FloatArray = NDArray[np.float64]

_GOLDEN = math.pi * (3.0 - math.sqrt(5.0))


@dataclass(frozen=True)
class VehicleSnapshot:
    """The vehicle as the mission sees it (world NED, body FRD, SI)."""

    position: FloatArray  # (3,) [m]
    velocity: FloatArray  # (3,) [m/s]
    quaternion: FloatArray  # (4,) body → world
    angular_velocity: FloatArray  # (3,) [rad/s] body

    def ahead(self, dt: float) -> VehicleSnapshot:
        """The snapshot ``dt`` [s] later at constant velocity and body rate: an estimate that is
        ``dt`` old, brought to the present (the attitude compensation inverts PX4's law against
        the attitude PX4 has when the setpoint arrives; at 1 rad/s, 12 ms of telemetry age are
        0.7° of error, a tenth of UUV_TORQUE_SAT at P = 8)."""
        if dt <= 0.0:
            return self
        w = np.asarray(self.angular_velocity, dtype=np.float64)
        rate = float(np.linalg.norm(w))
        turn = from_axis_angle(w, rate * dt) if rate > 1e-9 else None
        q = self.quaternion if turn is None else multiply(self.quaternion, turn)
        return VehicleSnapshot(
            position=np.asarray(self.position) + np.asarray(self.velocity) * dt,
            velocity=self.velocity,
            quaternion=np.asarray(q, dtype=np.float64),
            angular_velocity=self.angular_velocity,
        )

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


def detour_record(detour: Detour) -> dict[str, Any]:
    """The log's view of a two-segment plan's via (world NED, SI)."""
    return {
        "position": detour.position,
        "velocity": detour.velocity,
        "time": detour.time,
        "obstacle": detour.obstacle,
        "side": SIDE_NAMES[detour.side],
        "rate_jump": detour.rate_jump,
    }


def plan_ok(plan: Plan | None) -> bool:
    """Whether ``plan`` is a plan to fly."""
    return plan is not None and plan.status is PlanStatus.OK and plan.primitive is not None


PhaseStep = Callable[[float, VehicleSnapshot, FloatArray, dict[str, Any]], AttitudeThrustCommand]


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
        """When the nose passed through the opening [s] (None: no catch)."""
        self.carried_through: bool | None = None
        """After a catch: whether the hull was carried through (room behind the ring)."""
        self._outcome = MissionPhase.ABORTED
        self._stop_start: float | None = None
        self._applied_thrust = 0.0
        self._last_plan: Primitive | None = None
        self._last_detour: Detour | None = None  # the last plan's via, if it had one
        self._last_plan_time = -math.inf
        self._last_ok_time: float | None = None
        self._previous_side: float | None = None
        self._nose_in = False
        """A catch with no room behind the ring: the nose is going on into the ring."""
        self._doubt: str | None = None
        """Why a crossing flown on as a catch is not confirmed by the catch test's margins."""
        self._deadline: float | None = None
        self._slip = 0.0
        self._committed: GoalSet | None = None
        self._committed_ring: FloatArray | None = None  # (2, 3) ring centre, velocity then
        self._pass_start: float | None = None
        self._pass_speed = 0.0
        self._resting = False
        self._step_plan: Plan | None = None
        self._phases: dict[MissionPhase, PhaseStep] = {
            MissionPhase.WAITING: self._wait,
            MissionPhase.TRACKING: self._track,
            MissionPhase.PASSING: self._pass,
            MissionPhase.STOPPING: self._stop,
            MissionPhase.CAUGHT: self._rest,
            MissionPhase.ABORTED: self._rest,
        }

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
        self._step_plan = None
        if (
            not self.phase.terminal
            and self.phase is not MissionPhase.STOPPING
            and now - self.start_time > self.params.timeout
        ):
            self._begin_stop(now, MissionPhase.ABORTED, "mission timeout")
        command = self._phases[self.phase](now, vehicle, q, record)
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
        if command.reference_quaternion is not None:
            record["reference_quaternion"] = command.reference_quaternion
            record["torque_saturated"] = command.torque_saturated
            record["error_clipped"] = command.error_clipped
        return StepResult(command=command, phase=self.phase, plan=self._step_plan, record=record)

    def _enter(self, phase: MissionPhase, reason: str | None = None) -> None:
        if phase is not self.phase:
            if phase not in TRANSITIONS[self.phase]:
                raise RuntimeError(f"mission: no transition {self.phase.name} → {phase.name}")
            self.phase = phase
        if reason is not None:
            self.reason = reason

    # ---- WAITING ---------------------------------------------------------------------------
    def _wait(
        self, now: float, vehicle: VehicleSnapshot, q: FloatArray, record: dict[str, Any]
    ) -> AttitudeThrustCommand:
        """Neutral until the ring track is confirmed; then TRACKING from this step on."""
        track = self.estimator.state(now)
        record["track"] = track.name
        if track is not TrackState.CONFIRMED:
            return self.controller.neutral(q)
        self._enter(MissionPhase.TRACKING)
        self._last_ok_time = now
        return self._track(now, vehicle, q, record)

    # ---- TRACKING --------------------------------------------------------------------------
    def _track(
        self, now: float, vehicle: VehicleSnapshot, q: FloatArray, record: dict[str, Any]
    ) -> AttitudeThrustCommand:
        """Plan and fly towards the predicted ring; the catch test on every step."""
        track = self.estimator.state(now)
        record["track"] = track.name
        if track is not TrackState.CONFIRMED:
            # the ring was seen before: the last plan while it lasts, else brake and wait
            return self._without_plan(now, vehicle, q, record)
        ring_now = self.estimator.predict(np.array([now]))
        centre, normal = ring_now.positions[0], ring_now.normals[0]
        record["ring_position"] = centre
        record["ring_normal"] = normal
        offset = nose_offset(
            vehicle.position, q, self.controller.vehicle.tip_length, centre, normal
        )
        previous, self._previous_side = self._previous_side, offset.side
        if self._nose_in:
            return self._nose_into_ring(now, vehicle, q, record, offset, ring_now)
        if previous is not None and previous < 0.0 <= offset.side:
            return self._crossed(now, vehicle, q, record, offset, ring_now)
        closing = float((np.asarray(vehicle.velocity) - ring_now.velocities[0]) @ normal)
        if (
            self._last_plan is not None
            and self._in_terminal_zone(offset)
            # only on the way in: from rest (a stop short of the ring) it would thrust along
            # no checked path; then the planner, or the brake and the turn, decide
            and closing >= 0.5 * self.params.min_pass_speed
        ):
            if not self._room_to_stop(vehicle):
                self._begin_stop(now, MissionPhase.ABORTED, "no room to stop ahead of the ring")
                return self._stop(now, vehicle, q, record)
            if self._pass_start is None:
                rel = np.asarray(vehicle.velocity) - ring_now.velocities[0]
                self._pass_speed = max(float(rel @ normal), self.params.min_pass_speed)
                self._pass_start = now
            record["source"] = "terminal"
            return self._terminal_guidance(
                vehicle, q, offset, centre, normal, ring_now.velocities[0]
            )
        command, self._step_plan = self._plan_step(now, vehicle, q, record)
        return command

    def _crossed(
        self,
        now: float,
        vehicle: VehicleSnapshot,
        q: FloatArray,
        record: dict[str, Any],
        offset: NoseOffset,
        ring_now: Any,
    ) -> AttitudeThrustCommand:
        """The nose crossed the estimated ring plane: a catch (carry through or stop), or a
        missed pass (abort).

        The estimate itself (no margins) decides what the vehicle does: a crossing that is a
        catch by the estimate is flown on as one — the true ring very probably saw one too, and
        stopping at the estimated plane would keep the nose out of the true one. Whether the
        catch is *claimed* is the catch test with its margins (``catch_sigma``): a crossing
        that passes only without them ends ABORTED at rest, "not confirmed", with
        ``catch_time`` left None."""
        normal = ring_now.normals[0]
        # the tip's own velocity: the hull's turn moves it too (ω × r_tip), as the simulator sees
        arm = np.array([self.controller.vehicle.tip_length, 0.0, 0.0])
        tip_velocity = np.asarray(vehicle.velocity) + to_rotation_matrix(q) @ np.cross(
            np.asarray(vehicle.angular_velocity), arm
        )
        uncertainty = RingUncertainty(
            ring_now.covariances[0],
            ring_now.normal_covariances[0],
            ring_now.velocity_covariances[0],
        )

        def verdict(sigmas: float) -> tuple[bool, str]:
            return crossing_verdict(
                offset,
                tip_velocity,
                ring_now.velocities[0],
                normal,
                uncertainty,
                self.planner.ring.inner_radius,
                sigmas,
                self.params.max_approach_angle,
            )

        nominal, why = verdict(0.0)
        if not nominal:
            self._begin_stop(now, MissionPhase.ABORTED, f"missed the ring: {why}")
            return self._stop(now, vehicle, q, record)
        confirmed, doubt = verdict(self.params.catch_sigma)
        record["catch_confirmed"] = confirmed
        if confirmed:
            self.catch_time = now
        else:
            self._doubt = doubt
        rel = np.asarray(vehicle.velocity) - ring_now.velocities[0]
        self._pass_speed = max(float(rel @ normal), self.params.min_pass_speed)
        through = self.planner.through_point(vehicle.position, vehicle.velocity, self._pass_speed)
        # the carry-through and its stop are no planned primitive: their straight path must be
        # clear of walls and obstacles for any timing the pass and the brake may take
        window = self.params.pass_timeout + self.planner.braking.timeout
        assert self.start_time is not None
        self.carried_through = self.planner.path_clear(
            vehicle.position, through, window, now - self.start_time
        )
        record["carried_through"] = self.carried_through
        if self.carried_through:
            self._enter(MissionPhase.PASSING, "nose passed through the ring")
            self._pass_start = now
            return self._pass(now, vehicle, q, record)
        # no room to carry the hull through: the nose goes on into the ring until it is surely
        # past the true plane, then the vehicle stops with it there
        self._nose_in = True
        return self._nose_into_ring(now, vehicle, q, record, offset, ring_now)

    def _nose_into_ring(
        self,
        now: float,
        vehicle: VehicleSnapshot,
        q: FloatArray,
        record: dict[str, Any],
        offset: NoseOffset,
        ring_now: Any,
    ) -> AttitudeThrustCommand:
        """After a catch with no room behind the ring: terminal guidance on until the nose is
        :func:`crossing_depth` past the estimated plane (where the true plane very probably
        lies behind it) or the brake would no longer stop inside the walls one step on; then
        STOPPING. The catch is claimed once the vehicle rests with the nose that deep
        (:meth:`_stop`); a nose that stopped shallower is not surely through (aborted)."""
        centre, normal = ring_now.positions[0], ring_now.normals[0]
        depth = crossing_depth(normal, ring_now.covariances[0], self.params.catch_sigma)
        if offset.side >= depth or not self._room_to_stop(vehicle):
            self._begin_stop(now, MissionPhase.CAUGHT, "nose in the ring (no room behind it)")
            return self._stop(now, vehicle, q, record)
        record["source"] = "terminal"
        return self._terminal_guidance(vehicle, q, offset, centre, normal, ring_now.velocities[0])

    def _room_to_stop(self, vehicle: VehicleSnapshot) -> bool:
        """Whether, one step on at the present velocity, the brake could still stop the CoG
        inside the walls (the stop check of the planner, for the unplanned terminal steps)."""
        v = np.asarray(vehicle.velocity, dtype=np.float64)
        ahead = np.asarray(vehicle.position) + v / self.params.rate
        return bool(self.planner.inside_walls(self.planner.stop_point(ahead, v)))

    def _in_terminal_zone(self, offset: NoseOffset) -> bool:
        """Whether the nose is close in front of the ring plane and near its axis."""
        return (
            -self.params.terminal_distance <= offset.side < 0.0
            and offset.radial < self.params.terminal_radius
        )

    def _start_state(self, vehicle: VehicleSnapshot, q: FloatArray) -> StartState:
        """The measured state, with the acceleration of the applied thrust — at least
        ``start_thrust``, which a plan from (near) rest applies with its first setpoint."""
        thrust = max(self._applied_thrust, self.params.start_thrust)
        return StartState(
            position=np.asarray(vehicle.position, dtype=np.float64),
            velocity=np.asarray(vehicle.velocity, dtype=np.float64),
            acceleration=start_acceleration(vehicle.velocity, q, thrust, self.controller.vehicle),
        )

    def _plan_step(
        self, now: float, vehicle: VehicleSnapshot, q: FloatArray, record: dict[str, Any]
    ) -> tuple[AttitudeThrustCommand, Plan | None]:
        """Up to three planner calls (deadline, slipped deadline, afresh); fly the plan.

        Each later call takes only the horizons beyond those the calls before it covered: a
        call follows one that found nothing, whose horizons it would check again."""
        start = self._start_state(vehicle, q)
        plan = None
        attempts = 0
        # the longest direct (≤ sampling.horizon_max) and longer (two-segment) horizon a call
        # of this step has planned for [s]
        covered = np.array([-np.inf, -np.inf])
        longest = self.planner.sampling.horizon_max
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
            if horizons is not None:
                longer = horizons > longest
                horizons = horizons[horizons > np.where(longer, covered[1], covered[0]) + 1e-9]
                if not bool(np.any(horizons <= longest)):
                    horizons = None  # the direct candidates need one
            if horizons is None:
                continue
            direct, longer = horizons[horizons <= longest], horizons[horizons > longest]
            covered = np.maximum(covered, [direct.max(), longer.max() if longer.size else -np.inf])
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
                "detour_candidates": plan.detour_candidates,
                "detour": None if plan.detour is None else detour_record(plan.detour),
            }
        if plan_ok(plan):
            assert plan is not None and plan.primitive is not None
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
        return self._without_plan(now, vehicle, q, record), plan

    def _commit(self, now: float, plan: Plan) -> None:
        """Remember the chosen plan and its end state, to offer it again next step."""
        assert plan.primitive is not None
        self._last_plan = plan.primitive
        self._last_detour = plan.detour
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
        cap = np.inf if self._deadline is None else self._deadline - now + slip
        upper = min(sampling.horizon_max, cap)
        if upper < 1.0 / self.params.rate:
            return None
        lower = min(sampling.horizon_min, upper)
        horizons = np.linspace(lower, upper, sampling.horizon_count)
        longer = self.planner.detour_horizons()  # for two-segment candidates only
        horizons = np.concatenate([horizons, longer[longer <= cap]])
        prediction = self.estimator.predict(now + horizons)
        tank = self.planner.environment.tank
        room = self.planner.ring.outer_radius
        inside = np.all(
            (prediction.positions > np.asarray(tank.lower) + room)
            & (prediction.positions < np.asarray(tank.upper) - room),
            axis=1,
        )
        if not (inside & (horizons <= sampling.horizon_max)).any():
            return None  # the direct candidates need one
        return horizons[inside]

    def _without_plan(
        self, now: float, vehicle: VehicleSnapshot, q: FloatArray, record: dict[str, Any]
    ) -> AttitudeThrustCommand:
        """No fresh plan: fly the last one on (closed loop, briefly), else brake to rest and
        turn towards the ring; abort after ``max_no_plan_time`` (``first_plan_timeout`` before
        the first plan)."""
        since = now - (self._last_ok_time if self._last_ok_time is not None else now)
        limit = self.params.max_no_plan_time
        if self._last_plan is None:
            limit = self.params.first_plan_timeout
        if since > limit:
            extra = "" if self._last_plan is not None else " (none yet)"
            self._begin_stop(
                now, MissionPhase.ABORTED, f"no feasible plan for {since:.2f} s{extra}"
            )
            return self._stop(now, vehicle, q, record)
        if self._last_plan is not None:
            age = now - self._last_plan_time
            held, at = self._last_plan, age
            if self._last_detour is not None and age >= self._last_detour.time:
                held, at = self._last_detour.second, age - self._last_detour.time
            if age <= self.params.max_hold_time and at < float(held.duration[0]):
                record["source"] = "previous_plan"
                return self.controller.command(
                    held, q, at=at, position=vehicle.position, velocity=vehicle.velocity
                )
        if not self._at_rest(vehicle, q):
            record["source"] = "brake"
            return self.controller.brake(vehicle.velocity, q, self.planner.braking)
        record["source"] = "turn"
        return self._turn_towards_ring(now, vehicle, q)

    def _turn_towards_ring(
        self, now: float, vehicle: VehicleSnapshot, q: FloatArray
    ) -> AttitudeThrustCommand:
        """At rest: point the nose at the ring's centre (where it was last seen) with zero
        collective thrust (PX4's attitude law turns the hull by differential thrust), so that a
        plan can start along it and the camera keeps (or finds) the ring."""
        if self.estimator.state(now) is TrackState.NONE:
            return self.controller.neutral(q)
        # where the ring was last seen, not a lost track extrapolated: turning there lets the
        # camera find it again
        seen = min(now, self.estimator.last_accept_time)
        centre = self.estimator.predict(np.array([seen])).positions[0]
        direction = centre - np.asarray(vehicle.position)
        if float(np.linalg.norm(direction)) < 1e-6:
            return self.controller.neutral(q)
        return self.controller.turn_to(direction, q, vehicle.velocity)

    # ---- PASSING ---------------------------------------------------------------------------
    def _pass(
        self, now: float, vehicle: VehicleSnapshot, q: FloatArray, record: dict[str, Any]
    ) -> AttitudeThrustCommand:
        """Carry the hull through the ring; brake once the tail is clear."""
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
            self._begin_stop(now, MissionPhase.CAUGHT, "hull passed through the ring")
            return self._stop(now, vehicle, q, record)
        record["source"] = "passing"
        return self._steer_through(vehicle, q, centre, normal, ring_v)

    def _terminal_guidance(
        self,
        vehicle: VehicleSnapshot,
        q: FloatArray,
        offset: NoseOffset,
        centre: FloatArray,
        normal: FloatArray,
        ring_velocity: FloatArray,
    ) -> AttitudeThrustCommand:
        """The last ``terminal_distance`` to the ring plane: zero-effort-miss guidance of the
        nose. With t_go the time to the plane at the current closing speed and m the nose's
        lateral miss at the plane if nothing changed (its lateral offset r from the ring's axis
        plus its lateral velocity w relative to the ring times t_go), the lateral acceleration
        −2 m / t_go² (capped at ``terminal_acceleration``) aims the nose at the centre; along
        the normal the speed relative to the ring is held at the pass speed."""
        v_params = self.controller.vehicle
        x_body = to_rotation_matrix(q)[:, 0]
        tip = np.asarray(vehicle.position) + v_params.tip_length * x_body
        rel = np.asarray(vehicle.velocity) - np.asarray(ring_velocity)
        closing = max(float(rel @ normal), self.params.min_pass_speed)
        t_go = max(-offset.side / closing, 1.0 / self.params.rate)
        to_tip = tip - centre
        lateral = to_tip - float(to_tip @ normal) * normal
        lateral_velocity = rel - float(rel @ normal) * normal
        accel = -2.0 * (lateral + lateral_velocity * t_go) / t_go**2
        size = float(np.linalg.norm(accel))
        if size > self.params.terminal_acceleration:
            accel *= self.params.terminal_acceleration / size
        v_des = np.asarray(ring_velocity) + self._pass_speed * normal
        along = self.controller.params.velocity_gain * float((v_des - vehicle.velocity) @ normal)
        m, d = v_params.planning_mass, v_params.planning_damping
        force = (
            d * np.asarray(vehicle.velocity)
            + np.asarray(v_params.planning_force_offset)
            + m * (accel + along * normal)
        )
        if t_go <= self.params.terminal_freeze:
            # the last instants: hold the attitude (a turn now would swing the nose, and its
            # velocity, just as it crosses), thrust along the hull
            return self.controller.fly(force, self.controller.still(x_body, q), q, vehicle.velocity)
        hull = direction_within_cone(force, normal, self.params.terminal_tilt)
        return self.controller.fly(force, self.controller.still(hull, q), q, vehicle.velocity)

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
        return self.controller.force_setpoint(force, q, vehicle.velocity)

    # ---- STOPPING and the end --------------------------------------------------------------
    def _begin_stop(self, now: float, outcome: MissionPhase, reason: str) -> None:
        self._outcome = outcome
        self._stop_start = now
        self._enter(MissionPhase.STOPPING, reason)

    def _stop(
        self, now: float, vehicle: VehicleSnapshot, q: FloatArray, record: dict[str, Any]
    ) -> AttitudeThrustCommand:
        """Brake to rest with reverse thrust; at rest (or after the brake's timeout) the
        mission ends as CAUGHT or ABORTED."""
        braking = self.planner.braking
        assert self._stop_start is not None
        if self._at_rest(vehicle, q) or now - self._stop_start > braking.timeout:
            if self._outcome is MissionPhase.CAUGHT and self._doubt is not None:
                self._outcome = MissionPhase.ABORTED
                self.reason = f"through the ring, but the catch is not confirmed: {self._doubt}"
            elif self._nose_in and self._outcome is MissionPhase.CAUGHT:
                self._confirm_nose_in_ring(now, vehicle, q)
            self._enter(self._outcome)
            record["source"] = "at_rest"
            return self.controller.neutral(q)
        record["source"] = "brake"
        return self.controller.brake(vehicle.velocity, q, braking)

    def _confirm_nose_in_ring(self, now: float, vehicle: VehicleSnapshot, q: FloatArray) -> None:
        """At rest after a catch with the nose in the ring: the catch stands only if the nose
        is :func:`crossing_depth` past the estimated plane (else aborted, the claim taken back)."""
        try:
            ring = self.estimator.predict(np.array([now]))
        except NoTrackError:
            return  # the track that saw the crossing is gone: nothing better to judge by
        centre, normal = ring.positions[0], ring.normals[0]
        offset = nose_offset(
            vehicle.position, q, self.controller.vehicle.tip_length, centre, normal
        )
        depth = crossing_depth(normal, ring.covariances[0], self.params.catch_sigma)
        if offset.side < depth:
            self._outcome = MissionPhase.ABORTED
            self.catch_time = None
            self.reason = (
                f"nose stopped {100 * offset.side:.1f} cm past the estimated ring plane, within"
                f" its uncertainty ({100 * depth:.1f} cm): not surely through"
            )

    def _at_rest(self, vehicle: VehicleSnapshot, q: FloatArray) -> bool:
        """Below ``rest_speed`` along the body axis, where thrust acts, and at most the net
        buoyancy's drift across it (a positively buoyant hull rises at ‖f_b‖/d with zero thrust;
        no thrust along x_B stops a drift across it). Once at rest, twice that speed is needed
        to count as moving again (no chatter between braking and turning)."""
        v_params = self.controller.vehicle
        v = np.asarray(vehicle.velocity, dtype=np.float64)
        rest = self.planner.braking.rest_speed * (2.0 if self._resting else 1.0)
        drift = float(np.linalg.norm(v_params.planning_force_offset)) / v_params.planning_damping
        along = abs(float(v @ to_rotation_matrix(q)[:, 0]))
        self._resting = along < rest and float(np.linalg.norm(v)) < rest + drift
        return self._resting

    def _rest(
        self, now: float, vehicle: VehicleSnapshot, q: FloatArray, record: dict[str, Any]
    ) -> AttitudeThrustCommand:
        """The mission is over: neutral."""
        return self.controller.neutral(q)
