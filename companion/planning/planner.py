"""The per-step planner: sample, generate, check, pick the cheapest feasible primitive.

One call of :meth:`Planner.plan` is one control step's worth of planning (thesis 3.3–3.5,
"implicit feedback" 3.6): end states are sampled around the predicted ring
(:mod:`companion.planning.goal_sampler`), a closed-form minimum-jerk primitive is generated for
each (:mod:`companion.planning.primitive`), and the batch is filtered by the sound checks — tank
walls and extra half-spaces, thrust and body rates (:mod:`companion.planning.feasibility`), then
obstacles for the survivors only (:mod:`companion.planning.collision`). Only candidates *proven*
feasible are eligible; indeterminable ones are never flown. The cheapest by
``J + duration_weight · T + angle_weight · θ²`` wins: the min-jerk cost J falls with T, the
duration weight keeps the selection from always taking the longest horizon; θ is the end
direction's angle to the ring normal (aligned passes leave the hull the most room).

**Stop check.** A candidate ends with the nose in the ring; the vehicle then carries the hull
through (``pass_length`` [m] relative to the ring at the end speed) and coasts to rest with
zero thrust (attitude held; the planning model's damping stops it with time constant
τ = m̃/d, taken ``coast_factor`` times longer to cover a heavier or less damped vehicle). Its
end point ``p(T) + v(T) (pass_length / s + coast_factor τ)`` must lie inside the same wall
planes as the trajectory (the path is a straight segment under the planning model, and the
planes are convex, so the end point decides). Candidates failing it get ``INFEASIBLE_STOP``.
It runs first: it is one dot product per plane and candidate.

The returned :class:`Plan` carries the chosen primitive, counts of every outcome and the time
the call took (``calculation_duration``), after ruckig's measured-output style.
Pure numpy: no I/O, no clocks other than the injected ``clock`` used for the measurement.
"""

from __future__ import annotations

import enum
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.model.environment import Environment
from companion.model.vehicle import VehicleParams
from companion.params import require_nonnegative, section_from_mapping
from companion.planning.collision import check_obstacles, check_walls, wall_planes
from companion.planning.feasibility import (
    FeasibilityLimits,
    Outcome,
    check_inputs,
    count_by_reason,
    is_feasible,
)
from companion.planning.goal_sampler import (
    GoalSamplingParams,
    GoalSet,
    RingGeometry,
    sample_goals,
)
from companion.planning.primitive import Primitive, generate

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class PlannerParams:
    """The ``[planner]`` table."""

    duration_weight: float = 3.0
    """Weight w of the horizon in the selection cost J + w T [m²/s⁶]; > 0 prefers early catches
    (for a rest-to-rest move over Δp the optimum horizon is (3600 Δp² / w)^(1/6))."""
    check_obstacles: bool = True
    """Check the configured obstacles (turn off only for open-water experiments)."""
    angle_weight: float = 1000.0
    """Weight of the squared approach angle θ² [rad²] (end direction against the ring normal)
    in the selection cost: aligned passes leave the hull the most room in the opening, the
    wider cap stays on offer for going around obstacles."""
    pass_length: float = 0.45
    """Distance [m] the nose travels past the ring plane, relative to the ring, before the
    thrust is cut after a catch (hull length plus margin: the tail must clear the rim)."""
    coast_factor: float = 1.6
    """Coast distance after the pass as a multiple of the planning model's v τ (τ = m̃/d):
    1.6 covers a vehicle 20 % heavier with 30 % less damping than planned."""

    def __post_init__(self) -> None:
        require_nonnegative("planner.duration_weight", self.duration_weight)
        require_nonnegative("planner.angle_weight", self.angle_weight)
        require_nonnegative("planner.pass_length", self.pass_length)
        require_nonnegative("planner.coast_factor", self.coast_factor)

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any], where: str = "planner") -> PlannerParams:
        """Build from a TOML table."""
        return section_from_mapping(cls, mapping, where)


class PlanStatus(enum.Enum):
    """Whether the step produced a trajectory to fly."""

    OK = "ok"
    NO_FEASIBLE = "no_feasible"


@dataclass(frozen=True)
class StartState:
    """The state each candidate starts from (world NED, SI): (3,) arrays."""

    position: FloatArray
    velocity: FloatArray
    acceleration: FloatArray

    def __post_init__(self) -> None:
        for name in ("position", "velocity", "acceleration"):
            value = np.asarray(getattr(self, name), dtype=np.float64)
            if value.shape != (3,) or not np.all(np.isfinite(value)):
                raise ValueError(f"start {name} must be 3 finite numbers, got {value!r}")
            object.__setattr__(self, name, value)


@dataclass(frozen=True)
class Plan:
    """Result of one planning step."""

    status: PlanStatus
    primitive: Primitive | None
    """The chosen primitive (a batch of one), or None when nothing was feasible."""
    cost: float
    """Selection cost of the chosen candidate (NaN if none)."""
    horizon: float
    """Its duration T [s] (NaN if none)."""
    tip: FloatArray
    """(3,) where its nose passes the ring plane [m], NED (NaN if none)."""
    direction: FloatArray
    """(3,) its approach direction (body x at the end) (NaN if none)."""
    min_clearance: float
    """Its minimum obstacle clearance [m] (inf without obstacles, NaN if none)."""
    candidates: int
    """Number of candidates generated."""
    counts: dict[str, int] = field(default_factory=dict)
    """Number of candidates per :class:`~companion.planning.feasibility.Outcome` name."""
    calculation_duration: float = 0.0
    """Wall time the plan took [s]."""

    @property
    def feasible(self) -> int:
        """Number of candidates proven feasible."""
        return self.counts.get(Outcome.FEASIBLE.name, 0)


