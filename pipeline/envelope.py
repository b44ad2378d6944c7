"""The authenticator on every message between the stages of a run, and what is dropped.

A run has a secret key (32 random bytes from the orchestrator, handed to the stage processes
it spawns, never sent on the wire; ``CSA6D_RUN_SECRET`` or ``run.secret_file`` for stages
started by hand, docs/zenoh.md). Every message a stage or the orchestrator puts carries a
Zenoh attachment of 36 bytes:

    offset  size  field
    0       4     magic b"C6A1"
    4       8     sender (uint64 little endian, random per process)
    12      8     counter (uint64 little endian, +1 per message the sender puts)
    20      16    tag: HMAC-SHA256(key, key expression || bytes 0-19 || payload), first 16 bytes

A received message is taken only if it is within its size bound, carries an attachment that
verifies, and its (sender, counter) was not seen before: a sliding window of
:data:`REPLAY_WINDOW` counters per sender (IPsec's scheme) drops a replayed old message and
tolerates reordering between keys. Everything else -- and an authentic message whose content
does not decode -- is dropped and counted per key and kind (:class:`Rejections`), logged once
per key and kind. Live poses (``poses/<object>``) are for anyone and carry no authenticator.

Without a configured secret a stage started by hand derives the key from the run id: garbage
and stray peers are still dropped, but a peer that knows the run id can forge messages.
"""
from __future__ import annotations

import hashlib
import hmac
import logging
import os
import secrets
import struct
import threading
from typing import Callable, Optional

__all__ = ["Envelope", "Rejections", "merge_rejections", "run_key", "new_secret", "configured_secret", "SECRET_ENV", "ATTACHMENT_SIZE",
           "SMALL_MESSAGE_BYTES", "REPLAY_WINDOW"]

log = logging.getLogger(__name__)

MAGIC = b"C6A1"
_HEAD = struct.Struct("<4sQQ")
ATTACHMENT_SIZE = _HEAD.size + 16
TAG_BYTES = 16
SECRET_ENV = "CSA6D_RUN_SECRET"
SMALL_MESSAGE_BYTES = 1 << 20       # control, status, credits, feedback: larger is dropped unread
REPLAY_WINDOW = 4096                # counters per sender remembered behind its newest
MAX_KEYS_COUNTED = 64               # distinct keys counted apart; further ones pooled as "other keys"


def new_secret() -> bytes:
    """A fresh run secret (32 random bytes)."""
    return secrets.token_bytes(32)


def configured_secret(secret_file: str = "") -> Optional[bytes]:
    """The secret from the ``CSA6D_RUN_SECRET`` environment variable (any text), else from
    ``secret_file`` (its bytes, surrounding whitespace stripped); None when neither is set.
    An empty file is refused with an error naming it."""
    env = os.environ.get(SECRET_ENV, "")
    if env:
        return env.encode()
    if not secret_file:
        return None
    try:
        with open(secret_file, "rb") as f:
            data = f.read().strip()
    except OSError as e:
        raise ValueError(f"run.secret_file {secret_file}: {e.strerror}") from None
    if not data:
        raise ValueError(f"run.secret_file {secret_file}: the file is empty; expected the run's secret")
    return data


def run_key(secret: Optional[bytes], run_id: str) -> bytes:
    """The HMAC key of a run: from its secret, or (no secret) from the run id alone."""
    return hashlib.sha256(b"csa6d run key\0" + run_id.encode() + b"\0" + (secret or b"")).digest()


class Rejections:
    """Messages dropped, per key expression and kind ("oversize", "unsigned", "forged",
    "replayed", "malformed"); each (key, kind) is logged once. Thread-safe (Zenoh callbacks)."""

    def __init__(self, owner: str):
        self.owner = owner
        self.counts: dict[str, dict[str, int]] = {}
        self.lock = threading.Lock()

    def count(self, key: str, kind: str, detail: str = "") -> None:
        with self.lock:
            if key not in self.counts and len(self.counts) >= MAX_KEYS_COUNTED:
                key = "other keys"
            by_kind = self.counts.setdefault(key, {})
            first = kind not in by_kind
            by_kind[kind] = by_kind.get(kind, 0) + 1
        if first:
            log.warning("%s: dropped a message on %s, %s%s (further ones of this kind on this key are only counted)",
                        self.owner, key, kind, f": {detail}" if detail else "")

    @property
    def total(self) -> int:
        with self.lock:
            return sum(sum(v.values()) for v in self.counts.values())

    def summary(self) -> dict:
        """{"dropped": N, "keys": K, "by_key": {key: {kind: n}}} (plain data for JSON)."""
        with self.lock:
            by_key = {k: dict(v) for k, v in self.counts.items()}
        return {"dropped": sum(sum(v.values()) for v in by_key.values()), "keys": len(by_key), "by_key": by_key}


