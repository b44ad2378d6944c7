"""End-to-end: every stage in its own process over a real Zenoh session."""
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from pipeline.config import load_config
from pipeline.inprocess import run_inprocess
from pipeline.orchestrator import Faults, run_pipeline, start_stage_server
from pipeline.report import format_summary
from recordings.reader import open_recording
from recordings.results import read_detections, read_metadata
from tests.helpers import THIRD_PARTY, default_sigint, write_synth_recording

pytestmark = pytest.mark.slow

ORACLE = ["estimate.estimator=oracle", "estimate.oracle.outlier_rate=0.1"]


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    return write_synth_recording(tmp_path_factory.mktemp("rec") / "synth.mcap", 16, 5, 160, 120)


def same_results(a, b):
    for topic in ("/csa6d/estimates", "/csa6d/tracks"):
        ra, rb = read_detections(a, topic), read_detections(b, topic)
        assert [s for s, _ in ra] == [s for s, _ in rb]
        for (_, da), (_, db) in zip(ra, rb):
            assert [(d.name, d.id) for d in da] == [(d.name, d.id) for d in db]
            for x, y in zip(da, db):
                np.testing.assert_array_equal(x.T_cam_obj, y.T_cam_obj)
                np.testing.assert_array_equal(x.covariance, y.covariance)


def test_offline_run_equals_sequential_in_process_run(recording, tmp_path):
    cfg = load_config(overrides=ORACLE + ["source.max_in_flight=2"])
    res = run_pipeline(recording, str(tmp_path / "z.mcap"), cfg, progress=False)
    assert res.exit_code == 0, res.error
    assert res.summary["frames"] == 16 and res.summary["duplicates"] == 0
    assert 0 < res.summary["start_s"] < res.summary["wall_s"] - res.summary["stream_s"]    # until every stage was ready
    assert f"{res.summary['start_s']:.1f} s until every stage was ready" in format_summary(res.summary)
    run_inprocess(recording, str(tmp_path / "p.mcap"), cfg)
    same_results(str(tmp_path / "z.mcap"), str(tmp_path / "p.mcap"))
    stamps = [s for s, _ in read_detections(tmp_path / "z.mcap", "/csa6d/estimates")]
    assert stamps == [f.stamp_ns for f in open_recording(recording).frames()]
    assert "oracle" in read_metadata(tmp_path / "z.mcap", "csa6d.estimator")["warning"].lower()
    assert read_metadata(tmp_path / "z.mcap", "csa6d.run") is not None
    assert open_recording(recording).catalogue.names == \
        __import__("recordings.info", fromlist=["x"]).inspect(tmp_path / "z.mcap").catalogue.names


def test_spawned_stages_write_what_stages_from_the_forkserver_write(recording, tmp_path):
    outs = {}
    for method in ("forkserver", "spawn"):
        cfg = load_config(overrides=ORACLE + [f'run.start_method="{method}"'])
        res = run_pipeline(recording, str(tmp_path / f"{method}.mcap"), cfg, progress=False)
        assert res.exit_code == 0, (method, res.error)
        outs[method] = str(tmp_path / f"{method}.mcap")
    same_results(outs["forkserver"], outs["spawn"])


def test_a_stage_from_the_forkserver_has_the_environment_of_its_run(recording, tmp_path, monkeypatch):
    """The forkserver keeps the environment it started with; each stage gets the run's: here a
    ROS_DOMAIN_ID set after the server started, out of range, which the sink refuses."""
    start_stage_server(load_config())
    monkeypatch.setenv("ROS_DOMAIN_ID", "999")
    cfg = load_config(overrides=ORACLE + ["ros2.publish=true"])
    res = run_pipeline(recording, str(tmp_path / "e.mcap"), cfg, progress=False)
    assert res.exit_code == 1 and res.failed_stage == "sink" and "ROS_DOMAIN_ID='999'" in res.error, res.error


