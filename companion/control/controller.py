"""From the chosen trajectory to an attitude + thrust setpoint (thesis 3.6, docs/design.md §7).

The planning model is ``m̃ a = f − d v − f_b`` per world axis (f_b the net buoyancy term,
:attr:`~companion.model.vehicle.VehicleParams.planning_force_offset`) with the thrust along body
x only, so a trajectory point (v, a) needs the world force ``F = m̃ a + d v + f_b``: the body x
axis must point along F and the thrust magnitude must be ‖F‖.

**Tracking feedback.** The trajectory is flown closed loop: given the measured position and
velocity, the commanded force adds ``m̃ (k_p (p_ref − p) + k_v (v_ref − v))`` to the
feed-forward force (the correction is limited to ``max_correction``). Right after a re-plan
from the measured state the errors are zero; the feedback matters when an older plan is held
and under model mismatch (mass, damping), which feed-forward alone cannot see.

The roll about x is free (the hull is rotationally symmetric); it is chosen closest to the
current roll so that the setpoint never spins the vehicle about its axis.
Optional body-rate feed-forward comes from
``Ḟ = m̃ j + d a``: the x axis turns with ``ẋ = (Ḟ − (Ḟ·x) x) / ‖F‖``.

The thrust magnitude is split evenly over the thrusters and inverted through the thrust curve
(:mod:`companion.model.thruster_model`) to the normalised command PX4 expects.

Frames: world NED, body FRD, quaternions (w, x, y, z) body → world; SI units.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.model.rotations import from_rotation_matrix, to_rotation_matrix
from companion.model.thruster_model import ThrustCurve
from companion.model.vehicle import VehicleParams
from companion.params import require_nonnegative, require_positive
from companion.planning.feasibility import force as required_force
from companion.planning.feasibility import force_rate as required_force_rate
from companion.planning.primitive import Primitive

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class ControllerParams:
    """The ``[controller]`` table."""

    lookahead: float = 0.02
    """Time along the chosen trajectory whose force is commanded [s] (≈ one control step)."""
    rate_feedforward: bool = True
    """Send the trajectory's body rates as feed-forward with the attitude."""
    min_force: float = 0.05
    """Below this force [N] the thrust direction is undefined: the attitude is held."""
    position_gain: float = 4.0
    """k_p of the tracking feedback [1/s²] (position error → acceleration)."""
    velocity_gain: float = 3.0
    """k_v of the tracking feedback [1/s] (velocity error → acceleration)."""
    max_correction: float = 3.0
    """Largest feedback force ‖m̃ (k_p e_p + k_v e_v)‖ [N]."""

    def __post_init__(self) -> None:
        require_nonnegative("controller.lookahead", self.lookahead)
        require_positive("controller.min_force", self.min_force)
        require_nonnegative("controller.position_gain", self.position_gain)
        require_nonnegative("controller.velocity_gain", self.velocity_gain)
        require_nonnegative("controller.max_correction", self.max_correction)


@dataclass(frozen=True)
class AttitudeThrustCommand:
    """One setpoint for PX4's attitude controller."""

    quaternion: FloatArray
    """(4,) desired attitude, body FRD → world NED."""
    body_rates: FloatArray
    """(3,) feed-forward body rates [rad/s], FRD (zeros without feed-forward)."""
    thrust: float
    """Total forward thrust the command gives [N] (after saturation)."""
    thrust_command: float
    """Normalised thrust in [0, 1] for PX4 (thrust_body[0]); every thruster gets this."""
    force: FloatArray
    """(3,) desired world force F = m̃ a + d v of the trajectory [N], NED."""
    saturated: bool
    """Whether the desired thrust exceeded what the thrusters can give."""


def attitude_for_thrust_direction(direction: FloatArray, current: FloatArray) -> FloatArray:
    """Attitude (4,) whose body x axis is ``direction`` (3,) with the roll nearest ``current`` (4,).

    The body y axis is the current one projected onto the plane normal to the new x axis; when
    that projection degenerates (the new x axis is along the current y axis) the current z axis
    is used instead. No Euler angles: valid through vertical dives.
    """
    x = np.asarray(direction, dtype=np.float64)
    x = x / np.linalg.norm(x)
    r_now = to_rotation_matrix(current)
    y = r_now[:, 1] - np.dot(r_now[:, 1], x) * x
    if np.linalg.norm(y) < 1e-6:
        y = np.cross(r_now[:, 2], x)
    y /= np.linalg.norm(y)
    z = np.cross(x, y)
    q = from_rotation_matrix(np.stack([x, y, z], axis=1))
    # keep the quaternion in the hemisphere of the current one (no sign flips in logs)
    return -q if float(np.dot(q, current)) < 0.0 else q


