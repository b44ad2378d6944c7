"""One configuration mechanism for every room: typed sections validated at load.

A section is a :class:`Section` subclass: fields with types, defaults, ``Field(ge=..., gt=...)`` bounds and
one comment each with the unit (without a default, a section-typed field has that section's defaults, a
``Table`` field ``{}``); cross-field checks in ``__post_init__`` with :meth:`Section.check`::

    cfg = load(PipelineConfig, "config.toml", ["track.mode=estimate"])   # file, then --set
    FilterConfig.from_dict({"gate_chi2": 12.6})                          # a table on its own
    print(cfg.to_toml())                                                 # --print-config
    json.dumps(schema(PipelineConfig))                                   # csa6d config schema

Values are checked strictly (an integer key refuses 2.5, true and "2"; a number key takes an integer;
a list key a TOML array; a table a table); each problem is one line ``FILE: key.path: expected WHAT,
got VALUE`` or ``FILE: key.path: unknown key; did you mean 'KEY'?``, raised as the room's error class.
"""
from __future__ import annotations

import contextlib
import copy
import difflib
import functools
import json
import os
import pathlib
import re
import tomllib
import typing
from typing import Annotated, Any, Optional, Sequence

import annotated_types as at
from pydantic import AfterValidator, ConfigDict, Field, PlainSerializer, Strict, TypeAdapter, ValidationError
from pydantic.dataclasses import dataclass as _pydantic_dataclass
from pydantic_core import core_schema

__all__ = ["ConfigError", "Invalid", "Section", "Table", "RelPath", "load", "read_toml", "apply_override",
           "to_toml", "schema"]


class ConfigError(ValueError):
    """A configuration key or value is wrong; each line names the file (or ``--set``), the key path
    and what was expected. The rooms' own ConfigError classes derive from it."""


class Invalid(ValueError):
    """Raised by a section's cross-field check: ``key`` (dotted, relative to the section) and the text."""

    def __init__(self, key: str, text: str):
        super().__init__(f"{key}: {text}")
        self.key, self.text = key, text


class Section:
    """Base of every configuration section: ``class X(Section, path="key.path", error=RoomError)`` makes ``X``
    a frozen pydantic dataclass with strict scalars that refuses unknown keys; its errors are raised as
    ``error`` (``X._error``), naming the keys under ``path`` (``X._path``); further keywords are pydantic
    config. ``X._extra_keys``: keys a before-validator consumes (shown in "known" lists)."""

    def __init_subclass__(cls, path: str = "", error: type = ConfigError, **config):
        hints = typing.get_type_hints(cls, include_extras=True)
        cls.__annotations__ = {k: _strict(hints[k]) for k in cls.__dict__.get("__annotations__", {})}
        for k, tp in cls.__annotations__.items():     # without a default: a section's defaults, a Table's {}
            table = _table(getattr(tp, "__metadata__", ()))
            if k not in cls.__dict__ and (table or isinstance(tp, type) and issubclass(tp, Section)):
                setattr(cls, k, Field(default_factory=dict if table else tp))
        _pydantic_dataclass(cls, frozen=True, config=ConfigDict(extra="forbid", allow_inf_nan=False, **config))
        cls._path, cls._error, init = path, error, cls.__init__

        @functools.wraps(init)
        def __init__(self, *args, **kwargs):
            with _reported(cls, path):
                init(self, *args, **kwargs)
        cls.__init__ = __init__

    @classmethod
    def from_dict(cls, data: Optional[dict] = None, path: Optional[str] = None, *, context: Optional[dict] = None):
        """Build from a plain mapping (a TOML table); ``path`` prefixes the keys in messages."""
        return load(cls, doc={} if data is None else data, path=cls._path if path is None else path, context=context)

    def to_dict(self) -> dict:
        """Plain nested dict (lists, enum values, paths absolute; None and ``exclude`` fields left out)."""
        return self.__pydantic_serializer__.to_python(self, mode="json", exclude_none=True)

    def to_toml(self) -> str:
        """The section as TOML text (``--print-config``); loading it gives the section back."""
        return to_toml(self.to_dict())

    def check(self, key: str, ok: Any, expected: str = "", text: str = "") -> None:
        """Cross-field check: ``key`` is not ``expected`` (or: the problem is ``text``) unless ``ok``."""
        if not ok:
            raise Invalid(key, text or f"expected {expected}, got {getattr(self, key)!r}")


_STRICT = {t: Annotated[t, Strict()] for t in (int, float, bool, str)}


