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

from companion.environment import Environment
from companion.params import ConfigError, load_toml, section_from_mapping, section_to_mapping
from companion.toml_writer import dumps
from companion.vehicle import VehicleParams


@dataclass(frozen=True)
class CompanionConfig:
    """All sections of the companion configuration."""

    vehicle: VehicleParams = field(default_factory=VehicleParams)
    """``[vehicle]``: physical parameters (defaults: hippo3)."""
    environment: Environment = field(default_factory=Environment)
    """``[environment]``: tank, extra half-space limits, obstacles (world NED)."""

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any]) -> CompanionConfig:
        """Build from a parsed TOML document; raises ConfigError on any bad table or key."""
        if not isinstance(mapping, Mapping):
            raise ConfigError(f"config must be a table, got {mapping!r}")
        return section_from_mapping(cls, mapping, "")

    @classmethod
    def from_toml(cls, path: str | Path) -> CompanionConfig:
        """Load and validate a TOML configuration file."""
        try:
            return cls.from_mapping(load_toml(path))
        except ConfigError as exc:
            raise ConfigError(f"{path}: {exc}") from exc

    def to_mapping(self) -> dict[str, Any]:
        """Plain nested dict of every value (the effective configuration, for logs)."""
        return section_to_mapping(self)

    def to_toml(self) -> str:
        """The effective configuration as a TOML document (loads back to an equal config)."""
        return dumps(self.to_mapping())


def load_config(path: str | Path | None) -> CompanionConfig:
    """The configuration in ``path``, or the defaults when ``path`` is None."""
    return CompanionConfig() if path is None else CompanionConfig.from_toml(path)
