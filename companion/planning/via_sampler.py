"""Via states beside the obstacles that block the way to the ring (docs/design.md §6.1).

One min-jerk segment from the vehicle to a ring end state bends only so far: a post between
the vehicle and the ring can leave no feasible direct candidate until it is too late. The
planner then also offers *two-segment* candidates (:mod:`companion.planning.two_segment`)
that pass through a via state sampled here. Vias are informed by the obstacles, not blind:

* an obstacle *blocks* when the straight segment from the vehicle to the ring (its predicted
  centre at the middle horizon), or the segment its centre sweeps while the vehicle gets
  there, comes closer to it than its radius plus ``vehicle_radius + obstacle_margin +
  block_margin`` (:func:`blocking_obstacles`);
* for each blocking obstacle, the vias lie abreast of it, on the sides free of it: beside a
  vertical post (cylinder) in the horizontal plane, left and right of the line, and above or
  below it where the post ends with room to the surface or the bottom; beside a sphere, left,
  right, above and below (the two perpendiculars of the line); at the distance ``radius +
  vehicle_radius + obstacle_margin + clearance`` from its centre (axis) for each sampled
  ``clearance``, with the obstacle where it will be when the vehicle gets there;
* the via velocity is along the line to the ring at each sampled speed; the time to the via
  is each of ``time_factors`` times ‖via − start‖ over a mean speed, the larger of
  ``nominal_speed`` and the mean of the vehicle's speed along the line and the via's, within
  [``min_segment_time``, longest horizon − ``min_segment_time``]; a moving obstacle is placed
  where it is after (distance along the line) / ``nominal_speed``.

A via never guarantees anything by itself: both segments through it go through every sound
check. Everything is world NED [m, s, m/s]; ``side`` labels (0 left, 1 right, 2 above,
3 below, relative to the line seen from the vehicle, z down) identify the way around an
obstacle, which the planner keeps between steps.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.model.environment import Environment
from companion.model.rotations import cross
from companion.params import (
    ConfigError,
    require_nonnegative,
    require_positive,
    section_from_mapping,
)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

LEFT, RIGHT, ABOVE, BELOW = 0, 1, 2, 3
SIDE_NAMES = ("left", "right", "above", "below")


@dataclass(frozen=True)
class DetourParams:
    """The ``[detours]`` table: two-segment candidates through via states beside obstacles."""

    enabled: bool = True
    """Offer two-segment candidates where an obstacle blocks the straight line to the ring."""
    block_margin: float = 0.1
    """An obstacle blocks when the line passes within its radius + vehicle radius + obstacle
    margin + this [m]."""
    clearances: tuple[float, ...] = (0.1, 0.25)
    """Distances [m] of the via beyond radius + vehicle radius + obstacle margin."""
    speeds: tuple[float, ...] = (0.3, 0.6)
    """Via speeds [m/s] along the line to the ring."""
    nominal_speed: float = 0.5
    """Least mean speed [m/s] the time to the via is scaled from (module doc)."""
    time_factors: tuple[float, ...] = (0.9, 1.3, 1.8)
    """Times to the via, as factors of distance over the mean speed (module doc) [-]."""
    min_segment_time: float = 0.35
    """Shortest duration [s] of either segment; a committed via closer in time is dropped
    (the second segment alone, a direct candidate, takes over)."""
    goals_per_via: int = 384
    """End states each via is joined to (an even subset of the step's goal grid)."""
    max_rate_jump: float = 1.0
    """Largest change of the planned body rate at the via [rad/s]: the jerk, and with it
    Ḟ = m̃ j + d a, may jump there; the attitude compensation follows a rate step only through
    the torque clamp (docs/design.md §6.1)."""
    horizon_max: float = 6.0
    """Longest horizon [s] of two-segment candidates: a way round is longer than the straight
    one, so they may end later than ``sampling.horizon_max`` (ring predictions that far are
    asked for only while an obstacle is configured)."""
    horizon_count: int = 4
    """Horizons beyond ``sampling.horizon_max``, evenly spaced up to ``horizon_max``."""

    def __post_init__(self) -> None:
        require_nonnegative("detours.block_margin", self.block_margin)
        for name in ("clearances", "speeds", "time_factors"):
            values = getattr(self, name)
            if not values:
                raise ConfigError(f"detours.{name} must not be empty")
        require_nonnegative("detours.clearances", self.clearances)
        require_positive("detours.speeds", self.speeds)
        require_positive("detours.time_factors", self.time_factors)
        require_positive("detours.nominal_speed", self.nominal_speed)
        require_positive("detours.min_segment_time", self.min_segment_time)
        require_positive("detours.max_rate_jump", self.max_rate_jump)
        require_positive("detours.horizon_max", self.horizon_max)
        if self.horizon_count < 0:
            raise ConfigError(f"detours.horizon_count must be >= 0, got {self.horizon_count}")
        if self.goals_per_via < 1:
            raise ConfigError(f"detours.goals_per_via must be >= 1, got {self.goals_per_via}")

    def extra_horizons(self, direct_max: float) -> FloatArray:
        """The horizons [s] beyond ``direct_max`` (the direct candidates' longest) that only
        two-segment candidates use: (horizon_count,) evenly up to ``horizon_max`` (none when
        it is not longer)."""
        if not self.enabled or self.horizon_count == 0 or self.horizon_max <= direct_max:
            return np.zeros(0)
        return np.linspace(direct_max, self.horizon_max, self.horizon_count + 1)[1:]

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any], where: str = "detours") -> DetourParams:
        """Build from a TOML table."""
        return section_from_mapping(cls, mapping, where)


