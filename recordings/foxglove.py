"""Writing RGB-D frames with Foxglove schemas (RawImage, CompressedImage, CameraCalibration),
protobuf or JSON encoded — what Foxglove's own SDKs record. The reader takes these files
like ROS 2 ones; this writer exists for interoperability tests and for users who want it.
Topics: /camera/color/image, /camera/depth/image, /camera/color/calibration.
"""
from __future__ import annotations

import base64
import json
import os

import numpy as np

from .errors import RecordingError
from .frame import Frame

__all__ = ["FoxgloveWriter", "FOXGLOVE_COLOR", "FOXGLOVE_DEPTH", "FOXGLOVE_CALIBRATION"]

FOXGLOVE_COLOR = "/camera/color/image"
FOXGLOVE_DEPTH = "/camera/depth/image"
FOXGLOVE_CALIBRATION = "/camera/color/calibration"

_JSON_SCHEMAS = {
    "foxglove.RawImage": {"type": "object", "properties": {
        "timestamp": {"type": "object"}, "frame_id": {"type": "string"}, "width": {"type": "integer"},
        "height": {"type": "integer"}, "encoding": {"type": "string"}, "step": {"type": "integer"},
        "data": {"type": "string", "contentEncoding": "base64"}}},
    "foxglove.CameraCalibration": {"type": "object", "properties": {
        "timestamp": {"type": "object"}, "frame_id": {"type": "string"}, "width": {"type": "integer"},
        "height": {"type": "integer"}, "distortion_model": {"type": "string"}, "D": {"type": "array"},
        "K": {"type": "array"}, "R": {"type": "array"}, "P": {"type": "array"}}},
}


class FoxgloveWriter:
    """Context manager; ``encoding`` is "protobuf" or "json". Depth is written as 32FC1."""

    def __init__(self, path: str | os.PathLike, encoding: str = "protobuf"):
        if encoding not in ("protobuf", "json"):
            raise RecordingError(f"foxglove encoding {encoding!r}: expected protobuf or json")
        self.path, self.encoding = os.fspath(path), encoding
        self._f = None
        self._w = None
        self._channels: dict = {}

    def __enter__(self):
        self._f = open(self.path, "wb")
        if self.encoding == "protobuf":
            from mcap_protobuf.writer import Writer
            self._w = Writer(self._f)
        else:
            from mcap.writer import Writer
            self._w = Writer(self._f)
            self._w.start(profile="", library="csa6d")
        return self

    def __exit__(self, *exc):
        self._w.finish()
        self._f.close()

    def _write_json(self, topic: str, schema: str, msg: dict, stamp: int):
        if topic not in self._channels:
            sid = self._w.register_schema(schema, "jsonschema", json.dumps(_JSON_SCHEMAS[schema]).encode())
            self._channels[topic] = self._w.register_channel(topic, "json", sid)
        self._w.add_message(self._channels[topic], log_time=stamp, publish_time=stamp, data=json.dumps(msg).encode())

    def write_frame(self, frame: Frame) -> None:
        s = frame.stamp_ns
        sec, nsec = divmod(s, 1_000_000_000)
        K = np.asarray(frame.K, float)
        P = np.zeros((3, 4))
        P[:, :3] = K
        depth = np.ascontiguousarray(frame.depth, np.float32)
        rgb = np.ascontiguousarray(frame.rgb, np.uint8)
        h, w = rgb.shape[:2]
        images = [(FOXGLOVE_COLOR, rgb, "rgb8"), (FOXGLOVE_DEPTH, depth, "32FC1")]
        calib = dict(frame_id=frame.frame_id, width=w, height=h, distortion_model="plumb_bob",
                     D=[0.0] * 5, K=K.ravel().tolist(), R=np.eye(3).ravel().tolist(), P=P.ravel().tolist())
        if self.encoding == "protobuf":
            from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
            from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
            from google.protobuf.timestamp_pb2 import Timestamp
            for topic, a, enc in images:
                m = RawImage(timestamp=Timestamp(seconds=sec, nanos=nsec), frame_id=frame.frame_id, width=w,
                             height=h, encoding=enc, step=int(a.strides[0]), data=a.tobytes())
                self._w.write_message(topic, m, log_time=s, publish_time=s)
            self._w.write_message(FOXGLOVE_CALIBRATION,
                                  CameraCalibration(timestamp=Timestamp(seconds=sec, nanos=nsec), **calib),
                                  log_time=s, publish_time=s)
        else:
            ts = {"sec": int(sec), "nsec": int(nsec)}
            for topic, a, enc in images:
                self._write_json(topic, "foxglove.RawImage",
                                 {"timestamp": ts, "frame_id": frame.frame_id, "width": w, "height": h,
                                  "encoding": enc, "step": int(a.strides[0]),
                                  "data": base64.b64encode(a.tobytes()).decode()}, s)
            self._write_json(FOXGLOVE_CALIBRATION, "foxglove.CameraCalibration", {"timestamp": ts, **calib}, s)
