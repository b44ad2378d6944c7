"""The synthetic-scene configuration and its validation."""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, fields
from typing import Any, Mapping, Optional

from ..errors import RecordingError

__all__ = ["SynthConfig", "SynthConfigError", "CAMERA_PATHS", "MOTIONS", "KNOWN_OBJECTS"]

CAMERA_PATHS = ("handheld", "orbit", "static")
MOTIONS = ("static", "moving")
KNOWN_OBJECTS = ("box", "can", "mug", "bowl", "block", "drill")   # same order as objects.OBJECT_NAMES


class SynthConfigError(RecordingError):
    """A synthetic-scene configuration value is invalid."""


@dataclass(frozen=True)
class SynthConfig:
    """One synthetic sequence.

    frames: number of frames; seed: scene, path and noise seed (non-negative integer);
    objects: names of the objects on the table (one instance each) or None for a seeded
    random choice of 3 to 6; camera: "handheld" | "orbit" | "static"; motion: "static" (all
    objects still) or "moving" (some slide and turn on the table); width, height: pixels;
    fps: frames per second; start_stamp_ns: stamp of frame 0 in integer nanoseconds;
    models: a folder of real meshes (YCB-Video or BOP layout, ``recordings.synth.meshes``)
    instead of the procedural objects, ``objects`` then names objects of that folder (None:
    3 to 7 chosen by seed); distractors: uncatalogued clutter objects (None: 0 for
    procedural scenes, 0-3 by seed for mesh scenes); depth_noise: False gives the exact
    rendered depth (for checks).
    """
    frames: int = 100
    seed: int = 0
    objects: Optional[tuple[str, ...]] = None
    camera: str = "handheld"
    motion: str = "static"
    width: int = 640
    height: int = 480
    fps: float = 30.0
    start_stamp_ns: int = 1_700_000_000_000_000_000
    models: Optional[str] = None
    distractors: Optional[int] = None
    depth_noise: bool = True

    def __post_init__(self):
        if self.objects is not None and not isinstance(self.objects, str):
            try:
                object.__setattr__(self, "objects", tuple(self.objects))
            except TypeError:
                pass
        self.validate()

    def validate(self) -> None:
        """Raise :class:`SynthConfigError` naming the first invalid field."""
        _int_field("frames", self.frames, 1)
        _int_field("seed", self.seed, 0)
        _int_field("width", self.width, 8, 8192)
        _int_field("height", self.height, 8, 8192)
        _int_field("start_stamp_ns", self.start_stamp_ns, 0)
        if isinstance(self.fps, bool) or not isinstance(self.fps, numbers.Real) or not math.isfinite(self.fps) \
                or self.fps <= 0:
            raise SynthConfigError(f"SynthConfig.fps={self.fps!r}: expected a finite number > 0")
        _choice_field("camera", self.camera, CAMERA_PATHS)
        _choice_field("motion", self.motion, MOTIONS)
        if self.models is not None and (not isinstance(self.models, str) or not self.models):
            raise SynthConfigError(f"SynthConfig.models={self.models!r}: expected the path of a models folder")
        if self.distractors is not None:
            _int_field("distractors", self.distractors, 0, 20)
        if not isinstance(self.depth_noise, bool):
            raise SynthConfigError(f"SynthConfig.depth_noise={self.depth_noise!r}: expected true or false")
        if self.objects is not None:
            if not isinstance(self.objects, tuple) or not self.objects:
                raise SynthConfigError(f"SynthConfig.objects={self.objects!r}: expected None or a non-empty "
                                       f"sequence of names from {', '.join(KNOWN_OBJECTS)}")
            for name in self.objects:
                if self.models is None and name not in KNOWN_OBJECTS:
                    raise SynthConfigError(f"SynthConfig.objects: unknown object {name!r}; known objects are "
                                           f"{', '.join(KNOWN_OBJECTS)}")
            if len(set(self.objects)) != len(self.objects):
                raise SynthConfigError(f"SynthConfig.objects={self.objects!r}: each object may appear once")

    @staticmethod
    def from_dict(d: Mapping[str, Any]) -> "SynthConfig":
        """Build from a mapping (e.g. a TOML table); unknown keys are rejected."""
        known = {f.name for f in fields(SynthConfig)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise SynthConfigError(f"SynthConfig: unknown key(s) {', '.join(unknown)}; "
                                   f"known keys are {', '.join(sorted(known))}")
        return SynthConfig(**d)


def _int_field(name: str, value: Any, lo: int, hi: Optional[int] = None) -> None:
    ok = isinstance(value, numbers.Integral) and not isinstance(value, bool) and value >= lo and (hi is None or value <= hi)
    if not ok:
        rng = f">= {lo}" if hi is None else f"in {lo}..{hi}"
        raise SynthConfigError(f"SynthConfig.{name}={value!r}: expected an integer {rng}")


def _choice_field(name: str, value: Any, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise SynthConfigError(f"SynthConfig.{name}={value!r}: expected one of {', '.join(map(repr, allowed))}")
