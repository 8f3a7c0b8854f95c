"""Candidate end states around the predicted ring (thesis 3.3.2, docs/design.md §6).

The goal is time dependent: for a horizon T the end state is built from the ring pose
*predicted* for now + T. For every horizon the sampler combines

* a tip point on a disc inside the ring (ring plane, radius ``inner_radius − hull_radius −
  catch_margin``): where the nose passes the ring plane;
* an approach direction ``d`` on a spherical cap of half-angle ``cap_angle`` around the ring
  normal (through the ring, never into its rim): the body x axis at the end;
* an end speed ``s`` along ``d`` and an end thrust ``f`` along ``d``.

The vehicle's end position is ``tip − tip_length · d``, its end velocity ``u + s d`` with ``u``
the ring's predicted velocity (``s`` is the speed *relative to the moving ring*, the one the
pass is judged on), and its end acceleration ``a = (f d − d_lin v − f_b) / m̃`` (from
``m̃ a = f − d_lin v − f_b``), so that the required force ``F = m̃ a + d_lin v + f_b = f d``
points along ``d`` and the nose really is at the tip point: the attitude at the end equals the
approach direction. With ``free_end_acceleration`` the end
acceleration is left free (NaN) instead; the tip is then only approximately at the tip point.

Everything is world NED [m, s, m/s, m/s², N]; arrays are batched with N candidates first.
The candidate grid is deterministic (low-discrepancy patterns); ``rotation`` turns the disc and
cap patterns about the normal so that successive control steps see different samples.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.model.rotations import orthonormal_basis
from companion.model.vehicle import VehicleParams
from companion.params import ConfigError, require_nonnegative, require_positive, require_range

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

_GOLDEN_ANGLE = math.pi * (3.0 - math.sqrt(5.0))


@dataclass(frozen=True)
class RingGeometry:
    """Size of the ring to catch [m]."""

    inner_radius: float = 0.2
    """Radius of the free opening: the tip must pass inside it."""
    outer_radius: float = 0.25
    """Outer radius of the rim (for collision checks and plots)."""

    def __post_init__(self) -> None:
        require_positive("ring.inner_radius", self.inner_radius)
        require_positive("ring.outer_radius", self.outer_radius)
        if self.outer_radius < self.inner_radius:
            raise ConfigError(
                f"ring.outer_radius ({self.outer_radius}) must be >= ring.inner_radius "
                f"({self.inner_radius})"
            )


@dataclass(frozen=True)
class GoalSamplingParams:
    """The ``[sampling]`` table: how many end states of which kind (defaults: 5,760)."""

    horizon_min: float = 0.4
    """Shortest horizon T [s]."""
    horizon_max: float = 4.0
    """Longest horizon T [s]."""
    horizon_count: int = 10
    """Horizons, evenly spaced in [horizon_min, horizon_max]."""
    disc_count: int = 8
    """Tip points on the catch disc (Vogel spiral, the first at the centre)."""
    catch_margin: float = 0.08
    """Distance kept between the hull and the ring's inner edge [m]."""
    direction_count: int = 8
    """Approach directions on the cap (the first along the normal)."""
    cap_angle: float = math.radians(25.0)
    """Half-angle of the cap of approach directions around the ring normal [rad]."""
    end_speeds: tuple[float, ...] = (0.2, 0.35, 0.5)
    """End speeds along the approach direction [m/s]."""
    end_thrusts: tuple[float, ...] = (2.0, 4.0, 6.0)
    """End thrust along the approach direction [N] (ignored with free_end_acceleration)."""
    free_end_acceleration: bool = False
    """Leave the end acceleration free instead of fixing it from end_thrusts."""
    approach_from_vehicle_side: bool = True
    """Flip the ring normal per horizon so that the vehicle approaches from its own side."""

    def __post_init__(self) -> None:
        require_positive("sampling.horizon_min", self.horizon_min)
        require_positive("sampling.horizon_max", self.horizon_max)
        if self.horizon_max < self.horizon_min:
            raise ConfigError("sampling.horizon_max must be >= sampling.horizon_min")
        for name in ("horizon_count", "disc_count", "direction_count"):
            if getattr(self, name) < 1:
                raise ConfigError(f"sampling.{name} must be >= 1, got {getattr(self, name)}")
        require_nonnegative("sampling.catch_margin", self.catch_margin)
        require_range("sampling.cap_angle", self.cap_angle, 0.0, math.pi / 2)
        if not self.end_speeds:
            raise ConfigError("sampling.end_speeds must not be empty")
        require_nonnegative("sampling.end_speeds", self.end_speeds)
        if not self.end_thrusts:
            raise ConfigError("sampling.end_thrusts must not be empty")
        require_positive("sampling.end_thrusts", self.end_thrusts)

    @property
    def candidate_count(self) -> int:
        """Number of end states one call of :func:`sample_goals` produces."""
        thrusts = 1 if self.free_end_acceleration else len(self.end_thrusts)
        return (
            self.horizon_count
            * self.disc_count
            * self.direction_count
            * len(self.end_speeds)
            * thrusts
        )

    def horizons(self) -> FloatArray:
        """The sampled horizons (K,) [s]."""
        return np.linspace(self.horizon_min, self.horizon_max, self.horizon_count)


