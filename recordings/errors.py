"""Exception root of the recordings package; the CLI turns these into one line and an exit code."""

__all__ = ["RecordingError", "NoRgbdStreamError", "UnsupportedEncodingError", "BadMessageError",
           "MissingCameraInfoError", "CatalogueError", "ConversionError"]


class RecordingError(Exception):
    """A user-facing problem with a recording or dataset on disk."""


class NoRgbdStreamError(RecordingError):
    """The file has no colour + depth image pair."""


class UnsupportedEncodingError(RecordingError):
    """An image message uses an encoding the reader does not decode."""


class BadMessageError(UnsupportedEncodingError):
    """One message's payload cannot be decoded (wrong size, damaged data): costs its frame,
    not the stream (an unsupported encoding, by contrast, concerns every message)."""


class MissingCameraInfoError(RecordingError):
    """Images were found but no camera calibration."""


class CatalogueError(RecordingError):
    """The object catalogue is missing or malformed."""


class ConversionError(RecordingError):
    """A dataset folder does not have the expected layout."""
