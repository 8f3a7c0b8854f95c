"""The vehicle's thrusters: geometry, motor lag, wrench, and control allocation.

Every thruster of the HippoCampus pushes along +x_B from its position ``r_i`` (body FRD). A
thruster force ``F_i`` [N] (from :class:`companion.model.thruster_model.ThrustCurve`, the one
place of the thrust curve) gives the body wrench

    force = (F_i, 0, 0),
    moment = r_i × (F_i, 0, 0) + s_i k F_i e_x = (s_i k F_i, z_i F_i, −y_i F_i)

with ``s_i`` the spin sign and ``k`` the reaction torque coefficient. Motor speeds follow their
commands with a first-order lag ``ṅ = (n_cmd − n) / τ`` (``τ = 0``: instantaneous).

**Allocation (choice documented here).** PX4's attitude controller outputs normalised torque
(roll, pitch, yaw) and thrust (x, y, z) commands in [-1, 1]; the control allocator turns them
into normalised motor commands ``u_i ∈ [-1, 1]`` (``n_i = u_i n_max``), linearly — the motor's
nonlinear thrust curve belongs to the plant, as on the real vehicle. We use the
**pseudo-inverse of the geometry**: with the effectiveness matrix ``E`` (6 × N; rows roll,
pitch, yaw moment and x, y, z force per unit thruster force) the allocation is ``A = pinv(E)``
with each column scaled so that a full-scale command on that axis alone drives the most used
motor to ±1 (PX4's normalisation idea). For the symmetric hippo3 (and Duecker) layout this is
exactly the sign pattern of hippo_control's ±0.25 mixer, multiplied by 4 — i.e. full thrust
drives all four motors to 1, the way the companion inverts its force (split over 4 thrusters,
through the thrust curve) into the normalised thrust it sends. The pseudo-inverse also works
for other layouts (a failed motor, an asymmetric vehicle), which a fixed ±0.25 table does not.
Columns of axes the layout cannot actuate (y and z force) are zero: those commands are ignored.

Saturation: torque has priority. If ``u = A·c`` leaves [-1, 1], the thrust command is reduced as
little as needed to fit; if the torque part alone exceeds the range it is scaled down uniformly
(direction kept) and the thrust is zero.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.model.thruster_model import ThrustCurve
from companion.model.vehicle import VehicleParams
from companion.params import require_nonnegative

FloatArray = NDArray[np.float64]


def _allocation_matrix(effectiveness: FloatArray) -> FloatArray:
    """Normalised pseudo-inverse (N, 6) of a (6, N) effectiveness matrix (see module doc)."""
    pinv = np.linalg.pinv(effectiveness)  # (N, 6)
    pinv[np.abs(pinv) < 1e-9 * max(1.0, float(np.abs(pinv).max()))] = 0.0
    scale = np.abs(pinv).max(axis=0)  # (6,)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(scale > 0.0, pinv / np.where(scale > 0.0, scale, 1.0), 0.0)
    return out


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
    _arms: tuple[tuple[float, float, float], ...] = field(init=False, repr=False, compare=False)
    _rows: tuple[tuple[float, ...], ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if len(self.positions) != len(self.spin) or not self.positions:
            raise ValueError("thrusters: positions and spin must have the same, non-zero length")
        require_nonnegative(
            "thrusters.reaction_torque_coefficient", self.reaction_torque_coefficient
        )
        require_nonnegative("thrusters.time_constant", self.time_constant)
        r = np.asarray(self.positions, dtype=np.float64)  # (N, 3)
        s = np.asarray(self.spin, dtype=np.float64)  # (N,)
        k = self.reaction_torque_coefficient
        eff = np.zeros((6, len(s)))
        eff[0] = s * k
        eff[1] = r[:, 2]
        eff[2] = -r[:, 1]
        eff[3] = 1.0
        eff.setflags(write=False)
        alloc = _allocation_matrix(eff)
        alloc.setflags(write=False)
        object.__setattr__(self, "effectiveness", eff)
        object.__setattr__(self, "allocation", alloc)
        arms = tuple((float(a), float(b), float(c)) for a, b, c in zip(eff[0], eff[1], eff[2]))
        object.__setattr__(self, "_arms", arms)
        rows = tuple(tuple(float(v) for v in row) for row in alloc)
        object.__setattr__(self, "_rows", rows)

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
        ``thrust`` (3,) commands (each in [-1, 1]); torque has priority (see module doc)."""
        tq = np.clip(np.asarray(torque, dtype=np.float64), -1.0, 1.0)
        th = np.clip(np.asarray(thrust, dtype=np.float64), -1.0, 1.0)
        a = self.allocation
        u_torque = a[:, :3] @ tq  # (N,)
        peak = float(np.abs(u_torque).max())
        if peak > 1.0:
            return u_torque / peak
        # thrust x is the only force axis the layout actuates; y, z columns are zero
        u_side = a[:, 4:] @ th[1:]
        base = u_torque + u_side
        col = a[:, 3]
        t = float(th[0])
        u = base + col * t
        if float(np.abs(u).max()) <= 1.0:
            return u
        # largest interval of thrust x keeping every motor in [-1, 1]
        with np.errstate(divide="ignore", invalid="ignore"):
            lo_i = np.where(
                col > 0, (-1.0 - base) / col, np.where(col < 0, (1.0 - base) / col, -np.inf)
            )
            hi_i = np.where(
                col > 0, (1.0 - base) / col, np.where(col < 0, (-1.0 - base) / col, np.inf)
            )
        lo, hi = float(lo_i.max()), float(hi_i.min())
        if lo > hi:  # the side-force part does not fit either: drop it
            return self.allocate(tq, np.array([th[0], 0.0, 0.0]))
        t = min(max(t, lo), hi)
        return np.clip(base + col * t, -1.0, 1.0)

    def allocate_scalar(self, torque: Sequence[float], thrust: Sequence[float]) -> list[float]:
        """Float-only :meth:`allocate` (same rule, same results; for the simulator's loop)."""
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
        lo, hi = -math.inf, math.inf
        for b, r in zip(base, rows):
            c = r[3]
            if c > 0.0:
                lo, hi = max(lo, (-1.0 - b) / c), min(hi, (1.0 - b) / c)
            elif c < 0.0:
                lo, hi = max(lo, (1.0 - b) / c), min(hi, (-1.0 - b) / c)
        if lo > hi:
            return self.allocate_scalar(tq, [th[0], 0.0, 0.0])
        t = min(max(t, lo), hi)
        return [min(max(b + r[3] * t, -1.0), 1.0) for b, r in zip(base, rows)]

    def speed_commands(self, motor_commands: ArrayLike) -> FloatArray:
        """Motor speed setpoints [rev/s] of normalised motor commands. (N,)."""
        return self.curve.speed_from_command(motor_commands)

    def motor_rate(self, speed: float, command_speed: float) -> float:
        """ṅ [rev/s²] of the first-order lag (τ > 0 only)."""
        return (command_speed - speed) / self.time_constant