def test_a_free_port_taken_before_zenoh_binds_it_is_chosen_again(monkeypatch):
    """The race behind a flaky CI run: a port probed free is taken by another process before
    the session binds it; the session must choose another one instead of failing."""
    import socket
    from pipeline import transport
    taken = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    taken.bind(("127.0.0.1", 0))
    taken.listen()
    busy = f"tcp/127.0.0.1:{taken.getsockname()[1]}"
    real, offered = transport.free_tcp_endpoint, []

    def first_busy(host="127.0.0.1"):
        offered.append(busy if not offered else real(host))
        return offered[-1]
    monkeypatch.setattr(transport, "free_tcp_endpoint", first_busy)
    cfg = load_config(overrides=ORACLE)
    try:
        session, endpoint = transport.open_session_on_free_port(cfg.zenoh)
        session.close()
    finally:
        taken.close()
    assert len(offered) == 2 and endpoint == offered[1] != busy
    with pytest.raises(transport.PipelineError, match="in use"):        # a port given by the user: no retry
        taken = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        try:
            transport.open_session(cfg.zenoh, listen=[f"tcp/127.0.0.1:{taken.getsockname()[1]}"], connect=[])
        finally:
            taken.close()


def test_run_through_a_router(recording, tmp_path):
    from pipeline.transport import free_tcp_endpoint, open_session
    ep = free_tcp_endpoint()
    cfg = load_config(overrides=ORACLE)
    router = open_session(cfg.zenoh, listen=[ep], connect=[], mode="router")
    try:
        cfg = load_config(overrides=ORACLE + [f'zenoh.connect=["{ep}"]', "zenoh.mode=client"])
        res = run_pipeline(recording, str(tmp_path / "r.mcap"), cfg, progress=False)
    finally:
        router.close()
    assert res.exit_code == 0, res.error
    assert res.summary["frames"] == 16
    run_inprocess(recording, str(tmp_path / "p.mcap"), cfg)
    same_results(str(tmp_path / "r.mcap"), str(tmp_path / "p.mcap"))


def test_killed_stage_stops_the_run_and_output_stays_readable(recording, tmp_path):
    cfg = load_config(overrides=ORACLE + ["source.max_in_flight=1"])
    out = tmp_path / "k.mcap"
    res = run_pipeline(recording, str(out), cfg, progress=False, faults=Faults(kill_after=("estimate", 4)))
    assert res.exit_code == 1
    assert res.failed_stage == "estimate" and "killed by signal 9" in res.error
    est = read_detections(out, "/csa6d/estimates")
    assert 4 <= len(est) < 16
    assert res.summary["frames"] == len(est)
    stamps = [f.stamp_ns for f in open_recording(recording).frames()]
    assert [s for s, _ in est] == stamps[: len(est)]   # a prefix, in order, each once


