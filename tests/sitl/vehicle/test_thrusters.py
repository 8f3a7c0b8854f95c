"""Thruster geometry, wrench, allocation and saturation, motor lag."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.model.vehicle import DUECKER_HIPPOCAMPUS, HIPPO3
from sitl.simulation.sim import AttitudeSetpoint, Simulation
from sitl.vehicle.thrusters import ThrusterSet

THR = ThrusterSet.from_vehicle(HIPPO3)


@pytest.mark.parametrize("vehicle", [HIPPO3, DUECKER_HIPPOCAMPUS])
def test_allocation_is_the_scaled_plus_minus_quarter_mixer(vehicle) -> None:
    thr = ThrusterSet.from_vehicle(vehicle)
    a = thr.allocation  # (4, 6): roll, pitch, yaw, thrust x, y, z
    pos = np.asarray(vehicle.thruster_positions)
    np.testing.assert_allclose(a[:, 0], np.asarray(vehicle.thruster_spin))
    np.testing.assert_allclose(a[:, 1], np.sign(pos[:, 2]))
    np.testing.assert_allclose(a[:, 2], -np.sign(pos[:, 1]))
    np.testing.assert_allclose(a[:, 3], 1.0)
    np.testing.assert_array_equal(a[:, 4:], 0.0)  # no side or vertical force possible
    np.testing.assert_allclose(np.abs(a[:, :4]), 1.0)  # = 4 x hippo_control's ±0.25 table


def test_each_axis_command_produces_only_its_own_wrench() -> None:
    """Linearised (force proportional to command): effectiveness @ allocation is diagonal.

    The allocation is a pseudo-inverse (LAPACK's SVD, condition ~100 here), so its ±1 entries
    carry errors of ~1e-14 that depend on the CPU's BLAS/LAPACK kernels, and so do the zeros
    of the product. Each zero is compared with 1e-12 × the size of its own sum (Σ |e||a|,
    what rounding errors scale with): far above the kernels' noise, and still failing an
    allocation with one entry off by 1e-9 (a wrong sign or a swapped column couples by half
    the size). The diagonal is the sum of same-signed terms: every motor helps its axis."""
    e, a = THR.effectiveness, THR.allocation[:, :4]
    m = e @ a  # (6, 4)
    scale = np.abs(e) @ np.abs(a)  # (6, 4): the size of each entry's terms
    rows = [0, 1, 2, 3]  # roll, pitch, yaw moment, x force
    for col, row in enumerate(rows):
        assert m[row, col] == pytest.approx(scale[row, col], rel=1e-12)  # all terms add up
        others, sizes = np.delete(m[:, col], row), np.delete(scale[:, col], row)
        assert np.all(np.abs(others) <= 1e-12 * sizes), (col, others, sizes)


def test_wrench_signs_and_reaction_torque() -> None:
    f = 2.0
    for i, ((_, y, z), s) in enumerate(zip(HIPPO3.thruster_positions, HIPPO3.thruster_spin)):
        forces = np.zeros(4)
        forces[i] = f
        w = THR.wrench_from_forces(forces)
        np.testing.assert_allclose(
            w, [f, 0.0, 0.0, s * HIPPO3.reaction_torque_coefficient * f, z * f, -y * f]
        )
    # bottom thrusters (z > 0) pushing forward pitch the nose up (+q in FRD)
    bottom = np.array([p[2] > 0 for p in HIPPO3.thruster_positions], dtype=float)
    assert THR.wrench_from_forces(bottom)[4] > 0.0


def test_scalar_wrench_equals_vectorised() -> None:
    rng = np.random.default_rng(3)
    for speeds in rng.uniform(-60.0, 60.0, size=(50, 4)):
        np.testing.assert_allclose(
            THR.wrench_from_speeds_scalar(speeds.tolist()),
            THR.wrench_from_speeds(speeds),
            atol=1e-12,
        )


def test_full_thrust_drives_all_motors_to_one_and_torque_has_priority() -> None:
    np.testing.assert_allclose(THR.allocate([0, 0, 0], [1, 0, 0]), 1.0)
    np.testing.assert_allclose(THR.allocate([0, 0, 0], [-0.4, 0, 0]), -0.4)
    u = THR.allocate([0.0, 0.3, 0.0], [1.0, 0.0, 0.0])
    assert np.abs(u).max() == pytest.approx(1.0)
    # the pitch part is kept whole, thrust reduced to 0.7
    np.testing.assert_allclose(u, 0.7 + 0.3 * THR.allocation[:, 1])
    # torque beyond the motor range: direction kept, thrust dropped
    # (commands are of size 1: the motors whose roll and pitch parts cancel are compared with
    # 1e-12, not relatively — they come out as ±1e-16 or so, depending on the BLAS kernels)
    u = THR.allocate([0.8, 0.8, 0.0], [1.0, 0.0, 0.0])
    expected = (0.8 * THR.allocation[:, 0] + 0.8 * THR.allocation[:, 1]) / 1.6
    assert sorted(np.round(expected, 9).tolist()) == [-1.0, 0.0, 0.0, 1.0]
    np.testing.assert_allclose(u, expected, rtol=1e-12, atol=1e-12)
    # side and vertical thrust cannot be produced: ignored
    np.testing.assert_allclose(THR.allocate([0, 0, 0], [0.5, 1.0, -1.0]), 0.5)
    for _ in range(200):
        rng = np.random.default_rng(_)
        u = THR.allocate(rng.uniform(-2, 2, 3), rng.uniform(-2, 2, 3))
        assert np.all(np.abs(u) <= 1.0 + 1e-12)


def test_motor_lag_is_first_order_with_the_vehicle_time_constant() -> None:
    vehicle = HIPPO3.replace(motor_time_constant=0.05)
    sim = Simulation(vehicle=vehicle)
    sp = AttitudeSetpoint(sim.state.quaternion, np.array([0.6, 0.0, 0.0]))
    # the mean over the motors sees the thrust command only (torque columns sum to zero)
    sim.step(sp, 0.05)
    n_final = 0.6 * vehicle.max_motor_speed
    assert sim.state.motor_speeds.mean() == pytest.approx(n_final * (1 - math.exp(-1)), rel=1e-6)
    sim.step(sp, 0.5)
    assert sim.state.motor_speeds.mean() == pytest.approx(n_final, rel=1e-4)
    # neutral command: every motor spins down with the same lag
    before = sim.state.motor_speeds
    sim.step(None, 0.05)
    np.testing.assert_allclose(sim.state.motor_speeds, before * math.exp(-1), rtol=1e-6)


def test_instantaneous_motors_when_time_constant_is_zero() -> None:
    sim = Simulation(vehicle=HIPPO3.replace(motor_time_constant=0.0))
    sim.step(AttitudeSetpoint(sim.state.quaternion, np.array([0.5, 0.0, 0.0])), 0.001)
    assert sim.state.motor_speeds == pytest.approx(25.0, rel=1e-3)


def test_bad_geometry_is_rejected() -> None:
    with pytest.raises(ValueError, match="same"):
        ThrusterSet(positions=((0.0, 0.1, 0.1),), spin=(1.0, -1.0), curve=THR.curve)


def test_scalar_allocation_equals_the_vectorised_one() -> None:
    # commands are of size 1; the vectorised products go through BLAS (kernel-dependent
    # rounding), the scalar twin does not: 1e-12, not a few ulps
    rng = np.random.default_rng(11)
    for thr in (THR, ThrusterSet.from_vehicle(DUECKER_HIPPOCAMPUS)):
        for _ in range(500):
            torque = rng.uniform(-1.2, 1.2, 3) * rng.choice([0.1, 0.5, 1.0])
            thrust = rng.uniform(-1.2, 1.2, 3)
            np.testing.assert_allclose(
                thr.allocate_scalar(torque.tolist(), thrust.tolist()),
                thr.allocate(torque, thrust),
                atol=1e-12,
            )
