"""Physical parameters of the HippoCampus vehicle (hippo3) and the planning-model quantities.

All values are SI and refer to the body frame FRD with its origin at the centre of gravity.
Defaults are the hippo3 values (HippoCampusRobotics ``hippo_simulation`` ``hippo3_params.xacro``,
see docs/design.md §3). The planner's translational model ``m̃ a = f − d v`` uses
``planning_mass`` and ``planning_damping``, which are *derived* here and never typed twice.

The same :class:`VehicleParams` instance parameterises the companion (planner, controller,
thrust inversion) and the SITL stand-in (full 6-DOF model), so a mismatch between the two is
always deliberate (e.g. loading the older Duecker vehicle into the simulator only).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from companion.model.thruster_model import (
    HIPPO3_MAX_MOTOR_SPEED,
    HIPPO3_REVERSE_THRUST_RATIO,
    HIPPO3_THRUST_COEFFICIENTS,
    ThrustCurve,
)
from companion.params import (
    ConfigError,
    load_toml,
    require_finite,
    require_nonnegative,
    require_positive,
    section_from_mapping,
)

Vec3 = tuple[float, float, float]

_A = 0.0686  # thruster offset from the body x axis along y and z [m]


@dataclass(frozen=True)
class VehicleParams:
    """Rigid-body, hydrodynamic and thruster parameters of one vehicle (SI, body FRD)."""

    mass: float = 2.31
    """Rigid-body mass m [kg]."""
    inertia: Vec3 = (0.0024, 0.010717, 0.010717)
    """Principal moments of inertia (Jx, Jy, Jz) about the CoG [kg m²]."""
    added_mass: Vec3 = (1.11, 2.8, 2.8)
    """Added mass (X_u̇, Y_v̇, Z_ẇ) as positive magnitudes [kg]."""
    added_inertia: Vec3 = (0.00451, 0.0163, 0.0163)
    """Added inertia (K_ṗ, M_q̇, N_ṙ) as positive magnitudes [kg m²]."""
    linear_damping: Vec3 = (5.39, 17.36, 17.36)
    """Linear damping of surge, sway, heave (X_u, Y_v, Z_w) as positive magnitudes [N s/m]."""
    angular_damping: Vec3 = (0.00174, 0.007, 0.007)
    """Linear damping of roll, pitch, yaw (K_p, M_q, N_r) as positive magnitudes [N m s]."""
    quadratic_damping: Vec3 = (0.0, 0.0, 0.0)
    """Quadratic damping of surge, sway, heave [N s²/m²]; zero for hippo3."""
    angular_quadratic_damping: Vec3 = (0.0, 0.0, 0.0)
    """Quadratic damping of roll, pitch, yaw [N m s²]; zero for hippo3."""
    buoyancy_compensation: float = 1.01
    """Buoyancy force as a multiple of the weight m g (1.0 = exactly neutral)."""
    center_of_buoyancy: Vec3 = (0.0, 0.0, -0.01)
    """Centre of buoyancy in body FRD [m]; 1 cm above the CoG gives a restoring moment."""
    gravity: float = 9.81
    """Gravitational acceleration [m/s²], along +z of NED."""

    thruster_positions: tuple[Vec3, Vec3, Vec3, Vec3] = (
        (0.0, _A, -_A),
        (0.0, -_A, -_A),
        (0.0, -_A, _A),
        (0.0, _A, _A),
    )
    """Thruster positions in body FRD [m]; every thruster pushes along +x_B."""
    thruster_spin: tuple[float, float, float, float] = (1.0, -1.0, 1.0, -1.0)
    """Sign of each thruster's reaction torque about +x_B per unit forward thrust."""
    thrust_coefficients: Vec3 = HIPPO3_THRUST_COEFFICIENTS
    """Per-thruster curve F = c2 n² + c1 n + c0 [N] for motor speed n [rev/s], F clipped ≥ 0."""
    reaction_torque_coefficient: float = 0.01
    """Reaction torque per unit thrust [N m / N]."""
    max_motor_speed: float = HIPPO3_MAX_MOTOR_SPEED
    """Motor speed saturation [rev/s]."""
    reverse_thrust_ratio: float = HIPPO3_REVERSE_THRUST_RATIO
    """Thrust in reverse as a fraction of forward thrust at the same |n| (asymmetry)."""
    motor_time_constant: float = 0.01
    """First-order motor speed lag [s] (simulator only)."""

    length: float = 0.40
    """Hull length [m]."""
    hull_radius: float = 0.06
    """Radius of the cylindrical hull [m] (margin to tank walls)."""
    tip_length: float = 0.20
    """Distance from the CoG to the nose tip along +x_B [m]."""

    def __post_init__(self) -> None:
        require_positive("vehicle.mass", self.mass)
        require_positive("vehicle.inertia", self.inertia)
        require_nonnegative("vehicle.added_mass", self.added_mass)
        require_nonnegative("vehicle.added_inertia", self.added_inertia)
        require_positive("vehicle.linear_damping", self.linear_damping)
        require_positive("vehicle.angular_damping", self.angular_damping)
        require_nonnegative("vehicle.quadratic_damping", self.quadratic_damping)
        require_nonnegative("vehicle.angular_quadratic_damping", self.angular_quadratic_damping)
        require_positive("vehicle.buoyancy_compensation", self.buoyancy_compensation)
        require_finite("vehicle.center_of_buoyancy", self.center_of_buoyancy)
        require_nonnegative("vehicle.gravity", self.gravity)
        for i, pos in enumerate(self.thruster_positions):
            require_finite(f"vehicle.thruster_positions[{i}]", pos)
        for i, s in enumerate(self.thruster_spin):
            if s not in (-1.0, 1.0):
                raise ConfigError(f"vehicle.thruster_spin[{i}] must be +1 or -1, got {s!r}")
        require_finite("vehicle.thrust_coefficients", self.thrust_coefficients)
        if self.thrust_coefficients[0] <= 0:
            raise ConfigError(
                "vehicle.thrust_coefficients[0] (quadratic term) must be > 0, "
                f"got {self.thrust_coefficients[0]!r}"
            )
        require_nonnegative("vehicle.reaction_torque_coefficient", self.reaction_torque_coefficient)
        require_positive("vehicle.max_motor_speed", self.max_motor_speed)
        require_positive("vehicle.reverse_thrust_ratio", self.reverse_thrust_ratio)
        if self.reverse_thrust_ratio > 1.0:
            raise ConfigError(
                f"vehicle.reverse_thrust_ratio must be <= 1, got {self.reverse_thrust_ratio!r}"
            )
        require_nonnegative("vehicle.motor_time_constant", self.motor_time_constant)
        require_positive("vehicle.length", self.length)
        require_positive("vehicle.hull_radius", self.hull_radius)
        require_positive("vehicle.tip_length", self.tip_length)
        try:
            self.thrust_curve  # noqa: B018  (builds and validates the curve once)
        except ConfigError as exc:
            raise ConfigError(f"vehicle: {exc}") from exc

    # ---- derived planning-model quantities (thesis 3.2.2) ----
    @property
    def planning_mass(self) -> float:
        """m̃ = m + X_u̇: effective mass of the translational planning model [kg]."""
        return self.mass + self.added_mass[0]

    @property
    def planning_force_offset(self) -> tuple[float, float, float]:
        """f_b = (B − W) e_z: constant world force [N, NED] the thrust must add to m̃ a + d v.

        Net buoyancy B − W = (buoyancy_compensation − 1) m g pushes a positively buoyant
        vehicle up (−z); holding a trajectory needs the thrust F = m̃ a + d v + f_b.
        """
        return (0.0, 0.0, (self.buoyancy_compensation - 1.0) * self.mass * self.gravity)

    @property
    def planning_damping(self) -> float:
        """d = X_u: linear damping of the translational planning model [N s/m]."""
        return self.linear_damping[0]

    @property
    def thruster_count(self) -> int:
        """Number of thrusters (all along +x_B)."""
        return len(self.thruster_positions)

    @functools.cached_property
    def thrust_curve(self) -> ThrustCurve:
        """The thrusters' force/speed/command relation (:mod:`companion.model.thruster_model`)."""
        return ThrustCurve.from_vehicle(self)

    @property
    def max_thrust_per_thruster(self) -> float:
        """Forward thrust of one thruster at max_motor_speed [N]."""
        return self.thrust_curve.max_forward_thrust

    @property
    def max_total_thrust(self) -> float:
        """Sum of all thrusters' forward thrust at max_motor_speed [N]."""
        return self.thruster_count * self.max_thrust_per_thruster

    @property
    def deadband_speed(self) -> float:
        """Motor speed below which the thrust curve gives no thrust [rev/s]."""
        return self.thrust_curve.deadband_speed

    @property
    def bounding_radius(self) -> float:
        """Radius of a sphere about the CoG that contains the whole hull [m]."""
        half = max(self.tip_length, self.length - self.tip_length)
        return math.hypot(half, self.hull_radius)

    # ---- construction ----
    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any], where: str = "vehicle") -> VehicleParams:
        """Build from a TOML table; unknown keys, wrong types and bad values raise ConfigError."""
        return section_from_mapping(cls, mapping, where)

    @classmethod
    def from_toml(cls, path: str | Path) -> VehicleParams:
        """Load from a TOML file holding either a ``[vehicle]`` table or the keys at top level."""
        data = load_toml(path)
        table = data["vehicle"] if set(data) == {"vehicle"} else data
        return cls.from_mapping(table)

    def replace(self, **changes: Any) -> VehicleParams:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)


HIPPO3 = VehicleParams()
"""The hippo3 vehicle of docs/design.md §3."""

DUECKER_HIPPOCAMPUS = VehicleParams(
    mass=1.47,
    thruster_positions=(
        (0.0, 0.055, -0.055),
        (0.0, -0.055, -0.055),
        (0.0, -0.055, 0.055),
        (0.0, 0.055, 0.055),
    ),
)
"""Older vehicle (m = 1.47 kg, thrusters 0.055 m off the x axis in y and z).

Only as a model-mismatch case for the simulator.

Only the values docs/design.md gives differ from hippo3; the rest is hippo3. A simulator run with
this vehicle while the companion plans with :data:`HIPPO3` is a deliberate mismatch.
"""
