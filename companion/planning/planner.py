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

**Rate at the end.** A fresh candidate whose planned body rate at its end exceeds the fresh
ω (by the rate check's measure) gets ``INFEASIBLE_END_RATE`` before any check
(:func:`~companion.planning.feasibility.end_rate_ok`): the check could never prove it, so no
choice changes, and a step whose candidates all end turning too fast (from rest) stays cheap.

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
import os
import time
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.model.environment import CylinderObstacle, Environment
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
    end_rate_ok,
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
from companion.planning.two_segment import (
    Detour,
    FirstSegments,
    combined_cost,
    first_segments,
    pair_goals,
    rate_jump,
)
from companion.planning.via_sampler import DetourParams, ViaSet, sample_vias

FloatArray = NDArray[np.float64]
_Check = Callable[..., int]
"""check(order, lo, hi, limits[, scratch]) → position of the first feasible in order[lo:hi]."""

BACKENDS = ("fused", "numpy")


def usable_cpus() -> int:
    """CPUs this process may run on (its affinity mask; the CPU count where there is none)."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)


def _cost_order(index: NDArray[np.intp], values: FloatArray) -> NDArray[np.int64]:
    """``index`` (ascending) sorted by ``values``, ties by index: what argmin would pick first.

    numpy's default sort is several times faster than its stable one on large buckets; ties
    (rare: exactly equal costs) are put back in index order afterwards.
    """
    order = np.argsort(values)
    ranked = values[order]
    if ranked.size > 1 and bool(np.any(ranked[1:] == ranked[:-1])):
        order = np.lexsort((index, values))
    return index[order].astype(np.int64, copy=False)


_FIRST_BUCKET = 256  # candidates of the cheapest cost bucket
_PARALLEL_MIN = 2048  # a bucket at least this large is checked on ``threads`` threads
_PARALLEL_CHUNK = 512  # candidates a helper thread checks between looks at the others
_PARALLEL_SAMPLE_MIN = 8192  # a grid at least this large is sampled on ``threads`` threads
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
    threads: int = 2
    """Threads that check a large cost bucket (≥ 2,048 candidates) of the fused backend side by
    side, each a contiguous part of it in cost order; the first part with a proven-feasible
    candidate wins, so the choice is the one thread's (1: the calling thread alone). At most
    the CPUs the process may run on (:func:`usable_cpus`: the systemd unit pins the service to
    one core, where a second thread would only take turns with the first)."""

    def __post_init__(self) -> None:
        if (
            not isinstance(self.threads, int)
            or isinstance(self.threads, bool)
            or not (1 <= self.threads <= 64)
        ):
            raise ConfigError(f"planner.threads must be an integer in 1..64, got {self.threads!r}")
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
    detour: Detour | None = None
    """The via and both segments when the chosen candidate has two (``primitive`` is then
    the first, start → via); None for a direct one."""
    detour_candidates: int = 0
    """Number of two-segment candidates generated (included in ``candidates``)."""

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
        detours: DetourParams | None = None,
    ) -> None:
        """``braking``: the brake the vehicle stops with after a catch (the stop check's
        model; default :class:`~companion.planning.braking.BrakingParams`); ``detours``: the
        two-segment candidates around blocking obstacles (default on)."""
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
        self._starts: FloatArray | None = None
        self._start_times: FloatArray = np.empty(0)
        self._pool: ThreadPoolExecutor | None = None  # helper threads of large buckets
        self._constants: tuple[tuple[float, ...], FloatArray] | None = None
        # threads the fused backend uses: params.threads, at most the usable CPUs
        self.threads = min(self.params.threads, usable_cpus())
        self._end_ok: NDArray[np.bool_] | None = None
        self._thread_scratches: dict[tuple[int, int], tuple[NDArray[Any], ...]] = {}
        self._step_obstacles = 0
        self._witness: FloatArray | None = None
        self._clearance: FloatArray | None = None
        self.detours = detours or DetourParams()
        self.last_goals: GoalSet | None = None
        """The goal of the last chosen candidate (a set of one), for the next step's offer."""
        self.last_detour: Detour | None = None
        """The last chosen candidate's via, if it had one."""
        self._committed_via: tuple[ViaSet, float] | None = None  # via, its environment time
        self._kept_side: tuple[int, int] | None = None  # (obstacle, side) gone round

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

    def detour_horizons(self) -> FloatArray:
        """The horizons [s] beyond ``sampling.horizon_max`` to ask ring predictions for:
        :meth:`DetourParams.extra_horizons` where obstacles are configured and checked, else
        none."""
        env = self.environment
        if not (self.params.check_obstacles and (env.spheres or env.cylinders)):
            return np.zeros(0)
        return self.detours.extra_horizons(self.sampling.horizon_max)

    def two_segment_candidates(
        self,
        start: StartState,
        ring_positions: FloatArray,
        ring_normals: FloatArray,
        horizons: FloatArray,
        rotation: float = 0.0,
        environment_time: float = 0.0,
        ring_velocities: FloatArray | None = None,
    ) -> tuple[DetourBatch, NDArray[np.int8], Primitive] | None:
        """The two-segment candidates :meth:`plan` would offer for these arguments (no
        committed via), for tests and benches: (batch, the first segments' verdicts (V,),
        the second segments (M) by the numpy reference), or None when there are none."""
        horizons = np.asarray(horizons, dtype=np.float64)
        direct = horizons <= self.sampling.horizon_max + 1e-9
        env = self.environment.at(environment_time) if environment_time else self.environment
        with_obstacles = self.params.check_obstacles and bool(env.spheres or env.cylinders)
        kept = self._kept_side
        vias, _ = self._step_vias(
            start, ring_positions[direct], env, environment_time, None, with_obstacles,
            float(horizons.max()),
        )  # fmt: skip
        self._kept_side = kept
        if not len(vias):
            return None
        grid = goal_grid(
            ring_positions, ring_normals, horizons, start.position, self.sampling, self.ring,
            self.vehicle, rotation, ring_velocities,
        )  # fmt: skip
        step = _Step(start, grid, grid, None, env, with_obstacles, environment_time, 0.0)
        first = first_segments(start.position, start.velocity, start.acceleration, vias)
        codes = self._first_codes_numpy(first, -1, step)
        batch = self._detour_batch(step, vias, -1, codes, first)
        if batch is None:
            return None
        g = batch.goals
        assert g is not None
        second = generate(
            batch.p0, batch.v0, batch.a0, g.position, g.velocity, g.acceleration, batch.duration
        )
        return batch, codes, second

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
        committed to by the previous step), checked first; when the last plan went through a
        via, that via is offered with them (module docstring). Horizons beyond
        ``sampling.horizon_max`` (:meth:`detour_horizons`) serve two-segment candidates only.
        ``deadline`` (in the planner's ``clock``, None: no limit) ends the fused backend's
        search (module docstring).
        """
        t0 = self._clock()
        horizons = np.asarray(horizons, dtype=np.float64)
        direct = horizons <= self.sampling.horizon_max + 1e-9
        if not direct.any():
            raise ValueError(
                f"no horizon within sampling.horizon_max ({self.sampling.horizon_max} s)"
            )

        def grid_of(rows: NDArray[np.bool_] | slice) -> GoalGrid:
            return goal_grid(
                ring_positions[rows],
                ring_normals[rows],
                horizons[rows],
                start.position,
                self.sampling,
                self.ring,
                self.vehicle,
                rotation,
                None if ring_velocities is None else ring_velocities[rows],
                fused.grid_factors if self.params.backend == "fused" else None,
            )

        extras = extra_goals if extra_goals is not None and len(extra_goals) else None
        env = self.environment.at(environment_time) if environment_time else self.environment
        with_obstacles = self.params.check_obstacles and bool(env.spheres or env.cylinders)
        vias, committed = self._step_vias(
            start, ring_positions[direct], env, environment_time, extras, with_obstacles,
            float(horizons.max()),
        )  # fmt: skip
        if bool(direct.all()) or not len(vias):
            grid = detour_grid = grid_of(direct)
        else:  # one grid of every horizon; the direct candidates' is its rows (same numbers)
            detour_grid = grid_of(slice(None))
            grid = detour_grid.horizon_rows(direct)
        step = _Step(start, grid, detour_grid, extras, env, with_obstacles, environment_time, t0)
        if self.params.backend == "numpy":
            goals = grid.expand(extras, self._goal_buffers)
            return self._plan_numpy(step, goals, self.stop_safe(goals), vias, committed)
        return self._plan_fused(step, deadline, vias, committed)

    # ---- two-segment candidates (shared by both backends) ----
    def _step_vias(
        self,
        start: StartState,
        ring_positions: FloatArray,
        env: Environment,
        environment_time: float,
        extras: GoalSet | None,
        with_obstacles: bool,
        max_time: float,
    ) -> tuple[ViaSet, int]:
        """This step's vias (reached within ``max_time`` [s], the longest horizon), and the
        index of the committed one among them (−1: none)."""
        if not (self.detours.enabled and with_obstacles):
            self._kept_side = None
            return ViaSet.empty(), -1
        target = ring_positions[ring_positions.shape[0] // 2]
        vias = sample_vias(
            start.position,
            target,
            env,
            self.limits.vehicle_radius + self.limits.obstacle_margin,
            self.detours,
            max_time,
            start.velocity,
        )
        if self._kept_side is not None and self._kept_side[0] not in set(vias.obstacle.tolist()):
            self._kept_side = None  # that obstacle no longer blocks the way
        committed = -1
        if extras is not None and self._committed_via is not None:
            via, at = self._committed_via
            remaining = at - environment_time
            if remaining >= self.detours.min_segment_time:
                moved = dataclasses.replace(via, time=np.array([remaining]))
                vias = ViaSet.concatenate(vias, moved)
                committed = len(vias) - 1
        return vias, committed

    def _detour_batch(
        self,
        step: _Step,
        vias: ViaSet,
        committed: int,
        first_codes: NDArray[np.int8],
        first: FirstSegments,
        build_goals: bool = True,
    ) -> DetourBatch | None:
        """Join every via whose first segment is feasible to its goals (module docstring);
        None when there is none. ``build_goals``: the end states as a goal set too (the
        compiled backend builds them from the grid's factors instead, :func:`fused.pairs_into`)."""
        grid, extras = step.detour_grid, step.extras
        sampled = len(grid)
        ok = np.flatnonzero(first_codes == Outcome.FEASIBLE)
        fresh = ok[ok != committed]
        per_horizon = sampled // grid.horizons.shape[0]
        via_rows, goal_rows = self._pair(fresh, vias.time, grid.horizons, per_horizon)
        incumbent = np.zeros(via_rows.size, dtype=bool)
        if committed >= 0 and bool(first_codes[committed] == Outcome.FEASIBLE):
            # the committed via with the sampled goals, and with the committed goal(s)
            _, g_rows = self._pair(np.array([committed]), vias.time, grid.horizons, per_horizon)
            via_rows = np.concatenate([via_rows, np.full(g_rows.size, committed)])
            goal_rows = np.concatenate([goal_rows, g_rows])
            incumbent = np.concatenate([incumbent, np.zeros(g_rows.size, dtype=bool)])
            if extras is not None:
                room = extras.duration - vias.time[committed] >= self.detours.min_segment_time
                e_rows = np.flatnonzero(room) + sampled
                via_rows = np.concatenate([via_rows, np.full(e_rows.size, committed)])
                goal_rows = np.concatenate([goal_rows, e_rows])
                incumbent = np.concatenate([incumbent, np.ones(e_rows.size, dtype=bool)])
        if via_rows.size == 0:
            return None
        via_rows = via_rows.astype(np.intp)
        goal_rows = goal_rows.astype(np.intp)
        in_grid = goal_rows < sampled  # sampled goals first, then the committed ones
        horizon = np.empty(goal_rows.size)
        horizon[in_grid] = grid.horizons[goal_rows[in_grid] // per_horizon]
        if extras is not None:
            horizon[~in_grid] = extras.duration[goal_rows[~in_grid] - sampled]
        goals = self._pair_goals(step, goal_rows) if build_goals else None
        # row gathers by np.take: the same rows, a third of fancy indexing's time
        t1 = np.take(vias.time, via_rows)
        allowed = np.ones(via_rows.size, dtype=bool)
        if self._kept_side is not None:
            obstacle, side = self._kept_side
            allowed = ~(
                (np.take(vias.obstacle, via_rows) == obstacle)
                & (np.take(vias.side, via_rows) != side)
            )
        return DetourBatch(
            first=first,
            via=via_rows,
            goal_rows=goal_rows,
            in_grid=in_grid,
            goals=goals,
            p0=np.take(vias.position, via_rows, axis=0),
            v0=np.take(vias.velocity, via_rows, axis=0),
            a0=np.take(first.acceleration, via_rows, axis=0),
            duration=horizon - t1,
            start_time=np.ascontiguousarray(t1),
            incumbent=incumbent,
            allowed=allowed,
        )

    def _pair(
        self, fresh: NDArray[np.intp], via_time: FloatArray, horizons: FloatArray, per_horizon: int
    ) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        """(via (M,), goal (M,)) of :func:`pair_goals` for the vias ``fresh`` (indices into
        ``via_time``), by the reference or by its compiled copy (the same pairs)."""
        per_via, min_time = self.detours.goals_per_via, self.detours.min_segment_time
        if self.params.backend == "numpy":
            via_rows, goal_rows = pair_goals(
                via_time[fresh], horizons, per_horizon, per_via, min_time
            )
            return fresh[via_rows], goal_rows
        via = np.empty(fresh.size * per_via, dtype=np.int64)
        goal = np.empty(fresh.size * per_via, dtype=np.int64)
        m = fused.pair_goals_into(
            fresh.astype(np.int64), np.ascontiguousarray(via_time), np.ascontiguousarray(horizons),
            per_horizon, per_via, min_time,
            np.empty(horizons.shape[0], dtype=np.int64), via, goal,
        )  # fmt: skip
        return via[:m].astype(np.intp), goal[:m].astype(np.intp)

    @staticmethod
    def _pair_goals(step: _Step, goal_rows: NDArray[np.intp]) -> GoalSet:
        """The end states of two-segment candidates ``goal_rows`` (indices into the detour
        grid, then into the committed goals; grid rows first)."""
        grid, extras = step.detour_grid, step.extras
        sampled = len(grid)
        in_grid = goal_rows < sampled
        parts = [grid.goals(goal_rows[in_grid])]
        if extras is not None and not bool(in_grid.all()):
            parts.append(extras.take(goal_rows[~in_grid] - sampled))
        return parts[0] if len(parts) == 1 else GoalSet.concatenate(*parts)

    def _detour_rates_and_cost(
        self,
        batch: DetourBatch,
        gamma: FloatArray,
        cost: FloatArray,
        goals: GoalSet,
        rows: NDArray[np.intp] | slice = slice(None),
    ) -> tuple[FloatArray, FloatArray]:
        """(rate jump at the via [rad/s], selection cost) of the two-segment candidates
        ``rows`` (their ``gamma``, ``cost`` and ``goals``)."""
        first = batch.first
        via = batch.via[rows]
        jump = rate_jump(
            self.limits.mass,
            self.limits.damping,
            np.asarray(self.limits.force_offset),
            batch.v0[rows],
            batch.a0[rows],
            first.jerk[via],
            gamma,
        )
        mean = combined_cost(
            first.primitive.cost[via], batch.start_time[rows], cost, batch.duration[rows]
        )
        return jump, self.selection_cost(mean, goals)

    def _first_codes_numpy(
        self, first: FirstSegments, committed: int, step: _Step
    ) -> NDArray[np.int8]:
        """Verdicts (V,) of the first segments: inputs, walls, obstacles (cascade)."""
        v = len(first)
        codes = np.zeros(v, dtype=np.int8)
        fresh = np.arange(v) != committed
        for mask, limits in ((fresh, self.fresh_limits), (~fresh, self.limits)):
            if mask.any():
                codes[mask] = check_inputs(first.primitive.take(mask), limits).outcome
        alive = np.flatnonzero(codes == Outcome.FEASIBLE)
        if alive.size:
            walls = check_walls(
                first.primitive.take(alive),
                self._normals,
                self._offsets,
                self.limits.min_section_time,
            )
            codes[alive] = walls.outcome
            alive = alive[is_feasible(walls.outcome)]
        if alive.size and step.with_obstacles:
            result = check_obstacles(
                first.primitive.take(alive), step.env.spheres, step.env.cylinders, self.limits
            )
            codes[alive] = result.outcome
        return codes

    @staticmethod
    def _first_segments_fused(start: StartState, vias: ViaSet) -> FirstSegments:
        """The compiled counterpart of :func:`first_segments` (the same numbers)."""
        v = len(vias)
        p0, v0, a0 = (
            np.ascontiguousarray(x, dtype=np.float64).reshape(1, 3)
            for x in (start.position, start.velocity, start.acceleration)
        )
        alpha, beta, gamma, acc, jerk = (np.empty((v, 3)) for _ in range(5))
        cost = np.empty(v)
        duration = np.array(vias.time, dtype=np.float64)
        fused.generate_into(
            p0, v0, a0, np.ascontiguousarray(vias.position), np.ascontiguousarray(vias.velocity),
            np.full((v, 3), np.nan), duration, alpha, beta, gamma, cost,
        )  # fmt: skip
        fused.end_acc_jerk_into(p0, v0, a0, alpha, beta, gamma, duration, acc, jerk)
        primitive = Primitive(
            p0=np.repeat(p0, v, axis=0),
            v0=np.repeat(v0, v, axis=0),
            a0=np.repeat(a0, v, axis=0),
            alpha=alpha,
            beta=beta,
            gamma=gamma,
            duration=duration,
            cost=cost,
        )
        return FirstSegments(vias, primitive, acc, jerk)

    def _first_codes_fused(
        self, first: FirstSegments, committed: int, step: _Step, obstacles: tuple[Any, ...]
    ) -> NDArray[np.int8]:
        """The compiled counterpart of :meth:`_first_codes_numpy` (the same verdicts)."""
        v = len(first)
        prim = first.primitive
        alpha, beta, gamma = (np.array(x) for x in (prim.alpha, prim.beta, prim.gamma))
        duration = np.array(prim.duration)
        codes = np.full(v, _UNCHECKED, dtype=np.int8)
        witness = np.empty(v)
        clearance = np.empty(v)
        scratch = self._scratch_for(obstacles)
        p0 = step.start.position.reshape(1, 3)
        v0 = step.start.velocity.reshape(1, 3)
        a0 = step.start.acceleration.reshape(1, 3)
        for rows, limits in (
            (np.flatnonzero(np.arange(v) != committed), self._limit_vector),
            (np.flatnonzero(np.arange(v) == committed), self._incumbent_limit_vector),
        ):
            order = rows.astype(np.int64)
            lo = 0
            while lo < order.size:
                pos = int(
                    fused.check_into(
                        order, lo, order.size, p0, v0, a0, alpha, beta, gamma, duration,
                        limits, *self._plane_arrays, *obstacles, _NO_OFFSET,
                        False, codes, witness, clearance, scratch,
                    )
                )  # fmt: skip
                if pos < 0:
                    break
                lo = pos + 1
        return codes

    def _remember(self, step: _Step, detour: Detour | None) -> None:
        """Keep the chosen via (and its side) for the next step's offer."""
        if detour is None:
            self._committed_via = None
            return
        self._committed_via = (
            ViaSet(
                detour.position.reshape(1, 3).copy(),
                detour.velocity.reshape(1, 3).copy(),
                np.array([detour.time]),
                np.array([detour.obstacle], dtype=np.intp),
                np.array([detour.side], dtype=np.intp),
            ),
            step.environment_time + detour.time,
        )
        self._kept_side = (detour.obstacle, detour.side)

    def stop_safe(self, goals: GoalSet) -> NDArray[np.bool_]:
        """Whether each goal's stop point is inside the walls (N,) (:meth:`inside_walls`: the
        plane products written out, so that both backends agree bit for bit on any CPU)."""
        return self.inside_walls(self.stop_points(goals))

    def warm_up(self) -> float:
        """Compile (or load) the fused kernels and plan twice on a synthetic ring; seconds.

        The two plans (the second offering the first one's goal, as the mission does, or a
        sampled goal where the configured obstacles leave no plan) run exactly the calls of a
        control step, and with detours on, two more round a post half way (the second
        offering the first one's via and goal), so that every kernel specialisation a step
        needs exists afterwards — a kernel's first call in a step would cost it milliseconds.
        Leaves no state behind (``last_goals`` is reset). 0 for numpy.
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
        offered = self.last_goals  # the committed end state of the next step
        if first.status is not PlanStatus.OK or offered is None:  # (obstacles in the way)
            grid = goal_grid(ring, normal, horizons, start.position, self.sampling, self.ring,
                             self.vehicle)  # fmt: skip
            offered = grid.goals(np.array([0]))
        self.plan(start, ring, normal, horizons, 0.5, 1.0, np.zeros((k, 3)), offered)
        if self.detours.enabled:  # and a step with two-segment candidates: a post half way
            post = CylinderObstacle(
                center=(float(centre[0]), float(centre[1])),
                radius=0.05,
                z_range=(float(lower[2]), float(upper[2])),
            )
            probe = Planner(
                self.vehicle, self.limits, dataclasses.replace(self.environment, cylinders=(post,)),
                self.sampling, self.ring, dataclasses.replace(self.params, check_obstacles=True),
                self._clock, self.braking, self.detours,
            )  # fmt: skip
            longer = np.concatenate([horizons, probe.detour_horizons()])
            j = longer.shape[0]
            ring_j, normal_j = np.tile(centre + across, (j, 1)), np.tile([0.0, 1.0, 0.0], (j, 1))
            probe.plan(start, ring_j, normal_j, longer, ring_velocities=np.zeros((j, 3)))
            if probe.last_detour is not None:  # the next step: the committed via, its goal
                probe.plan(start, ring_j, normal_j, longer, 0.5, 0.02, np.zeros((j, 3)),
                           probe.last_goals)  # fmt: skip
        self.last_goals = None
        self.last_detour = None
        self._committed_via = None
        self._kept_side = None
        return time.perf_counter() - t0

    # ---- the numpy reference: every check on every candidate ----
    def _plan_numpy(
        self,
        step: _Step,
        goals: GoalSet,
        safe: NDArray[np.bool_],
        vias: ViaSet,
        committed: int,
    ) -> Plan:
        """Every check on every candidate; the first ``len(step.grid)`` goals are fresh
        (checked against :attr:`fresh_limits`), the rest the committed ones (against
        ``limits``); then every two-segment candidate the same way."""
        start, env, with_obstacles = step.start, step.env, step.with_obstacles
        sampled = len(step.grid)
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
        fresh = np.arange(n) < sampled
        end_ok = end_rate_ok(prim, self.fresh_limits) | ~fresh
        codes[safe & ~end_ok] = Outcome.INFEASIBLE_END_RATE
        self._cascade_numpy(prim, np.flatnonzero(safe & end_ok), fresh, env,
                            with_obstacles, codes, clearance, 0.0)  # fmt: skip
        selection = self.selection_cost(prim.cost, goals)
        batch = None
        if len(vias):
            first = first_segments(start.position, start.velocity, start.acceleration, vias)
            batch = self._detour_batch(
                step, vias, committed, self._first_codes_numpy(first, committed, step), first
            )
        allowed = np.ones(n, dtype=bool)
        second: Primitive | None = None
        if batch is not None:
            m = batch.via.size
            goals_d = batch.goals
            assert goals_d is not None
            second = generate(
                batch.p0, batch.v0, batch.a0, goals_d.position, goals_d.velocity,
                goals_d.acceleration, batch.duration,
            )  # fmt: skip
            jump, d_selection = self._detour_rates_and_cost(
                batch, second.gamma, second.cost, goals_d
            )
            d_codes = np.full(m, Outcome.FEASIBLE, dtype=np.int8)
            d_clearance = np.full(m, np.inf)
            stop_ok = self.stop_safe(goals_d)
            jump_ok = jump <= self.detours.max_rate_jump
            d_codes[~stop_ok] = Outcome.INFEASIBLE_STOP
            d_codes[stop_ok & ~jump_ok] = Outcome.INFEASIBLE_RATE_JUMP
            fresh_rows = ~batch.incumbent
            d_end_ok = end_rate_ok(second, self.fresh_limits) | ~fresh_rows
            d_codes[stop_ok & jump_ok & ~d_end_ok] = Outcome.INFEASIBLE_END_RATE
            alive = np.flatnonzero(stop_ok & jump_ok & d_end_ok)
            for t1 in np.unique(batch.start_time[alive]):
                rows = alive[batch.start_time[alive] == t1]
                self._cascade_numpy(
                    second, rows, fresh_rows, env, with_obstacles, d_codes, d_clearance, float(t1)
                )
            codes = np.concatenate([codes, d_codes])
            clearance = np.concatenate([clearance, d_clearance])
            selection = np.concatenate([selection, d_selection])
            allowed = np.concatenate([allowed, batch.allowed])
        feasible = is_feasible(codes)
        pick = feasible & allowed
        if not pick.any():
            pick = feasible & ~allowed
        alive_all = np.flatnonzero(pick)
        best = int(alive_all[int(np.argmin(selection[alive_all]))]) if alive_all.size else -1
        chosen, goal, detour = None, None, None
        if 0 <= best < n:
            chosen = prim.take([best])
            goal = goals.take([best])
        elif best >= n:
            assert batch is not None and second is not None
            goal, detour = self._detour_choice(step, batch, best - n, second.take([best - n]))
            chosen = detour.first
        return self._result(step, best, goal, chosen, selection, clearance, codes, False,
                            detour, 0 if batch is None else batch.via.size)  # fmt: skip

    def _cascade_numpy(
        self,
        prim: Primitive,
        alive: NDArray[np.intp],
        fresh_rows: NDArray[np.bool_],
        env: Environment,
        with_obstacles: bool,
        codes: NDArray[np.int8],
        clearance: FloatArray,
        start_time: float,
    ) -> None:
        """Inputs → walls → obstacles on the candidates ``alive`` of ``prim``, writing their
        codes and clearances; rows where ``fresh_rows`` are checked against the fresh limits,
        the others against ``limits``; obstacles as ``start_time`` [s] after the plan's start."""
        for stage in ("inputs", "walls", "obstacles"):
            if alive.size == 0:
                break
            sub = prim.take(alive)
            if stage == "inputs":
                fresh = fresh_rows[alive]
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
                obstacle_result = check_obstacles(
                    sub, env.spheres, env.cylinders, self.limits, start_time
                )
                clearance[alive] = obstacle_result.min_clearance
                result = obstacle_result
            codes[alive] = result.outcome
            alive = alive[is_feasible(result.outcome)]

    def _detour_choice(
        self, step: _Step, batch: DetourBatch, row: int, second: Primitive
    ) -> tuple[GoalSet, Detour]:
        """The goal (its whole horizon) and the :class:`Detour` of two-segment row ``row``."""
        v = int(batch.via[row])
        first = batch.first
        vias = first.vias
        jump = rate_jump(
            self.limits.mass, self.limits.damping, np.asarray(self.limits.force_offset),
            batch.v0[row : row + 1], batch.a0[row : row + 1], first.jerk[v : v + 1],
            second.gamma,
        )  # fmt: skip
        detour = Detour(
            position=vias.position[v].copy(),
            velocity=vias.velocity[v].copy(),
            time=float(vias.time[v]),
            obstacle=int(vias.obstacle[v]),
            side=int(vias.side[v]),
            first=first.primitive.take([v]),
            second=second,
            rate_jump=float(jump[0]),
        )
        goal = self._pair_goals(step, batch.goal_rows[row : row + 1])
        return goal, detour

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

    def _end_ok_buffer(self, n: int) -> NDArray[np.bool_]:
        """(n,) bool view of an array kept between steps: the end-rate pre-verdicts."""
        if self._end_ok is None or self._end_ok.shape[0] < n:
            self._end_ok = np.empty(max(n, 1024), dtype=bool)
        return self._end_ok[:n]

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

    def _start_buffers(self, n: int) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """(p0, v0, a0) (n, 3) and start time (n,) views of arrays kept between steps: a start
        state per candidate (the plan's start for direct candidates, the via for second
        segments) and when it is reached [s]. Kept, because a fresh array of that size is a
        fresh mapping whose pages fault in as they are written."""
        if self._starts is None or self._starts.shape[1] < n:
            self._starts = np.empty((3, max(n, 1024), 3))
            self._start_times = np.empty(max(n, 1024))
        return self._starts[0, :n], self._starts[1, :n], self._starts[2, :n], self._start_times[:n]

    def _scratch_for(self, obstacles: tuple[Any, ...]) -> tuple[NDArray[Any], ...]:
        k = obstacles[2].shape[0]
        scratch = self._scratch.get(k)
        if scratch is None:
            scratch = self._scratch[k] = fused.make_scratch(k)
        return scratch

    def _plan_fused(
        self, step: _Step, deadline: float | None, vias: ViaSet, committed: int
    ) -> Plan:
        start, grid, extras, env = step.start, step.grid, step.extras, step.env
        sampled = len(grid)
        n = sampled + (0 if extras is None else len(extras))
        obstacles = fused.obstacle_arrays(
            env.spheres if step.with_obstacles else (),
            env.cylinders if step.with_obstacles else (),
        )
        batch = None
        if len(vias):
            first = self._first_segments_fused(start, vias)
            codes_first = self._first_codes_fused(first, committed, step, obstacles)
            batch = self._detour_batch(step, vias, committed, codes_first, first, False)
        m = 0 if batch is None else batch.via.size
        total = n + m
        alpha, beta, gamma, duration, cost, selection, safe = self._buffers(total)
        p0 = start.position.reshape(1, 3)
        v0 = start.velocity.reshape(1, 3)
        a0 = start.acceleration.reshape(1, 3)
        end_ok = self._end_ok_buffer(total)
        end_ok[sampled:] = True  # the committed end states: checked against the limits
        self._sample(grid, p0, v0, a0, end_ok, duration, alpha, beta, gamma, cost, selection,
                     safe)  # fmt: skip
        if extras is not None:
            duration[sampled:n] = extras.duration
            fused.generate_into(
                p0, v0, a0, np.ascontiguousarray(extras.position, dtype=np.float64),
                np.ascontiguousarray(extras.velocity, dtype=np.float64),
                np.ascontiguousarray(extras.acceleration, dtype=np.float64),
                duration[sampled:n], alpha[sampled:n], beta[sampled:n], gamma[sampled:n],
                cost[sampled:n],
            )  # fmt: skip
            selection[sampled:n] = self.selection_cost(cost[sampled:n], extras)
            fused.stop_safe_into(
                np.ascontiguousarray(extras.position, dtype=np.float64),
                np.ascontiguousarray(extras.velocity, dtype=np.float64),
                self._grid_constants(grid), self._normals, self._offsets, safe[sampled:n],
            )  # fmt: skip
        codes, witness, clearance = self._verdict_buffers(total)
        codes[:] = _UNCHECKED
        lim = self._limit_vector
        starts: tuple[FloatArray, FloatArray, FloatArray] = (p0, v0, a0)
        start_time = _NO_OFFSET
        allowed = None
        if batch is not None:
            jump = self._fused_pairs(step, batch, n, duration, alpha, beta, gamma, cost,
                                     selection, safe)  # fmt: skip
            jump_ok = jump <= self.detours.max_rate_jump
            codes[n:][safe[n:] & ~jump_ok] = Outcome.INFEASIBLE_RATE_JUMP
            safe[n:] &= jump_ok
            fused.end_rates_into(batch.p0, batch.v0, batch.a0, alpha[n:total], beta[n:total],
                                 gamma[n:total], duration[n:total], lim, 0, m,
                                 end_ok[n:total])  # fmt: skip
            end_ok[n:total] |= batch.incumbent
            sp, sv, sa, start_time = self._start_buffers(total)
            starts = (sp, sv, sa)
            for buffer, s0, s1 in zip(starts, (p0, v0, a0), (batch.p0, batch.v0, batch.a0)):
                for k in range(3):  # a column at a time: 4x faster than broadcasting s0
                    buffer[:n, k] = s0[0, k]
                buffer[n:] = s1
            start_time[:n] = 0.0
            start_time[n:] = batch.start_time
            allowed = np.concatenate([np.ones(n, dtype=bool), batch.allowed])
        codes[safe & ~end_ok] = Outcome.INFEASIBLE_END_RATE
        safe &= end_ok
        codes[~safe & (codes == _UNCHECKED)] = Outcome.INFEASIBLE_STOP
        scratch = self._scratch_for(obstacles)

        def check(
            order: NDArray[np.int64],
            lo: int,
            hi: int,
            limits: FloatArray,
            own: tuple[NDArray[Any], ...] | None = None,
        ) -> int:
            return int(
                fused.check_into(
                    order, lo, hi, *starts, alpha, beta, gamma, duration,
                    limits, *self._plane_arrays, *obstacles, start_time,
                    False, codes, witness, clearance, scratch if own is None else own,
                )
            )  # fmt: skip

        self._step_obstacles = obstacles[2].shape[0]

        best = -1
        offered = np.flatnonzero(safe[sampled:n]).astype(np.int64) + sampled
        if batch is not None:
            offered = np.concatenate(
                [offered, n + np.flatnonzero(batch.incumbent & safe[n:]).astype(np.int64)]
            )
        for j in range(offered.size):  # the committed end state(s) first: an incumbent
            if check(offered, j, j + 1, self._incumbent_limit_vector) >= 0 and (
                best < 0 or selection[offered[j]] < selection[best]
            ):
                best = int(offered[j])
        fresh = np.zeros(total, dtype=bool)
        fresh[:sampled] = True
        if batch is not None:
            fresh[n:] = ~batch.incumbent
        pool = fresh & safe
        exhausted = False
        if allowed is None:
            best, exhausted = self._search(check, pool, selection, best, deadline)
        else:
            best, exhausted = self._search(check, pool & allowed, selection, best, deadline)
            if best < 0 and not exhausted:  # the kept side is blocked: the other sides
                best, exhausted = self._search(check, pool & ~allowed, selection, best, deadline)
        chosen, goal, detour = None, None, None
        if 0 <= best < n:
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
        elif best >= n:
            assert batch is not None
            r = best - n
            second = Primitive(
                p0=batch.p0[r : r + 1].copy(),
                v0=batch.v0[r : r + 1].copy(),
                a0=batch.a0[r : r + 1].copy(),
                alpha=alpha[best : best + 1].copy(),
                beta=beta[best : best + 1].copy(),
                gamma=gamma[best : best + 1].copy(),
                duration=duration[best : best + 1].copy(),
                cost=cost[best : best + 1].copy(),
            )
            goal, detour = self._detour_choice(step, batch, r, second)
            chosen = detour.first
        return self._result(step, best, goal, chosen, selection, clearance, codes, exhausted,
                            detour, m)  # fmt: skip

    def _sample(
        self,
        grid: GoalGrid,
        p0: FloatArray,
        v0: FloatArray,
        a0: FloatArray,
        end_ok: NDArray[np.bool_],
        *out: NDArray[Any],
    ) -> None:
        """The grid's candidates into rows ``:len(grid)`` of the step's arrays ``out``
        (duration, alpha, beta, gamma, cost, selection, safe) by :func:`fused.sample_into`,
        and their end-rate pre-verdicts (fresh limits) into ``end_ok`` by
        :func:`fused.end_rates_into`; a large grid is split by horizon over ``threads``
        threads (the same numbers: each candidate is computed alone)."""
        consts = self._grid_constants(grid)
        horizons = grid.horizons.shape[0]
        per_horizon = len(grid) // horizons
        parts = min(self.threads, horizons)
        if len(grid) < _PARALLEL_SAMPLE_MIN:
            parts = 1
        bounds = np.linspace(0, horizons, parts + 1).astype(np.int64)

        def part(j: int) -> None:
            k0, k1 = int(bounds[j]), int(bounds[j + 1])
            i0, i1 = k0 * per_horizon, k1 * per_horizon
            fused.sample_into(
                grid.horizons[k0:k1], grid.tips[k0:k1], grid.directions[k0:k1], grid.speeds,
                grid.thrusts, grid.ring_velocities[k0:k1], grid.angles, consts, p0, v0, a0,
                self._normals, self._offsets, *(a[i0:i1] for a in out),
            )  # fmt: skip
            duration, alpha, beta, gamma = out[:4]
            fused.end_rates_into(p0, v0, a0, alpha, beta, gamma, duration, self._limit_vector,
                                 i0, i1, end_ok)  # fmt: skip

        jobs = [self._helpers().submit(part, j) for j in range(1, parts)]
        part(0)
        for job in jobs:
            job.result()

    def _helpers(self) -> ThreadPoolExecutor:
        """The pool of the planner's ``threads`` − 1 helper threads (made when first needed)."""
        if self._pool is None:
            self._pool = ThreadPoolExecutor(max(self.threads - 1, 1), thread_name_prefix="planner")
        return self._pool

    def _fused_pairs(
        self,
        step: _Step,
        batch: DetourBatch,
        n: int,
        duration: FloatArray,
        alpha: FloatArray,
        beta: FloatArray,
        gamma: FloatArray,
        cost: FloatArray,
        selection: FloatArray,
        safe: NDArray[np.bool_],
    ) -> FloatArray:
        """Second segments, selection costs and stop checks of the two-segment candidates
        into rows ``n:`` of the step's arrays; returns their rate jumps (M,). Grid goals by
        :func:`fused.pairs_into`, the committed ones by the reference's functions (the same
        numbers either way)."""
        m = batch.via.size
        jump = np.empty(m)
        grid = batch.in_grid
        rows = np.flatnonzero(grid)
        first = batch.first
        if rows.size == m:  # every pair on the grid (no committed goal among them)
            lo, hi = n, n + m
            g = step.detour_grid
            fused.pairs_into(
                np.ascontiguousarray(batch.goal_rows, dtype=np.int64), g.horizons, g.tips,
                g.directions, g.speeds, g.thrusts, g.ring_velocities, g.angles,
                self._grid_constants(g), batch.p0, batch.v0, batch.a0, batch.start_time,
                np.take(first.primitive.cost, batch.via), np.take(first.jerk, batch.via, axis=0),
                self._normals, self._offsets,
                duration[lo:hi], alpha[lo:hi], beta[lo:hi], gamma[lo:hi], cost[lo:hi],
                selection[lo:hi], safe[lo:hi], jump,
            )  # fmt: skip
            return jump
        # grid rows come first (see _detour_batch): the rest are the committed goals
        k = rows.size
        if k:
            part = dataclasses.replace(
                batch,
                via=batch.via[:k],
                goal_rows=batch.goal_rows[:k],
                in_grid=batch.in_grid[:k],
                p0=batch.p0[:k],
                v0=batch.v0[:k],
                a0=batch.a0[:k],
                duration=batch.duration[:k],
                start_time=batch.start_time[:k],
            )
            jump[:k] = self._fused_pairs(step, part, n, duration, alpha, beta, gamma, cost,
                                         selection, safe)  # fmt: skip
        lo, hi = n + k, n + m
        goals = self._pair_goals(step, batch.goal_rows[k:])
        via = batch.via[k:]
        fused.explicit_pairs_into(
            batch.p0[k:], batch.v0[k:], batch.a0[k:], batch.start_time[k:],
            np.ascontiguousarray(first.primitive.cost[via]), np.ascontiguousarray(first.jerk[via]),
            np.ascontiguousarray(goals.position), np.ascontiguousarray(goals.velocity),
            np.ascontiguousarray(goals.acceleration), np.ascontiguousarray(goals.duration),
            np.ascontiguousarray(goals.approach_angle, dtype=np.float64),
            self._grid_constants(step.detour_grid), self._normals, self._offsets,
            duration[lo:hi], alpha[lo:hi], beta[lo:hi], gamma[lo:hi], cost[lo:hi],
            selection[lo:hi], safe[lo:hi], jump[k:],
        )  # fmt: skip
        return jump

    def _check_bucket(self, check: _Check, order: NDArray[np.int64], lo: int, hi: int) -> int:
        """Position in ``order`` of the first proven-feasible candidate of ``order[lo:hi]``
        (−1: none), the same as checking it in one go: large buckets are split into
        ``threads`` contiguous parts checked side by side (the kernels release the GIL); a
        part gives up, a chunk at a time, once a part before it has found one, and the first
        part that found one wins."""
        threads = self.threads
        if threads <= 1 or hi - lo < _PARALLEL_MIN:
            return check(order, lo, hi, self._limit_vector)
        bounds = np.linspace(lo, hi, threads + 1).astype(np.int64)
        found = [-1] * threads
        limits = self._limit_vector

        def part(j: int, own: tuple[NDArray[Any], ...]) -> None:
            for a in range(int(bounds[j]), int(bounds[j + 1]), _PARALLEL_CHUNK):
                if any(f >= 0 for f in found[:j]):
                    return  # a cheaper part has one
                b = min(a + _PARALLEL_CHUNK, int(bounds[j + 1]))
                pos = check(order, a, b, limits, own)
                if pos >= 0:
                    found[j] = pos
                    return

        k = self._step_obstacles
        pool = self._helpers()
        jobs = [pool.submit(part, j, self._thread_scratch(j, k)) for j in range(1, threads)]
        found[0] = check(order, lo, int(bounds[1]), limits)
        for job in jobs:
            job.result()
        return next((f for f in found if f >= 0), -1)

    def _thread_scratch(self, thread: int, obstacles: int) -> tuple[NDArray[Any], ...]:
        """Scratch buffers of helper thread ``thread`` for ``obstacles`` obstacles."""
        key = (thread, obstacles)
        scratch = self._thread_scratches.get(key)
        if scratch is None:
            scratch = self._thread_scratches[key] = fused.make_scratch(obstacles)
        return scratch

    def _search(
        self,
        check: _Check,
        pool: NDArray[np.bool_],
        selection: FloatArray,
        best: int,
        deadline: float | None,
    ) -> tuple[int, bool]:
        """The cheapest proven-feasible candidate of ``pool`` that beats ``best`` (ties: the
        lower index, as argmin), checked in cost buckets; (index or ``best``, deadline hit).

        The cheapest ``_FIRST_BUCKET`` are found by a partition (most steps end there); the
        rest are sorted once and checked in slices ``_BUCKET_GROWTH`` times larger each, the
        deadline looked at between them. The candidates are checked in the same sequence as
        one sort of the whole pool would give (ties by index), so the choice is that of
        checking them one by one in cost order.
        """
        bound = selection[best] if best >= 0 else np.inf
        index = np.flatnonzero(pool)
        values = selection[index]
        keep = (values < bound) | ((values == bound) & (index < best))
        cand, values = index[keep], values[keep]
        if not cand.size:
            return best, False
        if cand.size > _FIRST_BUCKET:
            take = values <= np.partition(values, _FIRST_BUCKET - 1)[_FIRST_BUCKET - 1]
            order = _cost_order(cand[take], values[take])
            pos = self._check_bucket(check, order, 0, order.size)
            if pos >= 0:
                return int(order[pos]), False
            cand, values = cand[~take], values[~take]
            if not cand.size:
                return best, False
            if deadline is not None and self._clock() > deadline:
                return best, True
            size = _FIRST_BUCKET * _BUCKET_GROWTH
        else:
            size = _FIRST_BUCKET
        order = _cost_order(cand, values)
        lo = 0
        while lo < order.size:
            if lo and deadline is not None and self._clock() > deadline:
                return best, True
            hi = min(lo + size, order.size)
            pos = self._check_bucket(check, order, lo, hi)
            if pos >= 0:
                return int(order[pos]), False
            lo = hi
            size *= _BUCKET_GROWTH
        return best, False

    def _grid_constants(self, grid: GoalGrid) -> FloatArray:
        """The scalars :func:`companion.planning.fused.sample_into` takes (kept while the
        grid's vehicle constants are those of the last call; the kernels only read them)."""
        key = (grid.tip_length, grid.mass, grid.damping, *grid.force_offset.tolist())
        if self._constants is None or self._constants[0] != key:
            values = np.array(
                [
                    *key,
                    self.params.duration_weight,
                    self.params.angle_weight,
                    *self.stop_model.as_array(),
                ],
                dtype=np.float64,
            )
            self._constants = (key, values)
        return self._constants[1]

    def _result(
        self,
        step: _Step,
        best: int,
        goal: GoalSet | None,
        chosen: Primitive | None,
        selection: FloatArray,
        clearance: FloatArray,
        codes: NDArray[np.int8],
        exhausted: bool,
        detour: Detour | None,
        detour_candidates: int,
    ) -> Plan:
        n = codes.shape[0]
        t0 = step.t0
        checked = codes[codes >= 0]
        counts = count_by_reason(checked)
        self.last_detour = detour
        if best < 0 or chosen is None or goal is None:
            self._remember(step, None)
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
                detour_candidates=detour_candidates,
            )
        self.last_goals = goal
        self._remember(step, detour)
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
            detour=detour,
            detour_candidates=detour_candidates,
        )


@dataclass(frozen=True)
class _Step:
    """What one :meth:`Planner.plan` call works on."""

    start: StartState
    grid: GoalGrid
    """The direct candidates' goals (horizons up to ``sampling.horizon_max``)."""
    detour_grid: GoalGrid
    """The goals two-segment candidates are joined to (every horizon)."""
    extras: GoalSet | None
    env: Environment
    with_obstacles: bool
    environment_time: float
    t0: float


@dataclass(frozen=True)
class DetourBatch:
    """One step's two-segment candidates: M (via, goal) pairs and their second segments'
    start states (the vias), world NED, SI (:meth:`Planner.two_segment_candidates`)."""

    first: FirstSegments
    via: NDArray[np.intp]  # (M,) index into first.vias
    goal_rows: NDArray[np.intp]  # (M,) into the detour grid, then the committed goals
    in_grid: NDArray[np.bool_]  # (M,) a grid goal (these come first)
    goals: GoalSet | None  # (M) the end states, with their whole horizons T (numpy only)
    p0: FloatArray  # (M, 3) second segment's start: the via position [m]
    v0: FloatArray  # (M, 3) [m/s]
    a0: FloatArray  # (M, 3) the first segment's end acceleration [m/s²]
    duration: FloatArray  # (M,) T₂ = T − T₁ [s]
    start_time: FloatArray  # (M,) T₁ [s]
    incumbent: NDArray[np.bool_]  # (M,) the committed via with the committed end state
    allowed: NDArray[np.bool_]  # (M,) on the side kept around its obstacle


_NO_OFFSET = np.zeros(1)
"""``start_time`` of candidates that start with the plan (the obstacles' reference time)."""
