"""PX4 uuv_att_control law: error metric, saturation, gains from the .params file, and the
closed loop in the simulator (90° pitch step, 170° yaw flip, the 180° equilibrium)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.model import rotations
from companion.model.environment import Environment, Tank
from companion.runtime.px4_param_file import ParamFile
from sitl.px4.attitude_control import (
    AttitudeGains,
    attitude_control,
    attitude_control_scalar,
    attitude_error,
    load_gains,
)
from sitl.simulation.scenario import InitialState, Scenario
from sitl.simulation.sim import AttitudeSetpoint, Simulation

GAINS = load_gains()
LEVEL = np.array([1.0, 0.0, 0.0, 0.0])


def _open_water(q0: np.ndarray) -> Simulation:
    """A vehicle at rest in a huge tank (no wall contacts during a test)."""
    scenario = Scenario(
        environment=Environment(
            tank=Tank(lower=(-100.0, -100.0, 0.0), upper=(100.0, 100.0, 200.0))
        ),
        start=InitialState(position=(0.0, 0.0, 100.0), quaternion=tuple(q0)),
    )
    return Simulation(scenario)


def _step_response(
    q0: np.ndarray, q_sp: np.ndarray, thrust: float, duration: float
) -> tuple[np.ndarray, np.ndarray]:
    """(times (K,), attitude error angles (K,) [rad]) sampled every 10 ms."""
    sim = _open_water(q0)
    sp = AttitudeSetpoint(q_sp, np.array([thrust, 0.0, 0.0]))
    times, errors = [], []
    for _ in range(round(duration / 0.01)):
        sim.step(sp, 0.01)
        state = sim.state
        assert np.all(np.isfinite(state.quaternion)) and np.all(np.isfinite(state.position))
        times.append(sim.time)
        errors.append(float(rotations.angle_between(state.quaternion, q_sp)))
    return np.array(times), np.array(errors)


def _time_constant(times: np.ndarray, errors: np.ndarray, e0: float) -> float:
    """First time the error falls to 1/e of its initial value [s]."""
    below = np.nonzero(errors <= e0 * math.exp(-1.0))[0]
    assert below.size, "the error never fell to 1/e"
    return float(times[below[0]])


@settings(max_examples=100, deadline=None)
@given(
    st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1)).filter(
        lambda a: math.hypot(*a) > 0.1
    ),
    st.floats(0.0, math.pi),
    st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1)).filter(
        lambda a: math.hypot(*a) > 0.1
    ),
    st.floats(-math.pi, math.pi),
)
def test_error_is_sin_theta_times_body_axis(
    axis: tuple[float, float, float], angle: float, ref_axis: tuple[float, float, float], ref: float
) -> None:
    q_sp = rotations.from_axis_angle(ref_axis, ref)
    k = np.asarray(axis) / np.linalg.norm(axis)
    q = rotations.multiply(q_sp, rotations.from_axis_angle(k, angle))  # R = R_d Exp(θ k)
    np.testing.assert_allclose(attitude_error(q, q_sp), math.sin(angle) * k, atol=1e-12)


def test_exactly_180_degrees_gives_no_error_signal() -> None:
    for axis in ([0, 0, 1], [0, 1, 0], [1, 0, 0], [1, 1, 0]):
        q = rotations.from_axis_angle(axis, math.pi)
        assert np.abs(attitude_error(q, LEVEL)).max() < 1e-15
        torque, _ = attitude_control(q, np.zeros(3), LEVEL, np.zeros(3), GAINS)
        assert np.abs(torque).max() < 1e-14


def test_torque_signs_saturation_and_feed_forward() -> None:
    nose_up = rotations.from_axis_angle([0, 1, 0], 0.02)  # inside UUV_TORQUE_SAT's range
    torque, _ = attitude_control(nose_up, np.zeros(3), LEVEL, np.zeros(3), GAINS)
    assert torque[1] == pytest.approx(-GAINS.pitch_p * math.sin(0.02))
    assert torque[0] == 0.0 and torque[2] == 0.0
    # damping opposes the rate; the feed-forward rate cancels it
    torque, _ = attitude_control(LEVEL, np.array([0.0, 0.0, 0.1]), LEVEL, np.zeros(3), GAINS)
    assert torque[2] == pytest.approx(-GAINS.yaw_d * 0.1)
    torque, _ = attitude_control(
        LEVEL, np.array([0.0, 0.0, 0.1]), LEVEL, np.zeros(3), GAINS, np.array([0.0, 0.0, 0.1])
    )
    assert torque[2] == 0.0
    # saturation at UUV_TORQUE_SAT / UUV_THRUST_SAT
    big = rotations.from_axis_angle([1, 1, 1], 1.5)
    gains = AttitudeGains(torque_sat=0.2, thrust_sat=0.5)
    torque, thrust = attitude_control(big, np.zeros(3), LEVEL, np.array([0.9, -2.0, 0.1]), gains)
    assert np.abs(torque).max() == pytest.approx(0.2)
    np.testing.assert_allclose(thrust, [0.5, -0.5, 0.1])
    # non-finite commands become zero, as in PX4
    torque, thrust = attitude_control(
        LEVEL, np.array([np.nan, 0.0, 0.0]), LEVEL, np.array([np.inf, 0.0, 0.0]), GAINS
    )
    assert torque[0] == 0.0 and thrust[0] == 0.0


def test_batched_inputs() -> None:
    rng = np.random.default_rng(0)
    q = rotations.normalize(rng.normal(size=(7, 4)))
    qd = rotations.normalize(rng.normal(size=(7, 4)))
    w = rng.normal(size=(7, 3))
    torque, thrust = attitude_control(q, w, qd, np.zeros((7, 3)), GAINS)
    assert torque.shape == (7, 3) and thrust.shape == (7, 3)
    for i in range(7):
        single, _ = attitude_control(q[i], w[i], qd[i], np.zeros(3), GAINS)
        np.testing.assert_allclose(torque[i], single)


def test_gains_come_from_the_parameter_file(tmp_path: Path) -> None:
    assert GAINS == AttitudeGains(
        roll_p=4.0, roll_d=1.5, pitch_p=8.0, pitch_d=2.0, yaw_p=8.0, yaw_d=2.0,
        torque_sat=0.3, thrust_sat=1.0,
    )  # fmt: skip
    path = tmp_path / "x.params"
    path.write_text("1\t1\tUUV_PITCH_P\t6.5\t9\n1\t1\tOTHER_PARAM\t3\t6\n")
    gains = load_gains(path)
    assert gains.pitch_p == 6.5
    assert gains.yaw_d == AttitudeGains().yaw_d  # absent: PX4 default
    path.write_text("1\t1\tUUV_TORQUE_SAT\t1.5\t9\n")
    with pytest.raises(ValueError, match=r"x\.params.*torque_sat"):
        load_gains(path)
    assert Simulation().gains == AttitudeGains.from_param_file(ParamFile.load(GAINS_FILE))


GAINS_FILE = Path(__file__).resolve().parents[3] / "px4_params" / "hippocampus.params"


def test_90_degree_pitch_step_vertical_dive() -> None:
    dive = rotations.from_axis_angle([0, 1, 0], -math.pi / 2)  # nose straight down
    times, errors = _step_response(LEVEL, dive, thrust=0.0, duration=4.0)
    tau = _time_constant(times, errors, math.pi / 2)
    print(f"90 deg pitch step (no thrust): time constant {tau:.2f} s")
    assert 0.3 < tau < 1.2
    # residual: the buoyancy moment against a PD law without integrator (a few degrees)
    assert math.degrees(errors[-1]) < 5.0
    # with forward thrust the motors leave the dead band: better tracking
    times, errors = _step_response(LEVEL, dive, thrust=0.3, duration=4.0)
    assert math.degrees(errors[-1]) < 2.0


def test_pitch_through_the_vertical_has_no_singularity() -> None:
    # 120° nose down = past the vertical (Euler: yaw 180°, pitch −60°)
    beyond = rotations.from_axis_angle([0, 1, 0], -math.radians(120.0))
    _, errors = _step_response(LEVEL, beyond, thrust=0.3, duration=5.0)
    assert math.degrees(errors[-1]) < 3.0


def test_170_degree_yaw_flip() -> None:
    flip = rotations.from_axis_angle([0, 0, 1], math.radians(170.0))
    times, errors = _step_response(LEVEL, flip, thrust=0.0, duration=6.0)
    tau = _time_constant(times, errors, math.radians(170.0))
    print(f"170 deg yaw flip (no thrust): time constant {tau:.2f} s")
    assert 0.5 < tau < 3.0
    assert math.degrees(errors[-1]) < 5.0
    assert np.all(np.diff(errors) < 1e-3)  # monotonic approach, no overshoot to the far side


def test_exactly_180_degrees_is_an_equilibrium_in_the_stand_in() -> None:
    """PX4's metric gives no torque at 180°: the stand-in stays there (documented), while a
    vehicle a little off it turns round (with thrust, so the motors are out of the dead band)."""
    flip = rotations.from_axis_angle([0, 0, 1], math.pi)
    _, errors = _step_response(LEVEL, flip, thrust=0.2, duration=3.0)
    assert np.abs(errors - math.pi).max() < 1e-9
    near = rotations.from_axis_angle([0, 0, 1], math.radians(178.0))
    _, errors = _step_response(LEVEL, near, thrust=0.2, duration=8.0)
    assert math.degrees(errors[-1]) < 5.0


def test_scalar_twin_equals_the_vectorised_law() -> None:
    rng = np.random.default_rng(5)
    gains = AttitudeGains(torque_sat=0.5, thrust_sat=0.8)
    for i in range(300):
        q = rotations.normalize(rng.normal(size=4))
        qd = rotations.normalize(rng.normal(size=4))
        w = rng.normal(scale=2.0, size=3)
        thrust = rng.uniform(-1.5, 1.5, size=3)
        rates = rng.normal(size=3) if i % 2 else None
        ref_t, ref_f = attitude_control(q, w, qd, thrust, gains, rates)
        t, f = attitude_control_scalar(
            q.tolist(), w.tolist(), qd.tolist(), thrust.tolist(), gains,
            None if rates is None else rates.tolist(),
        )  # fmt: skip
        np.testing.assert_allclose(t, ref_t, atol=1e-14)
        np.testing.assert_allclose(f, ref_f, atol=1e-15)
    t, f = attitude_control_scalar(
        [1.0, 0, 0, 0], [float("nan"), 0, 0], [1.0, 0, 0, 0], [float("inf"), 0, 0], gains
    )
    assert t[0] == 0.0 and f[0] == 0.0
