"""The ``[service]`` table: arming policy, where the run logs and the instance lock go."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

from companion.params import require_positive, section_from_mapping


@dataclass(frozen=True)
class ServiceParams:
    """The ``[service]`` table."""

    arm: bool = True
    """Arm the vehicle before offboard (off: an operator arms it; the service waits)."""
    arm_when: Literal["ring_confirmed", "immediately"] = "ring_confirmed"
    """With ``arm``: wait disarmed until the ring track is CONFIRMED (announced once a second),
    or arm as soon as the vehicle is ready (``immediately``; tests of the link only)."""
    ring_wait_timeout: float = 300.0
    """Give up (disarmed, exit 3) when no confirmed ring track came within this long [s]."""
    disarm_at_end: bool = True
    """Disarm when the run ends, if the service armed the vehicle."""
    run_directory: str = "runs"
    """Parent directory of the per-run log directories."""
    lock_directory: str = ""
    """Directory of the one-instance-per-link lock files; empty: $RUNTIME_DIRECTORY, else
    $XDG_RUNTIME_DIR, else /tmp (see companion.runtime.instance_lock)."""

    def __post_init__(self) -> None:
        require_positive("service.ring_wait_timeout", self.ring_wait_timeout)

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any], where: str = "service") -> ServiceParams:
        """Build from a TOML table."""
        return section_from_mapping(cls, mapping, where)
