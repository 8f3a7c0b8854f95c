"""The attitude to command so that PX4's attitude law flies the planned rotation.

PX4's ``uuv_att_control`` is a PD law on the attitude error (:mod:`companion.model.px4_attitude`):
``τ = −P ∘ e_R(R_sp, R) − D ∘ ω`` — an attitude stream carries no rate or torque feed-forward
(docs/design.md §8.3). Sent the planned attitude itself, the vehicle lags it by about D/P = 0.5 s
and cannot turn at all faster than P/D. The companion instead *inverts the law*: it chooses the
setpoint R_sp whose error makes PX4 produce the normalised torque a tracking law with feed-forward
would,

    τ_des = τ_ff − P ∘ e_R(R_ref, R) − D ∘ (ω − ω_ref),

where R_ref, ω_ref, α_ref are the planned attitude, body rate and angular acceleration (from the
trajectory by differential flatness, :mod:`companion.control.controller`) and τ_ff the normalised
torque that gives the moment the rigid body needs for them. Equating PX4's output with τ_des, the
measured rate cancels and

    e_R(R_sp, R) = e_R(R_ref, R) − (τ_ff + D ∘ ω_ref) / P,

which :func:`~companion.model.px4_attitude.setpoint_for_error` turns into R_sp (|e| ≤ 1: PX4's
error signal saturates at 90°, so a request beyond it is clipped and flagged). Between two
setpoints PX4's own D term keeps damping with the real ω at its own rate.

**Feed-forward moment** (body FRD, from the simulator's rigid-body equations, docs/design.md §3.4,
with the nominal parameters): ``M = J̃ α + D_ω ω + ω × (J̃ ω) + v × (M₁₁ v) − r_b × (−B e)``, with
J̃ = J + added inertia, M₁₁ = m + added mass per axis, v the measured body velocity (the Munk
moment of the unequal added masses turns a sideslipping hull broadside) and e = Rᵀ e_z. The
normalised torque that gives it depends on the thrust: it goes through PX4's allocation and the
nonlinear thrust curve with its dead band (:class:`~companion.model.allocation.ControlAllocation`),
inverted per axis by bisection over [−UUV_TORQUE_SAT, UUV_TORQUE_SAT] (a moment beyond the clamp
gives the clamp, flagged).

Units SI, angles in radians, body FRD, world NED, quaternions (w, x, y, z) body → world.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.model.allocation import ControlAllocation
from companion.model.px4_attitude import AttitudeGains, attitude_error, setpoint_for_error
from companion.model.rotations import to_rotation_matrix
from companion.model.vehicle import VehicleParams
from companion.params import ConfigError

FloatArray = NDArray[np.float64]

_BISECTIONS = 18
"""Halvings of the torque interval: 0.6 / 2¹⁸ ≈ 2e-6 normalised torque."""


@dataclass(frozen=True)
class AttitudeReference:
    """The planned rotation at one instant (body FRD)."""

    quaternion: FloatArray
    """(4,) planned attitude, body → world."""
    rates: FloatArray
    """(3,) planned body rate ω_ref [rad/s]."""
    acceleration: FloatArray
    """(3,) planned body angular acceleration α_ref [rad/s²]."""


@dataclass(frozen=True)
class InvertedSetpoint:
    """The attitude setpoint for PX4 and what it asks of PX4's law."""

    quaternion: FloatArray
    """(4,) attitude setpoint to send, body → world."""
    torque: FloatArray
    """(3,) normalised feed-forward torque τ_ff (roll, pitch, yaw)."""
    error: FloatArray
    """(3,) attitude error e_R(R_sp, R) the setpoint gives PX4 (|e| ≤ 1)."""
    torque_saturated: bool
    """The feed-forward moment needed more than UUV_TORQUE_SAT."""
    error_clipped: bool
    """The requested error exceeded PX4's largest error signal (|e| > 1)."""


