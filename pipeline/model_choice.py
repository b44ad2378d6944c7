"""Which shipped model serves a recording: ``checkpoint = "auto"``.

Every folder ``models/<set>/`` with a ``manifest.toml`` is one set of trained networks:

    pose = "csa6d-ycbv.pt"           # CSA6D checkpoint (estimate stage)
    segmentation = "seg-ycbv.pt"     # segmentation checkpoint (segment stage, segmenter = "network")
    catalogue = "catalogue"          # folder: the objects' meshes, points, symmetries (Catalogue.write_folder)
    objects = ["002_master_chef_can", ...]   # the objects both know (the checkpoints' catalogue)

"auto" picks the set whose objects cover the recording's catalogue (the smallest such set);
where none covers it all, the one that knows most of its objects, with a warning naming the
others; where none knows any, a :class:`PipelineError` listing every set and its objects.
Sets are looked up in the ``models`` folder beside the config file, then in the one shipped
with the code (the ``csa6d_models`` package: the repository's ``models/``, installed as package
data). A recording without a catalogue takes one from a set: :func:`objects_catalogue`
(``csa6d run --objects ycbv`` or ``--objects 025_mug,006_mustard_bottle``).
"""
from __future__ import annotations

import logging
import os
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Optional, Sequence

from .errors import PipelineError

__all__ = ["AUTO", "ModelSet", "find_model_sets", "choose_model_set", "resolve_checkpoint", "estimator_label",
           "objects_catalogue", "describe_model_sets", "packaged_models_dir", "models_record"]

log = logging.getLogger(__name__)

AUTO = "auto"
MANIFEST = "manifest.toml"
_ROLES = ("pose", "segmentation")
_KEYS = _ROLES + ("catalogue", "objects", "description")


@dataclass(frozen=True)
class ModelSet:
    """One ``models/<set>/`` folder: its checkpoints by role and the objects they know."""
    name: str
    folder: Path
    files: dict
    objects: tuple

    def path(self, role: str) -> Optional[Path]:
        f = self.files.get(role)
        return self.folder / f if f else None

    def catalogue(self, names: Optional[Sequence[str]] = None):
        """The set's object catalogue (all its objects, or ``names`` with the set's indices)."""
        from recordings.catalogue import Catalogue
        from recordings.errors import CatalogueError
        folder = self.path("catalogue")
        if folder is None or not folder.is_dir():
            raise PipelineError(f"model set {self.name} ({self.folder}) has no object catalogue (manifest key "
                                "catalogue: a folder written by `csa6d model catalogue`)")
        try:
            return Catalogue.from_folder(folder, names)
        except CatalogueError as e:
            raise PipelineError(f"model set {self.name}: {e}") from None


def _read_manifest(path: Path) -> ModelSet:
    try:
        with open(path, "rb") as fh:
            d = tomllib.load(fh)
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise PipelineError(f"{path}: cannot read the model manifest ({e})") from None
    unknown = sorted(set(d) - set(_KEYS))
    if unknown:
        raise PipelineError(f"{path}: unknown key(s) {', '.join(unknown)} (known: {', '.join(_KEYS)})")
    objects = d.get("objects")
    if not isinstance(objects, list) or not objects or not all(isinstance(o, str) for o in objects):
        raise PipelineError(f"{path}: objects: expected a non-empty list of object names")
    files = {}
    for role in _ROLES + ("catalogue",):
        if role in d:
            if not isinstance(d[role], str) or not d[role]:
                raise PipelineError(f"{path}: {role}: expected a checkpoint file name")
            files[role] = d[role]
    return ModelSet(path.parent.name, path.parent, files, tuple(objects))


def packaged_models_dir() -> Path:
    """The model sets shipped with the code: the ``csa6d_models`` package (the repository's
    ``models/`` folder, installed as package data)."""
    try:
        import csa6d_models
        return Path(csa6d_models.__file__).resolve().parent
    except ImportError:          # a source tree that was not installed
        return Path(__file__).resolve().parents[1] / "models"


def default_search_path(base_dir: str) -> list[Path]:
    """``models/`` beside the config file, then the one shipped with the code."""
    out = [Path(base_dir) / "models", packaged_models_dir()]
    return [p for i, p in enumerate(out) if p.resolve() not in {q.resolve() for q in out[:i]}]


def describe_model_sets(sets: Sequence[ModelSet]) -> str:
    """One line per set: its name and objects."""
    return "; ".join(f"{s.name}: {', '.join(s.objects)}" for s in sets) or "none found"


def objects_catalogue(spec: str, base_dir: str):
    """``(catalogue, model set)`` for ``csa6d run --objects SPEC``: a model set's name (all its
    objects) or a comma list of object names that one set knows (that set's indices)."""
    sets = [s for s in find_model_sets(default_search_path(base_dir)) if s.path("catalogue") is not None]
    names = [n.strip() for n in spec.split(",") if n.strip()]
    if not names:
        raise PipelineError(f"--objects {spec!r}: expected a model set ({', '.join(s.name for s in sets)}) or a "
                            "comma list of object names")
    by_name = {s.name: s for s in sets}
    if len(names) == 1 and names[0] in by_name:
        s = by_name[names[0]]
        return s.catalogue(), s
    covering = [s for s in sets if set(names) <= set(s.objects)]
    if not covering:
        unknown = [n for n in names if not any(n in s.objects for s in sets)]
        what = (f"no model set knows {', '.join(unknown)}" if unknown
                else f"no one model set knows all of {', '.join(names)}")
        raise PipelineError(f"--objects {spec!r}: {what}; the model sets and their objects: "
                            f"{describe_model_sets(sets)}")
    s = min(covering, key=lambda m: len(m.objects))
    return s.catalogue(names), s


