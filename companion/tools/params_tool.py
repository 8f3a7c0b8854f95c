"""``hippo params apply|check [FILE] --connect URL``: a PX4 parameter set through MAVSDK.

``check`` downloads the vehicle's parameters (MAVSDK ``Param.get_all_params``) and compares
them with the QGroundControl ``.params`` file; ``apply`` first does the same, sets every
parameter that differs (``set_param_int`` / ``set_param_float`` by the file's type) and then
downloads again to verify. Names the vehicle does not have are reported, never guessed.
REAL32 values compare equal when they are the same float32 (PX4's storage precision).

Only rows of the autopilot component (component id 1) are considered; other rows are listed
as skipped. The vehicle is the first autopilot MAVSDK discovers on the connection.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import math
import struct
import sys
from dataclasses import asdict, dataclass, field
from typing import Any

from companion.runtime.link import LinkParams
from companion.runtime.px4_param_file import MavParamType, ParamFile, Px4Param

DEFAULT_CONNECT = LinkParams().url
"""The companion's own link URL (loopback by default; pass --connect for another link)."""
AUTOPILOT_COMPONENT = 1

log = logging.getLogger(__name__)


class ParamsToolError(RuntimeError):
    """The vehicle could not be reached or refused the parameter protocol."""


def _float32(value: float) -> float:
    return float(struct.unpack("<f", struct.pack("<f", value))[0])


def values_match(expected: Px4Param, actual: int | float) -> bool:
    """Whether the vehicle's ``actual`` value equals the file's (float32 for REAL32)."""
    if expected.type.is_integer:
        return int(actual) == int(expected.value)
    a, e = _float32(float(actual)), _float32(float(expected.value))
    return a == e or math.isclose(a, e, rel_tol=1e-6, abs_tol=1e-9)


@dataclass
class ParamDiff:
    """One parameter whose vehicle value differs from the file (``actual`` None: missing)."""

    name: str
    expected: int | float
    actual: int | float | None
    error: str | None = None
    """Why setting it failed (MAVSDK ParamResult name), if it did."""


