"""Which shipped model serves a recording: ``checkpoint = "auto"``.

Every folder ``models/<set>/`` with a ``manifest.toml`` is one set of trained networks:

    pose = "csa6d-ycbv.pt"           # CSA6D checkpoint (estimate stage)
    segmentation = "seg-ycbv.pt"     # segmentation checkpoint (segment stage, segmenter = "network")
    objects = ["002_master_chef_can", ...]   # the objects both know (the checkpoints' catalogue)

"auto" picks the set whose objects cover the recording's catalogue (the smallest such set);
where none covers it all, the one that knows most of its objects, with a warning naming the
others; where none knows any, a :class:`PipelineError` listing every set and its objects.
Sets are looked up in the ``models`` folder beside the config file, then in the one shipped
with the code.
"""
from __future__ import annotations

import logging
import os
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Optional, Sequence

from .errors import PipelineError

__all__ = ["AUTO", "ModelSet", "find_model_sets", "choose_model_set", "resolve_checkpoint", "estimator_label"]

log = logging.getLogger(__name__)

AUTO = "auto"
MANIFEST = "manifest.toml"
_ROLES = ("pose", "segmentation")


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


def _read_manifest(path: Path) -> ModelSet:
    try:
        with open(path, "rb") as fh:
            d = tomllib.load(fh)
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise PipelineError(f"{path}: cannot read the model manifest ({e})") from None
    unknown = sorted(set(d) - set(_ROLES) - {"objects", "description"})
    if unknown:
        raise PipelineError(f"{path}: unknown key(s) {', '.join(unknown)} (known: pose, segmentation, objects, "
                            "description)")
    objects = d.get("objects")
    if not isinstance(objects, list) or not objects or not all(isinstance(o, str) for o in objects):
        raise PipelineError(f"{path}: objects: expected a non-empty list of object names")
    files = {}
    for role in _ROLES:
        if role in d:
            if not isinstance(d[role], str) or not d[role]:
                raise PipelineError(f"{path}: {role}: expected a checkpoint file name")
            files[role] = d[role]
    return ModelSet(path.parent.name, path.parent, files, tuple(objects))


def default_search_path(base_dir: str) -> list[Path]:
    """``models/`` beside the config file, then the one shipped with the code."""
    here = Path(__file__).resolve().parents[1] / "models"
    out = [Path(base_dir) / "models", here]
    return [p for i, p in enumerate(out) if p.resolve() not in {q.resolve() for q in out[:i]}]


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
        raise PipelineError(f"checkpoint = \"auto\" needs the recording's object catalogue to choose a {role} "
                            "network; the recording has none: set the checkpoint key")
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
    base = os.path.abspath(cfg.base_dir)
    return "csa6d:" + (os.path.relpath(path, base) if os.path.abspath(path).startswith(base + os.sep) else path)
