"""PX4's control allocation for the HippoCampus thrusters (the companion's and the stand-in's).

Every thruster pushes along +x_B from its position ``r_i`` (body FRD), so a thruster force ``F_i``
[N] gives the body wrench ``force = (F_i, 0, 0)``, ``moment = (s_i k F_i, z_i F_i, −y_i F_i)``
(``s_i`` the spin sign, ``k`` the reaction torque per unit thrust). The (6, N) **effectiveness**
holds those rows (roll, pitch, yaw moment; x, y, z force) per unit thruster force.

PX4's attitude controller outputs normalised torque (roll, pitch, yaw) and thrust (x, y, z)
commands in [-1, 1]; the allocator turns them into normalised motor commands ``u_i ∈ [-1, 1]``
linearly (the motors' nonlinear thrust curve belongs to the plant). The allocation is the
**pseudo-inverse of the effectiveness**, each column scaled so that a full-scale command on that
axis alone drives the most used motor to ±1 (PX4's normalisation); for the symmetric hippo3 layout
this is hippo_control's ±0.25 mixer × 4, so full thrust drives all four motors to 1. Columns of
axes the layout cannot actuate (y and z force) are zero. **Torque has priority**: if ``u`` leaves
[-1, 1] the thrust command is reduced as little as needed; if the torque alone exceeds the range
it is scaled down uniformly and the thrust is zero. Reversible rotors (CA_R_REV) take [-1, 1].

:meth:`ControlAllocation.moment` closes the chain: the body moment [N m] that normalised commands
give through the thrust curve — the companion inverts it to know what normalised torque a planned
angular acceleration needs (:mod:`companion.control.attitude_inversion`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.model.thruster_model import ThrustCurve
from companion.model.vehicle import VehicleParams

FloatArray = NDArray[np.float64]


def effectiveness_matrix(
    positions: Sequence[Sequence[float]], spin: Sequence[float], reaction_torque: float
) -> FloatArray:
    """(6, N) body wrench (roll, pitch, yaw moment; x, y, z force) per unit thruster force."""
    r = np.asarray(positions, dtype=np.float64)  # (N, 3)
    s = np.asarray(spin, dtype=np.float64)  # (N,)
    eff = np.zeros((6, len(s)))
    eff[0] = s * reaction_torque
    eff[1] = r[:, 2]
    eff[2] = -r[:, 1]
    eff[3] = 1.0
    return eff


def normalised_pseudo_inverse(effectiveness: FloatArray) -> FloatArray:
    """Normalised pseudo-inverse (N, 6) of a (6, N) effectiveness matrix (see module doc)."""
    pinv = np.linalg.pinv(effectiveness)  # (N, 6)
    pinv[np.abs(pinv) < 1e-9 * max(1.0, float(np.abs(pinv).max()))] = 0.0
    scale = np.abs(pinv).max(axis=0)  # (6,)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(scale > 0.0, pinv / np.where(scale > 0.0, scale, 1.0), 0.0)
    return out


@dataclass(frozen=True)
class ControlAllocation:
    """Normalised (torque, thrust) commands → motor commands → body moment, for one layout."""

    effectiveness: FloatArray
    """(6, N) body wrench per unit thruster force (rows roll, pitch, yaw moment; x, y, z force)."""
    curve: ThrustCurve
    """Each thruster's thrust curve (motor command → force)."""
    matrix: FloatArray = field(init=False, repr=False, compare=False)
    """(N, 6) normalised commands (roll, pitch, yaw, thrust x, y, z) → motor commands."""
    _rows: tuple[tuple[float, ...], ...] = field(init=False, repr=False, compare=False)
    _arms: tuple[tuple[float, float, float], ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        eff = np.array(self.effectiveness, dtype=np.float64)
        if eff.ndim != 2 or eff.shape[0] != 6 or eff.shape[1] == 0:
            raise ValueError(f"effectiveness must be (6, N) with N > 0, got {eff.shape}")
        eff.setflags(write=False)
        matrix = normalised_pseudo_inverse(eff)
        matrix.setflags(write=False)
        object.__setattr__(self, "effectiveness", eff)
        object.__setattr__(self, "matrix", matrix)
        object.__setattr__(self, "_rows", tuple(tuple(float(v) for v in row) for row in matrix))
        arms = tuple((float(a), float(b), float(c)) for a, b, c in zip(eff[0], eff[1], eff[2]))
        object.__setattr__(self, "_arms", arms)

    @classmethod
    def from_vehicle(cls, vehicle: VehicleParams) -> ControlAllocation:
        """The allocation of ``vehicle``'s thruster layout and curve."""
        eff = effectiveness_matrix(
            vehicle.thruster_positions, vehicle.thruster_spin, vehicle.reaction_torque_coefficient
        )
        return cls(eff, ThrustCurve.from_vehicle(vehicle))

    @property
    def count(self) -> int:
        """Number of thrusters N."""
        return int(self.effectiveness.shape[1])

    def allocate(self, torque: ArrayLike, thrust: ArrayLike) -> FloatArray:
        """Normalised motor commands (N,) in [-1, 1] for normalised ``torque`` (3,) and
        ``thrust`` (3,) commands (each in [-1, 1]); torque has priority (see module doc)."""
        return np.array(
            self.allocate_scalar(np.asarray(torque).tolist(), np.asarray(thrust).tolist())
        )

    def allocate_scalar(self, torque: Sequence[float], thrust: Sequence[float]) -> list[float]:
        """Float-only :meth:`allocate` (the simulator's loop and the companion's inversion)."""
        tq = [-1.0 if c < -1.0 else (1.0 if c > 1.0 else c) for c in torque]
        th = [-1.0 if c < -1.0 else (1.0 if c > 1.0 else c) for c in thrust]
        rows = self._rows
        u_torque = [r[0] * tq[0] + r[1] * tq[1] + r[2] * tq[2] for r in rows]
        peak = max(abs(u) for u in u_torque)
        if peak > 1.0:
            return [u / peak for u in u_torque]
        base = [ut + r[4] * th[1] + r[5] * th[2] for ut, r in zip(u_torque, rows)]
        t = th[0]
        u = [b + r[3] * t for b, r in zip(base, rows)]
        if max(abs(v) for v in u) <= 1.0:
            return u
        # the largest interval of thrust x keeping every motor in [-1, 1]
        lo, hi = -math.inf, math.inf
        for b, r in zip(base, rows):
            c = r[3]
            if c > 0.0:
                lo, hi = max(lo, (-1.0 - b) / c), min(hi, (1.0 - b) / c)
            elif c < 0.0:
                lo, hi = max(lo, (1.0 - b) / c), min(hi, (-1.0 - b) / c)
        if lo > hi:  # the side-force part does not fit either: drop it
            return self.allocate_scalar(tq, [th[0], 0.0, 0.0])
        t = min(max(t, lo), hi)
        return [min(max(b + r[3] * t, -1.0), 1.0) for b, r in zip(base, rows)]

    def moment(self, torque: Sequence[float], thrust: float) -> tuple[float, float, float]:
        """Steady body moment (roll, pitch, yaw) [N m] of normalised ``torque`` (3,) and forward
        ``thrust`` commands, through the allocation and the thrust curve (motors settled)."""
        u = self.allocate_scalar(torque, (thrust, 0.0, 0.0))
        forces = [self.curve.thrust_from_speed_scalar(c * self.curve.max_motor_speed) for c in u]
        arms = self._arms
        return (
            sum(a[0] * f for a, f in zip(arms, forces)),
            sum(a[1] * f for a, f in zip(arms, forces)),
            sum(a[2] * f for a, f in zip(arms, forces)),
        )
