"""The shared thrust curve: forward model, inverse, dead band, asymmetry, saturation."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.model.thruster_model import ThrustCurve
from companion.model.vehicle import HIPPO3
from companion.params import ConfigError

CURVE = ThrustCurve.from_vehicle(HIPPO3)
ASYM = ThrustCurve(reverse_thrust_ratio=0.6)


def test_hippo3_figures_match_design() -> None:
    # ≈ 12.9 N per thruster at 50 rev/s (docs/design.md §3). The dead band is the curve's root,
    # 6.58 rev/s (docs/design.md's "~7.3 rev/s" is a rounder figure than the coefficients give).
    assert CURVE.deadband_speed == pytest.approx(6.577, abs=0.001)
    c2, c1, c0 = HIPPO3.thrust_coefficients
    n = CURVE.deadband_speed
    assert c2 * n * n + c1 * n + c0 == pytest.approx(0.0, abs=1e-12)
    assert CURVE.max_forward_thrust == pytest.approx(12.86, abs=0.01)
    assert CURVE.max_forward_thrust == pytest.approx(HIPPO3.max_thrust_per_thruster)
    assert CURVE.deadband_speed == pytest.approx(HIPPO3.deadband_speed)
    assert ASYM.max_reverse_thrust == pytest.approx(0.6 * ASYM.max_forward_thrust)


@pytest.mark.parametrize("curve", [CURVE, ASYM])
def test_inverse_of_forward_is_identity_over_usable_range(curve: ThrustCurve) -> None:
    n_db, n_max = curve.deadband_speed, curve.max_motor_speed
    speeds = np.concatenate(
        (np.linspace(n_db + 1e-9, n_max, 500), -np.linspace(n_db + 1e-9, n_max, 500))
    )
    np.testing.assert_allclose(curve.speed_from_thrust(curve.thrust_from_speed(speeds)), speeds)
    commands = speeds / n_max
    np.testing.assert_allclose(
        curve.command_from_thrust(curve.thrust_from_command(commands)), commands, atol=1e-12
    )


@settings(max_examples=200, deadline=None)
@given(st.floats(-12.0, 12.0), st.floats(0.3, 1.0))
def test_forward_of_inverse_is_identity_for_reachable_forces(force: float, ratio: float) -> None:
    curve = ThrustCurve(reverse_thrust_ratio=ratio)
    if -curve.max_reverse_thrust <= force <= curve.max_forward_thrust:
        assert float(curve.thrust_from_speed(curve.speed_from_thrust(force))) == pytest.approx(
            force, abs=1e-9
        )


def test_dead_band() -> None:
    inside = np.linspace(-CURVE.deadband_speed, CURVE.deadband_speed, 101)
    assert np.all(CURVE.thrust_from_speed(inside) == 0.0)
    just_above = CURVE.deadband_speed + 0.1
    assert float(CURVE.thrust_from_speed(just_above)) > 0.0
    assert float(CURVE.thrust_from_speed(-just_above)) < 0.0
    # zero force means motor off; a tiny force needs a speed just above the dead band
    assert float(CURVE.speed_from_thrust(0.0)) == 0.0
    assert float(CURVE.speed_from_thrust(1e-6)) == pytest.approx(CURVE.deadband_speed, abs=1e-4)
    assert float(CURVE.speed_from_thrust(-1e-6)) == pytest.approx(-CURVE.deadband_speed, abs=1e-4)


def test_reverse_asymmetry() -> None:
    n = np.array([20.0, 35.0, 50.0])
    np.testing.assert_allclose(ASYM.thrust_from_speed(-n), -0.6 * ASYM.thrust_from_speed(n))
    # the same reverse force needs more speed than forward
    assert float(-ASYM.speed_from_thrust(-3.0)) > float(ASYM.speed_from_thrust(3.0))


def test_saturation() -> None:
    n_max = CURVE.max_motor_speed
    assert float(CURVE.thrust_from_speed(80.0)) == pytest.approx(CURVE.max_forward_thrust)
    assert float(CURVE.thrust_from_speed(-80.0)) == pytest.approx(-CURVE.max_reverse_thrust)
    assert float(CURVE.speed_from_thrust(100.0)) == n_max
    assert float(CURVE.speed_from_thrust(-100.0)) == -n_max
    assert float(CURVE.command_from_thrust(100.0)) == 1.0
    assert float(CURVE.command_from_thrust(-100.0)) == -1.0
    np.testing.assert_array_equal(CURVE.speed_from_command([-3.0, 0.5, 2.0]), [-50.0, 25.0, 50.0])
    np.testing.assert_array_equal(CURVE.command_from_speed([-70.0, 25.0, 70.0]), [-1.0, 0.5, 1.0])
    np.testing.assert_array_equal(
        CURVE.saturated(
            [12.0, 13.0, 0.5 - CURVE.max_reverse_thrust, -0.5 - CURVE.max_reverse_thrust]
        ),
        [False, True, False, True],
    )


def test_vectorised_shapes_and_scalar_twin() -> None:
    speeds = np.linspace(-60.0, 60.0, 243).reshape(3, 81)
    forces = CURVE.thrust_from_speed(speeds)
    assert forces.shape == (3, 81)
    assert CURVE.speed_from_thrust(forces).shape == (3, 81)
    for curve in (CURVE, ASYM):
        twin = [curve.thrust_from_speed_scalar(float(n)) for n in speeds.ravel()]
        np.testing.assert_allclose(twin, curve.thrust_from_speed(speeds).ravel(), atol=1e-12)


def test_thrust_is_monotonic_in_command() -> None:
    u = np.linspace(-1.0, 1.0, 2001)
    f = CURVE.thrust_from_command(u)
    assert np.all(np.diff(f) >= 0.0)


def test_bad_parameters_and_inputs() -> None:
    with pytest.raises(ConfigError, match="quadratic"):
        ThrustCurve(coefficients=(0.0, 0.1, -0.8))
    with pytest.raises(ConfigError, match="reverse_thrust_ratio"):
        ThrustCurve(reverse_thrust_ratio=1.5)
    with pytest.raises(ConfigError, match="max_motor_speed"):
        ThrustCurve(max_motor_speed=-1.0)
    with pytest.raises(ConfigError, match="no positive thrust"):
        ThrustCurve(max_motor_speed=5.0)
    with pytest.raises(ValueError, match="finite"):
        CURVE.speed_from_thrust([1.0, float("nan")])


def test_list_twin_equals_vectorised() -> None:
    speeds = np.linspace(-70.0, 70.0, 281)
    for curve in (CURVE, ASYM):
        np.testing.assert_allclose(
            curve.thrust_from_speeds_scalar(speeds.tolist()),
            curve.thrust_from_speed(speeds),
            atol=1e-12,
        )
