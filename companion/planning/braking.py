"""Braking to rest with reverse thrust: the law the vehicle flies and the stop it needs.

HippoCampus' rotors are reversible (CA_R_REV), and a negative thrust reaches them through MAVSDK,
PX4's receiver, ``uuv_att_control`` and the allocator (docs/design.md §8.3). The vehicle brakes
with the hull along its velocity (nose or tail first) and thrust against it (:func:`brake_force`),

    F = −min(k ‖v‖, F_max) v̂,   k = m̃/τ_b − d   (world NED),

which under the nominal planning model ``m̃ v̇ = F − d v`` decays the speed with the time
constant τ_b, the reverse force capped at ``max_thrust`` (below what four propellers give
backwards). It ends at rest: ``‖v‖ < rest_speed``.

**The stop a plan must leave room for** (:func:`stopping_distance`): before the brake acts the
vehicle goes on for ``reaction_time`` at its speed (the step that sees the catch, the motors, the
turn of the hull onto its velocity), then the law above acts on the *least favourable vehicle*
the planner must cover: rigid mass ``1 + mass_margin`` times, damping ``1 − damping_margin``
times the nominal (the campaign's mismatch range). With m_w, d_w those, u0 the speed and
v_c = F_max / k where the cap ends, the distance is exact for that vehicle:

    D(u0) = u0 t_r + (m_w/d_w) [(u0 − u1) − (F_max/d_w) ln((F_max + d_w u0)/(F_max + d_w u1))]
            + m_w u1 / (k + d_w),            u1 = min(u0, v_c)

(the first bracket: the capped part from u0 to v_c; the last term: the linear part to rest).
It grows with u0 and is at most u0 (t_r + m_w/(k + d_w)) — a stop within a few centimetres at
the pass speeds, where a coast on the water's damping alone needs u0 · m̃/d (0.6 m at 1 m/s).

Units SI, world NED.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.model.vehicle import VehicleParams
from companion.params import (
    require_nonnegative,
    require_positive,
    require_range,
    section_from_mapping,
)

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class BrakingParams:
    """The ``[braking]`` table: the brake law and the stop model the planner checks."""

    time_constant: float = 0.15
    """τ_b: the speed's decay time under the nominal model [s] (a quarter of m̃/d = 0.63 s)."""
    max_thrust: float = 12.0
    """Largest reverse force [N] (four propellers give ≈ 41 N backwards at full speed: this
    leaves the motors room for the attitude torques)."""
    rest_speed: float = 0.02
    """Speed [m/s] below which the vehicle counts as at rest: the brake ends."""
    align_speed: float = 0.1
    """Above this speed [m/s] the hull is turned along its velocity while braking."""
    reaction_time: float = 0.1
    """Time [s] the stop model lets the vehicle go on at its speed before the brake acts (the
    step that sees the catch ≤ 20 ms, the motors' lag 10 ms, the telemetry's age; the 6-DOF
    test measures the stop against the model)."""
    mass_margin: float = 0.2
    """The stop model's vehicle is this much heavier (rigid mass) than the nominal [-]."""
    damping_margin: float = 0.3
    """… and has this much less linear damping [-]."""
    timeout: float = 5.0
    """Longest brake [s]; then the mission ends at neutral whatever the speed."""

    def __post_init__(self) -> None:
        require_positive("braking.time_constant", self.time_constant)
        require_positive("braking.max_thrust", self.max_thrust)
        require_positive("braking.rest_speed", self.rest_speed)
        require_nonnegative("braking.align_speed", self.align_speed)
        require_nonnegative("braking.reaction_time", self.reaction_time)
        require_nonnegative("braking.mass_margin", self.mass_margin)
        require_range("braking.damping_margin", self.damping_margin, 0.0, 0.95)
        require_positive("braking.timeout", self.timeout)

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any], where: str = "braking") -> BrakingParams:
        """Build from a TOML table."""
        return section_from_mapping(cls, mapping, where)


@dataclass(frozen=True)
class StopModel:
    """The numbers of :func:`stopping_distance` for one vehicle and brake (SI)."""

    reaction_time: float
    """t_r [s]."""
    mass: float
    """m_w: surge mass (rigid + added) of the least favourable vehicle [kg]."""
    damping: float
    """d_w: its surge damping [N s/m]."""
    gain: float
    """k = m̃/τ_b − d of the law (nominal model) [N s/m]."""
    max_thrust: float
    """F_max [N]."""

    @classmethod
    def of(cls, vehicle: VehicleParams, params: BrakingParams) -> StopModel:
        """The stop model of ``vehicle`` (nominal) under the brake ``params``."""
        return cls(
            reaction_time=params.reaction_time,
            mass=vehicle.mass * (1.0 + params.mass_margin) + vehicle.added_mass[0],
            damping=vehicle.planning_damping * (1.0 - params.damping_margin),
            gain=brake_gain(vehicle, params),
            max_thrust=params.max_thrust,
        )

    def as_array(self) -> FloatArray:
        """(t_r, m_w, d_w, k, F_max): the constants the compiled stop check takes."""
        return np.array(
            [self.reaction_time, self.mass, self.damping, self.gain, self.max_thrust],
            dtype=np.float64,
        )


def brake_gain(vehicle: VehicleParams, params: BrakingParams) -> float:
    """k = m̃/τ_b − d [N s/m] (at least 0: a τ_b beyond m̃/d brakes by damping only)."""
    return max(vehicle.planning_mass / params.time_constant - vehicle.planning_damping, 0.0)


def brake_force(velocity: ArrayLike, vehicle: VehicleParams, params: BrakingParams) -> FloatArray:
    """The brake's world force (3,) [N] at ``velocity`` (3,) [m/s]: −min(k‖v‖, F_max) v̂."""
    v = np.asarray(velocity, dtype=np.float64)
    speed = float(np.linalg.norm(v))
    if speed == 0.0:
        return np.zeros(3)
    magnitude = min(brake_gain(vehicle, params) * speed, params.max_thrust)
    return -magnitude * v / speed


def stopping_distance(speed: ArrayLike, model: StopModel) -> FloatArray:
    """D(u0) [m] of the module doc for speeds ``speed`` [m/s] ≥ 0 (any shape)."""
    u0 = np.maximum(np.asarray(speed, dtype=np.float64), 0.0)
    m, d, k, f = model.mass, model.damping, model.gain, model.max_thrust
    v_c = f / k if k > 0.0 else np.inf
    u1 = np.minimum(u0, v_c)
    capped = (m / d) * ((u0 - u1) - (f / d) * np.log((f + d * u0) / (f + d * u1)))
    return u0 * model.reaction_time + capped + m * u1 / (k + d)


def stopping_travel(speed: ArrayLike, model: StopModel) -> FloatArray:
    """D(u0)/u0 [s]: the stop as a time at the speed u0 (its limit at u0 → 0 for 0), so
    that the stop point is ``p + v · travel``."""
    u0 = np.maximum(np.asarray(speed, dtype=np.float64), 0.0)
    limit = model.reaction_time + model.mass / (model.gain + model.damping)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(
            u0 > 1e-9, stopping_distance(u0, model) / np.where(u0 > 1e-9, u0, 1.0), limit
        )