class AttitudeLawInversion:
    """Inverts PX4's UUV attitude law for one vehicle and gain set (see module doc)."""

    def __init__(
        self,
        vehicle: VehicleParams,
        gains: AttitudeGains,
        allocation: ControlAllocation | None = None,
    ) -> None:
        if np.any(gains.p <= 0.0):
            raise ConfigError(
                "the attitude compensation needs UUV_ROLL_P, UUV_PITCH_P, UUV_YAW_P > 0, "
                f"got {tuple(gains.p)}"
            )
        self.vehicle = vehicle
        self.gains = gains
        self.allocation = allocation or ControlAllocation.from_vehicle(vehicle)
        self._inertia = np.asarray(vehicle.inertia) + np.asarray(vehicle.added_inertia)
        self._mass = vehicle.mass + np.asarray(vehicle.added_mass)
        self._damping = np.asarray(vehicle.angular_damping)
        self._buoyancy = vehicle.mass * vehicle.gravity * vehicle.buoyancy_compensation
        self._cob = np.asarray(vehicle.center_of_buoyancy, dtype=np.float64)

    def feedforward_moment(
        self, reference: AttitudeReference, body_velocity: FloatArray
    ) -> FloatArray:
        """Body moment (3,) [N m] the planned rotation needs (module doc), FRD."""
        w = reference.rates
        jw = self._inertia * w
        v = np.asarray(body_velocity, dtype=np.float64)
        e = to_rotation_matrix(reference.quaternion)[2, :]  # world down in body axes (Rᵀ e_z)
        restoring = np.cross(self._cob, -self._buoyancy * e)
        return (
            self._inertia * reference.acceleration
            + self._damping * w
            + np.cross(w, jw)
            + np.cross(v, self._mass * v)
            - restoring
        )

    def normalised_torque(
        self, moment: FloatArray, thrust_command: float
    ) -> tuple[FloatArray, bool]:
        """Normalised torque (3,) giving body ``moment`` (3,) [N m] at the normalised forward
        ``thrust_command``, each axis clamped to ±UUV_TORQUE_SAT; and whether any was clamped."""
        out = np.zeros(3)
        saturated = False
        for axis in range(3):
            out[axis], clamped = self._axis_torque(axis, float(moment[axis]), thrust_command)
            saturated |= clamped
        return out, saturated

    def _axis_torque(self, axis: int, moment: float, thrust_command: float) -> tuple[float, bool]:
        """Normalised torque about one body ``axis`` for ``moment`` [N m] (bisection: the moment
        grows monotonically with the command, flat inside the dead band)."""
        sat = self.gains.torque_sat
        if moment == 0.0 or sat == 0.0:
            return 0.0, False
        sign = 1.0 if moment > 0.0 else -1.0
        goal = abs(moment)
        unit = [0.0, 0.0, 0.0]

        def produced(t: float) -> float:
            unit[axis] = sign * t
            return sign * self.allocation.moment(unit, thrust_command)[axis]

        if produced(sat) < goal:
            return sign * sat, True
        lo, hi = 0.0, sat
        for _ in range(_BISECTIONS):
            mid = 0.5 * (lo + hi)
            if produced(mid) < goal:
                lo = mid
            else:
                hi = mid
        return sign * hi, False

    def setpoint(
        self,
        quaternion: FloatArray,
        reference: AttitudeReference,
        body_velocity: FloatArray,
        thrust_command: float,
    ) -> InvertedSetpoint:
        """The attitude setpoint that makes PX4's law, at the measured ``quaternion`` (4,),
        follow ``reference`` (module doc); ``body_velocity`` (3,) [m/s] FRD measured,
        ``thrust_command`` the normalised forward thrust sent with it."""
        q = np.asarray(quaternion, dtype=np.float64)
        moment = self.feedforward_moment(reference, body_velocity)
        torque, torque_saturated = self.normalised_torque(moment, thrust_command)
        error = (
            attitude_error(q, reference.quaternion)
            - (torque + self.gains.d * reference.rates) / self.gains.p
        )
        setpoint, clipped = setpoint_for_error(q, error)
        if clipped:
            error = error / float(np.linalg.norm(error))
        return InvertedSetpoint(setpoint, torque, error, torque_saturated, clipped)
