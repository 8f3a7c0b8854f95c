"""The brake law and the stop model (companion.planning.braking)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from companion.model.vehicle import HIPPO3
from companion.params import ConfigError
from companion.planning import fused
from companion.planning.braking import (
    BrakingParams,
    StopModel,
    brake_force,
    brake_gain,
    stopping_distance,
    stopping_travel,
)

PARAMS = BrakingParams()
MODEL = StopModel.of(HIPPO3, PARAMS)


def _integrated_distance(u0: float, model: StopModel) -> float:
    """The stop of the model vehicle under the law, integrated numerically [m]."""

    def rhs(_t, y):
        v = max(y[1], 0.0)
        force = min(model.gain * v, model.max_thrust)
        return [v, (-force - model.damping * v) / model.mass]

    def rest(_t, y):
        return y[1] - 1e-9

    rest.terminal = True
    sol = solve_ivp(rhs, (0.0, 60.0), [0.0, u0], events=rest, rtol=1e-10, atol=1e-12)
    return u0 * model.reaction_time + float(sol.y[0, -1])


@pytest.mark.parametrize("u0", [0.01, 0.1, 0.3, 0.6, 0.9, 1.5])
def test_stopping_distance_is_the_exact_stop_of_the_model_vehicle(u0):
    assert float(stopping_distance(u0, MODEL)) == pytest.approx(
        _integrated_distance(u0, MODEL), rel=1e-6, abs=1e-9
    )


def test_the_stop_model_is_the_least_favourable_vehicle():
    assert MODEL.mass == pytest.approx(1.2 * HIPPO3.mass + HIPPO3.added_mass[0])
    assert MODEL.damping == pytest.approx(0.7 * HIPPO3.planning_damping)
    assert MODEL.gain == pytest.approx(brake_gain(HIPPO3, PARAMS))
    # a brake, not a coast: at 0.9 m/s under half the nominal vehicle's coast (0.57 m), a
    # quarter of the least favourable vehicle's (0.93 m)
    assert (
        float(stopping_distance(0.9, MODEL))
        < 0.5 * 0.9 * HIPPO3.planning_mass / HIPPO3.planning_damping
    )
    assert float(stopping_distance(0.9, MODEL)) < 0.3 * 0.9 * MODEL.mass / MODEL.damping


@settings(max_examples=200, deadline=None)
@given(u=st.floats(0.0, 3.0), du=st.floats(1e-6, 1.0))
def test_distance_grows_with_speed_and_travel_is_its_ratio(u, du):
    d0, d1 = stopping_distance(u, MODEL), stopping_distance(u + du, MODEL)
    assert d1 > d0
    if u > 1e-6:
        assert float(stopping_travel(u, MODEL)) * u == pytest.approx(float(d0), rel=1e-12)


def test_the_compiled_stop_travel_is_the_reference():
    speeds = np.concatenate([[0.0, 1e-12], np.linspace(1e-4, 2.0, 501)])
    consts = MODEL.as_array()
    compiled = np.array([fused._stop_travel(float(u), *map(float, consts)) for u in speeds])
    np.testing.assert_allclose(compiled, stopping_travel(speeds, MODEL), rtol=1e-14, atol=0.0)


def test_brake_force_opposes_the_velocity_and_is_capped():
    v = np.array([0.3, -0.1, 0.05])
    f = brake_force(v, HIPPO3, PARAMS)
    assert f @ v < 0.0 and np.linalg.norm(np.cross(f, v)) < 1e-12
    assert np.linalg.norm(f) == pytest.approx(brake_gain(HIPPO3, PARAMS) * np.linalg.norm(v))
    fast = brake_force(10.0 * v, HIPPO3, PARAMS)
    assert np.linalg.norm(fast) == pytest.approx(PARAMS.max_thrust)
    assert np.all(brake_force(np.zeros(3), HIPPO3, PARAMS) == 0.0)


def test_bad_values_name_the_key():
    with pytest.raises(ConfigError, match=r"braking\.time_constant"):
        BrakingParams(time_constant=0.0)
    with pytest.raises(ConfigError, match=r"braking\.damping_margin"):
        BrakingParams(damping_margin=1.0)
