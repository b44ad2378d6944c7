"""One configuration mechanism for every room: typed sections validated at load.

A section is a frozen pydantic dataclass made by :func:`section` on a :class:`Section`
subclass: fields with their types, defaults and ``Field(ge=..., gt=...)`` bounds, one comment
per field with its unit (without a default, a field typed as a section has that section's, a
``Table`` field ``{}``); cross-field checks in ``__post_init__`` with :meth:`Section.check`
(or ``raise Invalid(key, text)``). Every room builds, loads and prints its configuration with
the same few calls::

    cfg = load(PipelineConfig, "config.toml", ["track.mode=estimate"])   # file, then --set
    FilterConfig.from_dict({"gate_chi2": 12.6})                          # a table on its own
    print(cfg.to_toml())                                                 # --print-config
    json.dumps(schema(PipelineConfig))                                   # csa6d config schema

Values are checked strictly (an integer key refuses 2.5, true and "2"; a number key takes an
integer; a list key takes a TOML array; a table a table); every problem is one line of the one
format ``FILE: key.path: expected WHAT, got VALUE``, or ``FILE: key.path: unknown key; did you mean
'KEY'?``, raised as the room's error class (a subclass of :class:`ConfigError`). Pure pydantic,
tomllib and difflib: every package may import it.
"""
from __future__ import annotations

import copy
import dataclasses
import difflib
import enum
import functools
import json
import os
import pathlib
import re
import tomllib
import typing
from typing import Any, Annotated, Optional, Sequence

import annotated_types as at
from pydantic import AfterValidator, ConfigDict, Field, Strict, TypeAdapter, ValidationError, ValidationInfo
from pydantic.dataclasses import dataclass as _pydantic_dataclass
from pydantic_core import core_schema

__all__ = ["ConfigError", "Invalid", "Section", "section", "Table", "RelPath", "load", "read_toml", "apply_override",
           "parse_value", "to_plain", "to_toml", "schema"]


class ConfigError(ValueError):
    """A configuration key or value is wrong; each line names the file (or ``--set``), the key path
    and what was expected. The rooms' own ConfigError classes derive from it."""


class Invalid(ValueError):
    """Raised by a section's cross-field check: ``key`` (dotted, relative to the section) and the text."""

    def __init__(self, key: str, text: str):
        super().__init__(f"{key}: {text}")
        self.key, self.text = key, text


class Section:
    """Base of every configuration section (see :func:`section`)."""
    _path = ""                   # key path of the section when built on its own (messages)
    _error: type = ConfigError   # the room's error class
    _extra_keys: tuple = ()      # keys a before-validator consumes (shown in "known" lists)

    @classmethod
    def from_dict(cls, data: Optional[dict] = None, path: Optional[str] = None, *, context: Optional[dict] = None):
        """Build from a plain mapping (a TOML table); ``path`` prefixes the keys in messages."""
        return validate(cls, {} if data is None else data, cls._path if path is None else path, context=context)

    def to_dict(self) -> dict:
        """Plain nested dict (lists, enum values; None left out): TOML and JSON friendly."""
        return to_plain(self)

    def to_toml(self) -> str:
        """The section as TOML text (``--print-config``); loading it gives the section back."""
        return to_toml(self.to_dict())

    def check(self, key: str, ok: bool, expected: str) -> None:
        """Cross-field check: ``key`` is not ``expected`` unless ``ok``."""
        if not ok:
            raise Invalid(key, f"expected {expected}, got {getattr(self, key)!r}")


_STRICT = {t: Annotated[t, Strict()] for t in (int, float, bool, str)}


