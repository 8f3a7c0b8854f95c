"""The vehicle's thrusters: geometry, motor lag, wrench, and control allocation.

Every thruster of the HippoCampus pushes along +x_B from its position ``r_i`` (body FRD). A
thruster force ``F_i`` [N] (from :class:`companion.model.thruster_model.ThrustCurve`, the one
place of the thrust curve) gives the body wrench

    force = (F_i, 0, 0),
    moment = r_i × (F_i, 0, 0) + s_i k F_i e_x = (s_i k F_i, z_i F_i, −y_i F_i)

with ``s_i`` the spin sign and ``k`` the reaction torque coefficient. Motor speeds follow their
commands with a first-order lag ``ṅ = (n_cmd − n) / τ`` (``τ = 0``: instantaneous).

**Allocation** is PX4's as the companion models it (:mod:`companion.model.allocation`: the
normalised pseudo-inverse of the geometry, torque first), so that the companion's inversion of the
attitude law and the stand-in use the same chain.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.model.allocation import ControlAllocation, effectiveness_matrix
from companion.model.thruster_model import ThrustCurve
from companion.model.vehicle import VehicleParams
from companion.params import require_nonnegative

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class ThrusterSet:
    """The thrusters of one vehicle (body FRD, SI units, motor speeds in rev/s)."""

    positions: tuple[tuple[float, float, float], ...]
    """(N,) thruster positions r_i in body FRD [m]."""
    spin: tuple[float, ...]
    """(N,) reaction torque sign about +x_B per unit forward thrust."""
    curve: ThrustCurve
    """Thrust curve shared with the companion."""
    reaction_torque_coefficient: float = 0.01
    """k: reaction torque per unit thrust [N m / N]."""
    time_constant: float = 0.01
    """First-order motor lag τ [s] (0 = instantaneous)."""
    effectiveness: FloatArray = field(init=False, repr=False, compare=False)
    """(6, N) body wrench (roll, pitch, yaw moment; x, y, z force) per unit thruster force."""
    allocation: FloatArray = field(init=False, repr=False, compare=False)
    """(N, 6) normalised commands (roll, pitch, yaw, thrust x, y, z) → motor commands."""
    control_allocation: ControlAllocation = field(init=False, repr=False, compare=False)
    """PX4's allocation for this layout (normalised commands → motor commands → moment)."""
    _arms: tuple[tuple[float, float, float], ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if len(self.positions) != len(self.spin) or not self.positions:
            raise ValueError("thrusters: positions and spin must have the same, non-zero length")
        require_nonnegative(
            "thrusters.reaction_torque_coefficient", self.reaction_torque_coefficient
        )
        require_nonnegative("thrusters.time_constant", self.time_constant)
        chain = ControlAllocation(
            effectiveness_matrix(self.positions, self.spin, self.reaction_torque_coefficient),
            self.curve,
        )
        eff = chain.effectiveness
        object.__setattr__(self, "control_allocation", chain)
        object.__setattr__(self, "effectiveness", eff)
        object.__setattr__(self, "allocation", chain.matrix)
        arms = tuple((float(a), float(b), float(c)) for a, b, c in zip(eff[0], eff[1], eff[2]))
        object.__setattr__(self, "_arms", arms)

    @classmethod
    def from_vehicle(cls, vehicle: VehicleParams) -> ThrusterSet:
        """The thrusters of ``vehicle`` (positions, spin, curve, reaction torque, lag)."""
        return cls(
            positions=vehicle.thruster_positions,
            spin=vehicle.thruster_spin,
            curve=ThrustCurve.from_vehicle(vehicle),
            reaction_torque_coefficient=vehicle.reaction_torque_coefficient,
            time_constant=vehicle.motor_time_constant,
        )

    @property
    def count(self) -> int:
        """Number of thrusters N."""
        return len(self.spin)

    # ---- forces ----
    def wrench_from_forces(self, forces: ArrayLike) -> FloatArray:
        """Body wrench (force x, y, z [N]; moment x, y, z [N m]) of thruster forces. (..., 6)."""
        f = np.asarray(forces, dtype=np.float64)  # (..., N)
        w = f @ self.effectiveness.T  # (..., 6): roll, pitch, yaw, X, Y, Z
        return np.concatenate((w[..., 3:], w[..., :3]), axis=-1)

    def wrench_from_speeds(self, speeds: ArrayLike) -> FloatArray:
        """Body wrench (force FRD, moment FRD) of motor speeds [rev/s]. (..., 6)."""
        return self.wrench_from_forces(self.curve.thrust_from_speed(speeds))

    def wrench_from_speeds_scalar(self, speeds: Sequence[float]) -> list[float]:
        """Float-only :meth:`wrench_from_speeds` for the simulator's inner loop."""
        fx = mx = my = mz = 0.0
        for f, (kx, ky, kz) in zip(self.curve.thrust_from_speeds_scalar(speeds), self._arms):
            fx += f
            mx += kx * f
            my += ky * f
            mz += kz * f
        return [fx, 0.0, 0.0, mx, my, mz]

    # ---- allocation ----
    def allocate(self, torque: ArrayLike, thrust: ArrayLike) -> FloatArray:
        """Normalised motor commands (N,) in [-1, 1] for normalised ``torque`` (3,) and
        ``thrust`` (3,) commands; torque has priority (:mod:`companion.model.allocation`)."""
        return self.control_allocation.allocate(torque, thrust)

    def allocate_scalar(self, torque: Sequence[float], thrust: Sequence[float]) -> list[float]:
        """Float-only :meth:`allocate` (same rule, same results; for the simulator's loop)."""
        return self.control_allocation.allocate_scalar(torque, thrust)

    def speed_commands(self, motor_commands: ArrayLike) -> FloatArray:
        """Motor speed setpoints [rev/s] of normalised motor commands. (N,)."""
        return self.curve.speed_from_command(motor_commands)

    def motor_rate(self, speed: float, command_speed: float) -> float:
        """ṅ [rev/s²] of the first-order lag (τ > 0 only)."""
        return (command_speed - speed) / self.time_constant
