"""Pre-rendering synthetic training scenes to MCAP shards (one recording per scene seed).

Rendering costs about 0.1 s per 320x240 frame on these CPUs, so a training set is rendered
once (``csa6d train-render``) and read back every epoch by :class:`McapDataset`. Scene seed
``s`` always gives the same shard: camera path and motion are drawn from ``s`` too, so a
shard set is reproducible from (seeds, frames per seed, size).
"""
from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Iterable

import numpy as np

__all__ = ["shard_path", "scene_options", "render_shards"]

log = logging.getLogger(__name__)

CAMERA_WEIGHTS = (("handheld", 0.6), ("orbit", 0.3), ("static", 0.1))
MOVING_FRACTION = 0.3


def shard_path(out_dir: "str | os.PathLike", seed: int) -> Path:
    return Path(out_dir) / f"synth-{seed:05d}.mcap"


def scene_options(seed: int) -> tuple[str, str]:
    """(camera path, motion) of scene ``seed``: drawn from a stream of its own so that the
    scene itself (recordings.synth streams) is unaffected."""
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(77,)))
    names = [c for c, _ in CAMERA_WEIGHTS]
    p = np.array([w for _, w in CAMERA_WEIGHTS])
    camera = str(rng.choice(names, p=p / p.sum()))
    motion = "moving" if rng.random() < MOVING_FRACTION else "static"
    return camera, motion


def _without_meshes(catalogue):
    from dataclasses import replace
    from recordings.catalogue import Catalogue
    return Catalogue([replace(o, mesh_vertices=None, mesh_faces=None, mesh_colors=None) for o in catalogue])


def render_shards(out_dir: "str | os.PathLike", seeds: Iterable[int], frames: int, width: int = 320,
                  height: int = 240, skip_existing: bool = True, progress: bool = True,
                  models: "str | None" = None, colours: "str | None" = None, flat_clutter: int = 0) -> list[Path]:
    """Render one MCAP recording per seed into ``out_dir``; returns their paths. ``models``:
    a folder of real meshes (YCB-Video or BOP layout) instead of the procedural objects;
    ``colours``: a colour prior of its untextured objects (``SynthConfig.colours``);
    ``flat_clutter``: up to that many flat slabs of clutter per scene (``SynthConfig.flat_clutter``)."""
    from recordings.synth import SynthConfig, SynthConfigError, generate
    from recordings.writer import RecordingWriter
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    seeds = list(seeds)
    paths = []
    it = seeds
    if progress:
        from tqdm import tqdm
        it = tqdm(seeds, desc="render", unit="scene")
    for seed in it:
        path = shard_path(out, seed)
        paths.append(path)
        if skip_existing and path.exists():
            continue
        camera, motion = scene_options(seed)
        cfg = SynthConfig(frames=frames, seed=seed, camera=camera, motion=motion, width=width, height=height,
                          models=models, colours=colours, flat_clutter=flat_clutter)
        try:
            catalogue, frame_iter = generate(cfg)
        except SynthConfigError as e:            # e.g. a crowded table; the seed is skipped, not the set
            log.warning("scene seed %d skipped: %s", seed, e)
            paths.pop()
            continue
        catalogue = _without_meshes(catalogue)      # training reads points only; meshes would be ~9 MB a shard
        tmp = path.with_name(path.name + ".tmp")
        with RecordingWriter(tmp, catalogue, compression="lz4") as w:
            w.write_metadata("csa6d.source", {"dataset": "synthetic", "seed": str(seed), "camera": camera,
                                              "motion": motion, "frames": str(frames),
                                              **({"models": str(models)} if models else {}),
                                              **({"colours": str(colours)} if colours else {}),
                                              **({"flat_clutter": str(flat_clutter)} if flat_clutter else {})})
            for f in frame_iter:
                w.write_frame(f)
        tmp.replace(path)
    return paths
