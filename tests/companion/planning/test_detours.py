"""Two-segment candidates in the planner: sound, the same in both backends, sticking to a side."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from companion.model.environment import CylinderObstacle, Environment, SphereObstacle
from companion.model.vehicle import HIPPO3
from companion.planning import fused
from companion.planning.collision import check_candidates
from companion.planning.feasibility import (
    FeasibilityLimits,
    Outcome,
    force,
    force_rate,
)
from companion.planning.goal_sampler import GoalSamplingParams, goal_grid
from companion.planning.planner import Planner, PlannerParams, PlanStatus, StartState
from companion.planning.via_sampler import LEFT, RIGHT, DetourParams
from tests.companion import reference_checks as ref

LIMITS = FeasibilityLimits.from_vehicle(HIPPO3)
SAMPLING = GoalSamplingParams()
M, D, FB = LIMITS.mass, LIMITS.damping, np.asarray(LIMITS.force_offset)


def start_state(position=(1.0, 0.5, 0.75), speed=0.0, thrust=4.0):
    """Heading +y (east) at ``speed`` [m/s], pushing ``thrust`` [N] along it."""
    v = np.array([0.0, speed, 0.0])
    a = (np.array([0.0, thrust, 0.0]) - D * v - FB) / M
    return StartState(np.asarray(position, dtype=float), v, a)


def ring_at(centre=(1.0, 3.0, 0.75), velocity=(0.0, 0.0, 0.0), planner=None):
    """The prediction for the direct horizons and the longer ones of two-segment candidates."""
    extra = planner.detour_horizons() if planner is not None else np.zeros(0)
    T = np.concatenate([SAMPLING.horizons(), extra])
    positions = np.asarray(centre) + np.outer(T, velocity)
    normals = np.tile([0.0, 1.0, 0.0], (len(T), 1))
    return positions, normals, T, np.tile(np.asarray(velocity, dtype=float), (len(T), 1))


def post(x=1.0, y=1.75, radius=0.08, velocity=(0.0, 0.0, 0.0)):
    return CylinderObstacle(center=(x, y), radius=radius, z_range=(0.0, 1.5), velocity=velocity)


def assert_segment_flyable(prim, env, start_time=0.0, limits=LIMITS, samples=4001):
    """Dense sampling of one segment: thrust, the rate bound, walls, obstacle clearance with
    the obstacles where they are ``start_time`` [s] after the plan's start."""
    t = prim.sample_times(samples)
    F = force(prim, t, M, D, FB)
    f = np.linalg.norm(F, axis=-1)
    assert f.min() >= limits.f_min - 1e-9 and f.max() <= limits.f_max + 1e-9
    rate = np.linalg.norm(force_rate(prim, t, M, D), axis=-1) / f
    assert rate.max() <= limits.omega_max + 1e-9
    p = prim.position(t)
    lo = np.asarray(env.tank.lower) + limits.wall_distance
    hi = np.asarray(env.tank.upper) - limits.wall_distance
    assert np.all(p >= lo - 1e-9) and np.all(p <= hi + 1e-9)
    moved = env.at(start_time)
    clearance = ref.obstacle_clearance(prim, moved.spheres, moved.cylinders, limits.vehicle_radius)
    assert clearance.min() >= limits.obstacle_margin - 1e-9


def test_a_post_on_the_line_is_passed_by_a_two_segment_plan():
    env = Environment(cylinders=(post(),))
    direct_only = Planner(HIPPO3, LIMITS, env, detours=DetourParams(enabled=False))
    planner = Planner(HIPPO3, LIMITS, env)
    positions, normals, T, velocities = ring_at(planner=planner)
    blocked = direct_only.plan(start_state(), positions, normals, T, ring_velocities=velocities)
    assert blocked.status is PlanStatus.NO_FEASIBLE and blocked.detour is None
    plan = planner.plan(start_state(), positions, normals, T, ring_velocities=velocities)
    assert plan.status is PlanStatus.OK and plan.detour is not None
    assert plan.detour_candidates > 0 and plan.candidates > blocked.candidates
    d = plan.detour
    assert plan.primitive is d.first and d.side in (LEFT, RIGHT)
    assert plan.horizon == pytest.approx(d.time + float(d.second.duration[0]), abs=1e-12)
    # continuous in position, velocity and acceleration at the via; the rate jump bounded
    T1 = d.first.duration
    for a, b in (
        (d.first.position(T1), d.second.position(np.zeros(1))),
        (d.first.velocity(T1), d.second.velocity(np.zeros(1))),
        (d.first.acceleration(T1), d.second.acceleration(np.zeros(1))),
    ):
        np.testing.assert_allclose(a, b, atol=1e-9)
    np.testing.assert_allclose(d.first.position(T1)[0], d.position, atol=1e-9)
    assert d.rate_jump <= planner.detours.max_rate_jump
    assert_segment_flyable(d.first, env)
    assert_segment_flyable(d.second, env, d.time)
    # it ends where the ring is predicted for its whole horizon
    assert np.linalg.norm(plan.tip - positions[np.argmin(np.abs(T - plan.horizon))]) < 0.2