@dataclass(frozen=True)
class ViaSet:
    """V via states (world NED, SI) and where they came from."""

    position: FloatArray  # (V, 3) CoG at the via [m]
    velocity: FloatArray  # (V, 3) [m/s]
    time: FloatArray  # (V,) time from the plan's start to the via [s]
    obstacle: IntArray  # (V,) obstacle index: spheres first, then cylinders
    side: IntArray  # (V,) LEFT, RIGHT, ABOVE or BELOW

    def __len__(self) -> int:
        return int(self.time.shape[0])

    def take(self, index: IntArray | list[int]) -> ViaSet:
        """The vias at ``index`` (a copy)."""
        i = np.asarray(index, dtype=np.intp)
        return ViaSet(
            self.position[i], self.velocity[i], self.time[i], self.obstacle[i], self.side[i]
        )

    @staticmethod
    def empty() -> ViaSet:
        """No vias."""
        return ViaSet(
            np.zeros((0, 3)),
            np.zeros((0, 3)),
            np.zeros(0),
            np.zeros(0, dtype=np.intp),
            np.zeros(0, dtype=np.intp),
        )

    @staticmethod
    def concatenate(*sets: ViaSet) -> ViaSet:
        """One via set of all of ``sets`` in order."""
        if not sets:
            return ViaSet.empty()
        return ViaSet(
            np.concatenate([s.position for s in sets]),
            np.concatenate([s.velocity for s in sets]),
            np.concatenate([s.time for s in sets]),
            np.concatenate([s.obstacle for s in sets]),
            np.concatenate([s.side for s in sets]),
        )


def _unit(v: FloatArray) -> FloatArray:
    return v / float(np.linalg.norm(v))


