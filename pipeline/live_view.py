"""Live Foxglove view of a running pipeline: a Foxglove WebSocket server (foxglove-sdk) in the
sink's process serving the colour image, the tracks' scene and image annotations and /tf.

    csa6d run IN.mcap -o OUT.mcap --foxglove            # 127.0.0.1:8765; or --foxglove HOST:PORT

Channels (protobuf, the Foxglove schemas of foxglove-schemas-protobuf):

* ``/camera/color/compressed`` ``foxglove.CompressedImage``: the colour frame as JPEG, at most
  ``sink.live_image_hz`` frames per second and ``sink.live_image_width`` pixels wide (resized),
  so the pipeline is not slowed by encoding every frame;
* ``/csa6d/scene`` ``foxglove.SceneUpdate`` and ``/csa6d/annotations``
  ``foxglove.ImageAnnotations``: as written to the output (:mod:`pipeline.foxglove_scene`);
  a viewer that subscribes to the scene mid-run gets every live track's mesh again;
* ``/tf`` ``foxglove.FrameTransforms``: camera -> object frames (and world -> camera).

Logging never blocks: the SDK queues per client and drops for a slow one (``message_backlog_size``);
frames the image rate limit skipped are counted in ``images_skipped``. The server binds to
loopback unless another host is given.
"""
from __future__ import annotations

import logging
import socket
import threading
import time
from typing import Optional

import numpy as np

from .errors import PipelineError
from .foxglove_scene import ANNOTATIONS_TOPIC, SCENE_TOPIC, SceneBuilder

__all__ = ["LiveView", "parse_endpoint", "check_port_free", "IMAGE_TOPIC", "TF_TOPIC"]

log = logging.getLogger(__name__)

IMAGE_TOPIC = "/camera/color/compressed"
TF_TOPIC = "/tf"


def parse_endpoint(text: str) -> tuple[str, int]:
    """"HOST:PORT" or "PORT" -> (host, port); the host defaults to 127.0.0.1."""
    host, sep, port = str(text).rpartition(":")
    host = host if sep else "127.0.0.1"
    try:
        p = int(port)
    except ValueError:
        raise PipelineError(f"--foxglove {text!r}: expected HOST:PORT (e.g. 127.0.0.1:8765)") from None
    if not 0 < p < 65536:
        raise PipelineError(f"--foxglove {text!r}: port {p} out of range")
    return host or "127.0.0.1", p


