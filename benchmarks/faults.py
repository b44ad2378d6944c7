"""Fault campaign: ``python -m benchmarks faults [--runs 20] [--frames 24] [--seed 0] [--replicas N]``.

Each run SIGKILLs one random stage once a random number of frames reached the sink, with
``run.on_stage_failure = "restart"``, and classifies the result:

* ``identical`` — exit 0 and estimates and tracks equal the clean in-process run bit for bit;
* ``differs`` — exit 0 but the output is not identical (e.g. a restarted track stage starts
  its filters again: documented, counted here);
* ``failed loudly`` — a non-zero exit with the stage named and a readable (finalised) output
  or none (source and sink are not restarted);
* ``bad`` — anything else: a silent loss, an unreadable output, a hang.

Prints the counts per stage and outcome; exit 1 when any run is ``bad``. Oracle estimator
(fast stages), a small synthetic recording; ``--replicas N``: N estimate processes (any of them
may be the one killed). Not in CI: about 10 s a run.
"""
from __future__ import annotations

import argparse
import os
import random
import tempfile

import numpy as np



def _same(a: str, b: str) -> bool:
    from recordings.results import read_detections
    for topic in ("/csa6d/estimates", "/csa6d/tracks"):
        ra, rb = read_detections(a, topic), read_detections(b, topic)
        if [s for s, _ in ra] != [s for s, _ in rb]:
            return False
        for (_, da), (_, db) in zip(ra, rb):
            if [(d.name, d.id) for d in da] != [(d.name, d.id) for d in db]:
                return False
            if any(not np.array_equal(x.T_cam_obj, y.T_cam_obj) for x, y in zip(da, db)):
                return False
    return True


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks faults", description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--frames", type=int, default=24)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--replicas", type=int, default=1, help="estimate processes")
    args = ap.parse_args(argv)
    from pipeline.transport import stage_names
    STAGES = stage_names(args.replicas)
    from pipeline.config import load_config
    from pipeline.inprocess import run_inprocess
    from pipeline.orchestrator import Faults, run_pipeline
    from recordings.results import read_detections
    from tests.helpers import write_synth_recording
    tmp = tempfile.mkdtemp(prefix="csa6d-faults-")
    rec = write_synth_recording(os.path.join(tmp, "in.mcap"), args.frames, 3, 128, 96)
    cfg = load_config(overrides=["estimate.estimator=oracle", "estimate.oracle.outlier_rate=0.1",
                                 "run.on_stage_failure=restart", "run.stall_timeout_s=60",
                                 f"estimate.replicas={args.replicas}", "track.mode=estimate"])
    clean = os.path.join(tmp, "clean.mcap")
    run_inprocess(rec, clean, cfg)
    rng = random.Random(args.seed)
    counts: dict[tuple[str, str], int] = {}
    notes = []
    for k in range(args.runs):
        stage, n = rng.choice(STAGES), rng.randint(1, args.frames - 2)
        out = os.path.join(tmp, f"run{k}.mcap")
        res = run_pipeline(rec, out, cfg, progress=False, faults=Faults(kill_after=(stage, n)))
        if res.exit_code == 0:
            outcome = "identical" if _same(out, clean) else "differs"
        else:
            named = stage in (res.error or "")
            try:
                ok_file = (not os.path.exists(out)) or read_detections(out, "/csa6d/estimates") is not None
            except Exception:
                ok_file = False
            outcome = "failed loudly" if named and ok_file else "bad"
        counts[(stage, outcome)] = counts.get((stage, outcome), 0) + 1
        notes.append(f"run {k:2d}: kill {stage:<8} after {n:2d} frames -> {outcome}"
                     + (f" ({res.error})" if res.exit_code else ""))
        print(notes[-1], flush=True)
    print(f"\nFault campaign: {args.runs} runs, {args.frames} frames each, restart policy, "
          f"{args.replicas} estimate process(es)")
    outcomes = ("identical", "differs", "failed loudly", "bad")
    print(f"{'stage':<11}" + "".join(f"{o:>15}" for o in outcomes))
    for s in STAGES:
        print(f"{s:<11}" + "".join(f"{counts.get((s, o), 0):>15}" for o in outcomes))
    total = {o: sum(v for (s, oo), v in counts.items() if oo == o) for o in outcomes}
    print(f"{'all':<11}" + "".join(f"{total[o]:>15}" for o in outcomes))
    return 1 if total["bad"] else 0


if __name__ == "__main__":
    raise SystemExit(main())
