"""From the chosen trajectory to an attitude + thrust setpoint (thesis 3.6, docs/design.md §7).

The planning model is ``m̃ a = f − d v − f_b`` per world axis (f_b the net buoyancy term,
:attr:`~companion.model.vehicle.VehicleParams.planning_force_offset`) with the thrust along body
x only, so a trajectory point (v, a) needs the world force ``F = m̃ a + d v + f_b``: the body x
axis must point along F and the thrust magnitude must be ‖F‖.

**Tracking feedback.** The trajectory is flown closed loop: given the measured position and
velocity, the commanded force adds ``m̃ (k_p (p_ref − p) + k_v (v_ref − v))`` to the
feed-forward force (the correction is limited to ``max_correction``). Right after a re-plan
from the measured state the errors are zero; the feedback matters when an older plan is held
and under model mismatch (mass, damping), which feed-forward alone cannot see. The feedback
tilts the hull at most ``max_correction_tilt`` from the planned thrust direction (beyond it,
the corrected force acts through the thrust along the hull, reversed if need be), and the
planned rotation (rate, angular acceleration) is the plan's own, which the planner checked: a
correction that nearly cancels a small planned force would otherwise swing the commanded
attitude (and the rates ‖F × Ḟ‖/‖F‖² with it) around, up to 110° off the plan in the campaign.

The roll about x is free (the hull is rotationally symmetric); it is chosen closest to the
current roll so that the setpoint never spins the vehicle about its axis.

**Planned rotation (differential flatness).** With x = F/‖F‖, ``Ḟ = m̃ j + d a`` and
``F̈ = m̃ s + d j`` (s the snap): ``ẋ = (Ḟ − ḟ x)/‖F‖`` with ``ḟ = Ḟ·x``,
``ẍ = (F̈ − f̈ x − 2 ḟ ẋ)/‖F‖``; the roll-free body rate and angular acceleration are
``ω = x × ẋ`` and ``α = x × ẍ`` (world), turned into the planned body frame.

**Attitude compensation** (``attitude_compensation``, on): PX4's attitude law lags a plain
attitude stream by D/P ≈ 0.5 s; the controller commands instead the attitude that makes PX4's law
fly the planned attitude, rate and angular acceleration
(:mod:`companion.control.attitude_inversion`). **Thrust** is the desired force projected on the
*measured* body x axis, ``F·x_B`` (negative: reverse thrust), so a lagging hull never pushes the
full force sideways. Off, the controller sends the planned attitude and ‖F‖ (the planning model's
assumption x_B = F/‖F‖ at once), kept for comparison (``hippo analyse open-loop``).

The thrust is split evenly over the thrusters and inverted through the thrust curve
(:mod:`companion.model.thruster_model`, reverse branch for negative thrust) to the normalised
command PX4 expects.

Frames: world NED, body FRD, quaternions (w, x, y, z) body → world; SI units.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.control.attitude_inversion import AttitudeLawInversion, AttitudeReference
from companion.model.px4_attitude import AttitudeGains
from companion.model.rotations import from_rotation_matrix, to_rotation_matrix
from companion.model.thruster_model import ThrustCurve
from companion.model.vehicle import VehicleParams
from companion.params import require_nonnegative, require_positive, require_range
from companion.planning.braking import BrakingParams, brake_force
from companion.planning.feasibility import force as required_force
from companion.planning.feasibility import force_acceleration as required_force_acceleration
from companion.planning.feasibility import force_rate as required_force_rate
from companion.planning.primitive import Primitive

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class ControllerParams:
    """The ``[controller]`` table."""

    lookahead: float = 0.02
    """Time along the chosen trajectory whose force is commanded [s] (≈ one control step)."""
    attitude_compensation: bool = True
    """Command the attitude that makes PX4's attitude law follow the planned rotation, and the
    thrust projected on the measured body axis (module doc); off: the planned attitude and ‖F‖."""
    min_force: float = 0.05
    """Below this force [N] the thrust direction is undefined: the attitude is held."""
    position_gain: float = 4.0
    """k_p of the tracking feedback [1/s²] (position error → acceleration)."""
    velocity_gain: float = 3.0
    """k_v of the tracking feedback [1/s] (velocity error → acceleration)."""
    max_correction: float = 3.0
    """Largest feedback force ‖m̃ (k_p e_p + k_v e_v)‖ [N]."""
    max_correction_tilt: float = math.radians(30.0)
    """Largest angle [rad] by which the feedback turns the hull from the planned thrust
    direction."""

    def __post_init__(self) -> None:
        require_nonnegative("controller.lookahead", self.lookahead)
        require_positive("controller.min_force", self.min_force)
        require_nonnegative("controller.position_gain", self.position_gain)
        require_nonnegative("controller.velocity_gain", self.velocity_gain)
        require_nonnegative("controller.max_correction", self.max_correction)
        require_range("controller.max_correction_tilt", self.max_correction_tilt, 0.0, math.pi)


@dataclass(frozen=True)
class AttitudeThrustCommand:
    """One setpoint for PX4's attitude controller."""

    quaternion: FloatArray
    """(4,) desired attitude, body FRD → world NED."""
    body_rates: FloatArray
    """(3,) planned body rates [rad/s], FRD (logged; PX4 takes none with an attitude)."""
    thrust: float
    """Total forward thrust the command gives [N] (after saturation; < 0: reverse)."""
    thrust_command: float
    """Normalised thrust in [-1, 1] for PX4 (thrust_body[0]); every thruster gets this."""
    force: FloatArray
    """(3,) desired world force F = m̃ a + d v of the trajectory [N], NED."""
    saturated: bool
    """Whether the desired thrust exceeded what the thrusters can give."""
    reference_quaternion: FloatArray | None = None
    """(4,) the planned attitude (the setpoint differs from it under attitude compensation)."""
    torque_saturated: bool = False
    """The planned rotation needed more torque than UUV_TORQUE_SAT allows."""
    error_clipped: bool = False
    """The planned rotation needed a larger attitude error than PX4's law can signal."""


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


