"""rmw_zenoh's wire format: data keys, liveliness tokens, QoS strings and sample attachments.

Followed: rmw_zenoh_cpp's ``docs/design.md`` and ``liveliness_utils.cpp`` / ``attachment_helpers.cpp``
of the releases with Zenoh 1.x -- Jazzy 0.2.x, Kilted 0.6.x and Rolling (the 33-byte
attachment and the QoS string with its defaults elided):

* data key: ``<domain>/<topic without its leading slash>/<pkg>::msg::dds_::<Type>_/<RIHS01 hash>``;
* liveliness tokens (every ``/`` of a name written ``%``)::

      @ros2_lv/<domain>/<zid>/<nid>/<nid>/NN/<enclave>/<namespace>/<node>
      @ros2_lv/<domain>/<zid>/<nid>/<id>/MP|MS/<enclave>/<namespace>/<node>/<topic>/<dds type>/<hash>/<qos>

* QoS: ``<reliability>:<durability>:<history>,<depth>:<deadline s>,<ns>:<lifespan s>,<ns>:<liveliness>,<lease s>,<ns>``
  with each value equal to rmw_zenoh's default (reliable, volatile, keep last 42, infinite
  durations, automatic) left empty;
* attachment of every sample: sequence number (int64 LE), source timestamp (int64 LE,
  nanoseconds since the UNIX epoch), GID length (one byte, 16) and the 16-byte GID -- the
  XXH3-128 of the publisher's token (low 64 bits first, each little-endian);
* payload: CDR with its 4-byte encapsulation header (``00 01 00 00``: little-endian).

Not followed: the buffer-aware transport of newer Rolling releases (``_buf_cpu`` keys).
"""
from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Optional

__all__ = ["ADMIN_SPACE", "QoS", "RELIABLE", "BEST_EFFORT", "VOLATILE", "TRANSIENT_LOCAL", "KEEP_LAST",
           "KEEP_ALL", "DEFAULT_QOS", "SENSOR_DATA_QOS", "Endpoint", "mangle", "demangle", "dds_type_name",
           "ros_type_name", "topic_key", "node_token", "endpoint_token", "parse_token", "qos_keyexpr",
           "parse_qos", "gid_of", "attachment", "parse_attachment", "Attachment", "AttachmentError",
           "ATTACHMENT_SIZE", "CDR_LE_HEADER", "fully_qualified"]

ADMIN_SPACE = "@ros2_lv"
RELIABLE, BEST_EFFORT = 1, 2            # rmw_qos_reliability_policy_e
TRANSIENT_LOCAL, VOLATILE = 1, 2        # rmw_qos_durability_policy_e
KEEP_LAST, KEEP_ALL = 1, 2              # rmw_qos_history_policy_e
AUTOMATIC = 1                           # rmw_qos_liveliness_policy_e
ATTACHMENT_SIZE = 33
CDR_LE_HEADER = b"\x00\x01\x00\x00"
_INFINITE = (9223372036, 854775807)     # RMW_DURATION_INFINITE as (sec, nsec)


@dataclass(frozen=True)
class QoS:
    """An endpoint's quality of service, as rmw_zenoh advertises it in its token."""
    reliability: int = RELIABLE
    durability: int = VOLATILE
    history: int = KEEP_LAST
    depth: int = 42
    deadline: tuple[int, int] = _INFINITE
    lifespan: tuple[int, int] = _INFINITE
    liveliness: int = AUTOMATIC
    lease: tuple[int, int] = _INFINITE

    @property
    def best_effort(self) -> bool:
        return self.reliability == BEST_EFFORT


DEFAULT_QOS = QoS()                     # rmw_zenoh's defaults (elided in tokens)
SENSOR_DATA_QOS = QoS(reliability=BEST_EFFORT, depth=5)     # rmw_qos_profile_sensor_data (camera drivers)


@dataclass(frozen=True)
class Endpoint:
    """A publisher or subscription seen through its liveliness token."""
    kind: str               # "MP" or "MS"
    domain: int
    zid: str
    node: str               # node name
    namespace: str          # "/" or "/ns"
    topic: str              # fully qualified: "/camera/color/image_raw"
    dds_type: str           # "sensor_msgs::msg::dds_::Image_"
    type_hash: str          # "RIHS01_..."
    qos: QoS
    token: str

    @property
    def ros_type(self) -> str:
        """``sensor_msgs/msg/Image``."""
        return ros_type_name(self.dds_type)


def mangle(name: str) -> str:
    """A name in a token: every ``/`` written ``%`` (an empty name is ``%``)."""
    return name.replace("/", "%") if name else "%"


def demangle(name: str) -> str:
    return name.replace("%", "/")


def dds_type_name(ros_type: str) -> str:
    """``vision_msgs/msg/Detection3DArray`` -> ``vision_msgs::msg::dds_::Detection3DArray_``."""
    pkg, kind, name = ros_type.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def ros_type_name(dds_type: str) -> str:
    """``sensor_msgs::msg::dds_::Image_`` -> ``sensor_msgs/msg/Image``."""
    parts = dds_type.split("::")
    if len(parts) != 4 or parts[2] != "dds_" or not parts[3].endswith("_"):
        raise ValueError(f"not a ROS 2 DDS type name: {dds_type!r}")
    return f"{parts[0]}/{parts[1]}/{parts[3][:-1]}"


def fully_qualified(topic: str, namespace: str = "/") -> str:
    """A topic name as ROS 2 resolves it: ``tracks`` in ``/csa6d`` -> ``/csa6d/tracks``."""
    if topic.startswith("/"):
        return topic
    ns = namespace.rstrip("/")
    return f"{ns}/{topic}" if ns else f"/{topic}"


