"""The Euler-angle edge of the MAVSDK link: exact round trips, also in vertical dives."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.model.rotations import angle_between, from_axis_angle, multiply, quat_from_euler
from companion.params import ConfigError
from companion.runtime.link import LinkParams, euler_zyx_from_quaternion

component = st.floats(min_value=-1.0, max_value=1.0, allow_nan=False)


@settings(max_examples=500, deadline=None)
@given(w=component, x=component, y=component, z=component)
def test_round_trip_through_zyx_euler_is_exact(w, x, y, z):
    q = np.array([w, x, y, z])
    if np.linalg.norm(q) < 1e-3:
        q = np.array([1.0, 0, 0, 0])
    q /= np.linalg.norm(q)
    back = quat_from_euler(*euler_zyx_from_quaternion(q))
    assert float(angle_between(q, back)) < 1e-7


@pytest.mark.parametrize(
    "pitch", [math.pi / 2, -math.pi / 2, math.pi / 2 - 1e-10, math.pi / 2 - 1e-5]
)
@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.5])
def test_vertical_dive_gimbal_lock(pitch, yaw):
    # nose straight down (or up) with some heading and some roll about the body axis
    q = multiply(quat_from_euler(0.0, pitch, yaw), from_axis_angle([1.0, 0, 0], 0.3))
    roll, p, y = euler_zyx_from_quaternion(q)
    assert abs(abs(p) - math.pi / 2) < 1e-4
    assert float(angle_between(q, quat_from_euler(roll, p, y))) < 1e-7


def test_link_params_validation():
    assert LinkParams().url == "udpin://127.0.0.1:14540"
    with pytest.raises(ConfigError, match="deprecated"):
        LinkParams(url="udp://:14540")
    with pytest.raises(ConfigError, match="MAVSDK URL"):
        LinkParams(url="localhost")
    with pytest.raises(ConfigError, match=r"link\.telemetry_timeout"):
        LinkParams(telemetry_timeout=0.0)


def test_the_mavsdk_setpoint_keeps_reverse_thrust_and_clips_to_one():
    """A negative thrust is the brake (reverse thrust); clipping it to 0 would leave a catch to
    coast into the wall behind the ring."""
    from companion.control.controller import TrajectoryController
    from companion.model.vehicle import HIPPO3
    from companion.runtime.link import _mavsdk_attitude

    controller = TrajectoryController(HIPPO3)
    level = np.array([1.0, 0.0, 0.0, 0.0])
    brake = controller.thrust_setpoint(-6.0, level)
    assert brake.thrust_command < 0.0
    assert _mavsdk_attitude(brake).thrust_value == pytest.approx(brake.thrust_command)
    full = controller.thrust_setpoint(100.0, level)
    assert _mavsdk_attitude(full).thrust_value == pytest.approx(1.0)
    with pytest.raises(ValueError, match="non-finite"):
        _mavsdk_attitude(controller.thrust_setpoint(1.0, np.array([math.nan, 0.0, 0.0, 0.0])))
