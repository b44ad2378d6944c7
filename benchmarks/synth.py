"""Synthetic-scene generation speed: ``python -m benchmarks synth [--frames N] [--seed S]``.

Generates N frames (default 30) at 640x480 and prints frames/s and ms/frame. Run it on one
core for the reference number: ``OMP_NUM_THREADS=1 taskset -c 0 python -m benchmarks synth``
(the generator is pure numpy/OpenCV; single-threaded BLAS/OpenCV are requested here too).
``--models DIR`` renders real meshes instead (default objects when DIR is a YCB-Video models
folder: the three whose texture fits their mesh, 003, 011 and 037, and 004 and 006, whose
textures do not and that render with a randomised appearance, also per pixel).
"""
from __future__ import annotations

import argparse
import os
import time


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks synth", description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=30, help="frames to generate (default 30)")
    ap.add_argument("--seed", type=int, default=0, help="scene seed (default 0)")
    ap.add_argument("--camera", default="handheld", help="handheld | orbit | static")
    ap.add_argument("--motion", default="static", help="static | moving")
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--models", default=None, help="folder of real meshes (YCB-Video or BOP layout)")
    ap.add_argument("--objects", default=None, help="comma-separated names (with --models)")
    args = ap.parse_args(argv)
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    import cv2

    from recordings.synth import SynthConfig, generate
    cv2.setNumThreads(1)

    objects = tuple(args.objects.split(",")) if args.objects else None
    if args.models and objects is None and os.path.isdir(os.path.join(args.models, "003_cracker_box")):
        objects = ("003_cracker_box", "011_banana", "037_scissors", "004_sugar_box", "006_mustard_bottle")
    cfg = SynthConfig(frames=args.frames, seed=args.seed, camera=args.camera, motion=args.motion,
                      width=args.width, height=args.height, models=args.models, objects=objects)
    t0 = time.perf_counter()
    cat, frames = generate(cfg)
    t1, c1 = time.perf_counter(), time.process_time()
    n = 0
    for _ in frames:
        n += 1
    t2, c2 = time.perf_counter(), time.process_time()
    per = (t2 - t1) / max(n, 1)
    cpu = (c2 - c1) / max(n, 1)
    scene = objects if objects else cat.names
    rows = [("resolution", f"{cfg.width}x{cfg.height}"), ("objects", f"{len(scene)} ({', '.join(scene)})"),
            ("camera / motion", f"{cfg.camera} / {cfg.motion}"), ("frames", str(n)),
            ("setup", f"{(t1 - t0) * 1000:.0f} ms"), ("ms/frame", f"{per * 1000:.1f}"),
            ("frames/s", f"{1.0 / per:.2f}" if per > 0 else "inf"),
            ("cpu ms/frame", f"{cpu * 1000:.1f} (process CPU time; wall time suffers on a busy machine)"),
            ("cpu affinity", str(len(os.sched_getaffinity(0))) + " core(s)" if hasattr(os, "sched_getaffinity") else "?")]
    w = max(len(k) for k, _ in rows)
    print(f"synth: {'mesh' if cfg.models else 'procedural'} RGB-D scene generation")
    for k, v in rows:
        print(f"  {k:<{w}}  {v}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
