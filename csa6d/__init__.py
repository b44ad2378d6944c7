"""CSA6D: channel-spatial attention dense-fusion network for per-frame 6D object pose.

Modules (importing this package does not import torch):

* :mod:`csa6d.config` — :class:`ModelConfig` (presets "paper" and "small").
* :mod:`csa6d.backbone`, :mod:`csa6d.attention`, :mod:`csa6d.network` — the network (torch).
* :mod:`csa6d.crops` — crop boxes, back-projection, point sampling (numpy).
* :mod:`csa6d.loss` — point-matching loss, refiner loss, pose selection (torch).
* :mod:`csa6d.checkpoint` — save / load checkpoints (weights-only).
* :mod:`csa6d.inference` — :class:`Estimator`: masks of a frame in, poses out.
* :mod:`csa6d.summary` — per-part parameter counts.

Quaternions are (w, x, y, z); poses are 4x4 ``T_cam_obj`` in metres.
"""
from .config import ModelConfig, PRESETS
from .errors import CSA6DError

__all__ = ["ModelConfig", "PRESETS", "CSA6DError"]
