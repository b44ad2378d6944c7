"""Estimate replicas (estimate.replicas, csa6d stage estimate --replica K/N): frames or a
frame's objects shared among N estimate processes, results merged back in order, output
identical to one replica."""
import os

import pytest

from pipeline.config import load_config
from pipeline.errors import ConfigError, PipelineError
from pipeline.replicas import PartMerge, ReplicaMerge, owner, replica_of
from pipeline.wire import Packet
from tests.helpers import write_synth_recording

# frame-independent estimation, as replicas sharing the frames need it (and the same torch
# threads: float sums depend on how the network's reductions are split)
INDEPENDENT = ["track.mode=estimate", "estimate.verify.hold_margin=0", "estimate.csa6d.threads=1"]


def _p(seq, k, eos=False, drops=None):
    return Packet("eos" if eos else "frame", seq, meta={"replica": k, **({"drops": drops} if drops else {})})


def test_merge_releases_in_order_drops_duplicates_and_waits_for_every_end_marker():
    assert [replica_of(s, 3) for s in range(6)] == [1, 2, 3, 1, 2, 3]
    m = ReplicaMerge(2)
    out = []
    out += m.push(_p(1, 2))            # replica 1 has sent nothing yet: frame 0 may still come
    assert out == []
    out += m.push(_p(0, 1))
    assert [p.seq for p in out] == [0, 1]
    out += m.push(_p(3, 2)) + m.push(_p(1, 2))       # a frame sent again after a restart: dropped
    out += m.push(_p(2, 1)) + m.push(_p(4, 1))
    assert [p.seq for p in out] == [0, 1, 2, 3, 4]      # each the next in line
    # frames 5 and 6 lost on the way: the later ones wait, strictly in order, until they come again
    out += m.push(_p(7, 2)) + m.push(_p(8, 1))
    assert [p.seq for p in out][-1] == 4 and m.waiting
    out += m.push(_p(9, 2, eos=True, drops={"source": 0, "segment": 1, "estimate-2": 2}))
    out += m.push(_p(9, 1, eos=True, drops={"source": 0, "segment": 1, "estimate-1": 3}))
    assert [p.seq for p in out][-1] == 4 and m.waiting          # the end marker waits too
    out += m.push(_p(5, 2)) + m.push(_p(6, 1))                  # sent again
    assert [p.seq for p in out][5:] == [5, 6, 7, 8, 9] and out[-1].is_eos and not m.waiting
    assert out[-1].meta["drops"] == {"source": 0, "segment": 1, "estimate-1": 3, "estimate-2": 2}
    # a restarted track stage starts with the smallest frame once every replica sent something
    r = ReplicaMerge(2, resume=True)
    assert r.push(_p(11, 2)) == [] and [p.seq for p in r.push(_p(10, 1))] == [10, 11]
    assert m.dropped == 1
    live = ReplicaMerge(2, live=True)
    assert [p.seq for p in live.push(_p(1, 2)) + live.push(_p(0, 1)) + live.push(_p(2, 1))] == [1, 2]
    assert live.dropped == 1                           # frame 0 came after frame 1: too late


def test_live_merge_waits_for_a_frame_still_being_estimated_and_only_for_it():
    """Live with ``hold_s``: a result that overtook a frame its replica said it is on waits
    for it (both go on, in order), at most hold_s; frames no replica is on do not hold
    anything up; the held frames go on before the end marker."""
    now = [0.0]
    m = ReplicaMerge(2, live=True, hold_s=0.1, clock=lambda: now[0])
    seqs = lambda out: [p.seq for p in out]
    m.taking(1, 0), m.taking(2, 1)
    assert m.push(_p(1, 2)) == []                      # frame 0 is being estimated: frame 1 waits
    now[0] = 0.05
    assert m.due() == [] and seqs(m.push(_p(0, 1))) == [0, 1] and m.reordered == 1
    m.taking(2, 3)                                     # replica 1 skipped frame 2 (newest-wins)
    assert seqs(m.push(_p(3, 2))) == [3]               # nobody is on frame 2: no wait
    m.taking(1, 4), m.taking(2, 5)
    now[0] = 1.0
    assert m.push(_p(5, 2)) == []
    now[0] = 1.09
    assert m.due() == []
    now[0] = 1.11
    assert seqs(m.due()) == [5]                        # waited hold_s for frame 4: it goes on alone
    assert m.push(_p(4, 1)) == [] and m.dropped == 1   # and frame 4, when it comes, is too late
    m.taking(1, 6), m.taking(2, 7)
    assert m.push(_p(7, 2)) == []
    out = m.push(_p(9, 1, eos=True)) + m.push(_p(9, 2, eos=True))
    assert seqs(out[:-1]) == [7] and out[-1].is_eos    # held frames first, then the end
    assert ReplicaMerge(1, live=True, hold_s=0.1).hold_s == 0      # one replica: nothing to wait for


