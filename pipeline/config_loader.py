"""Typed, frozen dataclass configuration loaded from TOML-like dicts, validated at load.

Unknown keys are rejected at every level and every error names the full key path
(e.g. ``estimate.oracle.rotation_sigma_deg``). Values are checked against the field types
(bool, int, float, str, tuples/lists of those, nested dataclasses) and ``__post_init__``
checks of the dataclasses; their ValueErrors are reported with the path.
"""
from __future__ import annotations

import dataclasses
import typing
from typing import Any

from .errors import ConfigError

__all__ = ["from_dict", "to_dict", "apply_override", "parse_value"]


def _check_scalar(tp, value, path):
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{path}: expected true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{path}: expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{path}: expected a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{path}: expected a string, got {value!r}")
        return value
    return value


def _convert(tp, value, path):
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{path}: expected a table, got {value!r}")
        return from_dict(tp, value, path)
    if origin is typing.Literal:
        allowed = typing.get_args(tp)
        if value not in allowed:
            raise ConfigError(f"{path}: {value!r} is not one of {', '.join(map(repr, allowed))}")
        return value
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{path}: expected a list, got {value!r}")
        args = typing.get_args(tp)
        inner = args[0] if args else Any
        return tuple(_convert(inner, v, f"{path}[{i}]") for i, v in enumerate(value))
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{path}: expected a table, got {value!r}")
        return dict(value)
    if origin is typing.Union:
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None:
            return None
        return _convert(args[0], value, path)
    if tp is Any:
        return value
    return _check_scalar(tp, value, path)


def from_dict(cls, data: dict, path: str = ""):
    """Build dataclass ``cls`` from ``data``; missing keys take the defaults."""
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in (data or {}).items():
        p = f"{path}.{key}" if path else key
        if key not in fields:
            raise ConfigError(f"{p}: unknown key (known keys of [{path or 'top level'}]: {', '.join(fields)})")
        kwargs[key] = _convert(hints[key], value, p)
    try:
        return cls(**kwargs)
    except ValueError as e:
        raise ConfigError(f"{path}: {e}" if path else str(e)) from None


def to_dict(obj) -> dict:
    """Dataclass -> plain dict (tuples as lists), TOML/JSON friendly."""
    out = {}
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v):
            v = to_dict(v)
        elif isinstance(v, tuple):
            v = list(v)
        out[f.name] = v
    return out


def parse_value(text: str):
    """A --set value: TOML syntax when it parses (numbers, true/false, "strings", [lists]), else a bare string."""
    import tomllib
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def apply_override(data: dict, assignment: str) -> None:
    """Apply ``section.key=value`` to a nested dict in place."""
    if "=" not in assignment:
        raise ConfigError(f"--set {assignment!r}: expected section.key=value")
    key, value = assignment.split("=", 1)
    parts = key.strip().split(".")
    if not all(parts):
        raise ConfigError(f"--set {assignment!r}: empty key part")
    d = data
    for p in parts[:-1]:
        d = d.setdefault(p, {})
        if not isinstance(d, dict):
            raise ConfigError(f"--set {key}: {p} is not a table")
    d[parts[-1]] = parse_value(value.strip())
