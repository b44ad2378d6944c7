"""CSA6D network forward benchmark on CPU: ``python -m benchmarks network`` (or
``python -m benchmarks.network``).

Per-object forward time (PoseNet + attention, random weights, eval, ``torch.inference_mode``)
of the paper configuration at 80², 160², 240² crops with 1000 points, for one object and for
4 objects in one batched forward, in float32 and under bfloat16 autocast; FLOPs from
``torch.utils.flop_counter.FlopCounterMode``; the small preset (500 points) for comparison;
and the channels-last (oneDNN NHWC) layout against the default NCHW one. Each timing is the
median of ``--repeats`` runs after ``--warmup`` runs, with ``torch.set_num_threads(threads)``.

The bf16 rows report how far the per-point outputs move from float32: the largest rotation
angle between the per-point quaternions (degrees) and the largest translation difference (mm).
"""
from __future__ import annotations

import argparse
import statistics
import time
from typing import Callable, Optional, Sequence

__all__ = ["main", "time_forward", "count_flops"]


def _median_ms(fn: Callable[[], object], warmup: int, repeats: int) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3


def _inputs(batch: int, side: int, n_points: int, n_objects: int, seed: int = 0):
    import torch
    g = torch.Generator().manual_seed(seed)
    rgb = torch.randn(batch, 3, side, side, generator=g)
    points = torch.randn(batch, n_points, 3, generator=g) * 0.05 + torch.tensor([0.0, 0.0, 0.8])
    choose = torch.randint(0, side * side, (batch, n_points), generator=g)
    obj = torch.arange(batch) % n_objects
    return rgb, points, choose, obj


def time_forward(model, batch: int, side: int, n_points: int, bf16: bool, warmup: int, repeats: int) -> float:
    """Median milliseconds of one forward of ``batch`` same-size crops."""
    import contextlib
    import torch
    args = _inputs(batch, side, n_points, model.config.n_objects)
    amp = torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else contextlib.nullcontext()
    with torch.inference_mode(), amp:
        return _median_ms(lambda: model(*args), warmup, repeats)


def count_flops(model, side: int, n_points: int) -> int:
    """FLOPs of one single-object forward (FlopCounterMode counts 2 per multiply-add)."""
    import torch
    from torch.utils.flop_counter import FlopCounterMode
    args = _inputs(1, side, n_points, model.config.n_objects)
    counter = FlopCounterMode(display=False)
    with torch.inference_mode(), counter:
        model(*args)
    return counter.get_total_flops()


def _bf16_deviation(model, side: int, n_points: int) -> tuple[float, float, bool]:
    """(max per-point rotation difference deg, max translation difference mm, same best point)."""
    import torch
    args = _inputs(1, side, n_points, model.config.n_objects, seed=1)
    with torch.inference_mode():
        ref = model(*args)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            low = model(*args)
    q32, q16 = ref.quat_wxyz.double(), low.quat_wxyz.double()
    q16 = q16 / q16.norm(dim=-1, keepdim=True)
    dot = (q32 * q16).sum(-1).abs().clamp(max=1.0)
    angle = torch.rad2deg(2 * torch.acos(dot)).max().item()
    dt = (ref.trans.double() - low.trans.double()).norm(dim=-1).max().item() * 1e3
    same = bool((ref.conf.argmax(1) == low.conf.float().argmax(1)).all())
    return angle, dt, same


def time_train_step(cfg, batch: int, side: int, n_points: int, n_model_points: int, warmup: int, repeats: int) -> float:
    """Median milliseconds of one training step (forward, loss, backward, Adam) of ``batch``
    objects, half of them symmetric, random data."""
    import torch
    from csa6d.loss import pose_loss
    from csa6d.network import build_model
    model = build_model(cfg).train()
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)
    rgb, points, choose, obj = _inputs(batch, side, n_points, cfg.n_objects)
    g = torch.Generator().manual_seed(2)
    model_points = torch.randn(batch, n_model_points, 3, generator=g) * 0.03
    target = model_points + points.mean(dim=1, keepdim=True)
    sym = torch.arange(batch) % 2 == 0

    def step():
        out = model(rgb, points, choose, obj)
        res = pose_loss(out.quat_wxyz, out.trans, out.conf, model_points, target, sym)
        opt.zero_grad()
        res.loss.backward()
        opt.step()

    return _median_ms(step, warmup, repeats)