def _strict(tp):
    """``tp`` with its int, float, bool and str parts strict (lists still make tuples, tables sections)."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is Annotated:
        return Annotated[(_strict(args[0]), *tp.__metadata__)]
    if origin in (typing.Union, tuple) and args:
        return origin[tuple(a if a is Ellipsis else _strict(a) for a in args)]
    return _STRICT.get(tp, tp) if isinstance(tp, type) else tp


def section(path: str = "", error: type = ConfigError, **config):
    """Class decorator: a frozen pydantic dataclass with strict scalars that refuses unknown keys;
    construction errors are raised as ``error`` with the key path under ``path``."""
    def wrap(cls):
        hints = typing.get_type_hints(cls, include_extras=True)
        cls.__annotations__ = {k: _strict(hints[k]) for k in cls.__dict__.get("__annotations__", {})}
        for k, tp in cls.__annotations__.items():     # without a default: a section's defaults, a Table's {}
            if k not in cls.__dict__ and isinstance(tp, type) and issubclass(tp, Section):
                setattr(cls, k, Field(default_factory=tp))
            elif k not in cls.__dict__ and any(isinstance(m, _Checked) for m in getattr(tp, "__metadata__", ())):
                setattr(cls, k, Field(default_factory=dict))
        cls = _pydantic_dataclass(frozen=True, config=ConfigDict(extra="forbid", allow_inf_nan=False, **config))(cls)
        cls._path, cls._error = path, error
        init = cls.__init__

        @functools.wraps(init)
        def __init__(self, *args, **kwargs):
            try:
                init(self, *args, **kwargs)
            except ValidationError as e:
                raise error(format_problems(problems(e, cls, path))) from None
        cls.__init__ = __init__
        return cls
    return wrap


class _Checked:
    """``Annotated[dict, _Checked(cls)]``: a table validated (and described in the schema) as
    ``cls`` but kept as the dict written, so callers still see which keys were set."""

    def __init__(self, cls):
        self.cls = cls

    def __get_pydantic_core_schema__(self, source, handler):
        def keep(value, validate):
            validate(value)
            return dict(value)
        return core_schema.no_info_wrap_validator_function(keep, handler.generate_schema(self.cls))


def Table(cls):
    """Type of a field holding ``cls``'s keys as a plain dict, checked as ``cls``."""
    return Annotated[dict, _Checked(cls)]


def _relative(path: str, info: ValidationInfo) -> str:
    base = (info.context or {}).get("base_dir")
    return path if base is None or not path or os.path.isabs(path) else str(pathlib.Path(base) / path)


_RELATIVE = AfterValidator(_relative)
RelPath = Annotated[str, _RELATIVE]
"""A path string, relative to ``context["base_dir"]`` (the config file's folder) unless absolute;
written out absolute (a default stays relative to the working folder, as it is used)."""


# --- validation and messages ---------------------------------------------------------------------------

@functools.lru_cache(maxsize=None)
def _adapter(cls) -> TypeAdapter:
    return TypeAdapter(cls)


def validate(cls, data: Any, path: str = "", *, context: Optional[dict] = None):
    """``data`` (a parsed document) as ``cls``; problems raise the section's error class."""
    try:
        return _adapter(cls).validate_python(data, context=context)
    except ValidationError as e:
        raise cls._error(format_problems(problems(e, cls, path))) from None


def _keypath(path: str, loc: Sequence) -> str:
    out = path
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def _inner(tp, metadata=(), index=None):
    """The section class or element type behind an annotation."""
    for m in metadata:
        if isinstance(m, _Checked):
            return m.cls
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is Annotated:
        return _inner(args[0], args[1:], index)
    if origin is typing.Union:
        return _inner(next(a for a in args if a is not type(None)), metadata, index)
    return args[0] if origin is tuple and index is not None else tp


def _walk(cls, loc: Sequence):
    """(type, FieldInfo or None) at ``loc`` below ``cls``."""
    tp, info = cls, None
    for part in loc:
        fields = getattr(tp, "__pydantic_fields__", {})
        if isinstance(part, str) and part in fields:
            info = fields[part]
            tp = _inner(info.annotation, info.metadata)
        elif isinstance(part, int):
            tp, info = _inner(tp, (), part), None
        else:
            return None, None
    return tp, info


def _bounds(constraints) -> str:
    lo = hi = None
    for c in constraints:
        if isinstance(c, (at.Ge, at.Gt)):
            lo = ("[", c.ge) if isinstance(c, at.Ge) else ("(", c.gt)
        elif isinstance(c, (at.Le, at.Lt)):
            hi = ("]", c.le) if isinstance(c, at.Le) else (")", c.lt)
    if lo and hi:
        return f"in {lo[0]}{lo[1]}, {hi[1]}{hi[0]}"
    return f"{'>=' if lo[0] == '[' else '>'} {lo[1]}" if lo else f"{'<=' if hi[0] == ']' else '<'} {hi[1]}"


