"""The Simulation stepping API: setpoints, rounding, copies, reset, determinism, neutral."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.model import rotations
from companion.model.environment import Environment, Tank
from companion.model.thruster_model import ThrustCurve
from companion.model.vehicle import HIPPO3
from sitl.px4.attitude_control import AttitudeGains, load_gains
from sitl.simulation.scenario import Disturbance, InitialState, Scenario, load_scenario
from sitl.simulation.sim import AttitudeSetpoint, Simulation, upright_setpoint
from sitl.vehicle.dynamics import VehicleState

EAST = rotations.from_axis_angle([0, 0, 1], math.pi / 2)


def test_setpoint_validation_and_normalisation() -> None:
    sp = AttitudeSetpoint(np.array([2.0, 0.0, 0.0, 0.0]), np.array([0.5, 0.0, 0.0]))
    np.testing.assert_array_equal(sp.quaternion, [1.0, 0.0, 0.0, 0.0])
    assert sp.body_rates is None
    with pytest.raises(ValueError):
        sp.quaternion[0] = 3.0  # read-only
    with pytest.raises(ValueError, match="quaternion"):
        AttitudeSetpoint(np.zeros(4), np.zeros(3))
    with pytest.raises(ValueError, match="thrust_body"):
        AttitudeSetpoint(np.array([1.0, 0, 0, 0]), np.zeros(2))
    with pytest.raises(ValueError, match="body_rates"):
        AttitudeSetpoint(np.array([1.0, 0, 0, 0]), np.zeros(3), np.array([0.0, np.nan, 0.0]))
    assert upright_setpoint(math.pi / 2, 0.2).quaternion == pytest.approx(EAST)


def test_step_rounds_to_whole_physics_steps() -> None:
    sim = Simulation()
    r = sim.step(None, 0.0104)
    assert r.physics_steps == 10 and sim.time == pytest.approx(0.010)
    assert (r.time_start, r.time_end) == (0.0, pytest.approx(0.010))
    assert sim.step(None, 0.0).physics_steps == 0
    for bad in (-0.01, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="dt"):
            sim.step(None, bad)
    fine = Simulation(physics_dt=0.0005)
    assert fine.step(None, 0.01).physics_steps == 20
    assert Simulation().control_interval == 4  # 250 Hz attitude control at 1 ms physics
    with pytest.raises(ValueError, match="physics_dt"):
        Simulation(physics_dt=0.0)


def test_state_is_a_copy_and_reset_returns_to_the_start() -> None:
    sim = Simulation()
    start = load_scenario("default").start
    s = sim.state
    np.testing.assert_allclose(s.position, start.position)
    np.testing.assert_allclose(s.quaternion, start.quaternion)
    s.position[0] = 42.0
    assert sim.state.position[0] == pytest.approx(start.position[0])
    sim.step(upright_setpoint(math.pi / 2, 0.5), 1.0)
    assert sim.state.position[1] > start.position[1] + 0.1
    sim.reset()
    assert sim.time == 0.0 and sim.catches == 0
    np.testing.assert_allclose(sim.state.position, start.position)
    np.testing.assert_array_equal(sim.state.motor_speeds, 0.0)
    other = VehicleState.at_rest((0.5, 1.0, 1.0), EAST, time=7.5)
    sim.reset(other)
    assert sim.time == 7.5
    np.testing.assert_allclose(sim.state.position, (0.5, 1.0, 1.0))
    with pytest.raises(ValueError, match="motor_speeds"):
        sim.reset(VehicleState.at_rest(motor_count=3))


def test_neutral_setpoint_stops_the_motors() -> None:
    sim = Simulation()
    r = sim.step(upright_setpoint(math.pi / 2, 0.5), 0.5)
    assert np.all(r.motor_commands > 0.3) and r.thrust_command[0] == pytest.approx(0.5)
    r = sim.step(None, 0.5)
    np.testing.assert_array_equal(r.motor_commands, 0.0)
    np.testing.assert_array_equal(r.torque_command, 0.0)
    assert np.abs(sim.state.motor_speeds).max() < 1e-6


def test_terminal_speed_through_the_thruster_chain() -> None:
    vehicle = HIPPO3.replace(buoyancy_compensation=1.0, center_of_buoyancy=(0.0, 0.0, 0.0))
    big = Environment(tank=Tank(lower=(-100, -100, 0), upper=(100, 100, 100)))
    sim = Simulation(
        Scenario(environment=big, start=InitialState(position=(0, 0, 50))), vehicle=vehicle
    )
    sim.step(AttitudeSetpoint(np.array([1.0, 0, 0, 0]), np.array([0.4, 0.0, 0.0])), 6.0)
    force = vehicle.thruster_count * float(
        ThrustCurve.from_vehicle(vehicle).thrust_from_command(0.4)
    )
    assert sim.state.velocity[0] == pytest.approx(force / vehicle.linear_damping[0], rel=1e-3)
    assert abs(sim.state.velocity[1]) < 1e-9 and abs(sim.state.velocity[2]) < 1e-9


def _trajectory(sim: Simulation) -> np.ndarray:
    out = []
    for k in range(100):
        yaw = math.pi / 2 + 0.5 * math.sin(0.1 * k)
        sim.step(upright_setpoint(yaw, 0.3), 0.02)
        s = sim.state
        out.append(np.concatenate((s.position, s.quaternion, s.velocity, s.motor_speeds)))
    return np.array(out)


def test_runs_are_deterministic_and_seeded() -> None:
    np.testing.assert_array_equal(_trajectory(Simulation()), _trajectory(Simulation()))
    base = load_scenario("default")
    noisy = Scenario(
        name="noisy", ring=base.ring, start=base.start,
        disturbance=Disturbance(force_std=0.3, torque_std=0.01, correlation_time=0.5),
    )  # fmt: skip
    a = _trajectory(Simulation(noisy, seed=1))
    np.testing.assert_array_equal(a, _trajectory(Simulation(noisy, seed=1)))
    b = _trajectory(Simulation(noisy, seed=2))
    assert np.abs(a - b).max() > 1e-3
    sim = Simulation(noisy, seed=2)
    _trajectory(sim)
    sim.reset(seed=1)
    np.testing.assert_array_equal(_trajectory(sim), a)
    assert np.abs(sim.disturbance_wrench).max() > 0.0


def test_gains_can_be_replaced_at_run_time() -> None:
    sim = Simulation()
    soft = AttitudeGains(yaw_p=0.0, yaw_d=0.0, thrust_sat=1.0)
    sim.gains = soft
    r = sim.step(upright_setpoint(0.0, 0.0), 0.1)  # 90° yaw error, no yaw gain: no yaw torque
    assert r.torque_command[2] == 0.0
    sim.gains = load_gains()
    r = sim.step(upright_setpoint(0.0, 0.0), 0.1)
    assert r.torque_command[2] != 0.0


def test_straight_swim_in_the_default_scenario_crosses_the_ring_plane_and_hits_the_wall() -> None:
    # the default ring circles slowly around y = 2.8; a straight swim along +y at the
    # circle's centre height eventually crosses the ring plane: one RingPass, some outcome
    sim = Simulation()
    report = sim.step(upright_setpoint(math.pi / 2, 0.3), 4.0)
    assert len(report.ring_passes) == 1
    assert report.wall_collisions and report.wall_collisions[0].wall == "y_max"
    assert report.collided
