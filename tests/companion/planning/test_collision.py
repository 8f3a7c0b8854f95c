"""Walls, half-spaces and (moving) obstacles: soundness against sampling + analytic extrema."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from companion.model.environment import (
    CylinderObstacle,
    Environment,
    HalfSpace,
    SphereObstacle,
    Tank,
)
from companion.model.vehicle import HIPPO3
from companion.planning.collision import (
    check_candidates,
    check_obstacles,
    check_walls,
    segment_distance,
    swept_clearance,
    wall_planes,
)
from companion.planning.feasibility import (
    FeasibilityConfig,
    FeasibilityLimits,
    Outcome,
    check_inputs,
    combine,
    is_feasible,
    is_indeterminable,
    is_infeasible,
)
from companion.planning.primitive import generate
from companion.tools.bench.planner import benchmark_obstacles, realistic_candidates
from tests.companion import reference_checks as ref

LIMITS = FeasibilityLimits.from_vehicle(HIPPO3)
MST = LIMITS.min_section_time


def _line(p0, v, T):
    """A straight constant-velocity primitive (α = β = γ = 0)."""
    p0 = np.asarray(p0, dtype=float)
    v = np.asarray(v, dtype=float)
    return generate(p0, v, np.zeros(3), p0 + v * T, v, np.zeros(3), T)


# ---------------------------------------------------------------------------------------------
# Walls
# ---------------------------------------------------------------------------------------------


def test_wall_planes_of_the_tank_and_extra_half_spaces():
    env = Environment(half_spaces=(HalfSpace(normal=(0.0, 0.0, 2.0), offset=2.0),))
    normals, offsets = wall_planes(env, 0.25)
    assert normals.shape == (7, 3) and offsets.shape == (7,)
    inside = np.array([1.0, 2.0, 0.75])
    assert np.all(normals @ inside <= offsets)
    # x >= 0.25, x <= 1.75, ..., z <= 1.25 (floor), z <= 0.75 (extra plane z <= 1 shrunk)
    np.testing.assert_allclose(offsets, [-0.25, 1.75, -0.25, 3.75, -0.25, 1.25, 0.75])
    with pytest.raises(ValueError, match="wall distance"):
        wall_planes(env, -0.1)


def test_top_wall_uses_the_z_margin():
    normals, offsets = wall_planes(Environment(tank=Tank(upper=(2.0, 4.0, 1.5))), 0.3)
    near_surface = _line([1.0, 2.0, 0.31], [0.0, 0.0, 0.0], 1.0)
    above = _line([1.0, 2.0, 0.29], [0.0, 0.0, 0.0], 1.0)
    assert check_walls(near_surface, normals, offsets, MST).outcome.tolist() == [0]
    assert check_walls(above, normals, offsets, MST).outcome.tolist() == [Outcome.INFEASIBLE_WALLS]


def test_no_wrongful_rejection_from_roots_outside_the_horizon():
    normals, offsets = wall_planes(Environment(), LIMITS.wall_distance)
    x_max = float(offsets[1])
    # heading at 1 m/s for the x_max wall, stopping 1 mm short at T: the polynomial continued
    # past T crosses the wall, and (negative time) the x_min wall; both roots lie outside [0, T]
    T = 1.0
    p0 = [x_max - 1.0, 2.0, 0.7]
    prim = generate(
        p0, [1.0, 0, 0], [0, 0, 0], [x_max - 0.001, 2.0, 0.7], [1.0, 0, 0], [0, 0, 0], T
    )
    assert ref.plane_maximum(prim, 0, normals[1], offsets[1]) < 0
    assert check_walls(prim, normals, offsets, MST).outcome.tolist() == [Outcome.FEASIBLE]
    # a hump that turns 5 mm short of the wall: n·p − offset has only complex roots near it
    hump = generate(
        [1.0, 2.0, 0.7], [0.9, 0, 0], [0, 0, 0], [1.0, 2.0, 0.7], [-0.9, 0, 0], [0, 0, 0], 1.5
    )
    peak = ref.plane_maximum(hump, 0, normals[1], 0.0)
    tight = offsets.copy()
    tight[1] = peak + 0.005
    assert check_walls(hump, normals, tight, MST).outcome.tolist() == [Outcome.FEASIBLE]
    tight[1] = peak - 0.005
    res = check_walls(hump, normals, tight, MST)
    assert res.outcome.tolist() == [Outcome.INFEASIBLE_WALLS]
    assert 0.0 < res.witness_time[0] < 1.5


def test_wall_verdicts_match_sampling_on_a_random_batch():
    """No wrongful rejection (or acceptance) over many random candidates: compare with sampling."""
    rng = np.random.default_rng(21)
    n = 400
    prim = generate(
        rng.uniform(0.4, 1.2, size=(n, 3)),
        rng.normal(scale=0.6, size=(n, 3)),
        rng.normal(scale=0.5, size=(n, 3)),
        rng.uniform(0.4, 1.2, size=(n, 3)),
        rng.normal(scale=0.6, size=(n, 3)),
        np.full((n, 3), np.nan),
        rng.uniform(0.5, 5.0, size=n),
    )
    normals, offsets = wall_planes(Environment(), LIMITS.wall_distance)
    res = check_walls(prim, normals, offsets, MST)
    worst = np.array(
        [
            max(ref.plane_maximum(prim, i, nh, oh) for nh, oh in zip(normals, offsets))
            for i in range(n)
        ]
    )
    clear_cut = np.abs(worst) > 1e-6
    assert np.array_equal(is_infeasible(res.outcome)[clear_cut], worst[clear_cut] > 0)
    assert np.array_equal(is_feasible(res.outcome)[clear_cut], worst[clear_cut] < 0)
    assert 0.2 < is_infeasible(res.outcome).mean() < 0.8  # both kinds are exercised


def _paths(n):
    vec = lambda lo, hi: hnp.arrays(  # noqa: E731
        np.float64, (n, 3), elements=st.floats(lo, hi, allow_nan=False, width=64)
    )
    return st.tuples(
        vec(0.0, 2.0),
        vec(-1.5, 1.5),
        vec(-2.0, 2.0),
        vec(0.0, 2.0),
        vec(-1.5, 1.5),
        hnp.arrays(np.float64, (n,), elements=st.floats(0.05, 5.0)),
    )


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    data=st.integers(1, 5).flatmap(_paths),
    normal=st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1)).filter(
        lambda v: math.hypot(*v) > 0.1
    ),
    offset=st.floats(-1.0, 3.0),
)
def test_half_space_verdicts_are_sound(data, normal, offset):
    p0, v0, a0, pf, vf, T = data
    prim = generate(p0, v0, a0, pf, vf, np.full_like(pf, np.nan), T)
    hs = HalfSpace(normal=normal, offset=offset)
    normals = np.array([hs.normal])
    offsets = np.array([hs.offset])
    res = check_walls(prim, normals, offsets, MST)
    for i, code in enumerate(res.outcome):
        worst = ref.plane_maximum(prim, i, normals[0], offsets[0])
        if code == Outcome.FEASIBLE:
            assert worst <= 1e-9
        elif code == Outcome.INFEASIBLE_WALLS:
            tt = np.zeros(len(prim))
            tt[i] = res.witness_time[i]
            assert float(normals[0] @ prim.position(tt)[i] - offsets[0]) > 0
            assert worst > 0
        else:
            assert code == Outcome.INDETERMINABLE_WALLS


@settings(max_examples=30, deadline=None)
@given(data=st.integers(1, 3).flatmap(_paths), gap=st.sampled_from([1e-4, -1e-4]))
def test_a_wall_just_beside_the_true_maximum(data, gap):
    p0, v0, a0, pf, vf, T = data
    prim = generate(p0, v0, a0, pf, vf, np.full_like(pf, np.nan), T)
    normal = np.array([[1.0, 0.0, 0.0]])
    peak = np.array([ref.plane_maximum(prim, i, normal[0], 0.0) for i in range(len(prim))])
    for i in range(len(prim)):
        res = check_walls(prim.take([i]), normal, np.array([peak[i] + gap]), MST)
        # 0.1 mm from the wall may stay undecided (short horizons), but is never misjudged
        wrong = Outcome.INFEASIBLE_WALLS if gap > 0 else Outcome.FEASIBLE
        assert res.outcome[0] != wrong


def test_wall_input_errors():
    prim = _line([1, 2, 0.7], [0, 0, 0], 1.0)
    normals, offsets = wall_planes(Environment(), 0.2)
    with pytest.raises(ValueError, match="normals must be"):
        check_walls(prim, normals[:, :2], offsets, MST)
    with pytest.raises(ValueError, match="normals must be"):
        check_walls(prim, normals, offsets[:3], MST)
    bad = offsets.copy()
    bad[0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        check_walls(prim, normals, bad, MST)
    with pytest.raises(ValueError, match="min_section_time"):
        check_walls(prim, normals, offsets, 0.0)
    none = check_walls(prim, np.zeros((0, 3)), np.zeros(0), MST)
    assert none.outcome.tolist() == [0]


# ---------------------------------------------------------------------------------------------
# Obstacles
# ---------------------------------------------------------------------------------------------

MOVING_SPHERE = SphereObstacle(center=(1.0, 2.0, 0.75), radius=0.1, velocity=(0.0, 0.5, 0.0))


def test_moving_sphere_is_met_where_it_will_be_not_where_it_was():
    # both paths cross x = 1 at t = 2 s, when the sphere has moved from y = 2 to y = 3
    where_it_was = _line([0.2, 2.0, 0.75], [0.4, 0.0, 0.0], 4.0)
    where_it_will_be = _line([0.2, 3.0, 0.75], [0.4, 0.0, 0.0], 4.0)
    ok = check_obstacles(where_it_was, (MOVING_SPHERE,), (), LIMITS)
    hit = check_obstacles(where_it_will_be, (MOVING_SPHERE,), (), LIMITS)
    assert ok.outcome.tolist() == [Outcome.FEASIBLE]
    assert hit.outcome.tolist() == [Outcome.INFEASIBLE_OBSTACLES]
    assert abs(hit.witness_time[0] - 2.0) < 0.8
    assert hit.min_clearance[0] < 0
    # the same sphere kept static rejects the first path and accepts the second
    static = SphereObstacle(center=(1.0, 2.0, 0.75), radius=0.1)
    assert check_obstacles(where_it_was, (static,), (), LIMITS).outcome.tolist() == [9]
    assert check_obstacles(where_it_will_be, (static,), (), LIMITS).outcome.tolist() == [0]


def test_moving_cylinder_and_its_finite_height():
    cyl = CylinderObstacle(
        center=(1.0, 1.0), radius=0.05, z_range=(0.6, 1.5), velocity=(0.0, 0.5, 0.0)
    )
    where_it_was = _line([0.2, 1.0, 1.0], [0.4, 0.0, 0.0], 4.0)
    where_it_will_be = _line([0.2, 2.0, 1.0], [0.4, 0.0, 0.0], 4.0)
    assert check_obstacles(where_it_was, (), (cyl,), LIMITS).outcome.tolist() == [0]
    assert check_obstacles(where_it_will_be, (), (cyl,), LIMITS).outcome.tolist() == [9]
    # passing above its top (z_top − clearance) is fine, at mid height it is not
    clear = LIMITS.vehicle_radius + LIMITS.obstacle_margin
    over = _line([0.2, 2.0, 0.6 - clear - 0.02], [0.4, 0.0, 0.0], 4.0)
    res = check_obstacles(over, (), (cyl,), LIMITS)
    assert res.outcome.tolist() == [0]
    assert res.min_clearance[0] == pytest.approx(0.02 + LIMITS.obstacle_margin, abs=0.011)
    # a cylinder that sinks at 0.1 m/s: its top reaches the path after it has passed
    sinking = CylinderObstacle(
        center=(1.0, 2.0), radius=0.05, z_range=(0.2, 1.5), velocity=(0, 0, 0.1)
    )
    deep = _line([0.2, 2.0, 0.2 - clear - 0.02], [0.4, 0.0, 0.0], 4.0)
    assert check_obstacles(deep, (), (sinking,), LIMITS).outcome.tolist() == [0]
    rising = CylinderObstacle(
        center=(1.0, 2.0), radius=0.05, z_range=(0.4, 1.5), velocity=(0, 0, -0.1)
    )
    assert check_obstacles(deep, (), (rising,), LIMITS).outcome.tolist() == [9]


def _random_obstacles(rng, k):
    spheres = tuple(
        SphereObstacle(
            center=tuple(rng.uniform([0.3, 0.3, 0.3], [1.7, 3.7, 1.2])),
            radius=float(rng.uniform(0.05, 0.3)),
            velocity=tuple(rng.uniform(-0.3, 0.3, size=3)),
        )
        for _ in range(k)
    )
    cylinders = tuple(
        CylinderObstacle(
            center=tuple(rng.uniform([0.3, 0.3], [1.7, 3.7])),
            radius=float(rng.uniform(0.03, 0.2)),
            z_range=(float(rng.uniform(0.0, 0.7)), float(rng.uniform(0.8, 1.5))),
            velocity=tuple(rng.uniform(-0.3, 0.3, size=3)),
        )
        for _ in range(k)
    )
    return spheres, cylinders


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.integers(1, 6).flatmap(_paths), seed=st.integers(0, 2**32 - 1), k=st.integers(1, 3))
def test_obstacle_verdicts_and_clearance_are_sound(data, seed, k):
    p0, v0, a0, pf, vf, T = data
    prim = generate(p0, v0, a0, pf, vf, np.full_like(pf, np.nan), T)
    spheres, cylinders = _random_obstacles(np.random.default_rng(seed), k)
    res = check_obstacles(prim, spheres, cylinders, LIMITS)
    sampled = ref.obstacle_clearance(prim, spheres, cylinders, LIMITS.vehicle_radius)
    margin = LIMITS.obstacle_margin
    assert np.all(res.min_clearance <= sampled + 1e-9)  # a true lower bound
    for i, code in enumerate(res.outcome):
        if code == Outcome.FEASIBLE:
            assert sampled[i] >= margin - 1e-9
        elif code == Outcome.INFEASIBLE_OBSTACLES:
            at = ref.clearance_at(
                prim, i, float(res.witness_time[i]), spheres, cylinders, LIMITS.vehicle_radius
            )
            assert at < margin
        else:
            assert code == Outcome.INDETERMINABLE_OBSTACLES


def test_clearance_is_resolved_to_the_tolerance():
    rng = np.random.default_rng(8)
    prim = generate(**realistic_candidates(rng, 300, LIMITS))
    env = benchmark_obstacles(rng, 3)
    res = check_obstacles(prim, env.spheres, env.cylinders, LIMITS)
    sampled = ref.obstacle_clearance(prim, env.spheres, env.cylinders, LIMITS.vehicle_radius, 8001)
    kept = ~is_infeasible(res.outcome)
    assert kept.sum() > 50
    gap = sampled[kept] - res.min_clearance[kept]
    assert gap.min() >= -1e-9
    allowed = (
        LIMITS.clearance_tolerance
        + LIMITS.clearance_relative_tolerance * (sampled[kept] - LIMITS.obstacle_margin)
        + 2e-3  # sampling resolution
    )
    assert np.all(gap <= allowed)
    exact = FeasibilityConfig(clearance_tolerance=0.001, clearance_relative_tolerance=0.0)
    fine = check_obstacles(prim, env.spheres, env.cylinders, exact.resolve(HIPPO3))
    assert np.array_equal(is_feasible(fine.outcome), is_feasible(res.outcome))
    assert (sampled[kept] - fine.min_clearance[kept]).max() <= 0.001 + 2e-3


def test_obstacle_edge_cases():
    prim = _line([1, 2, 0.7], [0.1, 0, 0], 1.0)
    none = check_obstacles(prim, (), (), LIMITS)
    assert none.outcome.tolist() == [0] and none.min_clearance.tolist() == [math.inf]
    empty = prim.take(np.zeros(0, dtype=int))
    res = check_obstacles(empty, (MOVING_SPHERE,), (), LIMITS)
    assert res.outcome.shape == (0,) and res.min_clearance.shape == (0,)
    with pytest.raises(ValueError, match=r"spheres\[0\] must be a SphereObstacle"):
        check_obstacles(prim, (CylinderObstacle(),), (), LIMITS)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"cylinders\[0\] must be a CylinderObstacle"):
        check_obstacles(prim, (), (MOVING_SPHERE,), LIMITS)  # type: ignore[arg-type]


# ---------------------------------------------------------------------------------------------
# Everything together, on the realistic distribution
# ---------------------------------------------------------------------------------------------


def test_all_checks_on_realistic_candidates():
    rng = np.random.default_rng(9)
    prim = generate(**realistic_candidates(rng, 3000, LIMITS))
    env = benchmark_obstacles(rng, 4)
    res = check_candidates(prim, env, LIMITS)
    assert res.outcome.shape == (3000,)
    assert np.array_equal(
        res.outcome, combine(res.inputs.outcome, res.walls.outcome, res.obstacles.outcome)
    )
    assert np.array_equal(res.inputs.outcome, check_inputs(prim, LIMITS).outcome)
    assert is_indeterminable(res.outcome).mean() < 0.05
    assert is_feasible(res.outcome).any()
    counts = res.counts()
    assert sum(counts.values()) == 3000
    assert counts["INFEASIBLE_WALLS"] > 0 and counts["INFEASIBLE_OBSTACLES"] > 0


def test_pathological_batches_stay_indeterminable_and_bounded():
    n = 1000
    clear = MOVING_SPHERE.radius + LIMITS.vehicle_radius + LIMITS.obstacle_margin
    static = SphereObstacle(center=(1.0, 2.0, 0.75), radius=MOVING_SPHERE.radius)
    at_margin = generate(
        [1.0 + clear, 2.0, 0.75],
        np.zeros(3),
        np.zeros(3),
        [1.0 + clear, 2.0, 0.75],
        np.zeros(3),
        np.zeros(3),
        np.full(n, 5.0),
    )
    res = check_obstacles(at_margin, (static,), (), LIMITS)
    assert set(res.outcome.tolist()) <= {Outcome.INDETERMINABLE_OBSTACLES, Outcome.FEASIBLE}
    np.testing.assert_allclose(res.min_clearance, LIMITS.obstacle_margin, atol=1e-6)
    normals, offsets = wall_planes(Environment(), 0.0)
    on_wall = generate(
        [0.0, 2.0, 0.75],
        np.zeros(3),
        np.zeros(3),
        [0.0, 2.0, 0.75],
        np.zeros(3),
        np.zeros(3),
        np.full(n, 5.0),
    )
    walls = check_walls(on_wall, normals, offsets, MST)
    assert set(walls.outcome.tolist()) == {Outcome.INDETERMINABLE_WALLS}


def test_non_finite_primitives_and_empty_batches():
    prim = _line([1, 2, 0.7], [0.1, 0, 0], 1.0)
    fields = {
        k: np.array(getattr(prim, k))
        for k in ("p0", "v0", "a0", "alpha", "beta", "gamma", "duration", "cost")
    }
    fields["p0"][0, 1] = np.nan
    bad = type(prim)(**fields)
    normals, offsets = wall_planes(Environment(), 0.2)
    with pytest.raises(ValueError, match=r"primitive\.p0 has non-finite values at candidate 0"):
        check_walls(bad, normals, offsets, MST)
    with pytest.raises(ValueError, match=r"primitive\.p0 has non-finite values"):
        check_obstacles(bad, (MOVING_SPHERE,), (), LIMITS)
    empty = prim.take(np.zeros(0, dtype=int))
    assert check_walls(empty, normals, offsets, MST).outcome.shape == (0,)
    both = check_candidates(empty, Environment(spheres=(MOVING_SPHERE,)), LIMITS)
    assert both.outcome.shape == (0,) and both.obstacles.min_clearance.shape == (0,)


# ---- straight paths with unknown timing (the carry-through) ----------------------------------
_point = hnp.arrays(np.float64, 3, elements=st.floats(-2.0, 2.0))
_GRID = np.linspace(0.0, 1.0, 201)


def _dense_distances(p0, p1, q0, q1):
    """‖p(s) − q(u)‖ on a 201 × 201 grid of (s, u)."""
    p = p0 + _GRID[:, None] * (p1 - p0)  # (S, d)
    q = q0 + _GRID[:, None] * (q1 - q0)  # (U, d)
    return np.linalg.norm(p[:, None, :] - q[None, :, :], axis=-1)


@settings(max_examples=300, deadline=None)
@given(_point, _point, _point, _point, st.booleans(), st.booleans())
def test_segment_distance_is_the_least_distance_of_the_segments(p0, p1, q0, q1, pdot, qdot):
    """Never more than any sampled pair's distance (sound for clearance), and no more than
    the grid's resolution below the sampled least one (not needlessly strict)."""
    p1 = p0 if pdot else p1
    q1 = q0 if qdot else q1
    d = segment_distance(p0, p1, q0, q1)
    dense = _dense_distances(p0, p1, q0, q1)
    assert d <= dense.min() + 1e-9
    step = (np.linalg.norm(p1 - p0) + np.linalg.norm(q1 - q0)) / 200.0
    assert d >= dense.min() - step - 1e-9