@pytest.mark.parametrize("how", ["ctrl-c", "sigterm"])
def test_ctrl_c_finalises_output(recording, tmp_path, how):
    """SIGINT to the whole process group once poses flow (seen live over Zenoh), or SIGTERM to
    the run's process alone (a service manager, ``kill``): the stages stop, the output is
    finalised, and no process of the run is left."""
    import queue
    from pipeline.transport import free_tcp_endpoint, open_session
    out = tmp_path / "c.mcap"
    ep = free_tcp_endpoint()
    cmd = [sys.executable, "-m", "pipeline", "run", recording, "-o", str(out), "--no-progress", "--realtime", "0.25",
           "--set", f'zenoh.listen=["{ep}"]', *sum((["--set", s] for s in ORACLE), [])]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                         preexec_fn=default_sigint)
    poses: "queue.Queue[bytes]" = queue.Queue()
    session = None
    try:
        deadline = time.monotonic() + 90
        while session is None and time.monotonic() < deadline:
            try:
                session = open_session(load_config().zenoh, listen=[], connect=[ep])
            except Exception:
                time.sleep(0.5)
        sub = session.declare_subscriber("csa6d/default/poses/**", lambda s: poses.put(s.payload.to_bytes()))
        poses.get(timeout=90)          # tracks are flowing
        time.sleep(0.3)
        if how == "ctrl-c":
            os.killpg(p.pid, signal.SIGINT)   # like Ctrl-C in a terminal: the whole process group
        else:
            p.terminate()
        stdout, stderr = p.communicate(timeout=60)
        sub.undeclare()
        deadline = time.monotonic() + 10
        while _group_alive(p.pid) and time.monotonic() < deadline:
            time.sleep(0.2)
        left = _group_alive(p.pid)
    finally:
        if p.poll() is None or _group_alive(p.pid):
            os.killpg(p.pid, signal.SIGKILL)
        if session is not None:
            session.close()
    assert p.returncode == (130 if how == "ctrl-c" else 143), stderr
    assert ("interrupted" if how == "ctrl-c" else "terminated (SIGTERM)") in stderr and "finalised" in stderr
    assert not left, "processes of the run outlived it"
    est = read_detections(out, "/csa6d/estimates")   # finalised: the indexed reader can read it
    assert 0 < len(est) < 16


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
        return True
    except ProcessLookupError:
        return False


def test_live_mode_counts_drops_and_latency(recording, tmp_path):
    cfg = load_config(overrides=ORACLE)
    res = run_pipeline(recording, str(tmp_path / "l.mcap"), cfg, realtime=True, rate=4.0, progress=False)
    assert res.exit_code == 0, res.error
    s = res.summary
    assert s["mode"] == "live" and set(s["drops"]) == {"segment", "estimate", "track"}
    assert s["frames"] + sum(s["drops"].values()) + s["transport_drops"] == 16
    assert s["transport_drops"] <= 1
    assert s["latency"]["median_ms"] > 0
    assert s["late_ms"] == 100.0 and 0 <= s["frames_late"] <= s["frames"]
    assert f"late {s['frames_late']} (written over 100 ms after the source sent them)" in format_summary(s)
    res = run_pipeline(recording, str(tmp_path / "m.mcap"), load_config(overrides=ORACLE + ["sink.late_ms=0.001"]),
                       realtime=True, rate=4.0, progress=False)
    assert res.exit_code == 0 and res.summary["frames_late"] == res.summary["frames"] > 0      # every frame takes longer