def test_no_detour_where_the_line_is_free_and_nothing_extra_to_pay():
    env = Environment(cylinders=(post(x=1.9),))
    planner = Planner(HIPPO3, LIMITS, env)
    positions, normals, T, velocities = ring_at(planner=planner)
    plan = planner.plan(start_state(speed=0.3), positions, normals, T, ring_velocities=velocities)
    assert plan.status is PlanStatus.OK
    assert plan.detour is None and plan.detour_candidates == 0
    assert plan.candidates == SAMPLING.candidate_count  # the longer horizons unused


def _blocked_problem(rng):
    """A start, a ring ahead, and a post or a (drifting) ball near the straight line."""
    start = start_state(tuple(rng.uniform([0.7, 0.4, 0.5], [1.3, 0.7, 1.0])), rng.uniform(0.0, 0.5))
    centre = start.position + np.array([rng.uniform(-0.3, 0.3), rng.uniform(2.0, 2.6),
                                        rng.uniform(-0.15, 0.15)])  # fmt: skip
    velocity = rng.uniform(-0.05, 0.05, 3) if rng.random() < 0.5 else np.zeros(3)
    point = start.position + rng.uniform(0.4, 0.6) * (centre - start.position)
    offset = rng.uniform(-0.15, 0.15)
    if rng.random() < 0.5:
        env = Environment(cylinders=(post(point[0] + offset, point[1], rng.uniform(0.05, 0.08)),))
    else:
        drift = tuple(rng.uniform(-0.05, 0.05, 3))
        ball = SphereObstacle(center=(point[0] + offset, point[1], point[2]),
                              radius=rng.uniform(0.06, 0.12), velocity=drift)  # fmt: skip
        env = Environment(spheres=(ball,))
    return start, centre, velocity, env


@pytest.mark.parametrize("seed", range(12))
def test_fused_and_numpy_backends_choose_the_same_two_segment_candidate(seed):
    start, centre, velocity, env = _blocked_problem(np.random.default_rng(seed))
    runs = []
    for backend in ("numpy", "fused"):
        planner = Planner(HIPPO3, LIMITS, env, params=PlannerParams(backend=backend))
        positions, normals, T, velocities = ring_at(centre, velocity, planner)
        first = planner.plan(start, positions, normals, T, 0.3, 0.0, velocities)
        extra = planner.last_goals if first.status is PlanStatus.OK else None
        # the next step offers the committed end state and via (0.1 s later)
        second = planner.plan(start, positions, normals, T, 1.1, 0.1, velocities, extra)
        runs.append((first, second))
    for reference, fast in zip(*runs):
        assert fast.status is reference.status
        assert fast.candidates == reference.candidates
        assert fast.detour_candidates == reference.detour_candidates
        if reference.status is PlanStatus.OK:
            assert fast.cost == reference.cost
            assert fast.horizon == reference.horizon
            np.testing.assert_array_equal(fast.tip, reference.tip)
            assert (fast.detour is None) == (reference.detour is None)
            if reference.detour is not None:
                assert fast.detour.time == reference.detour.time
                assert fast.detour.side == reference.detour.side
                np.testing.assert_array_equal(fast.detour.position, reference.detour.position)
                np.testing.assert_allclose(
                    fast.detour.second.alpha, reference.detour.second.alpha, rtol=0, atol=0
                )


def test_the_random_blocked_problems_meet_detours():
    """The equivalence above is only worth something if detours are chosen in it."""
    chosen = 0
    for seed in range(12):
        start, centre, velocity, env = _blocked_problem(np.random.default_rng(seed))
        planner = Planner(HIPPO3, LIMITS, env)
        positions, normals, T, velocities = ring_at(centre, velocity, planner)
        plan = planner.plan(start, positions, normals, T, 0.3, 0.0, velocities)
        chosen += plan.detour is not None
    assert chosen >= 3


def test_the_committed_via_is_kept_and_so_is_its_side():
    env = Environment(cylinders=(post(x=1.03),))
    planner = Planner(HIPPO3, LIMITS, env)
    positions, normals, T, velocities = ring_at(planner=planner)
    first = planner.plan(start_state(speed=0.2), positions, normals, T, 0.0, 0.0, velocities)
    assert first.detour is not None
    side = first.detour.side
    # re-planned from the same state 0.1 s later, with other sampling patterns: the committed
    # via (now 0.1 s nearer) is offered again and bounds the search; the side does not flip
    later = planner.plan(start_state(speed=0.2), positions, normals, T, 2.0, 0.1, velocities,
                         planner.last_goals)  # fmt: skip
    assert later.status is PlanStatus.OK and later.detour is not None
    assert later.detour.side == side
    # the committed via, joined to the sampled end states and to the committed one
    assert later.detour_candidates > first.detour_candidates


