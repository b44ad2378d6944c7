"""The wire under a hostile peer: ``python -m benchmarks hostile [--frames 150] [--repeats 2] [--size 640x480]``.

Two tables:

* the authenticator's cost (pipeline.envelope): seal + open of one message, per payload size
  (a control message, a 320x240 and a 640x480 RGB-D frame);
* the oracle pipeline (all stages as processes, offline) on a synthetic recording, clean and
  with a foreign Zenoh peer connected to the run's endpoint that puts garbage on every key of
  the run (empty, bad magic, text, a forged authenticator, 1 MB of noise on the frame key) and
  an abort on its control key, as fast as it can; the two alternated ``--repeats`` times.
  Frames written, frames/s over the stream, messages the peer put and the run dropped, the
  stage processes' peak resident memory (summed).
"""
from __future__ import annotations

import argparse
import json
import os
import tempfile
import threading
import time

from benchmarks.pipeline import _recording
from benchmarks.plain import print_table


def _rows(rows: list[list]) -> list[str]:
    return ["| " + " | ".join(str(v) for v in r) + " |" for r in rows]


def _envelope_cost(repeats: int = 200) -> list[list]:
    from pipeline.envelope import Envelope, run_key
    a, b = Envelope(run_key(b"k" * 32, "bench")), Envelope(run_key(b"k" * 32, "bench"))
    rows = []
    for label, n in (("control message (40 B)", 40), ("RGB-D frame 320x240 (384 KB)", 320 * 240 * 5),
                     ("RGB-D frame 640x480 (1.5 MB)", 640 * 480 * 5)):
        payload = os.urandom(n)
        t = time.perf_counter()
        for _ in range(repeats):
            assert b.open("csa6d/bench/frames", payload, a.seal("csa6d/bench/frames", payload), 1 << 30)
        rows.append([label, f"{(time.perf_counter() - t) / repeats * 1e3:.3f}"])
    return rows


def _flood(endpoint: str, run: str, stop: threading.Event, sent: list) -> None:
    import zenoh
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    z = zenoh.open(conf)
    big = os.urandom(1 << 20)
    keys = ["frames", "masks", "estimates", "tracks", "ack", "control", "status/sink", "feedback"]
    small = [b"", b"C6DP\x01\x00", b"{not json", b'{"cmd": "abort"}', b'{"stage": "sink", "state": "done"}']
    try:
        while not stop.is_set():
            for k in keys:
                for g in small:
                    z.put(f"csa6d/{run}/{k}", g)
                z.put(f"csa6d/{run}/{k}", b"\0" * 64, attachment=b"C6A1" + b"\0" * 32)
                sent[0] += len(small) + 1
            z.put(f"csa6d/{run}/frames", big)
            sent[0] += 1
    finally:
        z.close()


def _rss_mb(pid: int) -> float:
    try:
        with open(f"/proc/{pid}/status") as f:
            return next(int(line.split()[1]) for line in f if line.startswith("VmRSS:")) / 1024
    except (OSError, StopIteration):
        return 0.0


def _sample_memory(stop: threading.Event, peak: list) -> None:
    """The stage processes' resident memory, summed, every 0.2 s: [first sample, peak] in MB."""
    import multiprocessing as mp
    while not stop.wait(0.2):
        total = sum(_rss_mb(p.pid) for p in mp.active_children())
        if total and not peak[0]:
            peak[0] = total
        peak[1] = max(peak[1], total)


def _run(rec: str, out: str, hostile: bool) -> dict:
    from pipeline.config import load_config
    from pipeline.orchestrator import run_pipeline
    from pipeline.transport import free_tcp_endpoint
    endpoint = free_tcp_endpoint()
    cfg = load_config(overrides=["estimate.estimator=oracle", f'zenoh.listen=["{endpoint}"]', "run.run_id=bench"])
    stop, sent, memory = threading.Event(), [0], [0.0, 0.0]
    peer = threading.Thread(target=_flood, args=(endpoint, "bench", stop, sent), daemon=True)
    sampler = threading.Thread(target=_sample_memory, args=(stop, memory), daemon=True)
    sampler.start()
    timer = threading.Timer(0.5, peer.start) if hostile else None
    if timer:
        timer.start()
    try:
        res = run_pipeline(rec, out, cfg, progress=False)
    finally:
        stop.set()
        if timer:
            timer.cancel()
            if peer.is_alive():
                peer.join(10)
    sampler.join(2)
    s = res.summary
    return {"memory_mb": memory[1], "exit": res.exit_code, "frames": s.get("frames", 0), "expected": s.get("expected_frames"),
            "fps": s.get("stream_fps") or 0.0, "sent": sent[0], "dropped": s.get("rejected", {}).get("dropped", 0)}


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks hostile")
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--size", default="640x480")
    a = ap.parse_args(argv)
    w, h = (int(v) for v in a.size.split("x"))
    print_table(["message", "seal + open ms"], _rows(_envelope_cost()))
    with tempfile.TemporaryDirectory() as d:
        rec = _recording(os.path.join(d, "rec.mcap"), a.frames, w, h)
        rows, bad = [], False
        for r in range(a.repeats):
            for hostile in (False, True):
                m = _run(rec, os.path.join(d, f"out-{r}-{hostile}.mcap"), hostile)
                bad |= m["exit"] != 0 or m["frames"] != m["expected"]
                rows.append([r + 1, "foreign peer flooding" if hostile else "clean", m["exit"],
                             f"{m['frames']} of {m['expected']}", f"{m['fps']:.1f}", m["sent"], m["dropped"],
                             f"{m['memory_mb']:.0f}"])
        print_table(["repeat", "condition", "exit", "frames written", "frames/s", "foreign messages put", "drops (all receivers)",
                     "stages' peak memory MB"], _rows(rows))
    return 1 if bad else 0


if __name__ == "__main__":
    import sys
    sys.exit(main(sys.argv[1:]))
