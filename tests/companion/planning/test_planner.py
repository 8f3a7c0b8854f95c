"""The per-step planner: the chosen primitive is feasible, reaches the ring and avoids obstacles."""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import pytest

from companion.control.controller import start_acceleration
from companion.model.environment import Environment, HalfSpace, SphereObstacle
from companion.model.rotations import from_axis_angle
from companion.model.vehicle import HIPPO3
from companion.params import ConfigError
from companion.planning import planner as planner_module
from companion.planning.feasibility import (
    PRE_VERDICTS,
    FeasibilityLimits,
    Outcome,
    check_inputs,
    force,
    force_rate,
    tip_position,
)
from companion.planning.goal_sampler import GoalSamplingParams, GoalSet, RingGeometry, sample_goals
from companion.planning.planner import Planner, PlannerParams, PlanStatus, StartState
from companion.planning.primitive import generate
from companion.tools.bench.planner import benchmark_obstacles
from tests.companion.clocks import TickingClock

LIMITS = FeasibilityLimits.from_vehicle(HIPPO3)
SAMPLING = GoalSamplingParams()


def ring_prediction(centre=(1.0, 2.6, 0.7), velocity=(0.1, 0.0, 0.0), normal=(0.0, 1.0, 0.0)):
    T = SAMPLING.horizons()
    positions = np.asarray(centre) + np.outer(T, velocity)
    normals = np.tile(np.asarray(normal, dtype=float), (len(T), 1))
    return positions, normals, T


def at_rest(p=(1.0, 0.8, 0.7), thrust=1.0):
    """At rest, nose east (towards the ring), pushing with ``thrust`` [N] (> f_min)."""
    heading_east = from_axis_angle([0.0, 0.0, 1.0], np.pi / 2)
    a0 = start_acceleration(np.zeros(3), heading_east, thrust, HIPPO3)
    return StartState(np.asarray(p, dtype=float), np.zeros(3), a0)


def assert_flyable(prim, environment, limits=LIMITS):
    """Thrust, body rate (the bound ‖Ḟ‖/‖F‖, or the roll-free rate ‖F × Ḟ‖/‖F‖², as the
    planner checks it) and walls hold under dense sampling."""
    t = prim.sample_times(2001)
    Fv = force(prim, t, limits.mass, limits.damping, limits.force_offset)
    dF = force_rate(prim, t, limits.mass, limits.damping)
    F = np.linalg.norm(Fv, axis=-1)
    assert F.min() >= limits.f_min - 1e-9 and F.max() <= limits.f_max + 1e-9
    bound = np.linalg.norm(dF, axis=-1) / F
    if limits.rate_check == "bound":
        assert bound.max() <= limits.omega_max + 1e-9
    else:
        rate = np.linalg.norm(np.cross(Fv, dF), axis=-1) / F**2
        assert rate.max() <= limits.omega_max + 1e-9 * (1.0 + bound.max())
    p = prim.position(t)[0]
    lo = np.asarray(environment.tank.lower) + limits.wall_distance
    hi = np.asarray(environment.tank.upper) - limits.wall_distance
    assert np.all(p >= lo - 1e-9) and np.all(p <= hi + 1e-9)
    return p


def test_plan_reaches_the_predicted_ring_with_a_flyable_primitive():
    planner = Planner(HIPPO3, LIMITS)
    positions, normals, T = ring_prediction()
    plan = planner.plan(at_rest(), positions, normals, T)
    assert plan.status is PlanStatus.OK
    assert plan.candidates == SAMPLING.candidate_count
    # the fused backend checks the cheapest first and stops at the first feasible one
    assert sum(plan.counts.values()) == plan.evaluated
    assert 0 < plan.evaluated < plan.candidates
    assert plan.feasible == 1 and not plan.budget_exhausted
    assert plan.calculation_duration > 0
    prim = plan.primitive
    assert prim is not None and len(prim) == 1
    assert_flyable(prim, planner.environment)
    # at the end the nose is at the sampled tip point, inside the ring predicted for that time
    k = int(np.argmin(np.abs(T - plan.horizon)))
    tip = tip_position(
        prim, prim.duration, LIMITS.mass, LIMITS.damping, LIMITS.tip_length, LIMITS.force_offset
    )[0]
    np.testing.assert_allclose(tip, plan.tip, atol=1e-9)
    offset = tip - positions[k]
    assert abs(offset @ normals[k]) < 1e-9
    assert np.linalg.norm(offset) < RingGeometry().inner_radius
    # moving along the ring normal through the ring
    v_end = prim.velocity(prim.duration)[0]
    assert v_end @ normals[k] > 0.0


