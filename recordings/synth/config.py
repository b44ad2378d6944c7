"""The synthetic-scene configuration (a :mod:`configuration` section) and its validation."""
from __future__ import annotations

from typing import Literal, Optional

from pydantic import Field

from configuration import ConfigError, Section

from ..errors import RecordingError

__all__ = ["SynthConfig", "SynthConfigError", "KNOWN_OBJECTS"]

KNOWN_OBJECTS = ("box", "can", "mug", "bowl", "block", "drill")   # same order as objects.OBJECT_NAMES


class SynthConfigError(RecordingError, ConfigError):
    """A synthetic-scene configuration value is invalid."""


class SynthConfig(Section, path="SynthConfig", error=SynthConfigError):
    """One synthetic sequence: procedural objects, or real meshes from ``models``."""
    frames: int = Field(100, ge=1)
    seed: int = Field(0, ge=0)                       # scene, path and noise seed
    objects: Optional[tuple[str, ...]] = None        # on the table, one each (None: 3 to 6 by seed, with models 3 to 7)
    camera: Literal["handheld", "orbit", "static"] = "handheld"
    motion: Literal["static", "moving"] = "static"   # moving: some objects slide and turn on the table
    width: int = Field(640, ge=8, le=8192)           # pixels
    height: int = Field(480, ge=8, le=8192)          # pixels
    fps: float = Field(30.0, gt=0)                   # frames per second
    start_stamp_ns: int = Field(1_700_000_000_000_000_000, ge=0)   # stamp of frame 0, integer nanoseconds
    models: Optional[str] = None                     # a folder of real meshes (YCB-Video or BOP layout, recordings.synth.meshes)
    distractors: Optional[int] = Field(None, ge=0, le=20)   # uncatalogued clutter objects (None: 0 procedural, 0-3 by seed with models)
    flat_clutter: int = Field(0, ge=0, le=10)        # up to this many flat slabs of clutter (keyboards, books, mats; label 0) per scene, the number drawn 0..N by seed
    depth_noise: bool = True                         # false: the exact rendered depth (for checks)
    colours: Optional[str] = None                    # a colour-prior TOML for untextured mesh objects (with models)
    colour_prior: float = Field(0.75, ge=0, le=1)    # share of scenes in which such an object wears its colours (jittered)

    def __post_init__(self):
        self.check("models", self.models != "", "the path of a models folder")
        self.check("colours", self.colours is None or (self.colours != "" and self.models is not None),
                   "the path of a colour-prior TOML, with models set")
        known = ", ".join(KNOWN_OBJECTS)
        self.check("objects", self.objects is None or self.objects, f"None or a non-empty sequence of names from {known}")
        unknown = next((n for n in self.objects or () if self.models is None and n not in KNOWN_OBJECTS), None)
        self.check("objects", unknown is None, text=f"unknown object {unknown!r}; known objects are {known}")
        self.check("objects", len(set(self.objects or ())) == len(self.objects or ()), "each object once")
