"""Via states beside the obstacles that block the straight line to the ring."""

from __future__ import annotations

import numpy as np
import pytest

from companion.model.environment import CylinderObstacle, Environment, SphereObstacle
from companion.params import ConfigError
from companion.planning.via_sampler import (
    ABOVE,
    BELOW,
    LEFT,
    RIGHT,
    DetourParams,
    ViaSet,
    blocking_obstacles,
    line_frame,
    sample_vias,
)

START = np.array([1.0, 0.5, 0.75])
TARGET = np.array([1.0, 3.0, 0.75])
DISTANCE = 0.25  # vehicle radius + obstacle margin [m]
PARAMS = DetourParams()


def post(x=1.0, y=1.75, radius=0.08, z_range=(0.0, 1.5), velocity=(0.0, 0.0, 0.0)):
    return CylinderObstacle(center=(x, y), radius=radius, z_range=z_range, velocity=velocity)


def test_the_line_frame_is_orthonormal_with_left_horizontal_and_up_against_z():
    for d in ([0.0, 1.0, 0.0], [1.0, 1.0, -0.5], [0.0, 0.0, 1.0], [0.3, -0.2, 0.9]):
        d = np.asarray(d) / np.linalg.norm(d)
        left, up = line_frame(d)
        basis = np.stack([d, left, up])
        np.testing.assert_allclose(basis @ basis.T, np.eye(3), atol=1e-12)
        assert abs(left[2]) < 1e-12 and up[2] <= 0.0
    # heading north (NED), left is west
    left, up = line_frame(np.array([1.0, 0.0, 0.0]))
    np.testing.assert_allclose(left, [0.0, -1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(up, [0.0, 0.0, -1.0], atol=1e-12)


def test_what_blocks_the_line():
    env = Environment(
        spheres=(
            SphereObstacle(center=(1.1, 1.5, 0.75), radius=0.1),  # on the line
            SphereObstacle(center=(1.8, 1.5, 0.75), radius=0.1),  # 0.8 m off
            # 0.8 m off at t = 0, drifting onto the line within the window
            SphereObstacle(center=(1.8, 2.0, 0.75), radius=0.1, velocity=(-0.4, 0.0, 0.0)),
        ),
        cylinders=(
            post(),  # on the line, the whole depth
            post(z_range=(1.1, 1.5)),  # on the line's x, y, but below it
            post(z_range=(0.0, 0.6)),  # ends 0.15 m above the line: within the distance
        ),
    )
    blocking = blocking_obstacles(START, TARGET, env, DISTANCE, window=0.0)
    assert blocking == [0, 3, 5]
    assert blocking_obstacles(START, TARGET, env, DISTANCE, window=4.0) == [0, 2, 3, 5]


def test_nothing_blocks_no_vias():
    env = Environment(cylinders=(post(x=1.9),))
    assert len(sample_vias(START, TARGET, env, DISTANCE, PARAMS, 4.0)) == 0
    blocked = Environment(cylinders=(post(),))
    off = DetourParams(enabled=False)
    assert len(sample_vias(START, TARGET, blocked, DISTANCE, off, 4.0)) == 0
    assert len(sample_vias(START, START, blocked, DISTANCE, PARAMS, 4.0)) == 0


def test_vias_beside_a_post_abreast_of_it_at_the_sampled_clearances():
    obstacle = post(x=1.05)
    env = Environment(cylinders=(obstacle,))
    vias = sample_vias(START, TARGET, env, DISTANCE, PARAMS, 6.0)
    n = len(PARAMS.clearances) * len(PARAMS.speeds) * len(PARAMS.time_factors)
    assert len(vias) == 2 * n  # the post spans the water: left and right only
    assert set(vias.side.tolist()) == {LEFT, RIGHT} and set(vias.obstacle.tolist()) == {0}
    np.testing.assert_allclose(vias.position[:, 1], 1.75)  # abreast of the axis
    np.testing.assert_allclose(vias.position[:, 2], 0.75)  # at the line's depth
    gap = np.abs(vias.position[:, 0] - 1.05) - obstacle.radius - DISTANCE
    np.testing.assert_allclose(np.unique(np.round(gap, 12)), PARAMS.clearances)
    # heading +y (east), left is north (+x)
    assert np.all((vias.position[:, 0] > 1.05) == (vias.side == LEFT))
    speeds = np.linalg.norm(vias.velocity, axis=1)
    np.testing.assert_allclose(np.unique(np.round(speeds, 12)), PARAMS.speeds)
    np.testing.assert_allclose(vias.velocity[:, [0, 2]], 0.0, atol=1e-15)  # along the line
    # from rest: distance over the nominal mean speed, times each factor
    distance = np.linalg.norm(vias.position - START, axis=1)
    ratio = vias.time * PARAMS.nominal_speed / distance
    np.testing.assert_allclose(np.unique(np.round(ratio, 12)), PARAMS.time_factors)
    # under way at 1 m/s: the mean of that and the via speed when it is larger
    moving = sample_vias(START, TARGET, env, DISTANCE, PARAMS, 6.0, np.array([0.0, 1.0, 0.0]))
    mean = 0.5 * (1.0 + np.linalg.norm(moving.velocity, axis=1))
    ratio = moving.time * mean / np.linalg.norm(moving.position - START, axis=1)
    np.testing.assert_allclose(np.unique(np.round(ratio, 12)), PARAMS.time_factors)


def test_a_short_post_is_also_passed_over_and_under_and_a_sphere_on_four_sides():
    env = Environment(cylinders=(post(z_range=(0.7, 0.85)),))
    vias = sample_vias(START, TARGET, env, DISTANCE, PARAMS, 6.0)
    assert set(vias.side.tolist()) == {LEFT, RIGHT, ABOVE, BELOW}
    # 0.35 m beyond the ends (the wider clearance leaves too little water to the surface
    # and the bottom: 0.25 m each)
    np.testing.assert_allclose(vias.position[vias.side == ABOVE][:, 2], 0.7 - 0.35)
    np.testing.assert_allclose(vias.position[vias.side == BELOW][:, 2], 0.85 + 0.35)
    np.testing.assert_allclose(vias.position[vias.side >= ABOVE][:, :2] - [1.0, 1.75], 0.0)
    # a post reaching the surface cannot be passed over
    top_only = sample_vias(START, TARGET, Environment(cylinders=(post(z_range=(0.0, 0.85)),)),
                           DISTANCE, PARAMS, 6.0)  # fmt: skip
    assert set(top_only.side.tolist()) == {LEFT, RIGHT, BELOW}
    ball = Environment(spheres=(SphereObstacle(center=(1.0, 1.75, 0.75), radius=0.1),))
    vias = sample_vias(START, TARGET, ball, DISTANCE, PARAMS, 6.0)
    assert set(vias.side.tolist()) == {LEFT, RIGHT, ABOVE, BELOW}
    distance = np.linalg.norm(vias.position - [1.0, 1.75, 0.75], axis=1) - 0.1 - DISTANCE
    np.testing.assert_allclose(np.unique(np.round(distance, 12)), PARAMS.clearances)


def test_vias_are_placed_where_a_moving_obstacle_will_be():
    drifting = SphereObstacle(center=(1.0, 1.75, 0.75), radius=0.1, velocity=(0.1, 0.0, 0.0))
    vias = sample_vias(START, TARGET, Environment(spheres=(drifting,)), DISTANCE, PARAMS, 6.0)
    # the vehicle passes it after 1.25 m at the nominal speed
    centre = np.array([1.0, 1.75, 0.75]) + 1.25 / PARAMS.nominal_speed * np.array([0.1, 0, 0])
    side = vias.side == LEFT
    gap = np.linalg.norm(vias.position[side] - centre, axis=1) - 0.1 - DISTANCE
    assert np.all(np.isin(np.round(gap, 12), PARAMS.clearances))


def test_via_times_leave_room_for_the_second_segment():
    env = Environment(cylinders=(post(),))
    vias = sample_vias(START, TARGET, env, DISTANCE, PARAMS, 3.0)
    assert len(vias) > 0
    assert vias.time.min() >= PARAMS.min_segment_time
    assert vias.time.max() <= 3.0 - PARAMS.min_segment_time


def test_via_sets_take_and_concatenate():
    env = Environment(cylinders=(post(),))
    vias = sample_vias(START, TARGET, env, DISTANCE, PARAMS, 6.0)
    two = ViaSet.concatenate(vias.take([0]), vias.take([3]))
    assert len(two) == 2
    np.testing.assert_array_equal(two.position, vias.position[[0, 3]])
    assert len(ViaSet.concatenate()) == 0 and len(ViaSet.empty()) == 0


def test_extra_horizons_beyond_the_direct_ones():
    np.testing.assert_allclose(DetourParams().extra_horizons(4.0), [4.5, 5.0, 5.5, 6.0])
    assert DetourParams(horizon_max=3.0).extra_horizons(4.0).size == 0
    assert DetourParams(enabled=False).extra_horizons(4.0).size == 0


@pytest.mark.parametrize(
    ("mapping", "message"),
    [
        ({"clearances": []}, "detours.clearances must not be empty"),
        ({"speeds": [0.0]}, "detours.speeds"),
        ({"max_rate_jump": -1.0}, "detours.max_rate_jump"),
        ({"goals_per_via": 0}, "detours.goals_per_via must be >= 1"),
        ({"horizon_count": -1}, "detours.horizon_count must be >= 0"),
        ({"speed": 1.0}, "speed"),
    ],
)
def test_bad_detour_settings_are_clear_errors(mapping, message):
    with pytest.raises(ConfigError, match=message):
        DetourParams.from_mapping(mapping)