def test_it_is_the_cheapest_feasible_candidate():
    planner = Planner(HIPPO3, LIMITS, params=PlannerParams(duration_weight=0.0))
    positions, normals, T = ring_prediction()
    plan = planner.plan(at_rest(), positions, normals, T)
    # a planner that may only use the chosen horizon cannot do better
    k = int(np.argmin(np.abs(T - plan.horizon)))
    for other in range(len(T)):
        sub = planner.plan(
            at_rest(),
            positions[other : other + 1],
            normals[other : other + 1],
            T[other : other + 1],
        )
        if sub.status is PlanStatus.OK:
            assert sub.cost >= plan.cost - 1e-12
    assert T[k] == pytest.approx(plan.horizon)


def test_obstacle_on_the_direct_path_is_avoided():
    obstacle = SphereObstacle(center=(1.2, 1.7, 0.7), radius=0.1)
    env = Environment(spheres=(obstacle,))
    planner = Planner(HIPPO3, LIMITS, environment=env)
    positions, normals, T = ring_prediction(velocity=(0.0, 0.0, 0.0))
    plan = planner.plan(at_rest(), positions, normals, T)
    assert plan.status is PlanStatus.OK
    assert plan.counts["INFEASIBLE_OBSTACLES"] > 0
    p = assert_flyable(plan.primitive, env)
    distance = np.linalg.norm(p - np.asarray(obstacle.center), axis=1)
    assert distance.min() >= obstacle.radius + LIMITS.vehicle_radius + LIMITS.obstacle_margin - 1e-6
    assert plan.min_clearance >= LIMITS.obstacle_margin - 1e-9
    # without the obstacle check the planner would have gone straight through it
    free = Planner(HIPPO3, LIMITS, environment=env, params=PlannerParams(check_obstacles=False))
    straight = free.plan(at_rest(), positions, normals, T)
    p_straight = straight.primitive.position(straight.primitive.sample_times(2001))[0]
    assert np.linalg.norm(p_straight - np.asarray(obstacle.center), axis=1).min() < (
        obstacle.radius + LIMITS.vehicle_radius
    )


def test_ring_against_the_wall_gives_no_feasible_plan():
    planner = Planner(HIPPO3, LIMITS)
    positions, normals, T = ring_prediction(centre=(1.0, 3.95, 0.7), velocity=(0, 0, 0))
    plan = planner.plan(at_rest(), positions, normals, T)
    assert plan.status is PlanStatus.NO_FEASIBLE
    assert plan.primitive is None and np.isnan(plan.cost)
    assert plan.counts["FEASIBLE"] == 0
    # the pass and the stop behind the ring would reach the wall: the cheap stop check says so
    assert plan.counts["INFEASIBLE_STOP"] > 0


def test_starting_without_thrust_is_infeasible_at_t0():
    """Neutrally buoyant at rest with no thrust: F(0) = 0 < f_min, the attitude is undefined.
    Every candidate turns the thrust axis from nothing, ‖Ḟ(0)‖ > ω‖F(0)‖ = 0: the end-rate
    pre-verdict at t = 0 rejects them all before the checks; checked, each is infeasible."""
    planner = Planner(HIPPO3, LIMITS)
    positions, normals, T = ring_prediction()
    start = at_rest(thrust=0.0)
    plan = planner.plan(start, positions, normals, T)
    assert plan.status is PlanStatus.NO_FEASIBLE
    assert plan.counts["INFEASIBLE_END_RATE"] == plan.candidates
    goals = sample_goals(positions, normals, T, start.position, planner.sampling, planner.ring,
                         planner.vehicle)  # fmt: skip
    prim = generate(start.position, start.velocity, start.acceleration, goals.position,
                    goals.velocity, goals.acceleration, goals.duration)  # fmt: skip
    result = check_inputs(prim, planner.fresh_limits)
    assert np.all(result.outcome >= Outcome.INFEASIBLE_RATES)  # every one proven infeasible
    assert np.any(result.outcome == Outcome.INFEASIBLE_THRUST_LOW)


