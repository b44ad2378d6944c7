"""The synthetic-scene configuration (a :mod:`configuration` section) and its validation."""
from __future__ import annotations

from typing import Any, Literal, Optional

from pydantic import Field, field_validator

from configuration import ConfigError, Invalid, Section, section

from ..errors import RecordingError

__all__ = ["SynthConfig", "SynthConfigError", "CAMERA_PATHS", "MOTIONS", "KNOWN_OBJECTS"]

CAMERA_PATHS = ("handheld", "orbit", "static")
MOTIONS = ("static", "moving")
KNOWN_OBJECTS = ("box", "can", "mug", "bowl", "block", "drill")   # same order as objects.OBJECT_NAMES


class SynthConfigError(RecordingError, ConfigError):
    """A synthetic-scene configuration value is invalid."""


@section("SynthConfig", SynthConfigError)
class SynthConfig(Section):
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
    rendered depth (for checks); colours: a TOML file of the known colours of untextured mesh
    objects (``recordings.synth.meshes.load_colour_prior``), which such an object then wears,
    jittered, in a share ``colour_prior`` of scenes (a random appearance in the others).
    """
    frames: int = Field(100, ge=1)
    seed: int = Field(0, ge=0)
    objects: Optional[tuple[str, ...]] = None        # None or a non-empty list of names, each once
    camera: Literal[CAMERA_PATHS] = "handheld"
    motion: Literal[MOTIONS] = "static"
    width: int = Field(640, ge=8, le=8192)           # pixels
    height: int = Field(480, ge=8, le=8192)          # pixels
    fps: float = Field(30.0, gt=0)
    start_stamp_ns: int = Field(1_700_000_000_000_000_000, ge=0)
    models: Optional[str] = None                     # the path of a models folder
    distractors: Optional[int] = Field(None, ge=0, le=20)
    depth_noise: bool = True
    colours: Optional[str] = None                    # the path of a colour-prior TOML (with models)
    colour_prior: float = Field(0.75, ge=0, le=1)    # share of scenes in which an object wears its colours

    @field_validator("objects", mode="before")
    @classmethod
    def _names(cls, v: Any) -> Any:
        return tuple(v) if isinstance(v, (list, set, frozenset)) else v

    def __post_init__(self):
        self.check("models", self.models is None or self.models != "", "the path of a models folder")
        self.check("colours", self.colours is None or (self.colours != "" and self.models is not None),
                   "the path of a colour-prior TOML, with models set")
        if self.objects is not None:
            self.check("objects", len(self.objects) > 0,
                       f"None or a non-empty sequence of names from {', '.join(KNOWN_OBJECTS)}")
            for name in self.objects:
                if self.models is None and name not in KNOWN_OBJECTS:
                    raise Invalid("objects", f"unknown object {name!r}; known objects are {', '.join(KNOWN_OBJECTS)}")
            self.check("objects", len(set(self.objects)) == len(self.objects), "each object once")
