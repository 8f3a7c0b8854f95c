"""Two-segment candidates: the first segment, the pairing, the rate jump and the cost."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.model.environment import CylinderObstacle, Environment
from companion.model.vehicle import HIPPO3
from companion.planning import fused
from companion.planning.feasibility import FeasibilityLimits, force, force_rate
from companion.planning.primitive import generate
from companion.planning.two_segment import combined_cost, first_segments, pair_goals, rate_jump
from companion.planning.via_sampler import DetourParams, sample_vias

LIMITS = FeasibilityLimits.from_vehicle(HIPPO3)
M, D, FB = LIMITS.mass, LIMITS.damping, np.asarray(LIMITS.force_offset)
START_P = np.array([1.0, 0.5, 0.75])
START_V = np.array([0.0, 0.3, 0.0])
START_A = (np.array([0.0, 4.0, 0.0]) - D * START_V - FB) / M


def _vias():
    env = Environment(cylinders=(CylinderObstacle(center=(1.0, 1.75), radius=0.08),))
    return sample_vias(START_P, np.array([1.0, 3.0, 0.75]), env, 0.25, DetourParams(), 6.0)


def test_the_first_segment_reaches_the_via_with_zero_jerk_there():
    vias = _vias()
    first = first_segments(START_P, START_V, START_A, vias)
    T = first.primitive.duration
    np.testing.assert_allclose(first.primitive.position(T), vias.position, atol=1e-12)
    np.testing.assert_allclose(first.primitive.velocity(T), vias.velocity, atol=1e-12)
    np.testing.assert_allclose(first.acceleration, first.primitive.acceleration(T), atol=0)
    # free end acceleration: Mueller's natural boundary condition j(T) = 0
    np.testing.assert_allclose(first.jerk, 0.0, atol=1e-9)
    np.testing.assert_allclose(first.primitive.position(np.zeros(len(vias))) - START_P, 0.0)


def test_pairing_keeps_room_for_the_second_segment_and_spreads_over_the_goals():
    horizons = np.linspace(0.4, 6.0, 15)
    durations = np.repeat(horizons, 100)  # horizon-major, as goal grids
    via_times = np.array([1.0, 2.5, 5.8])
    via, goal = pair_goals(via_times, horizons, 100, per_via=64, min_segment_time=0.35)
    for v, t1 in enumerate(via_times):
        mine = goal[via == v]
        eligible = np.flatnonzero(durations - t1 >= 0.35)
        assert mine.size <= 64 and np.all(np.isin(mine, eligible))
        if eligible.size:  # spread over every eligible horizon
            assert set(np.unique(durations[mine])) == set(np.unique(durations[eligible]))
    assert not np.any(via == 2)  # 5.8 s leaves less than 0.35 s of a 6 s horizon
    # a few goals: all of them
    via, goal = pair_goals(np.array([1.0]), horizons, 3, per_via=64, min_segment_time=0.35)
    np.testing.assert_array_equal(goal, np.flatnonzero(np.repeat(horizons, 3) - 1.0 >= 0.35))
    via, goal = pair_goals(via_times, horizons, 100, per_via=64, min_segment_time=0.35)
    # vias start at different offsets, so they see different goals
    a, b = goal[via == 0], goal[via == 1]
    assert not np.array_equal(a[: b.size], b)


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    vias=st.integers(0, 40),
    per_horizon=st.integers(1, 300),
    per_via=st.integers(1, 80),
)
def test_the_compiled_pairing_gives_the_references_pairs(seed, vias, per_horizon, per_via):
    rng = np.random.default_rng(seed)
    horizons = np.sort(rng.uniform(0.2, 6.0, rng.integers(1, 16)))
    via_time = rng.uniform(0.0, 6.5, vias)
    fresh = np.sort(rng.choice(vias, rng.integers(0, vias + 1), replace=False)).astype(np.int64)
    ref_via, ref_goal = pair_goals(via_time[fresh], horizons, per_horizon, per_via, 0.35)
    via = np.empty(fresh.size * per_via, dtype=np.int64)
    goal = np.empty(fresh.size * per_via, dtype=np.int64)
    blocks = np.empty(horizons.size, dtype=np.int64)
    m = fused.pair_goals_into(
        fresh, via_time, horizons, per_horizon, per_via, 0.35, blocks, via, goal
    )
    np.testing.assert_array_equal(via[:m], fresh[ref_via])
    np.testing.assert_array_equal(goal[:m], ref_goal)


def test_the_rate_jump_is_the_change_of_the_planned_rate_across_the_via():
    rng = np.random.default_rng(3)
    vias = _vias()
    first = first_segments(START_P, START_V, START_A, vias)
    n = len(vias)
    end_p = np.array([1.0, 3.0, 0.75]) + rng.normal(0.0, 0.05, (n, 3))
    end_v = np.array([0.0, 0.4, 0.0]) + rng.normal(0.0, 0.05, (n, 3))
    end_a = rng.normal(0.0, 0.3, (n, 3))
    T2 = rng.uniform(1.0, 3.0, n)
    second = generate(vias.position, vias.velocity, first.acceleration, end_p, end_v, end_a, T2)
    jump = rate_jump(M, D, FB, vias.velocity, first.acceleration, first.jerk, second.gamma)

    def omega(prim, t):
        F = force(prim, t, M, D, FB)
        Fd = force_rate(prim, t, M, D)
        return np.cross(F, Fd) / np.sum(F * F, axis=1, keepdims=True)

    before = omega(first.primitive, first.primitive.duration)
    after = omega(second, np.zeros(n))
    np.testing.assert_allclose(jump, np.linalg.norm(after - before, axis=1), rtol=1e-9, atol=1e-12)
    # no thrust at the via: the attitude is undefined, the jump infinite
    assert rate_jump(M, D, -FB * 0, np.zeros((1, 3)), np.zeros((1, 3)), np.zeros((1, 3)),
                     np.ones((1, 3)))[0] == np.inf  # fmt: skip


def test_the_combined_cost_is_the_mean_squared_jerk_of_both_segments():
    vias = _vias()
    first = first_segments(START_P, START_V, START_A, vias)
    n = len(vias)
    second = generate(
        vias.position, vias.velocity, first.acceleration, np.tile([1.0, 3.0, 0.75], (n, 1)),
        np.tile([0.0, 0.4, 0.0], (n, 1)), np.zeros((n, 3)), np.full(n, 2.0),
    )  # fmt: skip

    def integral(prim, samples=20001):
        t = prim.sample_times(samples)
        j2 = np.sum(prim.jerk(t) ** 2, axis=-1)
        return np.trapezoid(j2, t, axis=1)

    T1, T2 = first.primitive.duration, second.duration
    mean = (integral(first.primitive) + integral(second)) / (T1 + T2)
    cost = combined_cost(first.primitive.cost, T1, second.cost, T2)
    np.testing.assert_allclose(cost, mean, rtol=1e-6)