_KINDS = {"int_type": "an integer", "int_parsing": "an integer", "int_from_float": "an integer",
          "float_type": "a number", "float_parsing": "a number", "finite_number": "a finite number",
          "bool_type": "true or false", "bool_parsing": "true or false", "string_type": "a string",
          "tuple_type": "a list", "list_type": "a list", "dataclass_type": "a table",
          "dataclass_exact_type": "a table", "dict_type": "a table", "model_type": "a table"}
_BOUNDS = {"greater_than": at.Gt, "greater_than_equal": at.Ge, "less_than": at.Lt, "less_than_equal": at.Le}


def _expected(err: dict, info) -> str:
    kind, ctx = err["type"], err.get("ctx") or {}
    meta = info.metadata if info is not None else ()
    found = [m for m in meta if isinstance(m, (at.Ge, at.Gt, at.Le, at.Lt))]
    if kind in _KINDS:
        number = kind.startswith(("int", "float", "finite"))
        return f"{_KINDS[kind]} {_bounds(found)}" if number and found else _KINDS[kind]
    if kind in ("literal_error", "enum"):
        return ctx["expected"]
    if kind in _BOUNDS:
        integer = (_inner(info.annotation) if info is not None else type(err["input"])) is int
        return f"{'an integer' if integer else 'a number'} {_bounds(found or [_BOUNDS[kind](*ctx.values())])}"
    if kind in ("too_short", "too_long"):
        lo = next((m.min_length for m in meta if isinstance(m, at.MinLen)), ctx.get("min_length"))
        hi = next((m.max_length for m in meta if isinstance(m, at.MaxLen)), ctx.get("max_length"))
        return (f"a list of {lo} items" if lo == hi else f"a list of at least {lo} items" if hi is None
                else f"a list of {lo} to {hi} items" if lo else f"a list of at most {hi} items")
    return err["msg"][0].lower() + err["msg"][1:]


def problems(e: ValidationError, cls, path: str = "") -> list[tuple[str, str]]:
    """``(key path, text)`` of each error of ``e`` (pydantic's locations and types translated)."""
    out, errors = [], e.errors()
    for err in errors:
        loc, exc = tuple(err["loc"]), (err.get("ctx") or {}).get("error")
        if err["type"] in ("too_short", "too_long") and any(tuple(o["loc"])[:len(loc)] == loc != tuple(o["loc"])
                                                            for o in errors):
            continue            # pydantic counts only the valid items: the item's own error says it
        if isinstance(exc, Invalid):
            loc, text = loc + tuple(exc.key.split(".") if exc.key else ()), exc.text
        elif err["type"] in ("unexpected_keyword_argument", "extra_forbidden"):
            table, _ = _walk(cls, loc[:-1])
            known = [n for n, f in getattr(table, "__pydantic_fields__", {}).items() if not f.exclude]
            known += getattr(table, "_extra_keys", ())
            close = difflib.get_close_matches(str(loc[-1]), known, 1)
            text = f"unknown key; did you mean {close[0]!r}?" if close else f"unknown key (known: {', '.join(known)})"
        elif isinstance(exc, Exception):
            text = str(exc)
        else:
            info = _walk(cls, loc)[1] if loc and isinstance(loc[-1], str) else None
            note = f" ({info.description})" if info is not None and info.description else ""
            text = f"expected {_expected(err, info)}{note}, got {err['input']!r}"
        out.append((_keypath(path, loc), text))
    return out


def format_problems(found: list[tuple[str, str]], where=lambda key: "") -> str:
    """One line per problem: ``WHERE: key: text`` (``where(key)`` gives the file or ``--set ...``)."""
    return "\n".join(f"{where(k)}{k}: {t}" if k else f"{where(k)}{t}" for k, t in found)


# --- documents: TOML files, --set overrides --------------------------------------------------------------

def read_toml(path, error: type = ConfigError) -> dict:
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except OSError as e:
        raise error(f"{path}: cannot read ({e.strerror})") from None
    except tomllib.TOMLDecodeError as e:
        raise error(f"{path}: invalid TOML ({e})") from None