@dataclass
class ParamsReport:
    """Outcome of ``check`` or ``apply``."""

    file: str
    checked: int = 0
    """Parameters of the file compared with the vehicle."""
    changed: list[str] = field(default_factory=list)
    """Names set by ``apply`` (and verified)."""
    mismatched: list[ParamDiff] = field(default_factory=list)
    """Still different after the run (``check``: all differences)."""
    missing: list[str] = field(default_factory=list)
    """In the file, unknown to the vehicle."""
    type_errors: list[str] = field(default_factory=list)
    """In the file with an integer type but a float on the vehicle, or vice versa."""
    skipped: list[str] = field(default_factory=list)
    """Rows for other components."""

    @property
    def ok(self) -> bool:
        """Every parameter of the file now has the file's value on the vehicle."""
        return not (self.mismatched or self.missing or self.type_errors)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (for ``--json``)."""
        d = asdict(self)
        d["ok"] = self.ok
        return d


class ParamLink:
    """A MAVSDK connection to one autopilot with its param plugin (async context manager)."""

    def __init__(self, url: str, timeout: float = 10.0) -> None:
        self.url = url
        self.timeout = timeout
        self._mavsdk: Any = None
        self.param: Any = None
        self.system: Any = None

    async def __aenter__(self) -> ParamLink:
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, MavsdkConnectionError
        from mavsdk.asyncio.plugins.param import ParamAsync

        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        self._mavsdk = Mavsdk(config)
        try:
            await self._mavsdk.add_any_connection(self.url)
        except MavsdkConnectionError as exc:
            self._mavsdk.destroy()
            raise ParamsToolError(f"cannot open {self.url}: {exc}") from exc
        system = await self._mavsdk.first_autopilot(timeout_s=self.timeout)
        if system is None:
            self._mavsdk.destroy()
            raise ParamsToolError(f"no autopilot on {self.url} within {self.timeout:g} s")
        self.system = system
        self.param = ParamAsync(system)
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self._mavsdk is not None:
            self._mavsdk.destroy()
            self._mavsdk = None

    async def get_all(self) -> tuple[dict[str, int], dict[str, float]]:
        """All parameters of the autopilot: (int params, float params) by name."""
        all_params = await self.param.get_all_params()
        ints = {p.name: int(p.value) for p in all_params.int_params}
        floats = {p.name: float(p.value) for p in all_params.float_params}
        if not ints and not floats:
            raise ParamsToolError(f"the vehicle on {self.url} sent no parameters")
        return ints, floats

    async def set(self, param: Px4Param) -> None:
        """Set one parameter by the file's type; raises MAVSDK's ParamError on failure."""
        if param.type.is_integer:
            await self.param.set_param_int(param.name, int(param.value))
        else:
            await self.param.set_param_float(param.name, float(param.value))


def _compare(
    params: list[Px4Param], ints: dict[str, int], floats: dict[str, float], report: ParamsReport
) -> list[Px4Param]:
    """Fill ``missing``/``type_errors`` of ``report``; return the params that differ."""
    differing = []
    report.missing.clear()
    report.type_errors.clear()
    for p in params:
        if p.name in ints:
            actual: int | float = ints[p.name]
            if not p.type.is_integer:
                report.type_errors.append(p.name)
                continue
        elif p.name in floats:
            actual = floats[p.name]
            if p.type.is_integer:
                report.type_errors.append(p.name)
                continue
        else:
            report.missing.append(p.name)
            continue
        if not values_match(p, actual):
            differing.append(p)
    return differing


def _autopilot_rows(param_file: ParamFile, report: ParamsReport) -> list[Px4Param]:
    rows = []
    for p in param_file.params():
        if p.component_id != AUTOPILOT_COMPONENT:
            report.skipped.append(p.name)
        elif p.type not in (MavParamType.INT32, MavParamType.REAL32):
            report.type_errors.append(p.name)
        else:
            rows.append(p)
    return rows


async def check_params(param_file: ParamFile, link: ParamLink) -> ParamsReport:
    """Compare ``param_file`` with the vehicle behind ``link``."""
    report = ParamsReport(file=param_file.source)
    rows = _autopilot_rows(param_file, report)
    file_type_errors = list(report.type_errors)
    ints, floats = await link.get_all()
    differing = _compare(rows, ints, floats, report)
    report.type_errors[:0] = file_type_errors
    report.checked = len(rows)
    report.mismatched = [
        ParamDiff(p.name, p.value, ints.get(p.name, floats.get(p.name))) for p in differing
    ]
    return report


async def apply_params(param_file: ParamFile, link: ParamLink) -> ParamsReport:
    """Set every parameter of ``param_file`` that differs on the vehicle, then verify."""
    from mavsdk.asyncio.plugins.param import ParamError

    report = ParamsReport(file=param_file.source)
    rows = _autopilot_rows(param_file, report)
    file_type_errors = list(report.type_errors)
    ints, floats = await link.get_all()
    differing = _compare(rows, ints, floats, report)
    errors: dict[str, str] = {}
    for p in differing:
        try:
            await link.set(p)
        except ParamError as exc:
            errors[p.name] = exc.result.name
            log.warning("setting %s failed: %s", p.name, exc.result.name)
    ints, floats = await link.get_all()
    still = _compare(rows, ints, floats, report)
    report.type_errors[:0] = file_type_errors
    still_names = {p.name for p in still}
    report.checked = len(rows)
    report.changed = [p.name for p in differing if p.name not in still_names]
    report.mismatched = [
        ParamDiff(p.name, p.value, ints.get(p.name, floats.get(p.name)), errors.get(p.name))
        for p in still
    ]
    return report


# ----------------------------------------------------------------------------------- CLI
EXIT_CODES = """exit status:
  0  every parameter of the file has the file's value on the vehicle
  1  differences remain (listed), or the vehicle could not be reached
  2  bad arguments or parameter file"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``hippo params apply|check`` (the action is the subcommand)."""
    parser.add_argument(
        "file",
        metavar="FILE",
        nargs="?",
        default=None,
        help="QGroundControl .params file (default: the shipped px4_params/hippocampus.params)",
    )
    parser.add_argument("--connect", default=DEFAULT_CONNECT, help="MAVSDK URL")
    parser.add_argument(
        "--timeout", type=float, default=10.0, help="seconds to wait for the vehicle"
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def _print_report(report: ParamsReport, action: str) -> None:
    for name in report.changed:
        print(f"set       {name}")
    for d in report.mismatched:
        extra = f" ({d.error})" if d.error else ""
        print(f"differs   {d.name}: vehicle {d.actual}, file {d.expected}{extra}")
    for name in report.missing:
        print(f"missing   {name} (not a parameter of the vehicle)")
    for name in report.type_errors:
        print(f"type      {name} (int/float type differs from the vehicle)")
    for name in report.skipped:
        print(f"skipped   {name} (other component)")
    verdict = "OK" if report.ok else "FAILED"
    print(
        f"{action} {report.file}: {report.checked} checked, {len(report.changed)} set, "
        f"{len(report.mismatched)} differ, {len(report.missing)} missing: {verdict}"
    )


def _quiet_mavsdk(verbose: bool) -> None:
    from mavsdk import LogLevel, log_subscribe

    def handler(level: LogLevel, message: str, file: str | None, line: int) -> bool:
        if level >= LogLevel.WARN:
            log.warning("mavsdk: %s", message)
        return not verbose  # True suppresses MAVSDK's own printing

    log_subscribe(handler)


async def _run_async(args: argparse.Namespace, param_file: ParamFile) -> ParamsReport:
    async with ParamLink(args.connect, args.timeout) as link:
        if args.action == "apply":
            return await apply_params(param_file, link)
        return await check_params(param_file, link)


def run(args: argparse.Namespace) -> int:
    """Entry point of ``hippo params``; returns the exit code (0 ok, 1 differences)."""
    if args.timeout <= 0 or not math.isfinite(args.timeout):
        raise ValueError(f"--timeout must be > 0, got {args.timeout}")
    if args.file is None:
        from px4_params import param_file as shipped

        param_file = ParamFile.load(shipped())
    else:
        param_file = ParamFile.load(args.file)
    _quiet_mavsdk(getattr(args, "verbosity", 0) >= 2)
    try:
        report = asyncio.run(_run_async(args, param_file))
    except ParamsToolError as exc:
        print(f"hippo: error: {exc}", file=sys.stderr)
        return 1
    finally:
        from mavsdk import log_unsubscribe

        log_unsubscribe()
    if args.json:
        print(json.dumps(report.to_dict(), sort_keys=True))
    else:
        _print_report(report, args.action)
    return 0 if report.ok else 1
