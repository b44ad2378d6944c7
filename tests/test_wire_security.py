"""Zenoh's own security passed through: TLS and mutual TLS on the transport, user/password
authentication. Certificates are made here with the openssl command."""
import shutil
import subprocess

import pytest

from pipeline.config import load_config
from pipeline.errors import PipelineError
from pipeline.transport import free_tcp_endpoint, open_session

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None,
                                reason="needs the openssl command to make the test certificates")


def _openssl(*args, cwd):
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True)


def _ca(d, name):
    _openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes", "-keyout",
             f"{name}.key", "-out", f"{name}.pem", "-days", "2", "-subj", f"/CN={name}",
             "-addext", "basicConstraints=critical,CA:TRUE", "-addext", "keyUsage=critical,keyCertSign,cRLSign", cwd=d)


def _leaf(d, name, ca):
    _openssl("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes", "-keyout", f"{name}.key",
             "-out", f"{name}.csr", "-subj", f"/CN={name}", cwd=d)
    (d / f"{name}.ext").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\nbasicConstraints=CA:FALSE\n"
                                   "extendedKeyUsage=serverAuth,clientAuth\n")
    _openssl("x509", "-req", "-in", f"{name}.csr", "-CA", f"{ca}.pem", "-CAkey", f"{ca}.key", "-CAcreateserial",
             "-out", f"{name}.pem", "-days", "2", "-extfile", f"{name}.ext", cwd=d)


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    d = tmp_path_factory.mktemp("certs")
    _ca(d, "ca")
    _ca(d, "other-ca")
    _leaf(d, "router", "ca")
    _leaf(d, "stage", "ca")
    _leaf(d, "stranger", "other-ca")
    return d


def _tls(certs, who=None, mtls=True, ca="ca"):
    sets = [f"zenoh.tls.root_ca_certificate={certs / f'{ca}.pem'}", f"zenoh.tls.mtls={'true' if mtls else 'false'}"]
    if who:
        sets += [f"zenoh.tls.certificate={certs / f'{who}.pem'}", f"zenoh.tls.private_key={certs / f'{who}.key'}"]
    return sets


def _router(sets, port):
    return open_session(load_config(overrides=sets).zenoh, listen=[f"tls/localhost:{port}"], connect=[], mode="router")


def _client(sets, port):
    return open_session(load_config(overrides=sets + ["zenoh.mode=client"]).zenoh, listen=[],
                        connect=[f"tls/localhost:{port}"])


@pytest.mark.slow
def test_stages_over_mutual_tls_write_what_the_loopback_run_writes(certs, tmp_path):
    from pipeline.inprocess import run_inprocess
    from pipeline.orchestrator import run_pipeline
    from tests.helpers import write_synth_recording
    from tests.test_pipeline_e2e import ORACLE, same_results
    rec = write_synth_recording(tmp_path / "synth.mcap", 12, 7, 160, 120)
    port = free_tcp_endpoint().rsplit(":", 1)[1]
    router = _router(_tls(certs, "router"), port)
    try:
        cfg = load_config(overrides=ORACLE + _tls(certs, "stage") +
                          ["zenoh.mode=client", f'zenoh.connect=["tls/localhost:{port}"]'])
        res = run_pipeline(rec, str(tmp_path / "tls.mcap"), cfg, progress=False)
    finally:
        router.close()
    assert res.exit_code == 0, res.error
    assert res.summary["frames"] == 12
    run_inprocess(rec, str(tmp_path / "p.mcap"), load_config(overrides=ORACLE))
    same_results(str(tmp_path / "tls.mcap"), str(tmp_path / "p.mcap"))


