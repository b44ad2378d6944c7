"""Writing RGB-D recordings in the project's ROS 2 profile MCAP schema."""
from __future__ import annotations

import logging
import os
from typing import Optional

import cv2
import numpy as np
from mcap.writer import CompressionType
from mcap_ros2.writer import Writer as Ros2Writer

from . import ros2_msgs as msgs
from . import topics
from .catalogue import METADATA_NAME, Catalogue
from .errors import RecordingError
from .frame import Frame

__all__ = ["RecordingWriter"]

log = logging.getLogger(__name__)

_COMPRESSION = {"none": CompressionType.NONE, "lz4": CompressionType.LZ4, "zstd": CompressionType.ZSTD}


class RecordingWriter:
    """Context manager writing frames (and any ROS 2 message) to an MCAP file.

    The file is always finalised (summary and index written) when the context exits, also
    on an exception, so everything written so far stays readable.

    depth_encoding: "32FC1" (metres, float32, exact) or "16UC1" (millimetres, rounded).
    color_format: "raw" (sensor_msgs/Image rgb8), "png" or "jpeg" (CompressedImage).
    """

    def __init__(self, path: str | os.PathLike, catalogue: Optional[Catalogue] = None, *,
                 compression: str = "lz4", depth_encoding: str = "32FC1", color_format: str = "raw",
                 jpeg_quality: int = 95, write_ground_truth: bool = True, chunk_size: int = 1024 * 1024):
        if compression not in _COMPRESSION:
            raise RecordingError(f"compression {compression!r}: expected one of {', '.join(_COMPRESSION)}")
        if depth_encoding not in ("32FC1", "16UC1"):
            raise RecordingError(f"depth_encoding {depth_encoding!r}: expected 32FC1 or 16UC1")
        if color_format not in ("raw", "png", "jpeg"):
            raise RecordingError(f"color_format {color_format!r}: expected raw, png or jpeg")
        self.path = os.fspath(path)
        self.catalogue = catalogue
        self.depth_encoding = depth_encoding
        self.color_format = color_format
        self.jpeg_quality = jpeg_quality
        self.write_ground_truth = write_ground_truth
        self._compression = _COMPRESSION[compression]
        self._chunk_size = int(chunk_size)
        self._file = None
        self._writer: Optional[Ros2Writer] = None
        self._schemas: dict = {}
        self.frames_written = 0

    # --- life cycle ------------------------------------------------------------------------
    def __enter__(self) -> "RecordingWriter":
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def open(self) -> None:
        d = os.path.dirname(os.path.abspath(self.path))
        if not os.path.isdir(d):
            raise RecordingError(f"cannot write {self.path}: folder {d} does not exist")
        self._file = open(self.path, "wb")
        self._writer = Ros2Writer(self._file, compression=self._compression, chunk_size=self._chunk_size)
        if self.catalogue is not None:
            self.write_catalogue(self.catalogue)

    def close(self) -> None:
        if self._writer is not None:
            try:
                self._writer.finish()
            finally:
                self._writer = None
                self._file.close()
                self._file = None

    # --- generic records ---------------------------------------------------------------------
    def schema(self, datatype: str):
        if datatype not in self._schemas:
            self._schemas[datatype] = self._writer.register_msgdef(datatype, msgs.MSGDEFS[datatype])
        return self._schemas[datatype]

    def write(self, topic: str, datatype: str, message: dict, stamp_ns: int) -> None:
        """Write one ROS 2 message (a dict) with log_time = publish_time = ``stamp_ns``."""
        self._writer.write_message(topic, self.schema(datatype), message, log_time=int(stamp_ns),
                                   publish_time=int(stamp_ns))

    def write_protobuf(self, topic: str, message, stamp_ns: int, data: Optional[bytes] = None) -> None:
        """Write one protobuf message (e.g. a Foxglove schema) beside the ROS 2 channels; its
        schema (a FileDescriptorSet) is registered on first use. ``data``: the message already
        in wire form, ``message`` then its class."""
        key = ("protobuf", topic)
        if key not in self._schemas:
            from mcap_protobuf.schema import register_schema
            mcap = self._writer._writer          # the mcap.writer.Writer under the ROS 2 writer
            sid = register_schema(mcap, message if isinstance(message, type) else type(message))
            self._schemas[key] = mcap.register_channel(topic=topic, message_encoding="protobuf", schema_id=sid)
        self._writer._writer.add_message(channel_id=self._schemas[key], log_time=int(stamp_ns), publish_time=int(stamp_ns),
                                         data=message.SerializeToString() if data is None else data)

    def write_metadata(self, name: str, data: dict[str, str]) -> None:
        self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})

    def write_attachment(self, name: str, data: bytes, media_type: str = "application/octet-stream",
                         stamp_ns: int = 0) -> None:
        self._writer.add_attachment(create_time=stamp_ns, log_time=stamp_ns, name=name,
                                    media_type=media_type, data=data)

    def write_catalogue(self, catalogue: Catalogue) -> None:
        self.write_metadata(METADATA_NAME, catalogue.metadata())
        for name, data in catalogue.attachments().items():
            self.write_attachment(name, data, "application/x-ply")

    # --- frames --------------------------------------------------------------------------------
    def write_frame(self, frame: Frame) -> None:
        """Write colour, depth and camera info (and ground truth when present) at frame.stamp_ns."""
        s, fid = frame.stamp_ns, frame.frame_id
        if self.color_format == "raw":
            self.write(topics.COLOR, msgs.IMAGE, msgs.image_msg(frame.rgb, "rgb8", s, fid), s)
        else:
            bgr = cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR)
            ext, params = (".png", []) if self.color_format == "png" else (
                ".jpg", [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
            ok, buf = cv2.imencode(ext, bgr, params)
            if not ok:
                raise RecordingError(f"could not encode frame {frame.index} as {self.color_format}")
            self.write(topics.COLOR_COMPRESSED, msgs.COMPRESSED_IMAGE,
                       {"header": msgs.header(s, fid), "format": f"rgb8; {self.color_format} compressed bgr8",
                        "data": buf.tobytes()}, s)
        if self.depth_encoding == "32FC1":
            depth = np.ascontiguousarray(frame.depth, dtype=np.float32)
        else:
            depth = np.clip(np.round(frame.depth * 1000.0), 0, 65535).astype(np.uint16)
        self.write(topics.DEPTH, msgs.IMAGE, msgs.image_msg(depth, self.depth_encoding, s, fid), s)
        self.write(topics.CAMERA_INFO, msgs.CAMERA_INFO,
                   msgs.camera_info_msg(frame.K, frame.width, frame.height, s, fid), s)
        gt = frame.gt
        if gt is not None and self.write_ground_truth:
            dets = [{"name": o.name, "T": o.T_cam_obj, "score": 1.0, "id": o.instance_id or o.name}
                    for o in gt.objects]
            self.write(topics.GT_OBJECTS, msgs.DETECTION3D_ARRAY, msgs.detection3d_array_msg(s, fid, dets), s)
            if gt.label is not None:
                self.write(topics.GT_LABEL, msgs.IMAGE,
                           msgs.image_msg(gt.label.astype(np.uint8), "mono8", s, fid), s)
            if gt.T_world_cam is not None:
                self.write(topics.GT_CAMERA_POSE, msgs.POSE_STAMPED,
                           {"header": msgs.header(s, topics.WORLD_FRAME), "pose": msgs.pose_dict(gt.T_world_cam)}, s)
        self.frames_written += 1
