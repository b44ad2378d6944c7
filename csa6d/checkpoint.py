"""Checkpoints: weights, the model config, the object catalogue and free-form training info.

A checkpoint is a ``torch.save``'d dict of plain types only, so it loads with
``torch.load(..., weights_only=True)``::

    {"format": "csa6d-checkpoint", "version": 1,
     "state_dict": {name: tensor},
     "model_config": ModelConfig.to_dict(),
     "catalogue": {"metadata": Catalogue.metadata() (JSON strings: names, indices, diameters,
                                                     symmetries),
                   "points": {name: (M, 3) float32 tensor, metres, model frame}},
     "extra": {...}}      # str keys; str / int / float / bool / None / lists / dicts / tensors

The model's object slot k is the k-th object of the catalogue in ascending catalogue index.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional, Sequence

import numpy as np

from recordings.catalogue import Catalogue
from recordings.errors import CatalogueError

from .config import ModelConfig
from .errors import CheckpointError, ConfigError

__all__ = ["FORMAT", "VERSION", "Checkpoint", "save_checkpoint", "load_checkpoint", "config_differences"]

FORMAT = "csa6d-checkpoint"
VERSION = 1


@dataclass
class Checkpoint:
    """A loaded checkpoint: the model (eval mode, on the requested device), its config, the
    catalogue (with evaluation points where stored) and the free-form ``extra`` dict."""
    model: Any
    config: ModelConfig
    catalogue: Catalogue
    extra: dict = field(default_factory=dict)
    path: Optional[str] = None


def _plain(value: Any, where: str) -> Any:
    """Check / convert a value to what the weights-only unpickler accepts."""
    import torch
    if value is None or isinstance(value, (bool, int, float, str, torch.Tensor)):
        return value
    if isinstance(value, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(value))
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (list, tuple)):
        return [_plain(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, dict):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise CheckpointError(f"{where}: key {k!r} is not a string")
            out[k] = _plain(v, f"{where}.{k}")
        return out
    raise CheckpointError(f"{where}: {type(value).__name__} cannot be stored in a weights-only checkpoint")


def config_differences(a: ModelConfig, b: ModelConfig) -> list[str]:
    """Field-by-field differences 'name: a != b'."""
    return [f"{f.name}: {getattr(a, f.name)!r} != {getattr(b, f.name)!r}"
            for f in dataclasses.fields(ModelConfig) if getattr(a, f.name) != getattr(b, f.name)]


def save_checkpoint(path: "str | Path", model, cfg: ModelConfig, catalogue: Catalogue,
                    extra: Optional[dict] = None) -> None:
    """Write a checkpoint. Refuses a catalogue whose size differs from ``cfg.n_objects`` or a
    model built from another config."""
    import torch
    if len(catalogue) != cfg.n_objects:
        raise CheckpointError(f"catalogue has {len(catalogue)} objects but the model config has "
                              f"n_objects={cfg.n_objects}")
    model_cfg = getattr(model, "config", None)
    if model_cfg is not None and model_cfg != cfg:
        raise CheckpointError("model was built from another config: " + "; ".join(config_differences(model_cfg, cfg)))
    points = {o.name: torch.as_tensor(np.asarray(o.points, np.float32)) for o in catalogue if o.points is not None}
    payload = {
        "format": FORMAT,
        "version": VERSION,
        "state_dict": {k: v.detach().cpu().clone() for k, v in model.state_dict().items()},
        "model_config": cfg.to_dict(),
        "catalogue": {"metadata": dict(catalogue.metadata()), "points": points},
        "extra": _plain(dict(extra or {}), "extra"),
    }
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(payload, tmp)
    tmp.replace(path)


def load_checkpoint(path: "str | Path", device: str = "cpu", *, expect_names: Optional[Sequence[str]] = None,
                    expect_config: Optional[ModelConfig] = None) -> Checkpoint:
    """Read a checkpoint with ``weights_only=True`` and rebuild the model in eval mode.

    ``expect_names`` / ``expect_config``: refuse a checkpoint for other objects (order
    matters: it is the slot order) or another configuration. Missing, unexpected or
    wrongly-shaped weights are refused, naming them.
    """
    import torch
    from .network import build_model
    try:
        ck = torch.load(path, map_location=device, weights_only=True)
    except FileNotFoundError:
        raise CheckpointError(f"{path}: no such checkpoint") from None
    except Exception as e:  # unpickling errors of all kinds
        raise CheckpointError(f"{path}: not a readable weights-only checkpoint ({type(e).__name__}: {e})") from None
    if not isinstance(ck, dict) or ck.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a {FORMAT} file")
    if ck.get("version") != VERSION:
        raise CheckpointError(f"{path}: checkpoint version {ck.get('version')!r}, this code reads {VERSION}")
    for key in ("state_dict", "model_config", "catalogue"):
        if key not in ck:
            raise CheckpointError(f"{path}: checkpoint has no {key!r}")
    try:
        cfg = ModelConfig.from_dict(ck["model_config"], path="model_config")
    except ConfigError as e:
        raise CheckpointError(f"{path}: {e}") from None
    try:
        catalogue = Catalogue.from_metadata(ck["catalogue"]["metadata"])
    except (CatalogueError, KeyError, TypeError) as e:
        raise CheckpointError(f"{path}: bad catalogue: {e}") from None
    for name, pts in ck["catalogue"].get("points", {}).items():
        if name in catalogue:
            catalogue.by_name(name).points = pts.cpu().numpy().astype(np.float32)
    if len(catalogue) != cfg.n_objects:
        raise CheckpointError(f"{path}: catalogue has {len(catalogue)} objects, config n_objects={cfg.n_objects}")
    if expect_names is not None and list(expect_names) != catalogue.names:
        raise CheckpointError(f"{path}: checkpoint is for objects [{', '.join(catalogue.names)}], "
                              f"expected [{', '.join(expect_names)}]")
    if expect_config is not None and expect_config != cfg:
        raise CheckpointError(f"{path}: config differs: " + "; ".join(config_differences(cfg, expect_config)))
    model = build_model(cfg)
    _load_state(model, ck["state_dict"], path)
    model.to(device).eval()
    return Checkpoint(model, cfg, catalogue, dict(ck.get("extra", {})), str(path))


def _load_state(model, state: dict, path) -> None:
    own = model.state_dict()
    missing = [k for k in own if k not in state]
    unexpected = [k for k in state if k not in own]
    if missing or unexpected:
        parts = []
        if missing:
            parts.append(f"missing keys {_short(missing)}")
        if unexpected:
            parts.append(f"unexpected keys {_short(unexpected)}")
        raise CheckpointError(f"{path}: weights do not match the config: " + "; ".join(parts))
    bad = [f"{k} {tuple(state[k].shape)} != {tuple(v.shape)}" for k, v in own.items() if state[k].shape != v.shape]
    if bad:
        raise CheckpointError(f"{path}: weight shapes do not match the config: {_short(bad)}")
    model.load_state_dict(state, strict=True)


def _short(items: list[str], n: int = 5) -> str:
    return ", ".join(items[:n]) + (f" and {len(items) - n} more" if len(items) > n else "")
