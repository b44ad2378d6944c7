"""Frame sources: where training frames with ground truth come from.

Every source has ``catalogue`` (a :class:`recordings.catalogue.Catalogue`; label images
use its 1-based indices), ``synthetic`` (whether synthetic-only augmentation applies) and
``frames()`` (an iterator of :class:`recordings.frame.Frame` with ``gt`` set).

* :class:`SynthSource` — scenes rendered in memory by :mod:`recordings.synth`.
* :class:`McapSource` — MCAP recordings with ground truth (pre-rendered shards included).
* :class:`YcbvSource` — the YCB-Video official layout (root/data/NNNN, data_syn, lists).
* :class:`BopSource` — BOP scene folders (recordings.convert_bop).
"""
from __future__ import annotations

import glob
import logging
import os
from pathlib import Path
from typing import Iterator, Optional, Sequence


from recordings.catalogue import Catalogue
from recordings.frame import Frame

from ..errors import CSA6DError

__all__ = ["DatasetError", "SynthSource", "McapSource", "YcbvSource", "BopSource", "build_source",
           "expand_mcap_paths"]

log = logging.getLogger(__name__)


class DatasetError(CSA6DError):
    """A training data source is missing, empty or malformed (the message names it)."""


def _strided(it: Iterator[Frame], stride: int, max_frames: int) -> Iterator[Frame]:
    n = 0
    for i, f in enumerate(it):
        if i % stride:
            continue
        yield f
        n += 1
        if max_frames and n >= max_frames:
            return


class SynthSource:
    """Scenes of ``recordings.synth`` rendered on the fly (in memory), one per seed."""

    def __init__(self, seeds: Sequence[int], frames: int = 10, width: int = 320, height: int = 240,
                 camera: str = "mixed", stride: int = 1, max_frames: int = 0, models: str = ""):
        from recordings.synth import procedural_catalogue
        from recordings.synth.meshes import load_mesh_set
        if not seeds:
            raise DatasetError("synth source: no seeds")
        self.seeds, self.n_frames, self.width, self.height = list(seeds), frames, width, height
        self.camera, self.stride, self.max_frames = camera, stride, max_frames
        self.models = models or None
        self.catalogue = load_mesh_set(models).catalogue if models else procedural_catalogue()
        self.synthetic = True

    def frames(self) -> Iterator[Frame]:
        from recordings.synth import SynthConfig, generate
        from .shards import scene_options

        def gen():
            for seed in self.seeds:
                camera, motion = scene_options(seed)
                if self.camera != "mixed":
                    camera = self.camera
                cfg = SynthConfig(frames=self.n_frames, seed=seed, camera=camera, motion=motion,
                                  width=self.width, height=self.height, models=self.models)
                yield from generate(cfg)[1]
        return _strided(gen(), self.stride, self.max_frames)

    def __repr__(self) -> str:
        return f"SynthSource({len(self.seeds)} seeds x {self.n_frames} frames, {self.width}x{self.height})"


def expand_mcap_paths(paths: Sequence[str]) -> list[str]:
    """Files, folders (their *.mcap, sorted) and glob patterns -> sorted unique file list."""
    out: list[str] = []
    for p in paths:
        if any(ch in p for ch in "*?["):
            hits = sorted(glob.glob(p))
            if not hits:
                raise DatasetError(f"mcap source: pattern {p} matches no file")
            out += hits
        elif os.path.isdir(p):
            hits = sorted(str(x) for x in Path(p).glob("*.mcap"))
            if not hits:
                raise DatasetError(f"mcap source: folder {p} holds no .mcap file")
            out += hits
        elif os.path.isfile(p):
            out.append(p)
        else:
            raise DatasetError(f"mcap source: {p} does not exist")
    return list(dict.fromkeys(out))


class McapSource:
    """Recordings with ground truth (poses and label images). The catalogue is the union of
    the recordings' catalogues (same name must mean the same index)."""

    def __init__(self, paths: Sequence[str], stride: int = 1, max_frames: int = 0, synthetic: bool = False):
        from recordings.reader import open_recording
        self.paths = expand_mcap_paths(paths)
        objs = {}
        for p in self.paths:
            with open_recording(p) as rec:
                if rec.catalogue is None:
                    raise DatasetError(f"{p}: recording has no object catalogue (metadata csa6d.objects)")
                if not rec.has_ground_truth:
                    raise DatasetError(f"{p}: recording has no ground truth (/ground_truth/objects)")
                for o in rec.catalogue:
                    prev = objs.get(o.name)
                    if prev is not None and prev.index != o.index:
                        raise DatasetError(f"{p}: object {o.name} has index {o.index}, another recording {prev.index}")
                    if prev is None or (prev.points is None and o.points is not None):
                        objs[o.name] = o
        self.catalogue = Catalogue(objs.values())
        self.stride, self.max_frames, self.synthetic = stride, max_frames, synthetic

    def frames(self) -> Iterator[Frame]:
        from recordings.reader import open_recording

        def gen():
            for p in self.paths:
                with open_recording(p) as rec:
                    yield from _strided(rec.frames(), self.stride, 0)
        return _strided(gen(), 1, self.max_frames)

    def __repr__(self) -> str:
        return f"McapSource({len(self.paths)} recordings)"


