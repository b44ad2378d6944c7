"""A ROS 2 node on rmw_zenoh's graph without ROS: a Zenoh session, the node's liveliness
token, and publishers and subscriptions in rmw_zenoh's wire format (:mod:`.rmw`).

    node = Node(cfg.ros2)                                   # [ros2] of the pipeline config
    pub = node.publisher("/csa6d/tracks", DETECTION3D_ARRAY)
    pub.publish({"header": ..., "detections": [...]})       # a dict as mcap-ros2-support encodes it
    node.close()

Messages are CDR-encoded from their .msg definitions (:data:`recordings.ros2_msgs.MSGDEFS`,
mcap-ros2-support's serialiser); type hashes are computed from the same texts (:mod:`.typehash`).
A sample that does not fit -- no or a malformed attachment, a payload that does not decode -- is
counted by kind, logged once per topic and kind, and skipped.
"""
from __future__ import annotations

import logging
import threading
import time
from typing import Callable, Optional

from recordings.ros2_msgs import MSGDEFS

from ..config import Ros2Config
from ..errors import PipelineError
from . import rmw
from .typehash import type_hash

__all__ = ["Node", "Publisher", "Subscription", "open_ros_session", "definition_of"]

log = logging.getLogger(__name__)


def definition_of(ros_type: str) -> str:
    """The .msg definition (with dependencies) of a type this package speaks."""
    try:
        return MSGDEFS[ros_type]
    except KeyError:
        raise PipelineError(f"ROS 2 type {ros_type}: not one of {', '.join(sorted(MSGDEFS))}") from None


def open_ros_session(cfg: Ros2Config, base_dir: str = ""):
    """A Zenoh session configured as rmw_zenoh's peers are: peer mode, connected to the router
    (``ros2.connect``), multicast scouting off, listening on ``ros2.listen`` or a free loopback
    port. ``ros2.mode = "client"``: connected to the router only, which carries everything.
    Opened by :func:`pipeline.transport.open_session` (without the run's TLS and passwords:
    the ROS 2 graph is not the run's)."""
    import os

    from ..config import ZenohConfig
    from ..transport import open_session
    path = cfg.config_file
    if path and base_dir and not os.path.isabs(path):        # relative to the pipeline config's folder
        path = os.path.join(base_dir, path)
    zcfg = ZenohConfig(mode=cfg.mode, connect=tuple(cfg.connect), listen=tuple(cfg.listen), config_file=path)
    try:
        return open_session(zcfg, listen_free=cfg.mode == "peer" and not cfg.listen)
    except PipelineError as e:
        raise PipelineError(f"the ROS 2 session: {str(e).replace('zenoh.config_file', 'ros2.config_file')}") from None


def _undeclare(*handles) -> None:
    """Undeclare Zenoh entities at the end; one already gone (its session closed) is no error."""
    for h in handles:
        try:
            h.undeclare()
        except Exception:
            pass


class _Problems:
    """Counts of skipped samples per (topic, kind), each logged once."""

    def __init__(self):
        self.counts: dict[str, dict[str, int]] = {}
        self._lock = threading.Lock()

    def add(self, topic: str, kind: str, detail: str) -> None:
        with self._lock:
            per = self.counts.setdefault(topic, {})
            per[kind] = per.get(kind, 0) + 1
            first = per[kind] == 1
        if first:
            log.warning("ros2: %s: %s sample skipped (%s); further ones are counted", topic, kind, detail)


class Publisher:
    """A ROS 2 publisher: its token is declared while it lives; each sample carries rmw_zenoh's attachment."""

    def __init__(self, node: "Node", topic: str, ros_type: str, qos: rmw.QoS):
        import zenoh
        from mcap_ros2._dynamic import serialize_dynamic
        self.node, self.ros_type, self.qos = node, ros_type, qos
        self.topic = rmw.fully_qualified(topic, node.namespace)
        definition = definition_of(ros_type)
        self.type_hash = type_hash(ros_type, definition)
        self.key = rmw.topic_key(node.domain, self.topic, ros_type, self.type_hash)
        self.token = rmw.endpoint_token("MP", node.domain, node.zid, node.nid, node.next_id(), node.namespace,
                                        node.name, self.topic, ros_type, self.type_hash, qos)
        self.gid = rmw.gid_of(self.token)
        self._encode = serialize_dynamic(ros_type, definition)[ros_type]
        cc = zenoh.CongestionControl.BLOCK if qos.history == rmw.KEEP_ALL else zenoh.CongestionControl.DROP
        self._pub = node.session.declare_publisher(self.key, congestion_control=cc)
        self._token = node.session.liveliness().declare_token(self.token)
        self.sequence = 0

    def publish(self, message: dict) -> bytes:
        """CDR-encode ``message`` and put it; returns the payload."""
        data = self._encode(message)
        self.sequence += 1
        self._pub.put(data, attachment=rmw.attachment(self.sequence, time.time_ns(), self.gid))
        return data

    def close(self) -> None:
        _undeclare(self._token, self._pub)