def _cpu_flags() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            flags = next((ln for ln in fh if ln.startswith("flags")), "")
    except OSError:
        return "unknown"
    have = [f for f in ("avx512f", "avx512_bf16", "amx_bf16") if f" {f}" in flags]
    return ", ".join(have) or "none of avx512f/avx512_bf16/amx_bf16"


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks network", description=__doc__.split("\n\n")[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[80, 160, 240], help="square crop sides (px)")
    p.add_argument("--points", type=int, default=1000)
    p.add_argument("--batch", type=int, default=4, help="objects in the batched forward")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--repeats", type=int, default=7)
    p.add_argument("--no-bf16", action="store_true", help="skip the bfloat16 rows")
    p.add_argument("--no-small", action="store_true", help="skip the small preset")
    args = p.parse_args(argv)

    import torch
    from csa6d.config import ModelConfig
    from csa6d.network import build_model

    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, CPU flags: {_cpu_flags()}, "
          f"oneDNN {'on' if torch.backends.mkldnn.is_available() else 'off'}")
    print(f"median of {args.repeats} after {args.warmup} warm-up runs; times per object; "
          f"batch-{args.batch} ratio = batched time / {args.batch} single runs")
    header = (f"{'config':<8} {'crop':>5} {'pts':>5} {'dtype':<5} {'GFLOP':>6} {'b=1 ms':>8} "
              f"{f'b={args.batch} ms/obj':>11} {'ratio':>6} {'bf16 x':>7}  notes")
    print(header)
    print("-" * len(header))

    configs = [("paper", ModelConfig.paper(n_points=args.points), args.points)]
    if not args.no_small:
        configs.append(("small", ModelConfig.small(n_objects=6), 500))
    for name, cfg, n_points in configs:
        model = build_model(cfg).eval()
        for side in args.sizes:
            gflop = count_flops(model, side, n_points) / 1e9
            single32 = None
            for bf16 in ([False] if args.no_bf16 else [False, True]):
                t1 = time_forward(model, 1, side, n_points, bf16, args.warmup, args.repeats)
                tb = time_forward(model, args.batch, side, n_points, bf16, args.warmup, args.repeats) / args.batch
                notes, speed = "", ""
                if not bf16:
                    single32 = t1
                else:
                    speed = f"{single32 / t1:.2f}"
                    ang, dt, same = _bf16_deviation(model, side, n_points)
                    notes = f"vs fp32: rot <= {ang:.2f} deg, trans <= {dt:.2f} mm, best point {'same' if same else 'differs'}"
                print(f"{name:<8} {side:>4}² {n_points:>5} {'bf16' if bf16 else 'fp32':<5} {gflop:>6.1f} {t1:>8.1f} "
                      f"{tb:>11.1f} {tb / t1:>6.2f} {speed:>7}  {notes}")
        if name == "paper" and 160 in args.sizes:
            model.pose.appearance.channels_last = False
            t = time_forward(model, 1, 160, n_points, False, args.warmup, args.repeats)
            model.pose.appearance.channels_last = True
            print(f"{name:<8} {160:>4}² {n_points:>5} {'fp32':<5} {'':>6} {t:>8.1f} {'':>11} {'':>6} {'':>7}  "
                  f"NCHW layout (channels_last off), for comparison")
    if not args.no_small:
        cfg = ModelConfig.small(n_objects=6)
        t = time_train_step(cfg, 8, 120, 500, 500, 1, 3)
        print(f"small preset training step (forward + loss + backward + Adam), 8 objects, 120² crops, 500 points, "
              f"500 model points, half symmetric: {t:.0f} ms ({t / 8:.0f} ms per object)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