def test_a_kept_side_that_is_not_feasible_is_given_up():
    """A post beside the wall: no way round on the wall's side; keeping it finds nothing, so
    the other side is searched."""
    env = Environment(cylinders=(post(x=0.5),))
    planner = Planner(HIPPO3, LIMITS, env)
    positions, normals, T, velocities = ring_at((0.5, 3.0, 0.75), planner=planner)
    start = start_state((0.5, 0.5, 0.75), speed=0.2)
    wall_side = RIGHT  # heading east, right is south: x < 0.5, towards the wall x = 0
    planner._kept_side = (0, wall_side)  # as if the last plans had gone round that way
    plan = planner.plan(start, positions, normals, T, 0.0, 0.0, velocities)
    assert plan.status is PlanStatus.OK and plan.detour is not None
    assert plan.detour.side == LEFT
    assert planner._kept_side == (0, LEFT)


def test_a_kept_side_is_not_left_for_a_cheaper_one():
    """With the side kept, candidates round the other side are checked only if none is
    feasible on it: the result is the cheapest on the kept side, not the cheapest overall."""
    env = Environment(cylinders=(post(x=1.03),))
    free = Planner(HIPPO3, LIMITS, env)
    positions, normals, T, velocities = ring_at(planner=free)
    best = free.plan(start_state(speed=0.2), positions, normals, T, 0.0, 0.0, velocities)
    assert best.detour is not None
    other = RIGHT if best.detour.side == LEFT else LEFT
    for backend in ("numpy", "fused"):
        planner = Planner(HIPPO3, LIMITS, env, params=PlannerParams(backend=backend))
        planner._kept_side = (0, other)
        plan = planner.plan(start_state(speed=0.2), positions, normals, T, 0.0, 0.0, velocities)
        assert plan.status is PlanStatus.OK
        if plan.detour is not None:
            assert plan.detour.side == other
            assert plan.cost >= best.cost


def _second_segments(seed):
    """Many two-segment candidates of a random blocked problem (the numpy reference)."""
    rng = np.random.default_rng(seed)
    start, centre, velocity, env = _blocked_problem(rng)
    planner = Planner(HIPPO3, LIMITS, env, detours=DetourParams(goals_per_via=700))
    positions, normals, T, velocities = ring_at(centre, velocity, planner)
    out = planner.two_segment_candidates(start, positions, normals, T, 0.3, 0.0, velocities)
    return planner, env, out


def test_compiled_and_numpy_checks_agree_on_20000_second_segments():
    total = 0
    feasible = 0
    for seed in range(40):
        planner, env, out = _second_segments(seed)
        if out is None:
            continue
        batch, _, second = out
        for t1 in np.unique(batch.start_time):
            rows = np.flatnonzero(batch.start_time == t1)
            sub = second.take(rows)
            reference = check_candidates(sub, env, planner.fresh_limits, float(t1))
            codes, _, clearance = fused.check_primitive(
                sub, env, planner.fresh_limits, start_time=float(t1)
            )
            np.testing.assert_array_equal(codes, reference.outcome)
            finite = np.isfinite(reference.obstacles.min_clearance)
            np.testing.assert_allclose(
                clearance[finite], reference.obstacles.min_clearance[finite], rtol=0, atol=1e-12
            )
            total += rows.size
            feasible += int(np.count_nonzero(codes == Outcome.FEASIBLE))
        if total >= 20_000:
            break
    assert total >= 20_000 and feasible > 100


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1))
def test_two_segment_candidates_proven_feasible_are_feasible_under_dense_sampling(seed):
    planner, env, out = _second_segments(seed)
    if out is None:
        return
    batch, first_codes, second = out
    first = batch.first
    for v in np.flatnonzero(first_codes == Outcome.FEASIBLE):
        assert_segment_flyable(first.primitive.take([v]), env, limits=planner.fresh_limits,
                               samples=1001)  # fmt: skip
    rng = np.random.default_rng(seed)
    for t1 in np.unique(batch.start_time):
        rows = np.flatnonzero(batch.start_time == t1)
        sub = second.take(rows)
        codes, _, _ = fused.check_primitive(sub, env, planner.fresh_limits, start_time=float(t1))
        proven = np.flatnonzero(codes == Outcome.FEASIBLE)
        for i in rng.permutation(proven)[:20]:
            assert_segment_flyable(sub.take([i]), env, float(t1), planner.fresh_limits, 1001)