def test_bad_start_state_is_a_clear_error():
    with pytest.raises(ValueError, match="start velocity must be 3 finite numbers"):
        StartState(np.zeros(3), np.array([np.nan, 0, 0]), np.zeros(3))


def test_numpy_backend_checks_every_candidate():
    planner = Planner(HIPPO3, LIMITS, params=PlannerParams(backend="numpy"))
    positions, normals, T = ring_prediction()
    plan = planner.plan(at_rest(), positions, normals, T)
    assert plan.evaluated == plan.candidates == sum(plan.counts.values())
    assert plan.feasible > 1


def _random_problem(rng):
    """A start somewhere in the tank, moving, pushing; a ring ahead; maybe obstacles."""
    # at rest or gliding towards the ring (north), nose east-ish, pushing 1–3 N
    rest = at_rest(tuple(rng.uniform([0.5, 0.5, 0.4], [1.5, 1.0, 1.1])), rng.uniform(1.0, 3.0))
    start = StartState(rest.position, np.array([0.0, rng.uniform(0.0, 0.15), 0.0]),
                       rest.acceleration)  # fmt: skip
    centre = np.clip(
        rest.position + rng.uniform([-0.3, 1.0, -0.2], [0.3, 1.5, 0.2]), 0.45, [1.55, 2.5, 1.05]
    )
    normal = np.array([rng.uniform(-0.3, 0.3), 1.0, rng.uniform(-0.3, 0.3)])
    velocity = rng.uniform(-0.2, 0.2, size=3)
    positions, normals, T = ring_prediction(tuple(centre), tuple(velocity), tuple(normal))
    normals = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    env = benchmark_obstacles(rng, int(rng.integers(0, 3)))
    if rng.random() < 0.5:  # a sloping extra wall: general planes in the wall check
        env = dataclasses.replace(env, half_spaces=(HalfSpace((0.2, 1.0, 0.1), 3.6),))
    return start, positions, normals, T, np.tile(velocity, (len(T), 1)), env


def test_the_random_problems_cover_plans_and_failures():
    """The equivalence below is only worth something if it meets both outcomes."""
    statuses = []
    for seed in range(16):
        start, positions, normals, T, velocities, env = _random_problem(np.random.default_rng(seed))
        planner = Planner(HIPPO3, LIMITS, environment=env)
        statuses.append(planner.plan(start, positions, normals, T, 0.3, 0.0, velocities).status)
    assert statuses.count(PlanStatus.OK) >= 5 and statuses.count(PlanStatus.NO_FEASIBLE) >= 5


@pytest.mark.parametrize(
    ("seed", "rate_check"), [(s, "bound") for s in range(16)] + [(s, "exact") for s in range(8)]
)
def test_fused_and_numpy_backends_choose_the_same_candidate(seed, rate_check):
    rng = np.random.default_rng(seed)
    start, positions, normals, T, velocities, env = _random_problem(rng)
    limits = dataclasses.replace(LIMITS, rate_check=rate_check)
    plans = []
    for backend in ("numpy", "fused"):
        planner = Planner(HIPPO3, limits, environment=env, params=PlannerParams(backend=backend))
        first = planner.plan(start, positions, normals, T, 0.3, 0.0, velocities)
        # the next step offers the committed end state besides the sampled ones
        extra = planner.last_goals if first.status is PlanStatus.OK else None
        plans.append(
            (first, planner.plan(start, positions, normals, T, 1.1, 0.5, velocities, extra))
        )
    for reference, fast in zip(*plans):
        assert fast.status is reference.status
        assert fast.candidates == reference.candidates
        assert fast.evaluated <= reference.evaluated
        if reference.status is PlanStatus.OK:
            assert fast.cost == pytest.approx(reference.cost, rel=1e-12)
            assert fast.horizon == reference.horizon
            np.testing.assert_array_equal(fast.tip, reference.tip)
            np.testing.assert_allclose(
                fast.primitive.alpha, reference.primitive.alpha, rtol=1e-12, atol=1e-12
            )
            if np.isfinite(reference.min_clearance):
                assert fast.min_clearance == pytest.approx(reference.min_clearance, abs=1e-9)
        # the candidates the fused search checked got the reference's verdicts
        for name, count in fast.counts.items():
            assert count <= reference.counts[name] or name == "FEASIBLE"


