"""The per-step planner: sample, generate, check, pick the cheapest feasible primitive.

One call of :meth:`Planner.plan` is one control step's worth of planning (thesis 3.3–3.5,
"implicit feedback" 3.6): end states are sampled around the predicted ring
(:mod:`companion.planning.goal_sampler`), a closed-form minimum-jerk primitive is generated for
each (:mod:`companion.planning.primitive`), and the batch is filtered by the sound checks —
thrust and body rates (:mod:`companion.planning.feasibility`), tank walls and extra half-spaces,
then obstacles (:mod:`companion.planning.collision`), each on the survivors of the one before.
Only candidates *proven*
feasible are eligible; indeterminable ones are never flown. The cheapest by
``J + duration_weight · T + angle_weight · θ²`` wins: the min-jerk cost J falls with T, the
duration weight keeps the selection from always taking the longest horizon; θ is the end
direction's angle to the ring normal (aligned passes leave the hull the most room).

**Stop check.** A candidate ends with the nose in the ring; from there the vehicle must be able
to brake to rest with reverse thrust (:mod:`companion.planning.braking`: a reaction time at its
speed, then the brake law acting on the least favourable vehicle of the mismatch range). Under the
planning model that stop is a straight segment along v(T), of the length
:func:`~companion.planning.braking.stopping_distance` gives; its end point
``p(T) + v(T) · D(‖v(T)‖)/‖v(T)‖`` must lie inside the same wall planes as the trajectory (the
planes are convex, so the end point decides). Candidates failing it get ``INFEASIBLE_STOP``. It
runs first: it is one dot product per plane and candidate. Whether the hull is then carried
through the ring (where the water behind it allows) or stops with the nose in it is the mission's
choice at the catch (:meth:`Planner.through_point`).

**Search order and time budget.** A candidate's selection cost is known as soon as it is
generated, before any check, so the compiled backend (``backend = "fused"``,
:mod:`companion.planning.fused`) checks candidates in ascending selection cost and stops at the
first one proven feasible: that one is the cheapest feasible candidate, the same the numpy
reference (``backend = "numpy"``, every check on every candidate) picks. The end state committed
to by the previous step (``extra_goals``) is checked first: when it is still feasible it bounds
the search to the candidates that would beat it. Candidates are taken in cost buckets (256,
then four times larger each), and between buckets the planner looks at its ``deadline``: past
it, it returns the best proven-feasible candidate found so far (the committed one, or none),
with ``budget_exhausted`` set. The checks run inputs → walls → obstacles on both backends (inputs
reject the most), so their reason counts agree too.

The returned :class:`Plan` carries the chosen primitive, counts of every outcome of the
candidates checked, how many were checked and the time the call took
(``calculation_duration``), after ruckig's measured-output style. Arrays of the size of the
batch are kept between calls (a planner serves one control loop; a :class:`Plan` owns its
own copies). No I/O, no clocks other than the injected ``clock`` used for the measurement and
the deadline.
"""

from __future__ import annotations

import dataclasses
import enum
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.model.environment import Environment
from companion.model.vehicle import VehicleParams
from companion.params import ConfigError, require_nonnegative, section_from_mapping
from companion.planning import fused
from companion.planning.braking import BrakingParams, StopModel, stopping_travel
from companion.planning.collision import (
    check_obstacles,
    check_walls,
    swept_clearance,
    wall_planes,
)
from companion.planning.feasibility import (
    FeasibilityLimits,
    Outcome,
    check_inputs,
    count_by_reason,
    is_feasible,
)
from companion.planning.goal_sampler import (
    GoalBuffers,
    GoalGrid,
    GoalSamplingParams,
    GoalSet,
    RingGeometry,
    goal_grid,
)
from companion.planning.primitive import Primitive, generate

FloatArray = NDArray[np.float64]

BACKENDS = ("fused", "numpy")


