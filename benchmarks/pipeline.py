"""Pipeline throughput and latency: `python -m benchmarks pipeline [--frames N] [--repeats R] [--network CKPT] [--replicas N] [--only TEXT]`.

Offline: frames/s of the Zenoh pipeline (one process per stage) against the same stage
objects called in one loop in one process, with the oracle estimator and with the CSA6D
network (the demo checkpoint; without one, a randomly initialised small model, which
times the same computation), with the verification search on the default worker processes
and in the estimate process (``estimate.verify_workers = 1``), and the network alone as live
runs it (one hypothesis, no verification search, no ICP), and the network with the
segmentation network instead of the recording's label masks (what a recording without ground
truth needs; the demo checkpoints only); with the network also the Zenoh
pipeline with ``--replicas`` estimate replicas against one, for the last two (frame-independent estimation for all of these runs:
track.mode = "estimate", estimate.verify.hold_margin = 0, as replicas need). Frames/s are the
sinks' ``stream_fps`` in both layouts: frames between the first and the last frame written,
so neither the loop's start-up (the network loaded, the recording opened) nor the processes'
start and stop count (the latter reported separately). Each layout runs ``--repeats`` times,
alternating loop and pipeline so that load from elsewhere on the machine hits both alike; the
table gives the medians and the median of the per-pair ratios (on a shared 2-core machine one
pair alone swings by ±30 %). Live mode: end-to-end latency
(source publish to sink receive) median and p95 at the recorded rate.
"""
from __future__ import annotations

import argparse
import os
import statistics
import tempfile


def _recording(path: str, frames: int, width: int, height: int) -> str:
    if not os.path.exists(path):
        from recordings.synth import SynthConfig, generate
        from recordings.writer import RecordingWriter
        cat, it = generate(SynthConfig(frames=frames, seed=4242, width=width, height=height))
        with RecordingWriter(path, cat) as w:
            for f in it:
                w.write_frame(f)
    return path


