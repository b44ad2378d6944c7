"""Zenoh sessions and key expressions of a run.

Keys (``<run>`` is the run id):
    csa6d/<run>/frames          source  -> segment   (wire packets; frames/<k> for segment replica k when segment.replicas > 1)
    csa6d/<run>/masks           segment -> estimate  (masks/<k> for replica k of N when estimate.replicas > 1)
    csa6d/<run>/estimates       estimate -> track
    csa6d/<run>/tracks          track   -> sink
    csa6d/<run>/ack             sink    -> source    (JSON {"seq": n}: offline-mode credits)
    csa6d/<run>/control         orchestrator -> all  (JSON {"cmd": "start" | "abort" | "stop"})
    csa6d/<run>/status/<stage>  stage   -> orchestrator (JSON state, errors, summary)
    csa6d/<run>/alive/<stage>   liveliness tokens
    csa6d/<run>/catalogue       queryable on the source: the object catalogue (wire packet)
    csa6d/<run>/poses/<object>  live poses, JSON (see docs/zenoh.md)
"""
from __future__ import annotations

import json
import os
import socket
from typing import Iterable, Optional

from .config import ZenohConfig
from .errors import PipelineError

__all__ = ["Keys", "open_session", "open_session_on_free_port", "free_tcp_endpoint", "STAGES", "STAGE_INPUT", "STAGE_OUTPUT", "stage_names",
           "replica_name", "parse_replica", "stage_kind"]

STAGES = ("source", "segment", "estimate", "track", "sink")
STAGE_INPUT = {"segment": "frames", "estimate": "masks", "track": "estimates", "sink": "tracks"}
STAGE_OUTPUT = {"source": "frames", "segment": "masks", "estimate": "estimates", "track": "tracks"}


def replica_name(k: int, n: int, stage: str = "estimate") -> str:
    """Process name of replica k of n (1-based) of a stage: "segment" when n == 1, else "segment-k"."""
    return stage if n == 1 else f"{stage}-{k}"


def stage_names(replicas: int = 1, segment_replicas: int = 1) -> list[str]:
    """Every process of a run, in pipeline order (the estimate stage once per replica, the
    segment stage once per segment replica)."""
    n = {"estimate": replicas, "segment": segment_replicas}
    out = []
    for s in STAGES:
        out += [replica_name(k, n[s], s) for k in range(1, n[s] + 1)] if s in n else [s]
    return out


def stage_kind(name: str) -> str:
    """The stage a process name runs ("estimate-2" -> "estimate")."""
    return name.split("-", 1)[0]


def parse_replica(text: str) -> tuple[int, int]:
    """"K/N" (1 <= K <= N) -> (K, N), else PipelineError naming the expected form."""
    try:
        k, n = (int(v) for v in text.split("/"))
    except ValueError:
        raise PipelineError(f"--replica {text!r}: expected K/N, e.g. 1/2") from None
    if not 1 <= k <= n:
        raise PipelineError(f"--replica {text!r}: K must be within 1..N")
    return k, n


class Keys:
    def __init__(self, run_id: str):
        if not run_id or any(c in run_id for c in "/*$#? "):
            raise PipelineError(f"run id {run_id!r}: use letters, digits, '-' or '_'")
        self.run = run_id
        self.base = f"csa6d/{run_id}"

    def data(self, name: str) -> str:
        return f"{self.base}/{name}"

    def frames(self, k: int, n: int) -> str:
        """Input key of segment replica k of n (1-based): frames with seq % n == k - 1."""
        return self.data("frames") if n == 1 else f"{self.base}/frames/{k}"

    def masks(self, k: int, n: int) -> str:
        """Input key of estimate replica k of n (1-based): frames with seq % n == k - 1."""
        return self.data("masks") if n == 1 else f"{self.base}/masks/{k}"

    @property
    def ack(self) -> str:
        return f"{self.base}/ack"

    @property
    def control(self) -> str:
        return f"{self.base}/control"

    def status(self, stage: str = "*") -> str:
        return f"{self.base}/status/{stage}"

    def alive(self, stage: str = "*") -> str:
        return f"{self.base}/alive/{stage}"

    def taken(self, k="*") -> str:
        """Live, estimate replicas: the seq estimate replica k has started on (its track stage
        waits for it before passing later frames, at most track.live_reorder_s)."""
        return f"{self.base}/taken/{k}"

    @property
    def feedback(self) -> str:
        """Refine mode: the track stage's predicted poses for the next frame (JSON)."""
        return f"{self.base}/feedback"

    @property
    def catalogue(self) -> str:
        return f"{self.base}/catalogue"

    def poses(self, obj: str = "*") -> str:
        return f"{self.base}/poses/{obj}"