@pytest.mark.parametrize("bad", ["no-rgbd", "truncated", "wrong-encoding"])
def test_bad_inputs_exit_with_a_clear_message(recording, tmp_path, bad):
    if bad == "no-rgbd":
        path = str(sorted(THIRD_PARTY.glob("*.mcap"))[0])
        expect, code = "no RGB-D stream", 2
    elif bad == "truncated":
        data = open(recording, "rb").read()
        path = str(tmp_path / "t.mcap")
        open(path, "wb").write(data[: len(data) * 2 // 3])
        expect, code = None, 0
    else:
        from recordings import ros2_msgs as M, topics
        from recordings.writer import RecordingWriter
        rec = open_recording(recording)
        f = next(iter(rec.frames()))
        path = str(tmp_path / "w.mcap")
        with RecordingWriter(path, rec.catalogue) as w:
            w.write(topics.COLOR, M.IMAGE, M.image_msg(f.rgb[..., :2].copy(), "uyvy", f.stamp_ns, "c"), f.stamp_ns)
            w.write(topics.DEPTH, M.IMAGE, M.image_msg(f.depth, "32FC1", f.stamp_ns, "c"), f.stamp_ns)
            w.write(topics.CAMERA_INFO, M.CAMERA_INFO, M.camera_info_msg(f.K, f.width, f.height, f.stamp_ns, "c"), f.stamp_ns)
        expect, code = "topic /camera/color/image_raw: encoding 'uyvy' is not a supported colour encoding", 2
    out = tmp_path / "o.mcap"
    r = subprocess.run([sys.executable, "-m", "pipeline", "run", path, "-o", str(out), "--no-progress",
                        "--set", "estimate.estimator=oracle"], capture_output=True, text=True, timeout=120)
    assert r.returncode == code, r.stderr
    assert "Traceback" not in r.stderr
    if expect:
        assert expect in r.stderr and not out.exists()      # refused before any stage: no output
    else:
        est = read_detections(out, "/csa6d/estimates")
        assert 0 < len(est) < 16
        assert "truncated" in r.stderr


def test_restart_policy_keeps_the_run_lossless(recording, tmp_path):
    cfg = load_config(overrides=ORACLE + ["source.max_in_flight=2", "run.on_stage_failure=restart"])
    out = tmp_path / "r.mcap"
    res = run_pipeline(recording, str(out), cfg, progress=False, faults=Faults(kill_after=("estimate", 5)))
    assert res.exit_code == 0, res.error
    assert res.summary["frames"] == 16
    run_inprocess(recording, str(tmp_path / "p.mcap"), cfg)
    same_results(str(out), str(tmp_path / "p.mcap"))


@pytest.mark.parametrize("secret", [False, True], ids=["run-id-key", "shared-secret"])
def test_stages_started_by_hand_through_a_router(recording, tmp_path, secret):
    """`csa6d stage NAME --connect ROUTER` for each stage, as on several machines. With a shared
    secret (CSA6D_RUN_SECRET), a peer that knows only the run id cannot stop the run."""
    from pipeline.envelope import Envelope, run_key
    from pipeline.transport import free_tcp_endpoint, open_session
    ep = free_tcp_endpoint()
    router = open_session(load_config().zenoh, listen=[ep], connect=[], mode="router")
    out = tmp_path / "h.mcap"
    base = [sys.executable, "-m", "pipeline", "stage"]
    common = ["--connect", ep, "--run", "byhand", *sum((["--set", s] for s in ORACLE), [])]
    env = {**os.environ, "CSA6D_RUN_SECRET": "correct horse battery staple"} if secret else None
    procs = {}
    try:
        for name in ("sink", "track", "estimate", "segment"):
            extra = ["--output", str(out)] if name == "sink" else []
            procs[name] = subprocess.Popen(base + [name] + common + extra, stdout=subprocess.PIPE,
                                           stderr=subprocess.PIPE, text=True, env=env)
        if secret:       # signed with the key a stage without a secret would use: dropped by every stage
            forger = Envelope(run_key(None, "byhand"))
            for _ in range(20):
                forger.put(router, "csa6d/byhand/control", b'{"cmd": "abort"}')
                time.sleep(0.05)
        procs["source"] = subprocess.Popen(base + ["source", "--input", recording] + common,
                                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        if secret:       # and all through the stream, until the sink is done (a short stream ends in under 1 s)
            deadline = time.monotonic() + 120
            while procs["sink"].poll() is None and time.monotonic() < deadline:
                forger.put(router, "csa6d/byhand/control", b'{"cmd": "abort"}')
                time.sleep(0.05)
        for name, p in procs.items():
            p.wait(timeout=180)
            assert p.returncode == 0, (name, p.stderr.read())
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
        router.close()
    est = read_detections(out, "/csa6d/estimates")
    assert [s for s, _ in est] == [f.stamp_ns for f in open_recording(recording).frames()]
    if secret:
        assert procs["sink"].stderr.read().count("dropped a message on csa6d/byhand/control, forged") == 1


@pytest.mark.parametrize("twice", [False, True])
def test_ctrl_c_while_the_stages_start(recording, tmp_path, twice):
    """Ctrl-C before the stages are up: exit within 5 s (a second Ctrl-C at once), no stage
    process left, and either a finalised output or none (never a half file)."""
    out = tmp_path / "s.mcap"
    cmd = [sys.executable, "-m", "pipeline", "run", recording, "-o", str(out), "--no-progress",
           *sum((["--set", s] for s in ORACLE), [])]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                         preexec_fn=default_sigint)
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and p.poll() is None:     # the stage processes are being started
            ps = subprocess.run(["ps", "-o", "cmd=", "-g", str(p.pid)], capture_output=True, text=True).stdout
            if "multiprocessing" in ps:
                break
            time.sleep(0.02)
        time.sleep(0.2)
        assert p.poll() is None, "the run ended before the test could interrupt its start"
        t0 = time.monotonic()
        os.killpg(p.pid, signal.SIGINT)
        if twice:
            time.sleep(0.2)
            os.killpg(p.pid, signal.SIGINT)
        p.communicate(timeout=30)
        dt = time.monotonic() - t0
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    assert p.returncode in ((130, 1, -signal.SIGINT) if twice else (130, 1)) and dt < (2.0 if twice else 5.0), dt
    time.sleep(0.5)
    ps = subprocess.run(["ps", "-o", "stat=,cmd=", "-g", str(p.pid)], capture_output=True, text=True).stdout
    alive = [l for l in ps.splitlines() if l.strip() and not l.strip().startswith("Z")]
    assert not alive, ps                   # nothing of the group runs on (an unreaped zombie holds nothing)
    assert not (tmp_path / "s.mcap.part").exists()
    if out.exists():                       # finalised (the sink writes .part until then), with the run's record
        run = read_metadata(out, "csa6d.run")
        assert run is not None and "summary_json" in run, run
        if json.loads(run["summary_json"]).get("frames"):   # the sink was up in time: no frame yet, no channel
            read_detections(out, "/csa6d/estimates")


def test_a_restarted_track_stage_rebuilds_its_filters_from_a_replay(recording, tmp_path):
    """Killing the track stage under the restart policy (offline): the source sends the stream
    again from frame 0, the new track stage rebuilds its filters from it, and the output is the
    same as without the fault (no track ids start anew)."""
    # 4 credits: the kill (once 5 frames reached the sink) comes while the stream still flows
    cfg = load_config(overrides=ORACLE + ["run.on_stage_failure=restart", "source.max_in_flight=4"])
    out = tmp_path / "t.mcap"
    res = run_pipeline(recording, str(out), cfg, progress=False, faults=Faults(kill_after=("track", 5)))
    assert res.exit_code == 0, res.error
    assert res.summary["frames"] == 16
    s = json.loads(read_metadata(out, "csa6d.run")["summary_json"])
    assert s["track_resets_at"] == [] and s["duplicates"] >= 5        # frames it had, sent again
    run_inprocess(recording, str(tmp_path / "p.mcap"), cfg)
    same_results(str(out), str(tmp_path / "p.mcap"))


@pytest.mark.parametrize("where", ["estimate", "track"])
def test_a_frame_lost_on_the_way_is_asked_for_again(recording, tmp_path, where):
    """Offline: a frame lost between stages is noticed where later frames wait for it (the
    track stage's merge, the sink), asked for again after run.resend_after_s and the output is
    complete and the same as without the loss."""
    cfg = load_config(overrides=ORACLE + ["run.resend_after_s=0.5"])
    t = time.monotonic()
    res = run_pipeline(recording, str(tmp_path / "l.mcap"), cfg, progress=False, faults=Faults(drop_once=(where, 6)))
    assert res.exit_code == 0, res.error
    assert time.monotonic() - t < cfg.run.stall_timeout_s / 4        # no stall
    assert res.summary["frames"] == 16 and res.summary["complete"]
    assert res.summary["resend_requests"] >= 1
    run_inprocess(recording, str(tmp_path / "p.mcap"), cfg)
    same_results(str(tmp_path / "l.mcap"), str(tmp_path / "p.mcap"))