def test_live_merge_waits_for_a_result_in_flight_while_its_replica_is_on_the_next_frame():
    """Replica 1 finished frame 0 and started frame 2 before its result for frame 0 was taken
    from the track stage's inbox: frame 1 (replica 2) still waits for frame 0, which then goes on
    first; a frame a replica never started (skipped as stale) holds nothing up."""
    now = [0.0]
    m = ReplicaMerge(2, live=True, hold_s=0.1, clock=lambda: now[0])
    seqs = lambda out: [p.seq for p in out]
    m.taking(1, 0), m.taking(2, 1), m.taking(1, 2)
    assert m.push(_p(1, 2)) == []
    assert seqs(m.push(_p(0, 1))) == [0, 1] and m.dropped == 0
    m.taking(2, 5)                                     # replica 1 is on 2; nobody started 3 or 4
    assert m.push(_p(5, 2)) == []                      # frame 2 is on its way: frame 5 waits
    assert seqs(m.push(_p(2, 1))) == [2, 5]            # 3 and 4 will never come: no wait for them
    assert m.dropped == 0 and not m.started


def _part(seq, k, ests=(), eos=False, **meta):
    return Packet("eos" if eos else "frame", seq, meta={"replica": k, "estimates": [{"name": n} for n in ests],
                                                        "skipped": [], **meta})


def test_objects_are_owned_by_catalogue_index_and_parts_join_in_catalogue_order():
    names = ["a", "b", "c", "d", "e"]
    assert [owner(n, names, 2) for n in names] == [1, 2, 1, 2, 1]
    assert owner("x", names, 3) == owner("x", [], 3) in (1, 2, 3)       # not in the catalogue: by name, alike everywhere
    m = PartMerge(2, names)
    assert m.push(_part(0, 2, ["d", "b"], stage_ms={"estimate": 30.0}, poor_fit=["b"])) == []
    assert not m.waiting              # replica 1 is still at work on frame 0: nothing lost
    (f,) = m.push(_part(0, 1, ["e", "a"], stage_ms={"estimate": 50.0}, poor_fit=[]))
    assert [e["name"] for e in f.meta["estimates"]] == ["a", "b", "d", "e"]
    assert f.meta["stage_ms"] == {"estimate": 50.0} and f.meta["poor_fit"] == ["b"] and "replica" not in f.meta
    # offline: strictly in order, parts sent again dropped; a frame lost on the way is waited for
    assert m.push(_part(2, 1)) == [] and not m.waiting and m.push(_part(2, 2)) == [] and m.waiting
    assert m.push(_part(0, 1)) == [] and m.dropped == 1
    assert [p.seq for p in m.push(_part(1, 2)) + m.push(_part(1, 1))] == [1, 2]
    assert m.push(_part(3, 1, eos=True, drops={"segment": 1}, estimate_counts={"network": 2, "refined": 5})) == []
    (e,) = m.push(_part(3, 2, eos=True, drops={"segment": 1, "estimate-2": 1},
                        estimate_counts={"network": 1, "refined": 4}))
    assert e.is_eos and e.meta["estimate_counts"] == {"network": 3, "refined": 9} and not m.waiting
    assert e.meta["drops"] == {"segment": 1, "estimate-2": 1}
    # live: a frame a replica skipped (it took a newer one) goes on with the parts it has, once a
    # later frame is complete or after hold_s, counted as partial; a part later than its frame is dropped
    now = [0.0]
    live = PartMerge(2, names, live=True, hold_s=0.1, clock=lambda: now[0])
    assert live.push(_part(0, 1, ["a"])) == [] and live.held
    out = live.push(_part(1, 1, ["a"])) + live.push(_part(1, 2, ["b"]))
    assert [(p.seq, p.meta.get("parts_missing")) for p in out] == [(0, [2]), (1, None)]
    assert live.push(_part(0, 2, ["b"])) == [] and live.dropped == 1
    assert live.push(_part(2, 2, ["b"])) == []
    now[0] = 0.05
    assert live.due() == []
    now[0] = 0.11
    assert [p.seq for p in live.due()] == [2] and live.partial == 2
    assert live.push(_part(4, 1, ["a"])) == []
    out = live.push(_part(5, 1, eos=True)) + live.push(_part(5, 2, eos=True))
    assert [p.seq for p in out[:-1]] == [4] and out[-1].is_eos and out[-1].meta["partial_frames"] == 3