def test_after_the_warm_up_a_blocked_step_compiles_nothing():
    """The service warms the planner up before arming; a step with two-segment candidates
    (per-candidate starts and start times, the pairing kernel) must find every kernel
    specialisation it needs already there (a compile would stall the loop for seconds)."""
    env = Environment(cylinders=(post(),))
    planner = Planner(HIPPO3, LIMITS, env)
    planner.warm_up()
    kernels = (
        fused.sample_into, fused.generate_into, fused.check_into, fused.pairs_into,
        fused.end_rates_into, fused.pair_goals_into, fused.end_acc_jerk_into,
        fused.explicit_pairs_into, fused.stop_safe_into,
    )  # fmt: skip
    assert all(k.signatures for k in kernels), [k for k in kernels if not k.signatures]
    before = {k: len(k.signatures) for k in kernels}
    positions, normals, T, velocities = ring_at(planner=planner)
    plan = planner.plan(start_state(speed=0.3), positions, normals, T, 0.0, 0.0, velocities)
    later = planner.plan(start_state(speed=0.3), positions, normals, T, 1.0, 0.1, velocities,
                         planner.last_goals)  # fmt: skip
    assert plan.detour_candidates > 0 and later.detour_candidates > 0
    assert {k: len(k.signatures) for k in kernels} == before


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1))
def test_the_compiled_first_segments_pairs_and_stop_checks_are_the_references_numbers(seed):
    """The fused backend's first segments (:func:`fused.end_acc_jerk_into`), the committed
    goals joined to a via (:func:`fused.explicit_pairs_into`) and the stop check of given end
    states (:func:`fused.stop_safe_into`) against the numpy functions, bit for bit."""
    from companion.planning.two_segment import combined_cost, first_segments, rate_jump

    rng = np.random.default_rng(seed)
    start, centre, velocity, env = _blocked_problem(rng)
    planner = Planner(HIPPO3, LIMITS, env)
    positions, normals, T, velocities = ring_at(centre, velocity, planner)
    batch, _, second = planner.two_segment_candidates(start, positions, normals, T, 0.3, 0.0,
                                                      velocities)  # fmt: skip
    vias = batch.first.vias
    ref = first_segments(start.position, start.velocity, start.acceleration, vias)
    fast = planner._first_segments_fused(start, vias)
    for name in ("alpha", "beta", "gamma", "duration", "cost", "p0", "v0", "a0"):
        np.testing.assert_array_equal(getattr(fast.primitive, name), getattr(ref.primitive, name))
    np.testing.assert_array_equal(fast.acceleration, ref.acceleration)
    np.testing.assert_array_equal(fast.jerk, ref.jerk)
    # some pairs, their end states given explicitly (as committed goals are)
    rows = rng.choice(batch.via.size, min(batch.via.size, 300), replace=False)
    goals = batch.goals.take(rows)
    m = rows.size
    grid = goal_grid(positions, normals, T, start.position, planner.sampling, planner.ring,
                     planner.vehicle)  # fmt: skip
    consts = planner._grid_constants(grid)
    out = [np.empty(m), *(np.empty((m, 3)) for _ in range(3)), np.empty(m), np.empty(m)]
    safe, jump = np.empty(m, dtype=bool), np.empty(m)
    via = batch.via[rows]
    fused.explicit_pairs_into(
        np.ascontiguousarray(batch.p0[rows]), np.ascontiguousarray(batch.v0[rows]),
        np.ascontiguousarray(batch.a0[rows]), np.ascontiguousarray(batch.start_time[rows]),
        np.ascontiguousarray(ref.primitive.cost[via]), np.ascontiguousarray(ref.jerk[via]),
        goals.position, goals.velocity, goals.acceleration, goals.duration,
        goals.approach_angle, consts, planner._normals, planner._offsets, *out, safe, jump,
    )  # fmt: skip
    duration, alpha, beta, gamma, cost, selection = out
    sec = second.take(rows)
    np.testing.assert_array_equal(duration, batch.duration[rows])
    for name, got in (("alpha", alpha), ("beta", beta), ("gamma", gamma), ("cost", cost)):
        np.testing.assert_array_equal(got, getattr(sec, name))
    mean = combined_cost(ref.primitive.cost[via], batch.start_time[rows], sec.cost,
                         batch.duration[rows])  # fmt: skip
    np.testing.assert_array_equal(selection, planner.selection_cost(mean, goals))
    np.testing.assert_array_equal(safe, planner.stop_safe(goals))
    np.testing.assert_array_equal(
        jump, rate_jump(M, D, FB, batch.v0[rows], batch.a0[rows], ref.jerk[via], sec.gamma)
    )
    stop = np.empty(m, dtype=bool)
    fused.stop_safe_into(goals.position, goals.velocity, consts, planner._normals,
                         planner._offsets, stop)  # fmt: skip
    np.testing.assert_array_equal(stop, planner.stop_safe(goals))
