"""The inversion of PX4's attitude law (companion.control.attitude_inversion)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.control.attitude_inversion import AttitudeLawInversion, AttitudeReference
from companion.model.allocation import ControlAllocation
from companion.model.px4_attitude import AttitudeGains, attitude_error
from companion.model.rotations import from_axis_angle, multiply
from companion.model.vehicle import HIPPO3
from companion.params import ConfigError

GAINS = AttitudeGains(thrust_sat=1.0)
INVERSION = AttitudeLawInversion(HIPPO3, GAINS)
small = st.floats(min_value=-1.0, max_value=1.0, allow_nan=False)


def _reference(seed: int, rate_scale: float, accel_scale: float) -> AttitudeReference:
    rng = np.random.default_rng(seed)
    q = rng.normal(size=4)
    return AttitudeReference(
        quaternion=q / np.linalg.norm(q),
        rates=rate_scale * rng.uniform(-1, 1, 3),
        acceleration=accel_scale * rng.uniform(-1, 1, 3),
    )


@settings(max_examples=100, deadline=None)
@given(
    seed=st.integers(0, 2**31),
    tilt=st.floats(0.0, 0.3),
    wx=small,
    wy=small,
    wz=small,
    thrust=st.floats(0.2, 0.8),
)
def test_px4_law_at_the_setpoint_gives_the_tracking_law_with_feedforward(
    seed, tilt, wx, wy, wz, thrust
):
    """τ_PX4 = −P e(R_sp, R) − D ω equals τ_ff − P e(R_ref, R) − D (ω − ω_ref) for any ω."""
    ref = _reference(seed, 0.6, 2.0)
    q = multiply(ref.quaternion, from_axis_angle([wz, wx, wy + 1e-3], tilt))  # tracking error
    omega = np.array([wx, wy, wz])
    out = INVERSION.setpoint(q, ref, np.array([0.3, 0.02, -0.01]), thrust)
    assert not out.error_clipped
    px4 = -GAINS.p * attitude_error(q, out.quaternion) - GAINS.d * omega
    wanted = (
        out.torque - GAINS.p * attitude_error(q, ref.quaternion) - GAINS.d * (omega - ref.rates)
    )
    np.testing.assert_allclose(px4, wanted, atol=1e-12)


@pytest.mark.parametrize("thrust", [0.0, 0.2, 0.5, 0.9])
def test_normalised_torque_gives_the_moment_through_allocation_and_thrust_curve(thrust):
    allocation = ControlAllocation.from_vehicle(HIPPO3)
    # axis by axis (the inversion neglects the small coupling of simultaneous axes through the
    # curve's nonlinearity)
    for moment in ([0.0, 0.05, 0.0], [0.0, -0.12, 0.0], [0.002, 0.0, 0.0], [0.0, 0.0, -0.2]):
        torque, saturated = INVERSION.normalised_torque(np.array(moment), thrust)
        assert not saturated
        produced = allocation.moment(torque.tolist(), thrust)
        # the moment per command is flat in the dead band: match the moment, not the command
        np.testing.assert_allclose(produced, moment, atol=1e-5)
    big, saturated = INVERSION.normalised_torque(np.array([0.0, 5.0, 0.0]), thrust)
    assert saturated and big[1] == pytest.approx(GAINS.torque_sat)


def test_a_steady_rate_needs_the_error_d_omega_over_p_and_beyond_p_over_d_is_clipped():
    level = np.array([1.0, 0.0, 0.0, 0.0])
    for rate, clipped in ((1.0, False), (1.9, False), (2.2, True)):
        ref = AttitudeReference(level, np.array([0.0, rate, 0.0]), np.zeros(3))
        out = INVERSION.setpoint(level, ref, np.zeros(3), 0.4)
        assert out.error_clipped == clipped
        if not clipped:  # D ω / P plus the small damping feed-forward
            assert -out.error[1] == pytest.approx(0.5 * rate, rel=0.02)


def test_gains_without_p_cannot_be_inverted():
    with pytest.raises(ConfigError, match="UUV_ROLL_P"):
        AttitudeLawInversion(HIPPO3, AttitudeGains(pitch_p=0.0))
