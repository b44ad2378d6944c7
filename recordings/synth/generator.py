"""``generate``: a seeded synthetic sequence as a catalogue plus a lazy stream of frames.

Random streams (numpy ``SeedSequence(cfg.seed, spawn_key=...)``, never the global RNG):
(0,) object choice, (1,) layout and motion, (2,) camera path, (3,) room and light,
(4, i) per-frame sensor noise of frame i, (5) appearance of untextured meshes, (6)
distractors, (7) white balance, (8) flat clutter. Frame i therefore depends only on the config
and i, not on which frames were consumed before it.
"""
from __future__ import annotations

from dataclasses import replace
from typing import Iterator

import cv2
import numpy as np

from ..catalogue import Catalogue
from ..frame import Frame, GroundTruth, ObjectPose
from geometry.transforms import invert_T
from .camera_path import camera_path
from .config import SynthConfig, SynthConfigError
from .depth_noise import kinect_depth
from .meshes import load_colour_prior, load_mesh_set, random_appearance
from .objects import FLAT_PATTERNS, OBJECT_NAMES, flat_clutter, object_model, procedural_catalogue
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
        reach = np.linalg.norm(p.rest_footprint, axis=1).max() + float(np.hypot(*p.amp_xy))
        r = max(r, float(np.hypot(p.x - centre[0], p.y - centre[1])) + reach)
    return r


def generate(cfg: SynthConfig) -> tuple[Catalogue, Iterator[Frame]]:
    """The scene's catalogue (only the objects in the scene, with their fixed indices) and a
    lazy iterator over ``cfg.frames`` frames. Scene, layout and camera path are built here,
    so invalid configs fail at this call; each frame is rendered when it is asked for."""
    if not isinstance(cfg, SynthConfig):
        raise SynthConfigError(f"generate: expected a SynthConfig, got {type(cfg).__name__}")
    if cfg.models is not None:
        catalogue, models = _mesh_models(cfg)
    else:
        if cfg.objects is None:
            pick = _rng(cfg, 0)
            n = int(pick.integers(3, 7))
            names = [OBJECT_NAMES[k] for k in sorted(pick.permutation(len(OBJECT_NAMES))[:n])]
        else:
            names = sorted(cfg.objects, key=OBJECT_NAMES.index)
        models = [object_model(n) for n in names]
        catalogue = procedural_catalogue(names)
        models += _distractors(cfg, cfg.distractors or 0) + _flat_clutter(cfg)
    layout = _layout(cfg, models)
    models = [p.model for p in layout.placements]      # the renderer takes the layout's order
    centre = layout.centre
    T_world_cams = camera_path(cfg.camera, _rng(cfg, 2), cfg.frames, cfg.fps, centre)
    rs = _rng(cfg, 3)
    room, light = random_room(rs), random_light(rs)
    K = intrinsics(cfg.width, cfg.height)
    renderer = Renderer(models, room, light, K, cfg.width, cfg.height, centre, _scene_radius(layout, centre))
    return catalogue, _frames(cfg, layout, renderer, T_world_cams, K)


def _layout(cfg: SynthConfig, models: list) -> Layout:
    """A layout of ``models``; where the table is too crowded, distractors are dropped one by one."""
    while True:
        try:
            return random_layout(_rng(cfg, 1), models, moving=cfg.motion == "moving")
        except SynthConfigError:
            if not models or models[-1].index != 0:
                raise
            models = models[:-1]


_DISTRACTOR_SHAPES = ("box", "can", "bowl", "block", "mug")


def _distractors(cfg: SynthConfig, n: int) -> list:
    """``n`` uncatalogued clutter objects (label 0): procedural shapes in random colours."""
    rs = _rng(cfg, 6)
    return [replace(random_appearance(object_model(str(rs.choice(_DISTRACTOR_SHAPES))), rs), index=0,
                    name=f"distractor_{k}") for k in range(n)]


def _flat_clutter(cfg: SynthConfig) -> list:
    """0 .. ``cfg.flat_clutter`` uncatalogued flat slabs (label 0): keyboards, books, mats."""
    if cfg.flat_clutter <= 0:
        return []
    rs = _rng(cfg, 8)
    out = []
    for k in range(int(rs.integers(0, cfg.flat_clutter + 1))):
        sx = rs.uniform(0.12, 0.45)
        size = (sx, rs.uniform(0.06, min(0.2, sx)), rs.uniform(0.012, 0.04))
        pattern = str(rs.choice(FLAT_PATTERNS, p=(0.4, 0.3, 0.3)))
        out.append(flat_clutter(size, pattern, rs, name=f"flat_{k}"))
    return out


