"""Training of the CSA6D pose network and its refiner (``csa6d train``).

    from csa6d.training_config import TrainConfig
    from csa6d.train import train
    result = train(TrainConfig.from_toml("configs/train-demo.toml"))

What one run does:

* Builds the training and validation :class:`csa6d.datasets.ObjectDataset` from the
  configured sources (before any training, so a bad path fails first).
* True mini-batches: each epoch the samples are bucketed by crop size (crop sides are
  multiples of 40 px, so there are few sizes), shuffled with the run seed and the epoch,
  cut into batches of ``run.batch_size``; one appearance forward per batch.
* Adam on the pose network; loss of the parent design (point matching weighted by
  confidence, − w·log c). Once the validation distance falls below ``optim.decay_margin``,
  lr and w are multiplied by ``optim.decay_factor`` (once). A model with a refiner
  switches to the refiner stage (pose network frozen, refiner trained for
  ``optim.refine_iterations`` iterations per sample) once it falls below
  ``optim.refine_margin`` or at ``optim.refine_epoch``.
* CUDA: mixed precision (torch.autocast float16 + GradScaler) when ``run.amp``.
* torchrun: with WORLD_SIZE > 1 the process group is initialised from the environment,
  the models are wrapped in DistributedDataParallel, the batches are split with a
  DistributedSampler, validation is all-reduced, and only rank 0 logs and writes files.
* Every epoch: validation on held-out data (mean distance of the most confident hypothesis
  — after refinement in the refiner stage — ADD, or ADD-S for symmetric objects), a CSV row
  (``log.csv``; TensorBoard too when installed), ``last.pt`` (a weights-only checkpoint
  :class:`csa6d.inference.Estimator` loads), ``best.pt`` (lowest validation distance,
  also copied to ``run.export``) and ``state.pt`` (optimiser, scaler and RNG states) for
  ``resume=True``.
* Deterministic for a given seed on one device (same samples, augmentation and dropout).
"""
from __future__ import annotations

import contextlib
import csv
import logging
import math
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from .errors import CSA6DError
from .training_config import TrainConfig, TrainConfigError

__all__ = ["TrainError", "TrainResult", "build_datasets", "make_batches", "collate", "train", "validate",
           "LOG_FIELDS"]

log = logging.getLogger(__name__)

LOG_FIELDS = ["epoch", "stage", "lr", "w", "train_loss", "train_dis", "val_dis", "val_samples", "train_samples",
              "seconds", "utc"]


class TrainError(CSA6DError):
    """Training cannot start or continue (the message says why)."""


@dataclass
class TrainResult:
    out_dir: str
    epochs_done: int
    best_val_dis: float
    last_val_dis: float
    history: list = field(default_factory=list)
    best_checkpoint: str = ""


# --- data ------------------------------------------------------------------------------------------

def build_datasets(cfg: TrainConfig, progress: bool = False):
    """(train ObjectDataset, val ObjectDataset or None, catalogue) from the config."""
    from .datasets import ObjectDataset, build_source, merge_catalogues
    if not cfg.data.train:
        raise TrainConfigError("data.train: no training source configured ([[data.train]])")
    train_src = [build_source(s) for s in cfg.data.train]
    val_src = [build_source(s) for s in cfg.data.val]
    catalogue = merge_catalogues([s.catalogue for s in train_src], cfg.data.objects)
    if len(catalogue) != cfg.model.n_objects:
        raise TrainConfigError(f"model.n_objects = {cfg.model.n_objects} but the training data has "
                               f"{len(catalogue)} objects ({', '.join(catalogue.names)}); set model.n_objects "
                               f"or data.objects")
    common = dict(n_points=cfg.model.n_points, n_model_points=cfg.data.n_model_points, min_pixels=cfg.data.min_pixels,
                  colour_range=cfg.model.colour_range, sampling=cfg.data.sampling, progress=progress,
                  focal_px=cfg.model.focal_px)
    train_ds = ObjectDataset(train_src, catalogue, augment=cfg.augment, desc="train data", **common)
    val_ds = ObjectDataset(val_src, catalogue, augment=None, desc="val data", **common) if val_src else None
    return train_ds, val_ds, catalogue