def test_segment_distance_of_crossing_parallel_and_skew_segments():
    o, x, y = np.zeros(3), np.array([1.0, 0, 0]), np.array([0, 1.0, 0])
    assert segment_distance(-x, x, -y, y) == pytest.approx(0.0, abs=1e-15)  # crossing
    assert segment_distance(o, x, y, x + y) == pytest.approx(1.0, abs=1e-15)  # parallel
    z = np.array([0, 0, 0.5])
    assert segment_distance(-x, x, z - y, z + y) == pytest.approx(0.5, abs=1e-15)  # skew
    assert segment_distance(o, x, 2 * x, 3 * x) == pytest.approx(1.0, abs=1e-15)  # in line


@settings(max_examples=200, deadline=None)
@given(
    _point,
    _point,
    _point,
    hnp.arrays(np.float64, 3, elements=st.floats(-0.1, 0.1)),
    st.floats(0.05, 0.3),
    st.floats(0.0, 8.0),
)
def test_swept_clearance_holds_for_any_timing_of_the_path(start, end, centre, velocity, r, window):
    """Whatever the timing (s along the path, u·window the time), the CoG keeps at least the
    reported clearance from the sphere and from the post at their positions then."""
    radius = 0.2
    sphere = SphereObstacle(center=tuple(centre), radius=r, velocity=tuple(velocity))
    post = CylinderObstacle(
        center=(centre[0], centre[1]), radius=r, z_range=(-5.0, 5.0), velocity=tuple(velocity)
    )
    c_sweep = (centre, centre + window * velocity)
    for obstacles, dims in (((sphere,), ()), ((), (post,))):
        got = swept_clearance(start, end, window, obstacles, dims, radius)
        k = 3 if obstacles else 2
        dense = _dense_distances(start[:k], end[:k], c_sweep[0][:k], c_sweep[1][:k])
        assert (dense - r - radius).min() >= got - 1e-9