def topic_key(domain: int, topic: str, ros_type: str, type_hash: str) -> str:
    """The data key of a topic (``topic`` fully qualified)."""
    return f"{int(domain)}/{topic.strip('/')}/{dds_type_name(ros_type)}/{type_hash}"


def qos_keyexpr(q: QoS) -> str:
    d = DEFAULT_QOS

    def v(x, dx):
        return "" if x == dx else str(x)

    return ":".join([v(q.reliability, d.reliability), v(q.durability, d.durability),
                     f"{v(q.history, d.history)},{v(q.depth, d.depth)}",
                     f"{v(q.deadline[0], d.deadline[0])},{v(q.deadline[1], d.deadline[1])}",
                     f"{v(q.lifespan[0], d.lifespan[0])},{v(q.lifespan[1], d.lifespan[1])}",
                     f"{v(q.liveliness, d.liveliness)},{v(q.lease[0], d.lease[0])},{v(q.lease[1], d.lease[1])}"])


def parse_qos(text: str) -> QoS:
    """The QoS of a token's last chunk; ValueError if it is not one."""
    parts = text.split(":")
    if len(parts) != 6:
        raise ValueError(f"QoS {text!r}: expected 6 ':'-separated parts")
    hist, dl, ls, lv = (p.split(",") for p in parts[2:])
    if len(hist) != 2 or len(dl) != 2 or len(ls) != 2 or len(lv) != 3:
        raise ValueError(f"QoS {text!r}: malformed history, deadline, lifespan or liveliness")
    d = DEFAULT_QOS

    def n(s, dflt):
        return dflt if s == "" else int(s)

    return QoS(reliability=n(parts[0], d.reliability), durability=n(parts[1], d.durability),
               history=n(hist[0], d.history), depth=n(hist[1], d.depth),
               deadline=(n(dl[0], d.deadline[0]), n(dl[1], d.deadline[1])),
               lifespan=(n(ls[0], d.lifespan[0]), n(ls[1], d.lifespan[1])),
               liveliness=n(lv[0], d.liveliness), lease=(n(lv[1], d.lease[0]), n(lv[2], d.lease[1])))


def node_token(domain: int, zid: str, nid: int, namespace: str, node: str, enclave: str = "/") -> str:
    return "/".join([ADMIN_SPACE, str(int(domain)), zid, str(nid), str(nid), "NN", mangle(enclave),
                     mangle(namespace), mangle(node)])


def endpoint_token(kind: str, domain: int, zid: str, nid: int, eid: int, namespace: str, node: str, topic: str,
                   ros_type: str, type_hash: str, qos: QoS, enclave: str = "/") -> str:
    """The token of a publisher (``kind`` "MP") or subscription ("MS") of a node."""
    if kind not in ("MP", "MS"):
        raise ValueError(f"endpoint kind {kind!r}: expected MP or MS")
    return "/".join([ADMIN_SPACE, str(int(domain)), zid, str(nid), str(eid), kind, mangle(enclave),
                     mangle(namespace), mangle(node), mangle(topic), dds_type_name(ros_type), type_hash,
                     qos_keyexpr(qos)])


def parse_token(key: str) -> Optional[Endpoint]:
    """The publisher or subscription a token announces; None for a node, service or client
    token; ValueError for a key that is not a token of this format."""
    parts = key.split("/")
    if not parts or parts[0] != ADMIN_SPACE:
        raise ValueError(f"{key!r}: not under {ADMIN_SPACE}")
    if len(parts) < 9 or any(p == "" for p in parts):
        raise ValueError(f"{key!r}: a token has at least 9 non-empty parts")
    kind = parts[5]
    if kind in ("NN", "SS", "SC"):
        return None
    if kind not in ("MP", "MS"):
        raise ValueError(f"{key!r}: unknown entity kind {kind!r}")
    if len(parts) != 13:
        raise ValueError(f"{key!r}: a {kind} token has 13 parts, not {len(parts)}")
    ns = demangle(parts[7])
    ros_type_name(parts[10])                           # ValueError when it is not a DDS type name
    if not parts[11].startswith("RIHS01_"):
        raise ValueError(f"{key!r}: type hash {parts[11]!r} is not RIHS01_...")
    return Endpoint(kind=kind, domain=int(parts[1]), zid=parts[2], node=demangle(parts[8]),
                    namespace=ns if ns.startswith("/") else "/" + ns, topic=demangle(parts[9]),
                    dds_type=parts[10], type_hash=parts[11], qos=parse_qos(parts[12]), token=key)


def gid_of(token: str) -> bytes:
    """The 16-byte GID rmw_zenoh gives an entity: XXH3-128 of its token, low half first."""
    import xxhash
    h = xxhash.xxh3_128_intdigest(token.encode())
    return struct.pack("<QQ", h & 0xFFFF_FFFF_FFFF_FFFF, h >> 64)


@dataclass(frozen=True)
class Attachment:
    sequence_number: int
    source_timestamp_ns: int
    gid: bytes


class AttachmentError(ValueError):
    pass


def attachment(seq: int, stamp_ns: int, gid: bytes) -> bytes:
    """The 33 bytes rmw_zenoh attaches to every sample."""
    if len(gid) != 16:
        raise ValueError("a GID has 16 bytes")
    return struct.pack("<qqB", int(seq), int(stamp_ns), 16) + bytes(gid)


def parse_attachment(data: Optional[bytes]) -> Attachment:
    if data is None:
        raise AttachmentError("no attachment")
    if len(data) != ATTACHMENT_SIZE:
        raise AttachmentError(f"attachment of {len(data)} bytes, expected {ATTACHMENT_SIZE}")
    seq, ts, n = struct.unpack_from("<qqB", data)
    if n != 16:
        raise AttachmentError(f"attachment GID length {n}, expected 16")
    return Attachment(seq, ts, bytes(data[17:33]))