def _cost_order(index: NDArray[np.intp], values: FloatArray) -> NDArray[np.int64]:
    """``index`` (ascending) sorted by ``values``, ties by index: what argmin would pick first.

    numpy's default sort is several times faster than its stable one on large buckets; ties
    (rare: exactly equal costs) are put back in index order afterwards.
    """
    order = np.argsort(values)
    ranked = values[order]
    if ranked.size > 1 and bool(np.any(ranked[1:] == ranked[:-1])):
        order = np.lexsort((index, values))
    return index[order].astype(np.int64)


_FIRST_BUCKET = 256  # candidates of the cheapest cost bucket
_BUCKET_GROWTH = 4  # each later bucket this many times larger (few passes over the rest)
_UNCHECKED = -1  # code of candidates the search did not need to check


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
    """Distance [m] the nose travels past the ring plane, relative to the ring, when the hull is
    carried through after a catch (hull length plus margin: the tail must clear the rim)."""
    rate_headroom: float = 0.85
    """Fresh candidates must keep the body-rate bound within this share of ω_max; the committed
    end state, re-offered every step, only within ω_max itself. The cheapest candidate sits at
    the edge of what its check allows, so the plan being flown would otherwise drop out of the
    feasible set at the first disturbance (the measured start differs from the planned state)
    and the vehicle would lose its plan in mid-flight (hysteresis; both checks are sound, and
    whatever is flown keeps ω_max) [-]."""
    backend: str = "fused"
    """``"fused"``: compiled kernels, cheapest candidates first, stop at the first feasible
    (:mod:`companion.planning.fused`); ``"numpy"``: the reference, every check on every
    candidate. Both choose the same candidate."""

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise ConfigError(
                f"planner.backend must be one of {', '.join(BACKENDS)}, got {self.backend!r}"
            )
        require_nonnegative("planner.duration_weight", self.duration_weight)
        require_nonnegative("planner.angle_weight", self.angle_weight)
        require_nonnegative("planner.pass_length", self.pass_length)
        if not 0.0 < self.rate_headroom <= 1.0:
            raise ConfigError(
                f"planner.rate_headroom must be in (0, 1], got {self.rate_headroom!r}"
            )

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
    evaluated: int = -1
    """Number of candidates given a verdict (the stop check counts); the fused backend stops
    at the cheapest feasible one, the numpy one checks all (-1: not recorded)."""
    budget_exhausted: bool = False
    """The deadline passed before the search ended: the plan is the best found by then."""
    counts: dict[str, int] = field(default_factory=dict)
    """Number of candidates checked per :class:`~companion.planning.feasibility.Outcome` name."""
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
        braking: BrakingParams | None = None,
    ) -> None:
        """``braking``: the brake the vehicle stops with after a catch (the stop check's
        model; default :class:`~companion.planning.braking.BrakingParams`)."""
        self.vehicle = vehicle
        self.limits = limits
        self.environment = environment or Environment()
        self.sampling = sampling or GoalSamplingParams()
        self.ring = ring or RingGeometry()
        self.params = params or PlannerParams()
        self._clock = clock
        self.braking = braking or BrakingParams()
        self.stop_model = StopModel.of(vehicle, self.braking)
        self._normals, self._offsets = wall_planes(self.environment, limits.wall_distance)
        self._plane_arrays = fused.plane_arrays(self._normals, self._offsets)
        self.fresh_limits = dataclasses.replace(
            limits, omega_max=self.params.rate_headroom * limits.omega_max
        )
        """The limits fresh candidates are checked against (``rate_headroom``)."""
        self._limit_vector = fused.limit_vector(self.fresh_limits)
        self._incumbent_limit_vector = fused.limit_vector(limits)
        self._coefficients: FloatArray | None = None
        self._per_candidate: FloatArray | None = None
        self._safe: NDArray[np.bool_] | None = None
        self._scratch: dict[int, tuple[NDArray[Any], ...]] = {}
        self._goal_buffers = GoalBuffers()
        self._codes: NDArray[np.int8] | None = None
        self._witness: FloatArray | None = None
        self._clearance: FloatArray | None = None
        self.last_goals: GoalSet | None = None
        """The goal of the last chosen candidate (a set of one), for the next step's offer."""

    @property
    def clock(self) -> Callable[[], float]:
        """The clock [s] of the plan's measurement and of its ``deadline``."""
        return self._clock

    def stop_points(self, goals: GoalSet) -> FloatArray:
        """Where the CoG comes to rest braking from each goal's end state (N, 3) [m, NED]
        (see module doc)."""
        return self.stop_point(goals.position, goals.velocity)

    def stop_point(self, position: FloatArray, velocity: FloatArray) -> FloatArray:
        """Where the CoG comes to rest braking from ``position``/``velocity`` (..., 3)."""
        v = np.asarray(velocity, dtype=np.float64)
        speed = np.sqrt(v[..., 0] ** 2 + v[..., 1] ** 2 + v[..., 2] ** 2)
        travel = stopping_travel(speed, self.stop_model)
        return np.asarray(position) + v * travel[..., None]

    def through_point(
        self, position: FloatArray, velocity: FloatArray, relative_speed: float
    ) -> FloatArray:
        """Where the CoG comes to rest (3,) when the hull is first carried ``pass_length``
        through the ring at ``relative_speed`` [m/s], then brakes (the pass at the world
        ``velocity`` (3,) [m/s] from ``position`` (3,) [m])."""
        v = np.asarray(velocity, dtype=np.float64)
        carry = self.params.pass_length / max(relative_speed, 1e-3)
        return self.stop_point(np.asarray(position) + v * carry, v)

    def path_clear(
        self,
        start: FloatArray,
        end: FloatArray,
        window: float,
        environment_time: float = 0.0,
    ) -> bool:
        """Whether the CoG can move along the straight segment ``start``–``end`` (3,) [m], at
        any timing within ``window`` [s] from ``environment_time`` [s], inside the walls and
        clear of every obstacle by ``obstacle_margin`` (:func:`collision.swept_clearance`;
        for motions that are no planned primitive, e.g. the carry-through and its stop)."""
        if not bool(np.all(self.inside_walls(np.stack([start, end])))):
            return False
        if not self.params.check_obstacles:
            return True
        env = self.environment.at(environment_time) if environment_time else self.environment
        clearance = swept_clearance(
            start, end, window, env.spheres, env.cylinders, self.limits.vehicle_radius
        )
        return clearance >= self.limits.obstacle_margin

    def inside_walls(self, points: FloatArray) -> NDArray[np.bool_]:
        """Whether each CoG position (..., 3) satisfies every wall plane (inflated walls).

        Written out per component, without a matrix product, so that the verdict cannot
        depend on the CPU's BLAS kernels (the compiled stop check sums in the same order)."""
        p = np.asarray(points, dtype=np.float64)
        n, o = self._normals, self._offsets
        ok = np.ones(p.shape[:-1], dtype=bool)
        for h in range(n.shape[0]):
            ok &= n[h, 0] * p[..., 0] + n[h, 1] * p[..., 1] + n[h, 2] * p[..., 2] <= o[h]
        return ok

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
        deadline: float | None = None,
    ) -> Plan:
        """Plan from ``start`` towards the ring predicted at ``horizons`` (K,) [s from now].

        ``ring_positions``/``ring_normals``/``ring_velocities`` (K, 3) are the predictions for
        those horizons; ``rotation`` turns the sampling patterns (vary it between steps); moving
        obstacles are taken ``environment_time`` seconds after their configured reference time;
        ``extra_goals`` are candidates offered besides the sampled ones (e.g. the end state
        committed to by the previous step), checked first. ``deadline`` (in the planner's
        ``clock``, None: no limit) ends the fused backend's search (module docstring).
        """
        t0 = self._clock()
        grid = goal_grid(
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
        extras = extra_goals if extra_goals is not None and len(extra_goals) else None
        env = self.environment.at(environment_time) if environment_time else self.environment
        with_obstacles = self.params.check_obstacles and bool(env.spheres or env.cylinders)
        if self.params.backend == "numpy":
            goals = grid.expand(extras, self._goal_buffers)
            return self._plan_numpy(
                start, goals, len(grid), self.stop_safe(goals), env, with_obstacles, t0
            )
        return self._plan_fused(start, grid, extras, env, with_obstacles, t0, deadline)

    def stop_safe(self, goals: GoalSet) -> NDArray[np.bool_]:
        """Whether each goal's stop point is inside the walls (N,) (:meth:`inside_walls`: the
        plane products written out, so that both backends agree bit for bit on any CPU)."""
        return self.inside_walls(self.stop_points(goals))

    def warm_up(self) -> float:
        """Compile (or load) the fused kernels and plan twice on a synthetic ring; seconds.

        The two plans (the second offering the first one's goal, as the mission does) run
        exactly the calls of a control step, so every kernel specialisation a step needs
        exists afterwards. Leaves no state behind (``last_goals`` is reset). 0 for numpy.
        """
        if self.params.backend != "fused":
            return 0.0
        t0 = time.perf_counter()
        fused.warm_up()
        tank = self.environment.tank
        lower = np.asarray(tank.lower, dtype=np.float64)
        upper = np.asarray(tank.upper, dtype=np.float64)
        centre = 0.5 * (lower + upper)
        across = np.array([0.0, 0.25 * (upper[1] - lower[1]), 0.0])
        horizons = self.sampling.horizons()
        k = horizons.shape[0]
        ring = np.tile(centre + across, (k, 1))
        normal = np.tile([0.0, 1.0, 0.0], (k, 1))
        start = StartState(
            centre - across,
            np.zeros(3),
            (np.array([0.0, 2.0, 0.0]) - np.asarray(self.limits.force_offset)) / self.limits.mass,
        )
        first = self.plan(start, ring, normal, horizons, ring_velocities=np.zeros((k, 3)))
        if first.status is PlanStatus.OK:
            self.plan(start, ring, normal, horizons, 0.5, 1.0, np.zeros((k, 3)), self.last_goals)
        self.last_goals = None
        return time.perf_counter() - t0

    # ---- the numpy reference: every check on every candidate ----
    def _plan_numpy(
        self,
        start: StartState,
        goals: GoalSet,
        sampled: int,
        safe: NDArray[np.bool_],
        env: Environment,
        with_obstacles: bool,
        t0: float,
    ) -> Plan:
        """Every check on every candidate; the first ``sampled`` goals are fresh (checked
        against :attr:`fresh_limits`), the rest the committed ones (against ``limits``)."""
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
        codes[~safe] = Outcome.INFEASIBLE_STOP
        alive = np.flatnonzero(safe)
        for stage in ("inputs", "walls", "obstacles"):
            if alive.size == 0:
                break
            sub = prim.take(alive)
            if stage == "inputs":
                fresh = alive < sampled
                outcome = np.empty(alive.size, dtype=np.int8)
                for mask, limits in ((fresh, self.fresh_limits), (~fresh, self.limits)):
                    if mask.any():
                        outcome[mask] = check_inputs(sub.take(np.flatnonzero(mask)), limits).outcome
                codes[alive] = outcome
                alive = alive[is_feasible(outcome)]
                continue
            elif stage == "walls":
                result = check_walls(
                    sub, self._normals, self._offsets, self.limits.min_section_time
                )
            else:
                if not with_obstacles:
                    break
                obstacle_result = check_obstacles(sub, env.spheres, env.cylinders, self.limits)
                clearance[alive] = obstacle_result.min_clearance
                result = obstacle_result
            codes[alive] = result.outcome
            alive = alive[is_feasible(result.outcome)]
        selection = self.selection_cost(prim.cost, goals)
        best = int(alive[int(np.argmin(selection[alive]))]) if alive.size else -1
        chosen = prim.take([best]) if best >= 0 else None
        goal = goals.take([best]) if best >= 0 else None
        return self._result(n, best, goal, chosen, selection, clearance, codes, False, t0)

    def selection_cost(self, cost: FloatArray, goals: GoalSet) -> FloatArray:
        """``J + duration_weight · T + angle_weight · θ²`` of every candidate (N,)."""
        return (
            cost
            + self.params.duration_weight * goals.duration
            + self.params.angle_weight * goals.approach_angle**2
        )

    # ---- the fused backend: cheapest first, stop at the first feasible ----
    def _buffers(
        self, n: int
    ) -> tuple[
        FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, NDArray[np.bool_]
    ]:
        """(alpha, beta, gamma (n, 3); duration, cost, selection (n,); safe (n,)) views of
        arrays kept between steps."""
        if self._coefficients is None or self._coefficients.shape[1] < n:
            size = max(n, 1024)
            self._coefficients = np.empty((3, size, 3))
            self._per_candidate = np.empty((3, size))
            self._safe = np.empty(size, dtype=bool)
        c = self._coefficients
        v = self._per_candidate
        assert v is not None and self._safe is not None
        return c[0, :n], c[1, :n], c[2, :n], v[0, :n], v[1, :n], v[2, :n], self._safe[:n]

    def _verdict_buffers(self, n: int) -> tuple[NDArray[np.int8], FloatArray, FloatArray]:
        """(codes, witness, clearance) (n,) views of arrays kept between steps (the kernel
        writes only the candidates it checks; the planner reads only those)."""
        if self._codes is None or self._codes.shape[0] < n:
            size = max(n, 1024)
            self._codes = np.empty(size, dtype=np.int8)
            self._witness = np.empty(size)
            self._clearance = np.empty(size)
        assert self._witness is not None and self._clearance is not None
        return self._codes[:n], self._witness[:n], self._clearance[:n]

    def _plan_fused(
        self,
        start: StartState,
        grid: GoalGrid,
        extras: GoalSet | None,
        env: Environment,
        with_obstacles: bool,
        t0: float,
        deadline: float | None,
    ) -> Plan:
        sampled = len(grid)
        n = sampled + (0 if extras is None else len(extras))
        alpha, beta, gamma, duration, cost, selection, safe = self._buffers(n)
        p0 = start.position.reshape(1, 3)
        v0 = start.velocity.reshape(1, 3)
        a0 = start.acceleration.reshape(1, 3)
        fused.sample_into(
            grid.horizons, grid.tips, grid.directions, grid.speeds, grid.thrusts,
            grid.ring_velocities, grid.angles, self._grid_constants(grid), p0, v0, a0,
            self._normals, self._offsets, duration[:sampled], alpha[:sampled],
            beta[:sampled], gamma[:sampled], cost[:sampled], selection[:sampled],
            safe[:sampled],
        )  # fmt: skip
        if extras is not None:
            duration[sampled:] = extras.duration
            fused.generate_into(
                p0, v0, a0, np.ascontiguousarray(extras.position, dtype=np.float64),
                np.ascontiguousarray(extras.velocity, dtype=np.float64),
                np.ascontiguousarray(extras.acceleration, dtype=np.float64),
                duration[sampled:], alpha[sampled:], beta[sampled:], gamma[sampled:],
                cost[sampled:],
            )  # fmt: skip
            selection[sampled:] = self.selection_cost(cost[sampled:], extras)
            safe[sampled:] = self.stop_safe(extras)
        codes, witness, clearance = self._verdict_buffers(n)
        codes[:] = _UNCHECKED
        codes[~safe] = Outcome.INFEASIBLE_STOP
        obstacles = fused.obstacle_arrays(
            env.spheres if with_obstacles else (), env.cylinders if with_obstacles else ()
        )
        k = obstacles[2].shape[0]
        scratch = self._scratch.get(k)
        if scratch is None:
            scratch = self._scratch[k] = fused.make_scratch(k)

        def check(order: NDArray[np.int64], lo: int, hi: int, limits: FloatArray) -> int:
            return int(
                fused.check_into(
                    order, lo, hi, p0, v0, a0, alpha, beta, gamma, duration,
                    limits, *self._plane_arrays, *obstacles,
                    False, codes, witness, clearance, scratch,
                )
            )  # fmt: skip

        best = -1
        offered = np.flatnonzero(safe[sampled:]).astype(np.int64) + sampled
        for j in range(offered.size):  # the committed end state(s) first: an incumbent
            if check(offered, j, j + 1, self._incumbent_limit_vector) >= 0 and (
                best < 0 or selection[offered[j]] < selection[best]
            ):
                best = int(offered[j])
        bound = selection[best] if best >= 0 else np.inf
        # sampled candidates that could beat it (ties go to the lower index, as in argmin)
        cand = np.flatnonzero(safe[:sampled] & (selection[:sampled] <= bound))
        values = selection[cand]
        size = _FIRST_BUCKET
        exhausted = False
        first = True
        while cand.size:
            if not first and deadline is not None and self._clock() > deadline:
                exhausted = True
                break
            first = False
            if cand.size > size:
                take = values <= np.partition(values, size - 1)[size - 1]
            else:
                take = np.ones(cand.size, dtype=bool)
            order = _cost_order(cand[take], values[take])
            pos = check(order, 0, order.size, self._limit_vector)
            if pos >= 0:
                best = int(order[pos])
                break
            cand = cand[~take]
            values = values[~take]
            size *= _BUCKET_GROWTH
        chosen = None
        goal = None
        if best >= 0:
            if best < sampled:
                goal = grid.goals(np.array([best]))
            else:
                assert extras is not None
                goal = extras.take([best - sampled])
            chosen = Primitive(
                p0=p0.copy(),
                v0=v0.copy(),
                a0=a0.copy(),
                alpha=alpha[best : best + 1].copy(),
                beta=beta[best : best + 1].copy(),
                gamma=gamma[best : best + 1].copy(),
                duration=duration[best : best + 1].copy(),
                cost=cost[best : best + 1].copy(),
            )
            for arr in (chosen.p0, chosen.v0, chosen.a0, chosen.alpha, chosen.beta):
                arr.setflags(write=False)
            for arr in (chosen.gamma, chosen.duration, chosen.cost):
                arr.setflags(write=False)
        return self._result(n, best, goal, chosen, selection, clearance, codes, exhausted, t0)

    def _grid_constants(self, grid: GoalGrid) -> FloatArray:
        """The scalars :func:`companion.planning.fused.sample_into` takes."""
        return np.array(
            [
                grid.tip_length,
                grid.mass,
                grid.damping,
                *grid.force_offset,
                self.params.duration_weight,
                self.params.angle_weight,
                *self.stop_model.as_array(),
            ],
            dtype=np.float64,
        )

    def _result(
        self,
        n: int,
        best: int,
        goal: GoalSet | None,
        chosen: Primitive | None,
        selection: FloatArray,
        clearance: FloatArray,
        codes: NDArray[np.int8],
        exhausted: bool,
        t0: float,
    ) -> Plan:
        checked = codes[codes >= 0]
        counts = count_by_reason(checked)
        if best < 0 or chosen is None or goal is None:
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
                evaluated=int(checked.size),
                budget_exhausted=exhausted,
                calculation_duration=self._clock() - t0,
            )
        self.last_goals = goal
        return Plan(
            status=PlanStatus.OK,
            primitive=chosen,
            cost=float(selection[best]),
            horizon=float(goal.duration[0]),
            tip=goal.tip[0].copy(),
            direction=goal.direction[0].copy(),
            min_clearance=float(clearance[best]),
            candidates=n,
            counts=counts,
            evaluated=int(checked.size),
            budget_exhausted=exhausted,
            calculation_duration=self._clock() - t0,
        )
