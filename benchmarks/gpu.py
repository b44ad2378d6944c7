"""CSA6D per-image inference on a GPU: ``python -m benchmarks gpu [--device cuda] [--objects 5]``.

The paper configuration (PSPNet-ResNet18 + PointNet + channel/spatial attention, 1000 points,
21 objects, the refiner with 2 iterations; random weights: the timing does not depend on them)
on a 640x480 YCB-Video-like frame with ``--objects`` masked objects (default 5; boxes of
60-140 px, depth a tilted plane), through :class:`csa6d.inference.Estimator` as the estimate
stage calls it: crop preparation and point sampling on the CPU, all objects of an image in one
batched forward. Rows, each the median of ``--repeats`` after ``--warmup``, fp32 and bf16
autocast:

* ``image``: ``Estimator.estimate`` per image (crops + forward + refiner + poses), ms per image;
* ``network``: the forward + refiner alone on prepared crops, ms per image;
* ``network, B images``: B images' crops (B x objects) in one forward, ms per image;
* ``verification scores``: one object's 120 candidate poses scored against the depth
  (``estimate.verify.scoring_device``), numpy on the CPU and torch on the device, ms per object.

The paper reports 18.3 ms per image on a GTX 1080 Ti; the target here is <= 5 ms per image on
an H100. Without CUDA (or ``--device cuda`` unavailable) it says so and exits 0; ``--device
cpu`` times the CPU instead (slow: seconds per image).
"""
from __future__ import annotations

import argparse
import statistics
import time
from typing import Callable, Optional, Sequence

__all__ = ["main", "synthetic_frame"]


def synthetic_frame(n_objects: int, width: int = 640, height: int = 480, seed: int = 0):
    """(rgb (H, W, 3) uint8, depth (H, W) m, K (3, 3), masks {name: (H, W) bool}) of a frame
    with ``n_objects`` rectangular objects on a tilted plane (YCB-Video intrinsics)."""
    import numpy as np
    rng = np.random.default_rng(seed)
    K = np.array([[1066.778, 0.0, 312.9869], [0.0, 1067.487, 241.3109], [0.0, 0.0, 1.0]])
    rgb = rng.integers(0, 256, (height, width, 3), dtype=np.uint8)
    rows = np.arange(height, dtype=np.float32)[:, None]
    depth = np.broadcast_to(0.7 + 0.4 * rows / height, (height, width)).astype(np.float32).copy()
    masks = {}
    for k in range(n_objects):
        h, w = (int(v) for v in rng.integers(60, 140, 2))
        top, left = int(rng.integers(0, height - h)), int(rng.integers(0, width - w))
        m = np.zeros((height, width), bool)
        m[top:top + h, left:left + w] = True
        depth[m] -= 0.05
        masks[f"obj_{k:02d}"] = m
    return rgb, depth, K, masks


def _median_ms(fn: Callable[[], object], sync: Callable[[], None], warmup: int, repeats: int) -> float:
    for _ in range(warmup):
        fn()
    sync()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        sync()
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3


