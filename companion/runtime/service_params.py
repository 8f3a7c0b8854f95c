"""The ``[service]`` table: arming policy and where the run logs go."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from companion.params import section_from_mapping


@dataclass(frozen=True)
class ServiceParams:
    """The ``[service]`` table."""

    arm: bool = True
    """Arm the vehicle before offboard (off: an operator arms it; the service waits)."""
    disarm_at_end: bool = True
    """Disarm when the run ends, if the service armed the vehicle."""
    run_directory: str = "runs"
    """Parent directory of the per-run log directories."""

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any], where: str = "service") -> ServiceParams:
        """Build from a TOML table."""
        return section_from_mapping(cls, mapping, where)
