"""Goal sampling around the predicted ring."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.model.vehicle import HIPPO3
from companion.params import ConfigError
from companion.planning.goal_sampler import (
    GoalSamplingParams,
    RingGeometry,
    cap_pattern,
    disc_pattern,
    goal_grid,
    sample_goals,
)


def ring_track(K=8, normal=(0.0, 1.0, 0.0)):
    params = GoalSamplingParams(horizon_count=K)
    T = params.horizons()
    centres = np.array([1.0, 3.0, 0.7]) + np.outer(T, [0.1, 0.0, 0.02])
    normals = np.tile(np.asarray(normal, dtype=float), (K, 1))
    return params, T, centres, normals


def test_every_candidate_puts_the_nose_inside_the_ring_moving_through_it():
    params, T, centres, normals = ring_track()
    ring = RingGeometry(inner_radius=0.15)
    goals = sample_goals(centres, normals, T, np.array([1.0, 0.5, 0.7]), params, ring, HIPPO3)
    assert len(goals) == params.candidate_count == 8 * 8 * 8 * 3 * 3
    c = centres[goals.horizon_index]
    n = normals[goals.horizon_index]
    np.testing.assert_allclose(goals.duration, T[goals.horizon_index])
    # tip in the ring plane, within inner radius − hull − margin of the centre
    offset = goals.tip - c
    np.testing.assert_allclose(np.einsum("ij,ij->i", offset, n), 0.0, atol=1e-12)
    limit = ring.inner_radius - HIPPO3.hull_radius - params.catch_margin
    assert np.all(np.linalg.norm(offset, axis=1) <= limit + 1e-12)
    # directions: unit, within the cap around the normal
    np.testing.assert_allclose(np.linalg.norm(goals.direction, axis=1), 1.0)
    cos_angle = np.einsum("ij,ij->i", goals.direction, n)
    assert np.all(cos_angle >= math.cos(params.cap_angle) - 1e-12)
    # vehicle CoG behind the tip along the body axis
    np.testing.assert_allclose(goals.position, goals.tip - HIPPO3.tip_length * goals.direction)
    # required force F = m̃ a + d v + f_b is along the approach direction with the sampled thrust
    force = (
        HIPPO3.planning_mass * goals.acceleration
        + HIPPO3.planning_damping * goals.velocity
        + np.asarray(HIPPO3.planning_force_offset)
    )
    magnitude = np.linalg.norm(force, axis=1)
    np.testing.assert_allclose(force, magnitude[:, None] * goals.direction, atol=1e-12)
    assert set(np.round(magnitude, 9)) == set(params.end_thrusts)
    speeds = np.einsum("ij,ij->i", goals.velocity, goals.direction)
    assert set(np.round(speeds, 9)) == set(params.end_speeds)


def test_the_approach_side_follows_the_vehicle():
    params, T, centres, normals = ring_track(normal=(0.0, 1.0, 0.0))
    ring = RingGeometry()
    # vehicle at larger y than the ring: it must approach along −y
    goals = sample_goals(centres, normals, T, np.array([1.0, 3.9, 0.7]), params, ring, HIPPO3)
    assert np.all(goals.direction[:, 1] < 0)
    fixed = GoalSamplingParams(horizon_count=8, approach_from_vehicle_side=False)
    goals = sample_goals(centres, normals, T, np.array([1.0, 3.9, 0.7]), fixed, ring, HIPPO3)
    assert np.all(goals.direction[:, 1] > 0)


def test_the_grid_of_some_horizons_is_those_rows_of_the_grid_of_all():
    """The planner builds one grid of every horizon and takes the direct ones' rows from it:
    the same numbers as a grid of those horizons alone."""
    params, T, centres, normals = ring_track(K=12)
    rng = np.random.default_rng(5)
    centres = centres + rng.normal(0.0, 0.3, centres.shape)
    normals = normals + rng.normal(0.0, 0.4, normals.shape)  # each row another basis helper
    velocities = rng.normal(0.0, 0.2, centres.shape)
    vehicle = np.array([1.0, 0.5, 0.7])
    rows = T <= T[7]
    ring = RingGeometry()
    args = (vehicle, params, ring, HIPPO3, 0.7)
    whole = goal_grid(centres, normals, T, *args, velocities)
    part = goal_grid(centres[rows], normals[rows], T[rows], *args, velocities[rows])
    taken = whole.horizon_rows(rows)
    assert len(taken) == len(part)
    for name in ("horizons", "tips", "directions", "ring_velocities", "speeds", "angles"):
        np.testing.assert_array_equal(getattr(taken, name), getattr(part, name))
        assert getattr(taken, name).flags.c_contiguous


def test_free_end_acceleration_leaves_it_nan():
    params = GoalSamplingParams(horizon_count=3, free_end_acceleration=True)
    T = params.horizons()
    goals = sample_goals(
        np.tile([1.0, 2.0, 0.7], (3, 1)),
        np.tile([1.0, 0, 0], (3, 1)),
        T,
        np.zeros(3),
        params,
        RingGeometry(),
        HIPPO3,
    )
    assert len(goals) == params.candidate_count == 3 * 8 * 8 * 3
    assert np.all(np.isnan(goals.acceleration))


def test_patterns():
    disc = disc_pattern(50, rotation=0.3)
    assert disc.shape == (50, 2) and np.all(np.linalg.norm(disc, axis=1) <= 1 + 1e-12)
    np.testing.assert_array_equal(disc[0], [0.0, 0.0])
    cap = cap_pattern(30, math.radians(20))
    np.testing.assert_allclose(np.linalg.norm(cap, axis=1), 1.0)
    np.testing.assert_allclose(cap[0], [0, 0, 1])
    assert np.all(cap[:, 2] >= math.cos(math.radians(20)) - 1e-12)
    assert disc_pattern(1).shape == (1, 2) and cap_pattern(1, 0.1).shape == (1, 3)


def test_inputs_are_validated():
    params, T, centres, normals = ring_track()
    with pytest.raises(ValueError, match="same K horizons"):
        sample_goals(centres[:3], normals, T, np.zeros(3), params, RingGeometry(), HIPPO3)
    bad = centres.copy()
    bad[2, 0] = np.nan
    with pytest.raises(ValueError, match="ring_positions must be finite"):
        sample_goals(bad, normals, T, np.zeros(3), params, RingGeometry(), HIPPO3)
    with pytest.raises(ConfigError, match=r"sampling\.horizon_max"):
        GoalSamplingParams(horizon_min=3.0, horizon_max=1.0)
    with pytest.raises(ConfigError, match=r"sampling\.cap_angle"):
        GoalSamplingParams(cap_angle=2.0)
    with pytest.raises(ConfigError, match=r"ring\.outer_radius"):
        RingGeometry(inner_radius=0.2, outer_radius=0.1)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), flip=st.booleans(), axis_aligned=st.booleans())
def test_the_compiled_grid_factors_are_numpy_s_bit_for_bit(seed, flip, axis_aligned):
    """The compiled planner's per-horizon factors (fused.grid_factors) against goal_grid's
    numpy ones, on random rings — normals of any length and direction, some exactly along an
    axis or with equal components (the basis helper's ties)."""
    from companion.planning import fused
    from companion.planning.goal_sampler import grid_factors

    rng = np.random.default_rng(seed)
    k = int(rng.integers(1, 20))
    centres = rng.uniform([0.0, 0.0, 0.0], [2.0, 4.0, 1.5], (k, 3))
    normals = rng.normal(size=(k, 3)) * rng.uniform(0.1, 5.0, (k, 1))
    if axis_aligned:
        normals[::2] = np.eye(3)[rng.integers(0, 3, normals[::2].shape[0])] * rng.choice([-1, 1])
        normals[1::3] = np.array([1.0, -1.0, 1.0]) / math.sqrt(3.0)
    vehicle = rng.uniform([0.0, 0.0, 0.0], [2.0, 4.0, 1.5])
    disc = disc_pattern(int(rng.integers(1, 30)), float(rng.uniform(0, 6))) * 0.07
    cap = cap_pattern(int(rng.integers(1, 30)), 0.4, float(rng.uniform(0, 6)))
    ref = grid_factors(centres, normals, vehicle, flip, disc, cap)
    got = fused.grid_factors(centres, normals, vehicle, flip, disc, cap)
    for a, b in zip(got, ref, strict=True):
        assert a.shape == b.shape
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(np.signbit(a), np.signbit(b))  # zeros' signs too
