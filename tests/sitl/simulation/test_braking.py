"""The brake in the 6-DOF stand-in: the stop the planner's model promises is the stop the
vehicle makes, for every vehicle of the campaign's mismatch range (docs/design.md §5.6).

The companion's brake law (through its attitude compensation) flies the simulated vehicle —
PX4's attitude law, the allocation, the motors' lag, the reversible thrust curve with its 0.8
reverse ratio, the anisotropic hydrodynamics — from a speed along a direction up to 20° off the
hull axis (a pass at an angle to a moving ring). One control step of the last forward thrust
comes first (the step that sees the catch). The distance run along the initial velocity until
the vehicle is at rest must be within the planner's stopping distance, and the model must not
be much stricter than the least favourable vehicle needs.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from companion.control.controller import AttitudeThrustCommand, TrajectoryController
from companion.model.environment import Environment, Tank
from companion.model.rotations import from_axis_angle, multiply, to_rotation_matrix
from companion.model.vehicle import HIPPO3, VehicleParams
from companion.planning.braking import BrakingParams, StopModel, stopping_distance
from sitl.px4.attitude_control import load_gains
from sitl.simulation.scenario import InitialState, Scenario
from sitl.simulation.sim import AttitudeSetpoint, Simulation
from sitl.vehicle.dynamics import VehicleState

PERIOD = 0.02
BRAKING = BrakingParams()
MODEL = StopModel.of(HIPPO3, BRAKING)


def _vehicle(mass_factor: float, damping_factor: float) -> VehicleParams:
    return dataclasses.replace(
        HIPPO3,
        mass=HIPPO3.mass * mass_factor,
        linear_damping=tuple(d * damping_factor for d in HIPPO3.linear_damping),
    )


def _stop(vehicle: VehicleParams, speed: float, off_axis: float) -> tuple[float, float]:
    """(distance along the initial velocity [m], time [s]) to rest under the brake."""
    scenario = Scenario(
        environment=Environment(tank=Tank(lower=(-50.0, -50.0, 0.0), upper=(50.0, 50.0, 100.0))),
        start=InitialState(position=(0.0, 0.0, 50.0)),
    )
    sim = Simulation(scenario, vehicle=vehicle)
    q = from_axis_angle([0.0, 0.0, 1.0], 0.3)
    direction = to_rotation_matrix(multiply_yaw(q, off_axis))[:, 0]
    start = np.array([0.0, 0.0, 50.0])
    sim.reset(
        VehicleState(
            time=0.0,
            position=start,
            velocity=speed * direction,
            quaternion=q,
            angular_velocity=np.zeros(3),
            motor_speeds=np.zeros(4),
        )
    )
    controller = TrajectoryController(HIPPO3, gains=load_gains())
    cruise = controller.thrust_setpoint(HIPPO3.planning_damping * speed, q)  # the last step's
    sim.step(AttitudeSetpoint(cruise.quaternion, np.array([cruise.thrust_command, 0, 0])), PERIOD)
    drift = float(np.linalg.norm(HIPPO3.planning_force_offset)) / HIPPO3.planning_damping
    for _ in range(round(BRAKING.timeout / PERIOD)):
        state = sim.state
        x_body = to_rotation_matrix(state.quaternion)[:, 0]
        along = abs(float(state.velocity @ x_body))
        if (
            along < BRAKING.rest_speed
            and np.linalg.norm(state.velocity) < BRAKING.rest_speed + drift
        ):
            break
        command = controller.brake(state.velocity, state.quaternion, BRAKING)
        sim.step(
            AttitudeSetpoint(command.quaternion, np.array([command.thrust_command, 0, 0])), PERIOD
        )
    else:
        pytest.fail("the brake did not come to rest")
    return float((sim.state.position - start) @ direction), sim.time


def _fly(sim: Simulation, command: AttitudeThrustCommand) -> None:
    setpoint = AttitudeSetpoint(command.quaternion, np.array([command.thrust_command, 0.0, 0.0]))
    sim.step(setpoint, PERIOD)


def multiply_yaw(q: np.ndarray, angle: float) -> np.ndarray:
    """``q`` turned by ``angle`` [rad] about its own body z axis."""
    return multiply(q, from_axis_angle([0.0, 0.0, 1.0], angle))


@pytest.mark.parametrize("speed", [0.3, 0.6, 0.9, 1.2])
@pytest.mark.parametrize("mass_factor, damping_factor", [(1.2, 0.7), (1.0, 1.0), (0.8, 1.3)])
@pytest.mark.parametrize("off_axis_deg", [0.0, 20.0])
def test_the_vehicle_stops_within_the_planned_stopping_distance(
    speed, mass_factor, damping_factor, off_axis_deg
):
    distance, _ = _stop(_vehicle(mass_factor, damping_factor), speed, math.radians(off_axis_deg))
    assert 0.0 < distance <= float(stopping_distance(speed, MODEL)), (distance, speed)


@pytest.mark.parametrize("speed", [0.3, 0.9])
def test_the_model_is_not_much_stricter_than_the_least_favourable_vehicle(speed):
    distance, elapsed = _stop(_vehicle(1.2, 0.7), speed, 0.0)
    assert distance >= 0.6 * float(stopping_distance(speed, MODEL))
    assert elapsed < 1.5  # a brake, not a coast
