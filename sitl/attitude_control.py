"""PX4's UUV attitude controller (``uuv_att_control``) as a small pure function.

Law (docs/design.md §8; PX4 ``control_attitude_geo``), with R the current and R_d the desired
attitude (body FRD → world NED):

    e_R = ½ vee(R_dᵀ R − Rᵀ R_d),   vee(E) = (E₃₂, E₁₃, E₂₁)
    τ   = −P ∘ e_R − D ∘ (ω − ω_sp)          (per axis roll, pitch, yaw; normalised)
    τ   ← clamp(τ, ±UUV_TORQUE_SAT),   thrust ← clamp(thrust_body, ±UUV_THRUST_SAT)

Outputs are PX4's normalised torque and thrust commands in [-1, 1]; the control allocation
(:mod:`sitl.thrusters`) turns them into motor commands. Non-finite commands become 0 (PX4 does
the same in ``constrain_actuator_commands``).

Behaviour at large errors (no Euler angles anywhere, so no gimbal singularity at ±90° pitch):
for a rotation by θ about a unit axis k between R_d and R, ``e_R = sin θ · k``. The restoring
torque therefore peaks at 90° and vanishes again at θ = 180°: **exactly 180° is an equilibrium
of PX4's error metric** (unstable: any deviation or rate moves the vehicle off it, after which
it converges). The stand-in reproduces PX4 faithfully and does not special-case it: a vehicle
set exactly 180° from its setpoint with zero rates stays there. 170° converges, slowly at first
(sin 170° ≈ 0.17).

Gains come from a QGroundControl parameter file (``px4_params/hippocampus.params``) so the same
file configures the vehicle and the simulator; names missing from the file keep PX4's defaults.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields
from importlib.resources.abc import Traversable
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.model import rotations
from companion.params import require_nonnegative, require_range
from companion.runtime.px4_param_file import ParamFile
from px4_params import param_file

FloatArray = NDArray[np.float64]

DEFAULT_PARAM_FILE = param_file()
"""The HippoCampus parameter file (``px4_params/``, shipped as package data)."""


@dataclass(frozen=True)
class AttitudeGains:
    """Gains and limits of ``uuv_att_control``; defaults are PX4's firmware defaults."""

    roll_p: float = 4.0
    """UUV_ROLL_P: roll proportional gain [1/rad, normalised torque]."""
    roll_d: float = 1.5
    """UUV_ROLL_D: roll derivative gain [s/rad]."""
    pitch_p: float = 4.0
    """UUV_PITCH_P."""
    pitch_d: float = 2.0
    """UUV_PITCH_D."""
    yaw_p: float = 4.0
    """UUV_YAW_P."""
    yaw_d: float = 2.0
    """UUV_YAW_D."""
    torque_sat: float = 0.3
    """UUV_TORQUE_SAT: clamp of each normalised torque command, in [0, 1]."""
    thrust_sat: float = 0.1
    """UUV_THRUST_SAT: clamp of the normalised thrust command, in [0, 1]."""

    def __post_init__(self) -> None:
        for f in fields(self):
            name = f"attitude_gains.{f.name}"
            value = getattr(self, f.name)
            if f.name.endswith("_sat"):
                require_range(name, value, 0.0, 1.0)
            else:
                require_nonnegative(name, value)

    @property
    def p(self) -> FloatArray:
        """(roll, pitch, yaw) proportional gains. (3,)."""
        return np.array((self.roll_p, self.pitch_p, self.yaw_p))

    @property
    def d(self) -> FloatArray:
        """(roll, pitch, yaw) derivative gains. (3,)."""
        return np.array((self.roll_d, self.pitch_d, self.yaw_d))

    @classmethod
    def from_param_file(cls, params: ParamFile) -> AttitudeGains:
        """Gains from a parsed parameter file; absent names keep PX4's defaults."""
        values = {
            f.name: float(params.value(PX4_NAMES[f.name], getattr(cls, f.name)))
            for f in fields(cls)
        }
        try:
            return cls(**values)
        except ValueError as exc:
            raise ValueError(f"{params.source}: {exc}") from None

    @classmethod
    def load(cls, path: str | Path | Traversable = DEFAULT_PARAM_FILE) -> AttitudeGains:
        """Gains from a QGroundControl ``.params`` file (default: the HippoCampus file)."""
        return cls.from_param_file(ParamFile.load(path))