def _strict(tp):
    """``tp`` with its int, float, bool and str parts strict (lists still make tuples, tables sections)."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is Annotated:
        return Annotated[(_strict(args[0]), *tp.__metadata__)]
    if origin in (typing.Union, tuple) and args:
        return origin[tuple(a if a is Ellipsis else _strict(a) for a in args)]
    return _STRICT.get(tp, tp)


class _Checked(typing.NamedTuple):
    """``Annotated[dict, _Checked(cls)]``: a table validated (and described in the schema) as ``cls``
    but kept as the dict written, so callers still see which keys were set."""
    cls: type

    def __get_pydantic_core_schema__(self, source, handler):
        return core_schema.no_info_wrap_validator_function(lambda v, validate: (validate(v), dict(v))[1],
                                                           handler.generate_schema(self.cls),
                                                           serialization=core_schema.simple_ser_schema("dict"))


def Table(cls):
    """Type of a field holding ``cls``'s keys as a plain dict, checked as ``cls``."""
    return Annotated[dict, _Checked(cls)]


def _table(metadata) -> Optional[type]:
    return next((m.cls for m in metadata if isinstance(m, _Checked)), None)


def _relative(path: str, info) -> str:
    base = (info.context or {}).get("base_dir")
    return path if base is None or not path or os.path.isabs(path) else str(pathlib.Path(base) / path)


RelPath = Annotated[str, AfterValidator(_relative),
                    PlainSerializer(lambda p: p if not p or os.path.isabs(p) else os.path.join(os.getcwd(), p))]
"""A path string, relative to ``context["base_dir"]`` (the config file's folder) unless absolute;
written out absolute (a default stays relative to the working folder, as it is used)."""


# --- validation and messages ---------------------------------------------------------------------------

@contextlib.contextmanager
def _reported(cls, path: str = "", where=lambda key: ""):
    """A ValidationError inside as ``cls``'s error, one line ``where(key)key: text`` per problem."""
    try:
        yield
    except ValidationError as e:
        raise cls._error("\n".join(f"{where(k)}{k}: {t}" if k else f"{where(k)}{t}"
                                   for k, t in _problems(e, cls, path))) from None


def _inner(tp, metadata=(), element=False):
    """The section class (or with ``element``, the element type) behind an annotation."""
    if table := _table(metadata):
        return table
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (Annotated, typing.Union):
        return _inner(next(a for a in args if a is not type(None)), args[1:] if origin is Annotated else metadata,
                      element)
    return args[0] if origin is tuple and element else tp


def _walk(cls, loc: Sequence):
    """(type, FieldInfo or None) at ``loc`` below ``cls``: a section class, a list's element type."""
    tp, info = cls, None
    for part in loc:
        if not isinstance(part, int) and part not in (fields := getattr(tp, "__pydantic_fields__", {})):
            return None, None
        info = None if isinstance(part, int) else fields[part]
        tp = _inner(tp, (), True) if info is None else _inner(info.annotation, info.metadata)
    return tp, info


_OPS = {"ge": ">=", "gt": ">", "le": "<=", "lt": "<"}
_KINDS = {"int": "an integer", "float": "a number", "finite": "a finite number", "bool": "true or false",
          "string": "a string", "tuple": "a list", "list": "a list", "dataclass": "a table", "dict": "a table"}
# ^ by the first word of pydantic's type errors: int_type, int_parsing, int_from_float, finite_number, dataclass_exact_type ...


def _expected(err: dict, info) -> str:
    kind, ctx, meta = err["type"], err.get("ctx") or {}, info.metadata if info is not None else ()
    if kind in ("literal_error", "enum"):
        return ctx["expected"]
    if kind in ("too_short", "too_long"):
        lo = next((m.min_length for m in meta if isinstance(m, at.MinLen)), ctx.get("min_length"))
        hi = next((m.max_length for m in meta if isinstance(m, at.MaxLen)), ctx.get("max_length"))
        return (f"a list of {lo} items" if lo == hi else f"a list of at least {lo} items" if hi is None
                else f"a list of {lo} to {hi} items" if lo else f"a list of at most {hi} items")
    what = _KINDS.get(kind.split("_")[0]) if kind.endswith(("_type", "_parsing", "_from_float", "_number")) else None
    if what is None and not kind.startswith(("greater_than", "less_than")):
        return err["msg"][0].lower() + err["msg"][1:]
    what = what or ("an integer" if (_inner(info.annotation) if info else type(err["input"])) is int else "a number")
    b = {k: v for m in meta for k in _OPS if (v := getattr(m, k, None)) is not None} or \
        {k: ctx[k] for k in _OPS if k in ctx}     # the field's bounds, else the error's (a list's items)
    if not b or what not in ("an integer", "a number", "a finite number"):
        return what
    lo, hi = (next((k for k in b if k[0] == c), None) for c in "gl")
    return f"{what} in {'[('[lo == 'gt']}{b[lo]}, {b[hi]}{'])'[hi == 'lt']}" if lo and hi else \
        f"{what} {_OPS[lo or hi]} {b[lo or hi]}"


