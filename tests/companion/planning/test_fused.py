"""The compiled kernels against their numpy reference: the same numbers, the same verdicts, sound.

The reference modules (primitive, feasibility, collision) define the algorithms; the fused
kernels must agree with them exactly in verdict (reason codes included) and to 1e-12 in
coefficients and costs, on large random batches, and their verdicts must hold against dense
sampling on their own (the soundness property tests run on the fast path too).

Exact comparisons and the CPU's BLAS kernels (numpy's OpenBLAS picks them per CPU): the
generation, the selection cost and the stop check are compared bit for bit, and none of their
numpy side goes through BLAS (the stop check's plane products are written out). The verdicts of
the checks are compared exactly although the reference's Bernstein products go through BLAS and
the kernels fuse multiply-adds (their bounds differ by up to ~1e-14): no seeded candidate lands
that close to a threshold, under any of the kernel sets ``make test-blas`` runs (values are
compared with tolerances: coefficients 1e-12 relative, witnesses 1e-12, clearances 1e-9).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from companion.model.environment import Environment, HalfSpace, SphereObstacle
from companion.model.vehicle import HIPPO3
from companion.planning import fused
from companion.planning.collision import check_candidates, wall_planes
from companion.planning.feasibility import (
    RATE_CHECKS,
    FeasibilityConfig,
    FeasibilityLimits,
    Outcome,
)
from companion.planning.primitive import generate
from companion.tools.bench.planner import benchmark_obstacles, realistic_candidates
from tests.companion import reference_checks as ref
from tests.companion.planning.test_collision import _paths, _random_obstacles
from tests.companion.planning.test_feasibility import _rate_at, _states, exact_rate_reference

LIMITS = FeasibilityLimits.from_vehicle(HIPPO3)


def _states_all_cases(n):
    """The feasibility tests' states, with free position and velocity components too."""
    return st.tuples(_states(n), hnp.arrays(np.bool_, (n, 2, 3)))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.integers(1, 8).flatmap(_states_all_cases))
def test_generation_matches_the_reference_in_every_end_constraint_case(data):
    (p0, v0, a0, pf, vf, af, T, free_af), free = data
    pf = np.where(free[:, 0], np.nan, pf)
    vf = np.where(free[:, 1], np.nan, vf)
    af = np.where(free_af, np.nan, af)
    prim = generate(p0, v0, a0, pf, vf, af, T)
    alpha, beta, gamma, cost = fused.generate_arrays(p0, v0, a0, pf, vf, af, T)
    for mine, theirs in ((alpha, prim.alpha), (beta, prim.beta), (gamma, prim.gamma)):
        scale = np.maximum(np.abs(theirs), 1e-300).max(axis=1, keepdims=True)
        assert np.all(np.abs(mine - theirs) <= 1e-12 * scale)
    assert np.all(np.abs(cost - prim.cost) <= 1e-12 * np.maximum(np.abs(prim.cost), 1e-300))