def _mesh_models(cfg: SynthConfig):
    """(catalogue of the whole models folder, models of this scene incl. distractors)."""
    mesh_set = load_mesh_set(cfg.models)
    names = mesh_set.names
    if cfg.objects is None:
        pick = _rng(cfg, 0)
        n = int(pick.integers(3, min(7, len(names)) + 1)) if len(names) >= 3 else len(names)
        chosen = [names[k] for k in sorted(pick.permutation(len(names))[:n])]
    else:
        unknown = [o for o in cfg.objects if o not in names]
        if unknown:
            raise SynthConfigError(f"SynthConfig.objects: {', '.join(map(repr, unknown))} not in {mesh_set.root} "
                                   f"(its objects: {', '.join(names)})")
        chosen = sorted(cfg.objects, key=names.index)
    prior = load_colour_prior(cfg.colours) if cfg.colours else {}
    unknown = sorted(set(prior) - set(names))
    if unknown:
        raise SynthConfigError(f"SynthConfig.colours: {cfg.colours} names {', '.join(map(repr, unknown))}, not "
                               f"objects of {mesh_set.root}")
    rs = _rng(cfg, 5)
    models = []
    for m in map(mesh_set.model, chosen):
        colours = prior.get(m.name) if m.texture is None else None
        if colours is not None and rs.random() >= cfg.colour_prior:   # drawn only with a prior: old seeds unchanged
            colours = None
        models.append(m if m.texture is not None else random_appearance(m, rs, colours))
    n_dis = cfg.distractors if cfg.distractors is not None else int(_rng(cfg, 6, 1).integers(0, 4))
    return mesh_set.catalogue, models + _distractors(cfg, n_dis) + _flat_clutter(cfg)


def _camera_response(rgb: np.ndarray, gains: np.ndarray) -> np.ndarray:
    """Apply per-channel white-balance and exposure ``gains`` (3,) to uint8 ``rgb``."""
    lut = np.clip(np.arange(256, dtype=np.float32)[:, None] * gains[None, :] + 0.5, 0, 255).astype(np.uint8)
    return cv2.merge([cv2.LUT(rgb[:, :, c], lut[:, c]) for c in range(3)])


def _sensor_holes(depth: np.ndarray, rgb: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Drop depth where structured light fails: dark (absorbing) and saturated (shiny) pixels."""
    lum = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    bad = ((lum < 28) & (rng.random(lum.shape, dtype=np.float32) < 0.6)) | \
          ((lum > 248) & (rng.random(lum.shape, dtype=np.float32) < 0.5))
    if bad.any():
        bad = cv2.morphologyEx(bad.astype(np.uint8), cv2.MORPH_OPEN, np.ones((2, 2), np.uint8)).astype(bool)
        depth = depth.copy()
        depth[bad] = 0
    return depth


def _frames(cfg: SynthConfig, layout: Layout, renderer: Renderer, T_world_cams: np.ndarray,
            K: np.ndarray) -> Iterator[Frame]:
    mesh_scene = cfg.models is not None
    if mesh_scene:                      # white balance and exposure of this scene's camera
        wb = _rng(cfg, 7)
        gains = (wb.uniform(0.88, 1.12, 3) * wb.uniform(0.8, 1.2)).astype(np.float32)
    for i in range(cfg.frames):
        t_s = i / cfg.fps
        T_world_cam = T_world_cams[i].copy()
        T_world_objs = layout.poses(t_s)
        rng = _rng(cfg, 4, i)
        rgb, z_true, label = renderer.render(T_world_cam, T_world_objs, rng)
        depth = kinect_depth(z_true, K[0, 0], rng) if cfg.depth_noise else z_true.astype(np.float32)
        if mesh_scene:
            rgb = _camera_response(rgb, gains)
            if cfg.depth_noise:
                depth = _sensor_holes(depth, rgb, rng)
        T_cam_world = invert_T(T_world_cam)
        gt = GroundTruth([ObjectPose(p.model.name, T_cam_world @ T, instance_id=p.model.name)
                          for p, T in zip(layout.placements, T_world_objs) if p.model.index > 0], label, T_world_cam)
        yield Frame(index=i, stamp_ns=cfg.start_stamp_ns + int(round(i * 1e9 / cfg.fps)), rgb=rgb, depth=depth,
                    K=K.copy(), frame_id=FRAME_ID, gt=gt)