@dataclass(frozen=True)
class GoalSet:
    """N candidate end states (world NED) and what they were built from."""

    position: FloatArray  # (N, 3) vehicle CoG at the end [m]
    velocity: FloatArray  # (N, 3) [m/s]
    acceleration: FloatArray  # (N, 3) [m/s²], NaN where free
    duration: FloatArray  # (N,) horizon T [s]
    tip: FloatArray  # (N, 3) where the nose is meant to pass the ring plane [m]
    direction: FloatArray  # (N, 3) unit approach direction = body x axis at the end
    horizon_index: IntArray  # (N,) index into the horizons of the prediction
    relative_speed: FloatArray  # (N,) end speed along the direction relative to the ring [m/s]
    approach_angle: FloatArray  # (N,) angle between the direction and the ring normal [rad]

    def __len__(self) -> int:
        return int(self.duration.shape[0])

    def take(self, index: IntArray | list[int]) -> GoalSet:
        """The goals at ``index`` (a copy)."""
        i = np.asarray(index, dtype=np.intp)
        return GoalSet(*(np.asarray(getattr(self, f.name))[i] for f in dataclasses.fields(self)))

    @staticmethod
    def concatenate(*sets: GoalSet) -> GoalSet:
        """One goal set of all of ``sets`` in order."""
        names = [f.name for f in dataclasses.fields(GoalSet)]
        return GoalSet(*(np.concatenate([getattr(g, n) for g in sets]) for n in names))


class GoalBuffers:
    """Arrays that :func:`sample_goals` writes into, kept from one control step to the next.

    Fresh arrays of a 50,000-candidate step (~9 MB) cost page faults on every first touch;
    reused ones do not. A :class:`GoalSet` written into them is valid until the next call with
    the same buffers: keep a copy (:meth:`GoalSet.take`) of anything needed longer.
    """

    def __init__(self) -> None:
        self._arrays: dict[str, NDArray[Any]] = {}

    def get(self, name: str, rows: int, columns: int | None, dtype: type) -> NDArray[Any]:
        """A (rows,) or (rows, columns) view of the buffer ``name`` (grown when too small)."""
        buf = self._arrays.get(name)
        if buf is None or buf.shape[0] < rows or buf.dtype != dtype:
            size = max(rows, 1024)
            buf = np.empty((size,) if columns is None else (size, columns), dtype=dtype)
            self._arrays[name] = buf
        return buf[:rows]


@functools.lru_cache(maxsize=8)
def disc_pattern(count: int, rotation: float = 0.0) -> FloatArray:
    """``count`` points (count, 2) in the unit disc: a Vogel spiral starting at the centre
    (read-only: kept for the planner calls of a step, which share the rotation)."""
    k = np.arange(count, dtype=np.float64)
    radius = np.sqrt(k / max(count - 1, 1)) if count > 1 else np.zeros(1)
    angle = k * _GOLDEN_ANGLE + rotation
    return _frozen(np.stack([radius * np.cos(angle), radius * np.sin(angle)], axis=1))


