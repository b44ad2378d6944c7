"""``generate``: a seeded synthetic sequence as a catalogue plus a lazy stream of frames.

Random streams (numpy ``SeedSequence(cfg.seed, spawn_key=...)``, never the global RNG):
(0,) object choice, (1,) layout and motion, (2,) camera path, (3,) room and light,
(4, i) per-frame sensor noise of frame i. Frame i therefore depends only on the config
and i, not on which frames were consumed before it.
"""
from __future__ import annotations

from typing import Iterator

import numpy as np

from ..catalogue import Catalogue
from ..frame import Frame, GroundTruth, ObjectPose
from ..transforms import invert_T
from .camera_path import camera_path
from .config import SynthConfig, SynthConfigError
from .depth_noise import kinect_depth
from .objects import OBJECT_NAMES, object_model, procedural_catalogue
from .render import Renderer, intrinsics, random_light
from .room import random_room
from .scene import Layout, random_layout

__all__ = ["generate", "FRAME_ID"]

FRAME_ID = "camera_color_optical_frame"


def _rng(cfg: SynthConfig, *key: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(cfg.seed, spawn_key=key))


def _scene_radius(layout: Layout, centre: np.ndarray) -> float:
    """Radius (metres) about ``centre`` of the xy disc the objects can ever occupy."""
    r = 0.0
    for p in layout.placements:
        reach = np.linalg.norm(p.model.footprint, axis=1).max() + float(np.hypot(*p.amp_xy))
        r = max(r, float(np.hypot(p.x - centre[0], p.y - centre[1])) + reach)
    return r


def generate(cfg: SynthConfig) -> tuple[Catalogue, Iterator[Frame]]:
    """The scene's catalogue (only the objects in the scene, with their fixed indices) and a
    lazy iterator over ``cfg.frames`` frames. Scene, layout and camera path are built here,
    so invalid configs fail at this call; each frame is rendered when it is asked for."""
    if not isinstance(cfg, SynthConfig):
        raise SynthConfigError(f"generate: expected a SynthConfig, got {type(cfg).__name__}")
    cfg.validate()
    if cfg.objects is None:
        pick = _rng(cfg, 0)
        n = int(pick.integers(3, 7))
        names = [OBJECT_NAMES[k] for k in sorted(pick.permutation(len(OBJECT_NAMES))[:n])]
    else:
        names = sorted(cfg.objects, key=OBJECT_NAMES.index)
    models = [object_model(n) for n in names]
    layout = random_layout(_rng(cfg, 1), models, moving=cfg.motion == "moving")
    centre = layout.centre
    T_world_cams = camera_path(cfg.camera, _rng(cfg, 2), cfg.frames, cfg.fps, centre)
    rs = _rng(cfg, 3)
    room, light = random_room(rs), random_light(rs)
    K = intrinsics(cfg.width, cfg.height)
    renderer = Renderer(models, room, light, K, cfg.width, cfg.height, centre, _scene_radius(layout, centre))
    return procedural_catalogue(names), _frames(cfg, layout, renderer, T_world_cams, K)


def _frames(cfg: SynthConfig, layout: Layout, renderer: Renderer, T_world_cams: np.ndarray,
            K: np.ndarray) -> Iterator[Frame]:
    for i in range(cfg.frames):
        t_s = i / cfg.fps
        T_world_cam = T_world_cams[i].copy()
        T_world_objs = layout.poses(t_s)
        rng = _rng(cfg, 4, i)
        rgb, z_true, label = renderer.render(T_world_cam, T_world_objs, rng)
        depth = kinect_depth(z_true, K[0, 0], rng)
        T_cam_world = invert_T(T_world_cam)
        gt = GroundTruth([ObjectPose(p.model.name, T_cam_world @ T, instance_id=p.model.name)
                          for p, T in zip(layout.placements, T_world_objs)], label, T_world_cam)
        yield Frame(index=i, stamp_ns=cfg.start_stamp_ns + int(round(i * 1e9 / cfg.fps)), rgb=rgb, depth=depth,
                    K=K.copy(), frame_id=FRAME_ID, gt=gt)