def direction_within_cone(force: FloatArray, axis: FloatArray, half_angle: float) -> FloatArray:
    """The unit direction (3,) nearest to ``force`` (3,) within the cone of ``half_angle``
    [rad] around the unit ``axis`` (3,): the force's own direction inside it, else the
    cone's edge on the force's side of the axis (the axis itself for a force along −axis)."""
    axis = np.asarray(axis, dtype=np.float64)
    force = np.asarray(force, dtype=np.float64)
    along = float(force @ axis)
    lateral = force - along * axis
    size = float(np.linalg.norm(lateral))
    if size <= 1e-12 * max(abs(along), 1.0):
        return axis.copy() if along <= 0.0 else force / along
    if math.atan2(size, along) <= half_angle:
        return force / math.hypot(along, size)
    return math.cos(half_angle) * axis + math.sin(half_angle) * lateral / size


def flat_reference(
    force: FloatArray, force_rate: FloatArray, force_acceleration: FloatArray, current: FloatArray
) -> AttitudeReference:
    """The planned rotation of a thrust-along-x vehicle from the world force F (3,) [N] and its
    derivatives Ḟ [N/s], F̈ [N/s²] (module doc): attitude with x_B = F/‖F‖ (roll nearest
    ``current`` (4,)), roll-free body rate [rad/s] and angular acceleration [rad/s²], FRD."""
    f = float(np.linalg.norm(force))
    x = force / f
    f_dot = float(force_rate @ x)
    x_dot = (force_rate - f_dot * x) / f
    x_ddot = (force_acceleration - 2.0 * f_dot * x_dot) / f  # the part along x drops out of x ×
    quaternion = attitude_for_thrust_direction(x, current)
    r_t = to_rotation_matrix(quaternion).T
    return AttitudeReference(
        quaternion=quaternion,
        rates=r_t @ np.cross(x, x_dot),
        acceleration=r_t @ np.cross(x, x_ddot),
    )


