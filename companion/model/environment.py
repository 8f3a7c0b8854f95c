"""Geometry of the vehicle's surroundings: the tank, extra half-space limits and obstacles.

Everything is in world NED [m] (z down, z = 0 at the water surface). The same description is
used by the planner's position and collision checks and by the SITL world, so the simulated
tank and the planned-for tank cannot disagree by accident.

Moving obstacles move at constant velocity: their geometry is given at the reference time
``t = 0`` (for the planner: the start of the plan) and ``at(t)`` shifts it by ``velocity·t``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

from companion.params import (
    ConfigError,
    require_finite,
    require_positive,
    section_from_mapping,
)

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Tank:
    """Axis-aligned box of water in NED [m]: ``lower ≤ p ≤ upper`` componentwise.

    Default: the HippoCampus lab tank, 2.0 m × 4.0 m × 1.5 m deep (docs/design.md §2).
    """

    lower: Vec3 = (0.0, 0.0, 0.0)
    upper: Vec3 = (2.0, 4.0, 1.5)

    def __post_init__(self) -> None:
        require_finite("tank.lower", self.lower)
        require_finite("tank.upper", self.upper)
        if any(lo >= hi for lo, hi in zip(self.lower, self.upper)):
            raise ConfigError(f"tank.lower {self.lower} must be below tank.upper {self.upper}")

    def half_spaces(self, margin: float = 0.0) -> tuple[HalfSpace, ...]:
        """The six walls as half-spaces ``n·p ≤ offset``, each moved inwards by ``margin`` [m].

        Order: x_min, x_max, y_min, y_max, z_min (surface), z_max (floor).
        """
        planes = []
        for axis in range(3):
            for sign, bound in ((-1.0, self.lower[axis]), (1.0, self.upper[axis])):
                normal = [0.0, 0.0, 0.0]
                normal[axis] = sign
                n3 = (normal[0], normal[1], normal[2])
                planes.append(HalfSpace(normal=n3, offset=sign * bound - margin))
        return tuple(planes)

    def contains(self, p: Vec3, margin: float = 0.0) -> bool:
        """Whether point ``p`` lies inside the box shrunk by ``margin`` [m]."""
        return all(lo + margin <= x <= hi - margin for x, lo, hi in zip(p, self.lower, self.upper))


@dataclass(frozen=True)
class HalfSpace:
    """The allowed side ``normal · p ≤ offset`` of a plane (normal is normalised on creation)."""

    normal: Vec3 = (0.0, 0.0, 1.0)
    offset: float = 0.0

    def __post_init__(self) -> None:
        require_finite("half_space.normal", self.normal)
        require_finite("half_space.offset", self.offset)
        norm = math.sqrt(sum(c * c for c in self.normal))
        if norm < 1e-9:
            raise ConfigError(f"half_space.normal must be non-zero, got {self.normal}")
        n = tuple(c / norm for c in self.normal)
        object.__setattr__(self, "normal", n)
        object.__setattr__(self, "offset", self.offset / norm)


@dataclass(frozen=True)
class SphereObstacle:
    """A sphere of ``radius`` [m] centred at ``center`` (NED, at t = 0), moving at ``velocity``."""

    center: Vec3 = (1.0, 2.0, 0.75)
    radius: float = 0.1
    velocity: Vec3 = (0.0, 0.0, 0.0)
    name: str = "sphere"

    def __post_init__(self) -> None:
        require_finite("sphere.center", self.center)
        require_positive("sphere.radius", self.radius)
        require_finite("sphere.velocity", self.velocity)

    def at(self, t: float) -> SphereObstacle:
        """The same sphere ``t`` seconds later."""
        c = tuple(ci + vi * t for ci, vi in zip(self.center, self.velocity))
        return replace(self, center=(c[0], c[1], c[2]))


@dataclass(frozen=True)
class CylinderObstacle:
    """A vertical cylinder (axis along NED z) of ``radius`` [m] and finite height.

    ``center`` is (x, y) of the axis and ``z_range`` = (z_top, z_bottom) in NED (z_top <
    z_bottom, since z points down), both at t = 0; the cylinder moves at ``velocity`` (NED).
    """

    center: tuple[float, float] = (1.0, 2.0)
    radius: float = 0.1
    z_range: tuple[float, float] = (0.0, 1.5)
    velocity: Vec3 = (0.0, 0.0, 0.0)
    name: str = "cylinder"

    def __post_init__(self) -> None:
        require_finite("cylinder.center", self.center)
        require_positive("cylinder.radius", self.radius)
        require_finite("cylinder.z_range", self.z_range)
        if self.z_range[0] >= self.z_range[1]:
            raise ConfigError(
                "cylinder.z_range must be (top, bottom) with top < bottom in NED, "
                f"got {self.z_range}"
            )
        require_finite("cylinder.velocity", self.velocity)

    def at(self, t: float) -> CylinderObstacle:
        """The same cylinder ``t`` seconds later."""
        vx, vy, vz = self.velocity
        return replace(
            self,
            center=(self.center[0] + vx * t, self.center[1] + vy * t),
            z_range=(self.z_range[0] + vz * t, self.z_range[1] + vz * t),
        )


@dataclass(frozen=True)
class Environment:
    """Tank, extra half-space limits and obstacles; the ``[environment]`` config table."""

    tank: Tank = field(default_factory=Tank)
    half_spaces: tuple[HalfSpace, ...] = ()
    spheres: tuple[SphereObstacle, ...] = ()
    cylinders: tuple[CylinderObstacle, ...] = ()

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any], where: str = "environment") -> Environment:
        """Build from a TOML table (``[environment]``, ``[[environment.spheres]]``, ...)."""
        return section_from_mapping(cls, mapping, where)

    def at(self, t: float) -> Environment:
        """The environment with every moving obstacle advanced by ``t`` seconds."""
        return replace(
            self,
            spheres=tuple(s.at(t) for s in self.spheres),
            cylinders=tuple(c.at(t) for c in self.cylinders),
        )
