"""PX4's attitude error metric and its inverse (companion.model.px4_attitude)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.model.px4_attitude import AttitudeGains, attitude_error, setpoint_for_error
from companion.params import ConfigError

component = st.floats(min_value=-1.0, max_value=1.0, allow_nan=False)


def _attitude(seed: int) -> np.ndarray:
    q = np.random.default_rng(seed).normal(size=4)
    return q / np.linalg.norm(q)


@settings(max_examples=200, deadline=None)
@given(ex=component, ey=component, ez=component, seed=st.integers(0, 2**31))
def test_setpoint_for_error_inverts_the_error_metric(ex, ey, ez, seed):
    q = _attitude(seed)
    e = np.array([ex, ey, ez])
    setpoint, clipped = setpoint_for_error(q, e)
    assert np.linalg.norm(setpoint) == pytest.approx(1.0)
    size = float(np.linalg.norm(e))
    assert clipped == (size > 1.0)
    expected = e if size <= 1.0 else e / size  # PX4's error signal is at most sin 90° = 1
    np.testing.assert_allclose(attitude_error(q, setpoint), expected, atol=1e-12)


def test_zero_error_is_the_current_attitude():
    q = _attitude(4)
    setpoint, clipped = setpoint_for_error(q, np.zeros(3))
    np.testing.assert_array_equal(setpoint, q)
    assert not clipped


def test_steady_rate_limit_and_gain_validation():
    gains = AttitudeGains()
    np.testing.assert_allclose(gains.max_steady_rate, [4.0 / 1.5, 2.0, 2.0])
    assert AttitudeGains(yaw_d=0.0).max_steady_rate[2] == math.inf

    class Params:
        source = "vehicle.params"

        def value(self, name, default):
            return {"UUV_PITCH_P": 6.0, "UUV_TORQUE_SAT": 2.0}.get(name, default)

    with pytest.raises(ConfigError, match=r"vehicle\.params.*torque_sat"):
        AttitudeGains.from_param_file(Params())
