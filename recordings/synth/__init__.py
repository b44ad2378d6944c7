"""Procedural synthetic RGB-D table-top sequences with exact ground truth (no torch).

``generate(SynthConfig(...))`` returns the scene's catalogue and a lazy iterator of
:class:`recordings.frame.Frame` with colour, Kinect-like depth, label image and poses.
"""
from .config import SynthConfig, SynthConfigError
from .generator import generate
from .objects import OBJECT_NAMES, procedural_catalogue

__all__ = ["SynthConfig", "SynthConfigError", "procedural_catalogue", "generate", "OBJECT_NAMES"]