def test_deadline_returns_the_best_found_so_far():
    positions, normals, T = ring_prediction(velocity=(0.0, 0.0, 0.0))
    unlimited = Planner(HIPPO3, LIMITS)
    best = unlimited.plan(at_rest(), positions, normals, T)
    assert best.status is PlanStatus.OK and not best.budget_exhausted
    committed = unlimited.last_goals
    assert isinstance(committed, GoalSet)
    # every clock reading is 1 s later: the deadline has passed once the first bucket is done
    planner = Planner(HIPPO3, LIMITS, clock=TickingClock(1.0))
    hurried = planner.plan(at_rest(), positions, normals, T, deadline=0.5)
    pre_verdicts = sum(hurried.counts[o.name] for o in PRE_VERDICTS)
    assert hurried.evaluated <= 256 + pre_verdicts
    assert hurried.budget_exhausted == (hurried.status is PlanStatus.NO_FEASIBLE)
    # a feasible committed end state is checked first: the hurried plan flies at least that
    later = dataclasses.replace(committed, duration=committed.duration * 1.2)
    rushed = planner.plan(at_rest(), positions, normals, T, extra_goals=later, deadline=0.5)
    offered = Planner(HIPPO3, LIMITS, params=PlannerParams(backend="numpy"))
    reference = offered.plan(at_rest(), positions, normals, T, extra_goals=later)
    assert rushed.status is PlanStatus.OK
    assert reference.cost <= rushed.cost
    assert rushed.cost <= offered.selection_cost(np.array([_cost_of(later)]), later)[0] * (
        1 + 1e-12
    )


def _cost_of(goals):
    """Min-jerk cost J of the single goal from the test's start state."""
    s = at_rest()
    prim = generate(s.position, s.velocity, s.acceleration, goals.position, goals.velocity,
                    goals.acceleration, goals.duration)  # fmt: skip
    return float(prim.cost[0])


def test_backend_is_validated():
    with pytest.raises(ConfigError, match=r"planner\.backend must be one of fused, numpy"):
        PlannerParams.from_mapping({"backend": "cuda"})


@pytest.mark.parametrize("backend", ["fused", "numpy"])
def test_fresh_candidates_keep_the_rate_headroom_with_the_exact_rate(backend):
    """The headroom applies to the roll-free rate as to the bound: a fresh plan keeps
    0.85 ω_max, the committed end state is re-checked against ω_max itself."""
    exact = dataclasses.replace(LIMITS, rate_check="exact")
    planner = Planner(HIPPO3, exact, params=PlannerParams(backend=backend))
    fresh = planner.fresh_limits
    assert fresh.rate_check == "exact"
    assert fresh.omega_max == pytest.approx(planner.params.rate_headroom * LIMITS.omega_max)
    positions, normals, T = ring_prediction()
    plan = planner.plan(at_rest(), positions, normals, T)
    assert plan.status is PlanStatus.OK and plan.primitive is not None
    assert_flyable(plan.primitive, planner.environment, fresh)
    again = planner.plan(at_rest(), positions, normals, T, 0.5, 0.0, None, planner.last_goals)
    assert again.status is PlanStatus.OK and again.primitive is not None
    assert_flyable(again.primitive, planner.environment, exact)


