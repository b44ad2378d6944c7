"""A summary of any MCAP file: topics, types, counts, duration, RGB-D streams, objects."""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Optional

from . import decode as D
from .catalogue import METADATA_NAME, Catalogue
from .errors import RecordingError
from .mcap_io import Decoders, FileScan, iter_raw, scan_file
from .streams import StreamConfig, Streams, detect_streams

__all__ = ["RecordingInfo", "inspect", "format_info"]


@dataclass
class RecordingInfo:
    scan: FileScan
    size_bytes: int
    streams: Optional[Streams] = None
    stream_error: str = ""
    color_encoding: str = ""
    depth_encoding: str = ""
    width: int = 0
    height: int = 0
    catalogue: Optional[Catalogue] = None
    catalogue_error: str = ""
    extra: dict = field(default_factory=dict)

    @property
    def duration_s(self) -> float:
        s = self.scan
        return 0.0 if s.start_ns is None or s.end_ns is None else (s.end_ns - s.start_ns) / 1e9


def _first(path, scan, topic):
    for schema, channel, message in iter_raw(path, [topic], scan.indexed):
        return Decoders().decode(schema, channel, message)
    return None


def inspect(path: str | os.PathLike, config: StreamConfig = StreamConfig()) -> RecordingInfo:
    path = os.fspath(path)
    scan = scan_file(path)
    info = RecordingInfo(scan=scan, size_bytes=os.path.getsize(path))
    try:
        info.streams = detect_streams(scan, config)
    except RecordingError as e:
        info.stream_error = str(e).split(": ", 1)[-1].split("; the file has")[0]
    if info.streams is not None:
        st = info.streams
        try:
            c = _first(path, scan, st.color.topic)
            d = _first(path, scan, st.depth.topic)
            if c is not None:
                if st.color_compressed:
                    info.color_encoding = str(D.field(c, "format", ""))
                    img = D.decode_compressed_color(c)
                    info.height, info.width = img.shape[:2]
                else:
                    info.color_encoding = str(D.field(c, "encoding", ""))
                    info.width, info.height = int(D.field(c, "width", 0)), int(D.field(c, "height", 0))
            if d is not None:
                info.depth_encoding = str(D.field(d, "format" if st.depth_compressed else "encoding", ""))
        except RecordingError as e:
            info.stream_error = str(e)
    if METADATA_NAME in scan.metadata:
        try:
            info.catalogue = Catalogue.from_metadata(scan.metadata[METADATA_NAME], scan.attachments)
        except RecordingError as e:
            info.catalogue_error = str(e)
    return info


def format_info(info: RecordingInfo) -> str:
    s = info.scan
    lines = [f"file:      {s.path} ({info.size_bytes / 1e6:.2f} MB, profile {s.profile or '-'}, "
             f"library {s.library or '-'})"]
    state = "indexed" if s.indexed else "not indexed (read linearly)"
    if s.truncated:
        state = f"truncated or damaged ({s.error}); counts are of the readable part"
    lines.append(f"index:     {state}")
    lines.append(f"messages:  {s.message_count if s.message_count is not None else '?'}"
                 f" over {info.duration_s:.3f} s")
    lines.append("topics:")
    w = max([len(c.topic) for c in s.channels] + [5])
    tw = max([len(c.schema_name) for c in s.channels] + [4])
    for c in sorted(s.channels, key=lambda c: c.topic):
        n = "?" if c.message_count is None else str(c.message_count)
        lines.append(f"  {c.topic:<{w}}  {c.schema_name or '(no schema)':<{tw}}  {c.message_encoding:<8} {n:>7}")
    if not s.channels:
        lines.append("  (none)")
    if info.streams is not None:
        st = info.streams
        lines.append(f"rgb-d:     colour {st.color.topic} ({info.color_encoding}, {info.width}x{info.height}), "
                     f"depth {st.depth.topic} ({info.depth_encoding}), camera info {st.camera_info.topic}")
        gt = [n for n, c in (("objects", st.gt_objects), ("label", st.gt_label), ("camera pose", st.gt_camera_pose))
              if c is not None]
        lines.append(f"ground truth: {', '.join(gt) if gt else 'none'}")
    else:
        lines.append(f"rgb-d:     none ({info.stream_error})")
    if info.stream_error and info.streams is not None:
        lines.append(f"warning:   {info.stream_error}")
    if info.catalogue is not None:
        lines.append(f"objects:   {len(info.catalogue)}")
        for o in info.catalogue:
            pts = "" if o.points is None else f", {len(o.points)} eval points"
            mesh = "" if o.mesh_vertices is None else f", mesh {len(o.mesh_vertices)} vertices"
            lines.append(f"  {o.index:>3} {o.name:<24} diameter {o.diameter * 1000:7.1f} mm, "
                         f"symmetry {o.symmetry.kind}{pts}{mesh}")
    elif info.catalogue_error:
        lines.append(f"objects:   unreadable catalogue ({info.catalogue_error})")
    else:
        lines.append("objects:   no catalogue")
    other = [k for k in s.metadata if k != METADATA_NAME]
    if other:
        lines.append(f"metadata:  {', '.join(other)}")
    return "\n".join(lines)
