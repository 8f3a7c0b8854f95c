"""PX4's UUV attitude controller (``uuv_att_control``) as a small pure function.

Law (docs/design.md §8; PX4 ``control_attitude_geo``), with R the current and R_d the desired
attitude (body FRD → world NED):

    e_R = ½ vee(R_dᵀ R − Rᵀ R_d),   vee(E) = (E₃₂, E₁₃, E₂₁)
    τ   = −P ∘ e_R − D ∘ (ω − ω_sp)          (per axis roll, pitch, yaw; normalised)
    τ   ← clamp(τ, ±UUV_TORQUE_SAT),   thrust ← clamp(thrust_body, ±UUV_THRUST_SAT)

Outputs are PX4's normalised torque and thrust commands in [-1, 1]; the control allocation
(:mod:`sitl.vehicle.thrusters`) turns them into motor commands. Non-finite commands become 0
(PX4 does the same in ``constrain_actuator_commands``).

Behaviour at large errors (no Euler angles anywhere, so no gimbal singularity at ±90° pitch):
for a rotation by θ about a unit axis k between R_d and R, ``e_R = sin θ · k``. The restoring
torque therefore peaks at 90° and vanishes again at θ = 180°: **exactly 180° is an equilibrium
of PX4's error metric** (unstable: any deviation or rate moves the vehicle off it, after which
it converges). The stand-in reproduces PX4 faithfully and does not special-case it: a vehicle
set exactly 180° from its setpoint with zero rates stays there. 170° converges, slowly at first
(sin 170° ≈ 0.17).

The gains and the error metric are the companion's (:mod:`companion.model.px4_attitude`, which
inverts this law); they come from a QGroundControl parameter file
(``px4_params/hippocampus.params``) so the same file configures the vehicle and the simulator;
names missing from the file keep PX4's defaults.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from importlib.resources.abc import Traversable
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.model.px4_attitude import PX4_NAMES, AttitudeGains, attitude_error
from companion.runtime.px4_param_file import ParamFile
from px4_params import param_file

__all__ = [
    "DEFAULT_PARAM_FILE",
    "PX4_NAMES",
    "AttitudeGains",
    "attitude_control",
    "attitude_control_scalar",
    "attitude_error",
    "load_gains",
]

FloatArray = NDArray[np.float64]

DEFAULT_PARAM_FILE = param_file()
"""The HippoCampus parameter file (``px4_params/``, shipped as package data)."""


def load_gains(path: str | Path | Traversable = DEFAULT_PARAM_FILE) -> AttitudeGains:
    """Gains from a QGroundControl ``.params`` file (default: the HippoCampus file); names
    missing from the file keep PX4's defaults."""
    return AttitudeGains.from_param_file(ParamFile.load(path))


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
