"""The wire under broken or hostile peers: every message authenticated, the rest dropped and counted."""
import json
import threading
import time

import pytest

from pipeline.envelope import ATTACHMENT_SIZE, REPLAY_WINDOW, Envelope, merge_rejections, run_key
from pipeline.report import format_summary

KEY = run_key(b"s" * 32, "default")


def test_a_sealed_message_opens_once_and_only_on_its_key_with_its_run_key():
    a, b = Envelope(KEY, "a"), Envelope(KEY, "b")
    att = a.seal("csa6d/default/control", b'{"cmd": "abort"}')
    assert len(att) == ATTACHMENT_SIZE
    assert b.open("csa6d/default/control", b'{"cmd": "abort"}', att, 1 << 20)
    assert not b.open("csa6d/default/control", b'{"cmd": "abort"}', att, 1 << 20)        # replayed
    att2 = a.seal("csa6d/default/control", b'{"cmd": "stop"}')
    assert not b.open("csa6d/default/status/sink", b'{"cmd": "stop"}', att2, 1 << 20)    # moved to another key
    assert not b.open("csa6d/default/control", b'{"cmd": "abort"}', att2, 1 << 20)       # other payload
    other_run = Envelope(run_key(b"t" * 32, "default"))
    assert not other_run.open("csa6d/default/control", b'{"cmd": "stop"}', att2, 1 << 20)
    assert not b.open("csa6d/default/control", b'{"cmd": "stop"}', None, 1 << 20)        # unsigned
    assert not b.open("csa6d/default/control", b"x" * 100, a.seal("csa6d/default/control", b"x" * 100), 99)
    r = b.rejections.summary()
    assert r["by_key"] == {"csa6d/default/control": {"replayed": 1, "forged": 1, "unsigned": 1, "oversize": 1},
                           "csa6d/default/status/sink": {"forged": 1}}
    assert (r["dropped"], r["keys"]) == (5, 2)
    assert other_run.rejections.summary()["dropped"] == 1


def test_the_replay_window_takes_reordered_messages_and_drops_old_ones():
    a, b = Envelope(KEY), Envelope(KEY)
    msgs = [(a.seal("k", b"%d" % i), b"%d" % i) for i in range(REPLAY_WINDOW + 10)]
    assert b.open("k", msgs[5][1], msgs[5][0], 100)
    assert b.open("k", msgs[3][1], msgs[3][0], 100)           # arrived late: taken
    assert not b.open("k", msgs[3][1], msgs[3][0], 100)       # the same again: dropped
    assert b.open("k", msgs[-1][1], msgs[-1][0], 100)
    assert not b.open("k", msgs[4][1], msgs[4][0], 100)       # behind the window: dropped
    assert b.open("k", msgs[-2][1], msgs[-2][0], 100)
    assert b.rejections.summary()["by_key"] == {"k": {"replayed": 2}}


def test_the_run_key_without_a_secret_comes_from_the_run_id():
    assert run_key(None, "a") == run_key(None, "a") != run_key(None, "b")
    assert run_key(b"x", "a") != run_key(None, "a")


def test_a_guarded_callback_counts_what_its_handler_cannot_decode():
    class Z:
        def __init__(self, b):
            self.b = b

        def to_bytes(self):
            return self.b

    class Sample:
        def __init__(self, key, payload, att):
            self.key_expr, self.payload, self.attachment = key, Z(payload), Z(att) if att is not None else None
    a, b = Envelope(KEY), Envelope(KEY, "stage x")
    got = []
    cb = b.guard(lambda s, payload: got.append(json.loads(payload)["cmd"]))
    for payload in (b'{"cmd": "start"}', b"not json", b'{"no": 1}'):
        cb(Sample("csa6d/default/control", payload, a.seal("csa6d/default/control", payload)))
    cb(Sample("csa6d/default/control", b"garbage", None))
    assert got == ["start"]
    assert b.rejections.summary()["by_key"]["csa6d/default/control"] == {"malformed": 2, "unsigned": 1}
    merged = merge_rejections([b.rejections.summary(), {"by_key": {"x": {"forged": 2}}}])
    assert (merged["dropped"], merged["keys"]) == (5, 2)
    assert "foreign/malformed messages dropped: 5 on 2 keys" in format_summary({"rejected": merged})


# --- a foreign peer against a real run --------------------------------------------------------

