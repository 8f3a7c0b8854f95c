"""The thruster model: thrust curve, its inverse and the normalised actuator command.

This is the single place where the relation between a thruster's force, its motor speed and the
normalised command PX4 sends to it is written down; the companion's controller (force → command)
and the SITL stand-in (command → motor speed → force) both use it.

Chain, per thruster (hippo3 values from docs/design.md §3):

* normalised command ``u ∈ [-1, 1]`` ↔ motor speed ``n = u · n_max`` [rev/s] (linear, as a PX4
  actuator output drives the ESC; ``n_max`` = ``max_motor_speed``);
* motor speed ``n`` → force along +x_B [N]: ``F = c2 n² + c1 n + c0`` for ``n ≥ 0``, clipped at 0
  (the **dead band**: no thrust below ``n_db`` where the curve crosses zero, ≈ 6.58 rev/s);
  reverse (``n < 0``): ``F = −r · curve(|n|)`` with ``r = reverse_thrust_ratio ≤ 1``
  (**asymmetry**: propellers push less backwards);
* **saturation**: ``|n| ≤ n_max`` and ``|u| ≤ 1``; forces beyond ``F(n_max)`` are clipped.

Inverse (force → speed): for ``F > 0`` the unique speed above the dead band,
``n = (−c1 + √(c1² − 4 c2 (c0 − F))) / (2 c2)``; ``F = 0`` maps to ``n = 0`` (motor off — any
speed inside the dead band gives no thrust, off is the one that wastes no power); ``F < 0``
maps through the reverse branch. ``inverse(forward(n)) = n`` for every ``n`` with
``n_db ≤ |n| ≤ n_max``; inside the dead band ``forward`` is 0 and the inverse returns 0.

All functions are vectorised: they accept scalars or arrays of any shape and return float64
arrays of the same shape. :meth:`ThrustCurve.thrust_from_speed_scalar` is the float-only twin
of :meth:`ThrustCurve.thrust_from_speed` for the simulator's inner loop (tested equal).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.params import ConfigError, require_finite, require_positive

FloatArray = NDArray[np.float64]

HIPPO3_THRUST_COEFFICIENTS: tuple[float, float, float] = (3.313e-3, 0.1086, -0.8576)
"""hippo3's thrust curve (c2, c1, c0): F = c2 n² + c1 n + c0 [N], n [rev/s] (docs/design.md §3)."""
HIPPO3_MAX_MOTOR_SPEED = 50.0
"""hippo3's saturation motor speed [rev/s] (≈ 12.9 N per thruster)."""
HIPPO3_REVERSE_THRUST_RATIO = 0.8
"""hippo3's reverse thrust as a fraction of forward thrust at the same |n|.

No reverse curve is published for the HippoCampus thrusters (its simulator mirrors the forward
curve). Propellers shaped for forward thrust push less backwards; for the T200, the one small
thruster with published data both ways, reverse/forward is 0.77–0.80 (Blue Robotics' 16 V
figures; the T200 fits of HippoCampusRobotics' own mixer give 0.80). 0.8 is taken here, so that
the braking the companion plans with is not stronger than a real propeller gives."""


class ThrusterSpec(Protocol):
    """What a thrust curve needs of a vehicle description (e.g. ``VehicleParams``)."""

    @property
    def thrust_coefficients(self) -> tuple[float, float, float]: ...
    @property
    def max_motor_speed(self) -> float: ...
    @property
    def reverse_thrust_ratio(self) -> float: ...