@functools.lru_cache(maxsize=8)
def _approach_angles(count: int, cap_angle: float, rotation: float) -> FloatArray:
    """The angle [rad] of each :func:`cap_pattern` direction to the axis (read-only)."""
    cap = cap_pattern(count, cap_angle, rotation)
    return _frozen(np.arccos(np.clip(cap[:, 2], -1.0, 1.0)))


def _frozen(a: FloatArray) -> FloatArray:
    a.setflags(write=False)
    return a


@functools.lru_cache(maxsize=8)
def cap_pattern(count: int, cap_angle: float, rotation: float = 0.0) -> FloatArray:
    """``count`` unit vectors (count, 3) in local coordinates (z = axis) on a spherical cap.

    Uniform in area on the cap (spiral in cos θ), the first along the axis (read-only, as
    :func:`disc_pattern`).
    """
    k = np.arange(count, dtype=np.float64)
    frac = k / max(count - 1, 1) if count > 1 else np.zeros(1)
    cos_theta = 1.0 - frac * (1.0 - math.cos(cap_angle))
    sin_theta = np.sqrt(np.clip(1.0 - cos_theta**2, 0.0, None))
    phi = k * _GOLDEN_ANGLE + rotation
    return _frozen(np.stack([sin_theta * np.cos(phi), sin_theta * np.sin(phi), cos_theta], axis=1))