def make_batches(ds, batch_size: int, rng: np.random.Generator, indices: Optional[Sequence[int]] = None,
                 shuffle: bool = True) -> list[list[int]]:
    """Indices bucketed by crop shape, cut into batches of at most ``batch_size``, shuffled."""
    idx = np.arange(len(ds)) if indices is None else np.asarray(indices)
    if shuffle:
        idx = rng.permutation(idx)
    buckets: dict[tuple, list[int]] = {}
    for i in idx:
        buckets.setdefault(tuple(ds.crop_shape(int(i))), []).append(int(i))
    batches = [b[k:k + batch_size] for b in buckets.values() for k in range(0, len(b), batch_size)]
    if shuffle:
        batches = [batches[k] for k in rng.permutation(len(batches))]
    return batches


def collate(samples, device):
    """TrainSamples of one crop shape -> dict of tensors on ``device``."""
    import torch
    shapes = {s.rgb.shape for s in samples}
    as_t = lambda a: torch.from_numpy(np.ascontiguousarray(a)).to(device)   # noqa: E731
    rgb = as_t(np.stack([s.rgb for s in samples])) if len(shapes) == 1 else [as_t(s.rgb) for s in samples]
    return {
        "rgb": rgb,
        "points": as_t(np.stack([s.points for s in samples])),
        "choose": as_t(np.stack([s.choose for s in samples])),
        "model_points": as_t(np.stack([s.model_points for s in samples])),
        "target": as_t(np.stack([s.target for s in samples])),
        "obj": torch.tensor([s.obj for s in samples], dtype=torch.long, device=device),
        "symmetric": torch.tensor([s.symmetric for s in samples], dtype=torch.bool, device=device),
    }


# --- distributed ------------------------------------------------------------------------------------

@dataclass
class _Dist:
    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def main(self) -> bool:
        return self.rank == 0