class Planner:
    """Plans one step at a time for one vehicle in one environment."""

    def __init__(
        self,
        vehicle: VehicleParams,
        limits: FeasibilityLimits,
        environment: Environment | None = None,
        sampling: GoalSamplingParams | None = None,
        ring: RingGeometry | None = None,
        params: PlannerParams | None = None,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        self.vehicle = vehicle
        self.limits = limits
        self.environment = environment or Environment()
        self.sampling = sampling or GoalSamplingParams()
        self.ring = ring or RingGeometry()
        self.params = params or PlannerParams()
        self._clock = clock
        self._normals, self._offsets = wall_planes(self.environment, limits.wall_distance)
        self.last_goals: GoalSet | None = None
        """The goal of the last chosen candidate (a set of one), for the next step's offer."""

    def stop_points(self, goals: GoalSet) -> FloatArray:
        """Where the CoG comes to rest after each goal's pass (N, 3) [m, NED] (see module doc)."""
        tau = self.limits.mass / max(self.limits.damping, 1e-9)
        speed = np.maximum(goals.relative_speed, 0.05)
        travel = self.params.pass_length / speed + self.params.coast_factor * tau  # (N,) [s]
        return goals.position + goals.velocity * travel[:, None]

    def plan(
        self,
        start: StartState,
        ring_positions: FloatArray,
        ring_normals: FloatArray,
        horizons: FloatArray,
        rotation: float = 0.0,
        environment_time: float = 0.0,
        ring_velocities: FloatArray | None = None,
        extra_goals: GoalSet | None = None,
    ) -> Plan:
        """Plan from ``start`` towards the ring predicted at ``horizons`` (K,) [s from now].

        ``ring_positions``/``ring_normals``/``ring_velocities`` (K, 3) are the predictions for
        those horizons; ``rotation`` turns the sampling patterns (vary it between steps); moving
        obstacles are taken ``environment_time`` seconds after their configured reference time;
        ``extra_goals`` are candidates offered besides the sampled ones (e.g. the end state
        committed to by the previous step).
        """
        t0 = self._clock()
        goals = sample_goals(
            ring_positions,
            ring_normals,
            horizons,
            start.position,
            self.sampling,
            self.ring,
            self.vehicle,
            rotation,
            ring_velocities,
        )
        if extra_goals is not None and len(extra_goals):
            goals = GoalSet.concatenate(goals, extra_goals)
        n = len(goals)
        prim = generate(
            start.position,
            start.velocity,
            start.acceleration,
            goals.position,
            goals.velocity,
            goals.acceleration,
            goals.duration,
        )
        codes = np.full(n, Outcome.FEASIBLE, dtype=np.int8)
        clearance = np.full(n, np.inf)
        stops = self.stop_points(goals)
        safe = np.all(stops @ self._normals.T <= self._offsets, axis=1)
        codes[~safe] = Outcome.INFEASIBLE_STOP
        alive = np.flatnonzero(safe)
        for stage in ("walls", "inputs", "obstacles"):
            if alive.size == 0:
                break
            sub = prim.take(alive)
            if stage == "walls":
                result = check_walls(
                    sub, self._normals, self._offsets, self.limits.min_section_time
                )
            elif stage == "inputs":
                result = check_inputs(sub, self.limits)
            else:
                env = (
                    self.environment.at(environment_time) if environment_time else self.environment
                )
                if not self.params.check_obstacles or not (env.spheres or env.cylinders):
                    break
                obstacle_result = check_obstacles(sub, env.spheres, env.cylinders, self.limits)
                clearance[alive] = obstacle_result.min_clearance
                result = obstacle_result
            codes[alive] = result.outcome
            alive = alive[is_feasible(result.outcome)]
        counts = count_by_reason(codes)
        if alive.size == 0:
            nan3 = np.full(3, np.nan)
            return Plan(
                status=PlanStatus.NO_FEASIBLE,
                primitive=None,
                cost=float("nan"),
                horizon=float("nan"),
                tip=nan3,
                direction=nan3,
                min_clearance=float("nan"),
                candidates=n,
                counts=counts,
                calculation_duration=self._clock() - t0,
            )
        selection = (
            prim.cost[alive]
            + self.params.duration_weight * prim.duration[alive]
            + self.params.angle_weight * goals.approach_angle[alive] ** 2
        )
        best = int(alive[int(np.argmin(selection))])
        self.last_goals = goals.take([best])
        return Plan(
            status=PlanStatus.OK,
            primitive=prim.take([best]),
            cost=float(selection.min()),
            horizon=float(prim.duration[best]),
            tip=goals.tip[best].copy(),
            direction=goals.direction[best].copy(),
            min_clearance=float(clearance[best]),
            candidates=n,
            counts=counts,
            calculation_duration=self._clock() - t0,
        )