def _scoring_rows(dev, sync, args, n_poses: int = 120) -> None:
    """The verification's depth scores of one object's candidate poses (``estimate.verify.scoring_device``):
    numpy on the CPU against torch on ``dev`` (a 10 cm box of 2000 model points, 500 observed points,
    ``n_poses`` poses about the true one, as one search scores them)."""
    import numpy as np
    from fitting.refine import masked_points
    from fitting.verify import point_spacing, pose_scores
    from geometry.lie import se3_exp
    rng = np.random.default_rng(0)
    K = np.array([[1066.778, 0.0, 312.9869], [0.0, 1067.487, 241.3109], [0.0, 0.0, 1.0]])
    side = rng.integers(0, 3, 2000)
    pts = rng.uniform(-0.05, 0.05, (2000, 3))
    pts[np.arange(2000), side] = np.sign(rng.normal(size=2000)) * 0.05        # on the faces
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, 0.7]
    P = pts @ T[:3, :3].T + T[:3, 3]
    u = np.rint(K[0, 0] * P[:, 0] / P[:, 2] + K[0, 2]).astype(int)
    v = np.rint(K[1, 1] * P[:, 1] / P[:, 2] + K[1, 2]).astype(int)
    depth = np.zeros((480, 640), np.float32)
    mask = np.zeros((480, 640), bool)
    for ui, vi, z in sorted(zip(u, v, P[:, 2]), key=lambda r: -r[2]):       # nearest last: a crude z-buffer
        depth[vi - 2:vi + 3, ui - 2:ui + 3] = z
        mask[vi - 2:vi + 3, ui - 2:ui + 3] = True
    obs = masked_points(depth, K, mask, 500)
    spacing = point_spacing(pts)
    Ts = np.stack([T @ se3_exp(np.r_[rng.normal(size=3) * 0.02, rng.normal(size=3) * 0.3]) for _ in range(n_poses)])
    reps = max(3, args.repeats // 10)
    ms = _median_ms(lambda: pose_scores(Ts, obs, depth, K, mask, pts, 0.01, spacing), lambda: None, 1, reps)
    print(f"| fp64 | verification scores, {n_poses} poses of one object, numpy on the CPU | {ms:.2f} |", flush=True)
    ms = _median_ms(lambda: pose_scores(Ts, obs, depth, K, mask, pts, 0.01, spacing, device=str(dev)), sync, 1, reps)
    print(f"| fp64 | verification scores, {n_poses} poses of one object, torch on {dev} | {ms:.2f} |", flush=True)


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks gpu", description=__doc__.split("\n\n")[0])
    p.add_argument("--device", default="cuda", help="cuda (default), cuda:N or cpu")
    p.add_argument("--objects", type=int, default=5, help="masked objects per image")
    p.add_argument("--images", type=int, nargs="+", default=[8], help="images per batched forward (rows)")
    p.add_argument("--warmup", type=int, default=10)
    p.add_argument("--repeats", type=int, default=50)
    p.add_argument("--no-bf16", action="store_true", help="skip the bfloat16 rows")
    args = p.parse_args(argv)
    import torch
    from csa6d.config import ModelConfig
    from csa6d.inference import Estimator
    from csa6d.network import build_model
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        print(f"no CUDA device here (torch {torch.__version__}): skipped; `--device cpu` times the CPU")
        return 0
    dev = torch.device(args.device)
    sync = (lambda: torch.cuda.synchronize(dev)) if dev.type == "cuda" else (lambda: None)
    name = torch.cuda.get_device_name(dev) if dev.type == "cuda" else f"CPU ({torch.get_num_threads()} threads)"
    torch.backends.cudnn.benchmark = True
    cfg = ModelConfig.preset("paper", n_objects=21, refiner=True)
    torch.manual_seed(0)
    model = build_model(cfg).eval()
    names = [f"obj_{k:02d}" for k in range(cfg.n_objects)]
    rgb, depth, K, masks = synthetic_frame(args.objects)
    print(f"CSA6D paper configuration ({sum(p.numel() for p in model.parameters()) / 1e6:.2f} M parameters, "
          f"refiner 2 iterations), {args.objects} objects per 640x480 image, {cfg.n_points} points, on {name}\n")
    print("| precision | row | ms per image |")
    print("|---|---|---|")
    for bf16 in ([False] if args.no_bf16 else [False, True]):
        est = Estimator(model, names, device=str(dev), bf16=bf16, refine_iterations=2, sampling="uniform")
        prec = "bf16" if bf16 else "fp32"
        ms = _median_ms(lambda: est.estimate(rgb, depth, K, masks), sync, args.warmup, args.repeats)
        print(f"| {prec} | image (crops + network + refiner) | {ms:.2f} |", flush=True)
        crops = [est.prepare(rgb, depth, K, n, m) for n, m in masks.items()]
        ms = _median_ms(lambda: est._run(crops), sync, args.warmup, args.repeats)
        print(f"| {prec} | network + refiner, 1 image | {ms:.2f} |", flush=True)
        for b in args.images:
            many = crops * b
            ms = _median_ms(lambda: est._run(many), sync, max(2, args.warmup // 2), max(5, args.repeats // 2)) / b
            print(f"| {prec} | network + refiner, {b} images in one forward | {ms:.2f} |", flush=True)
    _scoring_rows(dev, sync, args)
    if dev.type == "cuda":
        print(f"\npeak GPU memory {torch.cuda.max_memory_allocated(dev) / 2**20:.0f} MiB; "
              f"paper: 18.3 ms per image on a GTX 1080 Ti; target <= 5 ms per image on an H100")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