def check_port_free(host: str, port: int) -> None:
    """Raise PipelineError naming HOST:PORT when it cannot be bound (in use, or not an address here)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:
        s.bind((host, port))
    except OSError as e:
        raise PipelineError(f"--foxglove {host}:{port}: cannot serve there ({e.strerror or e}); "
                            "is another viewer server or run using that port?") from None
    finally:
        s.close()


def _schema(message_class):
    import foxglove
    from google.protobuf import descriptor_pb2
    fds = descriptor_pb2.FileDescriptorSet()
    seen = set()

    def add(fd):
        if fd.name in seen:
            return
        seen.add(fd.name)
        for dep in fd.dependencies:
            add(dep)
        fd.CopyToProto(fds.file.add())
    add(message_class.DESCRIPTOR.file)
    return foxglove.Schema(name=message_class.DESCRIPTOR.full_name, encoding="protobuf",
                           data=fds.SerializeToString())


class LiveView:
    """The server and its channels; ``publish(packet)`` per frame written, ``close()`` at the end."""

    def __init__(self, endpoint: str, catalogue, image_hz: float = 10.0, image_width: int = 640,
                 jpeg_quality: int = 80):
        import foxglove
        from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
        from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
        from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
        from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
        self.host, self.port = parse_endpoint(endpoint)
        check_port_free(self.host, self.port)
        self.scene = SceneBuilder(catalogue)
        self.image_period = 1.0 / image_hz if image_hz > 0 else float("inf")
        self.image_width, self.jpeg_quality = int(image_width), int(jpeg_quality)
        self._last_image = -float("inf")
        self.images_sent = self.images_skipped = self.frames = 0
        self._resend = threading.Event()
        self.context = foxglove.Context()
        view = self

        class _Listener(foxglove.ServerListener):
            def on_subscribe(self, client, channel) -> None:       # SDK thread: only flag it
                if channel.topic == SCENE_TOPIC:
                    view._resend.set()

        self.channels = {t: foxglove.Channel(t, schema=_schema(c), message_encoding="protobuf", context=self.context)
                         for t, c in ((IMAGE_TOPIC, CompressedImage), (SCENE_TOPIC, SceneUpdate),
                                      (ANNOTATIONS_TOPIC, ImageAnnotations), (TF_TOPIC, FrameTransforms))}
        try:
            self.server = foxglove.start_server(name="csa6d", host=self.host, port=self.port, context=self.context,
                                                server_listener=_Listener())
        except Exception as e:                                       # the SDK's own error type
            raise PipelineError(f"--foxglove {self.host}:{self.port}: the viewer server did not start ({e})") from None
        log.warning("live view: Foxglove WebSocket server on ws://%s:%d", self.host, self.server.port)

    def publish(self, p, tracks: list[dict], annotations=None) -> None:
        """One frame: image (rate-limited), scene, annotations, /tf. Never blocks on viewers.
        ``annotations``: the frame's ImageAnnotations in wire form if already built (the sink's, for the file)."""
        s = int(p.stamp_ns)
        self.frames += 1
        if self._resend.is_set():
            self._resend.clear()
            self.scene.live.clear()          # every live track's model is sent again (same entity ids)
        scene = self.scene.scene_update_bytes(s, tracks)
        if scene:
            self.channels[SCENE_TOPIC].log(scene, log_time=s)
        ann = annotations if annotations is not None else self.scene.frame_annotations(p, tracks)
        if ann is not None:
            self.channels[ANNOTATIONS_TOPIC].log(ann, log_time=s)
        self.channels[TF_TOPIC].log(self._tf(p, tracks).SerializeToString(), log_time=s)
        rgb = p.arrays.get("rgb")
        now = time.monotonic()
        if rgb is not None and now - self._last_image >= self.image_period:
            self._last_image = now
            self.channels[IMAGE_TOPIC].log(self._image(p, np.asarray(rgb)).SerializeToString(), log_time=s)
            self.images_sent += 1
        elif rgb is not None:
            self.images_skipped += 1

    def _image(self, p, rgb: np.ndarray):
        import cv2
        from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
        from .foxglove_scene import _ts
        h, w = rgb.shape[:2]
        if w > self.image_width:          # annotations are in full-size pixels: Foxglove scales them with the image
            rgb = cv2.resize(rgb, (self.image_width, int(round(h * self.image_width / w))), interpolation=cv2.INTER_AREA)
        ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(rgb[:, :, ::-1]), [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        return CompressedImage(timestamp=_ts(p.stamp_ns), frame_id=p.frame_id, data=buf.tobytes(), format="jpeg")

    def _tf(self, p, tracks: list[dict]):
        from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
        from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
        from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
        from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
        from recordings.topics import WORLD_FRAME
        from geometry.transforms import matrix_to_quat_wxyz
        from .foxglove_scene import _ts
        out = FrameTransforms()

        def add(parent, child, T):
            T = np.asarray(T, float).reshape(4, 4)
            w, x, y, z = matrix_to_quat_wxyz(T[:3, :3])
            out.transforms.append(FrameTransform(timestamp=_ts(p.stamp_ns), parent_frame_id=parent, child_frame_id=child,
                                                 translation=Vector3(x=T[0, 3], y=T[1, 3], z=T[2, 3]),
                                                 rotation=Quaternion(x=x, y=y, z=z, w=w)))
        if p.meta.get("T_world_cam") is not None:
            add(WORLD_FRAME, p.frame_id, p.meta["T_world_cam"])
        for t in tracks:
            if t.get("status", "confirmed") == "confirmed":
                add(p.frame_id, f"{t['name']}_{t.get('track_id', '')}", t["T"])
        return out

    def close(self) -> dict:
        try:
            self.server.stop()
        except Exception as e:       # never lose the run's output over the viewer
            log.warning("live view: stopping the server: %s", e)
        return {"frames": self.frames, "images_sent": self.images_sent, "images_skipped": self.images_skipped}