def test_replica_config_errors():
    with pytest.raises(ConfigError, match="estimate.replicas"):
        load_config(overrides=["estimate.replicas=0"])
    # state from frame to frame (refine mode, the hysteresis): the replicas share the objects
    assert load_config(overrides=["estimate.replicas=2"]).replica_share == "objects"
    assert load_config(overrides=["estimate.replicas=2", "track.mode=estimate"]).replica_share == "objects"
    assert load_config(overrides=["estimate.replicas=2", *INDEPENDENT]).replica_share == "frames"
    assert load_config().replica_share == ""
    with pytest.raises(ConfigError, match='estimate.share = "frames" needs track.mode = "estimate"'):
        load_config(overrides=["estimate.replicas=2", "estimate.share=frames"])
    with pytest.raises(ConfigError, match="hold_margin = 0"):
        load_config(overrides=["estimate.replicas=2", "track.mode=estimate", "estimate.share=frames"])
    with pytest.raises(ConfigError, match="segment.replicas: 2 must be 1 with estimate replicas sharing the objects"):
        load_config(overrides=["estimate.replicas=2", "segment.replicas=2"])
    assert load_config(overrides=["estimate.replicas=2", *INDEPENDENT]).estimate.replicas == 2
    from pipeline.orchestrator import check_replicas
    with pytest.raises(PipelineError, match="estimate.replicas = 999"):
        check_replicas(999)
    from pipeline.transport import parse_replica, stage_names
    assert stage_names(2) == ["source", "segment", "estimate-1", "estimate-2", "track", "sink"]
    assert stage_names(2, 2) == ["source", "segment-1", "segment-2", "estimate-1", "estimate-2", "track", "sink"]
    with pytest.raises(ConfigError, match=r"segment.replicas: 2 must be 1 or estimate.replicas \(1\)"):
        load_config(overrides=["segment.replicas=2"])
    assert parse_replica("2/3") == (2, 3)
    for bad in ("3/2", "x", "0/1"):
        with pytest.raises(PipelineError, match="--replica"):
            parse_replica(bad)


@pytest.mark.slow
@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="two replicas need two cores")
def test_two_replicas_give_the_output_of_one_and_survive_a_killed_replica(tmp_path):
    from pipeline.orchestrator import Faults, run_pipeline
    from recordings.results import read_detections
    from tests.test_pipeline_e2e import same_results
    rec = write_synth_recording(tmp_path / "s.mcap", 8, 5, 160, 120)
    base = ["source.max_in_flight=3", *INDEPENDENT]
    one = run_pipeline(rec, str(tmp_path / "one.mcap"), load_config(overrides=base), progress=False)
    assert one.exit_code == 0, one.error
    two = run_pipeline(rec, str(tmp_path / "two.mcap"), load_config(overrides=base + ["estimate.replicas=2"]),
                       progress=False)
    assert two.exit_code == 0, two.error
    assert two.summary["frames"] == 8
    same_results(str(tmp_path / "one.mcap"), str(tmp_path / "two.mcap"))
    assert len(read_detections(tmp_path / "two.mcap", "/csa6d/estimates")) == 8
    # a replica killed mid-run, restart policy: its frames are estimated again, the output the same
    cfg = load_config(overrides=base + ["estimate.replicas=2", "run.on_stage_failure=restart"])
    res = run_pipeline(rec, str(tmp_path / "k.mcap"), cfg, progress=False, faults=Faults(kill_after=("estimate-2", 3)))
    assert res.exit_code == 0, res.error
    same_results(str(tmp_path / "one.mcap"), str(tmp_path / "k.mcap"))
    # without the restart policy the run stops cleanly and names the replica
    cfg = load_config(overrides=base + ["estimate.replicas=2"])
    res = run_pipeline(rec, str(tmp_path / "f.mcap"), cfg, progress=False, faults=Faults(kill_after=("estimate-1", 2)))
    assert res.exit_code == 1 and "estimate-1" in res.error
    assert 2 <= len(read_detections(tmp_path / "f.mcap", "/csa6d/estimates")) < 8     # finalised, readable


