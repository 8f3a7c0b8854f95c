"""The companion's configuration: one TOML file, one table per section, validated on load.

Each section is a frozen dataclass declared beside the module it configures (PX4 style:
parameters live with their module); this module only composes them. Unknown tables or keys,
wrong types, NaN and out-of-range values raise :class:`~companion.params.ConfigError` naming
``section.key``. Every key is optional: a missing key keeps the documented default.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from companion.control.controller import ControllerParams
from companion.estimation.camera_frame import CameraMountParams
from companion.estimation.ring_estimator import RingEstimatorParams
from companion.mission import MissionParams
from companion.model.environment import Environment
from companion.model.vehicle import VehicleParams
from companion.params import (
    ConfigError,
    dumps_toml,
    load_toml,
    section_from_mapping,
    section_to_mapping,
)
from companion.planning.braking import BrakingParams
from companion.planning.feasibility import FeasibilityConfig
from companion.planning.goal_sampler import GoalSamplingParams, RingGeometry
from companion.planning.planner import PlannerParams
from companion.planning.via_sampler import DetourParams
from companion.runtime.detections import DetectionInputParams
from companion.runtime.link import LinkParams
from companion.runtime.preflight import PreflightParams
from companion.runtime.service_params import ServiceParams
from companion.runtime.watchdog import WatchdogParams


@dataclass(frozen=True)
class CompanionConfig:
    """All sections of the companion configuration."""

    vehicle: VehicleParams = field(default_factory=VehicleParams)
    """``[vehicle]``: physical parameters (defaults: hippo3)."""
    environment: Environment = field(default_factory=Environment)
    """``[environment]``: tank, extra half-space limits, obstacles (world NED)."""
    ring: RingGeometry = field(default_factory=RingGeometry)
    """``[ring]``: size of the ring to catch."""
    feasibility: FeasibilityConfig = field(default_factory=FeasibilityConfig)
    """``[feasibility]``: thrust, body-rate, wall and obstacle limits of the checks."""
    sampling: GoalSamplingParams = field(default_factory=GoalSamplingParams)
    """``[sampling]``: candidate end states around the predicted ring."""
    planner: PlannerParams = field(default_factory=PlannerParams)
    """``[planner]``: selection among the feasible candidates."""
    detours: DetourParams = field(default_factory=DetourParams)
    """``[detours]``: two-segment candidates through via states around blocking obstacles."""
    controller: ControllerParams = field(default_factory=ControllerParams)
    """``[controller]``: trajectory → attitude + thrust setpoints."""
    ring_estimator: RingEstimatorParams = field(default_factory=RingEstimatorParams)
    """``[ring_estimator]``: the Kalman filter that predicts the ring."""
    detections: DetectionInputParams = field(default_factory=DetectionInputParams)
    """``[detections]``: the UDP detection input."""
    camera: CameraMountParams = field(default_factory=CameraMountParams)
    """``[camera]``: the camera mount and how camera-frame detections are placed in the world."""
    link: LinkParams = field(default_factory=LinkParams)
    """``[link]``: the MAVSDK connection to PX4."""
    mission: MissionParams = field(default_factory=MissionParams)
    """``[mission]``: control rate, start thrust, abort conditions."""
    braking: BrakingParams = field(default_factory=BrakingParams)
    """``[braking]``: the stop with reverse thrust, and the stop model the planner checks."""
    service: ServiceParams = field(default_factory=ServiceParams)
    """``[service]``: arming policy, run log and lock directories."""
    preflight: PreflightParams = field(default_factory=PreflightParams)
    """``[preflight]``: PX4 parameters checked before arming."""
    watchdog: WatchdogParams = field(default_factory=WatchdogParams)
    """``[watchdog]``: what a stalled control loop may cost."""

    def __post_init__(self) -> None:
        limits = self.feasibility.resolve(self.vehicle)  # validates the derived limits too
        if self.mission.start_thrust <= limits.f_min:
            raise ConfigError(
                f"mission.start_thrust ({self.mission.start_thrust} N) must exceed the thrust "
                f"limit f_min ({limits.f_min:.3g} N): otherwise no plan can start from rest"
            )
        reverse = self.vehicle.thruster_count * self.vehicle.thrust_curve.max_reverse_thrust
        if self.braking.max_thrust > reverse:
            raise ConfigError(
                f"braking.max_thrust ({self.braking.max_thrust} N) exceeds the reverse thrust "
                f"the thrusters give ({reverse:.3g} N)"
            )
        if self.watchdog.timeout < 2.0 / self.mission.rate:
            raise ConfigError(
                f"watchdog.timeout ({self.watchdog.timeout} s) must be at least two control "
                f"periods (2 / mission.rate = {2.0 / self.mission.rate:.3g} s)"
            )

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any]) -> CompanionConfig:
        """Build from a parsed TOML document; raises ConfigError on any bad table or key."""
        if not isinstance(mapping, Mapping):
            raise ConfigError(f"config must be a table, got {mapping!r}")
        return section_from_mapping(cls, mapping, "")

    @classmethod
    def from_toml(cls, path: str | Path) -> CompanionConfig:
        """Load and validate a TOML configuration file (errors name the file once)."""
        document = load_toml(path)  # its errors already name the file
        try:
            return cls.from_mapping(document)
        except ConfigError as exc:
            raise ConfigError(f"{path}: {exc}") from exc

    def to_mapping(self) -> dict[str, Any]:
        """Plain nested dict of every value (the effective configuration, for logs)."""
        return section_to_mapping(self)

    def to_toml(self) -> str:
        """The effective configuration as a TOML document (loads back to an equal config)."""
        return dumps_toml(self.to_mapping())


def load_config(path: str | Path | None) -> CompanionConfig:
    """The configuration in ``path``, or the defaults when ``path`` is None."""
    return CompanionConfig() if path is None else CompanionConfig.from_toml(path)
