"""Typed, validated parameter sections built from TOML tables.

Every tunable group of the stack (vehicle, feasibility limits, estimator, ...) is a frozen
dataclass whose fields carry defaults. :func:`section_from_mapping` builds one from a plain
mapping (a parsed TOML table), rejecting unknown keys (with a did-you-mean hint), wrong types
and non-finite numbers, always naming the offending key as ``section.key``. Range checks that
are specific to a section live in its ``__post_init__`` and use the ``require_*`` helpers here
so that their messages look the same everywhere.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import re
import tomllib
import types
import typing
from collections.abc import Mapping
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Any, TypeVar

import tomli_w

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration value is missing, unknown, of the wrong type or out of range."""


def load_toml(path: str | Path | Traversable, what: str = "config file") -> dict[str, Any]:
    """Parse a TOML file; every failure is one :class:`ConfigError` naming the file once.

    ``what`` names the kind of file in the messages (``"scenario file"``, ...).
    """
    source = Path(path) if isinstance(path, str) else path
    try:
        with source.open("rb") as fh:
            data = fh.read()
    except FileNotFoundError:
        raise ConfigError(f"{what} not found: {source}") from None
    except IsADirectoryError:
        raise ConfigError(f"{source}: is a directory, not a {what}") from None
    except PermissionError:
        raise ConfigError(f"{source}: permission denied") from None
    except OSError as exc:
        raise ConfigError(f"{source}: cannot read: {exc.strerror or exc}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{source}: not UTF-8 text (byte {exc.start})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: invalid TOML: {exc}") from None


def dumps_toml(document: Mapping[str, Any]) -> str:
    """A nested mapping as a TOML document (tomli-w); keys whose value is None are left out.

    TOML has no null: a key whose default is derived (e.g. from the vehicle) is simply absent,
    and loading the text back gives the same None.
    """

    def without_none(value: Any) -> Any:
        if isinstance(value, Mapping):
            return {k: without_none(v) for k, v in value.items() if v is not None}
        if isinstance(value, list | tuple):
            return [without_none(v) for v in value]
        return value

    return tomli_w.dumps(without_none(document))


def _unknown_key_error(where: str, key: str, known: list[str]) -> ConfigError:
    hint = difflib.get_close_matches(key, known, n=1)
    suggestion = f" (did you mean '{hint[0]}'?)" if hint else ""
    return ConfigError(
        f"unknown key '{_join(where, key)}'{suggestion}; known keys: {', '.join(sorted(known))}"
    )


def _join(where: str, key: str) -> str:
    return f"{where}.{key}" if where else key


def _coerce(where: str, value: Any, annotation: Any) -> Any:
    """Convert a TOML value to the field's annotated type, or raise ConfigError."""
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(where, value, arg)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(errors[0] if errors else f"{where}: invalid value {value!r}")
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(f"{where} must be one of {list(args)}, got {value!r}")
        return value
    if annotation is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where} must be true or false, got {value!r}")
        return value
    if annotation is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where} must be an integer, got {value!r}")
        return value
    if annotation is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where} must be a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f"{where} must be finite, got {value!r}")
        return value
    if annotation is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where} must be a string, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{where} must be an array, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(f"{where}[{i}]", v, args[0]) for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{where} must have {len(args)} elements, got {len(value)}")
        return tuple(_coerce(f"{where}[{i}]", v, a) for i, (v, a) in enumerate(zip(value, args)))
    if dataclasses.is_dataclass(annotation) and isinstance(annotation, type):
        if not isinstance(value, Mapping):
            raise ConfigError(f"{where} must be a table, got {value!r}")
        return section_from_mapping(annotation, value, where)
    raise ConfigError(f"{where}: unsupported field type {annotation!r}")  # pragma: no cover


def section_from_mapping(cls: type[T], mapping: Mapping[str, Any], where: str) -> T:
    """Build the frozen dataclass ``cls`` from ``mapping``; missing keys keep their defaults.

    ``where`` is the dotted name of the table (e.g. ``"vehicle"``, ``""`` for the document
    root) used in error messages.
    """
    if not isinstance(mapping, Mapping):
        raise ConfigError(f"{where or 'config'} must be a table, got {mapping!r}")
    assert dataclasses.is_dataclass(cls)
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    kwargs: dict[str, Any] = {}
    for key, value in mapping.items():
        if key not in fields:
            raise _unknown_key_error(where, key, list(fields))
        kwargs[key] = _coerce(_join(where, key), value, hints[key])
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        qualified = _qualified(str(exc), where, fields)
        if qualified == str(exc):
            raise
        raise ConfigError(qualified) from exc
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: {exc}") from exc


def _qualified(message: str, where: str, fields: Mapping[str, Any]) -> str:
    """``message`` with a section's own short key names (``sphere.radius``, raised by its
    ``__post_init__``, which cannot know where its table sits) spelled from the document root
    (``environment.spheres[0].radius``)."""
    head = re.match(r"(\w+)\.(\w+)", message)
    if not where or head is None or head.group(2) not in fields or where == head.group(1):
        return message
    return re.sub(rf"\b{head.group(1)}\.(?=\w)", f"{where}.", message)


def section_to_mapping(section: Any) -> dict[str, Any]:
    """The inverse of :func:`section_from_mapping` (tuples become lists), for TOML dumps."""

    def convert(v: Any) -> Any:
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            return section_to_mapping(v)
        if isinstance(v, tuple):
            return [convert(x) for x in v]
        return v

    return {f.name: convert(getattr(section, f.name)) for f in dataclasses.fields(section)}


def require_positive(name: str, value: float | tuple[float, ...]) -> None:
    """Raise ConfigError unless every element of ``value`` is finite and > 0."""
    values = value if isinstance(value, tuple) else (value,)
    for v in values:
        if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
            raise ConfigError(f"{name} must be finite and > 0, got {value!r}")


def require_nonnegative(name: str, value: float | tuple[float, ...]) -> None:
    """Raise ConfigError unless every element of ``value`` is finite and >= 0."""
    values = value if isinstance(value, tuple) else (value,)
    for v in values:
        if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
            raise ConfigError(f"{name} must be finite and >= 0, got {value!r}")


def require_finite(name: str, value: float | tuple[float, ...]) -> None:
    """Raise ConfigError unless every element of ``value`` is a finite number."""
    values = value if isinstance(value, tuple) else (value,)
    for v in values:
        if not (isinstance(v, int | float) and math.isfinite(v)):
            raise ConfigError(f"{name} must be finite, got {value!r}")


def require_range(name: str, value: float, low: float, high: float) -> None:
    """Raise ConfigError unless ``low <= value <= high`` (and finite)."""
    require_finite(name, value)
    if not low <= value <= high:
        raise ConfigError(f"{name} must be in [{low}, {high}], got {value!r}")