def free_tcp_endpoint(host: str = "127.0.0.1") -> str:
    """A loopback TCP endpoint on a port that is free now (zenoh reports no ephemeral port)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return f"tcp/{host}:{s.getsockname()[1]}"


FREE_PORT_TRIES = 8       # a free port taken by another process before zenoh binds it: choose again


def open_session(cfg: ZenohConfig, listen: Optional[Iterable[str]] = None, connect: Optional[Iterable[str]] = None,
                 mode: Optional[str] = None, listen_free: bool = False):
    """Open a zenoh session: the config file first, then mode, endpoints and scouting from ``cfg``.

    ``listen``/``connect`` override the config's endpoint lists when given. ``listen_free``
    (or no listen endpoint at all, in peer mode without a config file): listen on a free
    loopback port, chosen again when another process takes it first (see
    :func:`open_session_on_free_port` for the chosen endpoint).
    """
    listen = list(cfg.listen if listen is None else listen)
    if listen_free or (not listen and not cfg.config_file and (mode or cfg.mode) != "client"):
        return open_session_on_free_port(cfg, connect, mode)[0]
    return _open(cfg, listen, connect, mode)


def open_session_on_free_port(cfg: ZenohConfig, connect: Optional[Iterable[str]] = None,
                              mode: Optional[str] = None, host: str = "127.0.0.1"):
    """(session, endpoint): a session listening on a free TCP port of ``host``. The port is
    probed free and bound a moment later; if another process took it in between ("Address
    already in use"), another one is chosen, up to :data:`FREE_PORT_TRIES` times."""
    for attempt in range(FREE_PORT_TRIES):
        endpoint = free_tcp_endpoint(host)
        try:
            return _open(cfg, [endpoint], connect, mode), endpoint
        except PipelineError as e:
            if "in use" not in str(e).lower() or attempt == FREE_PORT_TRIES - 1:
                raise
    raise AssertionError("unreachable")


PASSWORD_ENV = "CSA6D_ZENOH_PASSWORD"


def security_settings(cfg: ZenohConfig) -> dict:
    """The Zenoh configuration keys of ``[zenoh.tls]`` and ``[zenoh.auth]`` (what is set only:
    a ``config_file``'s own settings stay where these keys are empty)."""
    out, tls, auth = {}, cfg.tls, cfg.auth
    path = os.path.abspath
    if tls.root_ca_certificate:
        out["transport/link/tls/root_ca_certificate"] = path(tls.root_ca_certificate)
    if tls.certificate:
        for side in ("listen", "connect"):
            out[f"transport/link/tls/{side}_certificate"] = path(tls.certificate)
            out[f"transport/link/tls/{side}_private_key"] = path(tls.private_key)
    if tls.mtls:
        out["transport/link/tls/enable_mtls"] = True
    if not tls.verify_name:
        out["transport/link/tls/verify_name_on_connect"] = False
    if auth.user:
        password = os.environ.get(PASSWORD_ENV)
        if password is None and auth.password_file:
            try:
                with open(auth.password_file) as f:
                    password = f.read().strip()
            except OSError as e:
                raise PipelineError(f"zenoh.auth.password_file {auth.password_file}: {e.strerror}") from None
        if not password:
            raise PipelineError(f"zenoh.auth.user = {auth.user!r} needs a password: {PASSWORD_ENV} or "
                                "zenoh.auth.password_file")
        out["transport/auth/usrpwd/user"] = auth.user
        out["transport/auth/usrpwd/password"] = password
    if auth.dictionary_file:
        out["transport/auth/usrpwd/dictionary_file"] = path(auth.dictionary_file)
    return out


def _open(cfg: ZenohConfig, listen: list, connect: Optional[Iterable[str]], mode: Optional[str]):
    import zenoh
    try:
        conf = zenoh.Config.from_file(cfg.config_file) if cfg.config_file else zenoh.Config()
    except Exception as e:  # zenoh raises ZError
        raise PipelineError(f"zenoh.config_file {cfg.config_file}: {e}") from None
    connect = list(cfg.connect if connect is None else connect)
    try:
        conf.insert_json5("mode", json.dumps(mode or cfg.mode))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(cfg.multicast_scouting)))
        if listen:
            conf.insert_json5("listen/endpoints", json.dumps(listen))
        if connect:
            conf.insert_json5("connect/endpoints", json.dumps(connect))
        conf.insert_json5("transport/shared_memory/enabled", json.dumps(bool(cfg.shared_memory)))
        for key, value in security_settings(cfg).items():
            conf.insert_json5(key, json.dumps(value))
        return zenoh.open(conf)
    except Exception as e:
        raise PipelineError(f"cannot open a zenoh session (mode {mode or cfg.mode}, listen {listen}, "
                            f"connect {connect}): {e}") from None
