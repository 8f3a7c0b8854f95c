"""PX4's UUV attitude law (``uuv_att_control``): its gains and its error metric.

The companion must know the law it commands through, so that it can send the attitude that makes
the law produce the motion it plans (:mod:`companion.control.attitude_inversion`); the stand-in
runs the same law (:mod:`sitl.px4.attitude_control`). Facts from PX4's source (docs/design.md §8.5):

    e_R = ½ vee(R_dᵀ R − Rᵀ R_d),   vee(E) = (E₃₂, E₁₃, E₂₁)
    τ   = −P ∘ e_R − D ∘ (ω − ω_sp)          (per axis roll, pitch, yaw; normalised)
    τ   ← clamp(τ, ±UUV_TORQUE_SAT),   thrust ← clamp(thrust_body, ±UUV_THRUST_SAT)

with R the current and R_d the desired attitude (body FRD → world NED), ω the measured body rate
[rad/s] and ω_sp the last rates-only setpoint (zero for an attitude stream, §8.3). For a rotation
by θ about a unit axis k from R_d to R, ``e_R = sin θ · k``: the error signal saturates at 90°, so
a steady rate ω needs ``e_R = D ω / P`` and no rate above ``P / D`` can be commanded.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.model import rotations
from companion.params import ConfigError, require_nonnegative, require_range

FloatArray = NDArray[np.float64]


class ParamSource(Protocol):
    """What the gains need of a parameter set (e.g. a parsed QGroundControl ``.params`` file)."""

    @property
    def source(self) -> str: ...
    def value(self, name: str, default: float) -> float: ...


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

    @property
    def max_steady_rate(self) -> FloatArray:
        """(roll, pitch, yaw) largest steady body rate [rad/s] an attitude stream can command:
        ``P / D`` (the error signal sin θ saturates at 1; infinite without a D gain). (3,)."""
        with np.errstate(divide="ignore"):
            return np.where(self.d > 0.0, self.p / np.where(self.d > 0.0, self.d, 1.0), np.inf)

    @classmethod
    def from_param_file(cls, params: ParamSource) -> AttitudeGains:
        """Gains from a parameter set; absent names keep PX4's defaults."""
        values = {
            f.name: float(params.value(PX4_NAMES[f.name], getattr(cls, f.name)))
            for f in fields(cls)
        }
        try:
            return cls(**values)
        except (ValueError, ConfigError) as exc:
            raise ConfigError(f"{params.source}: {exc}") from None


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


def setpoint_for_error(quaternion: ArrayLike, error: ArrayLike) -> tuple[FloatArray, bool]:
    """The attitude setpoint (4,) whose error against ``quaternion`` (4,) is ``error`` (3,).

    The inverse of :func:`attitude_error` for |e| ≤ 1: with e = sin θ k, the setpoint is the
    current attitude turned back by θ ≤ 90° about k, ``q_d = q ⊗ (cos θ/2, sin θ/2 k)⁻¹``. A
    longer ``error`` cannot be produced: it is shortened to 1 (θ = 90°, PX4's largest error
    signal) and the second value says so.
    """
    q = np.asarray(quaternion, dtype=np.float64)
    e = np.asarray(error, dtype=np.float64)
    size = float(np.linalg.norm(e))
    if size == 0.0:
        return q.copy(), False
    clipped = size > 1.0
    theta = np.arcsin(min(size, 1.0))
    half = 0.5 * theta
    qe = np.concatenate(([np.cos(half)], np.sin(half) * e / size))
    return rotations.multiply(q, rotations.conjugate(qe)), clipped