@dataclass(frozen=True)
class ThrustCurve:
    """One thruster's force/speed/command relation (forward +x_B positive; SI, rev/s)."""

    coefficients: tuple[float, float, float] = HIPPO3_THRUST_COEFFICIENTS
    """(c2, c1, c0) of ``F = c2 n² + c1 n + c0`` [N] for n [rev/s] ≥ 0."""
    max_motor_speed: float = HIPPO3_MAX_MOTOR_SPEED
    """Saturation speed n_max [rev/s]; the command u = ±1 corresponds to ±n_max."""
    reverse_thrust_ratio: float = HIPPO3_REVERSE_THRUST_RATIO
    """Reverse thrust as a fraction of forward thrust at the same |n| (0 < r ≤ 1)."""

    def __post_init__(self) -> None:
        require_finite("thruster.coefficients", self.coefficients)
        if self.coefficients[0] <= 0:
            raise ConfigError(
                f"thruster.coefficients[0] (quadratic term) must be > 0, got {self.coefficients[0]}"
            )
        require_positive("thruster.max_motor_speed", self.max_motor_speed)
        require_positive("thruster.reverse_thrust_ratio", self.reverse_thrust_ratio)
        if self.reverse_thrust_ratio > 1.0:
            raise ConfigError(
                f"thruster.reverse_thrust_ratio must be <= 1, got {self.reverse_thrust_ratio}"
            )
        if self.max_forward_thrust <= 0:
            raise ConfigError(
                "thruster: the curve gives no positive thrust at max_motor_speed "
                f"({self.max_motor_speed} rev/s)"
            )

    @classmethod
    def from_vehicle(cls, vehicle: ThrusterSpec) -> ThrustCurve:
        """The curve of ``vehicle``'s thrusters (all thrusters of a vehicle are identical)."""
        return cls(
            coefficients=vehicle.thrust_coefficients,
            max_motor_speed=vehicle.max_motor_speed,
            reverse_thrust_ratio=vehicle.reverse_thrust_ratio,
        )

    # ---- derived figures ----
    @property
    def deadband_speed(self) -> float:
        """n_db: motor speed below which the thruster gives no thrust [rev/s]."""
        c2, c1, c0 = self.coefficients
        if c0 >= 0:
            return 0.0
        return (-c1 + math.sqrt(c1 * c1 - 4.0 * c2 * c0)) / (2.0 * c2)

    @property
    def max_forward_thrust(self) -> float:
        """Force at +n_max [N]."""
        return self._curve(self.max_motor_speed)

    @property
    def max_reverse_thrust(self) -> float:
        """Magnitude of the force at −n_max [N] (≤ max_forward_thrust)."""
        return self.reverse_thrust_ratio * self.max_forward_thrust

    def _curve(self, n: float) -> float:
        c2, c1, c0 = self.coefficients
        return max(c2 * n * n + c1 * n + c0, 0.0)

    # ---- forward: speed -> force ----
    def thrust_from_speed(self, speed: ArrayLike) -> FloatArray:
        """Force along +x_B [N] of each motor speed [rev/s] (saturated at ±n_max)."""
        n = np.clip(
            np.asarray(speed, dtype=np.float64), -self.max_motor_speed, self.max_motor_speed
        )
        a = np.abs(n)
        c2, c1, c0 = self.coefficients
        f = np.maximum(c2 * a * a + c1 * a + c0, 0.0)
        return np.where(n < 0.0, -self.reverse_thrust_ratio * f, f)

    def thrust_from_speed_scalar(self, speed: float) -> float:
        """Float-only :meth:`thrust_from_speed` for one motor (simulator inner loop) [N]."""
        nmax = self.max_motor_speed
        n = nmax if speed > nmax else (-nmax if speed < -nmax else speed)
        c2, c1, c0 = self.coefficients
        if n >= 0.0:
            f = c2 * n * n + c1 * n + c0
            return f if f > 0.0 else 0.0
        f = c2 * n * n - c1 * n + c0
        return -self.reverse_thrust_ratio * f if f > 0.0 else 0.0

    def thrust_from_speeds_scalar(self, speeds: Sequence[float]) -> list[float]:
        """Float-only :meth:`thrust_from_speed` for a few motors at once [N] (one call)."""
        nmax = self.max_motor_speed
        c2, c1, c0 = self.coefficients
        r = self.reverse_thrust_ratio
        out = []
        for n in speeds:
            if n > nmax:
                n = nmax
            elif n < -nmax:
                n = -nmax
            if n >= 0.0:
                f = c2 * n * n + c1 * n + c0
                out.append(f if f > 0.0 else 0.0)
            else:
                f = c2 * n * n - c1 * n + c0
                out.append(-r * f if f > 0.0 else 0.0)
        return out

    # ---- inverse: force -> speed ----
    def speed_from_thrust(self, thrust: ArrayLike) -> FloatArray:
        """Motor speed [rev/s] that produces each force [N]; saturated, 0 for zero force.

        Forces beyond what the motor can give are clipped to ±n_max (check with
        :meth:`saturated`); the result lies in [-n_max, n_max].
        """
        f = np.asarray(thrust, dtype=np.float64)
        if not np.all(np.isfinite(f)):
            raise ValueError("thrust must be finite")
        c2, c1, c0 = self.coefficients
        magnitude = np.where(f < 0.0, -f / self.reverse_thrust_ratio, f)
        disc = c1 * c1 - 4.0 * c2 * (c0 - magnitude)
        with np.errstate(invalid="ignore"):
            n = (-c1 + np.sqrt(np.maximum(disc, 0.0))) / (2.0 * c2)
        n = np.where(magnitude > 0.0, np.minimum(n, self.max_motor_speed), 0.0)
        return np.where(f < 0.0, -n, n)

    def saturated(self, thrust: ArrayLike) -> NDArray[np.bool_]:
        """Whether each force [N] lies beyond what the thruster can give (forward or reverse)."""
        f = np.asarray(thrust, dtype=np.float64)
        return (f > self.max_forward_thrust) | (f < -self.max_reverse_thrust)

    # ---- command <-> speed <-> force ----
    def speed_from_command(self, command: ArrayLike) -> FloatArray:
        """Motor speed [rev/s] of a normalised command (clipped to [-1, 1])."""
        u = np.clip(np.asarray(command, dtype=np.float64), -1.0, 1.0)
        return u * self.max_motor_speed

    def command_from_speed(self, speed: ArrayLike) -> FloatArray:
        """Normalised command in [-1, 1] of a motor speed [rev/s] (clipped)."""
        n = np.asarray(speed, dtype=np.float64) / self.max_motor_speed
        return np.clip(n, -1.0, 1.0)

    def thrust_from_command(self, command: ArrayLike) -> FloatArray:
        """Steady-state force [N] of a normalised command (after the motor has settled)."""
        return self.thrust_from_speed(self.speed_from_command(command))

    def command_from_thrust(self, thrust: ArrayLike) -> FloatArray:
        """Normalised command in [-1, 1] that makes one thruster push with ``thrust`` [N].

        This is what the companion sends PX4 for a thruster force: e.g. a total forward force
        F split evenly over 4 thrusters is ``command_from_thrust(F / 4)``.
        """
        return self.command_from_speed(self.speed_from_thrust(thrust))