class TrajectoryController:
    """Turns the chosen primitive into an :class:`AttitudeThrustCommand` each control step."""

    def __init__(
        self,
        vehicle: VehicleParams,
        params: ControllerParams | None = None,
        gains: AttitudeGains | None = None,
    ) -> None:
        """``gains``: PX4's attitude gains on the vehicle (the parameter file the preflight
        checks; default PX4's own defaults), which the attitude compensation inverts."""
        self.vehicle = vehicle
        self.params = params or ControllerParams()
        self.curve = ThrustCurve.from_vehicle(vehicle)
        self.max_thrust = vehicle.thruster_count * self.curve.max_forward_thrust
        self.max_reverse_thrust = vehicle.thruster_count * self.curve.max_reverse_thrust
        self.gains = gains or AttitudeGains()
        self.inversion = AttitudeLawInversion(vehicle, self.gains)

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
        planned = required_force(prim, t, m, d, self.vehicle.planning_force_offset)[0]
        force = planned
        if position is not None and velocity is not None:
            now = np.array([min(at, float(prim.duration[0]))])
            force = planned + self.correction(
                prim.position(now)[0] - position, prim.velocity(now)[0] - velocity
            )
        if float(np.linalg.norm(force)) < self.params.min_force:
            return self.thrust_setpoint(0.0, q_now, None, force)
        reference = flat_reference(
            planned,
            required_force_rate(prim, t, m, d)[0],
            required_force_acceleration(prim, t, m, d)[0],
            q_now,
        )
        if force is not planned:  # the feedback turns the hull, within its tilt
            x_plan = planned / float(np.linalg.norm(planned))
            direction = direction_within_cone(force, x_plan, self.params.max_correction_tilt)
            quaternion = attitude_for_thrust_direction(direction, q_now)
            # the planned rotation in the corrected body frame, still roll-free
            r_plan = to_rotation_matrix(reference.quaternion)
            omega, alpha = r_plan @ reference.rates, r_plan @ reference.acceleration
            omega = omega - float(omega @ direction) * direction
            alpha = alpha - float(alpha @ direction) * direction
            r_t = to_rotation_matrix(quaternion).T
            reference = AttitudeReference(quaternion, r_t @ omega, r_t @ alpha)
        return self.fly(force, reference, q_now, velocity)

    def fly(
        self,
        force: FloatArray,
        reference: AttitudeReference,
        current_quaternion: FloatArray,
        velocity: FloatArray | None = None,
    ) -> AttitudeThrustCommand:
        """Command for the world ``force`` (3,) [N] with the planned rotation ``reference``
        (module doc); ``velocity`` (3,) [m/s] world, measured (for the Munk moment)."""
        q_now = np.asarray(current_quaternion, dtype=np.float64)
        force = np.asarray(force, dtype=np.float64)
        if not self.params.attitude_compensation:  # thrust along the planned body axis
            x_ref = to_rotation_matrix(reference.quaternion)[:, 0]
            return self.thrust_setpoint(
                float(force @ x_ref), reference.quaternion, reference.rates, force
            )
        r_now = to_rotation_matrix(q_now)
        plain = self.thrust_setpoint(float(force @ r_now[:, 0]), q_now, reference.rates, force)
        v_body = r_now.T @ (np.zeros(3) if velocity is None else np.asarray(velocity))
        inverted = self.inversion.setpoint(q_now, reference, v_body, plain.thrust_command)
        return dataclasses.replace(
            plain,
            quaternion=inverted.quaternion,
            reference_quaternion=reference.quaternion,
            torque_saturated=inverted.torque_saturated,
            error_clipped=inverted.error_clipped,
        )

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
        self,
        force: FloatArray,
        current_quaternion: FloatArray,
        velocity: FloatArray | None = None,
    ) -> AttitudeThrustCommand:
        """Command for a desired world force (3,) [N] with no planned rotation rate: body x
        along it (held below ``min_force``)."""
        q_now = np.asarray(current_quaternion, dtype=np.float64)
        force = np.asarray(force, dtype=np.float64)
        magnitude = float(np.linalg.norm(force))
        if magnitude < self.params.min_force:
            return self.thrust_setpoint(0.0, q_now, None, force)
        return self.fly(force, self.still(force / magnitude, q_now), q_now, velocity)

    def brake(
        self, velocity: FloatArray, current_quaternion: FloatArray, braking: BrakingParams
    ) -> AttitudeThrustCommand:
        """Brake towards rest (:mod:`companion.planning.braking`): the brake force against the
        world ``velocity`` (3,) [m/s], projected on the measured body axis (reverse thrust when
        the nose leads, forward thrust when the tail does; a hull across its velocity brakes
        less). Faster than ``braking.align_speed`` the hull is turned along its velocity, nose
        or tail, whichever is nearer; slower, the attitude is held (a slow drift's direction,
        e.g. the buoyancy's, is no reason to turn the hull)."""
        q_now = np.asarray(current_quaternion, dtype=np.float64)
        v = np.asarray(velocity, dtype=np.float64)
        speed = float(np.linalg.norm(v))
        if speed < 1e-9:
            return self.neutral(q_now)
        force = brake_force(v, self.vehicle, braking)
        x_now = to_rotation_matrix(q_now)[:, 0]
        if speed > braking.align_speed:
            along = v / speed if float(v @ x_now) >= 0.0 else -v / speed
            reference = self.still(along, q_now)
        else:
            reference = self.still(x_now, q_now)
        return self.fly(force, reference, q_now, v)

    def turn_to(
        self, direction: FloatArray, current_quaternion: FloatArray, velocity: FloatArray
    ) -> AttitudeThrustCommand:
        """Turn in place: body x towards ``direction`` (3,), zero collective thrust (PX4's
        attitude law turns the hull by differential thrust alone)."""
        q_now = np.asarray(current_quaternion, dtype=np.float64)
        d = np.asarray(direction, dtype=np.float64)
        return self.fly(np.zeros(3), self.still(d / np.linalg.norm(d), q_now), q_now, velocity)

    def still(self, direction: FloatArray, current_quaternion: FloatArray) -> AttitudeReference:
        """A reference attitude with body x along ``direction`` (3,), not rotating."""
        q = attitude_for_thrust_direction(direction, current_quaternion)
        return AttitudeReference(quaternion=q, rates=np.zeros(3), acceleration=np.zeros(3))

    def thrust_setpoint(
        self,
        thrust: float,
        quaternion: FloatArray,
        body_rates: FloatArray | None = None,
        force: FloatArray | None = None,
    ) -> AttitudeThrustCommand:
        """Command for a total ``thrust`` [N] along body x (< 0: reverse) at ``quaternion``,
        saturated and inverted through the thrust curve."""
        saturated = thrust > self.max_thrust or thrust < -self.max_reverse_thrust
        thrust = min(max(thrust, -self.max_reverse_thrust), self.max_thrust)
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