def merge_rejections(parts: list[dict]) -> dict:
    """Several :meth:`Rejections.summary` (stages, orchestrator) as one, keys pooled."""
    by_key: dict[str, dict[str, int]] = {}
    for part in parts:
        for k, kinds in (part or {}).get("by_key", {}).items():
            d = by_key.setdefault(k, {})
            for kind, n in kinds.items():
                d[kind] = d.get(kind, 0) + int(n)
    return {"dropped": sum(sum(v.values()) for v in by_key.values()), "keys": len(by_key), "by_key": by_key}


class Envelope:
    """Seals what one process puts and opens what it receives, with one run's key."""

    def __init__(self, key: bytes, owner: str = ""):
        self.key = key
        self.sender = secrets.randbits(64)
        self.counter = 0
        self.lock = threading.Lock()
        self.windows: dict[int, list[int]] = {}     # sender -> [newest counter, bitmap of the window behind it]
        self.rejections = Rejections(owner or "csa6d")

    def _tag(self, key_expr: str, head: bytes, payload) -> bytes:
        m = hmac.new(self.key, key_expr.encode(), hashlib.sha256)
        m.update(head)
        m.update(payload)
        return m.digest()[:TAG_BYTES]

    def seal(self, key_expr: str, payload) -> bytes:
        """The attachment for ``payload`` put on ``key_expr``."""
        with self.lock:
            self.counter += 1
            n = self.counter
        head = _HEAD.pack(MAGIC, self.sender, n)
        return head + self._tag(key_expr, head, payload)

    def open(self, key_expr: str, payload, attachment, max_bytes: int) -> bool:
        """True if the message is to be taken; else it is counted as dropped."""
        if len(payload) > max_bytes:
            self.rejections.count(key_expr, "oversize", f"{len(payload)} bytes, at most {max_bytes} expected")
            return False
        if attachment is None or len(attachment) != ATTACHMENT_SIZE:
            self.rejections.count(key_expr, "unsigned", "no authenticator of this run")
            return False
        head = bytes(attachment[:_HEAD.size])
        magic, sender, n = _HEAD.unpack(head)
        if magic != MAGIC or not hmac.compare_digest(self._tag(key_expr, head, payload), bytes(attachment[_HEAD.size:])):
            self.rejections.count(key_expr, "forged", "its authenticator does not verify with this run's key")
            return False
        if not self._fresh(sender, n):
            self.rejections.count(key_expr, "replayed", f"message {n} of sender {sender:016x} was taken before")
            return False
        return True

    def _fresh(self, sender: int, n: int) -> bool:
        with self.lock:
            w = self.windows.get(sender)
            if w is None:
                self.windows[sender] = [n, 1]
                return True
            newest, bits = w
            if n > newest:
                shift = n - newest
                w[0], w[1] = n, ((bits << shift) | 1) & ((1 << REPLAY_WINDOW) - 1) if shift < REPLAY_WINDOW else 1
                return True
            back = newest - n
            if back >= REPLAY_WINDOW or bits >> back & 1:
                return False
            w[1] = bits | (1 << back)
            return True

    # --- Zenoh ---------------------------------------------------------------------------------
    def put(self, session_or_publisher, key_expr: str, payload: bytes, **kw) -> None:
        """``put`` with this envelope's attachment (a session: ``put(key, ...)``; a publisher:
        ``put(...)`` on its own key, given as ``key_expr``)."""
        att = self.seal(key_expr, payload)
        if hasattr(session_or_publisher, "declare_publisher"):
            session_or_publisher.put(key_expr, payload, attachment=att, **kw)
        else:
            session_or_publisher.put(payload, attachment=att, **kw)

    def sample_payload(self, sample, max_bytes: int = SMALL_MESSAGE_BYTES) -> Optional[bytes]:
        """The payload of an authentic, fresh sample (reply.ok of a query too), else None (counted)."""
        key = str(sample.key_expr)
        try:
            payload = sample.payload.to_bytes()
            att = sample.attachment
            att = att.to_bytes() if att is not None else None
        except Exception as e:             # noqa: BLE001 -- a sample that cannot be read is dropped
            self.rejections.count(key, "malformed", str(e))
            return None
        return payload if self.open(key, payload, att, max_bytes) else None

    def guard(self, handler: Callable[[object, bytes], None], max_bytes: int = SMALL_MESSAGE_BYTES):
        """A Zenoh callback that passes authentic samples to ``handler(sample, payload)``; a
        handler error on one (content that does not decode) is counted as malformed, not raised."""
        def on_sample(sample):
            payload = self.sample_payload(sample, max_bytes)
            if payload is None:
                return
            try:
                handler(sample, payload)
            except Exception as e:         # noqa: BLE001 -- one message never stops a stage
                self.rejections.count(str(sample.key_expr), "malformed", f"{type(e).__name__}: {e}")
        return on_sample