def _random_checkpoint(path: str) -> str:
    from csa6d.checkpoint import save_checkpoint
    from csa6d.config import ModelConfig
    from csa6d.network import build_model
    from recordings.synth import OBJECT_NAMES, procedural_catalogue
    cfg = ModelConfig.preset("small", n_objects=len(OBJECT_NAMES))
    save_checkpoint(path, build_model(cfg), cfg, procedural_catalogue(list(OBJECT_NAMES)), {"note": "untrained"})
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks pipeline")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=240)
    ap.add_argument("--network", default=None, help="CSA6D checkpoint (default: the demo checkpoint)")
    ap.add_argument("--skip-network", action="store_true")
    ap.add_argument("--repeats", type=int, default=3, help="loop/pipeline pairs per estimator (medians reported)")
    ap.add_argument("--replicas", type=int, default=2, help="estimate replicas to compare with one (network)")
    ap.add_argument("--only", default="", help="run only the variants whose name contains this text")
    args = ap.parse_args(argv)
    from pipeline.config import load_config
    from pipeline.inprocess import run_inprocess
    from pipeline.orchestrator import run_pipeline
    tmp = tempfile.mkdtemp(prefix="csa6d-bench-")
    rec = _recording(os.path.join(tmp, "bench.mcap"), args.frames, args.width, args.height)
    rows = []
    replica_gain = replica_gain_alone = None
    zenoh_fps = {}
    spread = []
    variants = [("oracle", ["estimate.estimator=oracle"])]
    if not args.skip_network:
        from pipeline.model_choice import resolve_checkpoint
        from recordings.reader import open_recording
        c0 = load_config()
        ck = args.network or resolve_checkpoint(c0.estimate.csa6d.checkpoint, "pose", c0.base_dir,
                                                open_recording(rec).catalogue.names)
        note = "demo checkpoint"
        if not os.path.isfile(ck):
            ck, note = _random_checkpoint(os.path.join(tmp, "random.pt")), "untrained small model"
        net = ["estimate.estimator=csa6d", f'estimate.csa6d.checkpoint="{ck}"', "track.mode=estimate",
               "estimate.verify.hold_margin=0"]
        variants.append((f"csa6d ({note})", net))
        # the search in the estimate process (no verification workers): one core's worth of
        # estimation, what estimate replicas are measured against
        variants.append((f"csa6d ({note}), verify_workers = 1", net + ["estimate.verify_workers=1"]))
        # the network alone (as live runs it): no verification search, no ICP, one hypothesis;
        # one estimate process takes the machine's threads, a replica its share of them
        variants.append((f"csa6d ({note}), network alone", net + [
            "estimate.csa6d.hypotheses=1", "estimate.verify.enabled=false", "estimate.icp_refine.enabled=false"]))
        if note == "demo checkpoint":   # the segment stage runs a network too: two side by side
            variants.append((f"csa6d ({note}), segmentation network", net + ["segment.segmenter=network"]))
    variants = [v for v in variants if args.only in v[0]]
    for label, sets in variants:
        cfg = load_config(overrides=sets)
        fps_in, fps_z, ratios, startstop, est = [], [], [], [], []
        for _ in range(max(1, args.repeats)):
            s_in = run_inprocess(rec, os.path.join(tmp, "in.mcap"), cfg)
            res = run_pipeline(rec, os.path.join(tmp, "z.mcap"), cfg, progress=False)
            if res.exit_code:
                print(f"{label}: zenoh run failed: {res.error}")
                return 1
            fps_in.append(s_in["stream_fps"])
            fps_z.append(res.summary["stream_fps"])
            ratios.append(fps_z[-1] / fps_in[-1])
            startstop.append(res.summary["wall_s"] - res.summary["stream_s"])
            est.append(s_in["stage_time"].get("estimate", {}).get("median_ms", float("nan")))
        fps_in, fps_z = statistics.median(fps_in), statistics.median(fps_z)
        est = statistics.median(est)
        rows.append((label, fps_in, fps_z, statistics.median(ratios), statistics.median(startstop), est))
        zenoh_fps[label] = fps_z
        spread.append(f"{label}: ratio per pair " + ", ".join(f"{r:.2f}" for r in ratios))
        alone = label.endswith("network alone")
        if (label.endswith("verify_workers = 1") or alone) and args.replicas > 1:   # replicas: their share of the cores each
            rsets = sets if alone else sets[:-1]                                    # workers: cores / replicas
            rcfg = load_config(overrides=rsets + [f"estimate.replicas={args.replicas}"])
            rr = run_pipeline(rec, os.path.join(tmp, "zr.mcap"), rcfg, progress=False)
            if rr.exit_code:
                print(f"{label}: zenoh run with {args.replicas} replicas failed: {rr.error}")
                return 1
            fps_r = rr.summary["stream_fps"]
            rows.append((f"{label}, {args.replicas} estimate replicas", fps_in, fps_r, fps_r / fps_in,
                         rr.summary["wall_s"] - rr.summary["stream_s"], est))
            if alone:
                replica_gain_alone = (args.replicas, fps_r / fps_z, fps_r / fps_in)
            else:
                replica_gain = (args.replicas, fps_r / fps_z, fps_r / zenoh_fps[f"csa6d ({note})"])
    live_cfg = load_config(overrides=["estimate.estimator=oracle"])
    live = run_pipeline(rec, os.path.join(tmp, "live.mcap"), live_cfg, realtime=True, progress=False).summary
    print(f"recording: {args.frames} frames {args.width}x{args.height}, {os.cpu_count()} CPU cores\n")
    print("| estimator | in-process frames/s | zenoh frames/s | ratio | start+stop s | estimate ms/frame |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r[0]} | {r[1]:.2f} | {r[2]:.2f} | {r[3]:.2f} | {r[4]:.1f} | {r[5]:.1f} |")
    print("\n" + "\n".join(spread))
    if replica_gain is not None:
        print(f"\n{replica_gain[0]} estimate replicas: {replica_gain[1]:.2f}x the frames/s of one estimate process "
              f"searching in itself, {replica_gain[2]:.2f}x one with the default verification workers (Zenoh pipeline)")
    if replica_gain_alone is not None:
        print(f"network alone: {replica_gain_alone[0]} estimate replicas {replica_gain_alone[1]:.2f}x one estimate "
              f"process (the machine's threads), {replica_gain_alone[2]:.2f}x the in-process loop (in-process "
              f"medians of the pairs; that row's ratio is the same figure)")
    lat = live.get("latency", {})
    print(f"\nlive mode (oracle, 1x): {live.get('frames')} frames written, drops {live.get('drops')}, "
          f"end-to-end latency median {lat.get('median_ms', float('nan')):.1f} ms, p95 {lat.get('p95_ms', float('nan')):.1f} ms")
    return 0
