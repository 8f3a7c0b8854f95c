"""PX4 preflight: the autopilot parameters the companion relies on, read before arming.

The companion's commands only mean what it thinks they mean with the vehicle's parameter
set (``px4_params/hippocampus.params``): with PX4's default ``UUV_THRUST_SAT = 0.1`` every
thrust command is clamped to 10 % (inside the thrusters' dead band: no thrust at all), other
attitude gains change the attitude response the planner's feasibility limits assume, and a
different ``COM_OF_LOSS_T`` / ``COM_OBL_RC_ACT`` changes what PX4 does when our setpoints
stop. :func:`run_preflight` reads each name of ``[preflight] names`` through MAVSDK's param
plugin and compares it with the parameter file: integers exactly, reals within
``rel_tolerance`` (relative) or ``abs_tolerance``. Any difference, a name the vehicle does not
have, or a name missing from the file fails the preflight; the service then refuses to arm
(``hippo run`` exits 2 and lists the offending values). ``--skip-preflight`` (``enabled =
false``) overrides it.

``COM_OBL_RC_ACT`` is PX4's offboard-loss action (PX4 ≥ 1.14 folds the RC/no-RC variants
into this one parameter).
"""

from __future__ import annotations

import math
from collections.abc import Awaitable, Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from companion.params import ConfigError, require_nonnegative, section_from_mapping
from companion.runtime.px4_param_file import ParamFile, ParamFileError

DEFAULT_PARAM_FILE = "px4_params/hippocampus.params"

CHECKED = (
    "UUV_THRUST_SAT",
    "UUV_TORQUE_SAT",
    "COM_OF_LOSS_T",
    "COM_OBL_RC_ACT",
    "UUV_ROLL_P",
    "UUV_ROLL_D",
    "UUV_PITCH_P",
    "UUV_PITCH_D",
    "UUV_YAW_P",
    "UUV_YAW_D",
)
"""What the companion depends on: thrust and torque clamps, offboard loss, attitude gains."""


@dataclass(frozen=True)
class PreflightParams:
    """The ``[preflight]`` table."""

    enabled: bool = True
    """Check the parameters before arming (``hippo run --skip-preflight`` turns it off)."""
    param_file: str = DEFAULT_PARAM_FILE
    """The expected parameter set; a relative path is looked up in the working directory,
    then in the source tree the companion runs from."""
    names: tuple[str, ...] = CHECKED
    """Parameters to compare."""
    rel_tolerance: float = 0.01
    """Relative tolerance for REAL32 parameters."""
    abs_tolerance: float = 1e-6
    """Absolute tolerance for REAL32 parameters (for expected values near zero)."""
    timeout: float = 10.0
    """How long reading all parameters may take [s]."""

    def __post_init__(self) -> None:
        if not self.param_file:
            raise ConfigError("preflight.param_file must name a .params file")
        if not self.names:
            raise ConfigError("preflight.names must list at least one parameter")
        require_nonnegative("preflight.rel_tolerance", self.rel_tolerance)
        require_nonnegative("preflight.abs_tolerance", self.abs_tolerance)
        if not (math.isfinite(self.timeout) and self.timeout > 0):
            raise ConfigError(f"preflight.timeout must be finite and > 0, got {self.timeout!r}")

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any], where: str = "preflight") -> PreflightParams:
        """Build from a TOML table."""
        return section_from_mapping(cls, mapping, where)

    def resolve_param_file(self) -> Path:
        """The parameter file's path; ConfigError if it cannot be found."""
        path = Path(self.param_file)
        candidates = [path] if path.is_absolute() else [Path.cwd() / path, _SOURCE_ROOT / path]
        for candidate in candidates:
            if candidate.is_file():
                return candidate
        raise ConfigError(
            f"preflight.param_file {self.param_file!r} not found (looked at "
            f"{', '.join(str(c) for c in candidates)}); set it or use --skip-preflight"
        )


_SOURCE_ROOT = Path(__file__).resolve().parents[2]


@dataclass(frozen=True)
class Offending:
    """One parameter that fails the preflight."""

    name: str
    expected: int | float | None
    actual: int | float | None
    problem: str

    def __str__(self) -> str:
        return f"{self.name}: vehicle {self.actual}, expected {self.expected} ({self.problem})"


@dataclass
class PreflightReport:
    """What the preflight read and what it found wrong."""

    param_file: str
    values: dict[str, int | float | None] = field(default_factory=dict)
    offending: list[Offending] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """Whether every checked parameter matches."""
        return not self.offending

    def summary(self) -> str:
        """One line: OK, or every offending value."""
        if self.ok:
            return f"preflight OK ({len(self.values)} parameters match {self.param_file})"
        return "preflight failed: " + "; ".join(str(o) for o in self.offending)

    def as_dict(self) -> dict[str, Any]:
        """Plain dict for logs and JSON output."""
        return {
            "param_file": self.param_file,
            "ok": self.ok,
            "values": dict(self.values),
            "offending": [o.__dict__ for o in self.offending],
        }


def matches(expected: int | float, actual: int | float, integer: bool, p: PreflightParams) -> bool:
    """Whether ``actual`` is ``expected`` (integers exactly, reals within the tolerances)."""
    if integer:
        return int(actual) == int(expected)
    return math.isclose(
        float(actual), float(expected), rel_tol=p.rel_tolerance, abs_tol=p.abs_tolerance
    )


ReadParam = Callable[[str, bool], Awaitable[int | float]]
"""``read(name, integer)``: one parameter from the vehicle (raises on failure)."""


async def run_preflight(params: PreflightParams, read: ReadParam) -> PreflightReport:
    """Read and compare every name of ``params.names``; ConfigError if the file is bad."""
    path = params.resolve_param_file()
    try:
        expected_file = ParamFile.load(path)
    except ParamFileError as exc:
        raise ConfigError(f"preflight.param_file: {exc}") from exc
    report = PreflightReport(param_file=str(path))
    for name in params.names:
        row = expected_file.get(name)
        if row is None:
            report.offending.append(Offending(name, None, None, f"not in {path.name}"))
            continue
        integer = row.type.is_integer
        try:
            actual = await read(name, integer)
        except Exception as exc:  # the vehicle lacks it, or it has the other type
            report.values[name] = None
            report.offending.append(Offending(name, row.value, None, f"cannot read: {exc}"))
            continue
        report.values[name] = actual
        if not matches(row.value, actual, integer, params):
            report.offending.append(Offending(name, row.value, actual, "differs"))
    return report