def line_frame(direction: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(left, up) unit vectors perpendicular to the unit ``direction`` (3,), NED.

    ``left`` is horizontal, ``d × e_z`` normalised (for a vehicle heading north, west);
    ``up`` completes the frame towards −z. For a vertical line, left is −e_y."""
    d = _unit(np.asarray(direction, dtype=np.float64))
    left = cross(d, np.array([0.0, 0.0, 1.0]))
    if float(np.linalg.norm(left)) < 1e-6:
        left = np.array([0.0, -1.0, 0.0])
    left = _unit(left)
    up = cross(left, d)
    if up[2] > 0.0:
        up = -up
    return left, _unit(up)


def blocking_obstacles(
    start: FloatArray,
    target: FloatArray,
    environment: Environment,
    distance: float,
    window: float,
) -> list[int]:
    """Indices (spheres first, then cylinders) of the obstacles the straight segment
    ``start`` → ``target`` (3,) [m] passes within ``distance`` [m] of (beyond the obstacle's
    radius), the obstacle swept over ``window`` [s] from its reference time; cylinders only
    beside their height (the z range widened by ``distance``)."""
    from companion.planning.collision import segment_distance

    a = np.asarray(start, dtype=np.float64)
    b = np.asarray(target, dtype=np.float64)
    out: list[int] = []
    for k, sphere in enumerate(environment.spheres):
        c0 = np.asarray(sphere.center, dtype=np.float64)
        c1 = c0 + window * np.asarray(sphere.velocity, dtype=np.float64)
        if segment_distance(a, b, c0, c1) < sphere.radius + distance:
            out.append(k)
    offset = len(environment.spheres)
    for k, post in enumerate(environment.cylinders):
        c0 = np.asarray(post.center, dtype=np.float64)
        c1 = c0 + window * np.asarray(post.velocity[:2], dtype=np.float64)
        if segment_distance(a[:2], b[:2], c0, c1) >= post.radius + distance:
            continue
        z_top, z_bottom = post.z_range
        drift = window * post.velocity[2]
        if max(a[2], b[2]) < min(z_top, z_top + drift) - distance:
            continue
        if min(a[2], b[2]) > max(z_bottom, z_bottom + drift) + distance:
            continue
        out.append(offset + k)
    return out


def sample_vias(
    start: FloatArray,
    target: FloatArray,
    environment: Environment,
    obstacle_distance: float,
    params: DetourParams,
    max_time: float,
    start_velocity: FloatArray | None = None,
) -> ViaSet:
    """Via states around every obstacle blocking ``start`` → ``target`` (3,) [m] (module doc).

    ``obstacle_distance`` [m]: the CoG's required clearance (vehicle radius + obstacle
    margin); ``max_time`` [s]: the longest horizon (the time to a via leaves at least
    ``min_segment_time`` of it). Obstacles are taken at the plan's start (``environment``
    already advanced to it) and moved to where they are at each via's time. Empty when
    nothing blocks or ``params.enabled`` is off."""
    if not params.enabled:
        return ViaSet.empty()
    a = np.asarray(start, dtype=np.float64)
    line = np.asarray(target, dtype=np.float64) - a
    length = float(np.linalg.norm(line))
    if length < 1e-6:
        return ViaSet.empty()
    d = line / length
    u0 = 0.0 if start_velocity is None else max(float(np.asarray(start_velocity) @ d), 0.0)
    window = max_time
    blocking = blocking_obstacles(
        a, a + line, environment, obstacle_distance + params.block_margin, window
    )
    if not blocking:
        return ViaSet.empty()
    left, up = line_frame(d)
    spheres, cylinders = environment.spheres, environment.cylinders
    tank_top, tank_bottom = environment.tank.lower[2], environment.tank.upper[2]
    positions: list[FloatArray] = []
    velocities: list[FloatArray] = []
    times: list[float] = []
    obstacles: list[int] = []
    sides: list[int] = []
    via_velocities = [speed * d for speed in params.speeds]
    for k in blocking:
        is_sphere = k < len(spheres)
        if is_sphere:
            sphere = spheres[k]
            centre0 = np.asarray(sphere.center, dtype=np.float64)
            motion = np.asarray(sphere.velocity, dtype=np.float64)
            radius = sphere.radius
        else:
            post = cylinders[k - len(spheres)]
            centre0 = np.array([post.center[0], post.center[1], 0.0])
            motion = np.asarray(post.velocity, dtype=np.float64)
            radius = post.radius
        reach = max(_along(centre0 - a, d, is_sphere, length), 0.1 * length)
        t_pass = min(reach / params.nominal_speed, max_time)
        centre = centre0 + motion * t_pass
        # abreast of the obstacle: its centre's foot on the line (the line's depth there)
        foot = a + _along(centre - a, d, is_sphere, length) * d
        if is_sphere:
            axis_point = centre
            options = [(LEFT, left), (RIGHT, -left), (ABOVE, up), (BELOW, -up)]
        else:
            axis_point = np.array([centre[0], centre[1], foot[2]])
            options = [(LEFT, left), (RIGHT, -left)]  # left is horizontal
        for clearance in params.clearances:
            points = [
                (side, axis_point + (radius + obstacle_distance + clearance) * direction)
                for side, direction in options
            ]
            if not is_sphere:
                points += _over_under(
                    axis_point, post.z_range, motion[2] * t_pass,
                    obstacle_distance + clearance, obstacle_distance, tank_top, tank_bottom,
                )  # fmt: skip
            for side, point in points:
                offset = point - a
                distance = math.sqrt(float(offset.dot(offset)))  # np.linalg.norm's numbers
                for speed, velocity in zip(params.speeds, via_velocities):
                    mean = max(params.nominal_speed, 0.5 * (u0 + speed))
                    for factor in params.time_factors:
                        t_via = max(factor * distance / mean, params.min_segment_time)
                        if t_via > max_time - params.min_segment_time:
                            continue
                        positions.append(point)
                        velocities.append(velocity)
                        times.append(t_via)
                        obstacles.append(k)
                        sides.append(side)
    if not positions:
        return ViaSet.empty()
    return ViaSet(
        np.array(positions),
        np.array(velocities),
        np.array(times),
        np.array(obstacles, dtype=np.intp),
        np.array(sides, dtype=np.intp),
    )


def _along(offset: FloatArray, d: FloatArray, is_sphere: bool, length: float) -> float:
    """Where [m] along the unit line ``d`` (0 … ``length``) an obstacle at ``offset`` from its
    start is abreast: nearest to a sphere's centre, or in the horizontal plane to a post's
    axis (the line's depth there)."""
    if is_sphere:
        s = float(offset @ d)
    else:
        horizontal = float(d[0] * d[0] + d[1] * d[1])
        s = float(offset[0] * d[0] + offset[1] * d[1]) / horizontal if horizontal > 1e-12 else 0.0
    return min(max(s, 0.0), length)


def _over_under(
    axis_point: FloatArray,
    z_range: tuple[float, float],
    drift: float,
    reach: float,
    room: float,
    tank_top: float,
    tank_bottom: float,
) -> list[tuple[int, FloatArray]]:
    """(side, point) above and below a post's ends (on its axis, ``axis_point``'s x, y; z
    down): ``reach`` [m] beyond the end, where that leaves ``room`` [m] to the surface or the
    bottom (``tank_top`` < ``tank_bottom`` in NED)."""
    out: list[tuple[int, FloatArray]] = []
    top, bottom = z_range[0] + drift, z_range[1] + drift
    if top - reach >= tank_top + room:
        out.append((ABOVE, np.array([axis_point[0], axis_point[1], top - reach])))
    if bottom + reach <= tank_bottom - room:
        out.append((BELOW, np.array([axis_point[0], axis_point[1], bottom + reach])))
    return out


__all__ = [
    "ABOVE",
    "BELOW",
    "LEFT",
    "RIGHT",
    "SIDE_NAMES",
    "DetourParams",
    "ViaSet",
    "blocking_obstacles",
    "line_frame",
    "sample_vias",
]