def _init_distributed(device_kind: str) -> _Dist:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return _Dist()
    import torch.distributed as dist
    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if device_kind == "cuda" else "gloo")
    return _Dist(dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", "0")))


def _device(cfg: TrainConfig, d: _Dist):
    import torch
    kind = cfg.run.device
    if kind == "auto":
        kind = "cuda" if torch.cuda.is_available() else "cpu"
    if kind == "cuda":
        if not torch.cuda.is_available():
            raise TrainError("run.device = cuda but CUDA is not available")
        torch.cuda.set_device(d.local_rank)
        return torch.device("cuda", d.local_rank)
    return torch.device("cpu")


# --- steps ------------------------------------------------------------------------------------------

def _pose_step(pose, b, w, amp_ctx):
    from .loss import pose_loss
    with amp_ctx():
        out = pose(b["rgb"], b["points"], b["choose"], b["obj"])
    return out, pose_loss(out.quat_wxyz.float(), out.trans.float(), out.conf.float(), b["model_points"],
                          b["target"], b["symmetric"], w=w)


def _refine_iterations(refiner, out, b, iterations, amp_ctx, backward=None):
    """Refiner iterations from the most confident hypothesis; returns the final (B,) distance.
    ``backward(loss)`` is called after each iteration when training (DenseFusion style)."""
    from .loss import refiner_loss, select_best, to_pose_frame
    q, t, _, _ = select_best(out.quat_wxyz.detach().float(), out.trans.detach().float(), out.conf.detach().float())
    points = to_pose_frame(b["points"], q, t)
    target = to_pose_frame(b["target"], q, t)
    emb = out.emb.detach()
    dis = None
    for _ in range(iterations):
        with amp_ctx():
            dq, dt = refiner(points, emb, b["obj"])
        step = refiner_loss(dq.float(), dt.float(), b["model_points"], target, points, b["symmetric"])
        if backward is not None:
            backward(step.loss)
        points, target, dis = step.points, step.target, step.dis.detach()
    return dis


def validate(model, ds, batch_size: int, device, refine_iterations: int = 0, max_samples: int = 0,
             seed: int = 12345, dist_info: Optional[_Dist] = None) -> tuple[float, int]:
    """Mean distance (metres) of the most confident hypothesis (after ``refine_iterations``
    refiner iterations) over ``ds`` without augmentation; returns (mean, samples)."""
    import torch
    from .loss import pose_loss
    d = dist_info or _Dist()
    rng = np.random.default_rng(seed)
    idx = np.arange(len(ds))
    if max_samples and len(idx) > max_samples:
        idx = np.sort(rng.choice(idx, max_samples, replace=False))
    batches = make_batches(ds, batch_size, rng, idx, shuffle=False)[d.rank::d.world]
    total, n = 0.0, 0
    was_training = model.training
    model.eval()
    with torch.no_grad():
        for bi in batches:
            b = collate([ds.sample(i, rng, augment=False) for i in bi], device)
            out = model.pose(b["rgb"], b["points"], b["choose"], b["obj"])
            res = pose_loss(out.quat_wxyz.float(), out.trans.float(), out.conf.float(), b["model_points"],
                            b["target"], b["symmetric"])
            dis = res.best_dis
            if refine_iterations and model.refiner is not None:
                dis = _refine_iterations(model.refiner, out, b, refine_iterations, contextlib.nullcontext)
            total += float(dis.sum())
            n += len(bi)
    if d.world > 1:
        import torch.distributed as dist
        t = torch.tensor([total, float(n)], dtype=torch.float64, device=device)
        dist.all_reduce(t)
        total, n = float(t[0]), int(t[1])
    model.train(was_training)
    return (total / n if n else float("nan")), n


# --- the run ----------------------------------------------------------------------------------------

def _seed_all(seed: int) -> None:
    import random
    import torch
    random.seed(seed)
    np.random.seed(seed % (2 ** 32))
    torch.manual_seed(seed)


def train(cfg: TrainConfig, resume: bool = False) -> TrainResult:
    """Run (or with ``resume``, continue) a training run; see the module doc."""
    import torch
    threads = torch.get_num_threads()
    if cfg.run.threads:
        torch.set_num_threads(cfg.run.threads)
    try:
        return _train(cfg, resume)
    finally:
        torch.set_num_threads(threads)


def _train(cfg: TrainConfig, resume: bool) -> TrainResult:
    import torch
    from tqdm import tqdm
    from .network import build_model
    out_dir = Path(cfg.run.out_dir)
    state_path = out_dir / "state.pt"
    if resume and not state_path.is_file():
        raise TrainError(f"--resume: no {state_path} to resume from")
    d = _init_distributed("cuda" if cfg.run.device == "cuda" or (cfg.run.device == "auto" and torch.cuda.is_available())
                          else "cpu")
    device = _device(cfg, d)
    _seed_all(cfg.run.seed + d.rank)
    train_ds, val_ds, catalogue = build_datasets(cfg, progress=cfg.run.progress and d.main)
    if d.main:
        log.info("training on %d samples from %d frames, validating on %d", len(train_ds), train_ds.n_frames,
                 len(val_ds) if val_ds else 0)
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "config.toml").write_text(cfg.to_toml())

    model = build_model(cfg.model).to(device)
    use_amp = device.type == "cuda" and cfg.run.amp
    amp_ctx = (lambda: torch.autocast(device_type="cuda", dtype=torch.float16)) if use_amp else contextlib.nullcontext
    scaler = torch.amp.GradScaler("cuda", enabled=use_amp)
    opt_pose = torch.optim.Adam(model.pose.parameters(), lr=cfg.optim.lr, weight_decay=cfg.optim.weight_decay)
    opt_ref = torch.optim.Adam(model.refiner.parameters(), lr=cfg.optim.lr, weight_decay=cfg.optim.weight_decay) \
        if model.refiner is not None else None
    st = {"epoch": 0, "lr": cfg.optim.lr, "w": cfg.optim.weight, "decayed": False, "refine": False,
          "best": math.inf, "history": [], "step": 0}
    if cfg.run.init and not resume:
        _init_weights(model, cfg.run.init, device)
    if resume:
        saved = torch.load(state_path, map_location=device, weights_only=True)
        model.load_state_dict(saved["model"])
        opt_pose.load_state_dict(saved["opt_pose"])
        if opt_ref is not None and saved.get("opt_ref") is not None:
            opt_ref.load_state_dict(saved["opt_ref"])
        if saved.get("scaler"):
            scaler.load_state_dict(saved["scaler"])
        st.update(saved["train"])
        torch.set_rng_state(saved["torch_rng"])
        last = st["history"][-1] if st["history"] else None
        if last is not None and not st["decayed"]:
            # a margin changed on resume applies to the last validation at once
            monitor = last["val_dis"] if not math.isnan(last["val_dis"]) else last["train_dis"]
            if monitor < cfg.optim.decay_margin:
                st["decayed"] = True
                st["lr"] *= cfg.optim.decay_factor
                st["w"] *= cfg.optim.decay_factor
        if d.main:
            log.info("resuming after epoch %d (best val %.4f m, lr %.2e, w %.4f)", st["epoch"], st["best"],
                     st["lr"], st["w"])

    pose_net, refiner = model.pose, model.refiner
    if d.world > 1:
        from torch.nn.parallel import DistributedDataParallel as DDP
        ids = [device.index] if device.type == "cuda" else None
        pose_net = DDP(model.pose, device_ids=ids)
        if refiner is not None:
            refiner = DDP(model.refiner, device_ids=ids)

    writer = None
    if d.main and cfg.run.tensorboard:
        try:
            from torch.utils.tensorboard import SummaryWriter
            writer = SummaryWriter(str(out_dir / "tb"))
        except Exception:   # tensorboard not installed
            writer = None
    log_path = out_dir / "log.csv"
    if d.main and not (resume and log_path.exists()):
        with open(log_path, "w", newline="") as fh:
            csv.writer(fh).writerow(LOG_FIELDS)

    last_val = st["history"][-1]["val_dis"] if st["history"] else math.nan
    for epoch in range(st["epoch"] + 1, cfg.run.epochs + 1):
        t0 = time.time()
        if model.refiner is not None and not st["refine"] and 0 <= cfg.optim.refine_epoch < epoch:
            st["refine"] = True
            st["best"] = math.inf       # distances after refinement are not comparable: restart "best"
        refine = st["refine"]
        for opt in (opt_pose, opt_ref):
            if opt is not None:
                for g in opt.param_groups:
                    g["lr"] = st["lr"]
        rng = np.random.default_rng(np.random.SeedSequence(cfg.run.seed, spawn_key=(epoch,)))
        idx = None
        if cfg.run.epoch_samples and cfg.run.epoch_samples < len(train_ds):
            idx = rng.choice(len(train_ds), cfg.run.epoch_samples, replace=False)
        batches = make_batches(train_ds, cfg.run.batch_size, rng, idx)
        if d.world > 1:
            from torch.utils.data import DistributedSampler
            sampler = DistributedSampler(range(len(batches)), num_replicas=d.world, rank=d.rank, shuffle=True,
                                         seed=cfg.run.seed, drop_last=True)
            sampler.set_epoch(epoch)
            batches = [batches[k] for k in sampler]
        aug_rng = np.random.default_rng(np.random.SeedSequence(cfg.run.seed, spawn_key=(epoch, d.rank, 1)))
        model.train()
        if refine:
            model.pose.eval()    # frozen: dropout off, as the reference does in its refine stage
        sum_loss = sum_dis = 0.0
        n_samples = 0
        bar = tqdm(batches, desc=f"epoch {epoch}/{cfg.run.epochs}" + (" [refine]" if refine else ""), unit="batch",
                   disable=not (cfg.run.progress and d.main), dynamic_ncols=True)
        for bi in bar:
            b = collate([train_ds.sample(i, aug_rng) for i in bi], device)
            if not refine:
                opt_pose.zero_grad(set_to_none=True)
                out, res = _pose_step(pose_net, b, st["w"], amp_ctx)
                scaler.scale(res.loss).backward()
                if cfg.optim.grad_clip > 0:
                    scaler.unscale_(opt_pose)
                    torch.nn.utils.clip_grad_norm_(model.pose.parameters(), cfg.optim.grad_clip)
                scaler.step(opt_pose)
                scaler.update()
                loss_v, dis = float(res.loss.detach()), res.best_dis
            else:
                with torch.no_grad():
                    out, res = _pose_step(pose_net, b, st["w"], amp_ctx)
                opt_ref.zero_grad(set_to_none=True)
                losses = []

                def backward(loss):
                    losses.append(float(loss.detach()))
                    scaler.scale(loss).backward()
                dis = _refine_iterations(refiner, out, b, cfg.optim.refine_iterations, amp_ctx, backward)
                scaler.step(opt_ref)
                scaler.update()
                loss_v = float(np.mean(losses))
            n = len(bi)
            sum_loss += loss_v * n
            sum_dis += float(dis.sum())
            n_samples += n
            st["step"] += 1
            bar.set_postfix(loss=f"{sum_loss / n_samples:.4f}", dis=f"{sum_dis / n_samples:.4f}",
                            val=f"{last_val:.4f}")
            if cfg.run.max_steps and st["step"] >= cfg.run.max_steps:
                break
        bar.close()
        val_dis, val_n = math.nan, 0
        ref_iters = cfg.optim.refine_iterations if refine else 0
        if val_ds is not None:
            val_dis, val_n = validate(model, val_ds, cfg.run.batch_size, device, ref_iters, cfg.run.val_samples,
                                      dist_info=d)
        last_val = val_dis
        row = {"epoch": epoch, "stage": "refine" if refine else "pose", "lr": st["lr"], "w": st["w"],
               "train_loss": sum_loss / max(1, n_samples), "train_dis": sum_dis / max(1, n_samples),
               "val_dis": val_dis, "val_samples": val_n, "train_samples": n_samples,
               "seconds": round(time.time() - t0, 1), "utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
        st["history"].append(row)
        # schedule (parent design): decay once below decay_margin; refiner stage below refine_margin
        monitor = val_dis if not math.isnan(val_dis) else row["train_dis"]
        improved = monitor < st["best"]
        if improved:
            st["best"] = monitor
        if not st["decayed"] and monitor < cfg.optim.decay_margin:
            st["decayed"] = True
            st["lr"] *= cfg.optim.decay_factor
            st["w"] *= cfg.optim.decay_factor
        if model.refiner is not None and not st["refine"] and monitor < cfg.optim.refine_margin:
            st["refine"] = True
            st["best"] = math.inf       # distances after refinement are not comparable: restart "best"
        st["epoch"] = epoch
        if d.main:
            _write_epoch(cfg, out_dir, model, catalogue, st, row, improved, scaler, opt_pose, opt_ref, writer)
            log.info("epoch %d: loss %.4f train dis %.4f val dis %.4f (%s)", epoch, row["train_loss"],
                     row["train_dis"], val_dis, row["stage"])
        if cfg.run.max_steps and st["step"] >= cfg.run.max_steps:
            break
    if writer is not None:
        writer.close()
    if d.world > 1:
        import torch.distributed as dist
        dist.barrier()
    best = out_dir / "best.pt"
    return TrainResult(str(out_dir), st["epoch"], st["best"], last_val, st["history"],
                       str(best) if best.exists() else "")


def _write_epoch(cfg, out_dir: Path, model, catalogue, st, row, improved, scaler, opt_pose, opt_ref, writer):
    import torch
    from .checkpoint import save_checkpoint
    extra = {"trained_by": "csa6d train", "epoch": row["epoch"], "stage": row["stage"],
             "val_dis_m": None if math.isnan(row["val_dis"]) else float(row["val_dis"]),
             "train_dis_m": float(row["train_dis"]), "config_toml": cfg.to_toml(),
             "refine_iterations": cfg.optim.refine_iterations if (model.refiner is not None and
                                                                   row["stage"] == "refine") else 0}
    save_checkpoint(out_dir / "last.pt", model, cfg.model, catalogue, extra)
    if improved:
        shutil.copyfile(out_dir / "last.pt", out_dir / "best.pt")
        if cfg.run.export:
            Path(cfg.run.export).parent.mkdir(parents=True, exist_ok=True)
            tmp = Path(cfg.run.export + ".tmp")
            shutil.copyfile(out_dir / "best.pt", tmp)
            tmp.replace(cfg.run.export)
    state = {"model": {k: v.detach().cpu() for k, v in model.state_dict().items()},
             "opt_pose": opt_pose.state_dict(), "opt_ref": opt_ref.state_dict() if opt_ref is not None else None,
             "scaler": scaler.state_dict() if scaler.is_enabled() else {},
             "train": {k: (_plain_row(v) if k == "history" else v) for k, v in st.items()},
             "torch_rng": torch.get_rng_state()}
    tmp = out_dir / "state.pt.tmp"
    torch.save(state, tmp)
    tmp.replace(out_dir / "state.pt")
    with open(out_dir / "log.csv", "a", newline="") as fh:
        csv.writer(fh).writerow([row[k] for k in LOG_FIELDS])
    if writer is not None:
        for k in ("train_loss", "train_dis", "val_dis", "lr", "w"):
            writer.add_scalar(k, row[k], row["epoch"])


def _init_weights(model, path: str, device) -> None:
    """Start from the weights of a checkpoint (e.g. a trained pose network before adding the
    refiner): tensors with matching names and shapes are copied, the rest stay random."""
    import torch
    from .errors import CheckpointError
    try:
        ck = torch.load(path, map_location=device, weights_only=True)
    except FileNotFoundError:
        raise TrainError(f"run.init: no checkpoint {path}") from None
    except Exception as e:
        raise CheckpointError(f"run.init: {path}: not a weights-only checkpoint ({e})") from None
    state = ck.get("state_dict", ck) if isinstance(ck, dict) else {}
    own = model.state_dict()
    take = {k: v for k, v in state.items() if k in own and own[k].shape == v.shape}
    if not take:
        raise TrainError(f"run.init: {path} has no weights matching this model")
    own.update(take)
    model.load_state_dict(own)
    log.info("initialised %d of %d tensors from %s", len(take), len(own), path)


def _plain_row(history):
    return [{k: (float(v) if isinstance(v, (np.floating,)) else v) for k, v in r.items()} for r in history]
