"""The binary wire format of frames between stages (version 1). No pickle.

    offset  size  field
    0       4     magic b"C6DP"
    4       2     version (uint16 little endian) = 1
    6       2     flags (0)
    8       4     header length H (uint32 little endian)
    12      H     header: UTF-8 JSON object
    12+H    pad   zero bytes up to a multiple of 64
    ...           array data, each array starting at a multiple of 64 from the start

The header holds ``kind`` ("frame" or "eos"), ``seq`` (0-based frame number), ``stamp_ns``,
``frame_id``, ``meta`` (JSON: intrinsics, masks, estimates, tracks, timings, ground truth)
and ``arrays``: a list of {name, dtype (numpy str, e.g. "<f4"), shape, offset, nbytes}
with offsets relative to the start of the array data. Arrays decode as read-only views
of the payload (no copy). Any language can read it: strict JSON plus raw little-endian
arrays. The header is written and read with orjson (about 20x json's speed on the track
stage's 12 KB headers; this header work was a large part of a stage's per-frame time in
the oracle pipeline). Strict JSON has no NaN or infinity: a non-finite float in ``meta``
arrives as null (a float array built from it with ``np.asarray(..., float)`` gets NaN back).
"""
from __future__ import annotations

import struct
from dataclasses import dataclass, field

import numpy as np
import orjson

from .errors import WireFormatError

__all__ = ["Packet", "encode_packet", "decode_packet", "json_bytes", "WIRE_VERSION", "MAGIC"]

MAGIC = b"C6DP"
WIRE_VERSION = 1
_ALIGN = 64
_PREFIX = struct.Struct("<4sHHI")


@dataclass
class Packet:
    """One frame (or the end-of-stream marker) as it travels between stages."""
    kind: str
    seq: int
    stamp_ns: int = 0
    frame_id: str = ""
    meta: dict = field(default_factory=dict)
    arrays: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def is_eos(self) -> bool:
        return self.kind == "eos"


def _pad(n: int) -> int:
    return (-n) % _ALIGN


def _json_default(o):
    """What orjson does not write itself (numpy scalars it lacks); anything else is refused
    (orjson then raises its own TypeError naming the type)."""
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError


def json_bytes(obj) -> bytes:
    """``obj`` as strict JSON (UTF-8), numpy scalars and arrays as numbers and lists; the
    form of every JSON message the stages send per frame (feedback, live poses)."""
    return orjson.dumps(obj, default=_json_default, option=orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_NON_STR_KEYS)


def encode_packet(p: Packet) -> bytes:
    specs, arrays, off = [], [], 0
    for name, a in p.arrays.items():
        a = np.ascontiguousarray(a)
        if a.dtype.byteorder == ">" or (a.dtype.byteorder == "=" and not np.little_endian):
            a = a.astype(a.dtype.newbyteorder("<"))
        if a.dtype.hasobject:
            raise WireFormatError(f"array {name!r}: object arrays cannot be sent")
        specs.append({"name": name, "dtype": a.dtype.str, "shape": list(a.shape), "offset": off, "nbytes": a.nbytes})
        arrays.append(a)
        off += a.nbytes + _pad(a.nbytes)
    try:
        header = json_bytes({"kind": p.kind, "seq": int(p.seq), "stamp_ns": int(p.stamp_ns), "frame_id": p.frame_id,
                             "meta": p.meta, "arrays": specs})
    except TypeError as e:
        raise WireFormatError(f"packet {p.seq}: its meta cannot be sent as JSON: {e}") from None
    head = _PREFIX.pack(MAGIC, WIRE_VERSION, 0, len(header)) + header
    parts = [head, bytes(_pad(len(head)))]
    for a in arrays:                                 # one copy of each array: into the joined payload
        parts += [a.reshape(-1).view(np.uint8).data, bytes(_pad(a.nbytes))]
    return b"".join(parts)


def decode_packet(data: bytes | memoryview) -> Packet:
    if len(data) < _PREFIX.size:
        raise WireFormatError(f"payload of {len(data)} bytes is too short for a packet")
    magic, version, _, hlen = _PREFIX.unpack_from(data, 0)
    if magic != MAGIC:
        raise WireFormatError(f"bad magic {bytes(magic)!r}, expected {MAGIC!r}")
    if version != WIRE_VERSION:
        raise WireFormatError(f"wire format version {version}, this program reads version {WIRE_VERSION}")
    try:
        h = orjson.loads(bytes(data[_PREFIX.size:_PREFIX.size + hlen]))
    except orjson.JSONDecodeError as e:
        raise WireFormatError(f"packet header is not valid JSON: {e}") from None
    base = _PREFIX.size + hlen
    base += _pad(base)
    arrays = {}
    for s in h.get("arrays", []):
        start = base + int(s["offset"])
        if start + int(s["nbytes"]) > len(data):
            raise WireFormatError(f"array {s['name']!r} runs past the end of the payload")
        arrays[s["name"]] = np.frombuffer(data, dtype=np.dtype(s["dtype"]), count=int(np.prod(s["shape"], dtype=np.int64)),
                                          offset=start).reshape(s["shape"])
    return Packet(h["kind"], int(h["seq"]), int(h.get("stamp_ns", 0)), h.get("frame_id", ""), h.get("meta", {}), arrays)