def test_shared_start_state_equals_a_repeated_one():
    b = realistic_candidates(np.random.default_rng(5), 50, LIMITS)
    one = [b[k][:1] for k in ("p0", "v0", "a0")]
    rep = [np.repeat(x, 50, axis=0) for x in one]
    shared = fused.generate_arrays(*one, b["pf"], b["vf"], b["af"], b["T"])
    repeated = fused.generate_arrays(*rep, b["pf"], b["vf"], b["af"], b["T"])
    for x, y in zip(shared, repeated):
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize(
    ("seed", "general_plane", "min_section_time"),
    [(0, True, 0.02), (1, True, 0.02), (2, True, 0.02), (3, False, 0.02), (4, False, 0.3)],
)
def test_identical_verdicts_on_large_random_batches(seed, general_plane, min_section_time):
    """With a general half-space the walls are checked per candidate; with the tank's walls
    only (exhaustive mode), the first levels run for blocks of candidates (``_walls_block``),
    and a long minimum section time makes the block leave short horizons to the halving."""
    rng = np.random.default_rng(seed)
    lim = dataclasses.replace(LIMITS, min_section_time=min_section_time)
    prim = generate(**realistic_candidates(rng, 20_000, lim))
    env = benchmark_obstacles(rng, 3)
    if general_plane:
        env = dataclasses.replace(env, half_spaces=(HalfSpace(normal=(0.3, 0.9, 0.1), offset=3.0),))
    reference = check_candidates(prim, env, lim)
    codes, witness, clearance = fused.check_primitive(prim, env, lim)
    np.testing.assert_array_equal(codes, reference.outcome)
    # every outcome a realistic batch produces is represented
    assert {Outcome.FEASIBLE, Outcome.INFEASIBLE_RATES, Outcome.INFEASIBLE_WALLS} <= set(
        codes.tolist()
    )
    np.testing.assert_allclose(clearance, reference.obstacles.min_clearance, rtol=0, atol=1e-9)
    # the witness is the one the reference reports for the deciding check
    for check, low, high in (
        (reference.inputs, Outcome.INFEASIBLE_RATES, Outcome.INFEASIBLE_THRUST_HIGH),
        (reference.walls, Outcome.INFEASIBLE_WALLS, Outcome.INFEASIBLE_WALLS),
        (reference.obstacles, Outcome.INFEASIBLE_OBSTACLES, Outcome.INFEASIBLE_OBSTACLES),
    ):
        decided = (codes >= low) & (codes <= high) & (check.outcome == codes)
        np.testing.assert_allclose(witness[decided], check.witness_time[decided], atol=1e-12)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    data=st.integers(1, 6).flatmap(_paths),
    seed=st.integers(0, 2**32 - 1),
    k=st.integers(0, 2),
    omega=st.floats(0.5, 20.0),
    f_max=st.floats(3.0, 60.0),
    f_min=st.floats(0.0, 2.5),
    normal=st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1)).filter(
        lambda v: math.hypot(*v) > 0.1
    ),
    offset=st.floats(0.5, 4.0),
    general_plane=st.booleans(),
    min_section=st.sampled_from([0.02, 0.2]),
    rate_check=st.sampled_from(RATE_CHECKS),
)
def test_fast_path_verdicts_agree_with_dense_sampling(
    data, seed, k, omega, f_max, f_min, normal, offset, general_plane, min_section, rate_check
):
    """Every check, combined: FEASIBLE holds everywhere (the roll-free rate itself with an
    exact rate check), each rejection has a real witness (with the tank's walls only, the
    block's first levels decide most wall verdicts)."""
    p0, v0, a0, pf, vf, T = data
    prim = generate(p0, v0, a0, pf, vf, np.full_like(pf, np.nan), T)
    lim = FeasibilityConfig(
        f_min=f_min,
        f_max=f_max,
        omega_max=omega,
        min_section_time=min_section,
        rate_check=rate_check,
    ).resolve(HIPPO3)
    spheres, cylinders = _random_obstacles(np.random.default_rng(seed), k)
    planes = (HalfSpace(normal, offset),) if general_plane else ()
    env = Environment(spheres=spheres, cylinders=cylinders, half_spaces=planes)
    codes, witness, clearance = fused.check_primitive(prim, env, lim)
    np.testing.assert_array_equal(codes, check_candidates(prim, env, lim).outcome)
    normals, offsets = wall_planes(env, lim.wall_distance)
    sampled = ref.obstacle_clearance(prim, spheres, cylinders, lim.vehicle_radius)
    assert np.all(clearance <= sampled + 1e-9)  # a true lower bound
    m, d, w = lim.mass, lim.damping, lim.omega_max
    for i, code in enumerate(codes):
        fmax, fmin, rate = ref.force_extrema(prim, i, m, d, w, lim.force_offset)
        t = float(witness[i])
        if code == Outcome.FEASIBLE:
            assert fmax <= lim.f_max * (1 + 1e-9) and fmin >= lim.f_min * (1 - 1e-9)
            if rate_check == "bound":
                assert rate <= 1e-9 * fmax**2 * (1 + w**2)
            else:
                excess, magnitude, roll_free, bound = exact_rate_reference(prim, i, lim)
                assert excess <= 1e-9 * magnitude
                assert roll_free <= w + 1e-9 * (w + bound)
            worst = max(ref.plane_maximum(prim, i, nv, ov) for nv, ov in zip(normals, offsets))
            assert worst <= 1e-9
            assert sampled[i] >= lim.obstacle_margin - 1e-9
        elif code >= Outcome.INFEASIBLE_RATES:
            assert 0.0 <= t <= prim.duration[i]
            tt = np.zeros(len(prim))
            tt[i] = t
            if code == Outcome.INFEASIBLE_OBSTACLES:
                at = ref.clearance_at(prim, i, t, spheres, cylinders, lim.vehicle_radius)
                assert at < lim.obstacle_margin
            elif code == Outcome.INFEASIBLE_WALLS:
                p = prim.position(tt)[i]
                assert np.any(normals @ p - offsets > 0)
            else:
                f, df = ref.force_values(prim, i, t, m, d, lim.force_offset)
                if code == Outcome.INFEASIBLE_THRUST_HIGH:
                    assert f > lim.f_max
                elif code == Outcome.INFEASIBLE_THRUST_LOW:
                    assert f < lim.f_min
                else:
                    assert df > w * f
                    if rate_check != "bound":
                        cross, norm2 = _rate_at(prim, i, t, lim)
                        assert cross > w * norm2


