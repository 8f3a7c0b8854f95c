"""QGroundControl ``.params`` files: parse, edit and write PX4 parameter sets.

Format (what QGroundControl saves and loads): one parameter a line, five tab-separated fields

    <vehicle-id> <component-id> <NAME> <value> <type>

with ``type`` a MAVLink ``MAV_PARAM_TYPE`` code (PX4 uses 6 = INT32 and 9 = REAL32). Lines
starting with ``#`` are comments, blank lines are ignored. This parser also accepts runs of
spaces between fields (hand-edited files), but always writes tabs.

Values are typed: integer types hold a Python ``int`` (range-checked for the type), the real
types a finite ``float``. Every name is kept, known or not — the file is the vehicle's parameter
set, and this module does not decide which names exist. A malformed line raises
:class:`ParamFileError` naming the file and the line number.

Comments are kept in order, so a file read and written again keeps its group comments, and
:meth:`ParamFile.append_group` adds a commented group at the end (how each module of the stack
adds its parameters to ``px4_params/hippocampus.params``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field, replace
from enum import IntEnum
from importlib.resources.abc import Traversable
from pathlib import Path


class MavParamType(IntEnum):
    """MAVLink ``MAV_PARAM_TYPE``: how a parameter value is stored on the vehicle."""

    UINT8 = 1
    INT8 = 2
    UINT16 = 3
    INT16 = 4
    UINT32 = 5
    INT32 = 6
    UINT64 = 7
    INT64 = 8
    REAL32 = 9
    REAL64 = 10

    @property
    def is_integer(self) -> bool:
        """Whether values of this type are integers."""
        return self not in (MavParamType.REAL32, MavParamType.REAL64)

    @property
    def integer_range(self) -> tuple[int, int]:
        """(min, max) of an integer type; raises ValueError for the real types."""
        bits = {1: 8, 2: 8, 3: 16, 4: 16, 5: 32, 6: 32, 7: 64, 8: 64}.get(int(self))
        if bits is None:
            raise ValueError(f"{self.name} is not an integer type")
        if int(self) % 2 == 1:  # the unsigned types have odd codes
            return 0, 2**bits - 1
        return -(2 ** (bits - 1)), 2 ** (bits - 1) - 1


MAX_NAME_LENGTH = 16
"""MAVLink ``param_id`` holds at most 16 characters."""


class ParamFileError(ValueError):
    """A parameter file (or a value put into one) is malformed; names the file and line."""


@dataclass(frozen=True)
class Px4Param:
    """One parameter: its name, typed value, MAVLink type and the ids of its owner."""

    name: str
    value: int | float
    type: MavParamType = MavParamType.REAL32
    vehicle_id: int = 1
    component_id: int = 1

    def __post_init__(self) -> None:
        _check_name(self.name)
        object.__setattr__(self, "type", MavParamType(self.type))
        object.__setattr__(self, "value", _typed_value(self.name, self.value, self.type))
        for what, v in (("vehicle_id", self.vehicle_id), ("component_id", self.component_id)):
            if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 255:
                raise ParamFileError(f"{self.name}: {what} must be an integer 0..255, got {v!r}")

    def format_line(self) -> str:
        """The parameter as one tab-separated QGroundControl line (no newline)."""
        value = str(self.value) if self.type.is_integer else repr(float(self.value))
        return "\t".join(
            (
                str(self.vehicle_id),
                str(self.component_id),
                self.name,
                value,
                str(int(self.type)),
            )
        )


@dataclass(frozen=True)
class Comment:
    """A comment line (without the leading ``#``) or, with ``text=None``, a blank line."""

    text: str | None


def _check_name(name: str) -> None:
    if not isinstance(name, str) or not name:
        raise ParamFileError(f"parameter name must be a non-empty string, got {name!r}")
    if len(name) > MAX_NAME_LENGTH:
        raise ParamFileError(f"parameter name {name!r} is longer than {MAX_NAME_LENGTH} characters")
    if any(c.isspace() or not c.isprintable() or ord(c) > 127 for c in name):
        raise ParamFileError(f"parameter name {name!r} must be printable ASCII without spaces")


def _typed_value(name: str, value: object, ptype: MavParamType) -> int | float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ParamFileError(f"{name}: value must be a number, got {value!r}")
    if ptype.is_integer:
        if isinstance(value, float):
            if not value.is_integer():
                raise ParamFileError(
                    f"{name}: {ptype.name} value must be an integer, got {value!r}"
                )
            value = int(value)
        lo, hi = ptype.integer_range
        if not lo <= value <= hi:
            raise ParamFileError(
                f"{name}: value {value} out of range for {ptype.name} [{lo}, {hi}]"
            )
        return int(value)
    v = float(value)
    if not math.isfinite(v):
        raise ParamFileError(f"{name}: value must be finite, got {value!r}")
    return v


def _parse_value(text: str, ptype: MavParamType) -> int | float:
    if ptype.is_integer:
        try:
            return int(text)
        except ValueError:
            pass
        f = float(text)  # raises ValueError on garbage; "3.0" for an INT32 is accepted
        if not f.is_integer():
            raise ValueError(f"{ptype.name} value must be an integer, got {text!r}")
        return int(f)
    return float(text)


@dataclass
class ParamFile:
    """An ordered parameter set with its comments; names are unique.

    ``entries`` holds :class:`Px4Param` and :class:`Comment` items in file order. Use
    :meth:`get`/:meth:`value`/``in``/iteration to read, :meth:`set` to change or add a value.
    """

    entries: list[Px4Param | Comment] = field(default_factory=list)
    source: str = "<memory>"

    def __post_init__(self) -> None:
        seen: set[str] = set()
        for e in self.entries:
            if isinstance(e, Px4Param):
                if e.name in seen:
                    raise ParamFileError(f"{self.source}: duplicate parameter {e.name}")
                seen.add(e.name)

    # ---- reading ----
    @classmethod
    def parse(cls, text: str, source: str = "<string>") -> ParamFile:
        """Parse the text of a ``.params`` file; ``source`` names it in error messages."""
        entries: list[Px4Param | Comment] = []
        first_line: dict[str, int] = {}
        for lineno, raw in enumerate(text.splitlines(), start=1):
            line = raw.strip()
            where = f"{source}:{lineno}"
            if not line:
                entries.append(Comment(None))
                continue
            if line.startswith("#"):
                entries.append(Comment(line[1:]))
                continue
            fields = line.split("\t") if "\t" in line else line.split()
            fields = [f.strip() for f in fields if f.strip()]
            if len(fields) != 5:
                raise ParamFileError(
                    f"{where}: expected 5 fields (vehicle-id, component-id, name, value, type), "
                    f"got {len(fields)}: {raw!r}"
                )
            vid_s, cid_s, name, value_s, type_s = fields
            try:
                vid, cid = int(vid_s), int(cid_s)
            except ValueError:
                raise ParamFileError(
                    f"{where}: vehicle-id and component-id must be integers, "
                    f"got {vid_s!r}, {cid_s!r}"
                ) from None
            try:
                ptype = MavParamType(int(type_s))
            except ValueError:
                raise ParamFileError(
                    f"{where}: {name}: unknown MAV_PARAM_TYPE {type_s!r} (expected 1..10)"
                ) from None
            try:
                value = _parse_value(value_s, ptype)
            except ValueError as exc:
                raise ParamFileError(f"{where}: {name}: bad value {value_s!r}: {exc}") from None
            if name in first_line:
                raise ParamFileError(
                    f"{where}: duplicate parameter {name} (first on line {first_line[name]})"
                )
            try:
                param = Px4Param(name, value, ptype, vid, cid)
            except ParamFileError as exc:
                raise ParamFileError(f"{where}: {exc}") from None
            first_line[name] = lineno
            entries.append(param)
        while entries and entries[-1] == Comment(None):
            entries.pop()
        return cls(entries, source)

    @classmethod
    def load(cls, path: str | Path | Traversable) -> ParamFile:
        """Read and parse a ``.params`` file (a path, or a package resource)."""
        source = Path(path) if isinstance(path, str) else path
        try:
            text = source.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise ParamFileError(f"parameter file not found: {source}") from None
        except IsADirectoryError:
            raise ParamFileError(f"{source}: is a directory, not a parameter file") from None
        except PermissionError:
            raise ParamFileError(f"{source}: permission denied") from None
        except UnicodeDecodeError as exc:
            raise ParamFileError(f"{source}: not UTF-8 text: {exc}") from None
        return cls.parse(text, str(source))

    def params(self) -> Iterator[Px4Param]:
        """The parameters in file order."""
        return (e for e in self.entries if isinstance(e, Px4Param))

    def __iter__(self) -> Iterator[Px4Param]:
        return self.params()

    def __len__(self) -> int:
        return sum(1 for _ in self.params())

    def __contains__(self, name: object) -> bool:
        return any(p.name == name for p in self.params())

    def names(self) -> list[str]:
        """Parameter names in file order."""
        return [p.name for p in self.params()]

    def get(self, name: str) -> Px4Param | None:
        """The parameter called ``name``, or None."""
        for p in self.params():
            if p.name == name:
                return p
        return None

    def value(self, name: str, default: int | float | None = None) -> int | float:
        """The typed value of ``name``; ``default`` if absent (KeyError if no default)."""
        p = self.get(name)
        if p is not None:
            return p.value
        if default is None:
            raise KeyError(f"{self.source}: parameter {name} not set")
        return default

    def as_dict(self) -> dict[str, int | float]:
        """``{name: value}`` in file order."""
        return {p.name: p.value for p in self.params()}

    # ---- editing ----
    def set(
        self,
        name: str,
        value: int | float,
        ptype: MavParamType | None = None,
        *,
        vehicle_id: int | None = None,
        component_id: int | None = None,
    ) -> Px4Param:
        """Change ``name`` in place (keeping its type and ids unless given) or append it.

        A new parameter without ``ptype`` is INT32 for an ``int`` value, REAL32 otherwise.
        """
        for i, e in enumerate(self.entries):
            if isinstance(e, Px4Param) and e.name == name:
                new = replace(
                    e,
                    value=value,
                    type=ptype if ptype is not None else e.type,
                    vehicle_id=e.vehicle_id if vehicle_id is None else vehicle_id,
                    component_id=e.component_id if component_id is None else component_id,
                )
                self.entries[i] = new
                return new
        if ptype is None:
            ptype = (
                MavParamType.INT32
                if isinstance(value, int) and not isinstance(value, bool)
                else MavParamType.REAL32
            )
        new = Px4Param(
            name,
            value,
            ptype,
            1 if vehicle_id is None else vehicle_id,
            1 if component_id is None else component_id,
        )
        self.entries.append(new)
        return new

    def append_group(self, comment: str, params: Iterable[Px4Param]) -> None:
        """Append a blank line, ``# comment`` lines and ``params`` (names must be new)."""
        params = list(params)
        for p in params:
            if p.name in self:
                raise ParamFileError(f"{self.source}: parameter {p.name} already set")
        if self.entries:
            self.entries.append(Comment(None))
        for line in comment.splitlines():
            self.entries.append(Comment(f" {line}" if line else ""))
        self.entries.extend(params)

    # ---- writing ----
    def dumps(self) -> str:
        """The file text (QGroundControl format, tab separated, ends with a newline)."""
        lines = []
        for e in self.entries:
            if isinstance(e, Px4Param):
                lines.append(e.format_line())
            elif e.text is None:
                lines.append("")
            else:
                lines.append(f"#{e.text}")
        return "\n".join(lines) + "\n"

    def save(self, path: str | Path) -> None:
        """Write the file (UTF-8, ``\\n`` line ends)."""
        Path(path).write_text(self.dumps(), encoding="utf-8")