def parse_value(text: str) -> Any:
    """A --set value: TOML syntax when it parses (numbers, true/false, "strings", [lists]), else a bare string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def apply_override(doc: dict, assignment: str, error: type = ConfigError) -> str:
    """Apply ``a.b.c=value`` to a parsed document in place (in a ``[[a.b]]`` list: its first table);
    returns the key path."""
    key, sep, raw = assignment.partition("=")
    key = key.strip()
    parts = key.split(".")
    if not sep or not all(parts):
        raise error(f"--set {assignment!r}: expected section.key=value")
    node = doc
    for p in parts[:-1]:
        node = node.setdefault(p, {})
        if isinstance(node, list):
            node = node[0] if node else (node.append({}) or node[0])
        if not isinstance(node, dict):
            raise error(f"--set {assignment}: {p} is not a table")
    node[parts[-1]] = parse_value(raw.strip())
    return key


def load(cls, source=None, overrides: Sequence[str] = (), *, context: Optional[dict] = None,
         doc: Optional[dict] = None):
    """``cls`` from the TOML file ``source`` (or the parsed ``doc``; neither: defaults) with ``--set``
    overrides. The file is checked on its own first, so each problem names the file or the
    override at fault."""
    error = cls._error
    doc = doc if doc is not None else read_toml(source, error) if source is not None else {}

    def build(where):
        try:
            return _adapter(cls).validate_python(doc, context=context)
        except ValidationError as e:
            raise error(format_problems(problems(e, cls), where)) from None
    cfg = build(lambda key: f"{source}: " if source is not None else "")
    if not overrides:
        return cfg
    doc = copy.deepcopy(doc)
    keys = [apply_override(doc, o, error) for o in overrides]

    def culprit(key: str) -> str:
        key = re.sub(r"\[\d+\]", "", key)          # data.train[0].seeds was set as data.train.seeds
        hit = [o for o, k in zip(overrides, keys) if key == k or key.startswith(k + ".") or k.startswith(key + ".")]
        return f"--set {' '.join(hit or overrides)}: "
    return build(culprit)


# --- output: plain dicts, TOML, JSON schema ------------------------------------------------------------

def to_plain(obj: Any) -> Any:
    """Sections as dicts (fields marked ``exclude`` and None values left out), tuples as lists, enums as values."""
    if dataclasses.is_dataclass(obj):
        out = {}
        for name, info in obj.__pydantic_fields__.items():
            if (v := getattr(obj, name)) is not None and not info.exclude:
                out[name] = to_plain(_absolute(v) if _is_path(info) else v)
        return out
    if isinstance(obj, dict):
        return {k: to_plain(v) for k, v in obj.items() if v is not None}
    if isinstance(obj, (list, tuple)):
        return [to_plain(v) for v in obj]
    return obj.value if isinstance(obj, enum.Enum) else obj


def _is_path(info) -> bool:
    args = typing.get_args(info.annotation)
    return _RELATIVE in info.metadata or bool(args) and _RELATIVE in getattr(args[0], "__metadata__", ())


def _absolute(v):
    if isinstance(v, (tuple, list)):
        return [_absolute(p) for p in v]
    return v if not v or os.path.isabs(v) else os.path.join(os.getcwd(), v)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)                  # TOML reads Python's repr of ints and floats (1e-05, inf, nan)
    if isinstance(v, str):
        return json.dumps(v)            # a JSON string is a TOML basic string
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} as TOML")


def to_toml(d: dict, prefix: str = "") -> str:
    """A plain nested dict (keys are bare TOML keys) as TOML text: tables, ``[[arrays of tables]]``;
    ``tomllib`` reads it back equal."""
    tables = [(k, v) for k, v in d.items() if isinstance(v, dict) or v and isinstance(v, list)
              and all(isinstance(x, dict) for x in v)]
    out = "".join(f"{k} = {_toml_value(v)}\n" for k, v in d.items() if v is not None and (k, v) not in tables)
    for k, v in tables:
        name = f"{prefix}.{k}" if prefix else k
        for item in ([v] if isinstance(v, dict) else v):
            out += (f"\n[{name}]\n" if isinstance(v, dict) else f"\n[[{name}]]\n") + to_toml(item, name)
    return out.lstrip("\n")


def schema(cls) -> dict:
    """The JSON schema of ``cls`` (editors: taplo / Even Better TOML complete and check with it)."""
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", **_adapter(cls).json_schema()}
