"""ROS 2 type hashes (REP 2011, ``RIHS01_<sha256>``) computed from .msg definitions.

rmw_zenoh puts the hash of a message type into every data key and liveliness token, so a
publisher and a subscriber of the same topic meet only when their type descriptions agree.
The hash is SHA-256 over a JSON text of the type's description and of every type it refers
to (sorted by name): field names and type ids, array capacities and nested type names;
default values, constants and comments are not part of it. The JSON is written as
rosidl_generator_type_description writes it (separators ``", "`` and ``": "``).

Definitions are given in the concatenated form that MCAP schemas use
(:mod:`recordings.ros2_msgs`): the type's own text, then per dependency a line of ``=``,
``MSG: pkg/Type`` and that type's text.
"""
from __future__ import annotations

import hashlib
import json
import re

__all__ = ["type_hash", "parse_definitions", "TypeHashError"]

# type ids of type_description_interfaces/msg/FieldType
_PRIMITIVES = {"int8": 2, "uint8": 3, "int16": 4, "uint16": 5, "int32": 6, "uint32": 7, "int64": 8,
               "uint64": 9, "float32": 10, "float64": 11, "char": 3, "bool": 15, "byte": 16,
               "string": 17, "wstring": 18}
_NESTED = 1
_BOUNDED_STRING, _BOUNDED_WSTRING = 21, 22
_ARRAY, _BOUNDED_SEQUENCE, _SEQUENCE = 48, 96, 144
_FIELD = re.compile(r"^(?P<type>[A-Za-z_][\w/]*)(?P<bound><=\d+)?(?P<array>\[(?:<=)?\d*\])?\s+(?P<name>\w+)(?P<rest>.*)$")


class TypeHashError(ValueError):
    """A definition that cannot be hashed (names the type and the line)."""


def _full_name(name: str, package: str) -> str:
    """``Point`` (in package geometry_msgs) -> ``geometry_msgs/msg/Point``; ``pkg/Type`` and
    ``pkg/msg/Type`` -> ``pkg/msg/Type``."""
    if name == "Header":
        return "std_msgs/msg/Header"
    parts = name.split("/")
    if len(parts) == 1:
        return f"{package}/msg/{name}"
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return name


def _fields(type_name: str, text: str) -> list[dict]:
    package = type_name.split("/")[0]
    fields = []
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        m = _FIELD.match(line)
        if not m:
            raise TypeHashError(f"{type_name}: cannot read the field line {raw!r}")
        if m["rest"].lstrip().startswith("=") or "=" in m["name"]:
            continue                                   # a constant: not part of the description
        base, capacity, string_capacity, nested = m["type"], 0, 0, ""
        if base in _PRIMITIVES:
            tid = _PRIMITIVES[base]
            if m["bound"]:
                string_capacity = int(m["bound"][2:])
                tid = _BOUNDED_STRING if base == "string" else _BOUNDED_WSTRING
        else:
            tid, nested = _NESTED, _full_name(base, package)
        arr = m["array"]
        if arr:
            inner = arr[1:-1]
            if inner == "":
                tid += _SEQUENCE
            elif inner.startswith("<="):
                tid, capacity = tid + _BOUNDED_SEQUENCE, int(inner[2:])
            else:
                tid, capacity = tid + _ARRAY, int(inner)
        fields.append({"name": m["name"], "type": {"type_id": tid, "capacity": capacity,
                                                   "string_capacity": string_capacity,
                                                   "nested_type_name": nested}})
    if not fields:        # an empty message gets the one member IDL structures need
        fields.append({"name": "structure_needs_at_least_one_member",
                       "type": {"type_id": 3, "capacity": 0, "string_capacity": 0, "nested_type_name": ""}})
    return fields


def parse_definitions(type_name: str, definition: str) -> dict[str, list[dict]]:
    """``{full type name: fields}`` of a concatenated definition (the type first)."""
    type_name = _full_name(type_name, type_name.split("/")[0])
    blocks = re.split(r"^={10,}\s*$", definition, flags=re.M)
    out = {type_name: _fields(type_name, blocks[0])}
    for block in blocks[1:]:
        lines = block.strip("\n").split("\n", 1)
        head = lines[0].strip()
        if not head.startswith("MSG:"):
            raise TypeHashError(f"{type_name}: a dependency block must start with 'MSG: pkg/Type', not {head!r}")
        name = _full_name(head[4:].strip(), "")
        out[name] = _fields(name, lines[1] if len(lines) > 1 else "")
    return out


def type_hash(type_name: str, definition: str) -> str:
    """``RIHS01_<64 hex>`` of ``type_name`` (``pkg/msg/Type``) defined by ``definition``."""
    types = parse_definitions(type_name, definition)
    name = next(iter(types))
    refs, todo = {}, [name]
    while todo:                          # the types it refers to, directly or not
        for f in types[todo.pop()]:
            nested = f["type"]["nested_type_name"]
            if nested and nested not in refs:
                if nested not in types:
                    raise TypeHashError(f"{name}: the definition lacks {nested} (a 'MSG: ' block)")
                refs[nested] = types[nested]
                todo.append(nested)
    data = {"type_description": {"type_name": name, "fields": types[name]},
            "referenced_type_descriptions": [{"type_name": n, "fields": refs[n]} for n in sorted(refs)]}
    text = json.dumps(data, ensure_ascii=True, allow_nan=False, separators=(", ", ": "), sort_keys=False)
    return "RIHS01_" + hashlib.sha256(text.encode("utf-8")).hexdigest()