@pytest.mark.slow
@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="two replicas need two cores")
def test_two_replicas_sharing_the_objects_give_the_output_of_one_in_refine_mode(tmp_path):
    """The default configuration (refine mode, the verification's hysteresis) with two estimate
    replicas: each takes every frame and its own objects; the track stage joins the parts. The
    output is that of one estimate process, bit for bit (the same torch threads)."""
    from pipeline.orchestrator import run_pipeline
    from recordings.results import read_detections
    from tests.test_pipeline_e2e import same_results
    rec = write_synth_recording(tmp_path / "s.mcap", 8, 5, 160, 120)
    base = ["source.max_in_flight=3", "estimate.csa6d.threads=1"]
    one = run_pipeline(rec, str(tmp_path / "one.mcap"), load_config(overrides=base), progress=False)
    assert one.exit_code == 0, one.error
    cfg = load_config(overrides=base + ["estimate.replicas=2"])
    assert cfg.replica_share == "objects" and cfg.refine_tracking
    two = run_pipeline(rec, str(tmp_path / "two.mcap"), cfg, progress=False)
    assert two.exit_code == 0, two.error
    assert two.summary["frames"] == 8 and set(two.summary["drops"]) >= {"estimate-1", "estimate-2"}
    same_results(str(tmp_path / "one.mcap"), str(tmp_path / "two.mcap"))
    est = read_detections(tmp_path / "two.mcap", "/csa6d/estimates")
    from recordings.reader import open_recording
    order = open_recording(rec).catalogue.names
    names = {d.name for _, ds in est for d in ds}
    assert len(names) >= 3 and {owner(n, order, 2) for n in names} == {1, 2}   # both replicas had objects
    # refinement from the tracks happened in the replicas, and their counts add up to one process's
    assert two.summary["estimates_by"] == one.summary["estimates_by"] and two.summary["estimates_by"]["refined"] > 0
    # a replica killed mid-run, restart policy: it takes the frames sent again with the track
    # stage's predictions put again for them; the run is lossless (the restarted replica searches
    # its objects afresh on its first frame, so the poses may differ from the run above)
    from pipeline.orchestrator import Faults
    cfg = load_config(overrides=base + ["estimate.replicas=2", "run.on_stage_failure=restart",
                                        "track.feedback_timeout_s=30"])
    res = run_pipeline(rec, str(tmp_path / "k.mcap"), cfg, progress=False, faults=Faults(kill_after=("estimate-2", 3)))
    assert res.exit_code == 0, res.error
    assert res.summary["frames"] == 8 and len(read_detections(tmp_path / "k.mcap", "/csa6d/tracks")) == 8


@pytest.mark.slow
@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="two replicas need two cores")
def test_segment_replicas_give_the_output_of_one_and_survive_a_killed_replica(tmp_path):
    """segment.replicas = estimate.replicas = 2: segment process k takes the frames of estimate
    replica k (the source routes them by seq); the output is that of one process per stage,
    also when a segment replica is killed under the restart policy."""
    from pipeline.orchestrator import Faults, run_pipeline
    from tests.test_pipeline_e2e import same_results
    rec = write_synth_recording(tmp_path / "s.mcap", 8, 5, 160, 120)
    base = ["source.max_in_flight=3", "estimate.estimator=oracle", *INDEPENDENT]
    one = run_pipeline(rec, str(tmp_path / "one.mcap"), load_config(overrides=base), progress=False)
    assert one.exit_code == 0, one.error
    two = ["estimate.replicas=2", "segment.replicas=2"]
    res = run_pipeline(rec, str(tmp_path / "two.mcap"), load_config(overrides=base + two), progress=False)
    assert res.exit_code == 0, res.error
    assert res.summary["frames"] == 8 and set(res.summary["drops"]) >= {"segment-1", "segment-2"}
    same_results(str(tmp_path / "one.mcap"), str(tmp_path / "two.mcap"))
    cfg = load_config(overrides=base + two + ["run.on_stage_failure=restart"])
    res = run_pipeline(rec, str(tmp_path / "k.mcap"), cfg, progress=False, faults=Faults(kill_after=("segment-2", 3)))
    assert res.exit_code == 0, res.error
    same_results(str(tmp_path / "one.mcap"), str(tmp_path / "k.mcap"))


def test_network_processes_sharing_the_machine_get_a_share_of_its_cores_each(monkeypatch):
    """Torch threads (and the OpenMP / BLAS pools) per stage process: the defaults for a
    single network process; with several side by side (estimate replicas, the segmentation
    network beside the estimator) each its share, at least one; none for stages without a
    network; estimate.csa6d.threads and a replica started by hand on its own machine as before."""
    import pipeline.replicas as R
    monkeypatch.setattr(R, "usable_cores", lambda: 2)

    def threads(*sets, standalone=False):
        cfg = load_config(overrides=list(sets))
        return R.network_processes(cfg), R.stage_threads("estimate", cfg, standalone), R.stage_threads("segment", cfg)

    assert threads() == (1, None, None)                                      # label masks, one estimator
    assert threads("segment.segmenter='network'") == (2, 1, 1)               # was 2 + 2 threads on 2 cores
    assert threads("estimate.replicas=2", "track.mode='estimate'", "estimate.verify.hold_margin=0") == (2, 1, None)
    assert threads("estimate.estimator='oracle'", "estimate.replicas=2", "track.mode='estimate'",
                   "estimate.verify.hold_margin=0") == (0, None, None)       # the oracle runs no network
    assert threads("segment.segmenter='network'", "estimate.csa6d.threads=3") == (2, 3, 1)
    assert threads("segment.segmenter='network'", standalone=True)[1] is None
    monkeypatch.setattr(R, "usable_cores", lambda: 8)
    assert threads("segment.segmenter='network'", "estimate.replicas=2", "track.mode='estimate'",
                   "estimate.verify.hold_margin=0") == (3, 2, 2)
