"""Checks on an output path before any stage starts."""
from __future__ import annotations

import os

from .errors import PipelineError

__all__ = ["check_output_path"]


def check_output_path(input_path: str, output_path: str) -> None:
    """Refuse an output that is the input (same path, symlink or hard link), a folder, in a
    missing folder, or not writable; raises :class:`PipelineError` naming the path."""
    out = os.path.abspath(output_path)
    if os.path.exists(out):
        if os.path.isdir(out):
            raise PipelineError(f"output {output_path}: is a folder (expected a .mcap file name)")
        if os.path.exists(input_path) and os.path.samefile(input_path, out):
            raise PipelineError(f"output {output_path} is the input recording {input_path} (the same file): "
                                "choose another output name; the input is never overwritten")
        if not os.access(out, os.W_OK):
            raise PipelineError(f"output {output_path}: not writable")
    if os.path.realpath(out) == os.path.realpath(input_path):
        raise PipelineError(f"output {output_path} is the input recording {input_path}: choose another output name")
    folder = os.path.dirname(out)
    if not os.path.isdir(folder):
        raise PipelineError(f"output {output_path}: folder {folder} does not exist")
    if not os.access(folder, os.W_OK):
        raise PipelineError(f"output {output_path}: folder {folder} is not writable")