def find_model_sets(search: Iterable[Path]) -> list[ModelSet]:
    """Every ``<dir>/<set>/manifest.toml`` under the folders of ``search``, first folder first."""
    sets, seen = [], set()
    for root in search:
        if not root.is_dir():
            continue
        for manifest in sorted(root.glob(f"*/{MANIFEST}")):
            s = _read_manifest(manifest)
            if s.name not in seen:
                seen.add(s.name)
                sets.append(s)
    return sets


def choose_model_set(sets: Sequence[ModelSet], names: Sequence[str], role: str) -> ModelSet:
    """The set for a recording whose catalogue holds ``names`` (see the module doc)."""
    cands = [s for s in sets if s.path(role) is not None]
    if not cands:
        raise PipelineError(f"checkpoint = \"auto\": no shipped model set has a {role} network "
                            f"(looked for models/*/{MANIFEST})")
    want = set(names)
    covering = [s for s in cands if want <= set(s.objects)]
    if covering:
        return min(covering, key=lambda s: len(s.objects))
    best = max(cands, key=lambda s: len(want & set(s.objects)))
    known = want & set(best.objects)
    if not known:
        listing = "; ".join(f"{s.name}: {', '.join(s.objects)}" for s in cands)
        raise PipelineError(f"checkpoint = \"auto\": no shipped {role} network knows any object of the recording's "
                            f"catalogue ({', '.join(names)}); the model sets know {listing}. Train one "
                            "(models/ycbv/README.md) and set the checkpoint key")
    log.warning("model set %s knows %d of the recording's %d objects; no estimates for %s", best.name, len(known),
                len(want), ", ".join(sorted(want - known)))
    return best


def resolve_checkpoint(value: str, role: str, base_dir: str, names: Optional[Sequence[str]]) -> str:
    """The checkpoint path for a config value: "auto" chooses by ``names`` (the recording's
    catalogue), anything else is a path relative to ``base_dir``."""
    if value != AUTO:
        return value if os.path.isabs(value) else os.path.normpath(os.path.join(base_dir, value))
    if not names:
        sets = find_model_sets(default_search_path(base_dir))
        raise PipelineError(f"checkpoint = \"auto\" needs the recording's object catalogue to choose a {role} "
                            f"network; the recording has none: name its objects with --objects SET or --objects "
                            f"NAME,NAME (source.objects), from {describe_model_sets(sets)}")
    s = choose_model_set(find_model_sets(default_search_path(base_dir)), names, role)
    path = s.path(role)
    log.info("%s network: %s (model set %s)", role, path, s.name)
    return str(path)


def estimator_label(label: str, cfg, catalogue) -> str:
    """The output's estimator label with "csa6d:auto" replaced by the checkpoint it chose."""
    if label != f"csa6d:{AUTO}" or catalogue is None:
        return label
    try:
        path = resolve_checkpoint(AUTO, "pose", cfg.base_dir, catalogue.names)
    except PipelineError:
        return label            # the estimate stage reports it
    return "csa6d:" + shown_path(path, cfg.base_dir)


def shown_path(path: str, base_dir: str) -> str:
    """A checkpoint as a person reads it: ``models/<set>/<file>`` for a shipped one, relative to
    the config's folder below it, else as given."""
    p = os.path.abspath(path)
    for root, prefix in ((os.path.abspath(base_dir), ""), (str(packaged_models_dir()), "models")):
        if p.startswith(root + os.sep):
            return os.path.join(prefix, os.path.relpath(p, root))
    return path


def models_record(cfg, catalogue, estimator: str) -> dict:
    """What ran, for the output's ``csa6d.models`` metadata and the run summary: the segmenter and
    its checkpoint, the estimator, where the objects came from."""
    seg = cfg.segment.segmenter
    rec = {"segmenter": seg, "estimator": estimator,
           "objects": f"model set {cfg.source.objects}" if cfg.source.objects else "the recording's catalogue",
           "object_names": ",".join(catalogue.names) if catalogue is not None else ""}
    if seg == "network" and catalogue is not None:
        try:
            path = resolve_checkpoint(cfg.segment.checkpoint, "segmentation", cfg.base_dir, catalogue.names)
            rec["segmentation_checkpoint"] = shown_path(path, cfg.base_dir)
            owner = next((m for m in find_model_sets(default_search_path(cfg.base_dir))
                          if m.path("segmentation") is not None and m.path("segmentation").resolve()
                          == Path(path).resolve()), None)
            if owner is not None:
                rec["model_set"] = owner.name
        except PipelineError:
            pass                   # the segment stage reports it
    return {k: str(v) for k, v in rec.items()}