def test_a_peer_without_a_valid_certificate_cannot_connect(certs):
    port = free_tcp_endpoint().rsplit(":", 1)[1]
    router = _router(_tls(certs, "router"), port)
    try:
        ok = _client(_tls(certs, "stage"), port)              # signed by the run's CA: admitted
        ok.close()
        with pytest.raises(PipelineError, match="cannot open a zenoh session"):
            _client([f"zenoh.tls.root_ca_certificate={certs / 'ca.pem'}"], port)          # no certificate
        with pytest.raises(PipelineError, match="cannot open a zenoh session"):
            _client([f"zenoh.tls.root_ca_certificate={certs / 'ca.pem'}", "zenoh.tls.mtls=true",
                     f"zenoh.tls.certificate={certs / 'stranger.pem'}",
                     f"zenoh.tls.private_key={certs / 'stranger.key'}"], port)            # another CA's
        with pytest.raises(PipelineError, match="cannot open a zenoh session"):
            open_session(load_config(overrides=["zenoh.mode=client"]).zenoh, listen=[],
                         connect=[f"tcp/localhost:{port}"])                               # plain TCP
    finally:
        router.close()


def test_user_and_password_are_checked_by_the_router(tmp_path, monkeypatch):
    (tmp_path / "users.txt").write_text("csa6d:s3cret\n")
    (tmp_path / "password").write_text("s3cret\n")
    ep = free_tcp_endpoint()
    router = open_session(load_config(overrides=[f"zenoh.auth.dictionary_file={tmp_path / 'users.txt'}"]).zenoh,
                          listen=[ep], connect=[], mode="router")

    def client(*sets):
        return open_session(load_config(overrides=["zenoh.mode=client", *sets]).zenoh, listen=[], connect=[ep])
    try:
        client("zenoh.auth.user=csa6d", f"zenoh.auth.password_file={tmp_path / 'password'}").close()
        monkeypatch.setenv("CSA6D_ZENOH_PASSWORD", "wrong")
        with pytest.raises(PipelineError, match="cannot open a zenoh session"):
            client("zenoh.auth.user=csa6d", f"zenoh.auth.password_file={tmp_path / 'password'}")
        monkeypatch.delenv("CSA6D_ZENOH_PASSWORD")
        with pytest.raises(PipelineError, match="cannot open a zenoh session"):
            client()                                                                      # no user at all
        with pytest.raises(PipelineError, match="needs a password"):
            client("zenoh.auth.user=csa6d")
    finally:
        router.close()


def test_the_documented_router_access_control_lets_a_viewer_read_poses_only(tmp_path, monkeypatch):
    """docs/zenoh-router-acl.json5 as docs/zenoh.md shows it: a viewer gets the live poses, not the
    frames, and what it puts on the control key reaches no stage."""
    import os
    import time
    acl = os.path.join(os.path.dirname(__file__), "..", "docs", "zenoh-router-acl.json5")
    (tmp_path / "users.txt").write_text("csa6d:s3cret\nviewer:look\n")
    ep = free_tcp_endpoint()
    router = open_session(load_config(overrides=[f"zenoh.config_file={acl}",
                                                 f"zenoh.auth.dictionary_file={tmp_path / 'users.txt'}"]).zenoh,
                          listen=[ep], connect=[], mode="router")
    sessions = [router]

    def client(user, password):
        monkeypatch.setenv("CSA6D_ZENOH_PASSWORD", password)
        s = open_session(load_config(overrides=["zenoh.mode=client", f"zenoh.auth.user={user}"]).zenoh, listen=[],
                         connect=[ep])
        sessions.append(s)
        return s
    try:
        stage, viewer = client("csa6d", "s3cret"), client("viewer", "look")
        got_viewer, got_stage = [], []
        viewer.declare_subscriber("csa6d/run/poses/**", lambda s: got_viewer.append(str(s.key_expr)))
        viewer.declare_subscriber("csa6d/run/frames", lambda s: got_viewer.append(str(s.key_expr)))
        stage.declare_subscriber("csa6d/run/control", lambda s: got_stage.append(str(s.key_expr)))
        time.sleep(0.5)
        for _ in range(3):
            stage.put("csa6d/run/poses/mug", b"{}")
            stage.put("csa6d/run/frames", b"frame")
            viewer.put("csa6d/run/control", b'{"cmd": "abort"}')
        time.sleep(0.5)
        assert got_viewer == ["csa6d/run/poses/mug"] * 3
        assert got_stage == []
    finally:
        for s in reversed(sessions):
            s.close()