@pytest.mark.parametrize("rate_check", ["exact", "bound_then_exact"])
def test_exact_rate_verdicts_and_witnesses_equal_the_reference_bit_for_bit(rate_check):
    """20,000 realistic candidates at ω_max and at the fresh candidates' 0.85 ω_max: the same
    verdicts as the reference and, where the exact rate check decides, the same witness times
    to the bit (both sides compute the same sums in the same order, without a matrix product
    or a fused multiply-add, so no CPU's kernels can tell them apart)."""
    prim = generate(**realistic_candidates(np.random.default_rng(19), 20_000, LIMITS))
    for omega in (LIMITS.omega_max, 0.85 * LIMITS.omega_max):
        lim = dataclasses.replace(LIMITS, omega_max=omega, rate_check=rate_check)
        reference = check_candidates(prim, Environment(), lim)
        codes, witness, _ = fused.check_primitive(prim, Environment(), lim)
        np.testing.assert_array_equal(codes, reference.outcome)
        decided = (codes >= Outcome.INFEASIBLE_RATES) & (codes <= Outcome.INFEASIBLE_THRUST_HIGH)
        decided &= reference.inputs.outcome == codes
        if rate_check == "exact":  # the whole input verdict is the exact check's
            np.testing.assert_array_equal(witness[decided], reference.inputs.witness_time[decided])
        else:
            np.testing.assert_allclose(
                witness[decided], reference.inputs.witness_time[decided], rtol=0, atol=1e-12
            )
        assert {Outcome.FEASIBLE, Outcome.INFEASIBLE_RATES} <= set(codes.tolist())


def test_pathological_candidate_stays_indeterminable_within_its_own_budget():
    """‖F‖ = f_max along the whole horizon: undecided, given up — the others are decided."""
    b = realistic_candidates(np.random.default_rng(2), 200, LIMITS)
    prim = generate(**b)
    F = 2.0
    cruise = generate(
        [1.0, 2.0, 0.7], [0.0, 0.0, 0.0], [F / LIMITS.mass, 0.0, 0.0],
        [np.nan] * 3, [np.nan] * 3, [F / LIMITS.mass, 0.0, 0.0], 0.5,
    )  # fmt: skip
    # no damping, no buoyancy: F = m̃ a, a constant thrust exactly at the limit
    lim = dataclasses.replace(LIMITS, f_max=F, damping=0.0, force_offset=(0.0, 0.0, 0.0))
    both = generate(
        np.vstack([cruise.p0, prim.p0]), np.vstack([cruise.v0, prim.v0]),
        np.vstack([cruise.a0, prim.a0]),
        np.vstack([[[np.nan] * 3], b["pf"]]), np.vstack([[[np.nan] * 3], b["vf"]]),
        np.vstack([cruise.a0, b["af"]]), np.concatenate([[0.5], b["T"]]),
    )  # fmt: skip
    codes, _, _ = fused.check_primitive(both, Environment(), lim)
    reference = check_candidates(both, Environment(), lim).outcome
    np.testing.assert_array_equal(codes, reference)
    assert codes[0] == Outcome.INDETERMINABLE_THRUST


def test_empty_batch_and_bad_input():
    prim = generate(np.zeros((0, 3)), np.zeros(3), np.zeros(3), np.zeros((0, 3)),
                    np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))  # fmt: skip
    codes, witness, clearance = fused.check_primitive(prim, Environment(), LIMITS)
    assert codes.shape == witness.shape == clearance.shape == (0,)
    good = generate(**realistic_candidates(np.random.default_rng(0), 3, LIMITS))
    bad = dataclasses.replace(good, alpha=np.full((3, 3), np.nan))
    with pytest.raises(ValueError, match="non-finite"):
        fused.check_primitive(bad, Environment(), LIMITS)


def test_warm_up_compiles_every_kernel():
    seconds = fused.warm_up()
    assert seconds > 0.0
    for kernel in (fused.generate_into, fused.check_into):
        assert kernel.signatures, kernel


def test_read_only_inputs_use_the_warmed_up_specialisation():
    """The reference primitive's arrays are read-only, which numba types apart: they must not
    compile (~20 s, unwarmed) a second specialisation of the kernels."""
    fused.warm_up()
    before = {k: len(k.signatures) for k in (fused.generate_into, fused.check_into)}
    batch = realistic_candidates(np.random.default_rng(8), 40, LIMITS)
    prim = generate(**batch)
    assert not prim.alpha.flags.writeable
    frozen = {k: v.copy() for k, v in batch.items()}
    for v in frozen.values():
        v.setflags(write=False)
    fused.generate_arrays(*(frozen[k] for k in ("p0", "v0", "a0", "pf", "vf", "af", "T")))
    fused.check_primitive(prim, benchmark_obstacles(np.random.default_rng(8), 2), LIMITS)
    assert {k: len(k.signatures) for k in before} == before