@dataclass(frozen=True)
class GoalGrid:
    """The factors of one step's candidate grid, before they are combined (world NED, SI).

    Candidate ``((((k·D + d)·R + r)·S + s)·F + f)`` combines horizon k, tip point d,
    direction r, speed s and end thrust f. :meth:`expand` builds all of them
    (:func:`sample_goals`); :meth:`goals` only the ones asked for; the compiled planner reads
    the factors directly and never builds the whole set.
    """

    horizons: FloatArray  # (K,) [s]
    tips: FloatArray  # (K, D, 3) [m]
    directions: FloatArray  # (K, R, 3) unit
    speeds: FloatArray  # (S,) [m/s] relative to the ring
    thrusts: FloatArray  # (F,) [N], NaN: free end acceleration
    ring_velocities: FloatArray  # (K, 3) [m/s]
    angles: FloatArray  # (R,) approach angle to the normal [rad]
    tip_length: float  # [m]
    mass: float  # planning mass m̃ [kg]
    damping: float  # planning damping [N s/m]
    force_offset: FloatArray  # (3,) f_b [N]

    @property
    def shape(self) -> tuple[int, int, int, int, int]:
        """(K, D, R, S, F)."""
        return (
            self.horizons.shape[0],
            self.tips.shape[1],
            self.directions.shape[1],
            self.speeds.shape[0],
            self.thrusts.shape[0],
        )

    def __len__(self) -> int:
        k, d, r, s, f = self.shape
        return k * d * r * s * f

    def horizon_rows(self, rows: NDArray[np.bool_] | slice) -> GoalGrid:
        """The grid of the horizons ``rows`` only (the same numbers: every factor but the
        shared ones is computed per horizon)."""
        return dataclasses.replace(
            self,
            horizons=self.horizons[rows],
            tips=np.ascontiguousarray(self.tips[rows]),
            directions=np.ascontiguousarray(self.directions[rows]),
            ring_velocities=np.ascontiguousarray(self.ring_velocities[rows]),
        )

    def _factors(
        self, k: NDArray[np.intp], d: NDArray[np.intp], r: NDArray[np.intp],
        s: NDArray[np.intp], f: NDArray[np.intp],
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:  # fmt: skip
        """Position, velocity, acceleration, tip, direction from broadcastable index arrays."""
        tip = self.tips[k, d]
        direction = self.directions[k, r]
        speed = self.speeds[s][..., None]
        thrust = self.thrusts[f][..., None]
        position = tip - self.tip_length * direction
        velocity = self.ring_velocities[k] + speed * direction
        acceleration = (
            thrust * direction - self.damping * velocity - self.force_offset
        ) / self.mass
        return position, velocity, acceleration, tip, direction

    def goals(self, index: NDArray[np.intp]) -> GoalSet:
        """The candidates ``index`` (M,) as a :class:`GoalSet` (the same numbers as expand)."""
        i = np.asarray(index, dtype=np.intp).reshape(-1)
        _, D, R, S, F = self.shape
        k, rest = np.divmod(i, D * R * S * F)
        d, rest = np.divmod(rest, R * S * F)
        r, rest = np.divmod(rest, S * F)
        s, f = np.divmod(rest, F)
        position, velocity, acceleration, tip, direction = self._factors(k, d, r, s, f)
        return GoalSet(
            position=position,
            velocity=velocity,
            acceleration=acceleration,
            duration=self.horizons[k],
            tip=tip,
            direction=direction,
            horizon_index=k.astype(np.intp),
            relative_speed=self.speeds[s],
            approach_angle=self.angles[r],
        )

    def expand(self, append: GoalSet | None = None, buffers: GoalBuffers | None = None) -> GoalSet:
        """Every candidate, then the goals of ``append`` (written into ``buffers`` if given)."""
        K, D, R, S, F = self.shape
        shape = (K, D, R, S, F, 3)
        n = K * D * R * S * F
        e = 0 if append is None else len(append)
        pool = buffers or GoalBuffers()
        # every quantity on the axes it depends on (open-mesh indices), materialised once at
        # the full shape: the numbers of goals(), without temporaries of the grid's size
        k, d, r, sp, f = np.ix_(*(np.arange(m) for m in self.shape))
        position, velocity, acceleration, tip, direction = self._factors(k, d, r, sp, f)

        def full(name: str, a: NDArray[Any], dtype: type = np.float64) -> NDArray[Any]:
            columns = 3 if a.shape[-1:] == (3,) and a.ndim == 6 else None
            out = pool.get(name, n + e, columns, dtype)
            out[:n].reshape(shape if columns else shape[:-1])[...] = a
            if append is not None:
                out[n:] = getattr(append, name)
            return out

        return GoalSet(
            position=full("position", position),
            velocity=full("velocity", velocity),
            acceleration=full("acceleration", acceleration),
            duration=full("duration", self.horizons[k]),
            tip=full("tip", tip),
            direction=full("direction", direction),
            horizon_index=full("horizon_index", k, np.intp),
            relative_speed=full("relative_speed", self.speeds[sp]),
            approach_angle=full("approach_angle", self.angles[r]),
        )


GridFactors = Callable[
    [FloatArray, FloatArray, FloatArray, bool, FloatArray, FloatArray],
    tuple[FloatArray, FloatArray, FloatArray],
]
"""(centres, normals, vehicle position, flip, disc, cap) → (unit normals, tips, directions)."""


def grid_factors(
    centres: FloatArray,
    normals: FloatArray,
    vehicle_position: FloatArray,
    flip: bool,
    disc: FloatArray,
    cap: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The per-horizon factors of :func:`goal_grid`: the ring normals (K, 3) made unit and,
    if ``flip``, turned towards the vehicle (approach from its side); the tip points (K, D, 3)
    ``centre + disc · (e1, e2)`` and the approach directions (K, R, 3) ``cap · (e1, e2, n)`` in
    the basis of :func:`orthonormal_basis` (world NED; C-contiguous)."""
    normals = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    if flip:
        to_ring = centres - vehicle_position.reshape(1, 3)
        away = np.einsum("ki,ki->k", to_ring, normals) < 0.0
        normals = np.where(away[:, None], -normals, normals)
    e1, e2 = orthonormal_basis(normals)  # (K, 3) each
    tips = (
        centres[:, None, :]
        + disc[None, :, 0:1] * e1[:, None, :]
        + disc[None, :, 1:2] * e2[:, None, :]
    )
    dirs = (
        cap[None, :, 0:1] * e1[:, None, :]
        + cap[None, :, 1:2] * e2[:, None, :]
        + cap[None, :, 2:3] * normals[:, None, :]
    )
    return normals, np.ascontiguousarray(tips), np.ascontiguousarray(dirs)


def goal_grid(
    ring_positions: FloatArray,
    ring_normals: FloatArray,
    horizons: FloatArray,
    vehicle_position: FloatArray,
    params: GoalSamplingParams,
    ring: RingGeometry,
    vehicle: VehicleParams,
    rotation: float = 0.0,
    ring_velocities: FloatArray | None = None,
    factors: GridFactors | None = None,
) -> GoalGrid:
    """The factors of the candidate grid (arguments as :func:`sample_goals`); ``factors``
    computes the per-horizon ones (default :func:`grid_factors`; the compiled planner passes
    :func:`companion.planning.fused.grid_factors`, the same numbers)."""
    centres = np.asarray(ring_positions, dtype=np.float64).reshape(-1, 3)
    normals = np.asarray(ring_normals, dtype=np.float64).reshape(-1, 3)
    T = np.asarray(horizons, dtype=np.float64).reshape(-1)
    if not (centres.shape[0] == normals.shape[0] == T.shape[0]):
        raise ValueError(
            f"ring_positions {centres.shape}, ring_normals {normals.shape} and horizons "
            f"{T.shape} must describe the same K horizons"
        )
    for name, arr in (("ring_positions", centres), ("ring_normals", normals), ("horizons", T)):
        if not np.isfinite(arr).all():
            raise ValueError(f"{name} must be finite")
    if (T <= 0).any():
        raise ValueError("horizons must be > 0")
    disc_radius = max(0.0, ring.inner_radius - vehicle.hull_radius - params.catch_margin)
    disc = disc_pattern(params.disc_count, rotation) * disc_radius  # (D, 2)
    cap = cap_pattern(params.direction_count, params.cap_angle, rotation)  # (R, 3)
    speeds = np.asarray(params.end_speeds, dtype=np.float64)  # (S,)
    thrusts = (
        np.full(1, np.nan) if params.free_end_acceleration else np.asarray(params.end_thrusts)
    )  # (F,)
    _, tips, dirs = (factors or grid_factors)(
        centres, normals, np.asarray(vehicle_position, dtype=np.float64).reshape(3),
        params.approach_from_vehicle_side, disc, cap,
    )  # fmt: skip
    ring_v = (
        np.zeros((T.shape[0], 3))
        if ring_velocities is None
        else np.asarray(ring_velocities, dtype=np.float64).reshape(T.shape[0], 3)
    )
    return GoalGrid(
        horizons=T,
        tips=tips,
        directions=dirs,
        speeds=speeds,
        thrusts=np.asarray(thrusts, dtype=np.float64),
        ring_velocities=ring_v,
        angles=_approach_angles(params.direction_count, params.cap_angle, rotation).copy(),
        tip_length=vehicle.tip_length,
        mass=vehicle.planning_mass,
        damping=vehicle.planning_damping,
        force_offset=np.asarray(vehicle.planning_force_offset, dtype=np.float64),
    )


def sample_goals(
    ring_positions: FloatArray,
    ring_normals: FloatArray,
    horizons: FloatArray,
    vehicle_position: FloatArray,
    params: GoalSamplingParams,
    ring: RingGeometry,
    vehicle: VehicleParams,
    rotation: float = 0.0,
    ring_velocities: FloatArray | None = None,
    append: GoalSet | None = None,
    buffers: GoalBuffers | None = None,
) -> GoalSet:
    """End states for every combination of horizon × tip point × direction × speed × thrust.

    ``ring_positions``/``ring_normals`` (K, 3) are the predicted ring centre and unit normal at
    the K ``horizons`` (K,) [s]; ``vehicle_position`` (3,) is the current CoG (used to choose the
    approach side); ``ring_velocities`` (K, 3) [m/s] are the ring's predicted velocities (None:
    a static ring). Returns a :class:`GoalSet` of N = K · disc · directions · speeds · thrusts,
    followed by the goals of ``append`` if given (as :meth:`GoalSet.concatenate` would, without
    the copy), written into ``buffers`` if given (see :class:`GoalBuffers`).
    """
    grid = goal_grid(
        ring_positions,
        ring_normals,
        horizons,
        vehicle_position,
        params,
        ring,
        vehicle,
        rotation,
        ring_velocities,
    )
    return grid.expand(append, buffers)
