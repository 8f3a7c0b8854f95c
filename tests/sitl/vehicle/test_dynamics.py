"""Physics sanity of the 6-DOF model: damping, terminal speed, conservation, RK4 accuracy."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.model import rotations
from companion.model.vehicle import DUECKER_HIPPOCAMPUS, HIPPO3
from sitl.vehicle.dynamics import (
    HydroModel,
    RigidBody,
    VehicleState,
    body_derivative,
    body_vector,
    kinetic_energy,
    potential_energy,
    rk4_step,
    state_from_vector,
    world_impulse,
)

NEUTRAL = HIPPO3.replace(buoyancy_compensation=1.0, center_of_buoyancy=(0.0, 0.0, 0.0))
"""hippo3 without restoring force/moment: axes decouple exactly."""

ZERO = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def _state(
    v_body: tuple[float, float, float] = (0.0, 0.0, 0.0),
    w: tuple[float, float, float] = (0.0, 0.0, 0.0),
    q: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0),
    p: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> VehicleState:
    qa = rotations.normalize(q)
    return VehicleState(
        time=0.0,
        position=np.array(p),
        velocity=rotations.to_rotation_matrix(qa) @ np.array(v_body),
        quaternion=qa,
        angular_velocity=np.array(w),
    )


@pytest.mark.parametrize("axis", range(6))
def test_coasting_decays_with_the_damping_time_constant(axis: int) -> None:
    model = HydroModel.from_vehicle(NEUTRAL)
    masses = (*model.translational_mass, *model.rotational_inertia)
    tau = masses[axis] / model.linear_damping[axis]
    nu = [0.0] * 6
    nu[axis] = 0.5
    start = _state(v_body=(nu[0], nu[1], nu[2]), w=(nu[3], nu[4], nu[5]))
    end = RigidBody(model).simulate(start, ZERO, tau)
    got = (*end.body_velocity, *end.angular_velocity)
    assert got[axis] == pytest.approx(0.5 * math.exp(-end.time / tau), rel=1e-9)
    assert end.time == pytest.approx(tau, abs=0.001)
    others = [abs(g) for i, g in enumerate(got) if i != axis]
    assert max(others) < 1e-12


def test_surge_time_constant_is_the_planning_model_one() -> None:
    model = HydroModel.from_vehicle(HIPPO3)
    assert model.surge_time_constant == pytest.approx(
        HIPPO3.planning_mass / HIPPO3.planning_damping
    )
    assert model.surge_time_constant == pytest.approx(3.42 / 5.39)


def test_constant_thrust_reaches_terminal_speed_f_over_d() -> None:
    model = HydroModel.from_vehicle(NEUTRAL)
    force = 4.0
    end = RigidBody(model).simulate(_state(), (force, 0, 0, 0, 0, 0), 8.0, h=0.002)
    assert end.body_velocity[0] == pytest.approx(force / NEUTRAL.linear_damping[0], rel=1e-4)


def test_terminal_speed_with_quadratic_damping() -> None:
    vehicle = DUECKER_HIPPOCAMPUS.replace(
        quadratic_damping=(3.0, 10.0, 10.0),
        buoyancy_compensation=1.0,
        center_of_buoyancy=(0.0, 0.0, 0.0),
    )
    model = HydroModel.from_vehicle(vehicle)
    force, d, d2 = 4.0, vehicle.linear_damping[0], 3.0
    expected = (-d + math.sqrt(d * d + 4 * d2 * force)) / (2 * d2)  # d u + d2 u² = F
    end = RigidBody(model).simulate(_state(), (force, 0, 0, 0, 0, 0), 8.0, h=0.002)
    assert end.body_velocity[0] == pytest.approx(expected, rel=1e-4)


def test_buoyant_vehicle_rises_at_heave_terminal_speed() -> None:
    model = HydroModel.from_vehicle(HIPPO3)
    end = RigidBody(model).simulate(_state(), ZERO, 6.0, h=0.002)
    net_up = (HIPPO3.buoyancy_compensation - 1.0) * HIPPO3.mass * HIPPO3.gravity
    assert end.velocity[2] == pytest.approx(-net_up / HIPPO3.linear_damping[2], rel=1e-3)


def test_restoring_moment_rights_a_pitched_vehicle() -> None:
    model = HydroModel.from_vehicle(HIPPO3.replace(buoyancy_compensation=1.0))
    nose_up = rotations.from_axis_angle([0.0, 1.0, 0.0], math.radians(30.0))
    start = _state(q=tuple(nose_up))
    end = RigidBody(model).simulate(start, ZERO, 0.5)
    assert end.angular_velocity[1] < 0.0  # pitching back down
    assert float(rotations.rotation_angle(end.quaternion)) < math.radians(30.0)
    # and rolled vehicles roll back
    rolled = _state(q=tuple(rotations.from_axis_angle([1.0, 0.0, 0.0], 0.5)))
    assert RigidBody(model).simulate(rolled, ZERO, 0.2).angular_velocity[0] < 0.0


def test_thrust_moves_the_vehicle_along_its_nose_in_world_frame() -> None:
    model = HydroModel.from_vehicle(NEUTRAL)
    yaw90 = rotations.from_axis_angle([0.0, 0.0, 1.0], math.pi / 2)
    dive = rotations.from_axis_angle([0.0, 1.0, 0.0], -math.pi / 2)
    for q, direction in ((yaw90, (0.0, 1.0, 0.0)), (dive, (0.0, 0.0, 1.0))):
        end = RigidBody(model).simulate(
            _state(q=tuple(q)),
            (3.0, 0, 0, 0, 0, 0),
            1.0,
        )
        assert end.velocity / np.linalg.norm(end.velocity) == pytest.approx(direction, abs=1e-9)


def _tumbling_start() -> VehicleState:
    return _state(
        v_body=(0.6, -0.2, 0.3),
        w=(1.5, -0.8, 2.0),
        q=tuple(rotations.from_axis_angle([0.3, -0.5, 0.8], 1.1)),
        p=(0.2, -0.1, 0.5),
    )


def test_energy_is_conserved_without_damping() -> None:
    model = HydroModel.from_vehicle(
        HIPPO3.replace(center_of_buoyancy=(0.01, -0.02, -0.03)), damping=False
    )
    start = _tumbling_start()
    e0 = kinetic_energy(model, start) + potential_energy(model, start)
    end = RigidBody(model).simulate(start, ZERO, 5.0)
    e1 = kinetic_energy(model, end) + potential_energy(model, end)
    assert e1 == pytest.approx(e0, rel=1e-8)
    # with damping the energy decreases
    damped = HydroModel.from_vehicle(HIPPO3.replace(center_of_buoyancy=(0.01, -0.02, -0.03)))
    e_damped = RigidBody(damped).simulate(start, ZERO, 5.0)
    assert kinetic_energy(damped, e_damped) + potential_energy(damped, e_damped) < e0 - 0.1


def test_impulse_is_conserved_without_damping_and_restoring() -> None:
    model = HydroModel.from_vehicle(HIPPO3, damping=False, restoring=False)
    start = _tumbling_start()
    lin0, ang0 = world_impulse(model, start)
    end = RigidBody(model).simulate(start, ZERO, 5.0)
    lin1, ang1 = world_impulse(model, end)
    np.testing.assert_allclose(lin1, lin0, atol=1e-9)
    np.testing.assert_allclose(ang1, ang0, atol=1e-9)
    # the motion is non-trivial (Munk moment, rigid-body tumbling)
    assert float(rotations.angle_between(start.quaternion, end.quaternion)) > 0.5


def test_quaternion_stays_unit_over_10000_steps() -> None:
    model = HydroModel.from_vehicle(HIPPO3, damping=False)
    body = RigidBody(model)
    x = body_vector(_tumbling_start())
    worst = 0.0
    worst_raw = 0.0

    def f(y: list[float]) -> list[float]:
        return body_derivative(model, y, ZERO)

    for _ in range(10_000):
        raw = rk4_step(f, x, 0.001)  # before renormalisation: the integrator's own drift
        worst_raw = max(worst_raw, abs(math.sqrt(sum(c * c for c in raw[3:7])) - 1.0))
        x = body.step(x, ZERO, 0.001)
        worst = max(worst, abs(math.sqrt(sum(c * c for c in x[3:7])) - 1.0))
    assert worst < 1e-14
    assert worst_raw < 1e-9


def test_rk4_converges_with_step_size() -> None:
    model = HydroModel.from_vehicle(HIPPO3)
    wrench = (3.0, 0.2, -0.1, 0.01, 0.05, -0.04)
    start = _tumbling_start()
    body = RigidBody(model)
    ref = body.simulate(start, wrench, 2.0, h=0.0001)
    errs = {}
    for h in (0.001, 0.002, 0.004):
        s = body.simulate(start, wrench, 2.0, h=h)
        errs[h] = max(
            float(np.abs(s.position - ref.position).max()),
            float(rotations.angle_between(s.quaternion, ref.quaternion)),
        )
    assert errs[0.001] < 1e-7  # 1 ms vs 0.1 ms agree to well below a micrometre / microradian
    ratio = errs[0.002] / errs[0.001]
    assert 10.0 < ratio < 24.0  # fourth order: halving h divides the error by ~16


def test_state_conversion_round_trip_and_validation() -> None:
    start = _tumbling_start()
    back = state_from_vector(body_vector(start), start.time, start.motor_speeds)
    # R (Rᵀ v) through BLAS (kernel-dependent rounding); speeds of order 1 m/s
    np.testing.assert_allclose(back.velocity, start.velocity, rtol=0, atol=1e-12)
    np.testing.assert_allclose(back.quaternion, start.quaternion)
    with pytest.raises(ValueError, match="position"):
        VehicleState(
            0.0, np.array([0.0, np.nan, 0.0]), np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3)
        )
    with pytest.raises(ValueError, match="quaternion"):
        VehicleState(0.0, np.zeros(3), np.zeros(3), np.zeros(4), np.zeros(3))
    with pytest.raises(ValueError, match="velocity"):
        VehicleState(0.0, np.zeros(3), np.zeros(2), np.array([1.0, 0, 0, 0]), np.zeros(3))
    copy = start.copy()
    copy.position[0] = 99.0
    assert start.position[0] != 99.0
    np.testing.assert_allclose(start.tip_position(0.2), start.position + 0.2 * start.rotation[:, 0])
