"""A small TOML writer for configuration dumps (the standard library only reads TOML).

Handles what the configuration sections contain: tables, arrays of tables, arrays, strings,
booleans, integers and finite floats. ``None`` (a key whose default is derived, e.g. from the
vehicle) is left out, since TOML has no null: loading the output gives the same None back.
Output round-trips through :mod:`tomllib`.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import Any


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError(f"cannot write non-finite float {v!r} to TOML")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)  # a JSON string is a valid TOML basic string
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _is_table_array(v: Any) -> bool:
    return isinstance(v, list | tuple) and len(v) > 0 and all(isinstance(x, Mapping) for x in v)


def dumps(document: Mapping[str, Any]) -> str:
    """Serialise a nested mapping as a TOML document."""
    lines: list[str] = []

    def emit(table: Mapping[str, Any], prefix: str) -> None:
        scalars = {k: v for k, v in table.items() if v is not None and not isinstance(v, Mapping)}
        scalars = {k: v for k, v in scalars.items() if not _is_table_array(v)}
        for key, value in scalars.items():
            lines.append(f"{key} = {_value(value)}")
        for key, value in table.items():
            name = f"{prefix}.{key}" if prefix else key
            if isinstance(value, Mapping):
                lines.append("")
                lines.append(f"[{name}]")
                emit(value, name)
            elif _is_table_array(value):
                for item in value:
                    lines.append("")
                    lines.append(f"[[{name}]]")
                    emit(item, name)

    emit(document, "")
    return "\n".join(lines).lstrip("\n") + "\n"