def start_acceleration(
    velocity: FloatArray, quaternion: FloatArray, applied_thrust: float, vehicle: VehicleParams
) -> FloatArray:
    """Acceleration (3,) [m/s²] consistent with the thrust applied now (docs/design.md §7).

    ``a0 = (f x_B − d v − f_b) / m̃``: the re-planned trajectory starts where the vehicle really
    is accelerating, so successive plans do not jump.
    """
    x_body = to_rotation_matrix(quaternion)[:, 0]
    v = np.asarray(velocity, dtype=np.float64)
    offset = np.asarray(vehicle.planning_force_offset)
    return (applied_thrust * x_body - vehicle.planning_damping * v - offset) / vehicle.planning_mass


class TrajectoryController:
    """Turns the chosen primitive into an :class:`AttitudeThrustCommand` each control step."""

    def __init__(self, vehicle: VehicleParams, params: ControllerParams | None = None) -> None:
        self.vehicle = vehicle
        self.params = params or ControllerParams()
        self.curve = ThrustCurve.from_vehicle(vehicle)
        self.max_thrust = vehicle.thruster_count * self.curve.max_forward_thrust

    def command(
        self,
        prim: Primitive,
        current_quaternion: FloatArray,
        at: float = 0.0,
        position: FloatArray | None = None,
        velocity: FloatArray | None = None,
    ) -> AttitudeThrustCommand:
        """The setpoint for the only primitive of ``prim`` at t = at + lookahead [s].

        ``at`` is the time since the primitive's start (0 for a fresh plan; > 0 when an
        older plan is followed); t is clipped to the primitive's duration. With the measured
        ``position`` (3,) [m] and ``velocity`` (3,) [m/s] the tracking feedback is added.
        """
        if len(prim) != 1:
            raise ValueError(f"command() needs exactly one primitive, got {len(prim)}")
        q_now = np.asarray(current_quaternion, dtype=np.float64)
        t = np.array([min(at + self.params.lookahead, float(prim.duration[0]))])
        m, d = self.vehicle.planning_mass, self.vehicle.planning_damping
        force = required_force(prim, t, m, d, self.vehicle.planning_force_offset)[0]
        if position is not None and velocity is not None:
            now = np.array([min(at, float(prim.duration[0]))])
            force = force + self.correction(
                prim.position(now)[0] - position, prim.velocity(now)[0] - velocity
            )
        magnitude = float(np.linalg.norm(force))
        rates = np.zeros(3)
        if magnitude < self.params.min_force:
            quaternion = q_now.copy()
        else:
            quaternion = attitude_for_thrust_direction(force / magnitude, q_now)
            if self.params.rate_feedforward:
                x = force / magnitude
                force_dot = required_force_rate(prim, t, m, d)[0]
                x_dot = (force_dot - np.dot(force_dot, x) * x) / magnitude
                omega_world = np.cross(x, x_dot)
                rates = to_rotation_matrix(quaternion).T @ omega_world
        return self.thrust_setpoint(magnitude, quaternion, rates, force)

    def correction(self, position_error: FloatArray, velocity_error: FloatArray) -> FloatArray:
        """Feedback force (3,) [N] for the reference-minus-measured errors [m], [m/s]."""
        p = self.params
        f = self.vehicle.planning_mass * (
            p.position_gain * np.asarray(position_error)
            + p.velocity_gain * np.asarray(velocity_error)
        )
        norm = float(np.linalg.norm(f))
        if norm > p.max_correction > 0.0:
            f *= p.max_correction / norm
        return f

    def force_setpoint(
        self, force: FloatArray, current_quaternion: FloatArray
    ) -> AttitudeThrustCommand:
        """Command for a desired world force (3,) [N]: body x along it, thrust ‖F‖."""
        q_now = np.asarray(current_quaternion, dtype=np.float64)
        force = np.asarray(force, dtype=np.float64)
        magnitude = float(np.linalg.norm(force))
        if magnitude < self.params.min_force:
            return self.thrust_setpoint(magnitude, q_now, None, force)
        q = attitude_for_thrust_direction(force / magnitude, q_now)
        return self.thrust_setpoint(magnitude, q, None, force)

    def thrust_setpoint(
        self,
        thrust: float,
        quaternion: FloatArray,
        body_rates: FloatArray | None = None,
        force: FloatArray | None = None,
    ) -> AttitudeThrustCommand:
        """Command for a total forward ``thrust`` [N] at ``quaternion``, saturated and inverted."""
        saturated = thrust > self.max_thrust
        thrust = min(max(thrust, 0.0), self.max_thrust)
        per_thruster = thrust / self.vehicle.thruster_count
        command = float(self.curve.command_from_thrust(per_thruster))
        return AttitudeThrustCommand(
            quaternion=np.asarray(quaternion, dtype=np.float64),
            body_rates=np.zeros(3) if body_rates is None else np.asarray(body_rates, dtype=float),
            thrust=float(self.curve.thrust_from_command(command)) * self.vehicle.thruster_count,
            thrust_command=command,
            force=np.zeros(3) if force is None else np.asarray(force, dtype=np.float64),
            saturated=saturated,
        )

    def neutral(self, current_quaternion: FloatArray) -> AttitudeThrustCommand:
        """Zero thrust, hold the current attitude: the safe setpoint."""
        return self.thrust_setpoint(0.0, np.asarray(current_quaternion, dtype=np.float64))