@pytest.mark.parametrize("seed", range(6))
def test_large_buckets_on_several_threads_choose_what_one_thread_chooses(seed, monkeypatch):
    """Buckets of 4,096 candidates and more are split over threads; the first part with a
    feasible candidate wins, which is the candidate one thread finds first."""
    from companion.tools.bench.replan import large_sampling

    monkeypatch.setattr(planner_module, "usable_cpus", lambda: 8)  # three parts on any machine

    sampling = large_sampling(SAMPLING)
    start, positions, normals, T, velocities, env = _random_problem(np.random.default_rng(seed))
    plans = {}
    for threads in (1, 3):
        planner = Planner(HIPPO3, LIMITS, environment=env, sampling=sampling,
                          params=PlannerParams(threads=threads))  # fmt: skip
        plans[threads] = planner.plan(start, positions, normals, T, 0.3, 0.0, velocities)
    one, three = plans[1], plans[3]
    assert three.status is one.status
    if one.status is PlanStatus.OK:
        assert three.cost == one.cost
        np.testing.assert_array_equal(three.tip, one.tip)
        np.testing.assert_array_equal(three.primitive.alpha, one.primitive.alpha)
    else:  # nothing feasible: every candidate checked either way
        assert three.evaluated == one.evaluated == one.candidates
        assert three.counts == one.counts


@pytest.mark.parametrize("threads", [2, 3, 4])
def test_a_large_grid_sampled_on_several_threads_is_the_grid_of_one_thread(threads, monkeypatch):
    """The grid is split by horizon over the threads: every number (end states, jerk
    coefficients, costs, stop checks) is the one thread's, bit for bit, for any split."""
    from companion.planning.goal_sampler import goal_grid
    from companion.tools.bench.replan import large_sampling

    monkeypatch.setattr(planner_module, "usable_cpus", lambda: 8)  # the split, on any machine
    sampling = large_sampling(SAMPLING)
    start, positions, normals, T, velocities, env = _random_problem(np.random.default_rng(7))
    out = {}
    for n in (1, threads):
        planner = Planner(HIPPO3, LIMITS, environment=env, sampling=sampling,
                          params=PlannerParams(threads=n))  # fmt: skip
        grid = goal_grid(positions, normals, T, start.position, sampling, planner.ring,
                         planner.vehicle, 0.4, velocities)  # fmt: skip
        assert len(grid) >= 8192  # large enough to be split
        size = len(grid)
        rows = [np.full((size, 3), np.nan) for _ in range(3)]
        arrays = [np.full(size, np.nan), *rows, np.full(size, np.nan), np.full(size, np.nan),
                  np.zeros(size, dtype=bool)]  # fmt: skip
        p0, v0, a0 = (x.reshape(1, 3) for x in (start.position, start.velocity,
                                                start.acceleration))  # fmt: skip
        end_ok = np.zeros(size, dtype=bool)
        planner._sample(grid, p0, v0, a0, end_ok, *arrays)
        out[n] = [*arrays, end_ok]
    assert not np.isnan(out[1][4]).any()  # every candidate written
    for one, many in zip(out[1], out[threads], strict=True):
        np.testing.assert_array_equal(many, one)


def test_the_parallel_buckets_are_met():
    """The test above is only worth something if its problems reach the split buckets."""
    from companion.tools.bench.replan import large_sampling

    reached = 0
    for seed in range(6):
        start, positions, normals, T, velocities, env = _random_problem(np.random.default_rng(seed))
        planner = Planner(HIPPO3, LIMITS, env, sampling=large_sampling(SAMPLING))
        reached += planner.plan(start, positions, normals, T, 0.3, 0.0, velocities).evaluated > (
            256 + 1024 + 2048
        )
    assert reached >= 2


def test_the_threads_are_at_most_the_cpus_the_process_may_run_on(monkeypatch):
    """The systemd unit pins the service to one core: one thread there, the configured
    number where the CPUs are."""
    monkeypatch.setattr(planner_module, "usable_cpus", lambda: 1)
    assert Planner(HIPPO3, LIMITS, params=PlannerParams(threads=2)).threads == 1
    monkeypatch.setattr(planner_module, "usable_cpus", lambda: 4)
    assert Planner(HIPPO3, LIMITS, params=PlannerParams(threads=2)).threads == 2
    assert Planner(HIPPO3, LIMITS, params=PlannerParams(threads=8)).threads == 4
    monkeypatch.undo()
    assert 1 <= planner_module.usable_cpus() <= (os.cpu_count() or 1)


def test_threads_are_validated():
    for bad in (0, 65, 1.5, True):
        with pytest.raises(ConfigError, match=r"planner\.threads"):
            PlannerParams(threads=bad)
