"""The stand-in's PX4 parameter table and the MAVLink PARAM value encoding.

PX4 exposes INT32 and REAL32 parameters. On the wire every PARAM_VALUE / PARAM_SET carries a
``float`` field; PX4 encodes integers *bytewise* (the int32's four bytes reinterpreted as a
float32, ``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE``) and MAVSDK decodes them so for a
PX4 autopilot. Floats are stored rounded to float32, so a value read back equals the value set.

The table keeps the order it was built in; that order is the ``param_index`` of PARAM_VALUE.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from importlib.resources.abc import Traversable
from pathlib import Path

from companion.runtime.px4_param_file import ParamFile

MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9
MAX_NAME_LENGTH = 16
"""PARAM ids are at most 16 characters (MAVLink)."""

_INT_TYPES = {1: (0, 255), 2: (-128, 127), 3: (0, 65535), 4: (-32768, 32767)}
_INT_TYPES[5] = (0, 2**32 - 1)
_INT_TYPES[MAV_PARAM_TYPE_INT32] = (-(2**31), 2**31 - 1)


def float32(value: float) -> float:
    """``value`` rounded to the nearest float32 (the precision PX4 stores)."""
    return float(struct.unpack("<f", struct.pack("<f", value))[0])


def is_signalling_nan_pattern(value: int) -> bool:
    """Whether the 32-bit pattern of integer ``value`` is a float32 *signalling* NaN.

    Such patterns cannot travel bytewise through pymavlink's ``float`` field: converting the
    float32 to a Python float sets the quiet bit, changing the integer. PX4 parameters never
    take these values (int32 in [-8388607, -4194305] or [2139095041, 2143289343]).
    """
    bits = value & 0xFFFFFFFF
    exponent, mantissa = (bits >> 23) & 0xFF, bits & 0x7FFFFF
    return exponent == 0xFF and mantissa != 0 and not mantissa & 0x400000


def encode_bytewise(value: int | float, param_type: int) -> float:
    """The float to put into PARAM_VALUE.param_value for ``value`` of ``param_type``."""
    if param_type == MAV_PARAM_TYPE_REAL32:
        return float32(float(value))
    fmt = {1: "<B", 2: "<b", 3: "<H", 4: "<h", 5: "<I", 6: "<i"}[param_type]
    raw = struct.pack(fmt, int(value)).ljust(4, b"\x00")
    return float(struct.unpack("<f", raw)[0])


def decode_bytewise(wire: float, param_type: int) -> int | float:
    """Inverse of :func:`encode_bytewise`: the value a PARAM_SET's float field stands for."""
    if param_type == MAV_PARAM_TYPE_REAL32:
        return float32(wire)
    raw = struct.pack("<f", wire)
    fmt = {1: "<B", 2: "<b", 3: "<H", 4: "<h", 5: "<I", 6: "<i"}[param_type]
    size = struct.calcsize(fmt)
    return int(struct.unpack(fmt, raw[:size])[0])


@dataclass(frozen=True)
class ParamEntry:
    """One parameter: name, value and MAV_PARAM_TYPE (6 INT32 or 9 REAL32, others int)."""

    name: str
    value: int | float
    param_type: int

    def __post_init__(self) -> None:
        if not self.name or len(self.name) > MAX_NAME_LENGTH or not self.name.isascii():
            raise ValueError(f"parameter name {self.name!r} must be 1..16 ASCII characters")
        if self.param_type == MAV_PARAM_TYPE_REAL32:
            if isinstance(self.value, bool) or not math.isfinite(float(self.value)):
                raise ValueError(f"parameter {self.name} must be a finite number")
            object.__setattr__(self, "value", float32(float(self.value)))
        elif self.param_type in _INT_TYPES:
            low, high = _INT_TYPES[self.param_type]
            if isinstance(self.value, bool) or float(self.value) != int(self.value):
                raise ValueError(f"parameter {self.name} must be an integer, got {self.value!r}")
            if not low <= int(self.value) <= high:
                raise ValueError(f"parameter {self.name} = {self.value} out of its type's range")
            if is_signalling_nan_pattern(int(self.value)):
                raise ValueError(
                    f"parameter {self.name} = {self.value}: its bytes are a float32 signalling "
                    "NaN, which MAVLink's float field cannot carry unchanged"
                )
            object.__setattr__(self, "value", int(self.value))
        else:
            raise ValueError(f"parameter {self.name}: unsupported MAV_PARAM_TYPE {self.param_type}")

    @property
    def is_float(self) -> bool:
        """Whether this is a REAL32 parameter."""
        return self.param_type == MAV_PARAM_TYPE_REAL32


class ParamTable:
    """Ordered, mutable set of PX4 parameters addressed by name or index."""

    def __init__(self, entries: Iterable[ParamEntry]) -> None:
        self._entries: list[ParamEntry] = []
        self._index: dict[str, int] = {}
        for entry in entries:
            if entry.name in self._index:
                raise ValueError(f"parameter {entry.name} defined twice")
            self._index[entry.name] = len(self._entries)
            self._entries.append(entry)

    def __len__(self) -> int:
        return len(self._entries)

    def __iter__(self) -> Iterator[ParamEntry]:
        return iter(list(self._entries))

    def __contains__(self, name: object) -> bool:
        return name in self._index

    def index_of(self, name: str) -> int:
        """Position of ``name`` (its PARAM_VALUE ``param_index``); KeyError if unknown."""
        return self._index[name]

    def by_index(self, index: int) -> ParamEntry:
        """Entry at ``index``; IndexError if out of range."""
        if not 0 <= index < len(self._entries):
            raise IndexError(f"parameter index {index} out of range")
        return self._entries[index]

    def get(self, name: str) -> ParamEntry:
        """Entry called ``name``; KeyError if unknown."""
        return self._entries[self._index[name]]

    def value(self, name: str, default: float | None = None) -> float:
        """Value of ``name`` as a float, or ``default`` when the table lacks it."""
        if name not in self._index:
            if default is None:
                raise KeyError(name)
            return default
        return float(self._entries[self._index[name]].value)

    def set(self, name: str, value: int | float) -> ParamEntry:
        """Change ``name`` to ``value`` (type kept); ValueError when it does not fit the type."""
        old = self.get(name)
        new = ParamEntry(old.name, value, old.param_type)
        self._entries[self._index[name]] = new
        return new

    def set_from_wire(self, name: str, wire: float) -> ParamEntry:
        """Apply a PARAM_SET: decode ``wire`` bytewise according to the stored type."""
        old = self.get(name)
        return self.set(name, decode_bytewise(wire, old.param_type))


def table_from_param_file(param_file: ParamFile, component_id: int = 1) -> ParamTable:
    """The table of the parameters in ``param_file`` that belong to ``component_id``.

    Only MAVLink-transportable types (8/16/32-bit integers and REAL32) are accepted; anything
    else raises ValueError naming the parameter.
    """
    entries = [
        ParamEntry(p.name, p.value, int(p.type))
        for p in param_file.params()
        if p.component_id in (0, component_id)
    ]
    return ParamTable(entries)


def load_param_table(path: str | Path | Traversable, component_id: int = 1) -> ParamTable:
    """Read a QGroundControl ``.params`` file into a :class:`ParamTable`."""
    return table_from_param_file(ParamFile.load(path), component_id)