def test_obstacle_arrays_and_limit_vector_follow_the_declared_order():
    lim = fused.limit_vector(LIMITS)
    assert lim.shape == (len(fused.LIMIT_FIELDS),)
    assert lim[fused.LIMIT_FIELDS.index("omega_max")] == LIMITS.omega_max
    assert tuple(lim[-3:]) == LIMITS.force_offset
    modes = {
        fused.limit_vector(dataclasses.replace(LIMITS, rate_check=r))[
            fused.LIMIT_FIELDS.index("rate_check")
        ]
        for r in RATE_CHECKS
    }
    assert modes == {0.0, 1.0, 2.0}
    center, velocity, radius, _, is_cyl = fused.obstacle_arrays(
        (SphereObstacle(center=(1.0, 2.0, 0.5), radius=0.2),), ()
    )
    assert center.shape == velocity.shape == (1, 3) and radius[0] == 0.2 and not is_cyl[0]


@pytest.mark.parametrize(
    ("free_end_acceleration", "sloping_wall"), [(False, False), (True, False), (False, True)]
)
def test_sample_into_equals_the_goal_set_the_generation_and_the_stop_check(
    free_end_acceleration, sloping_wall
):
    """The grid kernel gives the numbers of expand → generate → selection → stop check.

    Bit for bit, on any CPU: none of the numpy side goes through BLAS (the stop check's plane
    products are written out, see :meth:`Planner.stop_safe`; a BLAS product with FMA kernels
    rounds ~1/3 of a sloping wall's products differently). The tank's walls are axis-aligned,
    where any rounding gives the same products; the sloping wall makes the check count."""
    from companion.planning.goal_sampler import GoalSamplingParams, RingGeometry, goal_grid
    from companion.planning.planner import Planner, PlannerParams, StartState

    rng = np.random.default_rng(11)
    sampling = GoalSamplingParams(
        horizon_count=4,
        disc_count=5,
        direction_count=6,
        free_end_acceleration=free_end_acceleration,
    )
    env = Environment(half_spaces=(HalfSpace((0.2, 1.0, 0.1), 3.55),) if sloping_wall else ())
    planner = Planner(
        HIPPO3, LIMITS, environment=env, sampling=sampling, params=PlannerParams(backend="numpy")
    )
    start = StartState(np.array([1.0, 0.8, 0.7]), np.array([0.1, 0.2, 0.0]), np.array([0, 1.0, 0]))
    T = sampling.horizons()
    positions = rng.uniform([0.5, 3.0, 0.4], [1.5, 3.7, 1.1], size=(len(T), 3))  # near the far wall
    normals = np.tile([0.0, 1.0, 0.1], (len(T), 1))
    velocities = rng.uniform(-0.3, 0.3, size=(len(T), 3))
    grid = goal_grid(positions, normals, T, start.position, sampling, RingGeometry(), HIPPO3,
                     0.4, velocities)  # fmt: skip
    goals = grid.expand()
    prim = generate(start.position, start.velocity, start.acceleration, goals.position,
                    goals.velocity, goals.acceleration, goals.duration)  # fmt: skip
    n = len(grid)
    out = [np.empty(n), np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3)), np.empty(n),
           np.empty(n), np.empty(n, dtype=bool)]  # fmt: skip
    fused.sample_into(
        grid.horizons, grid.tips, grid.directions, grid.speeds, grid.thrusts,
        grid.ring_velocities, grid.angles, planner._grid_constants(grid),
        start.position.reshape(1, 3), start.velocity.reshape(1, 3),
        start.acceleration.reshape(1, 3), planner._normals, planner._offsets, *out,
    )  # fmt: skip
    duration, alpha, beta, gamma, cost, selection, safe = out
    np.testing.assert_array_equal(duration, goals.duration)
    for mine, theirs in ((alpha, prim.alpha), (beta, prim.beta), (gamma, prim.gamma)):
        np.testing.assert_array_equal(mine, theirs)
    np.testing.assert_array_equal(cost, prim.cost)
    np.testing.assert_allclose(selection, planner.selection_cost(prim.cost, goals), rtol=1e-15)
    np.testing.assert_array_equal(safe, planner.stop_safe(goals))
    assert 0 < safe.sum() < n  # both outcomes of the stop check occur here
    if sloping_wall:  # and the sloping wall decides some of them
        tank = Planner(HIPPO3, LIMITS, sampling=sampling, params=PlannerParams(backend="numpy"))
        assert np.any(tank.stop_safe(goals) & ~safe)
    # single goals are built with the same numbers as the whole set
    some = np.array([0, 7, n - 1])
    picked, whole = grid.goals(some), goals.take(some)
    for name in ("position", "velocity", "acceleration", "duration", "tip", "direction"):
        np.testing.assert_array_equal(getattr(picked, name), getattr(whole, name))
