"""Trajectory → attitude + thrust setpoints (companion.control.controller)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.control.controller import (
    ControllerParams,
    TrajectoryController,
    attitude_for_thrust_direction,
    flat_reference,
    start_acceleration,
)
from companion.model.rotations import from_axis_angle, multiply, to_rotation_matrix
from companion.model.thruster_model import ThrustCurve
from companion.model.vehicle import HIPPO3
from companion.planning.feasibility import force as required_force
from companion.planning.feasibility import force_acceleration, force_rate
from companion.planning.primitive import generate

unit = st.floats(min_value=-1.0, max_value=1.0, allow_nan=False)


def random_attitude(rng):
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


@settings(max_examples=200, deadline=None)
@given(dx=unit, dy=unit, dz=unit, seed=st.integers(0, 2**31))
def test_body_x_along_force_with_roll_nearest_the_current_one(dx, dy, dz, seed):
    direction = np.array([dx, dy, dz])
    if np.linalg.norm(direction) < 1e-3:
        direction = np.array([0.0, 0.0, 1.0])  # straight down: a vertical dive
    rng = np.random.default_rng(seed)
    current = random_attitude(rng)
    q = attitude_for_thrust_direction(direction, current)
    R = to_rotation_matrix(q)
    np.testing.assert_allclose(np.linalg.norm(q), 1.0)
    np.testing.assert_allclose(R[:, 0], direction / np.linalg.norm(direction), atol=1e-9)
    # among all rolls about the new x axis, the chosen y axis is closest to the current y axis
    y_now = to_rotation_matrix(current)[:, 1]
    best = R[:, 1] @ y_now
    for angle in np.linspace(-np.pi, np.pi, 73):
        rolled = to_rotation_matrix(multiply(q, from_axis_angle([1.0, 0, 0], angle)))
        assert rolled[:, 1] @ y_now <= best + 1e-9
    assert np.dot(q, current) >= 0.0


def test_vertical_dive_from_level_keeps_the_heading_axis():
    level = np.array([1.0, 0, 0, 0])  # body = world: nose north
    q = attitude_for_thrust_direction(np.array([0.0, 0.0, 1.0]), level)  # nose straight down
    R = to_rotation_matrix(q)
    np.testing.assert_allclose(R[:, 0], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(R[:, 1], [0, 1, 0], atol=1e-12)  # y stays east: pure pitch
    # the degenerate case: new x along the current y axis
    q2 = attitude_for_thrust_direction(np.array([0.0, 1.0, 0.0]), level)
    np.testing.assert_allclose(to_rotation_matrix(q2)[:, 0], [0, 1, 0], atol=1e-12)


def straight_line(v_end=0.5, T=2.0):
    return generate(
        np.array([0.5, 0.5, 0.7]),
        np.zeros(3),
        np.zeros(3),
        np.array([[1.5, 2.5, 1.0]]),
        np.array([[0.0, v_end, 0.0]]),
        np.array([[0.0, 0.0, 0.0]]),
        np.array([T]),
    )


def test_command_thrust_inverts_the_thrust_curve():
    # the planning model's own assumption (no compensation): x_B along F, thrust ‖F‖
    ctl = TrajectoryController(HIPPO3, ControllerParams(lookahead=0.3, attitude_compensation=False))
    prim = straight_line()
    cmd = ctl.command(prim, np.array([1.0, 0, 0, 0]))
    force = required_force(
        prim,
        np.array([0.3]),
        HIPPO3.planning_mass,
        HIPPO3.planning_damping,
        HIPPO3.planning_force_offset,
    )[0]
    assert cmd.thrust == pytest.approx(np.linalg.norm(force), rel=1e-9)
    np.testing.assert_allclose(
        to_rotation_matrix(cmd.quaternion)[:, 0], force / np.linalg.norm(force)
    )
    curve = ThrustCurve.from_vehicle(HIPPO3)
    assert 4 * float(curve.thrust_from_command(cmd.thrust_command)) == pytest.approx(cmd.thrust)
    assert 0.0 < cmd.thrust_command < 1.0 and not cmd.saturated


def test_saturation_and_neutral():
    ctl = TrajectoryController(HIPPO3)
    violent = generate(
        np.zeros(3),
        np.zeros(3),
        np.zeros(3),
        np.array([[3.0, 0, 0]]),
        np.zeros((1, 3)),
        np.zeros((1, 3)),
        np.array([0.3]),
    )
    cmd = ctl.command(violent, np.array([1.0, 0, 0, 0]))
    assert cmd.saturated and cmd.thrust_command == pytest.approx(1.0)
    assert cmd.thrust == pytest.approx(HIPPO3.max_total_thrust)
    q = random_attitude(np.random.default_rng(3))
    neutral = ctl.neutral(q)
    assert neutral.thrust == 0.0 and neutral.thrust_command == 0.0
    np.testing.assert_array_equal(neutral.quaternion, q)
    with pytest.raises(ValueError, match="exactly one primitive"):
        ctl.command(violent.take([0, 0]), q)


def curving_primitive():
    """A 2.5 s primitive from a moving start that turns in all three axes."""
    return generate(
        np.array([0.5, 0.5, 0.5]),
        np.array([0.1, 0.2, 0.0]),
        np.array([0.1, 0, 0]),
        np.array([[1.5, 2.5, 1.2]]),
        np.array([[0.0, 0.4, 0.3]]),
        np.zeros((1, 3)),
        np.array([2.5]),
    )


def test_body_rate_feedforward_matches_the_attitude_derivative():
    rng = np.random.default_rng(11)
    prim = curving_primitive()
    q = random_attitude(rng)
    h = 1e-5

    def planned(lookahead, q):
        params = ControllerParams(lookahead=lookahead, attitude_compensation=False)
        return TrajectoryController(HIPPO3, params).command(prim, q)

    for t in (0.1, 0.7, 1.5):
        c0 = planned(t, q)
        c1 = planned(t + h, c0.quaternion)
        R0, R1 = to_rotation_matrix(c0.quaternion), to_rotation_matrix(c1.quaternion)
        skew = R0.T @ (R1 - R0) / h  # ≈ [ω]× in body coordinates
        omega = np.array([skew[2, 1], skew[0, 2], skew[1, 0]])
        np.testing.assert_allclose(c0.body_rates, omega, atol=1e-4 * max(1.0, np.abs(omega).max()))
        assert abs(c0.body_rates[0]) < 1e-12  # no roll rate is ever commanded
        q = c0.quaternion


def test_start_acceleration_is_consistent_with_the_applied_thrust():
    q = from_axis_angle([0.0, 1.0, 0.0], 0.4)
    v = np.array([0.2, -0.1, 0.05])
    a0 = start_acceleration(v, q, 3.0, HIPPO3)
    force = HIPPO3.planning_mass * a0 + HIPPO3.planning_damping * v + HIPPO3.planning_force_offset
    np.testing.assert_allclose(force, 3.0 * to_rotation_matrix(q)[:, 0])


def test_planned_angular_acceleration_is_the_derivative_of_the_planned_rate():
    prim = curving_primitive()
    m, d = HIPPO3.planning_mass, HIPPO3.planning_damping
    q = np.array([1.0, 0.0, 0.0, 0.0])
    h = 1e-4

    def reference(t, q):
        ts = np.array([t])
        f = required_force(prim, ts, m, d, HIPPO3.planning_force_offset)[0]
        return flat_reference(
            f, force_rate(prim, ts, m, d)[0], force_acceleration(prim, ts, m, d)[0], q
        )

    for t in (0.1, 0.9, 2.0):
        r0 = reference(t, q)
        before, after = reference(t - h, r0.quaternion), reference(t + h, r0.quaternion)
        # body-frame derivative of the body rate: d/dt(Rᵀω) = Rᵀ α_world (ω × ω = 0)
        w_before = to_rotation_matrix(before.quaternion) @ before.rates
        w_after = to_rotation_matrix(after.quaternion) @ after.rates
        alpha_world = (w_after - w_before) / (2.0 * h)  # central difference, error O(h²)
        expected = to_rotation_matrix(r0.quaternion).T @ alpha_world
        np.testing.assert_allclose(
            r0.acceleration, expected, atol=1e-6 * max(1.0, abs(expected).max())
        )
        q = r0.quaternion


def test_compensated_thrust_is_the_force_projected_on_the_measured_body_axis():
    ctl = TrajectoryController(HIPPO3, ControllerParams(lookahead=0.3))
    prim = straight_line()
    for yaw in (0.0, 0.6, 1.2, 2.5):  # the force points east (+y); the hull turned by yaw
        q = from_axis_angle([0.0, 0.0, 1.0], yaw)
        cmd = ctl.command(prim, q)
        x_body = to_rotation_matrix(q)[:, 0]
        assert cmd.thrust == pytest.approx(float(cmd.force @ x_body), abs=0.05)
        np.testing.assert_allclose(
            to_rotation_matrix(cmd.reference_quaternion)[:, 0],
            cmd.force / np.linalg.norm(cmd.force),
            atol=1e-12,
        )
    # facing away from the force: reverse thrust, never the full force sideways
    back = ctl.command(prim, from_axis_angle([0.0, 0.0, 1.0], -np.pi / 2))
    assert back.thrust < 0.0 and back.thrust_command < 0.0


@pytest.mark.parametrize("error", [0.05, 0.4, 1.5])
def test_the_feedback_tilts_the_hull_within_its_cone_and_keeps_the_planned_rotation(error):
    """A held plan the vehicle has overshot by ``error`` metres along its path, near its end
    where the planned force is small: the correction points (nearly) backwards. The hull
    stays within max_correction_tilt of the planned direction (the corrected force acts
    through the thrust along it), and the rotation is the plan's own."""
    params = ControllerParams(attitude_compensation=False)
    controller = TrajectoryController(HIPPO3, params)
    prim = curving_primitive()
    at = 2.3
    t = np.array([at + params.lookahead])
    m, d = HIPPO3.planning_mass, HIPPO3.planning_damping
    planned = required_force(prim, t, m, d, HIPPO3.planning_force_offset)[0]
    x_plan = planned / np.linalg.norm(planned)
    q = attitude_for_thrust_direction(x_plan, np.array([1.0, 0.0, 0.0, 0.0]))
    now = np.array([at])
    ahead = prim.position(now)[0] + error * prim.velocity(now)[0] / np.linalg.norm(
        prim.velocity(now)[0]
    )
    command = controller.command(prim, q, at=at, position=ahead, velocity=prim.velocity(now)[0])
    x_cmd = to_rotation_matrix(command.quaternion)[:, 0]
    tilt = np.degrees(np.arccos(np.clip(x_cmd @ x_plan, -1.0, 1.0)))
    assert tilt <= np.degrees(params.max_correction_tilt) + 1e-9
    reference = flat_reference(
        planned, force_rate(prim, t, m, d)[0], force_acceleration(prim, t, m, d)[0], q
    )
    world_rate = to_rotation_matrix(reference.quaternion) @ reference.rates
    expected = world_rate - (world_rate @ x_cmd) * x_cmd  # roll-free about the new axis
    np.testing.assert_allclose(
        to_rotation_matrix(command.quaternion) @ command.body_rates, expected, atol=1e-12
    )
    assert abs(command.body_rates[0]) < 1e-12
    # the corrected force acts along the hull (here the commanded one: no compensation)
    assert command.thrust == pytest.approx(float(command.force @ x_cmd), abs=0.05)
    if error >= 0.4:  # the correction turns the hull as far as it may
        assert tilt == pytest.approx(np.degrees(params.max_correction_tilt), abs=1e-6)