def test_the_carry_through_path_is_checked_against_posts_and_drifting_balls():
    post = CylinderObstacle(center=(1.0, 3.3), radius=0.1, z_range=(0.0, 1.5))
    env = Environment(cylinders=(post,))
    limits = FeasibilityLimits.from_vehicle(HIPPO3)
    from companion.planning.planner import Planner

    planner = Planner(HIPPO3, limits, environment=env)
    start = np.array([1.0, 2.6, 0.7])
    assert not planner.path_clear(start, np.array([1.0, 3.5, 0.7]), 8.0)  # through the post
    assert planner.path_clear(start, np.array([1.0, 2.9, 0.7]), 8.0)  # stops short of it
    assert not planner.path_clear(start, np.array([1.0, 4.5, 0.7]), 0.0)  # beyond the wall
    # a ball 0.6 m beside the path drifting towards it at 0.05 m/s: clear for 2 s, not for 8
    ball = SphereObstacle(center=(1.6, 3.0, 0.7), radius=0.1, velocity=(-0.05, 0.0, 0.0))
    planner = Planner(HIPPO3, limits, environment=Environment(spheres=(ball,)))
    end = np.array([1.0, 3.4, 0.7])
    assert planner.path_clear(start, end, 2.0) and not planner.path_clear(start, end, 8.0)
    # and the ball's position is taken at the environment time given
    assert not planner.path_clear(start, end, 2.0, environment_time=6.0)