class Subscription:
    """A ROS 2 subscription: ``callback(message, attachment)`` for each sample that decodes."""

    def __init__(self, node: "Node", topic: str, ros_type: str, qos: rmw.QoS, callback: Callable,
                 type_hash_: Optional[str] = None):
        from mcap_ros2._dynamic import generate_dynamic
        self.node, self.ros_type = node, ros_type
        self.topic = rmw.fully_qualified(topic, node.namespace)
        definition = definition_of(ros_type)
        self.type_hash = type_hash(ros_type, definition)
        if type_hash_ and type_hash_ != self.type_hash:
            raise PipelineError(f"ROS 2 topic {self.topic}: its publisher's type {ros_type} has hash {type_hash_}, "
                                f"this definition {self.type_hash}: a different version of the message")
        self.key = rmw.topic_key(node.domain, self.topic, ros_type, self.type_hash)
        self.token = rmw.endpoint_token("MS", node.domain, node.zid, node.nid, node.next_id(), node.namespace,
                                        node.name, self.topic, ros_type, self.type_hash, qos)
        self._decode = generate_dynamic(ros_type, definition)[ros_type]
        self._callback = callback
        self.received = 0
        self._sub = node.session.declare_subscriber(self.key, self._on_sample)
        self._token = node.session.liveliness().declare_token(self.token)

    def _on_sample(self, sample) -> None:
        problems = self.node.problems
        try:
            att = rmw.parse_attachment(None if sample.attachment is None else sample.attachment.to_bytes())
        except rmw.AttachmentError as e:
            problems.add(self.topic, "bad attachment", str(e))
            return
        data = sample.payload.to_bytes()
        if len(data) < 4 or data[:2] not in (b"\x00\x01", b"\x00\x00"):
            problems.add(self.topic, "not CDR", f"{len(data)} bytes starting {data[:4].hex()}")
            return
        try:
            msg = self._decode(data)
        except Exception as e:            # a truncated or foreign payload
            problems.add(self.topic, "undecodable", f"{type(e).__name__}: {e}")
            return
        self.received += 1
        try:
            self._callback(msg, att)
        except Exception as e:           # never raise into Zenoh's thread
            problems.add(self.topic, "unusable", f"{type(e).__name__}: {e}")

    def close(self) -> None:
        _undeclare(self._token, self._sub)


class Node:
    """A node named ``cfg.node`` (+ ``suffix``) in ``cfg.namespace`` on domain ``cfg.resolved_domain()``."""

    def __init__(self, cfg: Ros2Config, session=None, base_dir: str = "", suffix: str = ""):
        """``suffix``: appended to the node name (the camera source's node is ``csa6d_source``, so
        that the graph does not hold two nodes of one name)."""
        self.cfg = cfg
        self.domain = cfg.resolved_domain()
        self.name = cfg.node + suffix
        self.namespace = cfg.namespace if cfg.namespace.startswith("/") else "/" + cfg.namespace
        self._own_session = session is None
        self.session = session if session is not None else open_ros_session(cfg, base_dir)
        self.zid = str(self.session.info.zid())
        self.nid = 0
        self._ids = 0
        self.problems = _Problems()
        self.token = rmw.node_token(self.domain, self.zid, self.nid, self.namespace, self.name)
        self._token = self.session.liveliness().declare_token(self.token)
        self.endpoints_made: list = []

    def next_id(self) -> int:
        self._ids += 1
        return self._ids

    def publisher(self, topic: str, ros_type: str, qos: Optional[rmw.QoS] = None) -> Publisher:
        p = Publisher(self, topic, ros_type, qos or rmw.QoS(depth=self.cfg.depth))
        self.endpoints_made.append(p)
        return p

    def subscribe(self, topic: str, ros_type: str, callback: Callable, qos: Optional[rmw.QoS] = None,
                  type_hash_: Optional[str] = None) -> Subscription:
        s = Subscription(self, topic, ros_type, qos or rmw.SENSOR_DATA_QOS, callback, type_hash_)
        self.endpoints_made.append(s)
        return s

    def graph(self, timeout_s: float = 1.0) -> list[rmw.Endpoint]:
        """The publishers and subscriptions of the domain now (their liveliness tokens); tokens
        that are not of rmw_zenoh's format are logged once and left out."""
        out = []
        for reply in self.session.liveliness().get(f"{rmw.ADMIN_SPACE}/{self.domain}/**", timeout=timeout_s):
            try:
                key = str(reply.ok.key_expr)
            except Exception:
                continue
            try:
                ep = rmw.parse_token(key)
            except ValueError as e:
                self.problems.add("liveliness", "malformed token", str(e))
                continue
            if ep is not None and ep.zid != self.zid:
                out.append(ep)
        return out

    def close(self) -> None:
        for e in self.endpoints_made:
            e.close()
        _undeclare(self._token)
        if self._own_session:
            self.session.close()
