"""The verification search on worker processes (estimate.verify_workers): the same output as
in the estimate process, and a pool whose workers die falls back to the estimate process."""
import logging
import os
import signal
import time

import numpy as np
import pytest

from pipeline.config import load_config
from pipeline.errors import ConfigError
from fitting.pool import VerifyPool, verify_workers
from tests.helpers import write_synth_recording


def test_verify_workers_config_and_auto():
    assert verify_workers(3) == 3 and verify_workers(1) == 1
    cores = len(os.sched_getaffinity(0))
    assert verify_workers(0) == (2 * cores if cores >= 2 else 1) and verify_workers(0, replicas=cores) == 1
    assert verify_workers(0, replicas=2 * cores) == 1
    with pytest.raises(ConfigError, match="estimate.verify_workers"):
        load_config(overrides=["estimate.verify_workers=-1"])


def test_a_replica_started_by_hand_counts_on_its_machine_s_cores():
    """Side by side (csa6d run) replicas share the cores; one started by hand on a machine of its
    own (csa6d stage estimate --replica K/N) gets the workers of a single estimate process."""
    from pipeline.stages.estimate import EstimateStage
    from recordings.synth import OBJECT_NAMES, procedural_catalogue
    cores = len(os.sched_getaffinity(0))
    cfg = load_config(overrides=["estimate.replicas=2", "track.mode=estimate", "estimate.verify.hold_margin=0"])
    for standalone, expected in ((False, verify_workers(0, 2)), (True, verify_workers(0, 1))):
        st = EstimateStage(cfg, procedural_catalogue(list(OBJECT_NAMES)), standalone=standalone)
        try:
            assert st.verify_pool.n == expected
        finally:
            st.close()
    assert cores < 2 or verify_workers(0, 1) == 2 * cores    # the two differ wherever there are cores to share
    assert cores < 4 or verify_workers(0, 2) == cores


def test_verify_workers_give_the_output_of_the_estimate_process(tmp_path):
    from pipeline.inprocess import run_inprocess
    from recordings.results import read_detections
    from tests.test_pipeline_e2e import same_results
    rec = write_synth_recording(tmp_path / "s.mcap", 3, 5, 160, 120)
    base = ["track.mode=estimate", "estimate.csa6d.hypotheses=2"]
    for w in (1, 2):
        s = run_inprocess(rec, str(tmp_path / f"w{w}.mcap"), load_config(overrides=base + [f"estimate.verify_workers={w}"]))
        assert s["frames"] == 3
    same_results(str(tmp_path / "w1.mcap"), str(tmp_path / "w2.mcap"))
    per_frame = [len(d) for _, d in read_detections(tmp_path / "w2.mcap", "/csa6d/estimates")]
    assert per_frame and max(per_frame) >= 2          # frames with several objects: searched side by side


def _jobs(n=3, seed=0):
    """Verification problems with a known answer: a box's depth rendered at a pose, the
    candidates the pose, a wrong turn of it and a far-off one."""
    from fitting.config import VerifyConfig
    rng = np.random.default_rng(seed)
    K = np.array([[200.0, 0, 80], [0, 200.0, 60], [0, 0, 1]])
    jobs, truth = [], []
    for k in range(n):
        g = np.stack(np.meshgrid(*[np.linspace(-h, h, 12) for h in (0.03, 0.02, 0.01)]), -1).reshape(-1, 3)
        pts = g[np.abs(g).max(1) >= 0.0099]                  # a box's surface-ish points
        T = np.eye(4)
        T[:3, 3] = [0.02 * k - 0.02, 0.0, 0.5 + 0.05 * rng.random()]
        p = pts @ T[:3, :3].T + T[:3, 3]
        u = np.rint(K[0, 0] * p[:, 0] / p[:, 2] + K[0, 2]).astype(int)
        v = np.rint(K[1, 1] * p[:, 1] / p[:, 2] + K[1, 2]).astype(int)
        depth = np.zeros((120, 160), np.float32)
        order = np.argsort(-p[:, 2])                          # nearest written last
        depth[v[order], u[order]] = p[order, 2]
        mask = depth > 0
        wrong = T.copy()
        wrong[:3, 3] += [0.0, 0.01, 0.0]
        jobs.append((([wrong, T], depth, K, mask, pts, VerifyConfig(enabled=True, axis_flips=False)), {}))
        truth.append(T)
    return jobs, truth


def test_a_pool_gives_the_search_of_the_process_and_survives_its_workers_dying(caplog):
    from fitting.verify import verify_pose
    jobs, truth = _jobs()
    inline = [verify_pose(*a, **k) for a, k in jobs]
    for r, T in zip(inline, truth):                      # the rendered pose, not the one 1 cm off
        assert r.index == 1 and np.abs(r.T_cam_obj - T).max() < 1e-3
    pool = VerifyPool(2)
    try:
        got = pool.search(jobs, sizes=[1, 3, 2])
        for a, b in zip(inline, got):
            np.testing.assert_array_equal(a.T_cam_obj, b.T_cam_obj)
            assert a.score == b.score and a.index == b.index
        for pid in list(pool._ex._processes):            # the workers die between frames
            os.kill(pid, signal.SIGKILL)
        time.sleep(0.5)
        with caplog.at_level(logging.WARNING, logger="fitting.pool"):
            again = pool.search(jobs)
        assert pool.broken and not pool.parallel and "worker processes failed" in caplog.text
        for a, b in zip(inline, again):
            np.testing.assert_array_equal(a.T_cam_obj, b.T_cam_obj)
    finally:
        pool.close()
    assert VerifyPool(1).search(jobs[:1])[0].score == inline[0].score     # no workers: in this process
    offload = VerifyPool(1, offload=True)               # live: one object's search in the one worker
    try:
        got = offload.search(jobs[:1])[0]
        assert offload._ex is not None and len(offload._ex._processes) == 1
        np.testing.assert_array_equal(got.T_cam_obj, inline[0].T_cam_obj)
        assert got.score == inline[0].score
    finally:
        offload.close()


def _pool_owner(conn):
    """A process that starts a pool with two workers, runs a search on them and sends their pids."""
    pool = VerifyPool(2)
    pool.search(_jobs(2)[0])
    conn.send(sorted(pool._ex._processes))
    time.sleep(60)


def test_the_workers_end_when_the_process_that_started_them_is_killed():
    """An estimate process killed with SIGKILL (no shutdown) does not leave its workers behind:
    each watches the process that started the pool and ends within seconds of it."""
    import multiprocessing as mp
    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe()
    owner = ctx.Process(target=_pool_owner, args=(child,))
    owner.start()
    try:
        assert parent.poll(60), "the pool's owner sent nothing"
        pids = parent.recv()
        assert len(pids) == 2 and all(_alive(p) for p in pids)
    finally:
        owner.kill()
        owner.join()
    deadline = time.monotonic() + 10
    while any(_alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not any(_alive(p) for p in pids)


def _alive(pid: int) -> bool:
    """A live process (not a zombie waiting for its parent to reap it)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_the_workers_run_one_blas_thread_each_and_the_process_keeps_its_environment():
    """Several workers each with a BLAS pool sized to the cores spin on one another's cores: a
    worker starts with one thread (OPENBLAS/OMP/MKL_NUM_THREADS = 1); the estimate process's own
    environment is as it was."""
    before = {k: os.environ.get(k) for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    pool = VerifyPool(2)
    try:
        ex = pool._executor()
        seen = [ex.submit(os.getenv, k).result() for k in before]
    finally:
        pool.close()
    assert seen == ["1", "1", "1"]
    assert {k: os.environ.get(k) for k in before} == before