def _foreign_peer(endpoint: str, stop: threading.Event, sent: list):
    """A Zenoh peer written here (raw puts, no code of the pipeline): garbage on every key of
    the run, an unsigned abort on its control key, and a catalogue queryable answering garbage."""
    import zenoh
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    z = zenoh.open(conf)
    while not stop.is_set():    # connected, or opened before the run's session listened: Zenoh's retries
        time.sleep(0.1)         # back off to seconds, by when a fast offline run has passed -- open again
        if any(True for _ in z.info.peers_zid()):
            break
        z.close()
        z = zenoh.open(conf)
    q = z.declare_queryable("csa6d/default/catalogue", lambda query: query.reply("csa6d/default/catalogue", b"C6DP\x01"))
    keys = ["frames", "masks", "estimates", "tracks", "feedback", "ack", "status/estimate", "status/sink", "taken/1",
            "control"]
    garbage = [b"", b"C6DPxx", b"not json", b'{"seq": 1e999}', b"\xff" * 3000, b'{"cmd": "abort"}',
               b'{"stage": "sink", "state": "done", "summary": {}}']
    try:
        while not stop.is_set():
            for k in keys:
                for g in garbage:
                    z.put(f"csa6d/default/{k}", g)
                    sent[0] += 1
                z.put(f"csa6d/default/{k}", g, attachment=b"\0" * ATTACHMENT_SIZE)    # a forged authenticator
                sent[0] += 1
            time.sleep(0.002)
    finally:
        q.undeclare()
        z.close()


@pytest.mark.slow
@pytest.mark.parametrize("live", [False, True], ids=["offline", "live"])
def test_a_foreign_peer_putting_garbage_and_an_abort_changes_nothing(tmp_path, live):
    from pipeline.config import load_config
    from pipeline.orchestrator import run_pipeline
    from pipeline.transport import free_tcp_endpoint
    from recordings.results import read_metadata
    from tests.helpers import write_synth_recording
    rec = write_synth_recording(tmp_path / "synth.mcap", 30, 3, 160, 120)
    endpoint = free_tcp_endpoint()
    cfg = load_config(overrides=["estimate.estimator=oracle", f'zenoh.listen=["{endpoint}"]'])
    stop, sent = threading.Event(), [0]
    peer = threading.Thread(target=_foreign_peer, args=(endpoint, stop, sent), daemon=True)
    started = threading.Timer(0.5, peer.start)     # once the run's session listens
    started.start()
    try:
        res = run_pipeline(rec, str(tmp_path / "out.mcap"), cfg, progress=False, realtime=live, rate=0.5)
    finally:
        stop.set()
        started.cancel()
        peer.join(10)
    assert res.exit_code == 0, res.error
    assert sent[0] > 1000
    if not live:
        assert res.summary["frames"] == 30 and res.summary["complete"]
    else:       # live, at half the camera's rate: at least half the frames written under the flood (2 cores: 19-30)
        assert res.summary["frames"] >= 15
    rej = res.summary["rejected"]
    assert rej["dropped"] > 500 and rej["keys"] >= 8
    kinds = {kind for by in rej["by_key"].values() for kind in by}
    assert {"unsigned", "forged"} <= kinds
    assert "csa6d/default/control" in rej["by_key"]
    written = json.loads(read_metadata(tmp_path / "out.mcap", "csa6d.run")["summary_json"])
    assert written["rejected"]["dropped"] > 0
    assert f"foreign/malformed messages dropped: {rej['dropped']} on {rej['keys']} keys" in format_summary(res.summary)


def test_the_configured_secret_comes_from_the_environment_before_the_file(tmp_path, monkeypatch):
    from pipeline.envelope import configured_secret
    monkeypatch.delenv("CSA6D_RUN_SECRET", raising=False)
    assert configured_secret("") is None
    (tmp_path / "run.secret").write_text("  abc\n")
    assert configured_secret(str(tmp_path / "run.secret")) == b"abc"
    monkeypatch.setenv("CSA6D_RUN_SECRET", "from env")
    assert configured_secret(str(tmp_path / "run.secret")) == b"from env"
    monkeypatch.delenv("CSA6D_RUN_SECRET")
    (tmp_path / "empty").write_text("\n")
    with pytest.raises(ValueError, match=r"run.secret_file .*empty.*the file is empty"):
        configured_secret(str(tmp_path / "empty"))
    with pytest.raises(ValueError, match=r"run.secret_file .*missing"):
        configured_secret(str(tmp_path / "missing"))
