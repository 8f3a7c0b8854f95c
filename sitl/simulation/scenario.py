"""Simulation scenarios: tank, obstacles, ring motion, catch test and the vehicle's start.

A scenario is a TOML file (units SI, NED, radians; attitude as a quaternion w, x, y, z)::

    name = "default"
    description = "..."

    [environment.tank]            # companion.model.environment.Environment: tank and obstacles
    lower = [0.0, 0.0, 0.0]
    upper = [2.0, 4.0, 1.5]
    [[environment.spheres]]       # optional obstacles
    center = [1.0, 2.0, 0.75]
    radius = 0.1

    [ring]                        # sitl.vehicle.world.RingParams (omit for a world without ring)
    inner_radius = 0.2
    outer_radius = 0.25
    [ring.motion]                 # sitl.vehicle.world.RingMotion: static | linear | circular |
    scripted kind = "circular"
    ...

    [catch]                       # sitl.vehicle.world.CatchParams
    max_approach_angle = 0.785

    [start]                       # InitialState
    position = [1.0, 0.5, 0.75]
    quaternion = [0.7071068, 0.0, 0.0, 0.7071068]

    [disturbance]                 # Disturbance (default: none)
    force_std = 0.0

Scenarios shipped with the simulator live in ``sitl/simulation/scenarios/`` and are loaded by name
(``load_scenario("default")``); any other file by path.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib.resources import files
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Any

from companion.model.environment import Environment
from companion.params import (
    ConfigError,
    load_toml,
    require_finite,
    require_nonnegative,
    require_positive,
    section_from_mapping,
)
from sitl.vehicle.world import CatchParams, RingParams

SCENARIO_DIR = files(__package__ or "sitl") / "scenarios"
"""Directory of the named scenarios (package data, read through importlib.resources)."""

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class InitialState:
    """The vehicle at t = 0 (NED [m], [m/s]; body FRD [rad/s]); the ``[start]`` table."""

    position: Vec3 = (1.0, 0.5, 0.75)
    quaternion: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    """Attitude w, x, y, z body → world (normalised on creation)."""
    velocity: Vec3 = (0.0, 0.0, 0.0)
    """World NED velocity [m/s]."""
    angular_velocity: Vec3 = (0.0, 0.0, 0.0)
    """Body FRD rates [rad/s]."""

    def __post_init__(self) -> None:
        require_finite("start.position", self.position)
        require_finite("start.quaternion", self.quaternion)
        n = math.sqrt(sum(c * c for c in self.quaternion))
        if n < 1e-9:
            raise ConfigError(f"start.quaternion must be non-zero, got {self.quaternion}")
        q = tuple(c / n for c in self.quaternion)
        object.__setattr__(self, "quaternion", q)
        require_finite("start.velocity", self.velocity)
        require_finite("start.angular_velocity", self.angular_velocity)


@dataclass(frozen=True)
class Disturbance:
    """Random body wrench (first-order Gauss-Markov, seeded); the ``[disturbance]`` table."""

    force_std: float = 0.0
    """Stationary standard deviation of each body force component [N]."""
    torque_std: float = 0.0
    """Stationary standard deviation of each body moment component [N m]."""
    correlation_time: float = 1.0
    """Correlation time of the process [s]."""

    def __post_init__(self) -> None:
        require_nonnegative("disturbance.force_std", self.force_std)
        require_nonnegative("disturbance.torque_std", self.torque_std)
        require_positive("disturbance.correlation_time", self.correlation_time)

    @property
    def active(self) -> bool:
        """Whether any disturbance is applied."""
        return self.force_std > 0.0 or self.torque_std > 0.0


@dataclass(frozen=True)
class Scenario:
    """Everything the simulator needs besides the vehicle and controller parameters."""

    name: str = "unnamed"
    description: str = ""
    environment: Environment = field(default_factory=Environment)
    ring: RingParams | None = None
    catch: CatchParams = field(default_factory=CatchParams)
    start: InitialState = field(default_factory=InitialState)
    disturbance: Disturbance = field(default_factory=Disturbance)

    def __post_init__(self) -> None:
        if not self.environment.tank.contains(self.start.position):
            raise ConfigError(
                f"start.position {self.start.position} is outside the tank "
                f"{self.environment.tank.lower}..{self.environment.tank.upper}"
            )

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any], where: str = "") -> Scenario:
        """Build from a parsed TOML document; unknown keys and bad values raise ConfigError."""
        return section_from_mapping(cls, mapping, where)

    @classmethod
    def from_toml(cls, path: str | Path | Traversable) -> Scenario:
        """Load a scenario file; errors name the file and the key."""
        data = load_toml(path, "scenario file")
        data.setdefault("name", Path(path.name if isinstance(path, Traversable) else path).stem)
        try:
            return cls.from_mapping(data)
        except ConfigError as exc:
            raise ConfigError(f"{path}: {exc}") from None


def available_scenarios() -> list[str]:
    """Names of the scenarios shipped in ``sitl/simulation/scenarios/``."""
    return sorted(
        p.name.removesuffix(".toml") for p in SCENARIO_DIR.iterdir() if p.name.endswith(".toml")
    )


def load_scenario(name_or_path: str | Path = "default") -> Scenario:
    """A named scenario (a file in ``sitl/simulation/scenarios/``) or a scenario file by path."""
    text = str(name_or_path)
    path = Path(text)
    if path.suffix == ".toml" or path.exists() or "/" in text:
        return Scenario.from_toml(path)
    candidate = SCENARIO_DIR / f"{text}.toml"
    if not candidate.is_file():
        raise ConfigError(
            f"unknown scenario {text!r}; available: {', '.join(available_scenarios())} "
            "(or give the path of a .toml file)"
        )
    return Scenario.from_toml(candidate)
