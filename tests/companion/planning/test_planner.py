"""The per-step planner: the chosen primitive is feasible, reaches the ring and avoids obstacles."""

from __future__ import annotations

import numpy as np
import pytest

from companion.control.controller import start_acceleration
from companion.model.environment import Environment, SphereObstacle
from companion.model.rotations import from_axis_angle
from companion.model.vehicle import HIPPO3
from companion.planning.feasibility import FeasibilityLimits, force, force_rate, tip_position
from companion.planning.goal_sampler import GoalSamplingParams, RingGeometry
from companion.planning.planner import Planner, PlannerParams, PlanStatus, StartState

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
    t = prim.sample_times(2001)
    F = np.linalg.norm(force(prim, t, limits.mass, limits.damping), axis=-1)
    assert F.min() >= limits.f_min - 1e-9 and F.max() <= limits.f_max + 1e-9
    rate = np.linalg.norm(force_rate(prim, t, limits.mass, limits.damping), axis=-1) / F
    assert rate.max() <= limits.omega_max + 1e-9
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
    assert sum(plan.counts.values()) == plan.candidates
    assert 0 < plan.feasible <= plan.candidates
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
    """Neutrally buoyant at rest with no thrust: F(0) = 0 < f_min, the attitude is undefined."""
    planner = Planner(HIPPO3, LIMITS)
    positions, normals, T = ring_prediction()
    plan = planner.plan(at_rest(thrust=0.0), positions, normals, T)
    assert plan.status is PlanStatus.NO_FEASIBLE
    assert plan.counts["INFEASIBLE_THRUST_LOW"] > 0


def test_bad_start_state_is_a_clear_error():
    with pytest.raises(ValueError, match="start velocity must be 3 finite numbers"):
        StartState(np.zeros(3), np.array([np.nan, 0, 0]), np.zeros(3))