PX4_NAMES = {
    "roll_p": "UUV_ROLL_P",
    "roll_d": "UUV_ROLL_D",
    "pitch_p": "UUV_PITCH_P",
    "pitch_d": "UUV_PITCH_D",
    "yaw_p": "UUV_YAW_P",
    "yaw_d": "UUV_YAW_D",
    "torque_sat": "UUV_TORQUE_SAT",
    "thrust_sat": "UUV_THRUST_SAT",
}
"""AttitudeGains field → PX4 parameter name."""


def attitude_error(quaternion: ArrayLike, setpoint: ArrayLike) -> FloatArray:
    """e_R = ½ vee(R_dᵀR − RᵀR_d) of current and desired attitude (w, x, y, z). (..., 3).

    For a rotation by θ about unit axis k from desired to current: ``e_R = sin θ · k`` (body).
    Computed from the error quaternion ``q_e = q_d⁻¹ ⊗ q = (w, v)``: R_dᵀR = R(q_e) and
    ½ vee(R(q_e) − R(q_e)ᵀ) = 2 w v exactly (and independent of the sign of q_e).
    """
    qe = rotations.multiply(rotations.conjugate(setpoint), quaternion)
    return 2.0 * qe[..., :1] * qe[..., 1:]


def attitude_control(
    quaternion: ArrayLike,
    angular_velocity: ArrayLike,
    setpoint_quaternion: ArrayLike,
    thrust_body: ArrayLike,
    gains: AttitudeGains,
    rates_setpoint: ArrayLike | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Normalised (torque (..., 3), thrust (..., 3)) commands of ``uuv_att_control``.

    ``quaternion``/``setpoint_quaternion`` (..., 4) body FRD → world NED; ``angular_velocity``
    and ``rates_setpoint`` (..., 3) body FRD [rad/s] (the feed-forward defaults to zero);
    ``thrust_body`` (..., 3) normalised thrust along body axes.
    """
    e = attitude_error(quaternion, setpoint_quaternion)
    w = np.asarray(angular_velocity, dtype=np.float64)
    if rates_setpoint is not None:
        w = w - np.asarray(rates_setpoint, dtype=np.float64)
    torque = -gains.p * e - gains.d * w
    torque = np.where(np.isfinite(torque), torque, 0.0)
    torque = np.clip(torque, -gains.torque_sat, gains.torque_sat)
    thrust = np.asarray(thrust_body, dtype=np.float64)
    thrust = np.where(np.isfinite(thrust), thrust, 0.0)
    thrust = np.clip(thrust, -gains.thrust_sat, gains.thrust_sat)
    return torque, thrust


def attitude_control_scalar(
    quaternion: Sequence[float],
    angular_velocity: Sequence[float],
    setpoint_quaternion: Sequence[float],
    thrust_body: Sequence[float],
    gains: AttitudeGains,
    rates_setpoint: Sequence[float] | None = None,
) -> tuple[list[float], list[float]]:
    """Float-only :func:`attitude_control` for one vehicle (the simulator's control loop);
    same law, same results (tested), ~20× faster than numpy on 3-vectors."""
    qw, qx, qy, qz = quaternion
    dw, dx, dy, dz = setpoint_quaternion
    # q_e = conj(q_d) ⊗ q
    ew = dw * qw + dx * qx + dy * qy + dz * qz
    ex = dw * qx - dx * qw - dy * qz + dz * qy
    ey = dw * qy + dx * qz - dy * qw - dz * qx
    ez = dw * qz - dx * qy + dy * qx - dz * qw
    e = (2.0 * ew * ex, 2.0 * ew * ey, 2.0 * ew * ez)
    w = list(angular_velocity)
    if rates_setpoint is not None:
        w = [a - b for a, b in zip(w, rates_setpoint)]
    p = (gains.roll_p, gains.pitch_p, gains.yaw_p)
    d = (gains.roll_d, gains.pitch_d, gains.yaw_d)
    ts, fs = gains.torque_sat, gains.thrust_sat
    torque = []
    for ei, wi, pi, di in zip(e, w, p, d):
        t = -pi * ei - di * wi
        if not math.isfinite(t):
            t = 0.0
        torque.append(ts if t > ts else (-ts if t < -ts else t))
    thrust = []
    for f in thrust_body:
        if not math.isfinite(f):
            f = 0.0
        thrust.append(fs if f > fs else (-fs if f < -fs else f))
    return torque, thrust
