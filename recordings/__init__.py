"""What lies on disk: the MCAP RGB-D schema, readers and writers, synthetic scenes and
dataset converters. Never imports torch."""
from .catalogue import Catalogue, ObjectInfo, Symmetry
from .errors import RecordingError
from .frame import Frame, GroundTruth, ObjectPose

__all__ = ["Catalogue", "ObjectInfo", "Symmetry", "RecordingError", "Frame", "GroundTruth", "ObjectPose"]