class YcbvSource:
    """The YCB-Video official layout under ``root``.

    split "": every video folder under root/data (``videos`` restricts them); a list file
    (relative to root, e.g. image_sets/train.txt) with lines like ``data/0000/000001`` or
    ``data_syn/000001``; "keyframes": image_sets/keyframe.txt (the test keyframes).
    """

    def __init__(self, root: str, split: str = "", videos: Sequence[str] = (), symmetry: str = "posecnn",
                 stride: int = 1, max_frames: int = 0, synthetic: Optional[bool] = None):
        from recordings.convert_ycbv import ycbv_catalogue
        from recordings.errors import RecordingError
        if not os.path.isdir(root):
            raise DatasetError(f"ycbv source: root {root} is not a folder")
        self.root = root
        try:
            self.catalogue = ycbv_catalogue(root, symmetry=symmetry)
        except RecordingError as e:
            raise DatasetError(f"ycbv source: {e}") from None
        self.items = self._items(split, videos)
        if not self.items:
            raise DatasetError(f"ycbv source: no frames under {root} (split {split!r})")
        self.stride, self.max_frames = stride, max_frames
        self.synthetic = bool(synthetic) if synthetic is not None else all(i.startswith("data_syn") for i in self.items)

    def _items(self, split: str, videos: Sequence[str]) -> list[str]:
        if split == "":
            data = os.path.join(self.root, "data")
            if not os.path.isdir(data):
                raise DatasetError(f"ycbv source: {data} is not a folder")
            vids = sorted(v for v in os.listdir(data) if os.path.isdir(os.path.join(data, v)))
            if videos:
                missing = [v for v in videos if v not in vids]
                if missing:
                    raise DatasetError(f"ycbv source: videos {', '.join(missing)} not under {data}")
                vids = [v for v in vids if v in set(videos)]
            items = []
            for v in vids:
                for f in sorted(os.listdir(os.path.join(data, v))):
                    if f.endswith("-color.png"):
                        items.append(f"data/{v}/{f[:-len('-color.png')]}")
            return items
        list_file = os.path.join(self.root, "image_sets", "keyframe.txt") if split == "keyframes" \
            else os.path.join(self.root, split)
        if not os.path.isfile(list_file):
            raise DatasetError(f"ycbv source: list file {list_file} does not exist")
        items = []
        for line in open(list_file):
            line = line.strip()
            if not line:
                continue
            if not line.startswith("data"):   # keyframe.txt lines are "0048/000001"
                line = f"data/{line}"
            if videos and line.split("/")[1] not in set(videos):
                continue
            items.append(line)
        return items

    def frames(self) -> Iterator[Frame]:
        def gen():
            for i, item in enumerate(self.items):
                yield read_ycbv_frame(os.path.join(self.root, item), self.catalogue, i)
        return _strided(gen(), self.stride, self.max_frames)

    def __repr__(self) -> str:
        return f"YcbvSource({self.root}, {len(self.items)} frames)"


def read_ycbv_frame(base: str, catalogue: Catalogue, index: int = 0) -> Frame:
    """One YCB-Video frame from its path prefix (…/000001 of 000001-color.png etc.)."""
    from recordings.convert_ycbv import read_ycbv_frame as read_frame
    from recordings.errors import RecordingError
    try:
        return read_frame(base, catalogue, index, index)
    except RecordingError as e:
        raise DatasetError(f"ycbv frame {base}: {e}") from None


class BopSource:
    """BOP scene folders (scene_camera.json, scene_gt.json, rgb/, depth/, mask_visib/)."""

    def __init__(self, scene_dirs: Sequence[str], models_dir: str, stride: int = 1, max_frames: int = 0,
                 synthetic: bool = False):
        from recordings.convert_bop import bop_catalogue
        from recordings.errors import RecordingError
        for d in scene_dirs:
            if not os.path.isdir(d):
                raise DatasetError(f"bop source: scene folder {d} does not exist")
        try:
            self.catalogue = bop_catalogue(models_dir, with_meshes=False)
        except RecordingError as e:
            raise DatasetError(f"bop source: {e}") from None
        self.scene_dirs, self.stride, self.max_frames, self.synthetic = list(scene_dirs), stride, max_frames, synthetic

    def frames(self) -> Iterator[Frame]:
        from recordings.convert_bop import iter_bop_frames

        def gen():
            for d in self.scene_dirs:
                yield from iter_bop_frames(d, self.catalogue)
        return _strided(gen(), self.stride, self.max_frames)


def build_source(src) -> "SynthSource | McapSource | YcbvSource | BopSource":
    """A source from a :class:`csa6d.training_config.SourceConfig`."""
    if src.kind == "synth":
        return SynthSource(src.seeds, src.frames, src.width, src.height, src.camera, src.stride, src.max_frames,
                           src.models)
    if src.kind == "mcap":
        synthetic = bool(src.synthetic) if src.synthetic is not None else False
        return McapSource(src.paths, src.stride, src.max_frames, synthetic)
    if src.kind == "ycbv":
        if len(src.paths) != 1:
            raise DatasetError("ycbv source: paths must hold exactly one dataset root")
        return YcbvSource(src.paths[0], src.split, src.videos, src.symmetry, src.stride, src.max_frames, src.synthetic)
    if src.kind == "bop":
        return BopSource(src.paths, src.models, src.stride, src.max_frames, bool(src.synthetic))
    raise DatasetError(f"unknown source kind {src.kind!r}")