def _problems(e: ValidationError, cls, path: str = ""):
    """``(key path, text)`` of each error of ``e`` (pydantic's locations and types translated)."""
    errors = e.errors()
    for err in errors:
        loc, exc = tuple(err["loc"]), (err.get("ctx") or {}).get("error")
        if err["type"] in ("too_short", "too_long") and any(tuple(o["loc"])[:len(loc)] == loc != tuple(o["loc"])
                                                            for o in errors):
            continue            # pydantic counts only the valid items: the item's own error says it
        if isinstance(exc, Invalid):
            loc, text = loc + tuple(exc.key.split(".")), exc.text
        elif err["type"] in ("unexpected_keyword_argument", "extra_forbidden"):
            table = _walk(cls, loc[:-1])[0]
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
        yield (path + "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in loc)).lstrip("."), text


# --- documents: TOML files, --set overrides --------------------------------------------------------------

def read_toml(path, error: type = ConfigError) -> dict:
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except OSError as e:
        raise error(f"{path}: cannot read ({e.strerror})") from None
    except tomllib.TOMLDecodeError as e:
        raise error(f"{path}: invalid TOML ({e})") from None


def apply_override(doc: dict, assignment: str, error: type = ConfigError) -> str:
    """Apply ``a.b.c=value`` to a parsed document in place (in a ``[[a.b]]`` list: its first table); the
    value is TOML when it parses (numbers, true/false, "strings", [lists]), else a bare string. Returns the key."""
    key, sep, raw = assignment.partition("=")
    parts = (key := key.strip()).split(".")
    if not sep or not all(parts):
        raise error(f"--set {assignment!r}: expected section.key=value")
    node = doc
    for p in parts[:-1]:
        if isinstance(node := node.setdefault(p, {}), list):
            node = node[0] if node else node.append({}) or node[0]
        if not isinstance(node, dict):
            raise error(f"--set {assignment}: {p} is not a table")
    try:
        node[parts[-1]] = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        node[parts[-1]] = raw.strip()
    return key


def load(cls, source=None, overrides: Sequence[str] = (), *, context: Optional[dict] = None,
         doc: Optional[dict] = None, path: str = ""):
    """``cls`` from the TOML file ``source`` (or the parsed ``doc``; neither: defaults) with ``--set`` overrides
    (``path``: the keys' prefix in messages); checked without them first, so each problem names its culprit."""
    doc = doc if doc is not None else read_toml(source, cls._error) if source is not None else {}
    with _reported(cls, path, lambda key: f"{source}: " if source is not None else ""):
        cfg = cls.__pydantic_validator__.validate_python(doc, context=context)
    if not overrides:
        return cfg
    doc = copy.deepcopy(doc)
    keys = [apply_override(doc, o, cls._error) for o in overrides]

    def culprit(key: str) -> str:
        key = re.sub(r"\[\d+\]", "", key)          # data.train[0].seeds was set as data.train.seeds
        hit = [o for o, k in zip(overrides, keys) if key == k or key.startswith(k + ".") or k.startswith(key + ".")]
        return f"--set {' '.join(hit or overrides)}: "
    with _reported(cls, path, culprit):
        return cls.__pydantic_validator__.validate_python(doc, context=context)


# --- output: TOML, JSON schema ---------------------------------------------------------------------------

def to_toml(d: dict, prefix: str = "") -> str:
    """A plain nested dict (keys are bare TOML keys) as TOML text: tables, ``[[arrays of tables]]``;
    ``tomllib`` reads it back equal (values are written as JSON, which is TOML for them)."""
    tables = {k: v for k, v in d.items() if isinstance(v, dict) or v and isinstance(v, list)
              and all(isinstance(x, dict) for x in v)}
    out = "".join(f"{k} = {json.dumps(v)}\n" for k, v in d.items() if v is not None and k not in tables)
    for k, v in tables.items():
        name = f"{prefix}.{k}" if prefix else k
        for item in ([v] if isinstance(v, dict) else v):
            out += (f"\n[{name}]\n" if isinstance(v, dict) else f"\n[[{name}]]\n") + to_toml(item, name)
    return out.lstrip("\n")


def schema(cls) -> dict:
    """The JSON schema of ``cls`` (editors: taplo / Even Better TOML complete and check with it)."""
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", **TypeAdapter(cls).json_schema()}
