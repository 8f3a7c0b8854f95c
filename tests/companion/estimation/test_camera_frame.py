"""Camera-frame detections placed in the world: mount, pose history, clock map."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.estimation.camera_frame import (
    AFTER_POSE_HISTORY,
    BEFORE_POSE_HISTORY,
    NO_POSE,
    POSE_GAP,
    CameraMountParams,
    CameraPlacement,
    ClockOffset,
    PlacementError,
    PoseHistory,
    PoseSample,
    place,
)
from companion.estimation.detection_format import FRAME_CAMERA, FRAME_NED, RingDetection
from companion.model.rotations import angle_between, from_axis_angle, to_rotation_matrix
from companion.params import ConfigError

YAW_90 = from_axis_angle([0.0, 0.0, 1.0], math.pi / 2)  # nose towards +y (east)


def seen(position, normal=(1.0, 0.0, 0.0), stamp=10.0, covariance=None, normal_std=None):
    return RingDetection(
        stamp,
        np.asarray(position, dtype=float),
        np.asarray(normal, dtype=float),
        covariance=covariance,
        normal_std=normal_std,
        frame=FRAME_CAMERA,
    )


def test_a_ring_straight_ahead_of_the_nose_camera_lands_ahead_of_the_nose_in_the_world():
    pose = PoseSample(np.array([1.0, 0.5, 0.75]), YAW_90)
    world = place(seen([1.5, 0.1, -0.2]), pose, CameraMountParams())
    assert world.frame == FRAME_NED
    # camera at the nose (0.2 m along x_B = +y), ring 1.5 m further along it, 0.1 m to the
    # right of the image (= body +y = world -x when facing east) and 0.2 m up
    np.testing.assert_allclose(world.position, [1.0 - 0.1, 0.5 + 0.2 + 1.5, 0.75 - 0.2])
    np.testing.assert_allclose(world.normal, [0.0, 1.0, 0.0], atol=1e-15)
    assert world.stamp == 10.0


def test_the_mount_rotation_and_the_covariance_are_carried_into_the_world():
    # a camera looking down (its x along body +z): rotation about body y by -90 degrees
    down = from_axis_angle([0.0, 1.0, 0.0], -math.pi / 2)
    mount = CameraMountParams(
        position=(0.1, 0.0, 0.05), quaternion=tuple(down), attitude_std=0.0, stamp_std=0.0
    )
    pose = PoseSample(np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]))
    cov = np.diag([9e-4, 1e-4, 4e-4])
    world = place(seen([2.0, 0.0, 0.0], covariance=cov), pose, mount)
    np.testing.assert_allclose(world.position, [0.1, 0.0, 2.05], atol=1e-12)
    np.testing.assert_allclose(world.normal, [0.0, 0.0, 1.0], atol=1e-12)
    R = to_rotation_matrix(down)
    np.testing.assert_allclose(world.covariance, R @ cov @ R.T, atol=1e-15)
    assert world.covariance[2, 2] == pytest.approx(9e-4)  # the range error is now vertical


def test_the_attitude_uncertainty_widens_the_covariance_across_the_lever_arm_only():
    mount = CameraMountParams(attitude_std=0.01, stamp_std=0.0)
    pose = PoseSample(np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]))
    world = place(seen([1.0, 0.0, 0.0], covariance=np.eye(3) * 1e-6, normal_std=0.02), pose, mount)
    lever = 1.2  # mount 0.2 m + 1.0 m
    np.testing.assert_allclose(
        np.diag(world.covariance), [1e-6, 1e-6 + (0.01 * lever) ** 2, 1e-6 + (0.01 * lever) ** 2]
    )
    assert world.normal_std == pytest.approx(math.hypot(0.02, 0.01))


def test_the_stamps_uncertainty_widens_the_covariance_along_the_motion_it_sweeps():
    mount = CameraMountParams(attitude_std=0.0, stamp_std=0.02)
    # 1 m/s forward, yawing at 1 rad/s: the ring 1 m ahead of the nose camera sweeps sideways
    pose = PoseSample(
        np.zeros(3), np.array([1.0, 0, 0, 0]), np.array([1.0, 0, 0]), np.array([0, 0, 1.0])
    )
    world = place(seen([1.0, 0.0, 0.0], covariance=np.zeros((3, 3))), pose, mount)
    sweep = np.array([1.0, 1.2, 0.0])  # v + ω × (1.2 m along x)
    np.testing.assert_allclose(world.covariance, 0.02**2 * np.outer(sweep, sweep), atol=1e-15)


def history_moving_east(rate: float = 50.0, duration: float = 1.0) -> PoseHistory:
    """1 m/s east, yawing at 0.5 rad/s from yaw 0, PX4 times 100 + k / rate."""
    history = PoseHistory(duration=duration)
    for k in range(int(2 * rate)):
        t = 100.0 + k / rate
        q = from_axis_angle([0.0, 0.0, 1.0], 0.5 * (t - 100.0))
        history.add(t, [0.0, t - 100.0, 0.5], q, [0.0, 1.0, 0.0], [0.0, 0.0, 0.5])
    return history


def test_poses_are_interpolated_at_the_stamp_and_brought_forward_a_little_past_the_newest():
    history = history_moving_east()
    span = history.span
    assert span is not None and span[1] == pytest.approx(101.98)
    assert span[1] - span[0] <= 1.0 + 1e-9  # only the last second is kept
    t = 101.5 + 0.007  # between two samples
    pose = history.at(t, max_extrapolation=0.05, max_gap=0.1)
    np.testing.assert_allclose(pose.position, [0.0, t - 100.0, 0.5], atol=1e-12)
    truth = from_axis_angle([0.0, 0.0, 1.0], 0.5 * (t - 100.0))
    assert float(angle_between(pose.quaternion, truth)) < 1e-9  # slerp at constant rate
    ahead = history.at(102.02, max_extrapolation=0.05, max_gap=0.1)
    np.testing.assert_allclose(ahead.position, [0.0, 2.02, 0.5], atol=1e-12)
    truth = from_axis_angle([0.0, 0.0, 1.0], 0.5 * 2.02)
    assert float(angle_between(ahead.quaternion, truth)) < 1e-9


def test_stamps_outside_the_history_are_refused_with_their_reason():
    history = history_moving_east()
    with pytest.raises(PlacementError) as info:
        history.at(100.5, 0.05, 0.1)
    assert info.value.reason == BEFORE_POSE_HISTORY
    with pytest.raises(PlacementError) as info:
        history.at(102.2, 0.05, 0.1)
    assert info.value.reason == AFTER_POSE_HISTORY
    with pytest.raises(PlacementError) as info:
        PoseHistory().at(1.0, 0.05, 0.1)
    assert info.value.reason == NO_POSE
    gappy = PoseHistory()
    gappy.add(1.0, np.zeros(3), [1.0, 0, 0, 0], np.zeros(3), np.zeros(3))
    gappy.add(1.5, np.zeros(3), [1.0, 0, 0, 0], np.zeros(3), np.zeros(3))
    with pytest.raises(PlacementError) as info:
        gappy.at(1.2, 0.05, 0.1)
    assert info.value.reason == POSE_GAP


def test_a_repeated_sample_is_ignored_and_a_clock_going_back_restarts_the_history():
    history = history_moving_east()
    n = len(history)
    history.add(101.0, np.ones(3), [1.0, 0, 0, 0], np.zeros(3), np.zeros(3))  # older: a repeat
    assert len(history) == n and history.restarts == 0
    history.add(3.0, np.ones(3), [1.0, 0, 0, 0], np.zeros(3), np.zeros(3))  # PX4 rebooted
    assert len(history) == 1 and history.restarts == 1


def test_the_clock_offset_is_the_least_delayed_sample_of_the_window_and_follows_drift():
    rng = np.random.default_rng(3)
    clock = ClockOffset(window=10.0)
    assert clock.offset is None
    with pytest.raises(PlacementError, match=NO_POSE):
        clock.to_px4(5.0)
    boot = 1_765_500_000.0
    drift = 50e-6  # the companion's clock runs 50 ppm fast against PX4's
    for k in range(3000):  # 60 s at 50 Hz
        px4 = 20.0 + k * 0.02
        delay = 0.0003 + rng.exponential(0.002)
        clock.add(boot + px4 * (1 + drift) + delay, px4)
    px4_now = 20.0 + 2999 * 0.02
    true_offset = boot + px4_now * drift
    assert clock.offset is not None
    # the least delay (0.3 ms) over the window, whose oldest samples lag the drift by <= 0.5 ms
    assert 0.0003 - 10.0 * drift - 1e-6 <= clock.offset - true_offset <= 0.0003 + 1e-4
    now = boot + px4_now * (1 + drift) + 0.0003
    assert clock.to_px4(now) == pytest.approx(px4_now, abs=6e-4)
    clock.add(boot + 1.0, 0.5)  # PX4 restarted: a new clock
    assert clock.offset == pytest.approx(boot + 0.5)


def test_camera_placement_passes_world_frame_detections_and_places_camera_frame_ones():
    history = history_moving_east()
    clock = ClockOffset()
    wall = 1_765_500_000.0
    clock.add(wall + 100.0, 100.0)  # wall = PX4 time + 1_765_500_000
    placement = CameraPlacement(CameraMountParams(attitude_std=0.0), history, clock)
    ned = RingDetection(5.0, np.ones(3), np.array([1.0, 0.0, 0.0]))
    assert placement(ned) is ned
    world = placement(seen([1.0, 0.0, 0.0], stamp=wall + 101.0))  # yaw 0.5 rad at y = 1 m
    nose = np.array([math.cos(0.5), math.sin(0.5), 0.0])
    np.testing.assert_allclose(world.position, [0.0, 1.0, 0.5] + 1.2 * nose, atol=1e-12)
    with pytest.raises(PlacementError, match=BEFORE_POSE_HISTORY):
        placement(seen([1.0, 0.0, 0.0], stamp=wall + 99.0))


def test_mount_parameters_are_validated():
    assert CameraMountParams().rotation.shape == (3, 3)
    for kwargs, key in [
        ({"quaternion": (1.0, 0.1, 0.0, 0.0)}, "camera.quaternion"),
        ({"position": (0.2, math.nan, 0.0)}, "camera.position"),
        ({"max_gap": 0.0}, "camera.max_gap"),
        ({"attitude_std": -1.0}, "camera.attitude_std"),
    ]:
        with pytest.raises(ConfigError, match=key):
            CameraMountParams(**kwargs)
